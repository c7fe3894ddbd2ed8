"""Benchmark systems: the registered library, YAML systems, plugins, terminal ingredients.

Registered systems live in :mod:`.library`; a config can state its own system in YAML
(:mod:`.user`, through the expression language of :mod:`.expressions`); Python packages
register systems through the entry-point group ``satmpc_bench.systems`` (a
:class:`System`, or a function of no arguments returning one).
"""

from __future__ import annotations

from importlib import metadata

from .base import EquilibriumError, Model, System, equilibrium
from .library import SYSTEMS

ENTRY_POINTS = "satmpc_bench.systems"

__all__ = [
    "ENTRY_POINTS",
    "SYSTEMS",
    "EquilibriumError",
    "Model",
    "PluginError",
    "System",
    "available",
    "equilibrium",
    "get_system",
]


class PluginError(ValueError):
    """A plugin that fails to load or does not provide a System."""


def _plugins() -> dict[str, System]:
    out: dict[str, System] = {}
    for ep in metadata.entry_points(group=ENTRY_POINTS):
        try:
            obj = ep.load()
            system = obj() if callable(obj) and not isinstance(obj, System) else obj
        except Exception as err:  # a plugin's own bug: name it, do not start the run
            msg = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise PluginError(
                f"plugin {ep.name!r} ({ep.value}) failed to load: {type(err).__name__}: {msg}"
            ) from None
        if not isinstance(system, System):
            raise PluginError(
                f"plugin {ep.name!r} ({ep.value}) gives a {type(system).__name__}, not a System"
            )
        if system.name in SYSTEMS:
            raise PluginError(f"plugin {ep.name!r}: system {system.name!r} is built in")
        out[system.name] = System(**{**system.__dict__, "origin": f"plugin {ep.value}"})
    return out


def available() -> dict[str, System]:
    """Every system a config can name: the built-in ones and the installed plugins'."""
    return {**SYSTEMS, **_plugins()}


def get_system(name: str) -> System:
    """Look up a system by name; ``KeyError`` lists the known names."""
    systems = SYSTEMS if name in SYSTEMS else available()
    try:
        return systems[name]
    except KeyError:
        known = ", ".join(sorted(systems))
        raise KeyError(f"unknown system {name!r} (known: {known})") from None
