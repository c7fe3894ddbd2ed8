"""An NLP counts as infeasible only after retries: IPOPT's "infeasible" is a local verdict.

IPOPT from a cold start can report ``Infeasible_Problem_Detected`` (or run out of
iterations in its restoration phase) at a state where a feasible plan exists: on a stiff
model its local minimum of the constraint violation is not the global one. A verdict
backed by a feasible point beats it. So before any NLP counts as infeasible, in the fast
setup and in the baseline alike, :class:`Rescue`:

0. takes a proof as the verdict: a state outside the proven outer bound of F
   (:mod:`satmpc_bench.feasibility.outer`, where the run built one) is infeasible and
   nothing is retried;
1. solves the phase-1 (minimum-violation) problem (:class:`~satmpc_bench.feasibility.
   phase1.Phase1`, the same computation the fast path's feasibility decision uses, so
   both setups reach the same verdict by construction): a violation above its threshold
   is the verdict "infeasible", and no further solve is tried;
2. otherwise retries IPOPT from other starts, in order: the starts the caller has (the
   shifted previous plan in a closed loop; the fast solver's iterate), the phase-1
   solution (a point meeting every constraint), the rollout of the local LQR law clipped
   to U. The first that converges answers, and its ``retried_from`` names the start
   (``"phase-1 solution"``); its status is the solver's own.

Every second spent is added to the failed solve's time, so timings stay honest.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import OCPSolver, Problem, Solution, split_w
from satmpc_bench.core.systems.terminal import dlqr, linearise
from satmpc_bench.feasibility.outer import OuterSet
from satmpc_bench.feasibility.phase1 import Phase1


def lqr_gain(problem: Problem) -> FloatArray | None:
    """The discrete LQR gain of the linearisation at the operating point (u = -K x), or
    None where it has none (an uncontrollable linearisation: that start is skipped)."""
    try:
        A, B = linearise(problem.model)
        K: FloatArray = dlqr(A, B, problem.Q, problem.R)
    except (ValueError, np.linalg.LinAlgError, ArithmeticError):
        return None
    return K if np.all(np.isfinite(K)) else None


class Rescue:
    """Retries before "infeasible" (see the module docstring); one per worker."""

    def __init__(self, problem: Problem, reference: OCPSolver, phase1: Phase1) -> None:
        self.problem = problem
        self.reference = reference
        self.phase1 = phase1
        self.K = lqr_gain(problem)
        self.outer: OuterSet | None = None  # set per run (Worker.use_outer)

    def lqr_start(self, x0: FloatArray) -> Solution | None:
        """The closed loop of u = -K x clipped to U, predicted over the horizon."""
        if self.K is None:
            return None
        pb = self.problem
        xs = np.full((pb.horizon + 1, pb.n), np.nan)
        us = np.zeros((pb.horizon, pb.m))
        xs[0] = x0
        with np.errstate(all="ignore"):
            for k in range(pb.horizon):
                us[k] = np.clip(-self.K @ xs[k], pb.u_min, pb.u_max)
                try:
                    xs[k + 1] = pb.step(xs[k], us[k])
                except (OverflowError, ValueError, ZeroDivisionError):
                    break
        if not np.all(np.isfinite(xs)):
            return None
        return Solution(us, xs, True, "guess", 0, 0.0, "lqr")

    def __call__(
        self, x0: FloatArray, failed: Solution, starts: Sequence[tuple[str, Solution | None]] = ()
    ) -> Solution:
        """``failed`` itself when it converged or was rescued before; else the first retry
        that converges, or ``failed`` (marked rescued) with the retries' time added."""
        if failed.success or failed.rescued:
            return failed
        x0 = np.asarray(x0, dtype=float)
        if self.outer is not None and self.outer.excludes(x0):
            return replace(failed, rescued=True)  # proven infeasible: nothing to retry
        spent = 0.0
        value, w, seconds = self.phase1.solve_at(x0)
        spent += seconds
        if value <= self.phase1.infeasible_above and w is not None:
            u, x = split_w(self.problem, w, x0)
            point = Solution(u, x, True, "guess", 0, 0.0, "phase1", w=w)
            candidates = [*starts, ("phase-1 solution", point), ("LQR rollout", self.lqr_start(x0))]
            for name, guess in candidates:
                if guess is None or not np.all(np.isfinite(guess.u)):
                    continue
                sol = self.reference.solve(x0, guess)
                spent += sol.seconds
                if sol.success:
                    return replace(
                        sol,
                        retried_from=name,
                        seconds=failed.seconds + spent,
                        fallback=failed.fallback or sol.fallback,
                        rescued=True,
                    )
        return replace(failed, seconds=failed.seconds + spent, rescued=True)
