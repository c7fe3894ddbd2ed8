"""A config that names a base and states only what it changes (``base: paper``).

``base`` is a packaged config's name (``paper``, ``systems/cstr``) or a path, relative to
the folder of the config that names it. The base's own ``base`` is followed in turn. The
config is merged over its base key by key: a mapping merges into the base's mapping of
the same key, anything else (a number, a string, a list) replaces the base's value, and
``null`` removes the key from the base (``disturbance: null``: the base's disturbance
block is gone, the default applies). Only then is the result validated, once, as one
config: every error names the file the user gave.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from satmpc_bench.config import packaged
from satmpc_bench.core.errors import ConfigError

BASE_KEY = "base"
MAX_DEPTH = 8  # bases of bases: a chain longer than this is a mistake, not a design


def merge(base: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """``child`` over ``base`` (see the module's docstring); neither is modified."""
    out = dict(base)
    for key, value in child.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def base_path(name: object, config: Path) -> Path:
    """The file ``base: name`` in ``config`` names: a path relative to the config's folder
    where that file exists, else a packaged config of that name."""
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(
            f"{config}: {BASE_KEY}: must be a packaged config's name (e.g. paper) or a path"
        )
    local = config.parent / name
    if local.is_file():
        return local
    packaged_name = name.removesuffix(packaged.SUFFIX)
    if packaged_name in packaged.names():  # a name, never a path from the working folder
        return packaged.resolve(Path(packaged_name))
    listed = ", ".join(packaged.names()[:6])
    raise ConfigError(
        f"{config}: {BASE_KEY}: no file {local} and no packaged config named {name!r} "
        f"(packaged: {listed}, ...; satmpc-bench validate --list)"
    )


def with_bases(data: Any, config: Path, read: Callable[[Path], Any]) -> Any:
    """``data`` (the parsed YAML of ``config``) merged over its chain of bases; ``read``
    parses one file without following its base. Data without ``base`` is returned as is."""
    chain = [config.resolve()]
    while isinstance(data, dict) and BASE_KEY in data:
        path = base_path(data[BASE_KEY], config)
        if path.resolve() in chain:
            names = " -> ".join(p.name for p in [*chain, path.resolve()])
            raise ConfigError(f"{config}: {BASE_KEY}: the bases form a cycle ({names})")
        if len(chain) > MAX_DEPTH:
            raise ConfigError(f"{config}: {BASE_KEY}: more than {MAX_DEPTH} bases in a chain")
        chain.append(path.resolve())
        parent = read(path)
        if not isinstance(parent, dict):
            raise ConfigError(f"{path}: a base must be a mapping of settings")
        child = {k: v for k, v in data.items() if k != BASE_KEY}
        # The parent's own base is followed next, relative to the parent's folder.
        data = merge({k: v for k, v in parent.items() if k != BASE_KEY}, child)
        if BASE_KEY in parent:
            data[BASE_KEY] = parent[BASE_KEY]
        config = path
    return data
