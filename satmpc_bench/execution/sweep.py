"""Running a sweep: every point an ordinary run directory, points that differ only in
the reuse options computed in one pass.

All points share the seed, so their samples and disturbances are common random numbers:
differences between points are paired.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from satmpc_bench.config.sweeps import Point, SweepConfig
from satmpc_bench.core.errors import UserError
from satmpc_bench.execution.runner import progress_bar, run_shared, share_key
from satmpc_bench.storage.runs import MANIFEST, RUN_START
from satmpc_bench.storage.sweeps import SWEEP_FILE, SWEEP_SCHEMA, recorded_sweep, write_sweep


def share_groups(points: list[Point]) -> list[list[Point]]:
    """Points that differ only in the reuse options, together: each group is one pass."""
    groups: dict[str, list[Point]] = {}
    for p in points:
        groups.setdefault(share_key(p.exp), []).append(p)
    return list(groups.values())


def run_sweep(
    sweep: SweepConfig,
    points: list[Point],
    out: Path,
    *,
    source: Path,
    force: bool = False,
    resume: bool = False,
    yes: bool = False,
    progress: bool = True,
    command: list[str] | None = None,
) -> dict[str, Any]:
    """Run every point into ``out/points/<slug>``; returns the sweep manifest.

    ``resume`` continues at point level (complete points are kept) and, inside an
    interrupted point, at chunk level.
    """
    if len(points) > sweep.max_points and not yes:
        raise UserError(
            f"{source}: sweep has {len(points)} points, more than sweep.max_points = "
            f"{sweep.max_points}: pass --yes to run them all"
        )
    file = out / SWEEP_FILE
    if out.exists() and any(out.iterdir()) and not resume:
        if not force:
            raise UserError(
                f"{out}: output directory exists and is not empty "
                "(use --resume to continue a sweep, --force to replace it)"
            )
        shutil.rmtree(out)
    if resume and not file.is_file():
        raise UserError(f"{out}: no {SWEEP_FILE}: not a sweep directory")
    manifest: dict[str, Any] = {
        "schema_version": SWEEP_SCHEMA,
        "tool": "satmpc-bench",
        "kind": "sweep",
        "source": str(source),
        "combine": sweep.combine,
        "axes": sweep.axes,
        "points": [{"slug": p.slug, "values": p.values} for p in points],
        "shared_work": [[p.slug for p in g] for g in share_groups(points) if len(g) > 1],
        "complete": False,
    }
    if resume:
        old = recorded_sweep(out)
        if [p["slug"] for p in old.get("points", [])] != [p.slug for p in points]:
            raise UserError(
                f"{out}: cannot resume: the sweep's points differ from the recorded ones"
            )
    (out / "points").mkdir(parents=True, exist_ok=True)
    write_sweep(out, manifest)
    walls: dict[str, float] = {}
    todo = [p for p in points if not (out / "points" / p.slug / MANIFEST).is_file()]
    # One bar over the whole sweep: every point's samples, points already done excluded.
    with progress_bar(sum(p.exp.sampling.n_samples for p in todo), "sweep", progress) as bar:
        # Points that differ only in the reuse options share one pass (samples, first
        # NLPs and classic loops computed once); each still gets its own run directory.
        for group in share_groups(todo):
            dirs = [out / "points" / p.slug for p in group]
            partial = [(d / RUN_START).is_file() for d in dirs]
            bar.set_description(group[0].slug[:40] + (" +" if len(group) > 1 else ""))
            ms = run_shared([p.exp for p in group], dirs, force=True, resume=partial,
                            progress=progress, command=command, bar=bar)  # fmt: skip
            for p, m in zip(group, ms, strict=True):
                walls[p.slug] = float(m.get("wall_seconds", 0.0))
    manifest["complete"] = True
    manifest["wall_seconds"] = walls
    write_sweep(out, manifest)
    return manifest
