"""The quick feasibility test's SQP in C, with each QP solved condensed.

The quick test (:class:`satmpc_bench.feasibility.quick.SqpFeasibility`) is CasADi's
``sqpmethod`` on the multiple-shooting NLP with a convex Hessian and DAQP for its QPs.
DAQP is dense: each QP's 24 dynamics equalities enter its active set one by one, which
is ~60 % of the test (``update_LDL_add``, ``update_Rinv``, ``update_M`` in ``perf``). The
*same* QP, with the states eliminated through its own linearised dynamics
(dx(k+1) = A dx(k) + B du(k) - g(k)), is a dense QP in the inputs only; its solution is the
multiple-shooting QP's, and the dynamics' multipliers follow from stationarity in the
states (the adjoint recursion). So this module runs ``sqpmethod``'s own loop, written
out in C as CasADi generates it (evaluate; test convergence; QP; penalty
sigma = max(sigma, 1.01 |dlam|); l1-merit Armijo line search, 3 steps of 0.8; multiplier
update), around condensed QPs, and returns the same iterates up to rounding where every
QP is feasible. Where a QP is infeasible the two solvers' partial answers differ (as
DAQP's and qrqp's did): the verdict is what the study checks (identical at every
lattice point and draw of the paper's study, docs/performance.md).

Only as compiled C, only where the problem has the multiple-shooting structure this
relies on (checked at build) and DAQP's headers ship with CasADi.
"""

from __future__ import annotations

import ctypes
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem
from satmpc_bench.native.cache import daqp_available, fingerprint, library
from satmpc_bench.native.csource import doubles, ints, program_source
from satmpc_bench.solvers.nlp import build_nlp, check_states, convex_hessian, map_function

_SOURCE = program_source(resources.files(__package__), "quick_sqp")


class QuickCode(IntEnum):
    """What ``satmpc_quick_sqp`` and ``satmpc_quick_test`` return (quick_sqp.c's enum
    satmpc_quick_code, whose values :func:`program` writes from this class)."""

    OK = 0  # the SQP stopped (converged or at a limit); the test: u, xs and viol are set
    EVAL_FAILED = 1  # a generated function failed; the SQP: its last iterate is returned
    GUESS_NOT_FINITE = 2  # the test: the rollout of u = 0 left the finite numbers
    INPUTS_NOT_FINITE = 3  # the test: the SQP's inputs are not finite ("unsure")


_DOUBLES = ctypes.POINTER(ctypes.c_double)
_INT = ctypes.POINTER(ctypes.c_int)
_CASADI_INTS = ctypes.POINTER(ctypes.c_longlong)  # casadi_int: long long in CasADi's code


