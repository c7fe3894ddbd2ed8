"""The condensed closed-loop solver (single shooting + DAQP, multiple shooting where it
does not converge) against the multiple-shooting solver it stands in for."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from satmpc_bench.core.problem import Problem
from satmpc_bench.execution.plan import Method, Role
from satmpc_bench.execution.worker import Worker
from satmpc_bench.solvers import condensed
from satmpc_bench.solvers.nlp import build_nlp
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import CONFIGS, library_sqpmethod, rows_of, two_inputs_config, worker_for

pytestmark = [
    pytest.mark.native,  # needs a C compiler: skipped without one
    pytest.mark.skipif(
        not condensed.daqp_available(), reason="DAQP's headers do not ship with this CasADi"
    ),
]


def _warm_starts(problem: Problem, ms: SqpSolver, count: int) -> list[tuple[Any, ...]]:
    """(x, w0, lam_w0, lam_g0): the shifted multiple-shooting solution one step later, at
    a perturbed next state, as the closed loop warm-starts (from random feasible x0), where
    the multiple-shooting solver converges from it."""
    rng = np.random.default_rng(7)
    layout = problem.layout
    out = []
    while len(out) < count:
        x0 = problem.box_min + (problem.box_max - problem.box_min) * rng.random(problem.n)
        sol = ms.solve(x0)
        if not sol.success:
            continue
        assert sol.w is not None and sol.lam_w is not None and sol.lam_g is not None
        x1 = sol.x[1] + rng.uniform(-0.01, 0.01, problem.n)
        w0 = layout.shift(sol.w, problem.step)
        lam_w0, lam_g0 = layout.shift_duals(sol.lam_w, sol.lam_g)
        if ms._sqp(w0, x1, lam_w0, lam_g0)[1]:  # x1 may have left the feasible set
            out.append((x1, w0, lam_w0, lam_g0))
    return out


@pytest.mark.parametrize(
    "system", ["paper", pytest.param("two inputs", marks=pytest.mark.slow)]
)  # (budget)
def test_closed_loops_agree_with_multiple_shooting(system: str, tmp_path: Path) -> None:
    """Every controller and scenario of 12 samples: the same statuses, NLP counts, steps
    and copies; costs and applied inputs to the solvers' tolerance."""
    config = CONFIGS / "paper.yaml" if system == "paper" else two_inputs_config(tmp_path)
    fast = worker_for(config, riccati="off")  # (the stage-wise solver comes first)
    assert fast.plan[Role.CLOSED_LOOP].method is Method.SQP_CONDENSED
    # A cold start (the first NLP, which classifies the sample) stays multiple shooting.
    assert (fast.plan[Role.FIRST].method, fast.plan[Role.FIRST].compiled) == (Method.SQP, True)
    slow = worker_for(config, condensed="off", riccati="off")
    cl = slow.plan[Role.CLOSED_LOOP]
    assert (cl.method, cl.compiled, cl.candidates) == (Method.SQP, True, (Method.SQP,))
    (ta, sa), (tb, sb) = rows_of(fast, range(12)), rows_of(slow, range(12))
    for col in ("sample_id", "controller", "scenario", "status", "n_nlp", "n_steps", "copied"):
        assert ta[col].tolist() == tb[col].tolist(), col
    np.testing.assert_allclose(ta["cost"], tb["cost"], rtol=1e-8, atol=0)
    assert sa["nlp"].tolist() == sb["nlp"].tolist()
    # Applied inputs to the SQP's tolerance; where one side asked IPOPT at some step (the
    # condensed SQP converges where multiple shooting did not: seen on the two-input
    # system), to IPOPT's (its interior point sits ~1e-7 from the bound).
    keys = ["sample_id", "controller", "scenario"]
    same_solver = ta["n_fallback"].to_numpy() == tb["n_fallback"].to_numpy()
    exact = set(map(tuple, ta.loc[same_solver, keys].to_numpy().tolist()))
    for (i, c, sc, u), u_ms in zip(sa[[*keys, "u"]].to_numpy().tolist(), sb["u"], strict=True):
        if u is None:
            assert u_ms is None
            continue
        atol = 1e-8 if (i, c, sc) in exact else 1e-6
        np.testing.assert_allclose(u, u_ms, rtol=0, atol=atol)
    assert same_solver.mean() > 0.9
    assert len(ta) > 0 and set(ta["scenario"]) == {"nominal", "disturbed"}


