"""Warm-started SQP solvers of the closed loop: converged SQP and the real-time iteration."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import (
    Problem,
    Solution,
    cold_guess,
    guess_vector,
    split_w,
)
from satmpc_bench.solvers.buffered import BufferedSqp, SqpBuffers, StallCheck
from satmpc_bench.solvers.condensed import CondensedSqp
from satmpc_bench.solvers.condensed import build as build_condensed
from satmpc_bench.solvers.riccati import RiccatiSqp
from satmpc_bench.solvers.riccati import build as build_riccati


class SqpSolver:
    """``sqpmethod`` + ``qrqp`` with the exact Hessian, converged tightly.

    Warm-started from a shifted previous solution (primal and, when the guess has them,
    multipliers: a quarter less solver time) it needs a few iterations; an active-set
    QP puts active inputs exactly on their bounds. ``compiled``: generated C where it is
    possible and agrees (see :class:`BufferedSqp`).
    ``min_step_size`` is tiny so that a start at the solution (zero multipliers) goes on
    to the KKT test instead of stopping with "Search_Direction_Becomes_Too_Small".
    """

    def __init__(
        self, problem: Problem, tol: float = 1e-10, max_iter: int = 50, compiled: bool = False
    ) -> None:
        self.problem = problem
        self.name = "sqp"
        self._ms = BufferedSqp(
            problem,
            "ocp_sqp",
            compiled=compiled,
            hessian_approximation="exact",
            tol_pr=tol,
            tol_du=tol,
            max_iter=max_iter,
            min_step_size=1e-20,
        )
        self._sqp: SqpBuffers = self._ms  # what solves: multiple shooting, or condensed first
        self._condensed: SqpSolver | None = None
        self._riccati: SqpSolver | None = None

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        w0 = cold_guess(self.problem, x0) if guess is None else guess_vector(guess)
        lam = (None, None) if guess is None else (guess.lam_w, guess.lam_g)
        w, ok, status, iters, seconds = self._sqp(w0, x0, *lam)
        u, x = split_w(self.problem, w, x0)
        sqp = self._sqp
        return Solution(u, x, ok, status, iters, seconds, self.name, w=w,
                        lam_w=sqp.lam_w.copy(), lam_g=sqp.lam_g.copy())  # fmt: skip

    def attempt(self, x0: FloatArray, w0: FloatArray | None = None) -> Solution:
        """The SQP alone from the cold start (or the plan ``w0``): the stage-wise one
        where this solver is stage-wise, without the multiple-shooting second try that
        :meth:`solve` makes (a feasibility decision's try: where it does not converge,
        other tests decide)."""
        w0 = cold_guess(self.problem, x0) if w0 is None else w0
        sqp = self._sqp
        call = sqp.stage_wise if isinstance(sqp, RiccatiSqp) else sqp
        w, ok, status, iters, seconds = call(w0, x0)
        u, x = split_w(self.problem, w, x0)
        return Solution(u, x, ok, status, iters, seconds, self.name, w=w,
                        lam_w=sqp.lam_w.copy(), lam_g=sqp.lam_g.copy())  # fmt: skip

    @property
    def compiled(self) -> bool:
        """Runs as compiled C (else CasADi's library solver)."""
        return self._sqp.compiled

    @property
    def generated(self) -> tuple[Path, str] | None:
        """(shared library, function name) of the compiled solver, when compiled."""
        path = self._sqp.generated
        return None if path is None else (path, self._sqp.function_name)

    @property
    def stall_check(self) -> StallCheck | None:
        """The library solver that confirms a compiled solve's stall (see
        :meth:`BufferedSqp.confirms_stall`), where it runs compiled."""
        return self._sqp.stall_check

    @property
    def tolerances(self) -> tuple[float, float]:
        """(primal, dual) convergence tolerances of the compiled solver's test."""
        return self._sqp.tol_pr, self._sqp.tol_du

    def condensed(self, tol: float = 1e-10, max_iter: int = 50) -> SqpSolver:
        """This solver with the condensed SQP first (:mod:`satmpc_bench.solvers.condensed`) for
        warm-started solves, built once; itself where that cannot be had."""
        if self._condensed is None:
            got = build_condensed(self.problem, self._ms, tol, max_iter)
            self._condensed = self._view(got, "_condensed")
        return self._condensed

    @property
    def is_condensed(self) -> bool:
        """Solves with the condensed SQP first."""
        return isinstance(self._sqp, CondensedSqp)

    def riccati(self, tol: float = 1e-10, max_iter: int = 50) -> SqpSolver:
        """This solver with the stage-wise (Riccati) SQP (:mod:`satmpc_bench.solvers.riccati`)
        for warm-started solves, built once; itself where that cannot be had."""
        if self._riccati is None:
            self._riccati = self._view(
                build_riccati(self.problem, self._ms, tol, max_iter), "_riccati"
            )
        return self._riccati

    def _view(self, got: SqpBuffers | None, slot: str) -> SqpSolver:
        """This solver solving with ``got`` (itself where None); the view is its own
        ``slot`` (asking it for the same variant again returns it)."""
        if got is None:
            return self
        view = copy.copy(self)
        view._sqp = got
        setattr(view, slot, view)
        return view

    @property
    def is_riccati(self) -> bool:
        """Solves with the stage-wise (Riccati) SQP."""
        return isinstance(self._sqp, RiccatiSqp)


class RtiSolver:
    """One real-time iteration: a single SQP step (one QP, full step, no line search) from
    the warm start, with the Gauss-Newton-type Hessian of :func:`convex_hessian` (convex
    QPs: the standard RTI choice). Not converged by design: the iterate is the answer
    whenever it is finite ("rti"); the caller falls back to a converged solve otherwise.
    """

    def __init__(self, problem: Problem, tol: float = 1e-10, compiled: bool = False) -> None:
        self.problem = problem
        self.name = "rti"
        self._sqp = BufferedSqp(
            problem,
            "ocp_rti",
            compiled=compiled,
            convex_hessian=True,
            tol_pr=tol,
            tol_du=tol,
            max_iter=1,
            max_iter_ls=0,
            min_step_size=1e-20,
            iterate_check=True,
        )

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        w0 = cold_guess(self.problem, x0) if guess is None else guess_vector(guess)
        lam = (None, None) if guess is None else (guess.lam_w, guess.lam_g)
        w, _, _, _, seconds = self._sqp(w0, x0, *lam)
        sqp = self._sqp
        ok = bool(np.isfinite(w).all() and np.isfinite(sqp.lam_w).all())
        u, x = split_w(self.problem, w, x0)
        return Solution(u, x, ok, "rti" if ok else "nan", 1, seconds, self.name, w=w,
                        lam_w=sqp.lam_w.copy(), lam_g=sqp.lam_g.copy())  # fmt: skip

    @property
    def compiled(self) -> bool:
        """Runs as compiled C (else CasADi's library solver)."""
        return self._sqp.compiled
