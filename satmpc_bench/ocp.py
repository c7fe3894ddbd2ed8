"""The optimal control problem (paper eqs. (2)/(3)) as a CasADi NLP, and its solvers.

The NLP is built in multiple-shooting form: inputs u(0..N-1) and states x(1..N) are
decision variables, x(0) is a parameter, the dynamics are equality constraints and the
terminal set x(N)'P x(N) <= alpha is one inequality. A solver object is built once per
worker process (building costs far more than a solve) and then called with plain arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .config import Experiment
from .systems import System, get_system

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Problem:
    """The OCP data as plain arrays; what a worker needs to build its solvers."""

    system: System
    params: dict[str, float]
    x_min: FloatArray
    x_max: FloatArray
    u_min: FloatArray
    u_max: FloatArray
    Q: FloatArray
    R: FloatArray
    P: FloatArray
    alpha: float
    horizon: int

    @classmethod
    def from_experiment(cls, exp: Experiment) -> Problem:
        system = get_system(exp.system.name)
        c = exp.constraints
        return cls(
            system=system,
            params=system.params(exp.system.params),
            x_min=np.array(c.x_min, dtype=float),
            x_max=np.array(c.x_max, dtype=float),
            u_min=np.array(c.u_min, dtype=float),
            u_max=np.array(c.u_max, dtype=float),
            Q=np.array(exp.cost.Q, dtype=float),
            R=np.array(exp.cost.R, dtype=float),
            P=np.array(exp.cost.P, dtype=float),
            alpha=float(exp.cost.alpha),
            horizon=int(exp.horizon),
        )

    @property
    def n(self) -> int:
        return self.system.n_states

    @property
    def m(self) -> int:
        return self.system.n_inputs

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Nominal dynamics f(x, u) on floats."""
        return self.system.step(x, u, self.params)

    def in_terminal_set(self, x: FloatArray) -> bool:
        return bool(x @ self.P @ x <= self.alpha)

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


class OCPSolver(Protocol):
    """What the closed loop needs from a solver: solve at x0, optionally warm-started."""

    name: str

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution: ...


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
        xn = ca.vertcat(
            *problem.system.dynamics(ca.vertsplit(xk), ca.vertsplit(U[k]), problem.params)
        )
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


def split_w(problem: Problem, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Decision vector -> (inputs (N, m), states (N+1, n))."""
    n, m, N = problem.n, problem.m, problem.horizon
    blocks = w.reshape(N, m + n)
    u = blocks[:, :m].copy()
    x = np.vstack([x0[None, :], blocks[:, m:]])
    return u, x


def join_w(u: FloatArray, x: FloatArray) -> FloatArray:
    """(inputs (N, m), states (N+1, n)) -> decision vector."""
    return np.hstack([u, x[1:]]).ravel()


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
        w0 = cold_guess(self.problem, x0) if guess is None else join_w(guess.u, guess.x)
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
        return Solution(u, x, ok, status, iters, seconds, self.name)


class SqpSolver:
    """CasADi ``sqpmethod`` with ``qrqp`` and the exact Hessian, called through buffers.

    Warm-started from a shifted previous solution it needs a few iterations; a plain
    ``solver(x0=..., p=...)`` call would spend 100-150 us converting NumPy arguments,
    so the arguments live in preallocated arrays bound once with ``Function.buffer``.
    """

    def __init__(self, problem: Problem, tol: float = 1e-10, max_iter: int = 50) -> None:
        self.problem = problem
        self.name = "sqp"
        nlp, bounds = build_nlp(problem)
        quiet = {"print_iter": False, "print_header": False, "print_info": False}
        opts: dict[str, Any] = {
            "print_time": False,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "error_on_fail": False,
            "qpsol": "qrqp",
            "qpsol_options": {**quiet, "error_on_fail": False},
            "hessian_approximation": "exact",
            "tol_pr": tol,
            "tol_du": tol,
            "max_iter": max_iter,
        }
        self._solver = ca.nlpsol("ocp_sqp", "sqpmethod", nlp, opts)
        nw, ng = nlp["x"].shape[0], nlp["g"].shape[0]
        self._w0 = np.zeros(nw)
        self._p = np.zeros(problem.n)
        self._args = [
            self._w0,
            self._p,
            bounds["lbx"].copy(),
            bounds["ubx"].copy(),
            bounds["lbg"].copy(),
            bounds["ubg"].copy(),
            np.zeros(nw),
            np.zeros(ng),
        ]
        self._w = np.zeros(nw)
        self._res = [
            self._w,
            np.zeros(1),
            np.zeros(ng),
            np.zeros(nw),
            np.zeros(ng),
            np.zeros(problem.n),
        ]
        self._buf, self._trigger = self._solver.buffer()
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[arg-type,call-arg]
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))  # type: ignore[arg-type,call-arg]
        self._mem = self._find_buffer_memory()

    def _find_buffer_memory(self) -> int:
        # A buffer evaluates in its own memory slot, so stats() of slot 0 never see it.
        # Evaluate once at the origin and find the slot that holds the statistics.
        self._w0[:] = 0.0
        self._p[:] = 0.0
        self._trigger()
        for mem in range(8):
            try:
                self._solver.stats(mem)
            except RuntimeError:
                continue
            return mem
        raise RuntimeError("sqpmethod buffer evaluation left no statistics")

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        self._w0[:] = cold_guess(self.problem, x0) if guess is None else join_w(guess.u, guess.x)
        self._p[:] = x0
        t0 = time.perf_counter()
        self._trigger()
        seconds = time.perf_counter() - t0
        stats = self._solver.stats(self._mem)
        ok = bool(stats["success"])
        status = str(stats["return_status"])
        w = self._w.copy()
        if ok and not np.all(np.isfinite(w)):
            ok, status = False, "nan"
        u, x = split_w(self.problem, w, x0)
        return Solution(u, x, ok, status, int(stats.get("iter_count", -1)), seconds, self.name)


class FallbackSolver:
    """Try a fast solver; when it does not converge, the reference answers instead.

    The returned solution's ``seconds`` include the failed attempt, so timings stay honest.
    """

    def __init__(self, fast: OCPSolver, reference: OCPSolver) -> None:
        self.fast = fast
        self.reference = reference
        self.name = f"{fast.name}+{reference.name}"

    def solve(self, x0: FloatArray, guess: Solution | None = None) -> Solution:
        sol = self.fast.solve(x0, guess)
        if sol.success:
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