class QuickSqp:
    """x0, w0 -> the quick test's last iterate w (and its iteration count), in C.

    The workspace (CasADi's and the program's, sized by the library itself) is allocated
    once here and passed to every call: nothing is allocated per call. Not shared between
    threads (each worker thread builds its own, as it builds its solvers)."""

    def __init__(self, lib: ctypes.CDLL, nw: int, path: Path, n: int, m: int, N: int) -> None:
        self.path = path
        self._fn = lib.satmpc_quick_sqp
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, _INT, _DOUBLES, _CASADI_INTS, _INT]
        self._whole = lib.satmpc_quick_test
        self._whole.restype = ctypes.c_int
        self._whole.argtypes = [
            _DOUBLES,
            _DOUBLES,
            _DOUBLES,
            _INT,
            _DOUBLES,
            _DOUBLES,
            _CASADI_INTS,
            _INT,
        ]
        sizes = []
        for name in ("satmpc_quick_work_doubles", "satmpc_quick_work_ints"):
            size_fn = getattr(lib, name)
            size_fn.restype, size_fn.argtypes = ctypes.c_size_t, []
            sizes.append(int(size_fn()))
        self._work = np.zeros(sizes[0])
        self._iwork = np.zeros(sizes[1], dtype=np.int64)
        self._lib = lib
        self._w0 = np.zeros(nw)
        self._out = np.zeros(nw)
        self._u = np.zeros((N, m))
        self._xs = np.zeros((N + 1, n))
        self._viol = ctypes.c_double(0.0)
        self._iters = ctypes.c_int(0)
        self._qp_failures = ctypes.c_int(0)
        self._work_args = (
            self._work.ctypes.data_as(_DOUBLES),
            self._iwork.ctypes.data_as(_CASADI_INTS),
            ctypes.byref(self._qp_failures),
        )

    def __call__(self, w0: FloatArray, x0: FloatArray) -> tuple[FloatArray, int]:
        """The SQP's last iterate and iterations. Where an evaluation failed
        (QuickCode.EVAL_FAILED) that is the iterate it reached, as CasADi's ``sqpmethod``
        returns it: the caller clips its inputs and checks their rollout, a certificate
        that is checked, never trusted, so the code changes nothing downstream."""
        self._w0[:] = w0
        p = np.ascontiguousarray(x0, dtype=float)
        QuickCode(
            self._fn(
                self._w0.ctypes.data_as(_DOUBLES),
                p.ctypes.data_as(_DOUBLES),
                self._out.ctypes.data_as(_DOUBLES),
                ctypes.byref(self._iters),
                *self._work_args,
            )
        )  # (a value outside the enum: a broken library, raised)
        return self._out.copy(), int(self._iters.value)

    def test(self, x0: FloatArray) -> tuple[QuickCode, FloatArray, FloatArray, int, float]:
        """The whole quick test in one call (guess, SQP, clipped inputs, their rollout and
        its largest violation): ``(QuickCode.OK, u, xs, iterations, violation)``, else the
        code that says why not (see QuickCode; GUESS_NOT_FINITE: the model's errors are
        Python's to name). Saves the Python around the SQP, ~40 % of a quick test."""
        p = np.ascontiguousarray(x0, dtype=float)
        code = QuickCode(
            self._whole(
                p.ctypes.data_as(_DOUBLES),
                self._u.ctypes.data_as(_DOUBLES),
                self._xs.ctypes.data_as(_DOUBLES),
                ctypes.byref(self._iters),
                ctypes.byref(self._viol),
                *self._work_args,
            )
        )
        return code, self._u.copy(), self._xs.copy(), int(self._iters.value), self._viol.value

    @property
    def qp_failures(self) -> int:
        """QPs of the last call whose solver (DAQP) reported a failure: the SQP goes on
        with such a QP's answer, as ``sqpmethod`` does."""
        return int(self._qp_failures.value)

    @property
    def check_key(self) -> str:
        """The key under which this library's self-check is remembered."""
        return fingerprint("quick_sqp", self.path.name)

    @property
    def whole_check_key(self) -> str:
        """The key under which the whole test's bit-for-bit check is remembered."""
        return fingerprint("quick_test", self.path.name)

    def agrees(self, problem: Problem, library: Any) -> bool:
        """Does it return the library ``sqpmethod``'s iterate (``library``: the quick test's
        :class:`satmpc_bench.solvers.buffered.BufferedSqp`) wherever that one converges, at the
        centre of the sampling box and eight seeded random states?"""
        u0 = np.zeros((problem.horizon, problem.m))
        for x0 in check_states(problem):
            xs = np.tile(x0, (problem.horizon + 1, 1))
            w0 = np.hstack([u0, xs[1:]]).ravel()
            w_lib, ok, *_ = library(w0, x0)
            w_c, _ = self(w0, x0)
            if ok and not np.allclose(w_c, w_lib, rtol=1e-8, atol=1e-8):
                return False
        return True


def build(problem: Problem, max_iter: int, tol_pr: float, tol_du: float) -> QuickSqp | None:
    """The compiled quick-test SQP, or None (no DAQP, no compiler, another structure)."""
    if not daqp_available():
        return None
    got = program(problem, max_iter, tol_pr, tol_du)
    if got is None:
        return None
    functions, source = got
    nw = int(functions[0].size1_in(0))
    path = library("satmpc_quick", functions, extra=source)
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    return QuickSqp(lib, nw, path, problem.n, problem.m, problem.horizon)


