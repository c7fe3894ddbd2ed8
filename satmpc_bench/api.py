"""The library functions behind each CLI command: glue between config, runner, results, report."""

from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .config import Experiment, apply_overrides, load_config
from .report import build_report, render
from .results import newest_run, read_run
from .runner import run_experiment

DEFAULT_RESULTS = Path("results")


def validate(config: Path) -> Experiment:
    """Load and validate a config without running anything."""
    return load_config(config)


def run(
    config: Path,
    *,
    out: Path | None = None,
    samples: int | None = None,
    seed: int | None = None,
    jobs: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Run an experiment into a new run directory and return its path."""
    exp = apply_overrides(load_config(config), samples=samples, seed=seed, jobs=jobs)
    if out is None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        out = DEFAULT_RESULTS / f"{exp.name}-{stamp}"
    run_experiment(exp, out, force=force, progress=progress, command=sys.argv)
    return out


def report(run_dir: Path | None = None, fmt: str = "text") -> str:
    """Render the report of a run directory (default: the newest under results/)."""
    path = run_dir if run_dir is not None else newest_run(DEFAULT_RESULTS)
    r = read_run(path)
    meta: dict[str, Any] = {
        "path": str(path),
        "config": r.manifest.get("config", {}),
        "wall_seconds": r.manifest.get("wall_seconds"),
        "git_commit": r.manifest.get("git_commit"),
        "versions": r.manifest.get("versions"),
    }
    return render(build_report(r.samples, r.trajectories, meta), fmt)
