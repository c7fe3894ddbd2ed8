"""The closed loop in C against the Python loop: the same trajectories, every path.

Both loops call the same compiled solver from the same warm starts, so equality is
float for float on states and inputs (costs to rounding: the C loop sums x'Qx in its
own order), on two systems (one input; four states and two inputs), for every policy
the C loop runs, nominal and disturbed, through the IPOPT fallback and to a model that
stops being finite.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from satmpc_bench.core.policies import Periodic, PeriodicOptions
from satmpc_bench.core.problem import Problem, Solution
from satmpc_bench.core.systems import Model
from satmpc_bench.core.systems.user import user_system
from satmpc_bench.execution.plan import Method, Role
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.simulation.compiled_loop import DOUBLES, CompiledLoop
from satmpc_bench.solvers.fallback import FallbackSolver
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import CONFIGS, rows_of, two_inputs_config, worker_for

pytestmark = pytest.mark.native  # needs a C compiler: skipped without one


def _assert_same(
    a: tuple[pd.DataFrame, pd.DataFrame], b: tuple[pd.DataFrame, pd.DataFrame]
) -> None:
    (ta, sa), (tb, sb) = a, b
    assert len(ta) == len(tb) and len(sa) == len(sb)
    for col in ("sample_id", "controller", "scenario", "status", "n_nlp", "n_steps", "detail",
                "iterations", "n_fallback", "copied"):  # fmt: skip
        # (a null iteration count is NaN here: equal where both are null)
        assert ta[col].fillna(-1).tolist() == tb[col].fillna(-1).tolist(), col
    np.testing.assert_allclose(ta["cost"], tb["cost"], rtol=1e-13, atol=0)
    assert sa["nlp"].tolist() == sb["nlp"].tolist()
    np.testing.assert_array_equal(np.array(sa["x"].tolist()), np.array(sb["x"].tolist()))
    ua = [u for u in sa["u"] if u is not None]
    ub = [u for u in sb["u"] if u is not None]
    np.testing.assert_array_equal(np.array(ua), np.array(ub))


@pytest.mark.parametrize(
    "system", ["paper", pytest.param("two inputs", marks=pytest.mark.slow)]
)  # (budget)
def test_the_c_loop_gives_the_python_loops_trajectories(system: str, tmp_path: Path) -> None:
    config = CONFIGS / "paper.yaml" if system == "paper" else two_inputs_config(tmp_path)
    samples = range(12)
    worker = worker_for(config)
    loop = worker.fast_loop
    assert loop is not None, "the compiled loop should build where the solver compiles"
    fast = rows_of(worker, samples)
    worker.fast_loop = None
    slow = rows_of(worker, samples)
    _assert_same(fast, slow)
    t = fast[0]
    # The study exercised what it claims: reuse skipped NLPs, periodic solved every third
    # step (every 99 is every N), and disturbed loops ran for every sample.
    assert set(t["scenario"]) == {"nominal", "disturbed"}
    ok = t[t["status"] == "ok"].set_index(["sample_id", "scenario", "controller"])["n_nlp"]
    assert (ok.xs("periodic-3", level="controller") < ok.xs("classic", level="controller")).all()


def test_the_fallback_path_is_the_same_in_c() -> None:
    """A convergence test no solve can pass: every NLP goes to IPOPT (the first ones, by
    the same FallbackSolver, in both runs), in C as in Python, with both attempts' time
    and the fallback counted."""
    worker = worker_for(CONFIGS / "paper.yaml")
    assert worker.fast_loop is not None
    sqp = worker.closed_loop_solver
    assert isinstance(sqp, FallbackSolver) and isinstance(sqp.fast, SqpSolver)
    sqp.fast._sqp.tol_pr = 0.0  # the closed loop's (stage-wise) solver
    first = worker.first_solver
    assert isinstance(first, FallbackSolver) and isinstance(first.fast, SqpSolver)
    first.fast._sqp.tol_pr = 0.0  # the first NLP's (the stage-wise one too) ...
    first.fast._ms.tol_pr = 0.0  # ... and the multiple shooting behind both
    worker.fast_loop._dv[DOUBLES.index("tol_pr")] = 0.0
    fast = rows_of(worker, range(3))
    worker.fast_loop = None
    slow = rows_of(worker, range(3))
    _assert_same(fast, slow)
    t = fast[0]
    solved = t[(t["n_nlp"] > 1) & ~t["copied"]]
    assert len(solved) > 0
    assert (solved["n_fallback"] == solved["n_nlp"]).all()


def test_a_state_that_stops_being_finite_is_named_as_in_python(problem: Problem) -> None:
    """The model overflows (x1 * 1e200) or leaves its domain (sqrt of a negative): the C
    loop ends with status nonfinite and the Python loop's detail."""
    sqp = SqpSolver(problem, compiled=True)
    assert sqp.generated is not None
    s = user_system("blowup", ["x1", "x2"], ["u"], {}, ["x1 * 1e200", "sqrt(x2) - 2"], "discrete")
    broken = replace(problem, model=Model(s, {}), x_min=np.full(2, -np.inf),
                     x_max=np.full(2, np.inf))  # fmt: skip
    loop = CompiledLoop.build(broken, sqp.generated, *sqp.tolerances, sqp)
    assert loop is not None
    policy = Periodic(PeriodicOptions(every=problem.horizon), problem.horizon)
    for x0, expected in (((1e150, 9.0), "not finite"), ((1.0, 1.0), "ValueError")):
        x = np.array(x0)
        u = np.zeros((problem.horizon, 1))
        first = Solution(u, np.tile(x, (problem.horizon + 1, 1)), True, "given", 0, 0.0, "given")
        c = loop.run(x, policy, first, sat_tol=1e-6, max_steps=10, state_tol=1e-6,
                     disturbance=None)  # fmt: skip
        p = closed_loop(broken, sqp, x, policy, max_steps=10, first=first, warm_start=True)
        assert c.status == p.status == "nonfinite"
        assert expected in c.detail and c.detail == p.detail
        assert c.n_steps == p.n_steps
        np.testing.assert_array_equal(c.x, p.x)


