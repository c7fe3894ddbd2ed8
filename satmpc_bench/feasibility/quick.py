"""The quick feasibility test: a convex-Hessian SQP whose inputs, rolled out open loop,
must meet every constraint (a certificate), and the rollout and violation it checks."""

from __future__ import annotations

import math
import time
from typing import Any, Literal

import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem, Solution, join_w, split_w
from satmpc_bench.feasibility.quick_sqp import QuickCode
from satmpc_bench.native.cache import (
    passes_self_check,
)
from satmpc_bench.solvers.buffered import BufferedSqp
from satmpc_bench.solvers.nlp import check_states
from satmpc_bench.solvers.riccati import RiccatiSqp, build_convex


def rollout(problem: Problem, x0: FloatArray, u: FloatArray) -> FloatArray:
    """States (N+1, n) from applying the inputs ``u`` (clipped to U) open loop at x0."""
    return problem.rollout(x0, u)


def violation(problem: Problem, xs: FloatArray) -> float:
    """Largest violation of x(1..N) in X and x(N) in T (<= 0 when all are met)."""
    big = float(np.abs(xs).max())  # NaN when any state is
    if not big < math.inf:
        return float("inf")
    # The quadratic form in a fixed order: the compiled quick test's, to the last bit.
    terminal = problem.terminal_form(xs[-1]) - problem.alpha
    box = max(float((problem.x_min - xs[1:]).max()), float((xs[1:] - problem.x_max).max()))
    return max(box, terminal if math.isfinite(terminal) else float("inf"))


Verdict = Literal["feasible", "infeasible", "unsure"]
# What a quick test computes before its verdict: the inputs clipped to U, their rollout,
# the SQP's iterations and the rollout's largest violation.
TestParts = tuple[FloatArray, FloatArray, int, float]

# The quick test's QPs: from far outside the feasible set their linearisations are
# infeasible and qrqp spends its iteration limit on them. 20 iterations instead of 200
# gave the same verdict at every one of the 3721 lattice points of the paper's system
# (and at 10), in three quarters of the time (docs/performance-log.md, "QP_MAX_ITER");
# the certificate, not the QP, decides "feasible".
QP_MAX_ITER = 20
# The quick test's QPs are strictly convex (see convex_hessian): DAQP, a dense dual
# active-set solver, solves small ones faster than qrqp's sparse QR, with the same
# verdicts. Dense, it grows with the cube of the QP's size where qrqp grows about
# linearly in N, so DAQP up to DAQP_MAX_VARIABLES, qrqp beyond (measurements:
# docs/performance-log.md, "DAQP_MAX_VARIABLES").
DAQP_OPTIONS: dict[str, Any] = {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False}}
DAQP_MAX_VARIABLES = 48


