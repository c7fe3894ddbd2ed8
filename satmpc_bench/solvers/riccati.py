"""The closed-loop NLP solved by SQP whose QPs are solved stage by stage (Riccati).

Why: the multiple-shooting SQP hands ``qrqp`` one sparse QP in all N (n + m) variables
per iteration and ``qrqp`` refactorises its KKT matrix at every active-set change; the
condensed form (:mod:`satmpc_bench.solvers.condensed`) is dense in the N m inputs and its
derivatives grow as N^2. On the 4-state library systems (N = 20) either is the larger
part of a warm solve, and the cost grows faster than N (docs/performance-log.md,
"solvers/riccati.py"). The QP of an OCP has a chain
structure: its Newton system is solved by a backward Riccati recursion over the stages,
O(N (n + m)^3), linear in N. Here each QP is solved first by its predicted active set
(the bounds the current multipliers say are active, held at their bounds: one Riccati
factorisation and a few solves, accepted only where the result meets the QP's optimality
conditions), else by a primal-dual interior point method (Mehrotra's predictor-corrector)
whose every Newton system is one Riccati factorisation and two solves; around them an SQP
loop like ``sqpmethod``'s (exact Hessian of the Lagrangian, l1 merit, Armijo
backtracking), all in C (``riccati_sqp.c``); CasADi generates only one stage's map,
Jacobians and Hessian and the model's map. In a warm solve the previous QP's (or the
shifted solution's) active set is nearly always the next one's, so the interior point
method's 4-6 iterations are mostly not needed.

A drop-in for the multiple-shooting solver: the same signature (w0, p, lam_w0, lam_g0)
-> (w, g, lam_w, lam_g, kkt), the multiple-shooting layout and multipliers, and
``sqpmethod``'s convergence test (largest bound violation of (w, g), infinity norm of
the Lagrangian's gradient) computed on the returned iterate, plus complementarity: an
interior point QP leaves multipliers of inactive bounds at ~mu / s, and sqpmethod's test
(made for active-set QPs, which meet complementarity exactly) does not look at it; an
iterate counts as converged only where every bound is met to within ``COMP_TOL`` or its
multiplier is below it. Where the Riccati recursion meets a reduced Hessian that is not
positive definite it is regularised (a shift of the inputs' block: it changes steps, not
the KKT conditions a converged point meets); where a QP or the SQP fails, the solve is
reported not converged and the caller's fallbacks follow (the restart without
multipliers, IPOPT), as for any SQP failure.
"""

from __future__ import annotations

import ctypes
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem
from satmpc_bench.native.cache import fingerprint, library, passes_self_check
from satmpc_bench.native.csource import doubles, ints, program_source
from satmpc_bench.solvers.buffered import BufferedSqp, ExternalSqp
from satmpc_bench.solvers.nlp import build_nlp, check_solutions, map_function

_SOURCE = program_source(resources.files(__package__), "riccati_sqp")

# An iterate's complementarity: each bound met to within this, or its multiplier below
# it. Far below the saturation test's tolerance (1e-6 on the library systems) and the
# costs' agreement (1e-6 relative), far above what the interior point method reaches
# (its barrier parameter ends below IPM_TOL_MU).
COMP_TOL = 1e-9
# The interior point method's stopping test: every residual below IPM_TOL_RES (relative
# to the data's magnitude) and the mean complementarity product below IPM_TOL_MU. 1e-12
# leaves an active bound at s = mu / t, 1e-12 / t off (1e-8 for a multiplier of 1e-4) and
# an inactive one with a multiplier of mu / s: the SQP's own tests (KKT at 1e-10, with
# COMP_TOL) decide convergence at the next iterate. Measured on the quadruple tank's warm
# solves: 5.0 interior point iterations per QP against 7.0 at 1e-16, the same answers
# (w within 3e-11 of multiple shooting at 390 of 390 solves).
IPM_TOL_RES = 1e-12
IPM_TOL_MU = 1e-12
# Where the barrier terms outgrow double precision first (a factorisation fails late), or
# at the last iteration, an iterate that meets these looser tests is the answer.
IPM_TOL_MU_LOOSE = 1e-10
# ... and residuals within this factor of the test's.
IPM_LOOSE = 100.0
IPM_MAX_ITER = 40
# The QP by its predicted active set first (rq_qp_active in riccati_sqp.c): a bound counts
# as active where its multiplier exceeds ACT_THR times the gradient's scale; the held
# bounds' penalty weight is ACT_W times the stage Hessians' largest diagonal entry (large
# enough that the multipliers' iterations converge in 2-3 solves, small enough that the
# factorisation keeps the other entries: the residual test decides); the held variables
# must meet their bounds to ACT_TOL (relative) within ACT_MAX_ITER solves. On warm starts
# the prediction answers nearly every QP, in well under half the interior point method's
# time (measurements: docs/performance-log.md, "ACT_THR").
ACT_THR = 1e-9
ACT_W = 1e6
ACT_TOL = 1e-13
ACT_MAX_ITER = 8
ACT_ROUNDS = 4


