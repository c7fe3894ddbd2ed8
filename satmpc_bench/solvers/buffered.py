"""CasADi's ``sqpmethod`` behind preallocated buffers, as library code or generated C.

A solver object is built once per worker process (building costs far more than a solve)
and then called with plain arrays.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, cast

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem, cold_guess
from satmpc_bench.native.cache import fingerprint as compiled_fingerprint
from satmpc_bench.native.cache import load_with_path as compiled_solver
from satmpc_bench.native.cache import note as compiled_note
from satmpc_bench.native.cache import passes_self_check
from satmpc_bench.solvers import nlp as nlp_module
from satmpc_bench.solvers.nlp import (
    SQPMETHOD_QUIET,
    bind,
    build_nlp,
    check_states,
    convergence_test,
    convex_hessian,
)


class StallCheck(Protocol):
    """What confirms a compiled solve that stopped short of its own test (see
    :meth:`BufferedSqp.confirms_stall`): True where the library solver accepts the
    iterate, whose arrays then hold the answer."""

    @property
    def w(self) -> FloatArray: ...
    @property
    def g(self) -> FloatArray: ...
    @property
    def lam_w(self) -> FloatArray: ...
    @property
    def lam_g(self) -> FloatArray: ...

    def confirms_stall(
        self,
        w: FloatArray,
        g: FloatArray,
        lam_w: FloatArray,
        lam_g: FloatArray,
        kkt: FloatArray,
        x0: FloatArray,
    ) -> bool: ...


class SqpBuffers:
    """The preallocated arrays of a buffered SQP call and the call itself.

    What every solver bound with ``Function.buffer`` shares: the argument arrays a solve
    writes into (start, parameter, start multipliers), the result arrays it reads (the
    iterate, constraints, multipliers, and the compiled code's convergence test) and the
    trigger that evaluates the bound function on them.
    """

    def __init__(self, problem: Problem, nw: int, ng: int, tol_pr: float, tol_du: float) -> None:
        self.tol_pr, self.tol_du = tol_pr, tol_du
        self._iterate_check = False
        self.w0, self.p = np.zeros(nw), np.zeros(problem.n)
        self.w, self.g = np.zeros(nw), np.zeros(ng)
        self.lam_w, self.lam_g = np.zeros(nw), np.zeros(ng)
        self.lam_w0, self.lam_g0 = np.zeros(nw), np.zeros(ng)
        self._kkt = np.zeros(2)  # the compiled solver's (primal, dual) infeasibility
        self._keep: list[Any] = []  # the buffers must outlive every call
        self._trigger: Any = None
        self._mem = 0
        self.solver: Any = None  # the bound CasADi function
        self.function_name = ""
        self.compiled = False
        # The shared library of the compiled solver (its function is named after the
        # solver, with "_kkt"): what a closed loop in C (compiled_loop) calls.
        self.generated: Path | None = None
        self.kkt_function: ca.Function | None = None  # what a condensed solver falls back on
        self.fingerprint = ""  # of the compiled solver's self-check, once checked
        # Whose library solver confirms a compiled solve's stall (see stall_check).
        self._stall_of: StallCheck | None = None

    def _converged(self) -> bool:
        """sqpmethod's convergence test on the compiled solver's returned iterate, which
        must be finite: the generated code runs on through a NaN evaluation (the library
        solver stops), and the test's fmax over NaN entries ignores them, so a NaN iterate
        passed it; on a 3-state system that made the self-check reject the compiled
        solver at a state where both fail."""
        finite = bool(np.isfinite(self.w).all() and np.isfinite(self.g).all())
        return finite and bool(self._kkt[0] < self.tol_pr and self._kkt[1] < self.tol_du)

    def _library_stats(self) -> tuple[bool, str, int]:
        raise NotImplementedError  # only a library solver has statistics

    @property
    def stall_check(self) -> StallCheck | None:
        """The library solver that confirms a compiled solve stalled at a KKT point (see
        :meth:`BufferedSqp.confirms_stall`); None where there is none to ask."""
        return self._stall_of

    def __call__(
        self,
        w0: FloatArray,
        x0: FloatArray,
        lam_w0: FloatArray | None = None,
        lam_g0: FloatArray | None = None,
    ) -> tuple[FloatArray, bool, str, int, float]:
        """Solve from ``w0`` (and multipliers, zero if not given) at ``x0``:
        (w, success, status, iterations, seconds)."""
        self.w0[:] = w0
        self.p[:] = x0
        if lam_w0 is None or lam_g0 is None:
            self.lam_w0[:] = 0.0
            self.lam_g0[:] = 0.0
        else:
            self.lam_w0[:] = lam_w0
            self.lam_g0[:] = lam_g0
        t0 = time.perf_counter()
        self._trigger()
        if self.compiled:
            ok = self._converged()
            status, iters = ("Solve_Succeeded" if ok else "not_converged"), -1
            check = self.stall_check
            if (
                not ok
                and check is not None
                and check.confirms_stall(self.w, self.g, self.lam_w, self.lam_g, self._kkt, x0)
            ):
                ok, status = True, CONVERGED_TO_PRECISION
                if cast(object, check) is not self:
                    self.w[:], self.g[:] = check.w, check.g
                    self.lam_w[:], self.lam_g[:] = check.lam_w, check.lam_g
            seconds = time.perf_counter() - t0
        else:
            seconds = time.perf_counter() - t0
            ok, status, iters = self._library_stats()
        w = self.w.copy()
        if ok and not (np.isfinite(w).all() and np.isfinite(self.g).all()):
            ok, status = False, "nan"
        return w, ok, status, iters, seconds


class ExternalSqp(SqpBuffers):
    """A compiled solver in the multiple-shooting solver's signature, (w0, p, lam_w0,
    lam_g0) -> (w, g, lam_w, lam_g, kkt), called through the buffers of the
    multiple-shooting solver ``ms`` it stands in for (the condensed and the Riccati SQP)."""

    def __init__(
        self, problem: Problem, external: ca.Function, path: Path, ms: BufferedSqp
    ) -> None:
        super().__init__(problem, ms.w.size, ms.g.size, ms.tol_pr, ms.tol_du)
        self.solver = external
        self.function_name = external.name()
        args = [self.w0, self.p, self.lam_w0, self.lam_g0]
        res = [self.w, self.g, self.lam_w, self.lam_g, self._kkt]
        self._keep += [args, res]
        self._buf, self._trigger = bind(external, args, res)
        self.compiled = True
        self.generated = path


# sqpmethod's status where its step has become too small to move the iterate, and ours
# for such an iterate that passes the convergence test with a scaled dual test (see
# BufferedSqp._converged_to_precision).
STALLED = "Search_Direction_Becomes_Too_Small"
CONVERGED_TO_PRECISION = "Solve_Succeeded (to precision: scaled dual test)"
# qrqp's active-set iterations per QP. A QP of these OCPs (<= 50k variables, warm SQP
# iterates) that needs more is one whose SQP does not converge: a higher limit only
# spends time before IPOPT answers (measurements: docs/performance-log.md,
# "QP_MAX_ITER").
QP_MAX_ITER = 50


class BufferedSqp(SqpBuffers):
    """CasADi ``sqpmethod`` + ``qrqp`` called through preallocated buffers.

    A plain ``solver(x0=..., p=...)`` call spends more time converting NumPy arguments
    than a small warm solve takes; binding arrays once with ``Function.buffer`` removes
    nearly all of it (docs/performance-log.md, "BufferedSqp").

    ``compiled``: the same solver as generated C (:mod:`satmpc_bench.native.cache`; the
    library solver where no compiler is found). Generated code keeps no statistics, so
    convergence is then tested here, with the solver's own test on its returned iterate
    (primal infeasibility < ``tol_pr`` and Lagrangian gradient < ``tol_du``, in the
    infinity norm), and the iteration count is unknown (-1).
    """

    def __init__(
        self,
        problem: Problem,
        name: str,
        compiled: bool = False,
        qp_max_iter: int = QP_MAX_ITER,
        iterate_check: bool = False,
        nlp_bounds: tuple[dict[str, ca.SX], dict[str, FloatArray]] | None = None,
        start: Callable[[FloatArray], FloatArray] | None = None,
        **options: Any,
    ) -> None:
        # Another NLP of the same problem (the phase-1 problem) with ``nlp_bounds``, and
        # ``start``: its cold start at x0 for the self-check (default: the OCP's).
        nlp, bounds = nlp_bounds if nlp_bounds is not None else build_nlp(problem)
        self._start = start if start is not None else (lambda x0: cold_guess(problem, x0))
        quiet = {"print_iter": False, "print_header": False, "print_info": False}
        opts: dict[str, Any] = {
            **SQPMETHOD_QUIET,
            "qpsol": "qrqp",
            "qpsol_options": {**quiet, "error_on_fail": False, "max_iter": qp_max_iter},
        }
        if options.pop("convex_hessian", False):
            opts["hess_lag"] = convex_hessian(nlp)
        opts.update(options)
        nw, ng = nlp["x"].shape[0], nlp["g"].shape[0]
        super().__init__(
            problem, nw, ng, float(opts.get("tol_pr", 1e-6)), float(opts.get("tol_du", 1e-6))
        )
        self._iterate_check = iterate_check
        self.solver = ca.nlpsol(name, "sqpmethod", nlp, opts)
        self._scaled_test: ca.Function | None = None
        self._nlp_bounds = (nlp, bounds)  # for the scaled test, built when first needed
        args = [
            self.w0,
            self.p,
            bounds["lbx"].copy(),
            bounds["ubx"].copy(),
            bounds["lbg"].copy(),
            bounds["ubg"].copy(),
            self.lam_w0,
            self.lam_g0,
        ]
        res = [self.w, np.zeros(1), self.g, self.lam_w, self.lam_g, np.zeros(problem.n)]
        self._keep += [args, res]
        self._buf, self._trigger = bind(self.solver, args, res)
        self._library_trigger: Any = self._trigger  # stays the library's when compiled
        self._mem = self._find_buffer_memory()
        kkt = self._with_kkt(nlp, bounds) if compiled else None
        self.kkt_function = kkt
        self.function_name = f"{name}_kkt"
        got = None
        if kkt is not None:
            key = self._fingerprint(nlp, bounds, opts)
            got = compiled_solver(kkt, identity=self._identity(name, opts))
        if got is not None:
            external, path = got
            c_args = [self.w0, self.p, self.lam_w0, self.lam_g0]
            c_res = [self.w, self.g, self.lam_w, self.lam_g, self._kkt]
            self._keep += [c_args, c_res]
            library = self._trigger
            self._c_buf, compiled_trigger = bind(external, c_args, c_res)
            if passes_self_check(
                path, key, lambda: self._agrees(problem, library, compiled_trigger)
            ):
                self._trigger, self.compiled, self.generated = compiled_trigger, True, path
            else:
                compiled_note(
                    f"the generated solver {external.name()} disagrees with the library "
                    "solver on this problem"
                )

    def _fingerprint(
        self, nlp: dict[str, ca.SX], bounds: dict[str, FloatArray], opts: dict[str, Any]
    ) -> str:
        """What the self-check compares with: the NLP, its bounds and the solver options."""
        fg = ca.Function("fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
        b = b"".join(np.ascontiguousarray(bounds[k]).tobytes() for k in sorted(bounds))
        self._fg_bounds = (fg.serialize(), b)
        self.fingerprint = compiled_fingerprint(
            *self._fg_bounds, repr(sorted((k, str(v)) for k, v in opts.items())),
            repr(self._iterate_check),
        )  # fmt: skip
        return self.fingerprint

    def _identity(self, name: str, opts: dict[str, Any]) -> bytes:
        """What the generated solver is a function of, for the cache's index: the NLP and
        its bounds, the options (a function-valued one by its serialisation) and the code
        that wraps the solver with its convergence test (this module and solvers.nlp).
        Cheaper than serialising the solver itself (4.2 MB on the quadruple tank)."""
        options = repr(
            sorted(
                (k, v.serialize() if isinstance(v, ca.Function) else str(v))
                for k, v in opts.items()
            )
        )
        code = b"".join(
            Path(str(m.__file__)).read_bytes() for m in (sys.modules[__name__], nlp_module)
        )
        fg, bounds = self._fg_bounds
        return b"\0".join([b"buffered sqp", name.encode(), fg.encode(), bounds, options.encode(),
                           repr(self._iterate_check).encode(), code])  # fmt: skip

    def _agrees(self, problem: Problem, library: Any, compiled: Any) -> bool:
        """Do both solvers return the same answer from cold starts at a few states?

        CasADi's generated ``sqpmethod`` has been seen to take other paths than the
        library's on some problems; a worker uses it only where it agrees, here at the
        centre of the sampling box and at eight seeded random states in it
        (``iterate_check``: a solver stopped after a fixed number of iterations is
        compared on its iterates, since neither converges).
        """
        for x0 in check_states(problem):
            self.w0[:] = self._start(x0)
            self.p[:] = x0
            self.lam_w0[:] = 0.0
            self.lam_g0[:] = 0.0
            library()
            ok = bool(self.solver.stats(self._mem)["success"])
            w = self.w.copy()
            compiled()
            ok_c = self._converged()
            if self._iterate_check:  # a fixed number of iterations: compare the iterates
                ok = ok_c = bool(np.isfinite(w).all())
            if ok != ok_c or (ok and not np.allclose(w, self.w, rtol=1e-8, atol=1e-8)):
                return False
        return True

    def _with_kkt(self, nlp: dict[str, ca.SX], bounds: dict[str, FloatArray]) -> ca.Function:
        """The solver and its own convergence test in one function, for code generation.

        (w0, p, lam_w0, lam_g0) -> (w, g, lam_w, lam_g, [primal, dual infeasibility]) at
        the returned iterate, computed as sqpmethod does (largest bound violation of
        (w, g); infinity norm of the Lagrangian's gradient).
        """
        w, p = nlp["x"], nlp["p"]
        nw, ng = w.shape[0], nlp["g"].shape[0]
        test = convergence_test(nlp, bounds)
        W0, P = ca.MX.sym("w0", nw), ca.MX.sym("p", p.shape[0])
        L0, G0 = ca.MX.sym("lam_w0", nw), ca.MX.sym("lam_g0", ng)
        sol = self.solver(x0=W0, p=P, lam_x0=L0, lam_g0=G0, **bounds)
        kkt = test(sol["x"], P, sol["g"], sol["lam_x"], sol["lam_g"])
        return ca.Function(
            f"{self.solver.name()}_kkt",
            [W0, P, L0, G0],
            [sol["x"], sol["g"], sol["lam_x"], sol["lam_g"], kkt],
        )

    @property
    def stall_check(self) -> BufferedSqp | None:
        """Itself where it runs compiled (its library solver is kept; no reference cycle:
        a solver's generated library must be unloadable when the solver goes)."""
        return self if self.compiled else None

    def confirms_stall(
        self,
        w: FloatArray,
        g: FloatArray,
        lam_w: FloatArray,
        lam_g: FloatArray,
        kkt: FloatArray,
        x0: FloatArray,
    ) -> bool:
        """Did a compiled solve of this NLP that returned (w, g, lam_w, lam_g) with the
        test values ``kkt`` stop where the library solver stops with
        :data:`CONVERGED_TO_PRECISION`? If so, this solver's arrays hold the library's
        answer (the same iterate) and True is returned.

        Generated code reports no status: it returns its last iterate whether sqpmethod
        stopped on the KKT test, on a step too small to move it, or at the iteration
        limit, and only the first passes the compiled test. The library accepts the
        second where the scaled dual test holds (``_converged_to_precision``). So an
        iterate that fails the absolute test but passes the scaled one is handed to the
        library solver, warm in primal and dual variables: at such a point its step is
        too small to move the iterate (below double precision), and it returns the same
        iterate with the verdict a library solve that stalled there gets. An iterate
        that fails the scaled test costs one gradient evaluation here.

        Where this solver runs compiled, its generated code goes first from the same
        point: it takes the library's iterates (its self-check), so where it converges
        the library converges there too, and where its last iterate fails the scaled
        test the library's fails it too (stalled there or out of iterations: not
        confirmed). Only a last iterate that passes the scaled test needs the library's
        status (a stall, or the iteration limit?). Measured on the cart-pendulum (500
        samples): most confirmations go on for 1-16 iterations before the library
        converges, and one ran 50 iterations to its limit (docs/performance-log.md,
        "confirms_stall").
        """
        if not (np.isfinite(w).all() and np.isfinite(g).all() and kkt[0] < self.tol_pr):
            return False
        self.w[:], self.g[:], self.lam_w[:], self.lam_g[:] = w, g, lam_w, lam_g
        self.p[:] = x0
        if not self._converged_to_precision():
            return False
        self.w0[:], self.lam_w0[:], self.lam_g0[:] = w, lam_w, lam_g
        if self.compiled:
            self._trigger()
            if self._converged():
                return True
            if not self._converged_to_precision():
                return False
        self._library_trigger()
        stats = self.solver.stats(self._mem)
        if bool(stats["success"]):
            return True
        return str(stats["return_status"]) == STALLED and self._converged_to_precision()

    def _find_buffer_memory(self) -> int:
        # A buffer evaluates in its own memory slot, so stats() of slot 0 never see it.
        # Evaluate once at the origin and find the slot that holds the statistics.
        self.w0[:] = 0.0
        self.p[:] = 0.0
        self._trigger()
        for mem in range(8):
            try:
                self.solver.stats(mem)
            except RuntimeError:
                continue
            return mem
        raise RuntimeError("sqpmethod buffer evaluation left no statistics")

    def _library_stats(self) -> tuple[bool, str, int]:
        stats = self.solver.stats(self._mem)
        ok, status = bool(stats["success"]), str(stats["return_status"])
        if not ok and status == STALLED and self._converged_to_precision():
            ok, status = True, CONVERGED_TO_PRECISION
        return ok, status, int(stats.get("iter_count", -1))

    def _converged_to_precision(self) -> bool:
        """Is a stalled iterate a KKT point to the tolerances, with the dual test scaled?

        sqpmethod's dual test is absolute: the Lagrangian gradient below ``tol_du``. On a
        model whose objective gradient is ~1e3 (the cart-pendulum's weights are 2e3) a
        gradient of 1e-10 is 1e-13 relative, below what double precision resolves, and
        sqpmethod stops with "Search_Direction_Becomes_Too_Small" at a point that is
        converged in every sense but that one. There the primal test stays absolute and
        the dual test is taken relative to max(1, |grad f|): where |grad f| <= 1 it is
        sqpmethod's own test.
        """
        if self._scaled_test is None:
            nlp, bounds = self._nlp_bounds
            test = convergence_test(nlp, bounds)
            nw, ng, n = self.w.size, self.g.size, self.p.size
            W, P, G = ca.MX.sym("w", nw), ca.MX.sym("p", n), ca.MX.sym("g", ng)
            LW, LG = ca.MX.sym("lam_w", nw), ca.MX.sym("lam_g", ng)
            grad_f = ca.Function("grad_f", [nlp["x"], nlp["p"]], [ca.gradient(nlp["f"], nlp["x"])])
            out = ca.vertcat(test(W, P, G, LW, LG), ca.norm_inf(grad_f(W, P)))
            self._scaled_test = ca.Function("scaled_test", [W, P, G, LW, LG], [out])
        if not (np.isfinite(self.w).all() and np.isfinite(self.g).all()):
            return False
        primal, dual, grad = np.asarray(
            self._scaled_test(self.w, self.p, self.g, self.lam_w, self.lam_g), dtype=float
        ).ravel()
        return bool(primal < self.tol_pr and dual < self.tol_du * max(1.0, grad))
