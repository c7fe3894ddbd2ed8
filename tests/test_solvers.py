"""The fast closed-loop solver (SQP + qrqp, warm-started) against the IPOPT reference."""

from __future__ import annotations

import numpy as np
import pytest

from satmpc_bench.core.policies import saturation
from satmpc_bench.core.problem import Problem
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.solvers.fallback import FallbackSolver
from satmpc_bench.solvers.ipopt import IpoptSolver
from satmpc_bench.solvers.sqp import SqpSolver
from tests.helpers import STATES


@pytest.fixture(
    scope="module",
    params=[False, pytest.param(True, marks=pytest.mark.native)],
    ids=["library", "compiled"],
)
def sqp(problem: Problem, request: pytest.FixtureRequest) -> SqpSolver:
    """Both solver paths: CasADi's library sqpmethod and the same as compiled C."""
    solver = SqpSolver(problem, compiled=request.param)
    assert solver.compiled == request.param  # native tests skip where no compiler is found
    return solver


@pytest.mark.parametrize("x0", STATES)
def test_same_inputs_and_class(
    problem: Problem, ipopt: IpoptSolver, sqp: SqpSolver, x0: tuple[float, float]
) -> None:
    x = np.array(x0)
    ref = ipopt.solve(x)
    assert ref.success, ref.status
    # Cold start. (Warm-starting from the converged primal with zero multipliers can
    # end in "Search_Direction_Becomes_Too_Small": the fallback covers that case.)
    fast = sqp.solve(x)
    assert fast.success, fast.status
    # IPOPT stops 1e-8 inside/outside active bounds; inputs agree far below the 1e-6 class tol.
    np.testing.assert_allclose(fast.u, ref.u, rtol=0, atol=1e-6)
    lo, hi = problem.u_min, problem.u_max
    assert saturation(fast.u, lo, hi, 1e-6) == saturation(ref.u, lo, hi, 1e-6)


@pytest.mark.parametrize("controller", ["classic", "reuse"])
@pytest.mark.parametrize("x0", STATES[:5])
def test_closed_loop_nlp_counts_and_costs_agree(
    problem: Problem, ipopt: IpoptSolver, sqp: SqpSolver, x0: tuple[float, float], controller: str
) -> None:
    x = np.array(x0)
    first = ipopt.solve(x)
    assert first.success
    ref = closed_loop(problem, ipopt, x, controller, first=first)  # type: ignore[arg-type]
    fast = closed_loop(
        problem, FallbackSolver(sqp, ipopt), x, controller, first=first, warm_start=True
    )  # type: ignore[arg-type]
    assert ref.status == fast.status == "ok"
    assert (ref.n_nlp, ref.n_steps) == (fast.n_nlp, fast.n_steps)
    np.testing.assert_array_equal(ref.nlp, fast.nlp)
    assert fast.cost == pytest.approx(ref.cost, rel=1e-6)
    assert all(name == "sqp" for name in fast.solvers[1:])


def test_fallback_answers_when_the_fast_solver_fails(problem: Problem, ipopt: IpoptSolver) -> None:
    crippled = SqpSolver(problem, max_iter=1)  # cannot converge from a cold start
    x = np.array(STATES[0])
    assert not crippled.solve(x).success
    sol = FallbackSolver(crippled, ipopt).solve(x)
    ref = ipopt.solve(x)
    assert sol.success and sol.solver == "ipopt" and sol.fallback
    np.testing.assert_array_equal(sol.u, ref.u)
    assert sol.seconds > ref.seconds * 0.5


def test_infeasible_state_fails_in_both(problem: Problem, ipopt: IpoptSolver) -> None:
    x = np.array([2.0, 2.0])
    sol = FallbackSolver(SqpSolver(problem, max_iter=5), ipopt).solve(x)
    assert not sol.success
