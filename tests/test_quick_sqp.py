"""The quick test's SQP in C with condensed QPs against CasADi's library ``sqpmethod``
(multiple-shooting QPs by DAQP) that it re-implements: the same iterates where they
converge, the same verdicts everywhere we look."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.problem import Problem, join_w
from satmpc_bench.execution.plan import Method, Role
from satmpc_bench.feasibility import quick as feasibility
from satmpc_bench.feasibility import quick_sqp
from satmpc_bench.feasibility.lattice import FeasibilityGrid
from satmpc_bench.feasibility.quick import SqpFeasibility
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
    fast = worker_for(CONFIGS / "paper.yaml").plan[Role.FEASIBILITY]
    assert (fast.method, fast.compiled) == (Method.QUICK_CONDENSED, True)
    off = worker_for(CONFIGS / "paper.yaml", compiled="off").plan[Role.FEASIBILITY]
    assert (off.method, off.compiled) == (Method.SQP, False)
    monkeypatch.setattr(quick_sqp, "daqp_available", lambda: False)
    plain = worker_for(CONFIGS / "paper.yaml").plan[Role.FEASIBILITY]
    assert (plain.method, plain.compiled) == (Method.SQP, True)
    assert plain.passed_over == (Method.QUICK_CONDENSED,)  # planned, did not build


def test_long_horizons_keep_the_sparse_solver() -> None:
    import dataclasses

    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    long = SqpFeasibility(dataclasses.replace(pb, horizon=24), compiled=True)
    assert not long.condensed and long.compiled and long.qp_solver == "qrqp"


def _whole_equals_python(problem: Problem, states: np.ndarray) -> dict[str, int]:
    """The whole test in C against the Python around the same C SQP, state by state:
    the same verdict, and for a certificate the same inputs, states and iterations to
    the last bit (the first NLP starts from them)."""
    quick = SqpFeasibility(problem, compiled=True)
    assert quick.condensed and quick._whole  # its self-check passed
    seen: dict[str, int] = {}
    for x in states:
        verdict, sol, _ = quick.test(x)
        py_verdict, py_sol, _ = quick._test(x)
        assert verdict == py_verdict, x
        if sol is not None:
            assert py_sol is not None
            assert np.array_equal(sol.u, py_sol.u) and np.array_equal(sol.x, py_sol.x), x
            assert sol.iterations == py_sol.iterations
        seen[verdict] = seen.get(verdict, 0) + 1
    return seen


def test_the_whole_test_in_c_is_the_python_test_bit_for_bit(tmp_path: Path) -> None:
    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    seen = _whole_equals_python(pb, FeasibilityGrid.lattice(pb.x_min, pb.x_max, 21))
    assert seen.get("feasible", 0) > 20 and seen.get("infeasible", 0) > 100
    # two inputs (the layout's blocks hold two), and RK4 through a rational model
    two = problem_of(load_config(two_inputs_config(tmp_path)))
    rng = np.random.default_rng(11)
    states = two.box_min + (two.box_max - two.box_min) * rng.random((120, two.n))
    seen = _whole_equals_python(two, states)
    assert seen.get("feasible", 0) > 5 and seen.get("infeasible", 0) > 5
    cstr = problem_of(resolve_terminal(load_config(CONFIGS / "systems" / "cstr.yaml"))[0])
    states = cstr.box_min + (cstr.box_max - cstr.box_min) * rng.random((60, cstr.n))
    assert _whole_equals_python(cstr, states).get("feasible", 0) > 30


def test_a_whole_test_that_differs_from_python_is_not_used(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    # The bit-for-bit check guards the C path: a model map that rounds otherwise (here a
    # violation read one ulp off) must leave the test in Python, verdicts unchanged. (A
    # key of its own: the machine's cache remembers that the real library passed.)
    monkeypatch.setattr(
        quick_sqp.QuickSqp, "whole_check_key", property(lambda self: f"ulp-{tmp_path.name}")
    )
    pb = problem_of(load_config(CONFIGS / "paper.yaml"))
    real = quick_sqp.QuickSqp.test

    def off_by_an_ulp(self: quick_sqp.QuickSqp, x0: np.ndarray) -> tuple:  # type: ignore[type-arg]
        status, u, xs, iters, v = real(self, x0)
        return status, u, xs, iters, float(np.nextafter(v, np.inf))

    monkeypatch.setattr(quick_sqp.QuickSqp, "test", off_by_an_ulp)
    quick = SqpFeasibility(pb, compiled=True)
    assert quick.condensed and not quick._whole
    assert quick.test(np.array([1.004, -0.6015]))[0] == "feasible"
