"""Infeasibility without a solve: an interval bound on the states reachable in N steps.

From x0, every input sequence in U gives states x(1..N); intervals over-approximate
them step by step: the model's map (its CasADi instructions, run on interval bounds)
from the box of x(k) and the input box U, cut to the state box X at every step (a
feasible trajectory never leaves it). When the box of some x(k) is empty, or every point
of the box of x(N) has x'Px above alpha, no input sequence is feasible: the OCP is
infeasible, whatever a solver says.

Used on the feasibility lattice, where most points lie far outside the feasible set and
the quick test spends a millisecond each finding no certificate: on the paper's system
this rules out 2156 of its 3268 infeasible lattice points (measured: 0 of its 453
feasible ones, as it must). A lattice point it rules out is infeasible; one it does not
goes to the quick test, which decides it as it decides any point: the lattice's values are
the same with or without the bound.

Soundness: interval arithmetic contains every real trajectory (each operation's bounds
contain its values over the argument boxes; anything not bounded here, such as an
operation without an interval rule or a division by an interval around 0, is the
whole line); X and T are widened by ``margin`` (1e-3, the quick test's own "unsure" band,
far above rounding and above the reference solver's constraint tolerance), so a state
on the edge of F is never ruled out.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem
from satmpc_bench.solvers.nlp import map_function

BoolArray = NDArray[np.bool_]
Box = tuple[FloatArray, FloatArray]  # (lower, upper), arrays over the points
INF = math.inf


def _clean(lo: FloatArray, hi: FloatArray) -> Box:
    """NaN bounds (inf - inf, 0 * inf) mean nothing is known: the whole line."""
    return np.where(np.isnan(lo), -INF, lo), np.where(np.isnan(hi), INF, hi)


def _mul(a: Box, b: Box) -> Box:
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.stack([a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]])
    unknown = np.isnan(p).any(axis=0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return np.where(unknown, -INF, lo), np.where(unknown, INF, hi)


def _inv(a: Box) -> Box:
    through_zero = (a[0] <= 0.0) & (a[1] >= 0.0)
    with np.errstate(divide="ignore"):
        lo, hi = 1.0 / a[1], 1.0 / a[0]
    return np.where(through_zero, -INF, lo), np.where(through_zero, INF, hi)


def _monotone(f: Callable[[FloatArray], FloatArray], a: Box, increasing: bool = True) -> Box:
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        x, y = f(a[0]), f(a[1])
    return (x, y) if increasing else (y, x)


def _square(a: Box) -> Box:
    lo2, hi2 = a[0] * a[0], a[1] * a[1]
    hi = np.maximum(lo2, hi2)
    lo = np.where((a[0] <= 0.0) & (a[1] >= 0.0), 0.0, np.minimum(lo2, hi2))
    return lo, hi


def _sin(a: Box) -> Box:
    """The exact range of sin over [lo, hi] (extremes where a peak lies inside)."""
    lo, hi = a
    with np.errstate(invalid="ignore"):
        s = np.stack([np.sin(lo), np.sin(hi)])
        peak = np.ceil((lo - math.pi / 2) / (2 * math.pi)) * 2 * math.pi + math.pi / 2
        trough = np.ceil((lo + math.pi / 2) / (2 * math.pi)) * 2 * math.pi - math.pi / 2
    top = np.where(peak <= hi, 1.0, s.max(axis=0))
    bottom = np.where(trough <= hi, -1.0, s.min(axis=0))
    wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= 2 * math.pi)
    return np.where(wide, -1.0, bottom), np.where(wide, 1.0, top)


def _domain(a: Box, low: float, high: float, dead: BoolArray) -> Box:
    """The part of a box inside a function's domain; none of it: that point is dead."""
    lo, hi = np.maximum(a[0], low), np.minimum(a[1], high)
    dead |= lo > hi
    return lo, hi


