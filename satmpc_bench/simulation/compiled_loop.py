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
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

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
from satmpc_bench.simulation.closed_loop import Status, Trajectory
from satmpc_bench.solvers.nlp import map_function

FloatArray = NDArray[np.float64]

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

_SOURCE = r"""
#include <math.h>
#include <string.h>
#include <time.h>

/* satmpc-bench: the closed loop of one trajectory (see compiled_loop.py). */
@DEFINES@
#define IV(name) iv[I_##name]
#define PTR(type, name) ((type)p[P_##name])
/* The compiled solver (a function of the solver's own library, passed by address). */
typedef int (*satmpc_solver_t)(const casadi_real **, casadi_real **, casadi_int *,
                               casadi_real *, int);

static double satmpc_now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* x+ = f(x, u), the model's map as generated C. */
static void satmpc_step(void **p, const double *x, const double *u, double *out) {
  const casadi_real **arg = PTR(const casadi_real **, darg);
  casadi_real **res = PTR(casadi_real **, dres);
  arg[0] = x;
  arg[1] = u;
  res[0] = out;
  @DYN@(arg, res, PTR(casadi_int *, diw), PTR(casadi_real *, dwork), 0);
}

/* (v @ A) @ v, summed in the order NumPy's matmul writes it. */
static double satmpc_quad(const double *A, const double *v, long long n) {
  double s = 0.0;
  for (long long c = 0; c < n; c++) {
    double t = 0.0;
    for (long long r = 0; r < n; r++) t += v[r] * A[r * n + c];
    s += t * v[c];
  }
  return s;
}

/* The decision vector one step later (Layout.shift), from src into dst. */
static void satmpc_shift_w(void **p, long long *iv, const double *src, double *dst) {
  long long n = IV(n), b = IV(n) + IV(m), nw = IV(nw);
  memcpy(dst, src + b, (size_t)(nw - b) * sizeof(double));
  memcpy(dst + nw - b, src + nw - b, (size_t)(b - n) * sizeof(double));
  satmpc_step(p, src + nw - n, src + nw - b, dst + nw - n);
}

/* The multipliers one step later (Layout.shift_duals). */
static void satmpc_shift_duals(long long *iv, const double *lw, const double *lg,
                               double *dw, double *dg) {
  long long n = IV(n), b = IV(n) + IV(m), nw = IV(nw), ng = IV(ng);
  memcpy(dw, lw + b, (size_t)(nw - b) * sizeof(double));
  memcpy(dw + nw - b, lw + nw - b, (size_t)b * sizeof(double));
  memcpy(dg, lg + n, (size_t)(ng - 1 - n) * sizeof(double));
  memcpy(dg + ng - 1 - n, lg + ng - 1 - n, (size_t)(n + 1) * sizeof(double));
}

/* policies.saturation(...).run: leading inputs at the bound u(0) is at (0: none). */
static long long satmpc_run(void **p, long long *iv, double tol) {
  long long N = IV(horizon), m = IV(m), run = N;
  const double *U = PTR(const double *, plan_u);
  const double *lo = PTR(const double *, u_min), *hi = PTR(const double *, u_max);
  for (long long i = 0; i < m; i++) {
    int at_lo = fabs(U[i] - lo[i]) <= tol, at_hi = fabs(U[i] - hi[i]) <= tol;
    if (!at_lo && !at_hi) return 0;
    long long r = N;
    for (long long k = 0; k < N; k++) {
      double v = U[k * m + i];
      int same = at_lo ? fabs(v - lo[i]) <= tol : fabs(v - hi[i]) <= tol;
      if (!same) { r = k; break; }
    }
    if (r < run) run = r;
  }
  return run;
}

/* How many predicted inputs to apply (Policy.plan of classic, reuse, periodic). */
static long long satmpc_plan(void **p, long long *iv, double *dv) {
  if (IV(kind) == 2) return IV(every) < IV(horizon) ? IV(every) : IV(horizon);
  if (IV(kind) != 1) return 1;
  if (!IV(reuse_every) && IV(n_nlp) != 1) return 1;
  long long run = satmpc_run(p, iv, dv[D_sat_tol]);
  if (run < (IV(min_run) > 2 ? IV(min_run) : 2)) return 1;
  if (IV(max_reuse) >= 0 && 1 + IV(max_reuse) < run) return 1 + IV(max_reuse);
  return run;
}

static int satmpc_finite(const double *v, long long n) {
  for (long long i = 0; i < n; i++)
    if (!isfinite(v[i])) return 0;
  return 1;
}

/* Run the loop from the state in iv/dv/p until it ends (DONE, status set) or a solve
   did not converge (FALLBACK: Python solves, stores the answer, sets pending, calls
   again). */
CASADI_SYMBOL_EXPORT int satmpc_loop(long long *iv, double *dv, void **p) {
  long long n = IV(n), m = IV(m), N = IV(horizon), nw = IV(nw), ng = IV(ng);
  long long b = n + m;
  double *x = PTR(double *, x), *wp = PTR(double *, wp);
  double *lwp = PTR(double *, lwp), *lgp = PTR(double *, lgp);
  double *plan_u = PTR(double *, plan_u), *secs = PTR(double *, secs);
  double *xs = PTR(double *, xs), *us = PTR(double *, us), *uc = PTR(double *, uc);
  double *w0 = PTR(double *, w0), *lw0 = PTR(double *, lw0), *lg0 = PTR(double *, lg0);
  double *xn = PTR(double *, xn);
  signed char *flags = PTR(signed char *, flags);
  const double *x_lo = PTR(const double *, x_lo), *x_hi = PTR(const double *, x_hi);
  const double *u_min = PTR(const double *, u_min), *u_max = PTR(const double *, u_max);
  const double *dist = PTR(const double *, dist);
  for (;;) {
    int solved = 0;
    const double *u;
    if (IV(pending)) {
      IV(pending) = 0;
      goto have_solution;
    }
    for (long long i = 0; i < n; i++)
      if (x[i] < x_lo[i] || x[i] > x_hi[i]) { IV(status) = 1; return DONE; }
    if (!satmpc_finite(x, n)) { IV(status) = 2; return DONE; }
    if (satmpc_quad(PTR(const double *, P), x, n) <= dv[D_alpha]) { IV(status) = 0; return DONE; }
    if (IV(k) >= IV(max_steps)) { IV(status) = 3; return DONE; }
    if (IV(j) < IV(plan_len)) {
      u = plan_u + IV(j) * m;
      IV(j) += 1;
      /* keep the warm start aligned with the open-loop plan being applied */
      satmpc_shift_w(p, iv, wp, w0);
      memcpy(wp, w0, (size_t)nw * sizeof(double));
      if (IV(have_lam)) {
        satmpc_shift_duals(iv, lwp, lgp, lw0, lg0);
        memcpy(lwp, lw0, (size_t)nw * sizeof(double));
        memcpy(lgp, lg0, (size_t)ng * sizeof(double));
      }
    } else {
      if (IV(k) == 0 && IV(first_avail)) {
        memcpy(wp, PTR(const double *, first_w), (size_t)nw * sizeof(double));
        IV(have_lam) = IV(first_lam);
        if (IV(first_lam)) {
          memcpy(lwp, PTR(const double *, first_lw), (size_t)nw * sizeof(double));
          memcpy(lgp, PTR(const double *, first_lg), (size_t)ng * sizeof(double));
        }
        secs[IV(n_nlp)] = dv[D_first_seconds];
        IV(n_nlp) += 1;
      } else {
        satmpc_shift_w(p, iv, wp, w0);
        if (IV(have_lam)) {
          satmpc_shift_duals(iv, lwp, lgp, lw0, lg0);
        } else {
          memset(lw0, 0, (size_t)nw * sizeof(double));
          memset(lg0, 0, (size_t)ng * sizeof(double));
        }
        memcpy(PTR(double *, par), x, (size_t)n * sizeof(double));
        const casadi_real **arg = PTR(const casadi_real **, arg);
        casadi_real **res = PTR(casadi_real **, res);
        arg[0] = w0;
        arg[1] = PTR(double *, par);
        arg[2] = lw0;
        arg[3] = lg0;
        res[0] = PTR(double *, wout);
        res[1] = PTR(double *, gout);
        res[2] = PTR(double *, lwout);
        res[3] = PTR(double *, lgout);
        res[4] = PTR(double *, kkt);
        double t0 = satmpc_now();
        satmpc_solver_t solve = (satmpc_solver_t)p[P_solver];
        solve(arg, res, PTR(casadi_int *, iw), PTR(casadi_real *, work), (int)IV(mem));
        secs[IV(n_nlp)] = satmpc_now() - t0;
        const double *kkt = PTR(const double *, kkt);
        int ok = kkt[0] < dv[D_tol_pr] && kkt[1] < dv[D_tol_du];
        ok = ok && satmpc_finite(res[0], nw) && satmpc_finite(res[1], ng);
        if (!ok) return FALLBACK; /* secs[n_nlp] holds this attempt's time */
        memcpy(wp, res[0], (size_t)nw * sizeof(double));
        memcpy(lwp, res[2], (size_t)nw * sizeof(double));
        memcpy(lgp, res[3], (size_t)ng * sizeof(double));
        IV(have_lam) = 1;
        IV(n_nlp) += 1;
      }
    have_solution:
      for (long long k = 0; k < N; k++)
        for (long long i = 0; i < m; i++) plan_u[k * m + i] = wp[k * b + i];
      u = plan_u;
      IV(j) = 1;
      IV(plan_len) = satmpc_plan(p, iv, dv);
      solved = 1;
    }
    for (long long i = 0; i < m; i++) {
      double v = u[i] > u_min[i] ? u[i] : u_min[i];
      uc[i] = v < u_max[i] ? v : u_max[i];
    }
    dv[D_cost] += satmpc_quad(PTR(const double *, Q), x, n) +
                  satmpc_quad(PTR(const double *, R), uc, m);
    satmpc_step(p, x, uc, xn);
    long long k = IV(k);
    if (IV(has_dist))
      for (long long i = 0; i < n; i++) xn[i] = xn[i] + dist[k * n + i];
    memcpy(us + k * m, uc, (size_t)m * sizeof(double));
    memcpy(xs + (k + 1) * n, xn, (size_t)n * sizeof(double));
    memcpy(x, xn, (size_t)n * sizeof(double));
    flags[k] = (signed char)solved;
    IV(k) = k + 1;
  }
}
"""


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
    ) -> None:
        self.problem = problem
        self.reference = reference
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
        getattr(solver_lib, f"{solver_name}_incref")()
        checkout = getattr(solver_lib, f"{solver_name}_checkout")
        checkout.restype = ctypes.c_int
        with _SLOTS:
            self._mem = int(checkout())  # this loop's own memory slot (-1: none left)
        self._release = getattr(solver_lib, f"{solver_name}_release")
        if self._mem < 0:
            raise OSError(f"{solver_name}: no free memory slot")
        self._iv[INTS.index("mem")] = self._mem
        self._solver_address = ctypes.cast(getattr(solver_lib, solver_name), ctypes.c_void_p)
        sizes: dict[str, NDArray[Any]] = {}
        for prefix, owner, name in (("", solver_lib, solver_name), ("d", lib, "satmpc_dyn")):
            work = getattr(owner, f"{name}_work")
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
    ) -> CompiledLoop | None:
        """The loop around ``solver`` (the compiled solver's library and function name),
        or None. Only the loop and the model's map are compiled here (a few KB of C);
        the solver is the very function the library path calls."""
        dyn = map_function(problem, "satmpc_dyn")
        defines = [f"#define I_{k} {i}" for i, k in enumerate(INTS)]
        defines += [f"#define D_{k} {i}" for i, k in enumerate(DOUBLES)]
        defines += [f"#define P_{k} {i}" for i, k in enumerate(POINTERS)]
        defines += [f"#define DONE {DONE}", f"#define FALLBACK {FALLBACK}"]
        source = _SOURCE.replace("@DEFINES@", "\n".join(defines)).replace("@DYN@", "satmpc_dyn")
        try:
            solver_lib = ctypes.CDLL(str(solver[0]))
            for attempt in (False, True):
                path = library("satmpc_loop", [dyn], extra=source, replace=attempt)
                if path is None:
                    return None
                try:
                    lib = ctypes.CDLL(str(path))
                except OSError:  # a damaged file in the cache: compile anew, once
                    continue
                return cls(problem, lib, solver_lib, solver[1], tol_pr, tol_du, reference)
        except (OSError, RuntimeError) as err:  # an unwritable cache, a broken library
            note(f"the compiled closed loop is unavailable ({type(err).__name__}: {err})")
        return None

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
        status: Status = "ok"
        detail = ""
        while True:
            code = self._loop(iv.ctypes.data, dv.ctypes.data, self._ptrs)
            if code == DONE:
                status = STATUS_OF[int(iv[idx("status")])]
                break
            # FALLBACK, as FallbackSolver: the reference from a cold start, both times.
            i = int(iv[idx("n_nlp")])
            x = fx["x"].copy()
            ref = self.reference.solve(x)
            out["secs"][i] += ref.seconds
            iterations[i] = ref.iterations
            names[i] = f"{ref.solver}(fallback)"
            iv[idx("n_nlp")] = i + 1
            if not ref.success:
                status, detail = "infeasible", ref.status
                break
            fx["wp"][:] = join_w(ref.u, ref.x)
            iv[idx("have_lam")] = 0
            iv[idx("pending")] = 1
        k, n_nlp = int(iv[idx("k")]), int(iv[idx("n_nlp")])
        xs = out["xs"][: (k + 1) * n].reshape(k + 1, n).copy()
        us = out["us"][: k * m].reshape(k, m).copy()
        if status == "nonfinite":
            detail = self._nonfinite_detail(xs, us, disturbance)
        iters = np.full(n_nlp, -1, dtype=np.int64)
        solvers = ["sqp"] * n_nlp
        for i, v in iterations.items():
            if i < n_nlp:
                iters[i] = v
                solvers[i] = names[i]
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
            solvers=solvers,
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
