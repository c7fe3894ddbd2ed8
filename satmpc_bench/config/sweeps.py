"""Parameter sweeps: one config expanded into many validated points.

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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import apply_overrides, format_errors
from satmpc_bench.core.errors import ConfigError

# Fields whose value is a free mapping: a sweep may set a key that the base omits.
FREE_MAPPINGS = ("system.params",)


class SweepConfig(BaseModel):
    """The ``sweep:`` block."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    combine: Literal["grid", "zip"] = "grid"
    axes: dict[str, list[Any]]
    max_points: Annotated[int, Field(ge=1, le=10_000)] = 50


# A sweep's points are run directories: beyond this many, no --yes builds them.
HARD_MAX_POINTS = 10_000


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


def expand(
    data: dict[str, Any], source: Path, yes: bool = False, **overrides: Any
) -> tuple[SweepConfig, list[Point]]:
    """The validated points of a sweep config (CLI overrides apply to every point); more
    than ``sweep.max_points`` only with ``yes``."""
    base = {k: v for k, v in data.items() if k != "sweep"}
    try:
        sweep = SweepConfig.model_validate(data["sweep"])
    except ValidationError as err:
        raise ConfigError(
            *(
                f"{source}: sweep.{line.removeprefix(f'{source}: ')}"
                for line in format_errors(source, err, SweepConfig)
            )
        ) from None
    try:
        base_exp = Experiment.model_validate(base)
    except ValidationError as err:
        raise ConfigError(*format_errors(source, err)) from None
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
    # The count from the axes' lengths, before any point is built: a sweep of two long
    # axes (millions of points) is refused at once, not after building them.
    count = len(axes[0][1]) if sweep.combine == "zip" else math.prod(len(v) for _, v in axes)
    if count > HARD_MAX_POINTS:
        raise ConfigError(
            f"{source}: sweep: {count} points, more than the {HARD_MAX_POINTS} a sweep can "
            "hold (each point is a run directory): split it"
        )
    if count > sweep.max_points and not yes:
        raise ConfigError(
            f"{source}: sweep has {count} points, more than sweep.max_points = "
            f"{sweep.max_points}: raise sweep.max_points, or pass --yes to run them all"
        )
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
            raise ConfigError(
                *(
                    f"{source}: sweep point {bad}: {line.removeprefix(f'{source}: ')}"
                    for line in format_errors(source, err)
                )
            ) from None
        exp = apply_overrides(exp, **overrides)
        points.append(Point(_slug(chosen), chosen, exp))
    slugs = [p.slug for p in points]
    if len(set(slugs)) != len(slugs):
        raise ConfigError(f"{source}: sweep: two points have the same values")
    return sweep, points
