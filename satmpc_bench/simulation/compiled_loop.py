"""The closed loop of one trajectory in C, for the plan-only built-in policies.

:func:`satmpc_bench.simulation.closed_loop.closed_loop` spends about as long in Python around each
NLP (shift the warm start, split the solution, ask the policy, step the model, test the
terminal set, grow lists) as the compiled solver spends solving it. For the policies
whose decisions depend on the prediction only (``classic``, ``reuse``, ``periodic``)
that loop is written here once more in C, around the same generated solver
(:class:`satmpc_bench.solvers.buffered.BufferedSqp`'s ``generated`` function) and the model's map
as generated C, compiled once per machine into the same cache
(:mod:`satmpc_bench.native.cache`). It does what the Python loop does, in the same order and
with the same arithmetic, so trajectories agree step for step (tested: discrete
results equal, states and costs to rounding).

Python keeps the rare parts: a solve that does not converge returns to Python, which
asks the reference (IPOPT) as :class:`satmpc_bench.solvers.fallback.FallbackSolver` does and hands
the answer back; a state that became non-finite is stepped once more in Python to name
the model's error. Policies that watch the state, RTI and plugins stay on the Python
loop.
"""

from __future__ import annotations

import ctypes
import threading
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.policies import (
    Classic,
    Periodic,
    PeriodicOptions,
    Policy,
    Reuse,
    ReuseOptions,
)
from satmpc_bench.core.problem import OCPSolver, Problem, Solution, join_w
from satmpc_bench.native.cache import library, note
from satmpc_bench.native.csource import program_source
from satmpc_bench.simulation.closed_loop import Status, Trajectory
from satmpc_bench.solvers.buffered import StallCheck
from satmpc_bench.solvers.fallback import RescueFn, answer_failed
from satmpc_bench.solvers.nlp import map_function

# The C function's arguments: integers, doubles and pointers, by name. Python and C
# index them through these tuples only (the C source gets them as #defines).
INTS = (
    "n", "m", "horizon", "nw", "ng", "kind", "every", "reuse_every", "min_run",
    "max_reuse", "max_steps", "has_dist", "mem", "k", "n_nlp", "j", "plan_len",
    "have_lam", "pending", "first_avail", "first_lam", "status",
)  # fmt: skip
DOUBLES = ("alpha", "tol_pr", "tol_du", "sat_tol", "cost", "first_seconds")
POINTERS = (
    "x_lo", "x_hi", "u_min", "u_max", "Q", "R", "P", "dist", "x", "wp", "lwp", "lgp",
    "plan_u", "xs", "us", "flags", "secs", "first_w", "first_lw", "first_lg", "w0", "par",
    "lw0", "lg0", "wout", "gout", "lwout", "lgout", "kkt", "arg", "res", "iw", "work",
    "darg", "dres", "diw", "dwork", "xn", "uc", "solver",
)  # fmt: skip
NW_BUFFERS = ("wp", "lwp", "w0", "lw0", "wout", "lwout", "first_w", "first_lw")
NG_BUFFERS = ("lgp", "lg0", "gout", "lgout", "first_lg")
KINDS = {Classic: 0, Reuse: 1, Periodic: 2}
STATUS_OF: dict[int, Status] = {0: "ok", 1: "state_violation", 2: "nonfinite", 3: "max_steps"}
DONE, FALLBACK = 0, 1
# The generated code's checkout/release of memory slots is not thread-safe (Dask workers
# build a loop per thread): one thread at a time.
_SLOTS = threading.Lock()

_SOURCE = program_source(resources.files(__package__), "compiled_loop")