def program(
    problem: Problem,
    tol: float,
    max_iter: int,
    tol_du: float | None = None,
    gauss_newton: bool = False,
) -> tuple[list[ca.Function], str]:
    """The CasADi functions the solver calls (one stage; the model's map) and its C
    source (the problem's defines, then ``riccati_sqp.c``). ``gauss_newton``: without the
    dynamics' curvature (as :func:`satmpc_bench.solvers.nlp.convex_hessian`), convex QPs
    for the quick feasibility test's cold starts."""
    n, m, N = problem.n, problem.m, problem.horizon
    x, u, nu = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("nu", n)
    f = ca.vertcat(*problem.model.map(ca.vertsplit(x), ca.vertsplit(u)))
    z = ca.vertcat(x, u)
    hess = ca.SX.zeros(n + m, n + m) if gauss_newton else ca.hessian(-ca.dot(nu, f), z)[0]
    stage = ca.Function(
        "satmpc_rstage",
        [x, u, nu],
        [ca.densify(f), ca.densify(ca.jacobian(f, x)), ca.densify(ca.jacobian(f, u)),
         ca.densify(hess)],
    )  # fmt: skip
    dyn = map_function(problem, "satmpc_rdyn")
    bounds = build_nlp(problem)[1]  # w's bounds, in the NLP's own layout
    lbw, ubw = bounds["lbx"], bounds["ubx"]
    Q, R, P = (np.asarray(a, dtype=float) for a in (problem.Q, problem.R, problem.P))
    defines = [
        f"#define NX {n}",
        f"#define NM {m}",
        f"#define NH {N}",
        f"#define NW {N * (n + m)}",
        f"#define NG {N * n + 1}",
        f"#define MAX_ITER {int(max_iter)}",
        "#define MAX_ITER_LS 3",
        "#define MAX_REJECTED 3",
        f"#define TOL_PR {tol!r}",
        f"#define TOL_DU {tol if tol_du is None else tol_du!r}",
        f"#define GAUSS_NEWTON {int(gauss_newton)}",
        f"#define COMP_TOL {COMP_TOL!r}",
        f"#define IPM_TOL_RES {IPM_TOL_RES!r}",
        f"#define IPM_TOL_MU {IPM_TOL_MU!r}",
        f"#define IPM_TOL_MU_LOOSE {IPM_TOL_MU_LOOSE!r}",
        f"#define IPM_LOOSE {IPM_LOOSE!r}",
        f"#define IPM_MAX_ITER {IPM_MAX_ITER}",
        f"#define ACT_THR {ACT_THR!r}",
        f"#define ACT_W {ACT_W!r}",
        f"#define ACT_TOL {ACT_TOL!r}",
        f"#define ACT_MAX_ITER {ACT_MAX_ITER}",
        f"#define ACT_ROUNDS {ACT_ROUNDS}",
        "#define IPM_S0 1e-3",
        "#define IPM_T0 1e-3",
        "#define IPM_TAU 0.995",
        f"#define ALPHA {float(problem.alpha)!r}",
        f"#define RS_ARG {max(stage.sz_arg(), 3)}",
        f"#define RS_RES {max(stage.sz_res(), 4)}",
        f"#define RD_ARG {max(dyn.sz_arg(), 2)}",
        f"#define RD_RES {max(dyn.sz_res(), 1)}",
        f"#define NESTED_IW {max(stage.sz_iw(), dyn.sz_iw(), 1)}",
        f"#define NESTED_W {max(stage.sz_w(), dyn.sz_w(), 1)}",
        doubles("QW", Q),
        doubles("RW", R),
        doubles("PW", P),
        doubles("Q2", Q + Q.T),
        doubles("R2", R + R.T),
        doubles("P2", P + P.T),
        doubles("LBW", lbw),
        doubles("UBW", ubw),
        ints("HAS_LB", np.isfinite(lbw), "signed char"),
        ints("HAS_UB", np.isfinite(ubw), "signed char"),
    ]
    return [stage, dyn], "\n".join(defines) + "\n" + _SOURCE


