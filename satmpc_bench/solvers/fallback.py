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
    IPOPT answered. From the same primal start with zero multipliers the SQP
    converged in 3 iterations at each of 12 such solves (60 samples), to IPOPT's own
    cold-start answer (w within 3e-8 relative, cost 1e-13); on the cart-pendulum at 9 of
    20 (the other 11 stall again and IPOPT answers, as before). A converged restart is a
    KKT point to the same tolerances as any SQP answer.
    """
    return guess is not None and guess.lam_w is not None and guess.lam_g is not None


Start = tuple[str, "Solution | None"]  # a named start for the retries


def answer_failed(
    x0: FloatArray,
    failed: Solution,
    *,
    reference: OCPSolver | None,
    tries: Sequence[tuple[OCPSolver, Solution | None]] = (),
    rescue: RescueFn | None = None,
    starts: Sequence[Start] = (),
    iterate_start: str | None = None,
    accepts: Callable[[Solution], bool] | None = None,
) -> Solution:
    """The one fallback cascade: what answers an NLP its solver did not converge on.

    Every path calls it (the Python closed loop, the compiled loop's hand-back, the
    first NLP, the feasibility decisions' reference), in this order:

    1. each of ``tries`` (a solver and its start), in order: the first answer
       ``accepts`` takes (default: converged) is the answer;
    2. the ``reference`` from its cold start (None: ``failed`` is the reference's
       answer already); its answer is marked ``fallback``;
    3. where it did not converge, ``rescue``: its retries from ``starts``, then, where
       ``iterate_start`` names it, from the last failed attempt's iterate
       (:mod:`satmpc_bench.feasibility.rescue` adds the phase-1 solution and the LQR
       rollout, and records the start that answered in ``retried_from``).

    The answer's ``seconds`` include every failed attempt's, ``failed``'s too, so
    timings stay honest.
    """
    ok = accepts or (lambda sol: sol.success)
    spent = failed.seconds
    last = failed
    for solver, start in tries:
        again = solver.solve(x0, start)
        spent += again.seconds
        if ok(again):
            return replace(again, seconds=spent)
        last = again
    if reference is None:
        ref = failed
    else:
        got = reference.solve(x0)
        ref = Solution(got.u, got.x, got.success, got.status, got.iterations,
                       got.seconds + spent, got.solver, fallback=True)  # fmt: skip
    if ref.success or rescue is None:
        return ref
    more = [*starts, *([(iterate_start, last)] if iterate_start is not None else [])]
    return rescue(x0, ref, more)


class FallbackSolver:
    """Try a fast solver; when it does not converge, the cascade answers
    (:func:`answer_failed`): a warm start that carried multipliers is first tried once
    more without them (see :func:`restarts`), then the reference, then its retries from
    the warm start and the fast solver's last iterate.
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

    def _accepts(self, sol: Solution) -> bool:
        if not sol.success:
            return False
        if self.weak_bounds_of is None:
            return True
        problem, sat_tol = self.weak_bounds_of
        return not weakly_active(problem, sol, sat_tol)

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        sol = self.fast.solve(x0, guess)
        if self._accepts(sol):
            return sol
        tries: list[tuple[OCPSolver, Solution | None]] = []
        if not sol.success and restarts(guess):
            assert guess is not None
            tries.append((self.fast, without_duals(guess)))
        return answer_failed(
            x0, sol, reference=self.reference, tries=tries, rescue=self.rescue,
            starts=[("warm start", guess)], iterate_start="fast iterate",
            accepts=self._accepts,
        )  # fmt: skip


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
        return sol if sol.success else answer_failed(x0, sol, reference=None, rescue=self.rescue)


def with_retries(solver: OCPSolver, rescue: RescueFn | None) -> OCPSolver:
    """``solver`` with the retries where there are any (see :class:`RescuedSolver`)."""
    return solver if rescue is None else RescuedSolver(solver, rescue)
