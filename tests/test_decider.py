"""The feasibility decision's routes give the same answer: near F's edge, a state whose
own cell has feasible corners gets its first NLP solved from the cold start instead of
after the quick test; the decision and the first solution must not change."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tqdm import tqdm

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import apply_overrides, load_config
from satmpc_bench.core.problem import Problem
from satmpc_bench.execution.runner import iter_chunks
from satmpc_bench.execution.worker import Worker
from satmpc_bench.feasibility.lattice import FeasibilityGrid
from tests.helpers import CONFIGS


def test_corner_hint_on_a_hand_made_grid() -> None:
    v = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
    grid = FeasibilityGrid(np.array([0.0, 0.0]), np.array([2.0, 2.0]), v)
    assert grid.corners_feasible(np.array([0.5, 0.5]))  # cell (0, 0): all four are 1
    assert not grid.corners_feasible(np.array([0.5, 1.5]))  # cell (0, 1): v[0, 2] = 0
    assert not grid.corners_feasible(np.array([1.5, 0.5]))  # cell (1, 0): v[2, 0] = 0
    assert grid.corners_feasible(np.array([1.5, 1.5]))
    assert grid.lookup(np.array([0.5, 0.5])) is None  # the 3 x 3 lattice is mixed


def test_the_batch_screen_is_the_grids_lookup() -> None:
    """Rejection sampling screens a batch of draws at once (``rules_out``): it must say
    "infeasible" exactly where :meth:`FeasibilityGrid.lookup` trusts False, also on
    lattice lines and outside the box (clamped to the edge cells)."""
    rng = np.random.default_rng(5)
    v = (rng.random((9, 9)) < 0.5).astype(float)
    v[:4, :4] = 0.0  # a block trusted infeasible
    v[5:, 5:] = 1.0  # and one trusted feasible
    v[4, 8] = np.nan  # an undecided point
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 3.0])
    grid = FeasibilityGrid(lo, hi, v)
    lines = lo + (hi - lo) * rng.integers(0, 9, (300, 2)) / 8
    xs = np.r_[rng.uniform(lo - 0.3, hi + 0.3, (3000, 2)), lines]
    assert grid.rules_out(xs).tolist() == [grid.lookup(x) is False for x in xs]
    assert grid.rules_out(xs).any()


def test_batched_draws_are_the_one_at_a_time_draws(monkeypatch: pytest.MonkeyPatch) -> None:
    """Draws come in batches and a screen may skip some: the accepted state, the number
    of draws and every state offered to the decision are those of one draw at a time."""
    from satmpc_bench.feasibility.decider import Decision
    from satmpc_bench.simulation import sampling

    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])

    def accept(x: np.ndarray) -> bool:
        return bool(x @ x < 0.05)  # ~1 % of the box: a few batches per sample

    def run(first_batch: int, screened: bool) -> tuple[list[np.ndarray], sampling.Draw]:
        monkeypatch.setattr(sampling, "FIRST_BATCH", first_batch)
        asked: list[np.ndarray] = []

        def decide(x: np.ndarray) -> Decision:
            asked.append(x)
            return Decision(accept(x), 0.001 * len(asked), how="certificate")

        def screen(xs: np.ndarray) -> np.ndarray:
            return np.array([x[0] > 1.0 for x in xs])  # rules out infeasible draws only

        draw = sampling.draw_feasible(
            np.random.default_rng(9), lo, hi, decide, 100_000, screen if screened else None
        )
        return asked, draw

    rng = np.random.default_rng(9)
    sequential = []
    while True:
        x = rng.uniform(lo, hi)
        sequential.append(x)
        if accept(x):
            break
    for first_batch, screened in [(1, False), (16, False), (16, True), (3, True)]:
        asked, draw = run(first_batch, screened)
        assert draw.x0 is not None and np.array_equal(draw.x0, sequential[-1])
        assert draw.n_draws == len(sequential) > 16  # several batches were drawn
        expected = [x for x in sequential if not (screened and x[0] > 1.0)]
        assert len(asked) == len(expected)
        assert all(np.array_equal(a, b) for a, b in zip(asked, expected, strict=True))
        # every draw's route, in draw order: screened ones are the screen's, the rest
        # the decision's, with the decision's own seconds (plus a share of the screen's)
        assert len(draw.routes) == len(draw.route_seconds) == draw.n_draws
        routes = ["screen" if screened and x[0] > 1.0 else "certificate" for x in sequential]
        assert list(draw.routes) == routes
        own = np.array([0.001 * (i + 1) for i in range(len(asked))])
        decided = np.array(
            [t for r, t in zip(draw.routes, draw.route_seconds, strict=True) if r != "screen"]
        )
        assert np.all(decided >= own) and np.all(decided - own < 1e-3)
        # (the screen's share of draws after the accepted one is no decision's)
        assert sum(draw.route_seconds) <= draw.decide_seconds + 1e-12
    never = sampling.draw_feasible(
        np.random.default_rng(9), lo, hi, lambda x: Decision(False, 0.0), 37
    )
    assert never.x0 is None and never.n_draws == 37  # max_draws is kept across batches


def test_cell_first_route_decides_as_the_quick_test_route() -> None:
    worker = Worker(load_config(CONFIGS / "paper.yaml"))
    pb, decide = worker.problem, worker.decide
    lattice = FeasibilityGrid.lattice(pb.x_min, pb.x_max, 61).tolist()
    decide.use_grid([decide.lattice_row(lattice[i : i + 61]) for i in range(0, 3721, 61)])
    grid = decide.grid
    assert grid is not None
    rng = np.random.default_rng(3)
    states = []
    while len(states) < 40:  # untrusted states whose own cell has feasible corners
        x = rng.uniform(pb.box_min, pb.box_max)
        if grid.lookup(x) is None and grid.corners_feasible(x):
            states.append(x)
    hinted = [decide(x) for x in states]
    assert {d.how for d in hinted} <= {"cell+first"}
    object.__setattr__(grid, "corners_feasible", lambda x: False)  # the old route
    plain = [decide(x) for x in states]
    assert {d.how for d in plain} <= {"certificate", "quick test", "reference"}
    assert [d.feasible for d in hinted] == [d.feasible for d in plain]
    assert sum(d.feasible for d in hinted) >= 30  # the hint is right most of the time
    for a, b in zip(hinted, plain, strict=True):
        if a.feasible:
            assert a.solution is not None and b.solution is not None
            assert a.solution.success and b.solution.success
            np.testing.assert_allclose(a.solution.u, b.solution.u, rtol=0, atol=1e-8)


def test_the_quick_tests_qp_solver_follows_the_qp_size() -> None:
    """DAQP (dense) for the small QPs where it is faster, qrqp (sparse) beyond."""
    import dataclasses

    from satmpc_bench.config.problem import problem_of
    from satmpc_bench.feasibility.quick import DAQP_MAX_VARIABLES, SqpFeasibility

    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    assert pb.horizon * (pb.n + pb.m) <= DAQP_MAX_VARIABLES
    assert SqpFeasibility(pb).qp_solver == "daqp"
    long = dataclasses.replace(pb, horizon=24)
    assert SqpFeasibility(long).qp_solver == "qrqp"
    x = np.array([0.5, -0.5])  # feasible at both horizons, decided alike by both QPs
    assert SqpFeasibility(pb).test(x)[0] == SqpFeasibility(long).test(x)[0] == "feasible"


class _Bar:
    """What a progress bar is told, in order."""

    disable = False

    def __init__(self) -> None:
        self.desc = "paper"
        self.calls: list[tuple[str, str]] = []

    def set_description_str(self, desc: str, refresh: bool = True) -> None:
        self.desc = desc
        self.calls.append(("desc", desc))

    def set_postfix_str(self, s: str, refresh: bool = True) -> None:
        self.calls.append(("postfix", s))

    def update(self, n: int) -> None:
        self.calls.append(("update", str(n)))


def test_the_lattice_phase_is_named_on_the_progress_bar() -> None:
    exp = apply_overrides(load_config(CONFIGS / "paper.yaml"), samples=1, jobs=1)
    data = exp.model_dump(mode="json")
    data["solver"]["feasibility"]["grid"] = 5
    exp = Experiment.model_validate(data)
    bar = _Bar()
    clock: dict[str, object] = {}
    assert [n for n, _ in iter_chunks(exp, {0: [0]}, timings=clock, bar=bar)] == [0]
    assert bar.calls[0] == ("desc", "paper (feasibility lattice)")
    rows = [s for kind, s in bar.calls if kind == "postfix" and s]
    assert rows == [f"lattice rows {k}/5" for k in range(1, 6)]
    # the phase's name is gone before the first sample is counted
    first_update = next(i for i, (kind, _) in enumerate(bar.calls) if kind == "update")
    assert ("desc", "paper") in bar.calls[:first_update] and bar.desc == "paper"
    assert clock["grid_seconds"] > 0


def test_a_quiet_bar_is_left_alone() -> None:
    exp = apply_overrides(load_config(CONFIGS / "paper.yaml"), samples=1, jobs=1)
    data = exp.model_dump(mode="json")
    data["solver"]["feasibility"]["grid"] = 3
    bar = tqdm(total=1, disable=True)  # as --quiet or a non-terminal stderr makes it
    got = list(iter_chunks(Experiment.model_validate(data), {0: [0]}, bar=bar))
    assert [n for n, _ in got] == [0]


def test_the_phase1_ipopt_is_built_when_first_asked(problem: Problem) -> None:
    """A run whose draws are all certified (van de Vusse's) builds no phase-1 IPOPT, nor
    compiles its derivatives; the first question builds it, and its answer is the
    eagerly built solver's: the violation IPOPT finds, 0 inside F."""
    from satmpc_bench.feasibility.phase1 import Phase1

    phase1 = Phase1(problem)
    assert phase1._ipopt is None
    outside = np.array([1.5, -1.5])  # far outside the paper's feasible set
    v = phase1.violation(outside)
    assert phase1._ipopt is not None
    assert v > phase1.infeasible_above
    assert phase1.violation(np.array([0.05, 0.05])) <= 1e-8  # a state in T


def test_a_certified_state_whose_ipopt_first_solve_fails_gets_the_retries() -> None:
    """With ``first: ipopt`` the first solver is the reference with its retries (the
    worker builds it so): where the quick test certifies a state but IPOPT fails on it,
    the baseline would try its retries (feasibility.rescue) before rejecting it, so the
    fast path does too, and accepts the state with the retry's solution. (Stand-ins for
    IPOPT and the retries: the route is the question, not the solvers.)"""
    import dataclasses

    from satmpc_bench.core.problem import Solution
    from satmpc_bench.feasibility.decider import Decider
    from satmpc_bench.solvers.fallback import RescuedSolver, with_retries

    exp = load_config(CONFIGS / "paper.yaml")
    solver = exp.solver.model_copy(update={"first": "ipopt"})
    by_ipopt = Worker(exp.model_copy(update={"solver": solver}))
    first = by_ipopt.first_solver
    assert isinstance(first, RescuedSolver) and first.solver is by_ipopt.reference
    assert first.rescue is by_ipopt.rescue
    worker = Worker(exp)
    pb, quick = worker.problem, worker.decide.quick
    assert quick is not None
    x0 = np.array([0.5, -0.5])  # certified by the quick test
    assert quick.test(x0)[0] == "feasible"
    good = worker.reference.solve(x0)
    assert good.success
    failed = dataclasses.replace(good, success=False, status="Maximum_Iterations_Exceeded")
    retried = dataclasses.replace(good, status="Solve_Succeeded (retry)")

    class FailingReference:
        name = "ipopt"

        def solve(self, x: np.ndarray, guess: Solution | None = None) -> Solution:
            return failed

    asked: list[np.ndarray] = []

    def rescue(x: np.ndarray, sol: Solution, tried: object) -> Solution:
        asked.append(x)
        assert sol is failed
        return retried

    reference = FailingReference()
    first = with_retries(reference, rescue)  # as the worker builds it
    decide = Decider(pb, reference, first, quick, None, warm_first=False, rescue=rescue)
    decision = decide(x0)
    assert decision.how == "certificate" and decision.feasible
    assert decision.solution is retried and len(asked) == 1
    # Without retries configured, the failure is the verdict, as in the baseline.
    decision = Decider(pb, reference, reference, quick, None, warm_first=False)(x0)
    assert not decision.feasible and decision.solution is None


TWO_MASSES = """
name: two_masses
system:
  name: two_masses
  states: [x1, v1, x2, v2]
  inputs: [u]
  params: {k: 1.0, kc: 0.5, c: 0.1}
  ode:
    x1: "v1"
    v1: "-k * (x1 - x2) - kc * (x1 - x2)**3 - c * v1 + u"
    x2: "v2"
    v2: "k * (x1 - x2) + kc * (x1 - x2)**3 - c * v2 - k * x2"
  discretization: {method: rk4, h: 0.1}
  operating_point: {x: [0.0, 0.0, 0.0, 0.0], u: [0.0]}
constraints:
  x_min: [-2.0, -3.0, -2.0, -3.0]
  x_max: [2.0, 3.0, 2.0, 3.0]
  u_min: [-1.0]
  u_max: [1.0]
cost:
  Q: [[1.0, 0, 0, 0], [0, 0.1, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 0.1]]
  R: [[0.1]]
  terminal: {method: auto}
horizon: 20
sampling: {n_samples: 4}
disturbance: {bound: [0.01, 0.01, 0.01, 0.01]}
"""


def test_the_reachability_bound_screens_draws_where_f_is_small(tmp_path: Path) -> None:
    """A user's 4-state model (two masses, a cubic spring, no solver block) whose F is a
    small part of its box: the interval bound rules out REACH_SCREEN_SHARE or more of the
    box, so batches of draws are bounded first; every draw it rules out is infeasible
    by IPOPT's own phase-1 solve from both starts (asked independently) and by the
    decider's verdict, and a feasible draw is never ruled out. The library's
    cart-pendulum (F fills most of its box) gets no screen."""
    from satmpc_bench.config.problem import problem_of, resolve_terminal
    from satmpc_bench.feasibility.decider import REACH_SCREEN_SHARE, reach_screens
    from satmpc_bench.simulation.sampling import draw_feasible, state_rng

    path = tmp_path / "two_masses.yaml"
    path.write_text(TWO_MASSES)
    worker = Worker(resolve_terminal(load_config(path))[0])
    decide, pb = worker.decide, worker.problem
    assert decide.outer is None and decide.grid is None
    assert decide.reach_screens()
    phase1 = decide.phase1
    assert phase1 is not None
    rng = np.random.default_rng(3)
    xs = pb.box_min + (pb.box_max - pb.box_min) * rng.random((64, pb.n))
    ruled = decide.screen(xs)
    assert ruled is not None and ruled.mean() >= REACH_SCREEN_SHARE / 2
    for x0 in xs[ruled][:4]:
        phase1._last = None
        assert phase1.solve_at(x0)[0] > phase1.infeasible_above
        assert not decide(x0).feasible
    # A feasible state (a draw the decider accepts) is not ruled out.
    draw = draw_feasible(state_rng(0, 1), pb.box_min, pb.box_max, decide, 10_000, decide.screen)
    assert draw.x0 is not None and draw.n_draws > 10  # (F is small: sample 0 takes 442)
    again = decide.screen(draw.x0[None, :])
    assert again is not None and not again.any()
    cart = problem_of(resolve_terminal(load_config(CONFIGS / "systems/cart_pendulum.yaml"))[0])
    assert not reach_screens(cart)


def test_uncertified_states_get_certificates_from_the_first_nlps_sqp() -> None:
    """A new user's process model (the Haldane chemostat, no solver block, no lattice):
    where the quick test does not certify a state, the first NLP's SQP from the cold
    start (``cold+first``), or from the phase-1 problem's plan (``phase1+first``),
    gives the certificate. Each verdict is the baseline's (IPOPT on the OCP with its
    retries, asked independently), and each such first NLP is IPOPT's optimum and meets
    every constraint when rolled out."""
    from satmpc_bench.config.problem import resolve_terminal
    from satmpc_bench.feasibility.quick import violation
    from satmpc_bench.solvers.fallback import with_retries
    from tests.helpers import ROOT

    exp = resolve_terminal(load_config(ROOT / "benchmarks" / "configs" / "chemostat.yaml"))[0]
    data = exp.model_dump(mode="json")
    # CasADi's library SQPs: no compile in the suite (a run uses the compiled ones only
    # where they pass their self-check against these: native.cache)
    data["solver"]["sqp"]["compiled"] = "off"
    worker = Worker(Experiment.model_validate(data))
    pb, decide = worker.problem, worker.decide
    baseline = with_retries(decide.reference, worker.rescue)
    rng = np.random.default_rng(3)
    routes: dict[str, int] = {}
    for x in pb.box_min + (pb.box_max - pb.box_min) * rng.random((240, pb.n)):
        got = decide(x)
        routes[got.how] = routes.get(got.how, 0) + 1
        ref = baseline.solve(x)
        assert got.feasible == ref.success, (x, got.how)
        if got.how in ("cold+first", "phase1+first"):
            sol = got.solution
            assert sol is not None and sol.success
            assert violation(pb, pb.rollout(x, sol.u)) <= 1e-8
            assert np.max(np.abs(sol.u - ref.u)) <= 1e-5, (x, got.how)
    assert routes.get("cold+first", 0) >= 5 and routes.get("phase1+first", 0) >= 1, routes
    assert routes.get("phase1", 0) >= 5, routes


def test_a_certificate_started_first_nlp_in_a_worse_optimum_gets_the_cold_starts() -> None:
    """The exothermic CSTR (benchmarks/configs), samples 68 and 150 of its 200-sample
    bench: the SQP from the quick test's certificate converges to a worse local optimum
    of the first NLP than from the cold start. The decision's second start finds the
    better one, which is IPOPT's from its cold start (asked independently): the
    sample's class and plan are the baseline's."""
    from satmpc_bench.config.problem import resolve_terminal
    from satmpc_bench.feasibility.decider import plan_objective
    from tests.helpers import ROOT

    config = ROOT / "benchmarks" / "configs" / "exothermic_cstr.yaml"
    data = resolve_terminal(load_config(config))[0].model_dump(mode="json")
    data["solver"]["sqp"]["compiled"] = "off"  # (the library SQPs: no compile here)
    worker = Worker(Experiment.model_validate(data))
    pb, decide = worker.problem, worker.decide
    assert decide.quick is not None
    for x0 in ([0.18723707950685614, -3.7633949687557298],
               [0.36918903675133136, -6.201956044864847]):  # fmt: skip
        x = np.array(x0)
        verdict, certificate, _ = decide.quick.test(x)
        assert verdict == "feasible"
        from_certificate = decide.first.solve(x, certificate)
        got = decide(x)
        ipopt = decide.reference.solve(x)
        assert got.how == "certificate" and got.solution is not None and ipopt.success
        j_cert = plan_objective(pb, from_certificate)
        j_got, j_ipopt = plan_objective(pb, got.solution), plan_objective(pb, ipopt)
        assert j_got == pytest.approx(j_ipopt, rel=1e-6)
        assert j_cert > 1.2 * j_ipopt  # the certificate's start: a clearly worse optimum
        assert np.max(np.abs(got.solution.u - ipopt.u)) <= 1e-5
