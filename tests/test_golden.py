"""Regression guard: the smoke run's report against a committed golden file.

Counts (samples, draws, bounds, NLPs, statuses) must match exactly: they are decided by
converged solves and a 1e-6 saturation tolerance, far from round-off. Costs and their
percentages are sums of ~12 floating-point stage costs of IPOPT solutions converged to
1e-10, so across platforms they may move by ~1e-9 relative; 1e-7 leaves room for that
and nothing else.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.make_golden import GOLDEN, smoke_numbers

REL = 1e-7


def _compare(got: Any, want: Any, where: str) -> None:
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for k in want:
            _compare(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _compare(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert got == pytest.approx(want, rel=REL, abs=1e-12), where
    else:
        assert got == want, where


def test_smoke_report_matches_golden(smoke_run: Path) -> None:
    want = json.loads(GOLDEN.read_text())
    got = json.loads(json.dumps(smoke_numbers(smoke_run)))
    _compare(got, want, "report")