class SqpFeasibility:
    """A quick feasibility test: convex-Hessian SQP, then a rollout as the certificate.

    "feasible" only when the inputs it finds, applied open loop, meet every constraint
    (within ``tol``, the order of IPOPT's own bound relaxation); the rollout then is a
    feasible primal to warm-start the first solve from. "unsure" when they miss by less
    than ``unsure_below``: states on the edge of F, where IPOPT's 1e-8 relaxation of the
    terminal set decides, so the caller should ask the reference. "infeasible" otherwise:
    measured against IPOPT it agreed on every state we tried (docs/performance.md), but it is
    a test, not a proof. It starts from the rollout of u = 0, not from x(k) = x0: from
    that guess the linearised terminal constraint can stall SQP near (-0.42, 0.17).
    """

    def __init__(
        self,
        problem: Problem,
        max_iter: int = 15,
        tol: float = 1e-8,
        unsure_below: float = 1e-3,
        compiled: bool = False,
        stage_wise: bool = False,
        condensed: bool = True,
    ) -> None:
        self.problem = problem
        self.tol = tol
        self.unsure_below = unsure_below
        self._u0 = np.zeros((problem.horizon, problem.m))
        self.name = "sqp-feasibility"
        small = problem.horizon * problem.layout.block <= DAQP_MAX_VARIABLES
        self.qp_solver = "daqp" if small else "qrqp"  # (see DAQP_MAX_VARIABLES)
        options: dict[str, Any] = {
            "qp_max_iter": QP_MAX_ITER,
            "convex_hessian": True,
            "tol_pr": tol,
            "tol_du": 1e-6,
            "max_iter": max_iter,
            **(DAQP_OPTIONS if small else {}),
        }
        # The same SQP in C with condensed QPs (quick_sqp), where the plan asks for it
        # (``condensed``; execution.plan), it builds and agrees with the library solver
        # (built for that check only, once per machine).
        self._c: Any = None
        self._whole = False
        self._sqp: BufferedSqp | None = None
        if compiled and condensed and small:
            from satmpc_bench.feasibility.quick_sqp import (
                build as build_quick,  # (its C: here only)
            )

            quick = build_quick(problem, max_iter, tol, 1e-6)
            if quick is not None and passes_self_check(
                quick.path,
                quick.check_key,
                lambda: quick.agrees(problem, BufferedSqp(problem, "ocp_feasibility", **options)),
            ):
                self._c = quick
                # The whole test in C where it is this one to the last bit (its model map
                # is CasADi's generated C, this one's is Python's arithmetic).
                self._whole = passes_self_check(
                    quick.path, quick.whole_check_key, lambda: self._whole_agrees(problem)
                )
        if self._c is None:
            self._sqp = BufferedSqp(problem, "ocp_feasibility", compiled=compiled, **options)
        # Where no condensed C is built (beyond DAQP's size: the 4-state systems), the same
        # convex-Hessian SQP with stage-wise QPs (solvers.riccati.build_convex), where the
        # caller confirms every verdict but "feasible" (``stage_wise``: a phase-1 problem
        # and no lattice), as a certificate is checked by its rollout whichever SQP found
        # it. Measured on 300 cart-pendulum draws (max_iter 15): a third of the time per
        # test, 181 certificates where the multiple-shooting SQP found 202 (the others go
        # to the phase-1 problem), no certificate the other one refutes
        # (docs/performance-log.md, "SqpFeasibility stage_wise").
        self._stagewise: RiccatiSqp | None = None
        if stage_wise and compiled and self._sqp is not None:
            self._stagewise = build_convex(problem, self._sqp, tol, 1e-6, max_iter)

    @property
    def compiled(self) -> bool:
        """Runs as compiled C (else CasADi's library solver)."""
        return self._c is not None or (self._sqp is not None and self._sqp.compiled)

    @property
    def condensed(self) -> bool:
        """Runs the C SQP with condensed QPs (:mod:`satmpc_bench.feasibility.quick_sqp`)."""
        return self._c is not None

    @property
    def stage_wise(self) -> bool:
        """Runs the convex-Hessian SQP with stage-wise QPs (:mod:`satmpc_bench.solvers.riccati`)."""
        return self._stagewise is not None

    def test(self, x0: FloatArray) -> tuple[Verdict, Solution | None, float]:
        """(verdict, the certificate's primal when feasible, seconds)."""
        t0 = time.perf_counter()
        if self._whole:
            code, *parts = self._c.test(x0)
            if code is QuickCode.OK:
                u, xs, iters, v = parts
                return self._verdict((u, xs, iters, v), t0)
            if code is QuickCode.INPUTS_NOT_FINITE:
                return "unsure", None, time.perf_counter() - t0
            # GUESS_NOT_FINITE (the model's errors are Python's to name) and EVAL_FAILED:
            # the same test in Python decides
        return self._verdict(self._python_parts(x0), t0)

    def _test(self, x0: FloatArray) -> tuple[Verdict, Solution | None, float]:
        """:meth:`test` with everything around the SQP in Python (the reference of the
        whole test in C)."""
        return self._verdict(self._python_parts(x0), time.perf_counter())

    def _python_parts(self, x0: FloatArray) -> TestParts | None:
        """(inputs clipped to U, their rollout, SQP iterations, largest violation), or None
        where the SQP's inputs are not finite."""
        w0 = join_w(self._u0, rollout(self.problem, x0, self._u0))
        if self._c is not None:
            w, iters = self._c(w0, x0)
        elif self._stagewise is not None:
            w, _, _, iters, _ = self._stagewise.stage_wise(w0, x0)
        else:
            assert self._sqp is not None
            w, _, _, iters, _ = self._sqp(w0, x0)
        u, _ = split_w(self.problem, w, x0)
        u = np.clip(u, self.problem.u_min, self.problem.u_max)
        if not np.all(np.isfinite(u)):
            return None
        xs = rollout(self.problem, x0, u)
        return u, xs, int(iters), violation(self.problem, xs)

    def _verdict(
        self, parts: TestParts | None, t0: float
    ) -> tuple[Verdict, Solution | None, float]:
        seconds = time.perf_counter() - t0
        if parts is None:
            return "unsure", None, seconds
        u, xs, iters, v = parts
        if v <= self.tol:
            return "feasible", Solution(u, xs, True, "rollout", iters, seconds, self.name), seconds
        return ("unsure" if v < self.unsure_below else "infeasible"), None, seconds

    def _whole_agrees(self, problem: Problem) -> bool:
        """Does the whole test in C give the Python test's parts bit for bit (inputs,
        states, iterations, violation) at the check states and along a line through the
        sampling box (feasible and infeasible states, certificates and misses)?"""
        lo, hi = problem.box_min, problem.box_max
        states = [*check_states(problem), *(lo + (hi - lo) * t for t in np.linspace(0, 1, 13))]
        for x0 in states:
            code, u, xs, iters, v = self._c.test(x0)
            if code is QuickCode.GUESS_NOT_FINITE:
                continue  # the test stays in Python there anyway
            py = self._python_parts(x0)
            if code is not QuickCode.OK:
                if code is not QuickCode.INPUTS_NOT_FINITE or py is not None:
                    return False
                continue
            if py is None:
                return False
            u_py, xs_py, iters_py, v_py = py
            same = np.array_equal(u, u_py) and iters == iters_py and v == v_py
            if same and v < math.inf:  # (a certificate that left the domain: no states)
                same = np.array_equal(xs, xs_py)
            if not same:
                return False
        return True
