"""Saturation analysis and the classic / reuse decision (the paper's Algorithm 1).

Pure functions on arrays, so Algorithm 1 can be tested on hand-made input sequences.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
# One input: "lower" | "upper" | "none". Several: the bound of each input, e.g.
# "upper,lower" or "upper,none" (a sample's class is the tuple of bounds of u(0)).
BoundLabel = str
BOUNDS_OF_ONE = ("lower", "upper")
Controller = Literal["classic", "reuse"]
CONTROLLERS: tuple[Controller, ...] = ("classic", "reuse")


@dataclass(frozen=True)
class Saturation:
    """Where u(0) sits and how many leading predicted inputs stay at that bound.

    ``run`` counts u(0) itself: run = 5 means u(0..4) are at the bound, so Algorithm 1
    applies those five inputs after one NLP and solves again at step 5.
    """

    bound: BoundLabel
    run: int


def saturation(u: FloatArray, u_min: FloatArray, u_max: FloatArray, tol: float) -> Saturation:
    """Classify a predicted input sequence ``u`` of shape (N, m).

    An input is at a bound when within ``tol`` of it: IPOPT, an interior-point method,
    returns active bounds ~1e-8 inside (or outside) them, so exact equality misses most.
    With several inputs (the paper's extension) the label is the bound of each input
    at step 0 ("upper,none", ...); reuse needs every input saturated at step 0, each
    keeps its own bound, and the run is the shortest of the per-input runs.
    """
    if u.ndim != 2 or u.shape[0] == 0:
        raise ValueError(f"expected inputs of shape (N, m), got {u.shape}")
    at_lo = np.abs(u - u_min) <= tol
    at_hi = np.abs(u - u_max) <= tol
    first_lo, first_hi = at_lo[0], at_hi[0]
    if u.shape[1] > 1:
        parts = [
            "lower" if lo else "upper" if hi else "none"
            for lo, hi in zip(first_lo, first_hi, strict=True)
        ]
        label = ",".join(parts)
        if not np.all(first_lo | first_hi):
            return Saturation(label, 0)
    elif not np.all(first_lo | first_hi):
        return Saturation("none", 0)
    # An input within tol of both bounds is impossible for a valid box (u_min < 0 < u_max)
    # unless tol is absurd; prefer the lower bound then, deterministically.
    same = np.where(first_lo, at_lo, at_hi)  # (N, m): still at the bound u(0) hit
    runs = [int(np.argmin(col)) if not np.all(col) else len(col) for col in same.T]
    if u.shape[1] == 1:
        label = "lower" if first_lo[0] else "upper"
    return Saturation(label, min(runs))


def all_saturated(label: BoundLabel) -> bool:
    """Every input of u(0) at a bound: the class Algorithm 1 can reuse in."""
    return "none" not in label.split(",")


def reused_inputs(
    u: FloatArray,
    u_min: FloatArray,
    u_max: FloatArray,
    tol: float,
    min_run: int = 2,
    max_reuse: int | None = None,
) -> FloatArray:
    """The inputs u(1..k) Algorithm 1 applies without solving after an NLP gave ``u``.

    Empty (shape (0, m)) when u(0) is not saturated or u(1) already left the bound.
    Variants beyond the paper (its Algorithm 1 is the default): reuse only when the
    saturated run u(0..r-1) has r >= ``min_run``, and apply at most ``max_reuse``
    inputs open loop before solving again.
    """
    sat = saturation(u, u_min, u_max, tol)
    if sat.run < max(min_run, 2):
        return u[1:1]
    stop = sat.run if max_reuse is None else min(sat.run, 1 + max_reuse)
    return u[1:stop]
