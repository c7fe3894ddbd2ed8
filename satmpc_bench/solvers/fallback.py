"""A fast solver with the reference behind it: where the fast one fails, IPOPT answers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import OCPSolver, Problem, Solution

# Retries before "infeasible" (feasibility.rescue.Rescue): x0, the failed solve, starts.
RescueFn = Callable[[FloatArray, Solution, Sequence[tuple[str, Solution | None]]], Solution]

# IPOPT leaves an active bound s = mu / z away: with its final mu ~ 1e-11, a bound whose
# multiplier z is below ~1e-5 ends more than 1e-6 away, i.e. unsaturated for the
# classification. An active-set SQP puts such an input exactly on the bound, so both
# answers are "converged" but classify differently. Flag them (with margin).
WEAK_MULTIPLIER = 1e-4


def weakly_active(problem: Problem, sol: Solution, sat_tol: float) -> bool:
    """An input within ``sat_tol`` of a bound whose multiplier is below WEAK_MULTIPLIER."""
    if sol.lam_w is None:
        return False
    lam_u = sol.lam_w[problem.layout.u_index].reshape(sol.u.shape)
    u = sol.u
    on_bound = (np.abs(u - problem.u_min) <= sat_tol) | (np.abs(u - problem.u_max) <= sat_tol)
    return bool(np.any(on_bound & (np.abs(lam_u) < WEAK_MULTIPLIER)))


def without_duals(guess: Solution) -> Solution:
    """The same primal warm start with no multipliers (the solver starts them at zero)."""
    return replace(guess, lam_w=None, lam_g=None)


def restarts(guess: Solution | None) -> bool:
    """Is a failed warm solve from ``guess`` tried once more, from its primal start alone?

    The shifted multipliers of the previous plan are a good start almost everywhere
    (a quarter less solver time) and a bad one in a few places: on van de Vusse's
    reactor near its operating point the Hessian they weight makes the second QP fail,
    sqpmethod stops with "Search_Direction_Becomes_Too_Small" after 2 iterations, and
    IPOPT answered (~20 ms). From the same primal start with zero multipliers the SQP
    converged in 3 iterations at each of 12 such solves (60 samples), to IPOPT's own
    cold-start answer (w within 3e-8 relative, cost 1e-13); on the cart-pendulum at 9 of
    20 (the other 11 stall again and IPOPT answers, as before). A converged restart is a
    KKT point to the same tolerances as any SQP answer.
    """
    return guess is not None and guess.lam_w is not None and guess.lam_g is not None


class FallbackSolver:
    """Try a fast solver; when it does not converge, the reference answers instead.

    A warm start that carried multipliers is first tried once more without them (see
    :func:`restarts`). The returned solution's ``seconds`` include every failed attempt,
    so timings stay honest.
    """

    def __init__(
        self,
        fast: OCPSolver,
        reference: OCPSolver,
        weak_bounds_of: tuple[Problem, float] | None = None,
        rescue: RescueFn | None = None,
    ) -> None:
        self.fast = fast
        self.rescue = rescue
        self.reference = reference
        # (problem, saturation tol): also ask the reference when a bound is weakly active.
        self.weak_bounds_of = weak_bounds_of
        self.name = f"{fast.name}+{reference.name}"

    def _weak(self, sol: Solution) -> bool:
        if self.weak_bounds_of is None:
            return False
        problem, sat_tol = self.weak_bounds_of
        return weakly_active(problem, sol, sat_tol)

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        sol = self.fast.solve(x0, guess)
        weak = self._weak(sol)
        if sol.success and not weak:
            return sol
        if not sol.success and restarts(guess):
            assert guess is not None
            again = self.fast.solve(x0, without_duals(guess))
            again = replace(again, seconds=again.seconds + sol.seconds)
            if again.success and not self._weak(again):
                return again
            sol = again
        ref = self.reference.solve(x0)
        out = Solution(
            ref.u,
            ref.x,
            ref.success,
            ref.status,
            ref.iterations,
            ref.seconds + sol.seconds,
            ref.solver,
            fallback=True,
        )
        if out.success or self.rescue is None:
            return out
        return self.rescue(x0, out, [("warm start", guess), ("fast iterate", sol)])


class RescuedSolver:
    """The reference with its retries before "infeasible" (``rescue``): where it fails,
    the answer is the retries'. What the baseline's every decision is, and the first
    solver where the first NLP is the reference's (``first: ipopt``): a state it fails on
    is rejected only after the retries, as the baseline rejects it."""

    def __init__(self, solver: OCPSolver, rescue: RescueFn) -> None:
        self.solver = solver
        self.rescue = rescue
        self.name = solver.name

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        sol = self.solver.solve(x0, guess)
        return sol if sol.success else self.rescue(x0, sol, [])


def with_retries(solver: OCPSolver, rescue: RescueFn | None) -> OCPSolver:
    """``solver`` with the retries where there are any (see :class:`RescuedSolver`)."""
    return solver if rescue is None else RescuedSolver(solver, rescue)
