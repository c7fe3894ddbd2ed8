"""The product says what it is, not how it got there: no dates, before/after timing
pairs, "used to", "earlier" or issue numbers in the package's code comments, C sources
and configs, nor in the benchmarks' C. The record of what changed what lives in
CHANGELOG.md and docs/performance-log.md (the code points there by name).

The docs pages are checked too, all but docs/performance-log.md: docs/performance.md
holds today's figures (rendered from results/bench/ at build time, so its source holds
no date), how the fast path works, how to reproduce; a page that discusses a result
names its file, and the file its date.

Timing quotes ("~15 ms", "0.26 s") are kept out of the package's Python and C as well:
a comment says why a constant is what it is and names the entry of the log that holds
the figures. A physical quantity written as an assignment ("h = 0.05 s") is not a
timing."""

from __future__ import annotations

import re

from tests.helpers import ROOT

HISTORY = re.compile(
    r"20\d\d-\d\d-\d\d"  # a date
    r"|\d(?:\.\d+)? ?m?s ?(?:->|→) ?\d"  # a timing before -> after
    r"|\bused to\b|\b[Ee]arlier\b(?! than)"  # narration ("earlier than" compares)
    r"|\b[Ii]ssue \d+"  # an issue reference
)
TIMING = re.compile(
    r"(?<![\d.])\d+(?:\.\d+)? ?(?:ms|us|µs)\b"  # milli-, microseconds
    r"|(?<![\d.])(?<!= )\d+(?:\.\d+)? s\b"  # seconds, not an assignment's unit
)
CODE = [
    *(ROOT / "satmpc_bench").rglob("*.py"),
    *(ROOT / "satmpc_bench").rglob("*.c"),
    *(ROOT / "satmpc_bench").rglob("*.h"),
]
CHECKED = [
    *(ROOT / "satmpc_bench").rglob("*.py"),
    *(ROOT / "satmpc_bench").rglob("*.c"),
    *(ROOT / "satmpc_bench" / "configs").rglob("*.yaml"),
    *(ROOT / "benchmarks").glob("*.c"),
    *(p for p in (ROOT / "docs").glob("*.md") if p.name != "performance-log.md"),
]


def history_lines(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if HISTORY.search(line)]


def test_the_performance_page_is_short() -> None:
    assert len((ROOT / "docs" / "performance.md").read_text().splitlines()) <= 300


def test_no_history_in_the_product() -> None:
    found = [
        f"{path.relative_to(ROOT)}: {line}"
        for path in CHECKED
        for line in history_lines(path.read_text(encoding="utf-8"))
    ]
    assert len(CHECKED) > 50 and found == []


def test_the_guard_sees_history() -> None:
    text = "# measured 2026-12-17\n# 68 s -> 26 s\n# the QPs that used to fail\n# Issue 21\n"
    assert len(history_lines(text)) == 4
    assert history_lines("# a rate of 0.5 s per sample; x -> y\n") == []


def test_no_timing_quotes_in_the_code() -> None:
    found = [
        f"{path.relative_to(ROOT)}: {line.strip()}"
        for path in CODE
        for line in path.read_text(encoding="utf-8").splitlines()
        if TIMING.search(line)
    ]
    assert len(CODE) > 50 and found == []


def test_the_timing_guard_sees_a_timing() -> None:
    assert TIMING.search("# IPOPT took ~15 ms per start")
    assert TIMING.search("# 50 iterations (0.26 s) to its limit")
    assert TIMING.search("# 140 us against 285 us")
    assert not TIMING.search("# RK4 with h = 0.05 s")
    assert not TIMING.search('f"{seconds:.1f} s"')
