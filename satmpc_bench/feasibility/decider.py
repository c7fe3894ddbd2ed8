"""Is a drawn initial state feasible? Every feasibility decision has its home here.

Rejection sampling asks this for every draw; the baseline asks IPOPT on the OCP. The
fast path decides with the same verdicts:

- **feasible** only with a certificate: a quick convex-Hessian SQP whose inputs, rolled
  out open loop, meet every constraint (:class:`SqpFeasibility`); the sample's first NLP
  is then solved from that certificate;
- **infeasible**, in any dimension, only when the minimum-violation (phase-1) problem,
  solved by IPOPT, leaves a violation no OCP solver could call feasible
  (:class:`Phase1`), which is what IPOPT's own infeasibility verdict rests on;
- **infeasible** without a solve where a proven outer bound of the feasible set
  (:mod:`satmpc_bench.feasibility.outer`, built once per run) rules the state out;
- with 2 states, a lattice decided once (:class:`FeasibilityGrid`) answers draws whose
  whole neighbourhood agrees; lattice points an interval bound on the reachable states
  rules out (:mod:`satmpc_bench.feasibility.reach`) are infeasible without a solve;
- where neither bounds the draws (beyond 3 states) and that interval bound rules out a
  good share of the sampling box (a small F in a large box: a user's model), each batch
  of draws is bounded first, and the draws it rules out are infeasible without a solve;
- anything unsure goes to IPOPT on the OCP (the reference).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import OCPSolver, Problem, Solution
from satmpc_bench.feasibility import reach as reach_module
from satmpc_bench.feasibility.lattice import FeasibilityGrid
from satmpc_bench.feasibility.outer import OuterSet
from satmpc_bench.feasibility.phase1 import PHASE1_CONFIRM_BELOW, Phase1
from satmpc_bench.feasibility.quick import SqpFeasibility
from satmpc_bench.feasibility.reach import ReachBound
from satmpc_bench.native.cache import (
    CASADI_VERSION,
    fingerprint,
)
from satmpc_bench.solvers.fallback import RescueFn, with_retries
from satmpc_bench.solvers.nlp import map_function
from satmpc_bench.storage.memo import remembered

# The interval bound screens draws where, at REACH_PROBE_STATES seeded states of the
# sampling box, it rules out at least this share (measured once per machine and problem).
# One call costs about the same whatever the batch (Python over the model's
# instructions), against a phase-1 solve per infeasible draw: it pays where most draws
# are far from F. Measured on a textbook 4-state model (two masses, a cubic spring; F
# ~0.5 % of its box): 48 % of the draws ruled out; on the library's 4-state systems,
# whose F fills most of the box, none, so no screen (docs/performance-log.md,
# "REACH_SCREEN_SHARE").
REACH_SCREEN_SHARE = 0.25
REACH_PROBE_STATES = 256


def reach_screens(problem: Problem, bound: ReachBound | None = None) -> bool:
    """Does the interval bound on the reachable states (``bound``, built here if not
    given) rule out REACH_SCREEN_SHARE of the sampling box, at REACH_PROBE_STATES seeded
    states? (Once per machine and problem: storage.memo.)"""
    pb = problem
    arrays = (pb.x_min, pb.x_max, pb.u_min, pb.u_max, pb.box_min, pb.box_max, pb.P)
    key = fingerprint(
        map_function(pb).serialize(),
        repr((pb.horizon, float(pb.alpha), REACH_PROBE_STATES)),
        *(np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays),
        Path(reach_module.__file__ or "").read_bytes(),
        f"{CASADI_VERSION} {np.__version__}",
    )

    def compute() -> dict[str, Any]:
        rng = np.random.default_rng(0)
        states = pb.box_min + (pb.box_max - pb.box_min) * rng.random((REACH_PROBE_STATES, pb.n))
        reach = bound if bound is not None else ReachBound(pb)
        return {"share": float(reach.infeasible(states).mean())}

    return float(remembered("reach-screen", key, compute)[0]["share"]) >= REACH_SCREEN_SHARE


class Route(StrEnum):
    """Which test decided a draw (stored per decision in the samples table, counted and
    timed per route in the report: where a model's sampling time goes)."""

    SCREEN = "screen"  # a batch screen: the outer bound, the lattice, the interval bound
    PROOF = "proof"  # outside the proven outer bound of F
    GRID = "grid"  # a lattice cell trusted infeasible
    GRID_FIRST = "grid+first"  # a trusted feasible cell: the first NLP from a cold start
    CELL_FIRST = "cell+first"  # the own cell's corners feasible: the same
    CERTIFICATE = "certificate"  # the quick test's certificate, then the first NLP
    COLD_FIRST = "cold+first"  # no certificate: the first NLP's SQP from the cold start
    QUICK_TEST = "quick test"  # the quick test's "infeasible", the lattice silent
    PHASE1 = "phase1"  # the minimum violation above its threshold
    PHASE1_REFERENCE = "phase1+reference"  # a small violation: the baseline's verdict
    PHASE1_FIRST = "phase1+first"  # feasible by phase 1: the first NLP from its plan
    REFERENCE = "reference"  # IPOPT on the OCP, then its retries (the baseline)


def plan_objective(problem: Problem, sol: Solution) -> float:
    """The OCP's objective at a solution's plan: sum x'Qx + u'Ru over the horizon plus
    x(N)'Px(N), on its own predicted states."""
    return problem.objective(sol.x, sol.u)


@dataclass(frozen=True)
class Decision:
    """A feasibility decision at one state; ``solution`` is the first NLP when known."""

    feasible: bool
    seconds: float
    solution: Solution | None = None
    how: str = Route.REFERENCE  # which test decided (a Route)


class Decider:
    """The feasibility decision for one worker: quick test, grid, phase-1, reference.

    With ``method: ipopt`` the reference solve is the decision (the baseline). With
    ``method: sqp`` a draw is decided by the first of these that answers (``how`` of the
    Decision in brackets):

    1. outside the proven outer bound of F: infeasible (``proof``);
    2. a lattice cell trusted infeasible: infeasible (``grid``);
    3. a cell trusted feasible, or (near F's edge) a cell whose own corners are feasible,
       with ``first: sqp``: the first NLP from the cold start; converged is a
       certificate, else the reference decides (``grid+first``, ``cell+first``);
    4. the quick test certifies it: the first NLP from the certificate, which must
       converge (SQP, else IPOPT) or the state is rejected after all (``certificate``);
       with ``attempt``, the first NLP's SQP from the cold start too, whose answer
       counts where its objective is lower (several local optima);
    5. with a lattice: the quick test's "infeasible" where the lattice has no verdict
       (``quick test``); without a phase-1 problem, the reference otherwise; without a
       lattice, with a phase-1 problem and ``attempt`` (the plan's ``first`` fallback of
       the feasibility role): the first NLP's SQP from the cold start; converged is a
       certificate (``cold+first``);
    6. the phase-1 problem: a violation above its threshold (and above
       PHASE1_CONFIRM_BELOW) is infeasible (``phase1``); a smaller one, a possible local
       miss, goes to the reference, then its retries (``phase1+reference``); within the
       threshold, with ``attempt``, the first NLP's SQP from the phase-1 plan first: a
       certificate where it converges (``phase1+first``);
    7. without a phase-1 problem: the quick test's "infeasible" (``quick test``), else
       the reference (``reference``).

    The phase-1 problem comes before the reference at step 6: a state the quick test
    calls unsure is mostly infeasible, where IPOPT on the OCP takes long to fail and
    its retries ask the phase-1 problem anyway; the paper's run is identical either way.
    """

    def __init__(
        self,
        problem: Problem,
        reference: OCPSolver,
        first: OCPSolver,
        quick: SqpFeasibility | None,
        phase1: Phase1 | None,
        warm_first: bool = True,
        rescue: RescueFn | None = None,
        attempt: Callable[[FloatArray, FloatArray | None], Solution] | None = None,
    ) -> None:
        self.problem = problem
        # Start the first NLP from the certificate (SQP), or cold as the baseline does
        # (IPOPT: with several local optima the start decides which one is found).
        self.warm_first = warm_first
        self.reference = reference
        # The baseline's verdict on a state: the reference, then its retries before
        # "infeasible" (feasibility.rescue).
        self._verdict = with_retries(reference, rescue)
        self.first = first
        self.quick = quick
        self.phase1 = phase1
        # The first NLP's SQP alone from the cold start, tried where the quick test does
        # not certify a state and no lattice answers (the class docstring, step 5).
        self.attempt = attempt
        self.grid: FeasibilityGrid | None = None
        self.outer: OuterSet | None = None
        self._outer_data: object = None
        self._reach: ReachBound | None = None  # built with the first lattice row
        self._reach_screens: bool | None = None  # does it screen draws? (asked once)

    def use_outer(self, data: dict[str, Any] | None) -> None:
        """The proven outer bound of F to rule draws out with (plain data, every chunk
        brings it; an unchanged one is kept)."""
        if data is None:
            self.outer = None
        elif data != self._outer_data:  # (a comparison, against a rebuild)
            self.outer = OuterSet.from_data(data)
        self._outer_data = data

    def use_grid(self, values: list[list[bool | None]] | None) -> None:
        """The lattice to trust; every chunk brings it, so an unchanged one is kept (its
        per-cell answers take a while to derive)."""
        if values is None:
            self.grid = None
            return
        array = np.array(values, dtype=float)
        old = self.grid
        if old is not None and np.array_equal(old.values, array, equal_nan=True):
            return
        self.grid = FeasibilityGrid(self.problem.x_min, self.problem.x_max, array)

    def lattice_row(
        self, points: Sequence[Sequence[float]], ruled_out: Sequence[bool] | None = None
    ) -> list[bool]:
        """The quick test at lattice points (for the grid), the reference where unsure;
        points the reachability bound rules out (most of them, far from F) need neither.

        ``ruled_out``: the bound's answer at these points where the caller has it (the
        driver bounds the whole lattice at once: its interval program costs about as much
        for 3721 points as for the 61 of one row), else computed here."""
        assert self.quick is not None
        if ruled_out is None:
            if self._reach is None:
                self._reach = ReachBound(self.problem)
            ruled_out = self._reach.infeasible(np.array(points, dtype=float)).tolist()
        out = []
        for x, infeasible in zip(points, ruled_out, strict=True):
            xa = np.array(x, dtype=float)
            if infeasible or (self.outer is not None and self.outer.excludes(xa)):
                out.append(False)
                continue
            verdict = self.quick.test(xa)[0]
            if verdict == "unsure":
                out.append(self.reference.solve(xa).success)
            else:
                out.append(verdict == "feasible")
        return out

    def _reference(self, x0: FloatArray, t0: float, how: str = Route.REFERENCE) -> Decision:
        sol = self._verdict.solve(x0)
        return Decision(sol.success, time.perf_counter() - t0, sol if sol.success else None, how)

    def _first(self, x0: FloatArray, guess: Solution | None, spent: float, how: str) -> Decision:
        """The first NLP at a state found feasible (the first solver brings its retries
        before "infeasible": ``solvers.fallback.with_retries`` or FallbackSolver's)."""
        sol = self.first.solve(x0, guess)
        if how == Route.CERTIFICATE and sol.success and self.attempt is not None:
            # A second start for the first NLP, which classifies the sample: the SQP from
            # the cold start. Where it converges to a lower objective, the OCP has
            # several local optima and the certificate's start found the worse one.
            # (Its time is the first NLP's: ``seconds`` counts every solve of it.)
            cold = self.attempt(x0, None)
            total = sol.seconds + cold.seconds
            mine = plan_objective(self.problem, sol)
            if cold.success and plan_objective(self.problem, cold) < mine - 1e-9 * (1 + abs(mine)):
                better = self.first.solve(x0, cold)
                total += better.seconds
                sol = better if better.success else sol
            sol = replace(sol, seconds=total)
        return Decision(sol.success, spent, sol if sol.success else None, how)

    def screen(self, xs: FloatArray) -> NDArray[np.bool_] | None:
        """Which of the draws ``xs`` (rows) this decider rules out without a solve (the
        outer bound's proof, the grid's trusted "infeasible"; where neither exists, the
        interval bound on the reachable states where it pays, see REACH_SCREEN_SHARE),
        all at once: the same verdicts :meth:`__call__` gives them (a draw the interval
        bound rules out violates X or T by more than 1e-3 along every input sequence, so
        its minimum violation is above the phase-1 threshold whatever solver looks for
        it), for the price of array operations instead of a Python call per draw. None
        when nothing can be ruled out so."""
        if self.quick is None:
            return None  # (the baseline: plain rejection sampling)
        if self.outer is None and self.grid is None:
            if not self.reach_screens():
                return None
            assert self._reach is not None
            return self._reach.infeasible(xs)
        out = np.zeros(xs.shape[0], dtype=bool)
        if self.outer is not None:
            out |= self.outer.excludes_many(xs)
        if self.grid is not None:
            out |= self.grid.rules_out(xs)
        return out

    def reach_screens(self) -> bool:
        """Does the interval bound screen this decider's draws? (see :func:`reach_screens`)"""
        if self._reach_screens is None:
            reach = self._reach if self._reach is not None else ReachBound(self.problem)
            self._reach_screens = reach_screens(self.problem, reach)
            if self._reach_screens:
                self._reach = reach
        return self._reach_screens

    def __call__(self, x0: FloatArray) -> Decision:
        t0 = time.perf_counter()
        if self.quick is None:
            sol = self._verdict.solve(x0)
            return Decision(sol.success, sol.seconds, sol if sol.success else None, Route.REFERENCE)
        if self.outer is not None and self.outer.excludes(x0):
            return Decision(False, time.perf_counter() - t0, None, Route.PROOF)
        trusted = self.grid.lookup(x0) if self.grid is not None else None
        if trusted is False:
            return Decision(False, time.perf_counter() - t0, None, Route.GRID)
        if trusted is True and self.warm_first:
            # Inside a block the grid vouches for, solve the first NLP straight away from
            # the cold start: a converged SQP meets every constraint (to 1e-10), which is
            # a certificate; where it does not converge the reference answers, which is
            # the baseline's own verdict. Measured on 600 paper samples: never failed,
            # the same solution as from the quick test's certificate, in half the time
            # of test plus solve (docs/performance-log.md, "grid+first").
            return self._first(x0, None, time.perf_counter() - t0, Route.GRID_FIRST)
        if self.warm_first and self.grid is not None and self.grid.corners_feasible(x0):
            # Near F's edge, but the own cell's corners are feasible: most such states
            # are. The first NLP from the cold start, as inside a trusted block: a
            # converged SQP is a certificate, else the reference answers (the baseline's
            # own verdict). Spares the quick test where it would only have found the
            # certificate to start the same solve from.
            return self._first(x0, None, time.perf_counter() - t0, Route.CELL_FIRST)
        verdict, guess, _ = self.quick.test(x0)
        if verdict == "feasible":
            guess = guess if self.warm_first else None
            return self._first(x0, guess, time.perf_counter() - t0, Route.CERTIFICATE)
        if self.grid is not None:
            if verdict == "infeasible" and trusted is None:
                return Decision(False, time.perf_counter() - t0, None, Route.QUICK_TEST)
            if self.phase1 is None:
                return self._reference(x0, t0)  # unsure, or the grid and the test disagree
        if self.attempt is not None and self.warm_first and self.phase1 is not None:
            # Uncertified, no lattice: the first NLP's SQP from the cold start. Converged,
            # it meets every constraint (to 1e-10), a certificate, and the first NLP
            # starts from it; the phase-1 problem and IPOPT then decide only what it
            # leaves. On the Haldane chemostat (benchmarks/configs) it answered 15 of 20
            # such feasible states at a fraction of the phase-1 problem's and the
            # reference's cost, and fails fast on infeasible ones (docs/performance-log.md,
            # "cold+first").
            tried = self.attempt(x0, None)
            if tried.success:
                return self._first(x0, tried, time.perf_counter() - t0, Route.COLD_FIRST)
        if self.phase1 is not None:
            v = self.phase1.violation(x0)
            if v > max(self.phase1.infeasible_above, PHASE1_CONFIRM_BELOW):
                return Decision(False, time.perf_counter() - t0, None, Route.PHASE1)
            attempt = self.attempt
            plan = self.phase1.feasible_plan(x0) if attempt is not None else None
            if attempt is not None and plan is not None and self.warm_first:
                # Feasible by the phase-1 problem, whose plan is feasible: the first NLP's
                # SQP from it; converged, a certificate as at step 5.
                tried = attempt(x0, plan)
                if tried.success:
                    return self._first(x0, tried, time.perf_counter() - t0, Route.PHASE1_FIRST)
            # Feasible, or a small local minimum of the violation, which may be a local
            # solver's miss: the baseline's own computation decides (IPOPT on the OCP,
            # then the retries, whose phase-1 problem is IPOPT's, as in the baseline).
            return self._reference(x0, t0, Route.PHASE1_REFERENCE)
        if verdict == "infeasible":
            return Decision(False, time.perf_counter() - t0, None, Route.QUICK_TEST)
        return self._reference(x0, t0)
