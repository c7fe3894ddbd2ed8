"""A tiny plugin for the tests: a discrete double integrator, registered by entry point."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from satmpc_bench.systems import System

if os.environ.get("SATMPC_DEMO_PLUGIN_BROKEN"):
    raise RuntimeError("this plugin is broken on purpose")


def _rhs(x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Any) -> list[Any]:
    h = p["h"]
    return [x[0] + h * x[1], x[1] + h * u[0]]


def double_integrator() -> System:
    return System(
        name="double_integrator",
        states=("position", "velocity"),
        inputs=("force",),
        defaults={"h": 0.1},
        rhs=_rhs,
        time="discrete",
        description="double integrator, explicit Euler (test plugin)",
        source="any control textbook",
    )