def _pow_const(a: Box, c: float, dead: BoolArray) -> Box:
    if c == int(c):
        k = int(c)
        if k == 0:
            return np.ones_like(a[0]), np.ones_like(a[0])
        if k % 2 == 0:
            mag = np.maximum(np.abs(a[0]), np.abs(a[1]))
            low = np.where(
                (a[0] <= 0.0) & (a[1] >= 0.0), 0.0, np.minimum(np.abs(a[0]), np.abs(a[1]))
            )
            b: Box = (low, mag)
            with np.errstate(over="ignore"):
                out = (b[0] ** abs(k), b[1] ** abs(k))
            return out if k > 0 else _inv(out)
        with np.errstate(over="ignore"):
            odd: Box = (a[0] ** abs(k), a[1] ** abs(k))
        return odd if k > 0 else _inv(odd)
    # A fractional power is defined for x >= 0 (NaN below: no real trajectory there).
    x = _domain(a, 0.0, INF, dead)
    return _monotone(lambda v: v**c, x, c > 0)


def _unary(op: int, a: Box, dead: BoolArray) -> Box | None:
    if op == ca.OP_NEG:
        return -a[1], -a[0]
    if op == ca.OP_ASSIGN:
        return a
    if op == ca.OP_TWICE:
        return 2.0 * a[0], 2.0 * a[1]
    if op == ca.OP_SQ:
        return _square(a)
    if op == ca.OP_INV:
        return _inv(a)
    if op == ca.OP_FABS:
        m = np.maximum(np.abs(a[0]), np.abs(a[1]))
        through = (a[0] <= 0.0) & (a[1] >= 0.0)
        return np.where(through, 0.0, np.minimum(np.abs(a[0]), np.abs(a[1]))), m
    if op == ca.OP_SQRT:
        return _monotone(np.sqrt, _domain(a, 0.0, INF, dead))
    if op == ca.OP_LOG:
        return _monotone(np.log, _domain(a, 0.0, INF, dead))
    if op == ca.OP_EXP:
        return _monotone(np.exp, a)
    if op in (ca.OP_SINH, ca.OP_TANH, ca.OP_ATAN):
        f = {ca.OP_SINH: np.sinh, ca.OP_TANH: np.tanh, ca.OP_ATAN: np.arctan}[op]
        return _monotone(f, a)
    if op == ca.OP_ASIN:
        return _monotone(np.arcsin, _domain(a, -1.0, 1.0, dead))
    if op == ca.OP_ACOS:
        return _monotone(np.arccos, _domain(a, -1.0, 1.0, dead), increasing=False)
    if op == ca.OP_COSH:
        sq = _square(a)  # cosh is even and increasing in |x|: through sqrt(x^2)
        return _monotone(np.cosh, (np.sqrt(sq[0]), np.sqrt(sq[1])))
    if op == ca.OP_SIN:
        return _sin(a)
    if op == ca.OP_COS:
        return _sin((a[0] + math.pi / 2, a[1] + math.pi / 2))
    if op == ca.OP_TAN:
        pole = np.ceil((a[0] - math.pi / 2) / math.pi) * math.pi + math.pi / 2
        with np.errstate(invalid="ignore"):
            lo, hi = np.tan(a[0]), np.tan(a[1])
        through = (pole <= a[1]) | (a[1] - a[0] >= math.pi)
        return np.where(through, -INF, lo), np.where(through, INF, hi)
    return None


def _binary(op: int, a: Box, b: Box, dead: BoolArray) -> Box | None:
    if op == ca.OP_ADD:
        return a[0] + b[0], a[1] + b[1]
    if op == ca.OP_SUB:
        return a[0] - b[1], a[1] - b[0]
    if op == ca.OP_MUL:
        return _mul(a, b)
    if op == ca.OP_DIV:
        return _mul(a, _inv(b))
    if op == ca.OP_FMIN:
        return np.minimum(a[0], b[0]), np.minimum(a[1], b[1])
    if op == ca.OP_FMAX:
        return np.maximum(a[0], b[0]), np.maximum(a[1], b[1])
    if op == ca.OP_CONSTPOW and np.all(b[0] == b[1]) and np.all(b[0] == b[0][0]):
        return _pow_const(a, float(b[0][0]), dead)
    if op in (ca.OP_POW, ca.OP_CONSTPOW):
        x = _domain(a, 0.0, INF, dead)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            lx = (np.log(x[0]), np.log(x[1]))
            return _monotone(np.exp, _mul(lx, b))
    return None


