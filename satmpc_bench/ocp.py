"""The optimal control problem (paper eqs. (2)/(3)) as a CasADi NLP, and its solvers.

The NLP is built in multiple-shooting form: inputs u(0..N-1) and states x(1..N) are
decision variables, x(0) is a parameter, the dynamics are equality constraints and the
terminal set x(N)'P x(N) <= alpha is one inequality. A solver object is built once per
worker process (building costs far more than a solve) and then called with plain arrays.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .compiled import checked as compiled_checked
from .compiled import fingerprint as compiled_fingerprint
from .compiled import load_with_path as compiled_solver
from .compiled import mark_checked as compiled_mark_checked
from .compiled import note as compiled_note
from .systems import Model

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Problem:
    """The OCP data as plain arrays; what a worker needs to build its solvers.

    Everything is in the NLP's variables: deviation variables about the equilibrium
    when the model is shifted (bounds shifted with it), the system's own otherwise.
    """

    model: Model
    x_min: FloatArray
    x_max: FloatArray
    u_min: FloatArray
    u_max: FloatArray
    Q: FloatArray
    R: FloatArray
    P: FloatArray
    alpha: float
    horizon: int
    box_min: FloatArray  # the box initial states are drawn from (default X)
    box_max: FloatArray

    @property
    def n(self) -> int:
        return self.model.system.n_states

    @property
    def m(self) -> int:
        return self.model.system.n_inputs

    @cached_property
    def layout(self) -> Layout:
        """The decision vector's layout (asked at every closed-loop step: built once)."""
        return Layout(self.n, self.m, self.horizon)

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Nominal dynamics f(x, u) on floats."""
        return self.model.step(x, u)

    def in_terminal_set(self, x: FloatArray) -> bool:
        """x'Px <= alpha, summed in a fixed order (the C loop's, compiled_loop.satmpc_quad):
        an open-loop plan that ends on the terminal constraint (periodic every N, nominal)
        lands on its boundary to the last bit, where NumPy's BLAS (FMA or not, by machine)
        and the C loop could otherwise answer differently."""
        s = 0.0
        for c, xc in enumerate(x.tolist()):
            t = 0.0
            for r, xr in enumerate(x.tolist()):
                t += xr * float(self.P[r, c])
            s += t * xc
        return s <= self.alpha

    def stage_cost(self, x: FloatArray, u: FloatArray) -> float:
        return float(x @ self.Q @ x + u @ self.R @ u)


@dataclass(frozen=True)
class Solution:
    """One NLP solve: predicted inputs (N, m) and states (N+1, n, x(0) included)."""

    u: FloatArray
    x: FloatArray
    success: bool
    status: str
    iterations: int
    seconds: float
    solver: str
    w: FloatArray | None = None  # the raw decision vector, when the solver has it
    lam_w: FloatArray | None = None  # multipliers of w's bounds and of g (SQP only): the
    lam_g: FloatArray | None = None  # inputs' activity, and the next solve's warm start


class OCPSolver(Protocol):
    """What the closed loop needs from a solver: solve at x0, optionally warm-started."""

    name: str

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution: ...


def map_function(problem: Problem, name: str = "map") -> ca.Function:
    """The model's map x+ = f(x, u) as a dense SX function (the NLP's own expressions)."""
    x = ca.SX.sym("x", problem.n)
    u = ca.SX.sym("u", problem.m)
    out = ca.vertcat(*problem.model.map(ca.vertsplit(x), ca.vertsplit(u)))
    return ca.Function(name, [x, u], [ca.densify(out)])


def build_nlp(problem: Problem) -> tuple[dict[str, ca.SX], dict[str, FloatArray]]:
    """Symbolic NLP and its bounds; decision vector w = [u(0), x(1), u(1), x(2), ...]."""
    n, m, N = problem.n, problem.m, problem.horizon
    p = ca.SX.sym("x0", n)
    U = [ca.SX.sym(f"u{k}", m) for k in range(N)]
    X = [ca.SX.sym(f"x{k + 1}", n) for k in range(N)]
    Q, R, P = (ca.DM(a) for a in (problem.Q, problem.R, problem.P))
    w: list[ca.SX] = []
    g: list[ca.SX] = []
    J = ca.SX(0)
    xk = p
    for k in range(N):
        J += ca.bilin(Q, xk, xk) + ca.bilin(R, U[k], U[k])
        xn = ca.vertcat(*problem.model.map(ca.vertsplit(xk), ca.vertsplit(U[k])))
        g.append(X[k] - xn)
        w += [U[k], X[k]]
        xk = X[k]
    J += ca.bilin(P, xk, xk)
    g.append(ca.bilin(P, xk, xk))
    lbw = np.tile(np.r_[problem.u_min, problem.x_min], N)
    ubw = np.tile(np.r_[problem.u_max, problem.x_max], N)
    lbg = np.r_[np.zeros(n * N), -np.inf]
    ubg = np.r_[np.zeros(n * N), problem.alpha]
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": p}
    return nlp, {"lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg}


@dataclass(frozen=True)
class Layout:
    """The decision vector w = [u(0), x(1), u(1), x(2), ..., u(N-1), x(N)], defined once.

    Block k holds u(k) and x(k+1); x(0) is the NLP's parameter, not part of w. Every
    piece of code that indexes w (the NLP, the warm start shift, the SQP multipliers,
    the phase-1 problem) asks this class.
    """

    n: int
    m: int
    N: int

    @property
    def block(self) -> int:
        return self.m + self.n

    @cached_property
    def u_index(self) -> NDArray[np.intp]:
        """Positions of u(0..N-1) in w, input-major within a block."""
        return np.concatenate([np.arange(self.m) + k * self.block for k in range(self.N)])

    def x_index(self) -> NDArray[np.intp]:
        """Positions of x(1..N) in w."""
        return np.concatenate([np.arange(self.n) + k * self.block + self.m for k in range(self.N)])

    def split(self, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """w -> (inputs (N, m), states (N+1, n) with x(0) = x0)."""
        blocks = w.reshape(self.N, self.block)
        return blocks[:, : self.m].copy(), np.concatenate((x0[None, :], blocks[:, self.m :]))

    @staticmethod
    def join(u: FloatArray, x: FloatArray) -> FloatArray:
        """(inputs (N, m), states (N+1, n)) -> w."""
        return np.hstack([u, x[1:]]).ravel()

    def shift_duals(self, lam_w: FloatArray, lam_g: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Multipliers one step later: drop block 0, repeat the last (g: dynamics blocks of
        n, then the terminal constraint, kept)."""
        b, n = self.block, self.n
        w = np.empty_like(lam_w)
        w[:-b] = lam_w[b:]
        w[-b:] = lam_w[-b:]
        g = np.empty_like(lam_g)
        g[: -n - 1] = lam_g[n:-1]
        g[-n - 1 : -1] = lam_g[-n - 1 : -1]
        g[-1] = lam_g[-1]
        return w, g

    def shift(self, w: FloatArray, step: Any) -> FloatArray:
        """w one step later: drop block 0, repeat the last input, step the last state."""
        b, n = self.block, self.n
        out = np.empty_like(w)
        out[:-b] = w[b:]
        u_last, x_last = w[-b:-n], w[-n:]
        out[-b:-n] = u_last
        out[-n:] = step(x_last, u_last)
        return out


