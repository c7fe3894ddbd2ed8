"""The quick test's SQP in C with condensed QPs against CasADi's library ``sqpmethod``
(multiple-shooting QPs by DAQP) that it re-implements: the same iterates where they
converge, the same verdicts everywhere we look."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from satmpc_bench.config.models import load_config
from satmpc_bench.config.problem import problem_of
from satmpc_bench.core.problem import Problem, join_w
from satmpc_bench.feasibility import decider as feasibility
from satmpc_bench.feasibility import quick_sqp
from satmpc_bench.feasibility.decider import FeasibilityGrid, SqpFeasibility
from satmpc_bench.solvers.buffered import BufferedSqp
from tests.helpers import CONFIGS, two_inputs_config, worker_for

pytestmark = [
    pytest.mark.native,  # needs a C compiler: skipped without one
    pytest.mark.skipif(
        not quick_sqp.daqp_available(), reason="DAQP's headers do not ship with this CasADi"
    ),
]


def _library(problem: Problem) -> BufferedSqp:
    return BufferedSqp(
        problem, "ocp_feasibility", qp_max_iter=feasibility.QP_MAX_ITER, convex_hessian=True,
        tol_pr=1e-8, tol_du=1e-6, max_iter=15, **feasibility.DAQP_OPTIONS,
    )  # fmt: skip


def _verdicts_agree(problem: Problem, states: np.ndarray) -> int:
    """Verdict by verdict against the library solver; returns how many converged alike."""
    quick = SqpFeasibility(problem, compiled=True)
    assert quick.condensed
    library = SqpFeasibility(problem, compiled=False)
    assert not library.condensed and not library.compiled
    same_iterates = 0
    u0 = np.zeros((problem.horizon, problem.m))
    lib_sqp = _library(problem)
    for x in states:
        assert quick.test(x)[0] == library.test(x)[0], x
        w0 = join_w(u0, feasibility.rollout(problem, x, u0))
        w_lib, ok, *_ = lib_sqp(w0, x)
        if ok:
            assert quick._c is not None
            w_c, iters = quick._c(w0, x)
            np.testing.assert_allclose(w_c, w_lib, rtol=0, atol=1e-9)
            assert 0 <= iters <= 15
            same_iterates += 1
    return same_iterates


def test_paper_lattice_verdicts_and_iterates_equal_the_library(problem: Problem) -> None:
    lattice = FeasibilityGrid.lattice(problem.x_min, problem.x_max, 21)
    assert _verdicts_agree(problem, lattice) >= 40  # the feasible part converges


def test_two_inputs_verdicts_equal_the_library(tmp_path: Path) -> None:
    pb = problem_of(load_config(two_inputs_config(tmp_path)))
    rng = np.random.default_rng(5)
    states = pb.box_min + (pb.box_max - pb.box_min) * rng.random((150, pb.n))
    assert _verdicts_agree(pb, states) >= 10


def test_the_worker_uses_it_only_on_the_compiled_path(monkeypatch: pytest.MonkeyPatch) -> None:
    fast = worker_for(CONFIGS / "paper.yaml")
    assert fast.solvers["feasibility"] == "sqp, condensed QPs by DAQP (compiled C)"
    assert worker_for(CONFIGS / "paper.yaml", compiled="off").solvers["feasibility"] == (
        "sqp (CasADi library)"
    )
    monkeypatch.setattr(quick_sqp, "daqp_available", lambda: False)
    assert worker_for(CONFIGS / "paper.yaml").solvers["feasibility"] == "sqp (compiled C)"


def test_long_horizons_keep_the_sparse_solver() -> None:
    import dataclasses

    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    long = SqpFeasibility(dataclasses.replace(pb, horizon=24), compiled=True)
    assert not long.condensed and long.compiled and long.qp_solver == "qrqp"
