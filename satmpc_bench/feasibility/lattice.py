"""The feasibility lattice of a 2-state system: decided once per run by the quick test,
trusted for a draw only where the whole neighbourhood of its cell agrees."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from satmpc_bench.core.arrays import FloatArray


@dataclass(frozen=True)
class FeasibilityGrid:
    """Feasibility decided on a lattice over a 2-D state box, trusted only where unanimous.

    A point is answered from the grid when the corners of its cell *and* of the eight
    neighbouring cells (a 4 x 4 block of lattice points) all agree: the feasible set is a
    thin band, so a cell whose own corners agree can still be cut by it; the neighbours
    make that unlikely. Anything else is left to the test (``None``), and so is a block
    with an undecided point (NaN: its row's task was lost with its worker).
    """

    lower: FloatArray
    upper: FloatArray
    values: FloatArray  # (points, points) of 1 / 0 / NaN; axis 0 along x1, axis 1 along x2

    @staticmethod
    def lattice(lower: FloatArray, upper: FloatArray, points: int) -> FloatArray:
        """The lattice points, shape (points * points, 2), x1-major."""
        a = np.linspace(lower[0], upper[0], points)
        b = np.linspace(lower[1], upper[1], points)
        return np.array([(x, y) for x in a for y in b])

    def lookup(self, x: FloatArray) -> bool | None:
        """The trusted answer at ``x``: True / False, or None where the grid is unsure."""
        p = self.values.shape[0]
        lo, step, trust = self._cells
        # Plain floats: this runs for every draw, and NumPy on a 2-vector costs more.
        i = min(max(math.floor((float(x[0]) - lo[0]) / step[0]), 0), p - 2)
        j = min(max(math.floor((float(x[1]) - lo[1]) / step[1]), 0), p - 2)
        answer: bool | None = trust[i][j]
        return answer

    def rules_out(self, xs: FloatArray) -> NDArray[np.bool_]:
        """Where :meth:`lookup` answers False, for each row of ``xs`` (vectorised)."""
        p = self.values.shape[0]
        lo, step, _ = self._cells
        i = np.clip(np.floor((xs[:, 0] - lo[0]) / step[0]), 0, p - 2).astype(np.int64)
        j = np.clip(np.floor((xs[:, 1] - lo[1]) / step[1]), 0, p - 2).astype(np.int64)
        out: NDArray[np.bool_] = self._infeasible[i, j]
        return out

    @cached_property
    def _infeasible(self) -> NDArray[np.bool_]:
        return np.array([[t is False for t in row] for row in self._cells[2]], dtype=bool)

    def corners_feasible(self, x: FloatArray) -> bool:
        """Are the four corners of ``x``'s own cell all feasible? A hint, not an answer:
        such a state is most likely feasible even where the grid does not trust it."""
        p = self.values.shape[0]
        lo, step, _ = self._cells
        i = min(max(math.floor((float(x[0]) - lo[0]) / step[0]), 0), p - 2)
        j = min(max(math.floor((float(x[1]) - lo[1]) / step[1]), 0), p - 2)
        own: bool = self._own[i][j]
        return own

    @cached_property
    def _own(self) -> list[list[bool]]:
        v = self.values
        own: list[list[bool]] = (
            (v[:-1, :-1] == 1.0) & (v[1:, :-1] == 1.0) & (v[:-1, 1:] == 1.0) & (v[1:, 1:] == 1.0)
        ).tolist()
        return own

    @cached_property
    def _cells(self) -> tuple[list[float], list[float], list[list[bool | None]]]:
        """Per cell (i, j): the answer its 4 x 4 block of lattice points agrees on, if any.

        The block of cell (i, j) is points i-1..i+2 x j-1..j+2, cut at the lattice's edge.
        """
        v = self.values
        p = v.shape[0]
        step = (self.upper - self.lower) / (p - 1)
        trust: list[list[bool | None]] = []
        for i in range(p - 1):
            row: list[bool | None] = []
            for j in range(p - 1):
                block = v[max(i - 1, 0) : min(i + 3, p), max(j - 1, 0) : min(j + 3, p)]
                if np.isnan(block).any():
                    row.append(None)
                elif (block == 1.0).all():
                    row.append(True)
                elif (block == 0.0).all():
                    row.append(False)
                else:
                    row.append(None)
            trust.append(row)
        return self.lower.tolist(), step.tolist(), trust
