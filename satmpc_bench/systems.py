"""Benchmark systems: discrete-time dynamics written once for CasADi and NumPy.

A system's dynamics are a plain Python function of state and input sequences that
returns a list of expressions, so the same code builds the CasADi NLP (symbolic
arguments) and steps the closed-loop simulation (floats) without a CasADi call per step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

Dynamics = Callable[[Sequence[Any], Sequence[Any], Mapping[str, float]], list[Any]]


@dataclass(frozen=True)
class System:
    """A registered system: its dimensions, default parameters and dynamics."""

    name: str
    n_states: int
    n_inputs: int
    defaults: Mapping[str, float]
    dynamics: Dynamics
    description: str

    def params(self, overrides: Mapping[str, float]) -> dict[str, float]:
        """Merge user parameters over the defaults; unknown names are rejected upstream."""
        merged = dict(self.defaults)
        merged.update(overrides)
        return merged

    def step(
        self, x: NDArray[np.float64], u: NDArray[np.float64], params: Mapping[str, float]
    ) -> NDArray[np.float64]:
        """One nominal step ``f(x, u)`` on floats."""
        return np.array(self.dynamics(x.tolist(), u.tolist(), params), dtype=float)


def _chen_allgower(x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # Paper eq. (12): the Chen-Allgoewer example, explicit Euler with step h.
    h = p["h"]
    mu = p["mu"]
    x1, x2 = x[0], x[1]
    v = u[0]
    return [
        x1 + h * x2 + h * (mu + (1.0 - mu) * x1) * v,
        x2 + h * x1 + h * (mu - 4.0 * (1.0 - mu) * x2) * v,
    ]


SYSTEMS: dict[str, System] = {
    "chen_allgower": System(
        name="chen_allgower",
        n_states=2,
        n_inputs=1,
        defaults={"h": 0.1, "mu": 0.5},
        dynamics=_chen_allgower,
        description=(
            "Chen & Allgoewer (1998) example, explicit Euler with step h (paper eq. 12; "
            "mu = 0.5 gives the paper's coefficients 0.5, 0.5 and 2.0)"
        ),
    ),
}


def get_system(name: str) -> System:
    """Look up a system by name; ``KeyError`` lists the known names."""
    try:
        return SYSTEMS[name]
    except KeyError:
        known = ", ".join(sorted(SYSTEMS))
        raise KeyError(f"unknown system {name!r} (known: {known})") from None