def split_w(problem: Problem, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Decision vector -> (inputs (N, m), states (N+1, n))."""
    return problem.layout.split(w, x0)


join_w = Layout.join


def guess_vector(guess: Solution) -> FloatArray:
    """The decision vector of a warm start."""
    return guess.w if guess.w is not None else join_w(guess.u, guess.x)


def cold_guess(problem: Problem, x0: FloatArray) -> FloatArray:
    """The cold start: zero inputs, every predicted state at x0."""
    u = np.zeros((problem.horizon, problem.m))
    x = np.tile(x0, (problem.horizon + 1, 1))
    return join_w(u, x)


class IpoptSolver:
    """IPOPT on the multiple-shooting NLP, cold-started unless a guess is given.

    IPOPT is the reference: converged to ``tol`` (1e-10 by default) its active bounds
    sit within ~1e-8 of the bound, so a 1e-6 saturation test classifies them reliably.
    """

    def __init__(self, problem: Problem, tol: float = 1e-10, max_iter: int = 3000) -> None:
        self.problem = problem
        self.name = "ipopt"
        nlp, self._bounds = build_nlp(problem)
        opts: dict[str, Any] = {
            "print_time": False,
            "show_eval_warnings": False,  # NaN outside the domain: a failed solve
            "error_on_fail": False,
            "ipopt": {
                "tol": tol,
                "max_iter": max_iter,
                "print_level": 0,
                "sb": "yes",
            },
        }
        self._solver = ca.nlpsol("ocp", "ipopt", nlp, opts)

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        w0 = cold_guess(self.problem, x0) if guess is None else guess_vector(guess)
        t0 = time.perf_counter()
        try:
            res = self._solver(x0=w0, p=x0, **self._bounds)
            stats = self._solver.stats()
            ok = bool(stats["success"])
            status = str(stats["return_status"])
            iters = int(stats.get("iter_count", -1))
            w = np.asarray(res["x"], dtype=float).ravel()
        except RuntimeError as err:  # CasADi raises on evaluation errors
            seconds = time.perf_counter() - t0
            nan_u = np.full((self.problem.horizon, self.problem.m), np.nan)
            nan_x = np.full((self.problem.horizon + 1, self.problem.n), np.nan)
            msg = str(err).splitlines()[0][:200] if str(err) else type(err).__name__
            return Solution(nan_u, nan_x, False, f"exception: {msg}", -1, seconds, self.name)
        seconds = time.perf_counter() - t0
        if ok and not np.all(np.isfinite(w)):
            ok, status = False, "nan"
        u, x = split_w(self.problem, w, x0)
        return Solution(u, x, ok, status, iters, seconds, self.name, w=w)


def check_states(problem: Problem) -> list[FloatArray]:
    """Where compiled solvers are checked against the library's: the centre of the
    sampling box and eight seeded random states in it."""
    rng = np.random.default_rng(0)
    lo, hi = problem.box_min, problem.box_max
    return [(lo + hi) / 2, *(lo + (hi - lo) * rng.random(lo.size) for _ in range(8))]


def convergence_test(
    nlp: dict[str, ca.SX], bounds: dict[str, FloatArray]
) -> Callable[[ca.MX, ca.MX, ca.MX, ca.MX, ca.MX], ca.MX]:
    """(w, p, g, lam_w, lam_g) -> [primal, dual infeasibility] of this NLP at an iterate, as
    sqpmethod computes them: largest bound violation of (w, g), infinity norm of the
    Lagrangian's gradient."""
    w, p = nlp["x"], nlp["p"]
    nw, ng = w.shape[0], nlp["g"].shape[0]
    lam_w, lam_g = ca.SX.sym("lam_w", nw), ca.SX.sym("lam_g", ng)
    grad = ca.gradient(nlp["f"], w) + ca.jtimes(nlp["g"], w, lam_g, True) + lam_w
    dual = ca.Function("dual_inf", [w, p, lam_w, lam_g], [ca.norm_inf(grad)])
    lo, hi = np.r_[bounds["lbx"], bounds["lbg"]], np.r_[bounds["ubx"], bounds["ubg"]]

    def test(w_: ca.MX, p_: ca.MX, g_: ca.MX, lam_w_: ca.MX, lam_g_: ca.MX) -> ca.MX:
        z = ca.vertcat(w_, g_)
        primal = ca.fmax(ca.mmax(ca.fmax(ca.DM(lo) - z, z - ca.DM(hi))), 0)
        return ca.vertcat(primal, dual(w_, p_, lam_w_, lam_g_))

    return test


def convex_hessian(nlp: dict[str, ca.SX]) -> ca.Function:
    """A positive semidefinite Lagrangian Hessian: objective plus terminal-set curvature.

    The bilinear dynamics make the exact Hessian indefinite away from a solution, which
    sends SQP on long detours from a cold start. Dropping the dynamics' curvature leaves
    lam_f * (Q, R, P blocks) + max(lam_T, 0) * 2P: convex QPs, quick feasibility answers.
    """
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.shape[0])
    hess_f = ca.hessian(nlp["f"], w)[0]
    hess_t = ca.hessian(g[-1], w)[0]
    h = lam_f * hess_f + ca.fmax(lam_g[-1], 0) * hess_t
    return ca.Function(
        "nlp_hess_l", [w, p, lam_f, lam_g], [h], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
    )