class ComplementaryStall:
    """The multiple-shooting solver's stall confirmation (BufferedSqp.confirms_stall) for
    this solver's iterates, where every bound and the terminal row meet complementarity
    to COMP_TOL, as the C code's own test (rq_complementary) requires.

    Why: sqpmethod's test, which the library solver's confirmation applies, does not look
    at complementarity (an active-set QP meets it exactly). An iterate this solver
    rejected for it was accepted there: on the paper's system (sample 2992, step 8) an
    input 1.8e-5 below its bound with a multiplier of 2.6e-6 (an interior point QP at a
    degenerate bound, ~sqrt(mu) off), 1e-5 from the NLP's solution that multiple
    shooting and IPOPT find. Such an iterate now goes to the fallbacks (the restart,
    multiple shooting)."""

    def __init__(self, problem: Problem, ms: BufferedSqp) -> None:
        self._ms = ms
        # The answer's arrays are the library solver's own (bound to its buffers once,
        # written in place by its confirmation).
        self.w, self.g, self.lam_w, self.lam_g = ms.w, ms.g, ms.lam_w, ms.lam_g
        bounds = build_nlp(problem)[1]
        self._lbw = np.asarray(bounds["lbx"], dtype=float)
        self._ubw = np.asarray(bounds["ubx"], dtype=float)
        self._alpha = float(problem.alpha)

    def complementary(
        self, w: FloatArray, g: FloatArray, lam_w: FloatArray, lam_g: FloatArray
    ) -> bool:
        """rq_complementary of riccati_sqp.c on these arrays."""
        with np.errstate(invalid="ignore"):
            up = (lam_w > 0.0) & ~((lam_w <= COMP_TOL) | (self._ubw - w <= COMP_TOL))
            low = (lam_w < 0.0) & ~((-lam_w <= COMP_TOL) | (w - self._lbw <= COMP_TOL))
        if up.any() or low.any():
            return False
        mu, T = float(lam_g[-1]), float(g[-1])
        return not ((mu > COMP_TOL and self._alpha - T > COMP_TOL) or mu < -COMP_TOL)

    def confirms_stall(
        self,
        w: FloatArray,
        g: FloatArray,
        lam_w: FloatArray,
        lam_g: FloatArray,
        kkt: FloatArray,
        x0: FloatArray,
    ) -> bool:
        """As BufferedSqp.confirms_stall, and only where complementarity holds."""
        return self.complementary(w, g, lam_w, lam_g) and self._ms.confirms_stall(
            w, g, lam_w, lam_g, kkt, x0
        )


class RiccatiSqp(ExternalSqp):
    """The buffered call of the compiled Riccati SQP (there is no library path: see the
    module docstring)."""

    def __init__(
        self, problem: Problem, external: ca.Function, path: Path, ms: BufferedSqp
    ) -> None:
        super().__init__(problem, external, path, ms)
        # A stall at a KKT point (the dual test absolute, gradients ~1e3) is confirmed by
        # the multiple-shooting library solver, compiled or not, where complementarity
        # holds as this solver's own test requires it.
        self._stall_of = ComplementaryStall(problem, ms)
        self._ms = ms

    def stage_wise(
        self,
        w0: FloatArray,
        x0: FloatArray,
        lam_w0: FloatArray | None = None,
        lam_g0: FloatArray | None = None,
    ) -> tuple[FloatArray, bool, str, int, float]:
        """The Riccati SQP alone, from this start (no other solver where it fails)."""
        return super().__call__(w0, x0, lam_w0, lam_g0)

    def __call__(
        self,
        w0: FloatArray,
        x0: FloatArray,
        lam_w0: FloatArray | None = None,
        lam_g0: FloatArray | None = None,
    ) -> tuple[FloatArray, bool, str, int, float]:
        """As the multiple-shooting solver's call; where the Riccati SQP does not converge
        from a warm start with multipliers, it runs again from the primal start alone,
        then the multiple-shooting solver from the primal start, then from the start with
        its multipliers (the first answer that converges, with its arrays). The C loop
        tries the same in the same order (``CompiledLoop``: its restart, then its second).

        Why this order: measured on the cart-pendulum (200 samples, every controller and
        disturbed loop), the multipliers of the shifted solution were the bad part of a
        failed warm start: the Riccati SQP from the primal alone answered 150 of 154 such
        solves, multiple shooting with the multipliers 215 of 467 at ten times the time
        (docs/performance-log.md, "RiccatiSqp.__call__").
        The study's tables came out identical either way (200 samples; docs/performance.md).
        """
        w, ok, status, iters, seconds = self.stage_wise(w0, x0, lam_w0, lam_g0)
        if ok:
            return w, ok, status, iters, seconds
        with_duals = lam_w0 is not None or lam_g0 is not None
        if with_duals:
            w, ok, status, iters, more = self.stage_wise(w0, x0)
            seconds += more
            if ok:
                return w, ok, status, iters, seconds
        starts = [(None, None), (lam_w0, lam_g0)] if with_duals else [(None, None)]
        for lam_w, lam_g in starts:
            w, ok, status, iters, more = self._ms(w0, x0, lam_w, lam_g)
            seconds += more
            self.w[:], self.g[:] = self._ms.w, self._ms.g
            self.lam_w[:], self.lam_g[:] = self._ms.lam_w, self._ms.lam_g
            if ok:
                break
        return w, ok, status, iters, seconds


