"""Retries before "infeasible": where IPOPT from a cold start fails at a feasible state,
a retry finds a plan, and the plan is checked independently (rolled out, it meets every
constraint); a state the phase-1 problem leaves violated is infeasible without retries.

The stiff model is ``tests/data/exothermic.yaml`` (an exothermic CSTR at its unstable
steady state), where 9 of 100 first NLPs needed a retry in the baseline.
"""

from __future__ import annotations

import numpy as np
import pytest

from satmpc_bench.config.problem import problem_of, resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.problem import Problem, Solution
from satmpc_bench.execution.plan import resolve_solver
from satmpc_bench.feasibility.phase1 import Phase1
from satmpc_bench.feasibility.quick import rollout, violation
from satmpc_bench.feasibility.rescue import Rescue
from satmpc_bench.simulation.closed_loop import closed_loop
from satmpc_bench.solvers.ipopt import IpoptSolver
from tests.helpers import ROOT

# Sample 80 of the model's seed: IPOPT's cold start ends "infeasible", the LQR rollout
# start converges (found by a baseline run of the config).
STATE = np.array([0.32915097, 6.46806722])


@pytest.fixture(scope="module")
def stiff() -> Problem:
    exp = resolve_terminal(load_config(ROOT / "tests/data/exothermic.yaml"))[0]
    return problem_of(resolve_solver(exp)[0])


def test_a_cold_failure_is_rescued_with_a_checked_plan(stiff: Problem) -> None:
    ipopt = IpoptSolver(stiff)
    cold = ipopt.solve(STATE)
    assert not cold.success  # the premise: IPOPT's cold start calls it infeasible
    rescue = Rescue(stiff, ipopt, Phase1(stiff))
    sol = rescue(STATE, cold)
    assert sol.success and sol.rescued
    assert sol.retried_from in ("phase-1 solution", "LQR rollout")
    assert "retry" not in sol.status  # the solver's own status; the start is a field
    assert sol.seconds > cold.seconds  # the retries' time is counted
    # Independent check: the plan's inputs, applied open loop, meet X and T.
    u = np.clip(sol.u, stiff.u_min, stiff.u_max)
    assert violation(stiff, rollout(stiff, STATE, u)) <= 1e-6


def test_phase1_violation_means_no_retry(problem: Problem) -> None:
    ipopt = IpoptSolver(problem)
    x = np.array([1.9, 1.9])  # far outside the paper's feasible set
    cold = ipopt.solve(x)
    assert not cold.success
    calls = []

    class Counting:
        name = "ipopt"

        def solve(self, x0: np.ndarray, guess: Solution | None = None) -> Solution:
            calls.append(guess)
            return ipopt.solve(x0, guess)

    sol = Rescue(problem, Counting(), Phase1(problem))(x, cold)
    assert not sol.success and sol.rescued
    assert calls == []  # the phase-1 problem's violation decided: no IPOPT retry


def test_a_closed_loop_keeps_going_after_a_rescued_nlp(stiff: Problem) -> None:
    ipopt = IpoptSolver(stiff)
    rescue = Rescue(stiff, ipopt, Phase1(stiff))
    first = rescue(STATE, ipopt.solve(STATE))
    plain = closed_loop(stiff, ipopt, STATE, "classic", first=first)
    kept = closed_loop(stiff, ipopt, STATE, "classic", first=first, rescue=rescue)
    # Without retries the 4th cold solve reports Infeasible_Problem_Detected; with them
    # the shifted plan answers and the loop reaches T (as the warm-started SQP does).
    assert plain.status == "infeasible" and plain.n_nlp == 4
    assert kept.status == "ok" and kept.n_nlp > 4
    assert (4, "shifted plan") in kept.retried and kept.detail == ""
    assert problem_terminal(stiff, kept.x[-1])


def problem_terminal(pb: Problem, x: np.ndarray) -> bool:
    return bool(x @ pb.P @ x <= pb.alpha + 1e-9)


def test_a_proven_infeasible_state_is_not_retried(problem: Problem) -> None:
    from satmpc_bench.feasibility.outer import build_outer

    ipopt = IpoptSolver(problem)
    x = np.array([1.9, 1.9])
    cold = ipopt.solve(x)

    class NoPhase1(Phase1):
        def solve_at(self, x0: np.ndarray) -> tuple[float, np.ndarray | None, float]:
            raise AssertionError("phase-1 solved at a state the outer bound rules out")

    rescue = Rescue(problem, ipopt, NoPhase1(problem))
    rescue.outer = build_outer(problem)
    assert rescue.outer.excludes(x)
    sol = rescue(x, cold)
    assert not sol.success and sol.rescued and sol.seconds == cold.seconds