class _BufferedSqp:
    """CasADi ``sqpmethod`` + ``qrqp`` called through preallocated buffers.

    A plain ``solver(x0=..., p=...)`` call spends 100-150 us converting NumPy arguments;
    binding arrays once with ``Function.buffer`` cuts that to a few microseconds.

    ``compiled``: the same solver as generated C (:mod:`satmpc_bench.compiled`; the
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
        qp_max_iter: int = 200,
        iterate_check: bool = False,
        **options: Any,
    ) -> None:
        self._iterate_check = iterate_check
        nlp, bounds = build_nlp(problem)
        quiet = {"print_iter": False, "print_header": False, "print_info": False}
        opts: dict[str, Any] = {
            "print_time": False,
            "show_eval_warnings": False,  # NaN outside the domain: a failed solve
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
            "qpsol": "qrqp",
            "qpsol_options": {**quiet, "error_on_fail": False, "max_iter": qp_max_iter},
        }
        if options.pop("convex_hessian", False):
            opts["hess_lag"] = convex_hessian(nlp)
        opts.update(options)
        self.solver = ca.nlpsol(name, "sqpmethod", nlp, opts)
        self.tol_pr = float(opts.get("tol_pr", 1e-6))
        self.tol_du = float(opts.get("tol_du", 1e-6))
        nw, ng = nlp["x"].shape[0], nlp["g"].shape[0]
        self.w0 = np.zeros(nw)
        self.p = np.zeros(problem.n)
        self.w = np.zeros(nw)
        self.g = np.zeros(ng)
        self.lam_w = np.zeros(nw)
        self.lam_g = np.zeros(ng)
        self.lam_w0 = np.zeros(nw)
        self.lam_g0 = np.zeros(ng)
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
        self._kkt = np.zeros(2)  # the compiled solver's (primal, dual) infeasibility
        self._keep: list[Any] = [args, res]  # the buffers must outlive every call
        self._buf, self._trigger = bind(self.solver, args, res)
        self._mem = self._find_buffer_memory()
        self.compiled = False
        # The shared library of the compiled solver (its function is named after the
        # solver, with "_kkt"): what a closed loop in C (compiled_loop) calls.
        self.generated: Path | None = None
        kkt = self._with_kkt(nlp, bounds) if compiled else None
        self.kkt_function: ca.Function | None = kkt  # what a condensed solver falls back on
        self.fingerprint = ""  # of the compiled solver's self-check, once checked
        self.function_name = f"{name}_kkt"
        got = compiled_solver(kkt) if kkt is not None else None
        if got is not None:
            external, path = got
            c_args = [self.w0, self.p, self.lam_w0, self.lam_g0]
            c_res = [self.w, self.g, self.lam_w, self.lam_g, self._kkt]
            self._keep += [c_args, c_res]
            library = self._trigger
            self._c_buf, compiled_trigger = bind(external, c_args, c_res)
            key = self._fingerprint(nlp, bounds, opts)
            if compiled_checked(path, key) or self._agrees(problem, library, compiled_trigger):
                compiled_mark_checked(path, key)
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
        self.fingerprint = compiled_fingerprint(
            fg.serialize(), b, repr(sorted((k, str(v)) for k, v in opts.items())),
            repr(self._iterate_check),
        )  # fmt: skip
        return self.fingerprint

    def _converged(self) -> bool:
        """sqpmethod's convergence test on the compiled solver's returned iterate."""
        return bool(self._kkt[0] < self.tol_pr and self._kkt[1] < self.tol_du)

    def _agrees(self, problem: Problem, library: Any, compiled: Any) -> bool:
        """Do both solvers return the same answer from cold starts at a few states?

        CasADi's generated ``sqpmethod`` has been seen to take other paths than the
        library's on some problems; a worker uses it only where it agrees, here at the
        centre of the sampling box and at eight seeded random states in it
        (``iterate_check``: a solver stopped after a fixed number of iterations is
        compared on its iterates, since neither converges).
        """
        for x0 in check_states(problem):
            self.w0[:] = cold_guess(problem, x0)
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
            seconds = time.perf_counter() - t0
            ok = self._converged()
            status, iters = ("Solve_Succeeded" if ok else "not_converged"), -1
        else:
            seconds = time.perf_counter() - t0
            stats = self.solver.stats(self._mem)
            ok = bool(stats["success"])
            status = str(stats["return_status"])
            iters = int(stats.get("iter_count", -1))
        w = self.w.copy()
        if ok and not (np.isfinite(w).all() and np.isfinite(self.g).all()):
            ok, status = False, "nan"
        return w, ok, status, iters, seconds


def bind(function: ca.Function, args: list[FloatArray], res: list[FloatArray]) -> tuple[Any, Any]:
    """A ``Function.buffer`` bound to these arrays: (buffer, trigger)."""
    buf, trigger = function.buffer()
    for i, a in enumerate(args):
        buf.set_arg(i, memoryview(a))  # type: ignore[arg-type,call-arg]
    for i, r in enumerate(res):
        buf.set_res(i, memoryview(r))  # type: ignore[arg-type,call-arg]
    return buf, trigger


class SqpSolver:
    """``sqpmethod`` + ``qrqp`` with the exact Hessian, converged tightly.

    Warm-started from a shifted previous solution (primal and, when the guess has them,
    multipliers: a quarter less solver time) it needs a few iterations; an active-set
    QP puts active inputs exactly on their bounds. ``compiled``: generated C where it is
    possible and agrees (see :class:`_BufferedSqp`).
    ``min_step_size`` is tiny so that a start at the solution (zero multipliers) goes on
    to the KKT test instead of stopping with "Search_Direction_Becomes_Too_Small".
    """

    def __init__(
        self, problem: Problem, tol: float = 1e-10, max_iter: int = 50, compiled: bool = False
    ) -> None:
        self.problem = problem
        self.name = "sqp"
        self._sqp = _BufferedSqp(
            problem,
            "ocp_sqp",
            compiled=compiled,
            hessian_approximation="exact",
            tol_pr=tol,
            tol_du=tol,
            max_iter=max_iter,
            min_step_size=1e-20,
        )
        self._condensed: SqpSolver | None = None

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        w0 = cold_guess(self.problem, x0) if guess is None else guess_vector(guess)
        lam = (None, None) if guess is None else (guess.lam_w, guess.lam_g)
        w, ok, status, iters, seconds = self._sqp(w0, x0, *lam)
        u, x = split_w(self.problem, w, x0)
        sqp = self._sqp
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
    def tolerances(self) -> tuple[float, float]:
        """(primal, dual) convergence tolerances of the compiled solver's test."""
        return self._sqp.tol_pr, self._sqp.tol_du

    def condensed(self, tol: float = 1e-10, max_iter: int = 50) -> SqpSolver:
        """This solver with the condensed SQP first (:mod:`satmpc_bench.condensed`) for
        warm-started solves, built once; itself where that cannot be had."""
        if self._condensed is None:
            from . import condensed  # imports this module

            got = condensed.build(self.problem, self._sqp, tol, max_iter)
            if got is None:
                self._condensed = self
            else:
                view = copy.copy(self)
                view._sqp = got
                view._condensed = view
                self._condensed = view
        return self._condensed

    @property
    def is_condensed(self) -> bool:
        """Solves with the condensed SQP first."""
        return self._sqp.function_name.endswith("_condensed_kkt")


