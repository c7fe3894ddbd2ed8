"""Constant arrays in C source, written one way for every hand-written C program here
(the quick test's SQP, the Riccati SQP): the text is part of each library's cache key."""

from __future__ import annotations

from importlib.resources.abc import Traversable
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


def program_source(folder: Traversable, name: str) -> str:
    """A hand-written program's source as the tool compiles it: ``name.c`` with its
    header ``name.h`` (what it needs before it and what it provides) in place of its
    ``#include``, so that each library in the cache is built from one file."""
    source = (folder / f"{name}.c").read_text(encoding="utf-8")
    header = (folder / f"{name}.h").read_text(encoding="utf-8")
    include = f'#include "{name}.h"\n'
    if include not in source:
        raise ValueError(f"{name}.c does not include {name}.h")
    return source.replace(include, header, 1)
