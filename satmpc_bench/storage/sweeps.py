"""Sweep directories: ``sweep.json`` (axes, points, slugs; ``complete`` once every point
is) beside ``points/<slug>/``, ordinary run directories."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from satmpc_bench.core.errors import ResultsError
from satmpc_bench.storage.runs import MANIFEST, atomic_write_bytes

SWEEP_FILE = "sweep.json"
SWEEP_SCHEMA = 1


def write_sweep(path: Path, manifest: dict[str, Any]) -> None:
    """Write ``sweep.json`` atomically (a reader never sees half a manifest)."""
    atomic_write_bytes(path / SWEEP_FILE, (json.dumps(manifest, indent=2) + "\n").encode())


def recorded_sweep(path: Path) -> dict[str, Any]:
    """The manifest a sweep directory holds, complete or not."""
    file = path / SWEEP_FILE
    try:
        data: dict[str, Any] = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ResultsError(f"{file}: cannot read the sweep manifest: {err}") from None
    return data


def read_sweep(path: Path) -> dict[str, Any]:
    """A sweep manifest whose every point is a complete run, or why not."""
    file = path / SWEEP_FILE
    manifest = recorded_sweep(path)
    if manifest.get("schema_version") != SWEEP_SCHEMA:
        raise ResultsError(f"{file}: schema_version {manifest.get('schema_version')!r} unknown")
    for p in manifest.get("points", []):
        d = path / "points" / p["slug"]
        if not (d / MANIFEST).is_file():
            state = "partial" if d.exists() else "missing"
            raise ResultsError(
                f"{path}: point {p['slug']} is {state} (finish it: satmpc-bench run "
                f"{manifest.get('source', 'CONFIG')} --out {path} --resume)"
            )
    return manifest


def is_sweep(path: Path) -> bool:
    return (path / SWEEP_FILE).is_file()