class RtiSolver:
    """One real-time iteration: a single SQP step (one QP, full step, no line search) from
    the warm start, with the Gauss-Newton-type Hessian of :func:`convex_hessian` (convex
    QPs: the standard RTI choice). Not converged by design: the iterate is the answer
    whenever it is finite ("rti"); the caller falls back to a converged solve otherwise.
    """

    def __init__(self, problem: Problem, tol: float = 1e-10, compiled: bool = False) -> None:
        self.problem = problem
        self.name = "rti"
        self._sqp = _BufferedSqp(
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


class FallbackSolver:
    """Try a fast solver; when it does not converge, the reference answers instead.

    The returned solution's ``seconds`` include the failed attempt, so timings stay honest.
    """

    def __init__(
        self,
        fast: OCPSolver,
        reference: OCPSolver,
        weak_bounds_of: tuple[Problem, float] | None = None,
    ) -> None:
        self.fast = fast
        self.reference = reference
        # (problem, saturation tol): also ask the reference when a bound is weakly active.
        self.weak_bounds_of = weak_bounds_of
        self.name = f"{fast.name}+{reference.name}"

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        sol = self.fast.solve(x0, guess)
        weak = False
        if self.weak_bounds_of is not None:
            problem, sat_tol = self.weak_bounds_of
            weak = weakly_active(problem, sol, sat_tol)
        if sol.success and not weak:
            return sol
        ref = self.reference.solve(x0)
        return Solution(
            ref.u,
            ref.x,
            ref.success,
            ref.status,
            ref.iterations,
            ref.seconds + sol.seconds,
            f"{ref.solver}(fallback)",
        )
