"""Closed loops: Algorithm 1 with a scripted solver, and with IPOPT on the paper system."""

from __future__ import annotations

import numpy as np
import pytest

from satmpc_bench.core.policies import saturation
from satmpc_bench.core.problem import Problem, Solution
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.solvers.ipopt import IpoptSolver


class Scripted:
    """A fake solver returning a fixed input plan; optionally failing on call ``fail_at``."""

    name = "scripted"

    def __init__(self, plan: list[float], fail_at: int | None = None) -> None:
        self.plan = np.array(plan, dtype=float).reshape(-1, 1)
        self.calls = 0
        self.fail_at = fail_at

    def solve(self, x0: np.ndarray, guess: Solution | None = None) -> Solution:
        self.calls += 1
        x = np.tile(x0, (len(self.plan) + 1, 1))
        ok = self.fail_at is None or self.calls != self.fail_at
        return Solution(
            self.plan, x, ok, "ok" if ok else "Infeasible_Problem_Detected", 1, 0.001, self.name
        )


PLAN = [-0.5, -0.5, -0.5, 0.0, 0.0]
X_FAR = np.array([0.5, 0.5])  # with this plan: neither leaves X nor reaches T in 8 steps


def test_algorithm1_skips_the_predicted_saturated_steps(problem: Problem) -> None:
    c = closed_loop(problem, Scripted(PLAN), X_FAR, "classic", max_steps=6)
    r = closed_loop(problem, Scripted(PLAN), X_FAR, "reuse", max_steps=6)
    assert c.status == r.status == "max_steps"
    assert c.nlp.tolist() == [True] * 6
    assert r.nlp.tolist() == [True, False, False, True, True, True]
    assert (c.n_nlp, r.n_nlp) == (6, 4)
    np.testing.assert_array_equal(r.u[:3].ravel(), [-0.5, -0.5, -0.5])


def test_every_rule_reapplies_after_each_nlp(problem: Problem) -> None:
    r = closed_loop(problem, Scripted(PLAN), X_FAR, "reuse", max_steps=7, reuse_rule="every")
    assert r.nlp.tolist() == [True, False, False, True, False, False, True]


def test_whole_horizon_saturated_then_solves_again(problem: Problem) -> None:
    r = closed_loop(problem, Scripted([-0.5] * 3), X_FAR, "reuse", max_steps=5)
    assert r.nlp.tolist() == [True, False, False, True, True]


def test_start_in_terminal_set_costs_nothing(problem: Problem) -> None:
    s = Scripted(PLAN)
    for ctrl in ("classic", "reuse"):
        t = closed_loop(problem, s, np.array([0.01, 0.0]), ctrl)  # type: ignore[arg-type]
        assert (t.status, t.n_steps, t.n_nlp, t.cost) == ("ok", 0, 0, 0.0)
    assert s.calls == 0


def test_state_violation(problem: Problem) -> None:
    # x1+ = 1.99 + 0.199 + 0.1 (0.5 + 0.995) 0.5 > 2: leaves X after one step.
    t = closed_loop(problem, Scripted([0.5] * 5), np.array([1.99, 1.99]), "classic")
    assert (t.status, t.n_steps, t.n_nlp) == ("state_violation", 1, 1)


def test_failed_nlp_ends_as_infeasible_and_is_counted(problem: Problem) -> None:
    t = closed_loop(problem, Scripted(PLAN, fail_at=3), X_FAR, "classic", max_steps=10)
    assert (t.status, t.n_steps, t.n_nlp) == ("infeasible", 2, 3)
    assert t.detail == "Infeasible_Problem_Detected"


def test_disturbance_is_added_to_the_step(problem: Problem) -> None:
    w = np.full((3, 2), 0.01)
    t = closed_loop(problem, Scripted(PLAN), X_FAR, "classic", max_steps=3, disturbance=w)
    expected = problem.step(X_FAR, np.array([-0.5])) + 0.01
    np.testing.assert_allclose(t.x[1], expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("x0", [(0.2, -0.1), (-0.9, 0.98), (0.4165, -0.4299)])
def test_reuse_equals_classic_without_saturation(
    problem: Problem, ipopt: IpoptSolver, x0: tuple[float, float]
) -> None:
    x = np.array(x0)
    first = ipopt.solve(x)
    assert first.success, first.status
    assert saturation(first.u, problem.u_min, problem.u_max, 1e-6).run <= 1
    c = closed_loop(problem, ipopt, x, "classic")
    r = closed_loop(problem, ipopt, x, "reuse")
    assert c.status == "ok"
    for a, b in ((c.x, r.x), (c.u, r.u), (c.nlp, r.nlp)):
        np.testing.assert_array_equal(a, b)
    assert (c.cost, c.n_nlp) == (r.cost, r.n_nlp)


def test_paper_point_closed_loop(problem: Problem, ipopt: IpoptSolver) -> None:
    x = np.array([1.004, -0.6015])
    first = ipopt.solve(x)
    assert first.success
    c = closed_loop(problem, ipopt, x, "classic", first=first)
    r = closed_loop(problem, ipopt, x, "reuse", first=first)
    assert c.status == r.status == "ok"
    # Five predicted inputs at the lower bound: one NLP, four skipped, then classic NMPC.
    assert r.nlp[:6].tolist() == [True, False, False, False, False, True]
    assert r.n_nlp == r.nlp.sum() and c.n_nlp == c.n_steps
    assert r.n_nlp < c.n_nlp
    # Cost recomputed independently from the stored trajectory.
    for t in (c, r):
        manual = sum(
            float(t.x[k] @ problem.Q @ t.x[k] + t.u[k] @ problem.R @ t.u[k])
            for k in range(t.n_steps)
        )
        assert t.cost == pytest.approx(manual, rel=1e-12)
        assert problem.in_terminal_set(t.x[-1])
        assert not problem.in_terminal_set(t.x[-2])


def test_a_model_that_goes_nonfinite_ends_the_trajectory_with_a_status(problem: Problem) -> None:
    """NaN or a math domain error mid-run is a status for that trajectory, never a crash."""
    from dataclasses import replace

    from satmpc_bench.core.systems import Model
    from satmpc_bench.core.systems.user import user_system
    from tests.helpers import Replay

    s = user_system("blowup", ["x1", "x2"], ["u"], {}, ["x1 * 1e200", "sqrt(x2) - 2"], "discrete")
    broken = replace(problem, model=Model(s, {}), x_min=np.full(2, -np.inf),
                     x_max=np.full(2, np.inf))  # fmt: skip
    plan = np.zeros((problem.horizon, 1))
    t = closed_loop(broken, Replay(plan), np.array([1e150, 9.0]), "classic", max_steps=10)
    assert t.status == "nonfinite" and t.n_steps == 1  # x1 overflowed to inf after one step
    t = closed_loop(broken, Replay(plan), np.array([1.0, 1.0]), "classic", max_steps=10)
    assert t.status == "nonfinite" and "ValueError" in t.detail  # sqrt(-1) at step 2