def qp_counts(path: Path) -> tuple[int, int]:
    """How many QPs the compiled solver in ``path`` answered in this process by the
    predicted active set and by the interior point method (a library loaded again by
    path is the same one: the counts are per process and library)."""
    out = (ctypes.c_longlong * 2)()
    counts = ctypes.CDLL(str(path)).satmpc_riccati_counts
    counts.restype, counts.argtypes = None, [ctypes.POINTER(ctypes.c_longlong)]
    counts(out)
    return int(out[0]), int(out[1])


def agrees(problem: Problem, ms: BufferedSqp, riccati: RiccatiSqp) -> bool:
    """From the multiple-shooting solution (and multipliers) at the centre of the box and
    eight seeded random states, perturbed, does the Riccati solver converge to it (w
    within 1e-8)? A check that the layouts, multipliers and convergence test line up."""
    rng = np.random.default_rng(1)
    bounds = build_nlp(problem)[1]
    lo, hi = bounds["lbx"], bounds["ubx"]
    for x0, w, lam_w, lam_g in check_solutions(problem, ms):
        w_r, ok_r, *_ = riccati(w, x0, lam_w, lam_g)
        if not ok_r or not np.allclose(w_r, w, rtol=1e-8, atol=1e-8):
            return False
        start = np.clip(w + 1e-3 * (hi - lo) * rng.standard_normal(w.size), lo, hi)
        w_r, ok_r, *_ = riccati(start, x0, lam_w, lam_g)
        if ok_r and not np.allclose(w_r, w, rtol=1e-7, atol=1e-7):
            return False
    return True


def unchecked(
    problem: Problem, ms: BufferedSqp, tol: float, max_iter: int, gauss_newton: bool = False
) -> RiccatiSqp | None:
    """The compiled Riccati SQP without its self-check (None: no compiler, compile
    failed): what the differential tests hold against independent solvers. The product
    uses :func:`build` and :func:`build_convex`, which check it first."""
    functions, source = program(problem, tol, max_iter, gauss_newton=gauss_newton)
    loaded = _load(problem, ms, functions, source)
    return None if loaded is None else loaded[0]


def build(problem: Problem, ms: BufferedSqp, tol: float, max_iter: int) -> RiccatiSqp | None:
    """The compiled Riccati SQP beside the multiple-shooting ``ms``, or None (no compiler,
    compile failed, or it disagrees with ``ms``)."""
    functions, source = program(problem, tol, max_iter)
    loaded = _load(problem, ms, functions, source)
    if loaded is None:
        return None
    solver, path = loaded
    key = fingerprint(ms.fingerprint or "library", "riccati", repr((tol, max_iter)))
    return solver if passes_self_check(path, key, lambda: agrees(problem, ms, solver)) else None


def build_convex(
    problem: Problem, ms: BufferedSqp, tol_pr: float, tol_du: float, max_iter: int
) -> RiccatiSqp | None:
    """The same SQP with the Gauss-Newton-type convex Hessian (``program(gauss_newton=
    True)``), for the quick feasibility test's cold starts: its QPs are convex where the
    exact Hessian's are not (from the cold start the exact-Hessian solver above failed
    at 71 % of the cart-pendulum's draws). ``ms``: the quick test's own multiple-shooting
    SQP (convex Hessian too). Checked once per machine: from ``ms``'s solutions at the
    check states, with their multipliers, it must stop there at once (the layouts and
    multipliers line up); a certificate is checked anyway (the caller's rollout)."""
    functions, source = program(problem, tol_pr, max_iter, tol_du=tol_du, gauss_newton=True)
    loaded = _load(problem, ms, functions, source)
    if loaded is None:
        return None
    solver, path = loaded

    def check() -> bool:
        checked = 0
        for x0, w, lam_w, lam_g in check_solutions(problem, ms):
            w_r, ok, *_ = solver.stage_wise(w, x0, lam_w, lam_g)
            if not ok or not np.allclose(w_r, w, rtol=1e-8, atol=1e-8):
                return False
            checked += 1
        return checked > 0  # (none converged: nothing confirmed, not trusted)

    key = fingerprint(
        ms.fingerprint or "library", "riccati-convex", repr((tol_pr, tol_du, max_iter))
    )
    return solver if passes_self_check(path, key, check) else None


def _load(
    problem: Problem, ms: BufferedSqp, functions: list[ca.Function], source: str
) -> tuple[RiccatiSqp, Path] | None:
    """(the solver, its library) compiled from ``source``, or None (no compiler, failed)."""
    path = library("satmpc_riccati", functions, extra=source)
    if path is None:
        return None
    try:
        external = ca.external("satmpc_riccati", str(path))
    except RuntimeError:
        return None
    return RiccatiSqp(problem, external, path, ms), path
