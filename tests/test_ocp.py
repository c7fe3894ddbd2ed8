"""The OCP against the paper's reference point and an independent single-shooting NLP."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from satmpc_bench.core.problem import Problem
from satmpc_bench.solvers.ipopt import IpoptSolver

# Paper Fig. 3: at x0 = (1.004, -0.6015) IPOPT gives these 12 inputs (4 digits).
PAPER_X0 = np.array([1.004, -0.6015])
PAPER_U = [-0.5] * 5 + [-0.4161, -0.1426, 0.162, 0.4888, 0.5, 0.5, 0.5]


def test_paper_point(ipopt: IpoptSolver) -> None:
    sol = ipopt.solve(PAPER_X0)
    assert sol.success, sol.status
    # Printed to 4 decimals: half a unit in the last place, plus IPOPT's 1e-8 bound slack.
    np.testing.assert_allclose(sol.u.ravel(), PAPER_U, rtol=0, atol=5e-5 + 1e-8)
    np.testing.assert_array_equal(sol.x[0], PAPER_X0)


def _single_shooting(problem: Problem) -> ca.Function:
    """A second formulation: inputs only, states substituted (paper eq. (3))."""
    N = problem.horizon
    U = ca.SX.sym("U", N)
    p = ca.SX.sym("p", 2)
    x = p
    J = 0
    g = []
    for k in range(N):
        J += ca.bilin(ca.DM(problem.Q), x, x) + problem.R[0, 0] * U[k] ** 2
        x = ca.vertcat(*problem.model.map(ca.vertsplit(x), [U[k]]))
        g.append(x)
    J += ca.bilin(ca.DM(problem.P), x, x)
    g.append(ca.bilin(ca.DM(problem.P), x, x))
    nlp = {"x": U, "p": p, "f": J, "g": ca.vertcat(*g)}
    opts = {"print_time": False, "ipopt": {"tol": 1e-12, "print_level": 0, "sb": "yes"}}
    return ca.nlpsol("ss", "ipopt", nlp, opts)


@pytest.mark.parametrize(
    "x0", [(1.004, -0.6015), (-0.227, -0.111), (0.815, -1.972), (0.2, -0.1), (-0.9, 0.98)]
)
def test_matches_single_shooting(
    problem: Problem, ipopt: IpoptSolver, x0: tuple[float, float]
) -> None:
    x = np.array(x0)
    sol = ipopt.solve(x)
    assert sol.success, sol.status
    ss = _single_shooting(problem)
    N = problem.horizon
    lbg = np.r_[np.tile(problem.x_min, N), -np.inf]
    ubg = np.r_[np.tile(problem.x_max, N), problem.alpha]
    r = ss(x0=np.zeros(N), p=x, lbx=-0.5, ubx=0.5, lbg=lbg, ubg=ubg)
    assert ss.stats()["success"]
    np.testing.assert_allclose(sol.u.ravel(), np.asarray(r["x"]).ravel(), rtol=0, atol=1e-6)


def test_predicted_states_follow_the_dynamics(problem: Problem, ipopt: IpoptSolver) -> None:
    sol = ipopt.solve(PAPER_X0)
    for k in range(problem.horizon):
        np.testing.assert_allclose(
            sol.x[k + 1], problem.step(sol.x[k], sol.u[k]), rtol=0, atol=1e-9
        )
    assert sol.x[-1] @ problem.P @ sol.x[-1] <= problem.alpha + 1e-8


def test_infeasible_corner_is_reported_not_raised(ipopt: IpoptSolver) -> None:
    sol = ipopt.solve(np.array([2.0, 2.0]))
    assert not sol.success
    assert sol.status != "Solve_Succeeded"
    assert sol.seconds > 0