class IntervalFunction:
    """A CasADi SX function run on interval boxes, vectorised over many points.

    It runs the function's own instruction list, so any expression of the systems'
    language is covered (registered, YAML and plugin systems alike); an instruction
    without an interval rule here bounds its result by the whole line.
    """

    def __init__(self, f: ca.Function) -> None:
        self.n_out = [f.nnz_out(i) for i in range(f.n_out())]
        self._program = [
            (
                f.instruction_id(k),
                list(f.instruction_input(k)),
                list(f.instruction_output(k)),
                f.instruction_constant(k) if f.instruction_id(k) == ca.OP_CONST else 0.0,
            )
            for k in range(f.n_instructions())
        ]
        self._registers = f.sz_w()

    def __call__(self, inputs: list[list[Box]], dead: BoolArray) -> list[list[Box]]:
        """Bounds of every output entry over the boxes of every input entry; ``dead``
        marks the points where an argument lies wholly outside a function's domain."""
        size = inputs[0][0][0].shape
        whole: Box = (np.full(size, -INF), np.full(size, INF))
        w: list[Box] = [whole] * self._registers
        out: list[list[Box]] = [[whole] * n for n in self.n_out]
        # Overflow to inf and inf - inf are part of interval arithmetic here, not errors.
        with np.errstate(all="ignore"):
            for op, args, res, value in self._program:
                if op == ca.OP_INPUT:
                    w[res[0]] = inputs[args[0]][args[1]]
                elif op == ca.OP_OUTPUT:
                    out[res[0]][res[1]] = w[args[0]]
                elif op == ca.OP_CONST:
                    w[res[0]] = (np.full(size, value), np.full(size, value))
                else:
                    got = (
                        _unary(op, w[args[0]], dead)
                        if len(args) == 1
                        else _binary(op, w[args[0]], w[args[1]], dead)
                    )
                    w[res[0]] = whole if got is None else _clean(*got)
        return out


class ReachBound:
    """Which states are infeasible by the interval bound on their N-step reachable set."""

    def __init__(self, problem: Problem, margin: float = 1e-3) -> None:
        self.problem = problem
        self.margin = margin
        self.map = IntervalFunction(map_function(problem))

    def infeasible(self, points: FloatArray) -> BoolArray:
        """For each state (rows of ``points``): is it infeasible by the bound? (False: unknown.)"""
        pb, eps = self.problem, self.margin
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        k = pts.shape[0]
        dead = np.zeros(k, dtype=bool)
        x: list[Box] = [(pts[:, i].copy(), pts[:, i].copy()) for i in range(pb.n)]
        u: list[Box] = [
            (np.full(k, lo), np.full(k, hi)) for lo, hi in zip(pb.u_min, pb.u_max, strict=True)
        ]
        x_lo, x_hi = pb.x_min - eps, pb.x_max + eps
        for _ in range(pb.horizon):
            nxt = self.map([x, u], dead)[0]
            x = []
            for i, (lo, hi) in enumerate(nxt):
                lo, hi = np.maximum(lo, x_lo[i]), np.minimum(hi, x_hi[i])
                dead |= lo > hi
                x.append((lo, hi))
        return dead | (terminal_lower_bound(pb.P, x) > pb.alpha + eps)


def terminal_lower_bound(P: FloatArray, x: list[Box]) -> FloatArray:
    """A lower bound of x'Px over boxes of x: the larger of lambda_min |x|^2 at the box's
    point nearest 0 and the interval value of sum_ij P_ij x_i x_j."""
    lam_min = float(np.linalg.eigvalsh(P)[0])
    near = np.stack([np.clip(0.0, lo, hi) for lo, hi in x])
    bound_a = lam_min * (near * near).sum(axis=0)
    total: Box = (np.zeros_like(bound_a), np.zeros_like(bound_a))
    for i in range(len(x)):
        for j in range(i, len(x)):
            term = _square(x[i]) if i == j else _mul(x[i], x[j])
            c = P[i, i] if i == j else P[i, j] + P[j, i]
            scaled = (c * term[0], c * term[1]) if c >= 0 else (c * term[1], c * term[0])
            total = _clean(total[0] + scaled[0], total[1] + scaled[1])
    lower: FloatArray = np.maximum(bound_a, total[0])
    return lower
