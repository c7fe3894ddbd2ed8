"""Results of deterministic precomputations, remembered per machine.

A computed terminal set (``cost.terminal: {method: auto}``) costs IPOPT solves at the
start of every run of a library system (a good part of a short run's wait), the same
answer each time. It is
kept as JSON beside the compiled solvers (:func:`satmpc_bench.native.cache.cache_dir`),
under a hash of everything the answer depends on (the caller's key: the model's map as
CasADi serialises it, the weights and bounds, the code that computes it, the library
versions), so a changed model or algorithm is computed anew, never served stale.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from typing import Any

from satmpc_bench.native.cache import cache_dir


def remembered(
    kind: str, key: str, compute: Callable[[], dict[str, Any]]
) -> tuple[dict[str, Any], bool]:
    """(the value for ``key``, whether it came from this machine's cache): computed and
    stored where missing (best effort: an unwritable cache only means computing again)."""
    path = cache_dir() / "memo" / f"{kind}-{key}.json"
    with contextlib.suppress(OSError, ValueError):
        value = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(value, dict):
            return value, True
    value = compute()
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".json", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            json.dump(value, out)  # floats round-trip exactly (repr), inf as Infinity
        os.replace(tmp, path)  # readers see no file or a whole one
    return value, False