def program(
    problem: Problem, max_iter: int, tol_pr: float, tol_du: float
) -> tuple[list[ca.Function], str] | None:
    """The CasADi functions the quick test calls and its C source (the problem's
    defines, then ``quick_sqp.c``); None where the NLP lacks the structure the condensing
    relies on."""
    nlp, bounds = build_nlp(problem)
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    nw, ng = w.shape[0], g.shape[0]
    layout = problem.layout
    n, N = problem.n, problem.horizon
    nxs = n * N
    ui, xi = layout.u_index, layout.x_index()
    jac = ca.jacobian(g, w)
    # The structure the condensing relies on: dynamics row r has a unit entry at its
    # state's column and nothing to the right of it; rows past the dynamics are the rest.
    state_of_row = [int(v) for v in xi]
    dense_jac = ca.Function("j", [w, p], [ca.densify(jac)])
    probe = np.asarray(dense_jac(np.linspace(0.1, 0.9, nw), np.linspace(0.2, 0.8, n)))
    sp = jac.sparsity()
    for r in range(nxs):
        v = state_of_row[r]
        cols = [c for c in range(nw) if sp.has_nz(r, c)]
        if probe[r, v] != 1.0 or max(cols) != v:
            return None
    hess = convex_hessian(nlp)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ng)
    fgj = ca.Function(
        "satmpc_fgj", [w, p], [nlp["f"], ca.gradient(nlp["f"], w), g, ca.densify(jac).T]
    )  # J transposed: CasADi's column-major dense is then J row-major in C
    fg = ca.Function("satmpc_fg", [w, p], [nlp["f"], g])
    h = hess(w, p, lam_f, lam_g)
    hess_fn = ca.Function("satmpc_hess", [w, p, lam_f, lam_g], [h])  # sparse, CCS
    h_sp = hess_fn.sparsity_out(0)
    nu_, na = len(ui), nxs + (ng - nxs)
    qp = ca.conic(
        "satmpc_cqp",
        "daqp",
        {"h": ca.Sparsity.dense(nu_, nu_), "a": ca.Sparsity.dense(na, nu_)},
        {"error_on_fail": False},
    )
    row_of = [-1] * nw
    for r, v in enumerate(state_of_row):
        row_of[v] = r
    ucol_of = [0] * nw
    for j, v in enumerate(ui):
        ucol_of[int(v)] = j
    lbz = np.r_[bounds["lbx"], bounds["lbg"]]
    ubz = np.r_[bounds["ubx"], bounds["ubg"]]
    dyn = map_function(problem, "satmpc_qdyn")  # the guess's and certificate's rollouts
    functions = [fgj, fg, hess_fn, qp, dyn]
    sz = [(f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()) for f in functions]
    defines = "\n".join(
        [
            f"#define NW {nw}",
            f"#define NG {ng}",
            f"#define NU {nu_}",
            f"#define NXS {nxs}",
            f"#define NA {na}",
            f"#define MAX_ITER {int(max_iter)}",
            "#define MAX_ITER_LS 3",
            f"#define TOL_PR {tol_pr!r}",
            f"#define TOL_DU {tol_du!r}",
            "#define MIN_STEP 1e-10",
            f"#define SZ_IW {max(s[2] for s in sz)}",
            f"#define SZ_W {max(s[3] for s in sz)}",
            f"#define ARG_MAX {max(max(s[0] for s in sz), 8)}",
            f"#define RES_MAX {max(max(s[1] for s in sz), 8)}",
            f"#define QP_SZ_ARG {max(sz[3][0], 12)}",
            f"#define QP_SZ_RES {max(sz[3][1], 4)}",
            *(f"#define QS_{code.name} {code.value}" for code in QuickCode),
            ints("ROW_OF", row_of, "int"),
            ints("UCOL_OF", ucol_of, "int"),
            ints("X_INDEX", xi, "int"),
            ints("U_INDEX", ui, "int"),
            ints("STATE_OF_ROW", state_of_row, "int"),
            ints("H_COLIND", h_sp.colind(), "int"),
            ints("H_ROW", h_sp.row(), "int"),
            f"#define QT_NX {n}",
            f"#define QT_NM {problem.m}",
            f"#define QT_N {N}",
            f"#define ALPHA {float(problem.alpha)!r}",
            doubles("PMAT", np.asarray(problem.P, dtype=float).ravel()),
            doubles("X_MIN", problem.x_min),
            doubles("X_MAX", problem.x_max),
            doubles("U_MIN", problem.u_min),
            doubles("U_MAX", problem.u_max),
            doubles("LBZ", lbz),
            doubles("UBZ", ubz),
        ]
    )
    return functions, defines + "\n" + _SOURCE