def test_its_answer_passes_the_multiple_shooting_libraries_own_test(problem: Problem) -> None:
    """Handed to CasADi's library sqpmethod (multiple shooting) as the start, with its
    multipliers, the condensed answer is accepted before any iteration: the layout, the
    dynamics' multipliers from the adjoint recursion and the bound multipliers all fit."""
    ms = SqpSolver(problem, compiled=True)
    cs = ms.condensed()
    assert cs.is_condensed and cs is not ms
    nlp, bounds = build_nlp(problem)
    library = library_sqpmethod(nlp)
    starts = _warm_starts(problem, ms, 20)
    own = 0  # answers of the condensed branch (the fallback's are the same bits as ms)
    for x1, w0, lw0, lg0 in starts:
        w, ok, *_ = cs._sqp(w0, x1, lw0, lg0)
        assert ok
        lam_w, lam_g = cs._sqp.lam_w.copy(), cs._sqp.lam_g.copy()
        res = library(x0=w, p=x1, lam_x0=lam_w, lam_g0=lam_g, **bounds)
        stats = library.stats()
        assert stats["success"] and stats["iter_count"] == 0
        np.testing.assert_array_equal(np.asarray(res["x"]).ravel(), w)
        # and it is the multiple-shooting solver's own answer from the same start
        w_ms, ok_ms, *_ = ms._sqp(w0, x1, lw0, lg0)
        assert ok_ms
        np.testing.assert_allclose(w, w_ms, rtol=0, atol=1e-8)
        own += int(not np.array_equal(w, w_ms))
    assert own >= 15


def test_where_it_does_not_converge_the_multiple_shooting_solver_answers(
    problem: Problem,
) -> None:
    """With one condensed iteration allowed (too few from a shifted start), the function
    returns the multiple-shooting solver's answer from the same start, to the bit."""
    ms = SqpSolver(problem, compiled=True)
    capped = condensed.build(problem, ms._sqp, tol=1e-10, max_iter=1)
    assert capped is not None
    redone = 0
    for x1, w0, lw0, lg0 in _warm_starts(problem, ms, 10):
        w, ok, *_ = capped(w0, x1, lw0, lg0)
        w_ms, ok_ms, *_ = ms._sqp(w0, x1, lw0, lg0)
        assert ok == ok_ms
        assert np.array_equal(w, w_ms) or np.allclose(w, w_ms, rtol=0, atol=1e-8)
        redone += int(np.array_equal(w, w_ms) and np.array_equal(capped.lam_g, ms._sqp.lam_g))
    assert redone > 0  # the multiple-shooting branch did run


def test_without_daqp_no_condensed_solver_is_built(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(condensed, "daqp_available", lambda: False)
    worker: Worker = worker_for(CONFIGS / "paper.yaml", riccati="off")
    cl = worker.plan[Role.CLOSED_LOOP]
    assert (cl.method, cl.compiled, cl.passed_over) == (Method.SQP, True, (Method.SQP_CONDENSED,))
    assert worker.fast_loop is not None  # the C loop around the multiple-shooting solver
    assert worker.plan.compiled_loop
    # The stage-wise solver needs no DAQP: without it, it runs the closed loop by default.
    worker = worker_for(CONFIGS / "paper.yaml")
    assert worker.plan[Role.CLOSED_LOOP].method is Method.SQP_STAGEWISE
    assert worker.fast_loop is not None
