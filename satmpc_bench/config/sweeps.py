"""Parameter sweeps: one config, many points, each point an ordinary run directory.

A sweep config is an experiment config with a ``sweep:`` block::

    sweep:
      combine: grid            # or zip
      axes:
        horizon: [6, 12, 24]
        closed_loop.max_reuse: [1, 4, 12]

Every point is validated like a config before anything runs. The sweep directory holds
``sweep.json`` (axes, points, slugs; ``complete`` once every point is) and
``points/<slug>/``, ordinary run directories that ``report`` and ``plot`` accept. All
points share the seed, so their samples and disturbances are common random numbers:
differences between points are paired.
"""

from __future__ import annotations

import copy
import itertools
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from satmpc_bench.config.models import Experiment, _format_error, apply_overrides
from satmpc_bench.core.errors import ConfigError, ResultsError, UserError

SWEEP_FILE = "sweep.json"
SWEEP_SCHEMA = 1
# Fields whose value is a free mapping: a sweep may set a key that the base omits.
FREE_MAPPINGS = ("system.params",)


class SweepConfig(BaseModel):
    """The ``sweep:`` block."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    combine: Literal["grid", "zip"] = "grid"
    axes: dict[str, list[Any]]
    max_points: Annotated[int, Field(ge=1)] = 50


@dataclass(frozen=True)
class Point:
    """One point of a sweep: its axis values, directory name and experiment."""

    slug: str
    values: dict[str, Any]
    exp: Experiment


def _check_path(base: dict[str, Any], path: str) -> None:
    node: Any = base
    parts = path.split(".")
    for i, key in enumerate(parts):
        where = ".".join(parts[:i])
        if isinstance(node, dict) and key in node:
            node = node[key]
            continue
        if isinstance(node, dict) and where in FREE_MAPPINGS and i == len(parts) - 1:
            return
        raise ValueError(f"axis {path!r}: no such config field")


def _set_path(data: dict[str, Any], path: str, value: Any) -> None:
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[last] = value


def _slug_value(value: Any) -> str:
    text = json.dumps(value, separators=(",", ":")) if not isinstance(value, str) else value
    return "".join(c if c.isalnum() or c in ".-_," else "_" for c in text)


def _slug(values: dict[str, Any]) -> str:
    return "__".join(f"{path.split('.')[-1]}={_slug_value(v)}" for path, v in values.items())


def expand(data: dict[str, Any], source: Path, **overrides: Any) -> tuple[SweepConfig, list[Point]]:
    """The validated points of a sweep config (CLI overrides apply to every point)."""
    base = {k: v for k, v in data.items() if k != "sweep"}
    try:
        sweep = SweepConfig.model_validate(data["sweep"])
    except ValidationError as err:
        msg = _format_error(source, err).replace(f"{source}: ", f"{source}: sweep.", 1)
        raise ConfigError(msg) from None
    try:
        base_exp = Experiment.model_validate(base)
    except ValidationError as err:
        raise ConfigError(_format_error(source, err)) from None
    dumped = base_exp.model_dump(mode="json")
    axes = list(sweep.axes.items())
    if not axes:
        raise ConfigError(f"{source}: sweep.axes: give at least one axis")
    for path, values in axes:
        try:
            _check_path(dumped, path)
        except ValueError as err:
            raise ConfigError(f"{source}: sweep.axes: {err}") from None
        if not values:
            raise ConfigError(f"{source}: sweep.axes.{path}: the axis has no values")
    if sweep.combine == "zip" and len({len(v) for _, v in axes}) > 1:
        sizes = ", ".join(f"{p} {len(v)}" for p, v in axes)
        raise ConfigError(f"{source}: sweep: zip axes differ in length ({sizes})")
    combos = (
        list(zip(*(v for _, v in axes), strict=True))
        if sweep.combine == "zip"
        else list(itertools.product(*(v for _, v in axes)))
    )
    points: list[Point] = []
    for combo in combos:
        chosen = dict(zip((p for p, _ in axes), combo, strict=True))
        d = copy.deepcopy(base)
        for path, value in chosen.items():
            _set_path(d, path, value)
        try:
            exp = Experiment.model_validate(d)
        except ValidationError as err:
            bad = ", ".join(f"{p} = {v!r}" for p, v in chosen.items())
            msg = _format_error(source, err).removeprefix(f"{source}: ")
            raise ConfigError(f"{source}: sweep point {bad}: {msg}") from None
        exp = apply_overrides(exp, **overrides)
        points.append(Point(_slug(chosen), chosen, exp))
    slugs = [p.slug for p in points]
    if len(set(slugs)) != len(slugs):
        raise ConfigError(f"{source}: sweep: two points have the same values")
    return sweep, points


def share_groups(points: list[Point]) -> list[list[Point]]:
    """Points that differ only in the reuse options, together: each group is one pass."""
    from satmpc_bench.execution.runner import share_key

    groups: dict[str, list[Point]] = {}
    for p in points:
        groups.setdefault(share_key(p.exp), []).append(p)
    return list(groups.values())


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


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
    from satmpc_bench.execution.runner import progress_bar, run_shared
    from satmpc_bench.storage.runs import MANIFEST, RUN_START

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
        old = json.loads(file.read_text(encoding="utf-8"))
        if [p["slug"] for p in old.get("points", [])] != [p.slug for p in points]:
            raise UserError(
                f"{out}: cannot resume: the sweep's points differ from the recorded ones"
            )
    (out / "points").mkdir(parents=True, exist_ok=True)
    _write_json(file, manifest)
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
    _write_json(file, manifest)
    return manifest


def read_sweep(path: Path) -> dict[str, Any]:
    """A sweep manifest whose every point is a complete run, or why not."""
    from satmpc_bench.storage.runs import MANIFEST

    file = path / SWEEP_FILE
    try:
        manifest: dict[str, Any] = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ResultsError(f"{file}: cannot read the sweep manifest: {err}") from None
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
