"""The stage-wise (Riccati) closed-loop solver against the multiple-shooting solver it
stands in for, CasADi's library sqpmethod's own test and IPOPT."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.problem import Problem, Solution, cold_guess
from satmpc_bench.execution.plan import Method, Role
from satmpc_bench.solvers import riccati
from satmpc_bench.solvers.ipopt import IpoptSolver
from satmpc_bench.solvers.nlp import build_nlp
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import CONFIGS, library_sqpmethod, rows_of, worker_for

pytestmark = pytest.mark.native  # needs a C compiler: skipped without one

SYSTEMS = CONFIGS / "systems"


@cache
def _problem(name: str) -> Problem:
    path = CONFIGS / "paper.yaml" if name == "paper" else SYSTEMS / f"{name}.yaml"
    return problem_of(resolve_terminal(load_config(path))[0])


def _warm_starts(problem: Problem, ms: SqpSolver, count: int) -> list[tuple[Any, ...]]:
    """(x, w0, lam_w0, lam_g0): the shifted multiple-shooting solution one step later, at
    a perturbed next state, as the closed loop warm-starts (from random x0 of the box),
    where the multiple-shooting solver converges from it."""
    rng = np.random.default_rng(11)
    layout = problem.layout
    out = []
    span = problem.box_max - problem.box_min
    while len(out) < count:
        x0 = problem.box_min + span * rng.random(problem.n)
        sol = ms.solve(x0)
        if not sol.success:
            continue
        assert sol.w is not None and sol.lam_w is not None and sol.lam_g is not None
        x1 = sol.x[1] + 1e-3 * span * rng.uniform(-1, 1, problem.n)
        w0 = layout.shift(sol.w, problem.step)
        lam_w0, lam_g0 = layout.shift_duals(sol.lam_w, sol.lam_g)
        if ms._sqp(w0, x1, lam_w0, lam_g0)[1]:  # x1 may have left the feasible set
            out.append((x1, w0, lam_w0, lam_g0))
    return out


@pytest.mark.parametrize("name", ["paper", "quadruple_tank", "cart_pendulum"])
def test_its_answers_are_the_multiple_shooting_solvers(name: str) -> None:
    """From 12 closed-loop warm starts each: converged (the cart-pendulum: at least 8; at
    these starts, perturbed by 1e-3 of the box, its interior point QPs fail at 3 of 12, in
    the bench's closed loops at ~3 % of warm solves, which then go to the
    multiple-shooting solver and IPOPT), within 1e-8 of the multiple-shooting SQP's answer from the
    same start, and accepted by CasADi's library sqpmethod before any iteration (its own
    convergence test, at 1e-9, on our w and multipliers)."""
    problem = _problem(name)
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    assert rq.is_riccati and rq is not ms
    nlp, bounds = build_nlp(problem)
    library = library_sqpmethod(nlp)
    scale = np.maximum(1.0, np.abs(np.r_[bounds["lbx"], bounds["ubx"]]).max())
    failed = 0
    for x1, w0, lw0, lg0 in _warm_starts(problem, ms, 12):
        w, ok, *_ = rq._sqp.stage_wise(w0, x1, lw0, lg0)
        if not ok:
            failed += 1
            continue
        lam_w, lam_g = rq._sqp.lam_w.copy(), rq._sqp.lam_g.copy()
        w_ms, ok_ms, *_ = ms._sqp(w0, x1, lw0, lg0)
        assert ok_ms
        np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-8 * scale)
        library(x0=w, p=x1, lam_x0=lam_w, lam_g0=lam_g, **bounds)
        stats = library.stats()
        if name != "cart_pendulum":  # its gradients ~1e3: sqpmethod's absolute test at 1e-9
            assert stats["success"] and stats["iter_count"] == 0  # is below its rounding
    assert failed <= (4 if name == "cart_pendulum" else 0)


@pytest.mark.parametrize("name", ["paper", "quadruple_tank"])
def test_the_predicted_active_set_answers_most_warm_qps(name: str) -> None:
    """At closed-loop warm starts the QPs are mostly answered by their predicted active set
    (one factorisation; measured: 98 % of the paper system's, 100 % of the quadruple
    tank's), not by the interior point method: the fast path is the one taken, and the
    answers it gives are the ones the tests above compare with multiple shooting. From a
    cold start (no multipliers: nothing predicted active; where the unconstrained step
    leaves the box, the interior point method answers) it reaches multiple shooting's cold
    answer (1e-8)."""
    problem = _problem(name)
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    path = rq._sqp.generated
    assert path is not None
    starts = _warm_starts(problem, ms, 12)
    before = riccati.qp_counts(path)
    for x1, w0, lw0, lg0 in starts:
        assert rq._sqp.stage_wise(w0, x1, lw0, lg0)[1]
    active, interior = (a - b for a, b in zip(riccati.qp_counts(path), before, strict=True))
    assert active >= 12 and active >= 0.8 * (active + interior)
    x0 = starts[0][0]
    w, ok, *_ = rq._sqp.stage_wise(cold_guess(problem, x0), x0)
    w_ms, ok_ms, *_ = ms._sqp(cold_guess(problem, x0), x0)
    assert ok and ok_ms
    np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-8 * max(1.0, float(np.abs(w_ms).max())))


def test_complementarity_holds_at_its_answers() -> None:
    """An interior point QP leaves multipliers on inactive bounds; an answer counts only
    where each bound is met to within COMP_TOL or its multiplier is below it (sqpmethod's
    test does not look at this): checked here on every bound of 12 answers."""
    problem = _problem("quadruple_tank")
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    _, bounds = build_nlp(problem)
    active = 0
    for x1, w0, lw0, lg0 in _warm_starts(problem, ms, 12):
        w, ok, *_ = rq._sqp.stage_wise(w0, x1, lw0, lg0)
        assert ok
        lam = rq._sqp.lam_w
        upper = np.minimum(bounds["ubx"] - w, np.maximum(lam, 0.0))
        lower = np.minimum(w - bounds["lbx"], np.maximum(-lam, 0.0))
        assert upper.max() <= riccati.COMP_TOL and lower.max() <= riccati.COMP_TOL
        active += int(((bounds["ubx"] - w < 1e-9) | (w - bounds["lbx"] < 1e-9)).sum())
    assert active > 0  # the warm starts do reach bounds (inputs saturate)


@pytest.mark.parametrize("name", ["paper", "quadruple_tank"])
def test_its_answers_are_ipopts_from_a_cold_start(name: str) -> None:
    """A second formulation: IPOPT's cold-start solution at the same states has the same
    cost and inputs to 1e-6 (the bench's agreement test: IPOPT's interior point sits
    ~1e-7 off an active bound, 3e-8 of the cost on the paper's system)."""
    problem = _problem(name)
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    ref = IpoptSolver(problem, tol=1e-10, max_iter=200)
    nlp, _ = build_nlp(problem)
    cost = ca.Function("J", [nlp["x"], nlp["p"]], [nlp["f"]])
    for x1, w0, lw0, lg0 in _warm_starts(problem, ms, 6):
        sol = rq.solve(x1, _guess(problem, x1, w0, lw0, lg0))
        assert sol.success
        other = ref.solve(x1)
        assert other.success
        assert other.w is not None and sol.w is not None
        j_r, j_i = float(cost(sol.w, x1)), float(cost(other.w, x1))
        assert abs(j_r - j_i) <= 1e-6 * max(1.0, abs(j_i))
        np.testing.assert_allclose(sol.u, other.u, rtol=0, atol=1e-6)


def _guess(problem: Problem, x: Any, w0: Any, lw0: Any, lg0: Any) -> Solution:
    u, xs = problem.layout.split(w0, x)
    return Solution(u, xs, True, "guess", 0, 0.0, "shift", w=w0, lam_w=lw0, lam_g=lg0)


def test_closed_loops_agree_with_multiple_shooting() -> None:
    """Quadruple tank (4 states, 2 inputs, N = 20), 6 samples, every controller and
    scenario: the same statuses, NLP counts, steps and copies; costs to the solvers'
    tolerance. The worker picks the Riccati solver by itself (no condensed solver at this
    size) and runs its loop in C. A short run's workers: the multiple-shooting solver is
    CasADi's library one (its 1.2 MB of C is compiled only for runs of 500 samples)."""
    config = SYSTEMS / "quadruple_tank.yaml"
    fast = worker_for(config, samples=20)
    assert fast.plan[Role.CLOSED_LOOP].method is Method.SQP_STAGEWISE
    assert fast.plan[Role.FIRST].method is Method.SQP_STAGEWISE  # from the certificate
    assert fast.fast_loop is not None
    slow = worker_for(config, samples=20, riccati="off")
    assert slow.plan[Role.CLOSED_LOOP].method is Method.SQP
    assert slow.plan[Role.FIRST].method is Method.SQP
    (ta, sa), (tb, sb) = rows_of(fast, range(6)), rows_of(slow, range(6))
    for col in ("sample_id", "controller", "scenario", "status", "n_nlp", "n_steps", "copied"):
        assert ta[col].tolist() == tb[col].tolist(), col
    np.testing.assert_allclose(ta["cost"], tb["cost"], rtol=1e-8, atol=0)
    assert sa["nlp"].tolist() == sb["nlp"].tolist()
    assert len(ta) > 0 and set(ta["scenario"]) == {"nominal", "disturbed"}


def test_off_keeps_the_multiple_shooting_solver(tmp_path: Path) -> None:
    """``solver.sqp.riccati: off`` and ``compiled: off`` both keep multiple shooting."""
    config = SYSTEMS / "quadruple_tank.yaml"
    for options in ({"riccati": "off"}, {"compiled": "off"}):
        w = worker_for(config, samples=20, **options)
        assert w.plan[Role.CLOSED_LOOP].method is Method.SQP


def test_infinite_state_bounds() -> None:
    """Bounds that are infinite carry no slack or multiplier in the interior point QPs:
    with every upper and two lower state bounds removed, 8 of 8 warm solves converge to
    the multiple-shooting answers (1e-8)."""
    base = _problem("quadruple_tank")
    problem = dataclasses.replace(
        base,
        x_max=np.full(base.n, np.inf),
        x_min=np.r_[base.x_min[:2], -np.inf, -np.inf],
    )
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    assert rq.is_riccati
    for x1, w0, lw0, lg0 in _warm_starts(problem, ms, 8):
        w, ok, *_ = rq._sqp.stage_wise(w0, x1, lw0, lg0)
        assert ok
        w_ms, ok_ms, *_ = ms._sqp(w0, x1, lw0, lg0)
        assert ok_ms
        np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-8)


# The paper run's sample 2992 (classic, nominal): its states at steps 7 and 8. At step 8
# the NLP's first input is 8e-6 below its upper bound with a multiplier of ~0 (a
# degenerate bound).
PAPER_2992_X7 = [0.03305645770904507, -0.38281620271606787]
PAPER_2992_X8 = [0.02060124888016441, -0.31622893667355656]


def test_a_degenerate_bound_gets_the_nlps_answer() -> None:
    """At step 8 of sample 2992, warm-started as the closed loop starts it, the stage-wise
    solver converges by its own test to multiple shooting's answer (1e-9). Before: its
    interior point QPs left the input ~sqrt(mu) off the degenerate bound, every SQP
    iterate failed complementarity, and the stall confirmation (sqpmethod's test, which
    does not look at complementarity) accepted an input 1e-5 off; now the active-set QPs
    release the bound, and a stall is confirmed only where complementarity holds."""
    problem = _problem("paper")
    ms = SqpSolver(problem, compiled=False)
    rq = ms.riccati()
    x7, x8 = np.array(PAPER_2992_X7), np.array(PAPER_2992_X8)
    sol = ms.solve(x7)
    assert sol.success and sol.w is not None and sol.lam_w is not None and sol.lam_g is not None
    w0 = problem.layout.shift(sol.w, problem.step)
    lw0, lg0 = problem.layout.shift_duals(sol.lam_w, sol.lam_g)
    w_ms, ok_ms, *_ = ms._sqp(w0, x8, lw0, lg0)
    w, ok, status, *_ = rq._sqp.stage_wise(w0, x8, lw0, lg0)
    assert ok_ms and ok and status == "Solve_Succeeded"
    np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-9)
    assert problem.u_max[0] - w[0] > 1e-6  # the input is off its bound: u = 0.49999199


