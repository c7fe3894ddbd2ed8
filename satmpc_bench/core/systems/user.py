"""Systems stated in YAML: names, parameters and one equation per state, no Python."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .base import System, TimeKind
from .expressions import Expression, ExpressionError, Ops, parse


def _check_names(states: Sequence[str], inputs: Sequence[str], params: Mapping[str, float]) -> None:
    seen: dict[str, str] = {}
    for kind, names in (("state", states), ("input", inputs), ("parameter", list(params))):
        for name in names:
            if not isinstance(name, str) or not name.isidentifier() or name.startswith("_"):
                raise ValueError(f"{kind} name {name!r} is not a plain identifier")
            if name in seen:
                what = "twice" if seen[name] == kind else f"as a {seen[name]} and a {kind}"
                raise ValueError(f"{kind} {name!r} is named {what}")
            seen[name] = kind


def user_system(
    name: str,
    states: Sequence[str],
    inputs: Sequence[str],
    params: Mapping[str, float],
    equations: Sequence[str] | Mapping[str, str],
    time: TimeKind,
) -> System:
    """A :class:`System` from YAML data; ``ValueError`` names the field and the reason.

    ``equations`` is one expression per state, as a list in state order or a mapping
    from state name to expression (``ode`` for dx/dt, ``map`` for x(k+1)).
    """
    field = "ode" if time == "continuous" else "map"
    if not states:
        raise ValueError("states: at least one state is needed")
    if not inputs:
        raise ValueError("inputs: at least one input is needed")
    _check_names(states, inputs, params)
    if isinstance(equations, Mapping):
        unknown = [k for k in equations if k not in states]
        if unknown:
            raise ValueError(f"{field}: {unknown[0]!r} is not a state")
        missing = [s for s in states if s not in equations]
        if missing:
            raise ValueError(f"{field}: no equation for state {missing[0]!r}")
        texts = [(s, equations[s]) for s in states]
    else:
        if len(equations) != len(states):
            raise ValueError(f"{field}: {len(equations)} equation(s) for {len(states)} state(s)")
        texts = list(zip(states, equations, strict=True))
    names = [*states, *inputs, *params]
    compiled: list[Expression] = []
    for state, text in texts:
        try:
            compiled.append(parse(text, names))
        except ExpressionError as err:
            raise ValueError(f"{field}.{state}: {err}") from None
    state_names, input_names = tuple(states), tuple(inputs)

    def rhs(x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops) -> list[Any]:
        env: dict[str, Any] = dict(p)
        env.update(zip(state_names, x, strict=True))
        env.update(zip(input_names, u, strict=True))
        return [e(env, ops) for e in compiled]

    return System(
        name=name,
        states=state_names,
        inputs=input_names,
        defaults=dict(params),
        rhs=rhs,
        time=time,
        description=f"user system {name!r} stated in YAML ({field})",
        origin="yaml",
    )
