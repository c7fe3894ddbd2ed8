"""The closed-loop NLP in condensed (single-shooting) form, solved by SQP with DAQP.

Why: in the multiple-shooting NLP every SQP iteration hands ``qrqp`` a sparse QP in
all N (n + m) variables, and ``qrqp`` refactorises its KKT matrix (sparse QR) at every
active-set change: over half of a warm closed-loop solve. Eliminating the states
(x(k+1) = f(x(k), u(k)) substituted, state bounds and the terminal set as nonlinear
constraints in u) leaves a dense QP in the N m inputs, whose Hessian (the reduced
Hessian of the Lagrangian) is positive definite near a strict local minimum; DAQP, a
dual active-set solver for dense strictly convex QPs, solves it in a few microseconds.
Measured on the paper's system (60 closed loops, warm starts, generated C, gcc -O3):
about two thirds of multiple shooting + qrqp's median solve time, every converged u
within 5e-10 of it (docs/performance-log.md, "solvers/condensed.py").

The solver is wrapped so that it is a drop-in replacement for the multiple-shooting
one: the same signature (w0, p, lam_w0, lam_g0) -> (w, g, lam_w, lam_g, kkt) in the
multiple-shooting layout and multipliers, and the same convergence test on the
multiple-shooting NLP (the dynamics' multipliers are recovered from stationarity in the
states by the adjoint recursion). Where the condensed SQP does not pass that test (DAQP
meets an indefinite Hessian, or SQP stalls: 2 of 610 warm solves in the measurement
above), the very same function runs the multiple-shooting SQP from the same warm start,
so such a solve ends exactly as the multiple-shooting SQP alone ends it, at the price of both.

Only as compiled C (DAQP's headers and static library ship with CasADi's wheel); where
that cannot be had, or the generated source is too large (long horizons, stiff models:
the substituted expressions grow with N), the multiple-shooting solver is used alone.
The first NLP at x0, which classifies a sample, stays multiple shooting: from a cold start
the two forms may find different local optima; from a warm start they agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem
from satmpc_bench.native.cache import (
    daqp_available,
    fingerprint,
    passes_self_check,
    source_bytes,
)
from satmpc_bench.native.cache import load_with_path as compiled_solver
from satmpc_bench.solvers.buffered import BufferedSqp, ExternalSqp
from satmpc_bench.solvers.nlp import (
    SQPMETHOD_QUIET,
    build_nlp,
    check_solutions,
    convergence_test,
)

# Bytes of generated C compiled at most, the multiple-shooting solver it falls back on
# (150-210 KB) included. The substituted expressions grow with N (and with a stiff
# model), and with them the cost of evaluating the dense derivatives: on the paper's
# system 210 / 366 / 806 / 2467 KB at N = 6 / 12 / 24 / 48; faster than multiple
# shooting at N = 6 and 12, slower at N = 24 (docs/performance-log.md, "MAX_SOURCE").
# With a second input (N = 12) it is 507 KB.
MAX_SOURCE = 600_000


def build_condensed_nlp(
    problem: Problem, ms_bounds: dict[str, FloatArray]
) -> tuple[dict[str, ca.SX], dict[str, FloatArray]]:
    """The NLP in u only: g = [x(1), ..., x(N), x(N)'P x(N)], same expressions as
    :func:`satmpc_bench.solvers.nlp.build_nlp`'s and its bounds ``ms_bounds`` (the states' become
    g's)."""
    n, m, N = problem.n, problem.m, problem.horizon
    layout = problem.layout
    p = ca.SX.sym("x0", n)
    U = [ca.SX.sym(f"u{k}", m) for k in range(N)]
    Q, R, P = (ca.DM(a) for a in (problem.Q, problem.R, problem.P))
    J = ca.SX(0)
    xk = p
    states: list[ca.SX] = []
    for k in range(N):
        J += ca.bilin(Q, xk, xk) + ca.bilin(R, U[k], U[k])
        xk = ca.vertcat(*problem.model.map(ca.vertsplit(xk), ca.vertsplit(U[k])))
        states.append(xk)
    J += ca.bilin(P, xk, xk)
    g = ca.vertcat(*states, ca.bilin(P, xk, xk))
    ui, xi = layout.u_index, layout.x_index()
    bounds = {
        "lbx": ms_bounds["lbx"][ui],
        "ubx": ms_bounds["ubx"][ui],
        "lbg": np.r_[ms_bounds["lbx"][xi], ms_bounds["lbg"][-1]],
        "ubg": np.r_[ms_bounds["ubx"][xi], ms_bounds["ubg"][-1]],
    }
    return {"x": ca.vertcat(*U), "f": J, "g": g, "p": p}, bounds


def _dynamics_multipliers(problem: Problem, nlp: dict[str, ca.SX]) -> ca.Function:
    """(w, p, lam_w, mu) -> the multipliers of the dynamics g_k = x(k+1) - f(x(k), u(k)).

    Stationarity of the multiple-shooting Lagrangian in x(j), j = 1..N:
    dJ/dx(j) + nu(j-1) - A(j)' nu(j) [j < N] + mu dT/dx(N) [j = N] + lam_x(j) = 0,
    solved backwards (A(j) = df/dx at (x(j), u(j))).
    """
    n, m, N = problem.n, problem.m, problem.horizon
    w, p = nlp["x"], nlp["p"]
    nw = w.shape[0]
    lam_w = ca.SX.sym("lam_w", nw)
    mu = ca.SX.sym("mu")
    layout = problem.layout
    grad = ca.gradient(nlp["f"] + mu * nlp["g"][-1], w)
    xs = [w[layout.x_index()[j * n : (j + 1) * n]] for j in range(N)]
    us = [w[layout.u_index[j * m : (j + 1) * m]] for j in range(N)]
    xv, uv = ca.SX.sym("x", n), ca.SX.sym("u", m)
    fx = ca.Function(
        "fx",
        [xv, uv],
        [ca.jacobian(ca.vertcat(*problem.model.map(ca.vertsplit(xv), ca.vertsplit(uv))), xv)],
    )
    nus: list[ca.SX] = [ca.SX.zeros(n, 1)] * N
    for j in range(N, 0, -1):  # x(j) is xs[j - 1]; nu(j - 1) is nus[j - 1]
        idx = layout.x_index()[(j - 1) * n : j * n]
        r = grad[idx] + lam_w[idx]
        if j < N:
            r = r - fx(xs[j - 1], us[j]).T @ nus[j]
        nus[j - 1] = -r
    return ca.Function("nu", [w, p, lam_w, mu], [ca.vertcat(*nus)])


def condensed_function(problem: Problem, ms: BufferedSqp, tol: float, max_iter: int) -> ca.Function:
    """The condensed SQP, then the multiple-shooting one where it does not converge, as one
    function in the multiple-shooting solver's signature (see the module docstring)."""
    nlp_ms, b_ms = build_nlp(problem)
    nlp, b = build_condensed_nlp(problem, b_ms)
    layout = problem.layout
    n, N = problem.n, problem.horizon
    ui, xi = layout.u_index, layout.x_index()
    opts: dict[str, Any] = {
        **SQPMETHOD_QUIET,
        "qpsol": "daqp",
        "qpsol_options": {"error_on_fail": False},
        "hessian_approximation": "exact",
        "tol_pr": tol,
        "tol_du": tol,
        "max_iter": max_iter,
        "min_step_size": 1e-20,
    }
    solver = ca.nlpsol(f"{ms.solver.name()}_condensed", "sqpmethod", nlp, opts)
    nw, ng = nlp_ms["x"].shape[0], nlp_ms["g"].shape[0]
    W0, P = ca.MX.sym("w0", nw), ca.MX.sym("p", n)
    L0, G0 = ca.MX.sym("lam_w0", nw), ca.MX.sym("lam_g0", ng)
    sol = solver(x0=W0[ui], p=P, lam_x0=L0[ui], lam_g0=ca.vertcat(L0[xi], G0[ng - 1]), **b)
    w = ca.MX.zeros(nw, 1)
    w[ui] = sol["x"]
    w[xi] = sol["g"][: n * N]
    lam_w = ca.MX.zeros(nw, 1)
    lam_w[ui] = sol["lam_x"]
    lam_w[xi] = sol["lam_g"][: n * N]
    mu = sol["lam_g"][n * N]
    lam_g = ca.vertcat(_dynamics_multipliers(problem, nlp_ms)(w, P, lam_w, mu), mu)
    # The multiple-shooting solver's own convergence test, on the condensed answer.
    g = ca.Function("g_ms", [nlp_ms["x"], nlp_ms["p"]], [nlp_ms["g"]])(w, P)
    kkt = convergence_test(nlp_ms, b_ms)(w, P, g, lam_w, lam_g)
    ok = ca.logic_and(kkt[0] < ms.tol_pr, kkt[1] < ms.tol_du)
    ms_fn = ms.kkt_function
    assert ms_fn is not None
    names = ("w", "g", "lam_w", "lam_g", "kkt")
    vals = [ca.MX.sym(k, ms_fn.sparsity_out(i)) for i, k in enumerate(names)]
    keep = ca.Function("keep", [W0, P, L0, G0, *vals], vals)
    again: list[ca.MX] = ms_fn.call([W0, P, L0, G0])
    redo = ca.Function("redo", [W0, P, L0, G0, *vals], again)
    pick = ca.Function.if_else("pick", keep, redo)
    mine = [ca.densify(v) for v in (w, g, lam_w, lam_g, kkt)]
    out: list[ca.MX] = pick.call([ok, W0, P, L0, G0, *mine])
    function: ca.Function = ca.Function(f"{ms.solver.name()}_condensed_kkt", [W0, P, L0, G0], out)
    return function


class CondensedSqp(ExternalSqp):
    """The buffered call of the compiled condensed function, always compiled (there is
    no library path, see the module docstring)."""

    def __init__(
        self, problem: Problem, external: ca.Function, path: Path, ms: BufferedSqp
    ) -> None:
        super().__init__(problem, external, path, ms)
        self.kkt_function = external
        self._stall_of = ms.stall_check  # the multiple-shooting library solver


def agrees(problem: Problem, ms: BufferedSqp, condensed: CondensedSqp) -> bool:
    """From the multiple-shooting solution (and multipliers) at the centre of the box and
    eight seeded random states, does the condensed solver confirm it (converged, w within
    1e-8)? A check that the layouts, multipliers and convergence test line up."""
    for x0, w, lam_w, lam_g in check_solutions(problem, ms):
        w_c, ok_c, *_ = condensed(w, x0, lam_w, lam_g)
        if not ok_c or not np.allclose(w_c, w, rtol=1e-8, atol=1e-8):
            return False
    return True


def build(problem: Problem, ms: BufferedSqp, tol: float, max_iter: int) -> CondensedSqp | None:
    """The compiled condensed solver beside the compiled multiple-shooting ``ms``, or None
    (no DAQP to compile against, source too large, compile failed, or it disagrees)."""
    if not ms.compiled or ms.kkt_function is None or not daqp_available():
        return None
    ms_bytes = source_bytes(ms.generated) if ms.generated is not None else None
    if ms_bytes is None or ms_bytes > MAX_SOURCE:
        # The condensed source is larger than the multiple-shooting one it contains:
        # not worth building (CasADi's part alone is long on a 4-state system) to throw
        # away.
        return None
    got = compiled_solver(condensed_function(problem, ms, tol, max_iter), MAX_SOURCE)
    if got is None:
        return None
    external, path = got
    solver = CondensedSqp(problem, external, path, ms)
    key = fingerprint(ms.fingerprint, "condensed", repr((tol, max_iter)))
    return solver if passes_self_check(path, key, lambda: agrees(problem, ms, solver)) else None