def test_a_stall_without_complementarity_is_not_confirmed() -> None:
    """The stage-wise solver's stall confirmation refuses an iterate whose bound has a
    multiplier but is not met (the one the degenerate bound above left), which the
    multiple-shooting solver's own confirmation, blind to complementarity, would take."""
    problem = _problem("paper")
    ms = SqpSolver(problem, compiled=False)
    check = riccati.ComplementaryStall(problem, ms._sqp)
    x8 = np.array(PAPER_2992_X8)
    sol = ms.solve(x8)
    assert sol.success and sol.w is not None and sol.lam_w is not None and sol.lam_g is not None
    g = np.asarray(ms._sqp.g, dtype=float).copy()
    assert check.complementary(sol.w, g, sol.lam_w, sol.lam_g)
    w = sol.w.copy()
    w[0] = problem.u_max[0] - 1.8e-5
    lam_w = sol.lam_w.copy()
    lam_w[0] = 2.6e-6  # an upper bound's multiplier, the bound 1.8e-5 away
    assert not check.complementary(w, g, lam_w, sol.lam_g)
    assert not check.confirms_stall(w, g, lam_w, sol.lam_g, np.zeros(2), x8)


def test_the_convex_quick_test_certifies_feasible_states() -> None:
    """The quick feasibility test's convex-Hessian SQP with stage-wise QPs (4-state
    systems, ``riccati.build_convex``) against the same test by multiple shooting, at 60
    states of the cart-pendulum's sampling box: every certificate it gives is one (its
    rollout meets X and T, and IPOPT on the OCP converges there), and it certifies at
    least 80 % of the states multiple shooting certifies (on 300 draws: 181 of 202; the
    others go to the phase-1 problem, no verdict changes)."""
    from satmpc_bench.feasibility.quick import SqpFeasibility, violation

    exp = resolve_terminal(load_config(SYSTEMS / "cart_pendulum.yaml"))[0]
    pb = problem_of(exp)
    plain = SqpFeasibility(pb, compiled=False)
    quick = SqpFeasibility(pb, compiled=True, stage_wise=True)
    assert quick.stage_wise and not plain.stage_wise
    reference = IpoptSolver(pb, tol=1e-10, max_iter=200)
    rng = np.random.default_rng(4)
    lo, hi = np.array(exp.sampling.box.x_min), np.array(exp.sampling.box.x_max)
    ours = theirs = 0
    for _ in range(60):
        x0 = lo + (hi - lo) * rng.random(pb.n)
        verdict, certificate, _ = quick.test(x0)
        theirs += plain.test(x0)[0] == "feasible"
        if verdict == "feasible":
            ours += 1
            assert certificate is not None
            np.testing.assert_array_equal(certificate.x[0], x0)
            assert violation(pb, certificate.x) <= quick.tol
            assert reference.solve(x0).success
    assert theirs >= 20 and ours >= 0.8 * theirs