def test_without_the_compiled_solver_there_is_no_c_loop() -> None:
    assert worker_for(CONFIGS / "paper.yaml", compiled="off").fast_loop is None


def test_a_loop_that_cannot_be_compiled_leaves_the_python_loop(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from satmpc_bench.simulation import compiled_loop

    monkeypatch.setattr(compiled_loop, "library", lambda *args, **kw: None)
    worker = worker_for(CONFIGS / "paper.yaml")
    assert worker.fast_loop is None and not worker.plan.compiled_loop
    assert worker.plan[Role.CLOSED_LOOP].method is Method.SQP_STAGEWISE
    t, _ = rows_of(worker, range(2))
    assert (t["status"] == "ok").all()


def test_a_solve_confirmed_after_the_c_test_failed_goes_on_as_a_solved_nlp() -> None:
    """The C loop hands a solve that fails its test to the worker's stall check (a
    compiled stall the library accepts) before IPOPT; an accepted answer continues the
    loop as if the C test had passed. With a C test no solve passes and a check that
    accepts what the real test accepts, the trajectories are the plain C loop's."""
    plain = rows_of(worker_for(CONFIGS / "paper.yaml"), range(3))
    worker = worker_for(CONFIGS / "paper.yaml")
    loop = worker.fast_loop
    assert loop is not None and loop.handback.stall_check is not None  # the worker sets it
    tol_pr = float(loop._dv[DOUBLES.index("tol_pr")])
    tol_du = float(loop._dv[DOUBLES.index("tol_du")])
    loop._dv[DOUBLES.index("tol_pr")] = 0.0  # every C solve now returns to Python

    class Accept:
        calls = 0

        def confirms_stall(self, w, g, lam_w, lam_g, kkt, x0):  # type: ignore[no-untyped-def]
            Accept.calls += 1
            if not (kkt[0] < tol_pr and kkt[1] < tol_du and np.isfinite(w).all()):
                return False
            self.w, self.lam_w, self.lam_g = w.copy(), lam_w.copy(), lam_g.copy()
            return True

    loop.handback = replace(loop.handback, stall_check=Accept())  # type: ignore[arg-type]
    confirmed = rows_of(worker, range(3))
    assert Accept.calls > 20
    _assert_same(confirmed, plain)


def test_a_failed_warm_solve_is_restarted_without_multipliers_in_c_as_in_python() -> None:
    """Before IPOPT, a warm solve that failed with the shifted multipliers of the last
    plan is tried once more from the same plan without them (fallback.restarts), in the
    C loop as by FallbackSolver. With a C test no solve passes and no stall check, every
    later NLP is the restart's answer in C; in Python a fast solver that fails wherever
    it is given multipliers does the same: the same trajectories, none from IPOPT."""
    worker = worker_for(CONFIGS / "paper.yaml")
    loop = worker.fast_loop
    assert loop is not None and loop.handback.restart is not None  # the worker's plan
    loop._dv[DOUBLES.index("tol_pr")] = 0.0  # every C solve now returns to Python
    loop.handback = replace(loop.handback, stall_check=None)
    fast = rows_of(worker, range(3))
    worker.fast_loop = None
    solver = worker.closed_loop_solver
    assert isinstance(solver, FallbackSolver)
    real = solver.fast

    class FailsWithMultipliers:
        name = real.name
        calls = 0

        def solve(self, x0: np.ndarray, guess: Solution | None = None) -> Solution:
            sol = real.solve(x0, guess)
            if guess is not None and guess.lam_w is not None:
                FailsWithMultipliers.calls += 1
                return replace(sol, success=False, status="failed on purpose")
            return sol

    solver.fast = FailsWithMultipliers()
    slow = rows_of(worker, range(3))
    assert FailsWithMultipliers.calls > 20
    _assert_same(fast, slow)
    t = fast[0]
    solved = t[(t["n_nlp"] > 1) & ~t["copied"]]
    assert len(solved) > 0 and (solved["n_fallback"] == 0).all()


def test_the_stage_wise_solvers_retries_are_the_same_in_c_as_in_python() -> None:
    """The cart-pendulum's warm Riccati solves fail at a few percent of steps, and each
    failure goes through the same chain in C as in Python (from the primal start alone,
    then multiple shooting from the primal start, then with the multipliers, then IPOPT):
    the same trajectories, bit for bit, with the retries really exercised."""
    worker = worker_for(CONFIGS / "systems" / "cart_pendulum.yaml", samples=20)
    loop = worker.fast_loop
    assert loop is not None and loop.handback.second is not None
    restart = loop.handback.restart
    assert restart is not None
    calls = []

    def counted(x0: np.ndarray, guess: Solution | None = None) -> Solution:
        calls.append(guess is not None and guess.lam_w is None)
        return restart.solve(x0, guess)

    loop.handback = replace(loop.handback, restart=SimpleNamespace(solve=counted))  # type: ignore[arg-type]
    samples = range(10)
    fast = rows_of(worker, samples)
    assert len(calls) >= 3 and all(calls)  # restarts, each without the multipliers
    loop.handback = replace(loop.handback, restart=restart)
    worker.fast_loop = None
    _assert_same(fast, rows_of(worker, samples))
