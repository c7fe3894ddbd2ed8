"""A proven outer bound of the feasible set: grid cells that may hold a feasible state.

The feasible set F holds the x0 from which some inputs in U keep x(1..N) in X and end in
T. Backwards from T, on a regular grid of cells over X: a cell may hold a state of F_N
(x(N) in T) when the lower bound of x'Px over it is at most alpha; a cell may hold a
state of F_k (N - k steps to go) when the interval image of the cell under the model's
map, over some piece of U, meets a cell that may hold a state of F_(k+1). F_0 is F. A
state in a cell ruled out is infeasible, whatever a solver says: no solver can find
what does not exist, so the verdict is the baseline's (IPOPT's, retries included).

Why backwards and per cell: :class:`~satmpc_bench.feasibility.reach.ReachBound` runs the
intervals forwards through N steps from one point, and through a nonlinear map the boxes
grow at every step; here each interval evaluation covers one step from one small cell, so
the over-approximation is that of a single step over a cell's width. The images do not
depend on the step k: they are computed once, N steps are then index lookups.

Soundness: the interval arithmetic of :mod:`satmpc_bench.feasibility.reach` contains
every real image; images and T are widened by ``margin`` (1e-4), far above rounding and
above the reference solver's constraint tolerance (IPOPT's relaxed bounds, 1e-8; its
"acceptable" level, 1e-6), so a state a solver could accept is never ruled out. (The
margin hardly matters for the bound: 1e-6 instead gave the same share of cells to
three digits on the paper's system; the cells' width does.) An image that reaches less than the
margin beyond X is counted in the edge cell it touches (its points are then within the
margin of that cell, which the widened images of the next step absorb).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray
from satmpc_bench.core.problem import Problem
from satmpc_bench.feasibility.reach import Box, IntervalFunction, terminal_lower_bound
from satmpc_bench.solvers.nlp import map_function

BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

# About this many (cell, input piece) pairs: one interval evaluation of the map for each,
# about a second on the library's systems; finer grids rule out more but cost in
# proportion (docs/performance-log.md, "TARGET_PAIRS").
TARGET_PAIRS = 1 << 18
# Interval evaluations per call (memory: every register of the map's program is live).
BATCH = 1 << 15


@dataclass(frozen=True)
class OuterSet:
    """The cells of a regular grid over X that may hold a feasible state (``possible``).

    Plain data (a worker receives it as lists): ``x_min``, ``x_max`` and the boolean
    array, C order over the state axes.
    """

    x_min: FloatArray
    x_max: FloatArray
    possible: BoolArray

    @property
    def cells(self) -> int:
        return int(self.possible.shape[0])

    @property
    def share(self) -> float:
        """The share of X's cells that may hold a feasible state (F's share is below)."""
        return float(self.possible.mean())

    def excludes(self, x: FloatArray) -> bool:
        """Is ``x`` provably infeasible? (False: it may be feasible, a solver decides.)"""
        g = self.cells
        index = []
        for v, lo, hi in zip(x.tolist(), self.x_min.tolist(), self.x_max.tolist(), strict=True):
            if not lo <= v <= hi:
                return False  # outside X: not what the grid speaks about
            index.append(min(int((v - lo) / (hi - lo) * g), g - 1))
        return not bool(self.possible[tuple(index)])

    def excludes_many(self, xs: FloatArray) -> BoolArray:
        """:meth:`excludes` for each row of ``xs`` (the same arithmetic, vectorised)."""
        lo, hi, g = self.x_min, self.x_max, self.cells
        inside = np.all((xs >= lo) & (xs <= hi), axis=1)
        index = np.minimum(((xs - lo) / (hi - lo) * g).astype(np.int64), g - 1)
        index = np.where(inside[:, None], index, 0)
        out: BoolArray = inside & ~self.possible[tuple(index.T)]
        return out

    def to_data(self) -> dict[str, list[float] | list[int] | int]:
        """Plain data for a worker: the bounds and the flat indices of possible cells."""
        return {
            "x_min": self.x_min.tolist(),
            "x_max": self.x_max.tolist(),
            "cells": self.cells,
            "possible": np.flatnonzero(self.possible).tolist(),
        }

    @classmethod
    def from_data(cls, data: dict[str, list[float] | list[int] | int]) -> OuterSet:
        x_min = np.asarray(data["x_min"], dtype=float)
        g = int(data["cells"])  # type: ignore[arg-type]
        possible = np.zeros(g ** len(x_min), dtype=bool)
        possible[np.asarray(data["possible"], dtype=np.int64)] = True
        return cls(
            x_min, np.asarray(data["x_max"], dtype=float), possible.reshape((g,) * len(x_min))
        )


def grid_size(problem: Problem) -> tuple[int, int]:
    """(cells per state axis, pieces per input axis) for about TARGET_PAIRS pairs.

    Up to 2 states U is split (paper's system at 1024 cells: a share of 0.218 of X kept
    with U whole, 0.194 at 512 cells with U in 4 pieces, in half the time); from 3 states
    on the cells' width matters more (a 3-state, 2-input system at 64 cells: 0.63 with U
    whole, 0.60 with U in 2 x 2 pieces at four times the cost), so U stays whole and the
    pairs go to cells (4 TARGET_PAIRS: 101 cells per axis at 3 states, 0.43 of X kept,
    where 80 cells kept 0.54: each draw of the difference would have cost a phase-1
    solve; timings: docs/performance-log.md, "grid_size").
    """
    if problem.n >= 3:
        return max(int((4 * TARGET_PAIRS) ** (1.0 / problem.n) + 1e-9), 4), 1
    pieces = 4 if problem.m == 1 else 3 if problem.m == 2 else 2
    cells = int((TARGET_PAIRS / pieces**problem.m) ** (1.0 / problem.n))
    return max(cells, 4), pieces


# The refinement's full budget pays from this many samples on; a smaller study gets a
# proportionally smaller one (at least the first grid): the bound is a fixed cost before
# the first sample (docs/performance-log.md, "FULL_BUDGET_SAMPLES"), and each draw it
# rules out saves a decision.
FULL_BUDGET_SAMPLES = 1000


def budget_for(samples: int) -> int:
    """The refinement budget (cell-and-input-piece pairs) for a study of ``samples``."""
    return max(1, 3 * TARGET_PAIRS * min(samples, FULL_BUDGET_SAMPLES) // FULL_BUDGET_SAMPLES)


def build_outer(
    problem: Problem,
    cells: int | None = None,
    pieces: int | None = None,
    margin: float = 1e-4,
    budget: int = 3 * TARGET_PAIRS,
) -> OuterSet:
    """The outer bound of F, refined where it may hold feasible states.

    First on a grid of ``cells`` per axis (U split in ``pieces`` per axis), then on
    grids twice as fine, each evaluating only the cells inside a coarser cell that was
    possible at some step (a cell ruled out at every step stays ruled out in its parts),
    while the pairs to evaluate stay within ``budget``. On the paper's system the share
    of X left falls from 0.24 (256 cells) to 0.19 (512), against F's 0.126.
    """
    g, s = grid_size(problem)
    g, s = cells or g, pieces or s
    image = IntervalFunction(map_function(problem))  # the model's map on boxes, once
    outer, union = _level(problem, image, g, s, margin, None)  # None: every cell
    n = problem.n
    while True:
        fine = union
        for axis in range(n):
            fine = np.repeat(fine, 2, axis=axis)
        if int(fine.sum()) * s**problem.m > budget:
            return outer
        g *= 2
        outer, union = _level(problem, image, g, s, margin, fine)


def _level(
    problem: Problem,
    image: IntervalFunction,
    g: int,
    s: int,
    margin: float,
    evaluate: BoolArray | None,
) -> tuple[OuterSet, BoolArray]:
    """The bound on one grid, and the cells possible at some step (for the next level)."""
    n, m = problem.n, problem.m
    lo_x, hi_x = problem.x_min, problem.x_max
    step = (hi_x - lo_x) / g
    # The cells evaluated, C order over the axes (flat indices into the grid).
    flat = np.arange(g**n) if evaluate is None else np.flatnonzero(evaluate)
    idx = np.stack(np.unravel_index(flat, (g,) * n))
    cell_lo = lo_x[:, None] + idx * step[:, None]
    cell_hi = cell_lo + step[:, None]
    edge = idx == g - 1
    cell_hi[edge] = np.broadcast_to(hi_x[:, None], cell_hi.shape)[edge]
    # Every piece of U.
    edges = [np.linspace(a, b, s + 1) for a, b in zip(problem.u_min, problem.u_max, strict=True)]
    combos = list(itertools.product(range(s), repeat=m))
    u_lo = np.array([[edges[j][c[j]] for j in range(m)] for c in combos])
    u_hi = np.array([[edges[j][c[j] + 1] for j in range(m)] for c in combos])
    n_cells, n_pieces = cell_lo.shape[1], len(combos)
    # Index ranges of the image of each (cell, piece) in the grid: [first, last] per axis.
    first = np.zeros((n, n_cells, n_pieces), dtype=np.int64)
    last = np.zeros((n, n_cells, n_pieces), dtype=np.int64)
    empty = np.zeros((n_cells, n_pieces), dtype=bool)
    pair_cell = np.repeat(np.arange(n_cells), n_pieces)
    pair_piece = np.tile(np.arange(n_pieces), n_cells)
    for a in range(0, n_cells * n_pieces, BATCH):
        c, p = pair_cell[a : a + BATCH], pair_piece[a : a + BATCH]
        dead = np.zeros(c.size, dtype=bool)
        xs: list[Box] = [(cell_lo[i, c], cell_hi[i, c]) for i in range(n)]
        us: list[Box] = [(u_lo[p, j], u_hi[p, j]) for j in range(m)]
        out = image([xs, us], dead)[0]
        for i, (lo, hi) in enumerate(out):
            lo, hi = lo - margin, hi + margin
            # NaN: nothing known, the whole line (the interval rules' convention).
            lo = np.where(np.isnan(lo), -math.inf, lo)
            hi = np.where(np.isnan(hi), math.inf, hi)
            dead |= (hi < lo_x[i]) | (lo > hi_x[i])  # the image leaves X
            with np.errstate(invalid="ignore", over="ignore"):
                f = np.floor((np.maximum(lo, lo_x[i]) - lo_x[i]) / step[i])
                l_ = np.floor((np.minimum(hi, hi_x[i]) - lo_x[i]) / step[i])
            first[i, c, p] = np.clip(np.nan_to_num(f, nan=0.0), 0, g - 1).astype(np.int64)
            last[i, c, p] = np.clip(np.nan_to_num(l_, nan=g - 1.0), 0, g - 1).astype(np.int64)
        empty[c, p] = dead
    # x(N) in T: the cells whose lower bound of x'Px is at most alpha (+ margin).
    boxes: list[Box] = [(cell_lo[i], cell_hi[i]) for i in range(n)]
    here: BoolArray = np.asarray(terminal_lower_bound(problem.P, boxes) <= problem.alpha + margin)
    union = np.zeros(g**n, dtype=bool)
    possible = np.zeros(g**n, dtype=bool)
    # The pairs whose image stays in X, and the summed-area table's entries at the 2^n
    # corners of each one's index box (the same at every step: computed once).
    pair = np.flatnonzero(~empty.ravel())
    owner = pair // n_pieces
    lo_i = [first[i].ravel()[pair] for i in range(n)]
    hi_i = [last[i].ravel()[pair] + 1 for i in range(n)]
    corners = [
        ((-1) ** (n - sum(bits)), np.ravel_multi_index(
            tuple(hi_i[i] if bit else lo_i[i] for i, bit in enumerate(bits)), (g + 1,) * n
        ))
        for bits in itertools.product((0, 1), repeat=n)
    ]  # fmt: skip
    for _ in range(problem.horizon):
        possible[:] = False
        possible[flat] = here
        union |= possible
        here = _preimage(possible.reshape((g,) * n), corners, owner, n_cells)
    possible[:] = False
    possible[flat] = here
    union |= possible
    shape = (g,) * n
    return OuterSet(lo_x.copy(), hi_x.copy(), possible.reshape(shape)), union.reshape(shape)


def _preimage(
    target: BoolArray, corners: list[tuple[int, IntArray]], owner: IntArray, n_cells: int
) -> BoolArray:
    """Cells with some piece of U whose image meets a ``target`` cell: the count of
    target cells in each image's index box, by inclusion-exclusion over the corners of
    a summed-area table (``corners``: sign and flat table index per pair; ``owner``: the
    evaluated cell of each pair)."""
    n = target.ndim
    table = np.zeros(tuple(s + 1 for s in target.shape), dtype=np.int32)
    table[(slice(1, None),) * n] = target
    for axis in range(n):
        np.cumsum(table, axis=axis, out=table)
    flat = table.ravel()
    count = np.zeros(owner.size, dtype=np.int32)
    for sign, index in corners:
        if sign > 0:
            count += flat[index]
        else:
            count -= flat[index]
    hit = np.zeros(n_cells, dtype=bool)
    hit[owner[count > 0]] = True
    return hit
