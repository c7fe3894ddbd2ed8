"""A tiny plugin for the tests: a discrete double integrator, registered by entry point."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from satmpc_bench.core.systems import System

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


# ------------------------------------------------------------------ policies

from pydantic import BaseModel, ConfigDict  # noqa: E402

from satmpc_bench.core.policies import Policy, SolveInfo  # noqa: E402


class OneStep(Policy):
    """Applies one input after every solve: classic NMPC written as a plugin."""

    source = "test plugin"

    def plan(self, info: SolveInfo) -> int:
        return 1


class _WrongOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    after: int = 2  # the NLP after which plan() goes wrong


class Wrong(Policy):
    """Returns a plan of 0 inputs at its ``after``-th solve: an invalid decision."""

    Options = _WrongOptions
    source = "test plugin"

    def plan(self, info: SolveInfo) -> int:
        return 0 if info.n_solves >= self.options.after else 1  # type: ignore[attr-defined]