@dataclass(frozen=True)
class Handback:
    """What the loop hands an unconverged compiled solve to, in this order (the order of
    :class:`~satmpc_bench.solvers.fallback.FallbackSolver` and of the Riccati SQP's own
    call; the worker builds it from the solver plan's fallback chain).

    ``stall_check``: confirms a compiled solve that stalled at a KKT point, as the
    library solver accepts it (BufferedSqp.confirms_stall); ``restart``: the closed
    loop's own solver, from the primal start alone (fallback.restarts); ``second``: a
    solver tried from the same start, multipliers included, after the restart (the
    multiple-shooting one behind the Riccati solver, as riccati.RiccatiSqp's call does);
    then the reference, then ``rescue``: the retries before "infeasible".
    """

    stall_check: StallCheck | None = None
    restart: OCPSolver | None = None
    second: OCPSolver | None = None
    rescue: RescueFn | None = None


class CompiledLoop:
    """One worker thread's compiled closed loop (its own solver memory and buffers).

    Build with :meth:`build`, which returns None where the library cannot be had (no
    compiler; the caller keeps the Python loop, which gives the same trajectories).
    """

    def __init__(
        self,
        problem: Problem,
        lib: ctypes.CDLL,
        solver_lib: ctypes.CDLL,
        solver_name: str,
        tol_pr: float,
        tol_du: float,
        reference: OCPSolver,
        handback: Handback,
    ) -> None:
        self.problem = problem
        self.reference = reference
        self.handback = handback
        self._lib = lib
        self._loop = lib.satmpc_loop
        self._loop.restype = ctypes.c_int
        self._loop.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        n, m, N = problem.n, problem.m, problem.horizon
        nw, ng = N * (n + m), n * N + 1
        self._iv = np.zeros(len(INTS), dtype=np.int64)
        self._dv = np.zeros(len(DOUBLES))
        for key, value in (("n", n), ("m", m), ("horizon", N), ("nw", nw), ("ng", ng)):
            self._iv[INTS.index(key)] = value
        self._dv[DOUBLES.index("alpha")] = problem.alpha
        self._dv[DOUBLES.index("tol_pr")] = tol_pr
        self._dv[DOUBLES.index("tol_du")] = tol_du
        self._solver_lib = solver_lib  # keeps the solver's library loaded
        # CasADi's generated-code interface (void incref(void), int checkout(void), void
        # release(int), int work(casadi_int*, casadi_int*, casadi_int*, casadi_int*)).
        incref = getattr(solver_lib, f"{solver_name}_incref")
        incref.restype, incref.argtypes = None, []
        incref()
        checkout = getattr(solver_lib, f"{solver_name}_checkout")
        checkout.restype, checkout.argtypes = ctypes.c_int, []
        with _SLOTS:
            self._mem = int(checkout())  # this loop's own memory slot (-1: none left)
        self._release = getattr(solver_lib, f"{solver_name}_release")
        self._release.restype, self._release.argtypes = None, [ctypes.c_int]
        if self._mem < 0:
            raise OSError(f"{solver_name}: no free memory slot")
        self._iv[INTS.index("mem")] = self._mem
        self._solver_address = ctypes.cast(getattr(solver_lib, solver_name), ctypes.c_void_p)
        sizes: dict[str, NDArray[Any]] = {}
        for prefix, owner, name in (("", solver_lib, solver_name), ("d", lib, "satmpc_dyn")):
            work = getattr(owner, f"{name}_work")
            work.restype, work.argtypes = ctypes.c_int, [ctypes.POINTER(ctypes.c_longlong)] * 4
            cells = [ctypes.c_longlong() for _ in range(4)]
            work(*(ctypes.byref(c) for c in cells))
            sz_arg, sz_res, sz_iw, sz_w = (max(int(c.value), 1) for c in cells)
            sizes[f"{prefix}arg"] = np.zeros(sz_arg, dtype=np.uint64)
            sizes[f"{prefix}res"] = np.zeros(sz_res, dtype=np.uint64)
            sizes[f"{prefix}iw"] = np.zeros(sz_iw, dtype=np.int64)
            sizes[f"{prefix}work"] = np.zeros(sz_w)
        self._fixed: dict[str, NDArray[Any]] = {
            **sizes,
            "u_min": np.ascontiguousarray(problem.u_min, dtype=float),
            "u_max": np.ascontiguousarray(problem.u_max, dtype=float),
            "Q": np.ascontiguousarray(problem.Q, dtype=float),
            "R": np.ascontiguousarray(problem.R, dtype=float),
            "P": np.ascontiguousarray(problem.P, dtype=float),
            "x_lo": np.zeros(n),
            "x_hi": np.zeros(n),
            "x": np.zeros(n),
            "xn": np.zeros(n),
            "uc": np.zeros(m),
            "par": np.zeros(n),
            "kkt": np.zeros(2),
            **{k: np.zeros(nw) for k in NW_BUFFERS},
            **{k: np.zeros(ng) for k in NG_BUFFERS},
            "plan_u": np.zeros(N * m),
        }
        self._steps = -1
        self._ptrs: Any = None
        self._resize(200)

    @classmethod
    def build(
        cls,
        problem: Problem,
        solver: tuple[Path, str],
        tol_pr: float,
        tol_du: float,
        reference: OCPSolver,
        handback: Handback | None = None,
    ) -> CompiledLoop | None:
        """The loop around ``solver`` (the compiled solver's library and function name),
        or None. Only the loop and the model's map are compiled here (a few KB of C);
        the solver is the very function the library path calls."""
        functions, source = cls.program(problem)
        try:
            solver_lib = ctypes.CDLL(str(solver[0]))
            for attempt in (False, True):
                path = library("satmpc_loop", functions, extra=source, replace=attempt)
                if path is None:
                    return None
                try:
                    lib = ctypes.CDLL(str(path))
                except OSError:  # a damaged file in the cache: compile anew, once
                    continue
                return cls(
                    problem, lib, solver_lib, solver[1], tol_pr, tol_du, reference,
                    handback or Handback(),
                )  # fmt: skip
        except (OSError, RuntimeError) as err:  # an unwritable cache, a broken library
            note(f"the compiled closed loop is unavailable ({type(err).__name__}: {err})")
        return None

    @staticmethod
    def program(problem: Problem) -> tuple[list[ca.Function], str]:
        """The model's map (the one CasADi function the loop calls besides the solver) and
        the loop's C source: the buffer layout's defines, then ``compiled_loop.c``."""
        dyn = map_function(problem, "satmpc_dyn")
        defines = [f"#define I_{k} {i}" for i, k in enumerate(INTS)]
        defines += [f"#define D_{k} {i}" for i, k in enumerate(DOUBLES)]
        defines += [f"#define P_{k} {i}" for i, k in enumerate(POINTERS)]
        defines += [f"#define DONE {DONE}", f"#define FALLBACK {FALLBACK}"]
        return [dyn], "\n".join(defines) + "\n" + _SOURCE

    def __del__(self) -> None:
        # Give the slot back: a process builds a worker per experiment and thread, and
        # the generated code has a fixed number of slots (compiled.MAX_THREADS).
        if getattr(self, "_mem", -1) >= 0:
            with _SLOTS:
                self._release(self._mem)
            self._mem = -1

    def _resize(self, max_steps: int) -> None:
        """Output buffers for trajectories of up to ``max_steps`` steps."""
        if max_steps <= self._steps:
            return
        n, m = self.problem.n, self.problem.m
        self._out: dict[str, NDArray[Any]] = {
            "xs": np.zeros((max_steps + 1) * n),
            "us": np.zeros(max(max_steps, 1) * m),
            "flags": np.zeros(max(max_steps, 1), dtype=np.int8),
            "secs": np.zeros(max_steps + 1),
            "dist": np.zeros(max(max_steps, 1) * n),
        }
        arrays = {**self._fixed, **self._out}
        addresses: dict[str, int | None] = {k: a.ctypes.data for k, a in arrays.items()}
        addresses["solver"] = self._solver_address.value
        self._ptrs = (ctypes.c_void_p * len(POINTERS))(*(addresses[k] for k in POINTERS))
        self._steps = max_steps

    @staticmethod
    def supports(policy: Policy) -> bool:
        """Can this loop run ``policy``? (Its built-in, plan-only ones.)"""
        return type(policy) in KINDS

    def run(
        self,
        x0: FloatArray,
        policy: Policy,
        first: Solution,
        *,
        sat_tol: float,
        max_steps: int,
        state_tol: float,
        disturbance: FloatArray | None,
    ) -> Trajectory:
        """The trajectory :func:`~satmpc_bench.simulation.closed_loop.closed_loop` gives for these
        arguments with ``warm_start=True`` and the worker's fallback solver."""
        pb = self.problem
        n, m = pb.n, pb.m
        self._resize(max_steps)
        iv, dv, fx, out = self._iv, self._dv, self._fixed, self._out
        idx = INTS.index
        iv[idx("kind")] = KINDS[type(policy)]
        if type(policy) is Reuse:
            o = policy.options
            assert isinstance(o, ReuseOptions)
            iv[idx("reuse_every")] = o.reuse_rule == "every"
            iv[idx("min_run")] = o.min_run
            iv[idx("max_reuse")] = -1 if o.max_reuse is None else o.max_reuse
        elif type(policy) is Periodic:
            assert isinstance(policy.options, PeriodicOptions)
            iv[idx("every")] = policy.options.every
        iv[idx("max_steps")] = max_steps
        for key in ("k", "n_nlp", "j", "plan_len", "have_lam", "pending", "status"):
            iv[idx(key)] = 0
        iv[idx("has_dist")] = disturbance is not None
        if disturbance is not None:
            out["dist"][: disturbance.size] = disturbance.ravel()
        fx["x_lo"][:] = pb.x_min - state_tol
        fx["x_hi"][:] = pb.x_max + state_tol
        x0 = np.asarray(x0, dtype=float)
        fx["x"][:] = x0
        out["xs"][:n] = x0
        fx["first_w"][:] = first.w if first.w is not None else join_w(first.u, first.x)
        has_lam = first.lam_w is not None and first.lam_g is not None
        if has_lam:
            fx["first_lw"][:] = first.lam_w
            fx["first_lg"][:] = first.lam_g
        iv[idx("first_avail")] = 1
        iv[idx("first_lam")] = has_lam
        dv[DOUBLES.index("first_seconds")] = first.seconds
        dv[DOUBLES.index("sat_tol")] = sat_tol
        dv[DOUBLES.index("cost")] = 0.0
        # Per NLP, where it is not the compiled solver's (-1 iterations, "sqp").
        iterations: dict[int, int] = {0: first.iterations}
        names: dict[int, str] = {0: first.solver}
        fell: dict[int, bool] = {0: first.fallback}
        status: Status = "ok"
        detail = ""
        retried: list[tuple[int, str]] = []  # as closed_loop's: NLPs a retry answered
        while True:
            code = self._loop(iv.ctypes.data, dv.ctypes.data, self._ptrs)
            if code == DONE:
                status = STATUS_OF[int(iv[idx("status")])]
                break
            i = int(iv[idx("n_nlp")])
            x = fx["x"].copy()
            check = self.handback.stall_check
            t0 = time.perf_counter()
            confirmed = check is not None and check.confirms_stall(
                fx["wout"], fx["gout"], fx["lwout"], fx["lgout"], fx["kkt"], x
            )
            out["secs"][i] += time.perf_counter() - t0
            if confirmed:  # as the solver's own call would accept it: the SQP's answer
                assert check is not None
                fx["wp"][:], fx["lwp"][:], fx["lgp"][:] = check.w, check.lam_w, check.lam_g
                iv[idx("have_lam")] = 1
                iv[idx("n_nlp")] = i + 1
                iv[idx("pending")] = 1
                continue
            # Where the solver did not converge: the cascade (fallback.answer_failed), as
            # FallbackSolver's: once more from the primal start alone, then a second
            # solver from the start with its multipliers (the multiple shooting behind
            # the Riccati one: the order of RiccatiSqp's own call, which its docstring
            # explains), then the reference from a cold start, then its retries from the
            # shifted previous plan (the Python loop's warm start).
            w0 = fx["w0"].copy()
            u0, x0s = pb.layout.split(w0, x)
            have_lam = bool(iv[idx("have_lam")])
            back = self.handback
            tries: list[tuple[OCPSolver, Solution | None]] = []
            if back.restart is not None and have_lam:
                tries.append(
                    (back.restart, Solution(u0, x0s, True, "guess", 0, 0.0, "shift", w=w0))
                )
            if back.second is not None:
                lw0, lg0 = (fx["lw0"].copy(), fx["lg0"].copy()) if have_lam else (None, None)
                guess = Solution(
                    u0, x0s, True, "guess", 0, 0.0, "shift", w=w0, lam_w=lw0, lam_g=lg0
                )
                tries.append((back.second, guess))
            # The shifted previous plan, as the Python loop's warm start would be.
            w = pb.layout.shift(fx["wp"].copy(), pb.step)
            u_p, x_p = pb.layout.split(w, x)
            plan = Solution(u_p, x_p, True, "guess", 0, 0.0, "shift", w=w)
            failed = Solution(u0, x0s, False, "compiled solve failed", -1, 0.0, "sqp", w=w0)
            got = answer_failed(
                x, failed, reference=self.reference, tries=tries, rescue=back.rescue,
                starts=[("shifted plan", plan)],
            )  # fmt: skip
            out["secs"][i] += got.seconds  # (the compiled attempt's time is in already)
            iterations[i] = got.iterations
            names[i] = got.solver
            fell[i] = got.fallback
            iv[idx("n_nlp")] = i + 1
            if got.retried_from is not None:
                retried.append((i + 1, got.retried_from))
            if not got.success:
                status, detail = "infeasible", got.status
                break
            if not got.fallback:  # a try answered: its iterate and multipliers
                assert got.w is not None
                assert got.lam_w is not None and got.lam_g is not None
                fx["wp"][:], fx["lwp"][:], fx["lgp"][:] = got.w, got.lam_w, got.lam_g
                iv[idx("have_lam")] = 1
            else:  # the reference's (or a retry's) plan, without multipliers
                fx["wp"][:] = join_w(got.u, got.x)
                iv[idx("have_lam")] = 0
            iv[idx("pending")] = 1
        k, n_nlp = int(iv[idx("k")]), int(iv[idx("n_nlp")])
        xs = out["xs"][: (k + 1) * n].reshape(k + 1, n).copy()
        us = out["us"][: k * m].reshape(k, m).copy()
        if status == "nonfinite":
            detail = self._nonfinite_detail(xs, us, disturbance)
        iters = np.full(n_nlp, -1, dtype=np.int64)
        solvers = ["sqp"] * n_nlp
        fallbacks = np.zeros(n_nlp, dtype=bool)
        for i, v in iterations.items():
            if i < n_nlp:
                iters[i] = v
                solvers[i] = names[i]
                fallbacks[i] = fell[i]
        return Trajectory(
            status=status,
            n_nlp=n_nlp,
            cost=float(dv[DOUBLES.index("cost")]),
            n_steps=k,
            x=xs,
            u=us,
            nlp=out["flags"][:k].astype(bool),
            solve_seconds=out["secs"][:n_nlp].copy(),
            iterations=iters,
            detail=detail,
            retried=tuple(retried),
            solvers=solvers,
            fallbacks=fallbacks,
        )

    def _nonfinite_detail(
        self, xs: FloatArray, us: FloatArray, disturbance: FloatArray | None
    ) -> str:
        """The Python loop's detail for a state that is not finite: the model's own error
        where stepping it in Python raises (that state is then NaN, as there)."""
        k = us.shape[0]
        if k == 0:
            return "the simulated state is not finite"
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                self.problem.step(xs[k - 1], us[k - 1])
        except (OverflowError, ValueError, ZeroDivisionError) as err:
            xs[k] = np.nan
            return f"the model raised {type(err).__name__}: {err}"
        return "the simulated state is not finite"
