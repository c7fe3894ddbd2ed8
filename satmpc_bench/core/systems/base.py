"""Systems and the discrete model the NLP and the simulation share.

A :class:`System` is what a user brings: state and input names, default parameters and
a right-hand side, either a discrete map x+ = f(x, u) or an ODE dx/dt = f(x, u). The
right-hand side is one function of value lists and an operator table (:class:`Ops`), so
the same code builds the CasADi NLP (symbols) and steps the closed loop (floats, no
CasADi call per step).

A :class:`Model` is a system made ready for the NLP: parameters bound, the ODE
discretised (explicit Euler or classic RK4 with step h), and, when the operating point
is not the origin, shifted to deviation variables x~ = x - x_eq, u~ = u - u_eq so that
the cost, the bounds and the terminal set are about the equilibrium.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

from satmpc_bench.core.arrays import FloatArray

from .expressions import CASADI_OPS, FLOAT_OPS, Ops

# f(x, u, params, ops) -> list of expressions (next state, or the state derivative)
RightHandSide = Callable[[Sequence[Any], Sequence[Any], Mapping[str, float], Ops], list[Any]]
TimeKind = Literal["discrete", "continuous"]


@dataclass(frozen=True)
class System:
    """A benchmark system: dimensions, names, default parameters, right-hand side.

    ``operating_point`` is the published (x, u) in physical units, if any: x as printed
    (often rounded), u the steady inputs; :func:`equilibrium` computes the exact x.
    """

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    defaults: Mapping[str, float]
    rhs: RightHandSide
    time: TimeKind
    description: str
    source: str = ""
    operating_point: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    origin: str = "registered"  # registered | yaml | plugin <entry point>

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    def params(self, overrides: Mapping[str, float]) -> dict[str, float]:
        """Merge user parameters over the defaults; unknown names are rejected upstream."""
        merged = dict(self.defaults)
        merged.update(overrides)
        return merged


def _axpy(a: float, x: Sequence[Any], y: Sequence[Any]) -> list[Any]:
    return [yi + a * xi for xi, yi in zip(x, y, strict=True)]


@dataclass(frozen=True)
class Model:
    """A system as a discrete map in the NLP's variables (deviation variables if shifted)."""

    system: System
    params: Mapping[str, float]
    method: Literal["euler", "rk4"] | None = None
    h: float | None = None
    x_eq: tuple[float, ...] = ()
    u_eq: tuple[float, ...] = ()
    _shift: bool = field(init=False, default=False)

    def __post_init__(self) -> None:
        n, m = self.system.n_states, self.system.n_inputs
        if not self.x_eq:
            object.__setattr__(self, "x_eq", (0.0,) * n)
        if not self.u_eq:
            object.__setattr__(self, "u_eq", (0.0,) * m)
        # No shift at the origin: the paper's map stays bit for bit what it is.
        shift = any(v != 0.0 for v in (*self.x_eq, *self.u_eq))
        object.__setattr__(self, "_shift", shift)

    @property
    def shifted(self) -> bool:
        return self._shift

    def physical(self, x: Sequence[Any], u: Sequence[Any], ops: Ops) -> list[Any]:
        """One step x(k+1) of the system in physical units."""
        p, f = self.params, self.system.rhs
        if self.system.time == "discrete":
            return f(x, u, p, ops)
        h = float(self.h or 0.0)
        if self.method == "euler":
            return _axpy(h, f(x, u, p, ops), x)
        k1 = f(x, u, p, ops)
        k2 = f(_axpy(h / 2, k1, x), u, p, ops)
        k3 = f(_axpy(h / 2, k2, x), u, p, ops)
        k4 = f(_axpy(h, k3, x), u, p, ops)
        return [
            xi + h / 6 * (a + 2 * b + 2 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
        ]

    def map(self, x: Sequence[Any], u: Sequence[Any], ops: Ops = CASADI_OPS) -> list[Any]:
        """One step in the NLP's variables: x~+ = f(x~ + x_eq, u~ + u_eq) - x_eq."""
        if not self._shift:
            return self.physical(x, u, ops)
        xp = [a + b for a, b in zip(x, self.x_eq, strict=True)]
        up = [a + b for a, b in zip(u, self.u_eq, strict=True)]
        return [a - b for a, b in zip(self.physical(xp, up, ops), self.x_eq, strict=True)]

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """One nominal step on floats (the simulation's hot path)."""
        return np.array(self.map(x.tolist(), u.tolist(), FLOAT_OPS), dtype=float)

    def rollout(self, x0: FloatArray, u: FloatArray) -> FloatArray:
        """States (N+1, n) from the inputs ``u`` open loop: :meth:`step`'s arithmetic on
        plain lists (bit for bit the same states, a third of the time: the quick
        feasibility test rolls out twice per draw). Outside the model's domain (sqrt of
        a negative level, an overflow) the rest is NaN."""
        xs = np.full((u.shape[0] + 1, len(x0)), np.nan)
        x = x0.tolist()
        rows = [x]
        for uk in u.tolist():
            try:
                x = self.map(x, uk, FLOAT_OPS)
            except (OverflowError, ValueError, ZeroDivisionError):
                break
            rows.append(x)
        xs[: len(rows)] = rows
        return xs

    def record(self) -> dict[str, Any]:
        """What the manifest says about the model."""
        return {
            "system": self.system.name,
            "origin": self.system.origin,
            "time": self.system.time,
            "discretization": (
                None if self.system.time == "discrete" else {"method": self.method, "h": self.h}
            ),
            "params": dict(self.params),
            "states": list(self.system.states),
            "inputs": list(self.system.inputs),
            "deviation_variables": self._shift,
            "x_eq": list(self.x_eq),
            "u_eq": list(self.u_eq),
        }


class EquilibriumError(ValueError):
    """No equilibrium near the stated operating point."""


def equilibrium(
    system: System,
    params: Mapping[str, float],
    x_guess: Sequence[float],
    u_eq: Sequence[float],
) -> FloatArray:
    """The exact equilibrium for the steady inputs ``u_eq``, by Newton from ``x_guess``.

    Published operating points are printed rounded; the exact one solves f(x, u_eq) = 0
    (ODE) or f(x, u_eq) = x (map). Raises :class:`EquilibriumError` when Newton does not
    converge, or converges far (more than 10 % of the guess's scale) from the guess.
    """
    n = system.n_states
    xs = ca.SX.sym("x", n)
    us = [float(v) for v in u_eq]
    out = system.rhs(ca.vertsplit(xs), us, params, CASADI_OPS)
    residual: Any = ca.vertcat(*out)
    if system.time == "discrete":
        residual = residual - xs
    fun = ca.Function("residual", [xs], [residual, ca.jacobian(residual, xs)])
    x = np.array(x_guess, dtype=float)
    scale = np.maximum(np.abs(x), 1.0)
    r0 = np.array(fun(x)[0], dtype=float).ravel()
    for _ in range(100):
        r, jac = (np.array(v, dtype=float) for v in fun(x))
        r = r.ravel()
        if np.all(np.isfinite(r)) and np.max(np.abs(r)) <= 1e-12 * max(1.0, np.max(np.abs(r0))):
            break
        try:
            dx = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError:
            raise EquilibriumError(
                f"x = {list(x_guess)} is not an equilibrium for u = {list(u_eq)}: the residual "
                f"there is {np.round(r0, 6).tolist()} and the Jacobian is singular"
            ) from None
        # Damped: never move more than the guess's scale in one step.
        t = min(1.0, float(np.min(scale / np.maximum(np.abs(dx), 1e-300))))
        x = x + t * dx
    r = np.array(fun(x)[0], dtype=float).ravel()
    if not np.all(np.isfinite(x)) or np.max(np.abs(r)) > 1e-9 * max(1.0, np.max(np.abs(r0))):
        raise EquilibriumError(
            f"x = {list(x_guess)} is not an equilibrium for u = {list(u_eq)}: the residual "
            f"there is {np.round(r0, 6).tolist()} and Newton finds none nearby"
        )
    if np.any(np.abs(x - np.array(x_guess)) > 0.1 * scale):
        raise EquilibriumError(
            f"x = {list(x_guess)} is not an equilibrium for u = {list(u_eq)} (residual "
            f"{np.round(r0, 6).tolist()}); the nearest one found is {np.round(x, 6).tolist()}"
        )
    return x
