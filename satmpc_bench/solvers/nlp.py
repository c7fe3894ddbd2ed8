"""The OCP as a CasADi NLP in multiple-shooting form, and what every solver of it shares.

Inputs u(0..N-1) and states x(1..N) are decision variables, x(0) is a parameter, the
dynamics are equality constraints and the terminal set x(N)'P x(N) <= alpha is one
inequality.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem, cold_guess

# What every sqpmethod here is built with: silent, a failed solve a status (never an
# exception), NaN outside a model's domain a failed solve rather than a warning.
SQPMETHOD_QUIET: dict[str, Any] = {
    "print_time": False,
    "show_eval_warnings": False,
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "error_on_fail": False,
}


# Building symbolic expressions and solvers is not guaranteed thread-safe in CasADi: one
# thread at a time (a worker's build, a solver built when first needed). Reentrant: a
# build may build.
BUILD_LOCK = threading.RLock()


def map_function(problem: Problem, name: str = "map") -> ca.Function:
    """The model's map x+ = f(x, u) as a dense SX function (the NLP's own expressions)."""
    x = ca.SX.sym("x", problem.n)
    u = ca.SX.sym("u", problem.m)
    out = ca.vertcat(*problem.model.map(ca.vertsplit(x), ca.vertsplit(u)))
    return ca.Function(name, [x, u], [ca.densify(out)])


# The NLPs built, per problem object (held, so that its id is not reused): a worker's
# solvers (closed loop, quick test, phase-1 problem, IPOPT) each start from the same
# expressions, whose four builds were half of a 4-state system's worker build
# (docs/performance-log.md, "_NLPS"). SX expressions are immutable; the bounds are copied per call.
_NLPS: dict[int, tuple[Problem, dict[str, ca.SX], dict[str, FloatArray]]] = {}
_NLPS_KEPT = 8


def build_nlp(problem: Problem) -> tuple[dict[str, ca.SX], dict[str, FloatArray]]:
    """Symbolic NLP and its bounds; decision vector w = [u(0), x(1), u(1), x(2), ...]."""
    hit = _NLPS.get(id(problem))
    if hit is None or hit[0] is not problem:
        if len(_NLPS) >= _NLPS_KEPT:
            _NLPS.pop(next(iter(_NLPS)))
        hit = (problem, *_new_nlp(problem))
        _NLPS[id(problem)] = hit
    _, nlp, bounds = hit
    return dict(nlp), {k: v.copy() for k, v in bounds.items()}


def _new_nlp(problem: Problem) -> tuple[dict[str, ca.SX], dict[str, FloatArray]]:
    n, m, N = problem.n, problem.m, problem.horizon
    p = ca.SX.sym("x0", n)
    U = [ca.SX.sym(f"u{k}", m) for k in range(N)]
    X = [ca.SX.sym(f"x{k + 1}", n) for k in range(N)]
    Q, R, P = (ca.DM(a) for a in (problem.Q, problem.R, problem.P))
    w: list[ca.SX] = []
    g: list[ca.SX] = []
    J = ca.SX(0)
    # The model's map traced once into a function, then called per stage: the same
    # expression graph as tracing it N times (the NLP's serialisation is byte-identical,
    # so are the generated sources and the cache's keys), in a tenth of the time.
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    step = ca.Function(
        "step", [xs, us], [ca.vertcat(*problem.model.map(ca.vertsplit(xs), ca.vertsplit(us)))]
    )
    xk = p
    for k in range(N):
        J += ca.bilin(Q, xk, xk) + ca.bilin(R, U[k], U[k])
        xn = step(xk, U[k])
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


def check_states(problem: Problem) -> list[FloatArray]:
    """Where compiled solvers are checked against the library's: the centre of the
    sampling box and eight seeded random states in it."""
    rng = np.random.default_rng(0)
    lo, hi = problem.box_min, problem.box_max
    return [(lo + hi) / 2, *(lo + (hi - lo) * rng.random(lo.size) for _ in range(8))]


def check_solutions(
    problem: Problem, ms: Any
) -> Iterator[tuple[FloatArray, FloatArray, FloatArray, FloatArray]]:
    """(x0, w, lam_w, lam_g): the multiple-shooting solver ``ms``'s cold-start solutions at
    the check states where it converges, the answers a stand-in solver must confirm."""
    for x0 in check_states(problem):
        w, ok, *_ = ms(cold_guess(problem, x0), x0)
        if ok:
            yield x0, w, ms.lam_w.copy(), ms.lam_g.copy()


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


def bind(function: ca.Function, args: list[FloatArray], res: list[FloatArray]) -> tuple[Any, Any]:
    """A ``Function.buffer`` bound to these arrays: (buffer, trigger)."""
    buf, trigger = function.buffer()
    for i, a in enumerate(args):
        buf.set_arg(i, memoryview(a))  # type: ignore[arg-type,call-arg]
    for i, r in enumerate(res):
        buf.set_res(i, memoryview(r))  # type: ignore[arg-type,call-arg]
    return buf, trigger
