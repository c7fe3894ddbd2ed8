"""The phase-1 (minimum-violation) problem in stage order, solved by FATROP.

IPOPT's phase-1 solve is the costly part of a 4-state system's uncertified draws
(two starts where the state is infeasible), and a compiled SQP on the same problem did
not converge there (see ``phase1.PHASE1_SQP_MAX_STATES``). FATROP is IPOPT's
algorithm (filter line search, the same barrier updates, bounds relaxed by 1e-8 alike)
with a Riccati recursion over the stages in place of a sparse LDL' factorisation of the
whole KKT matrix. From IPOPT's cold start it found IPOPT's local minimum of the violation
at 46 of 46 infeasible states of the quadruple tank and the cart-pendulum; from IPOPT's
second start (the rollout of u = 0) at 30 of 30 on the quadruple tank but 11 of 16 on the
cart-pendulum, whose violation has several local minima. So the decider uses it only
where a trust check finds IPOPT's minima (``phase1.Phase1._fatrop_trusted``), at a
fraction of IPOPT's two starts (docs/performance-log.md, "feasibility/stagewise.py").
``tests/test_stagewise.py`` checks both systems.
Its value is a verdict only where it is far from the threshold, as the compiled SQP's is
(:meth:`satmpc_bench.feasibility.phase1.Phase1.violation`).

FATROP needs the variables and constraints ordered by stage: stage 0 holds u(0); stage k
= 1..N-1 holds x(k) and then (u(k), s(k)); stage N holds x(N) and (s(N), s_T). Each stage's
rows are its dynamics, x(k+1) - f(x(k), u(k)) = 0, then its path constraints x(k) + s(k) >=
x_min and x(k) - s(k) <= x_max (and at N the terminal set, x'Px - s_T <= alpha).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem, join_w
from satmpc_bench.native.cache import (
    fingerprint,
)
from satmpc_bench.solvers.ipopt import compiled_nlpsol, oracle_identity
from satmpc_bench.solvers.nlp import check_states

# IPOPT's phase-1 settings (phase1.Phase1): the same tolerance and iteration limit.
OPTIONS: dict[str, Any] = {"print_level": 0, "tol": 1e-9, "max_iter": 200}


# FATROP freezes, in its own code, where a constraint evaluates to +-inf (CasADi issue
# #3857, "FATROP / Python: Program freezes after inf evaluations"; seen here with CasADi
# 3.8.2 on the exothermic CSTR of benchmarks/configs, whose Arrhenius term overflows at
# one of the check states). Its constraints are clipped to +-INF_CLIP, NaN left as it
# is (an evaluation error, which FATROP handles): where every value is finite, the
# problem is the same, its answers too.
INF_CLIP = 1e30


def _finite_or_nan(g: ca.SX) -> ca.SX:
    """``g`` with +-inf replaced by +-INF_CLIP (see INF_CLIP)."""
    out: ca.SX = ca.if_else(g > INF_CLIP, INF_CLIP, ca.if_else(g < -INF_CLIP, -INF_CLIP, g))
    return out


class StagewisePhase1:
    """FATROP on the phase-1 problem of ``problem``; :meth:`solve` maps its answer back to
    the multiple-shooting layout (w = [u(0), x(1), ..., x(N)]) and the slacks' sum."""

    def __init__(
        self, problem: Problem, nlp: dict[str, ca.SX], bounds: dict[str, FloatArray]
    ) -> None:
        """``nlp`` and ``bounds``: phase1.Phase1's problem (x = (w, s), g = (dynamics,
        x + s >= x_min, x - s <= x_max, terminal)), reordered here, not rebuilt."""
        self.problem = problem
        n, m, N = problem.n, problem.m, problem.horizon
        block, nw = m + n, N * (m + n)

        def u(k: int) -> list[int]:
            return [k * block + i for i in range(m)]

        def x(k: int) -> list[int]:  # k = 1..N
            return [(k - 1) * block + m + i for i in range(n)]

        def s(k: int) -> list[int]:  # k = 1..N; s_T is nw + n N
            return [nw + (k - 1) * n + i for i in range(n)]

        def rows(part: int, k: int) -> list[int]:  # 0: dynamics x(k+1); 1, 2: box of x(k)
            return [part * n * N + (k - (part > 0)) * n + i for i in range(n)]

        z = u(0)
        order_g = rows(0, 0)
        for k in range(1, N):
            z += x(k) + u(k) + s(k)
            order_g += rows(0, k) + rows(1, k) + rows(2, k)
        z += x(N) + s(N) + [nw + n * N]
        order_g += rows(1, N) + rows(2, N) + [3 * n * N]
        self._z = np.array(z)
        variables = ca.vertsplit(nlp["x"])
        self._nlp = {
            "x": ca.vertcat(*(variables[i] for i in z)),
            "p": nlp["p"],
            "f": nlp["f"],
            "g": _finite_or_nan(nlp["g"][order_g]),
        }
        self._bounds = {
            "lbx": bounds["lbx"][self._z],
            "ubx": bounds["ubx"][self._z],
            "lbg": bounds["lbg"][order_g],
            "ubg": bounds["ubg"][order_g],
        }
        self._nw = nw
        self._options: dict[str, Any] = {
            "structure_detection": "manual",
            "N": N,
            "nx": [0] + [n] * N,
            "nu": [m] + [m + n] * (N - 1) + [n + 1],
            "ng": [0] + [2 * n] * (N - 1) + [2 * n + 1],
            "print_time": False,
            "show_eval_warnings": False,  # NaN outside the model's domain: a failed solve
            "error_on_fail": False,
            "fatrop": dict(OPTIONS),
        }
        self._solver: ca.Function | None = None
        self.compiled = False
        self.identity = ""  # (what the solver is a function of, once built)

    def _order(self, start: FloatArray) -> FloatArray:
        """The stage-ordered vector of ``start`` = (w, s)."""
        out: FloatArray = start[self._z]
        return out

    def build(
        self, compiled: bool = True, probes: list[tuple[FloatArray, FloatArray]] | None = None
    ) -> None:
        """Create the solver: FATROP with its functions as compiled C (``compiled``) where
        the run may compile them (native.cache.large_sources) or they are in the cache
        already, and they give the library functions' solves bit for bit at ``probes``
        ((x0, start) pairs in the multiple-shooting layout; default: the check states'
        cold starts); else FATROP with CasADi's functions (2-4x IPOPT's speed still)."""
        if self._solver is not None:
            return
        nlp, opts = self._nlp, self._options
        identity = oracle_identity("fatrop phase-1", nlp, repr(opts))
        self.identity = fingerprint(identity)
        if not compiled:
            self._solver = ca.nlpsol("phase1_fatrop", "fatrop", nlp, opts)
            return
        args = [self._args(x0, start) for x0, start in (probes or self._check_probes())]
        self._solver, self.compiled = compiled_nlpsol(
            "phase1_fatrop", "phase1_fatrop", "fatrop", nlp, opts, args, identity
        )

    def _check_probes(self) -> list[tuple[FloatArray, FloatArray]]:
        pb = self.problem
        out = []
        for x0 in check_states(pb):
            xs = np.tile(x0, (pb.horizon + 1, 1))
            out.append((x0, np.r_[join_w(np.zeros((pb.horizon, pb.m)), xs), phase1_slacks(pb, xs)]))
        return out

    def _args(self, x0: FloatArray, start: FloatArray) -> dict[str, FloatArray]:
        return {"x0": self._order(start), "p": x0, **self._bounds}

    def solve(self, x0: FloatArray, start: FloatArray) -> tuple[float, FloatArray, bool]:
        """(the slacks' sum, w, converged) from ``start`` = (w, slacks), the layout of
        phase1.Phase1's IPOPT problem."""
        self.build()
        assert self._solver is not None
        try:
            res = self._solver(**self._args(x0, start))
        except RuntimeError:  # a model that leaves its domain: not an answer
            return math.inf, start[: self._nw], False
        out = np.empty(start.shape[0])
        out[self._z] = np.asarray(res["x"], dtype=float).ravel()
        value = float(np.sum(out[self._nw :]))
        ok = bool(self._solver.stats()["success"]) and math.isfinite(value)
        return value, out[: self._nw], ok


def phase1_slacks(problem: Problem, xs: FloatArray) -> FloatArray:
    """The slacks that make the states xs (N+1, n) feasible in the phase-1 problem."""
    with np.errstate(over="ignore", invalid="ignore"):
        over = np.maximum(np.maximum(problem.x_min - xs[1:], xs[1:] - problem.x_max), 0.0)
        terminal = max(float(xs[-1] @ problem.P @ xs[-1] - problem.alpha), 0.0)
    out: FloatArray = np.r_[over.ravel(), terminal]
    return out
