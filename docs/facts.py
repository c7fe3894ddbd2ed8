"""The measured figures the docs state, read from the committed result files.

A docs page writes ``{{ fact:KEY }}`` (or ``{{ fact:KEY|SPEC }}`` with a format spec such
as ``.4f``) wherever it states a number that a committed result holds; the mkdocs hook
(``docs/hooks.py``) renders it from the file at build time, so a page cannot drift from
the data, and an unknown key fails the strict build. ``KEY.ci`` is the 95 % interval of
KEY where the report gives one.

Keys, each a dotted path into one source:

- ``paper.<report path>``: the report of ``results/paper`` (``report --format json``):
  ``paper.distribution.lower_pct``, ``paper.tables.lower/nominal.nlp_saving_pct``,
  ``paper.overall.nlp_saving_total_pct``, ...; the same for ``systems.NAME.`` (the runs
  under ``results/systems/``) and ``policies.NAME.`` (``results/policies/``).
- ``<run>.manifest.<path>``: the run's manifest (``paper.manifest.wall_seconds``).
- ``<run>.disturbed_removed``: "R of N", the disturbed pairs left out.
- ``bench.<file stem>.<path>``: a committed bench JSON (``bench.bench-5000.speedup``).
- ``check.<run>.numbers``: how many numbers an exact ``check`` of that run compares;
  ``check.<run>.statistical``: how many a statistical one tests.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PLACEHOLDER = re.compile(r"\{\{\s*fact:([A-Za-z0-9_./,+-]+?)(?:\|([^}\s]+))?\s*\}\}")
Value = float | int | str | tuple[float, float]


def _flatten(prefix: str, data: Any, out: dict[str, Value]) -> None:
    if isinstance(data, Mapping):
        for key, value in data.items():
            if str(key).endswith("_ci") and isinstance(value, list) and len(value) == 2:
                if all(isinstance(v, int | float) for v in value):
                    out[f"{prefix}{str(key).removesuffix('_ci')}.ci"] = (
                        float(value[0]),
                        float(value[1]),
                    )
                continue
            _flatten(f"{prefix}{key}.", value, out)
    elif isinstance(data, list):  # items by index: ``wall_seconds_runs.0``
        for i, value in enumerate(data):
            _flatten(f"{prefix}{i}.", value, out)
    elif isinstance(data, bool):
        out[prefix[:-1]] = str(data).lower()
    elif isinstance(data, int | float | str):
        out[prefix[:-1]] = data


def _run_facts(name: str, path: Path, out: dict[str, Value]) -> None:
    from satmpc_bench.reporting.check import report_numbers, statistical_numbers
    from satmpc_bench.reporting.report import build_report
    from satmpc_bench.storage.runs import read_run

    run = read_run(path)
    rep = build_report(run.samples, run.trajectories, run.manifest)
    for block in ("distribution", "tables", "overall", "policies"):
        if rep.get(block):
            _flatten(f"{name}.{block}.", rep[block], out)
    _flatten(f"{name}.manifest.", run.manifest, out)
    disturbed = [t for k, t in rep["tables"].items() if k.endswith("disturbed")]
    removed = sum(t["n_removed"] for t in disturbed)
    out[f"{name}.disturbed_removed"] = f"{removed} of {removed + sum(t['n'] for t in disturbed)}"
    out[f"check.{name}.numbers"] = len(report_numbers(rep))  # exact mode
    out[f"check.{name}.statistical"] = len(statistical_numbers(run.samples, run.trajectories))


@cache
def _group(root: Path, group: str) -> dict[str, Value]:
    """The facts of one source: a run (``paper``, ``systems.NAME``, ``policies.NAME``)
    or a bench file (``bench.STEM``), read once per build."""
    out: dict[str, Value] = {}
    results = root / "results"
    kind, _, name = group.partition(".")
    if kind == "bench":
        _flatten(f"{group}.", json.loads((results / "bench" / f"{name}.json").read_text()), out)
    else:
        path = results / "paper" if group == "paper" else results / kind / name
        _run_facts(group, path, out)
    return out


def _group_of(key: str) -> str:
    parts = key.split(".")
    if parts[0] == "check":
        parts = parts[1:]
    return parts[0] if parts[0] == "paper" else ".".join(parts[:2])


def facts(root: Path = ROOT) -> dict[str, Value]:
    """Every fact the committed results hold (each source read once per build)."""
    results = root / "results"
    groups = ["paper"]
    for folder in ("systems", "policies"):
        groups += [f"{folder}.{run.name}" for run in sorted((results / folder).iterdir())
                   if (run / "manifest.json").is_file()]  # fmt: skip
    groups += [f"bench.{f.stem}" for f in sorted((results / "bench").glob("*.json"))]
    out: dict[str, Value] = {}
    for group in groups:
        out.update(_group(root, group))
    return out


def render(key: str, spec: str | None = None, root: Path = ROOT) -> str:
    """The fact ``key`` as the docs print it (``spec``: a format spec for numbers;
    defaults: 2 decimals for a float, thousands separators for an integer)."""
    group = _group_of(key)
    try:
        known = _group(root, group)
    except FileNotFoundError:
        known = {}
    if key not in known:
        raise KeyError(f"no fact {key!r} in the committed results (see docs/facts.py)")
    value = known[key]
    if isinstance(value, tuple):
        return "[" + ", ".join(format(v, spec or ".2f") for v in value) + "]"
    if isinstance(value, bool | str):
        return str(value)
    if isinstance(value, int):
        return format(value, spec or ",")
    return format(value, spec or ".2f")


def render_page(markdown: str, root: Path = ROOT) -> str:
    """``markdown`` with every ``{{ fact:... }}`` replaced by its value."""
    return PLACEHOLDER.sub(lambda m: render(m.group(1), m.group(2), root), markdown)