@pytest.mark.parametrize("name", ["quadruple_tank", "van_de_vusse"])
def test_the_first_nlp_from_the_certificate_is_multiple_shootings(name: str) -> None:
    """The first NLP (which classifies the sample) by the stage-wise SQP from the quick
    test's certificate, as the worker solves it: at 12 certified states of the sampling
    box, converged, and its plan that of multiple shooting from the same start (w within
    1e-8 of the largest bound's magnitude where that converges too, as for the warm
    solves above); no bound weakly active in one and not in the other (the weak-bound
    rule sends those to IPOPT in both)."""
    from satmpc_bench.solvers.fallback import weakly_active

    worker = worker_for(SYSTEMS / f"{name}.yaml", samples=20)
    pb, quick = worker.problem, worker.decide.quick
    assert quick is not None and worker.plan[Role.FIRST].method is Method.SQP_STAGEWISE
    first = worker.first_solver.fast  # type: ignore[attr-defined]
    plain = SqpSolver(pb, tol=1e-10, max_iter=50)
    _, bounds = build_nlp(pb)
    scale = np.maximum(1.0, np.abs(np.r_[bounds["lbx"], bounds["ubx"]]).max())
    rng = np.random.default_rng(8)
    checked = 0
    while checked < 12:
        x0 = pb.box_min + (pb.box_max - pb.box_min) * rng.random(pb.n)
        verdict, certificate, _ = quick.test(x0)
        if verdict != "feasible":
            continue
        ours, theirs = first.solve(x0, certificate), plain.solve(x0, certificate)
        assert ours.success
        if theirs.success:
            assert ours.w is not None and theirs.w is not None
            np.testing.assert_allclose(ours.w, theirs.w, rtol=0, atol=1e-8 * scale)
            tol = 1e-6
            assert weakly_active(pb, ours, tol) == weakly_active(pb, theirs, tol)
            checked += 1
