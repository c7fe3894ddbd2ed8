"""Constant arrays in C source, written one way for every hand-written C program here
(the quick test's SQP, the Riccati SQP): the text is part of each library's cache key."""

from __future__ import annotations

from typing import Any

import numpy as np


def c_double(v: float) -> str:
    """A double as C source: repr round-trips it; infinities as C's INFINITY."""
    if np.isposinf(v):
        return "INFINITY"
    if np.isneginf(v):
        return "-INFINITY"
    return repr(float(v))


def doubles(name: str, values: Any) -> str:
    """``static const double name[] = {...};`` (values flattened, row-major)."""
    flat = np.asarray(values, dtype=float).ravel()
    return f"static const double {name}[] = {{{', '.join(c_double(v) for v in flat)}}};"


def ints(name: str, values: Any, ctype: str = "int") -> str:
    """``static const ctype name[] = {...};`` of integers (booleans as 0 and 1)."""
    return f"static const {ctype} {name}[] = {{{', '.join(str(int(v)) for v in values)}}};"
