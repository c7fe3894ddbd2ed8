"""The example configs shipped inside the package: a user who installed the wheel runs
``satmpc-bench run paper`` or writes one out to edit with ``satmpc-bench init paper``.

A name is a config's path below the package's ``configs/`` folder without ``.yaml``
(``paper``, ``systems/cstr``, ``sweeps/horizon``). A path that exists always wins over a
name, so a user's own ``paper.yaml`` is never shadowed.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from satmpc_bench.core.errors import ConfigError, UserError

SUFFIX = ".yaml"


def _root() -> Traversable:
    return resources.files("satmpc_bench") / "configs"


def _walk(folder: Traversable, prefix: str) -> list[str]:
    out: list[str] = []
    for entry in folder.iterdir():
        if entry.is_dir():
            out += _walk(entry, f"{prefix}{entry.name}/")
        elif entry.name.endswith(SUFFIX):
            out.append(prefix + entry.name[: -len(SUFFIX)])
    return out


def names() -> list[str]:
    """Every packaged config's name, top-level ones first."""
    return sorted(_walk(_root(), ""), key=lambda n: (n.count("/"), n))


def _entry(name: str) -> Traversable | None:
    name = name.removesuffix(SUFFIX)
    if name not in names():
        return None
    *folders, last = name.split("/")
    entry = _root()
    for part in folders:
        entry = entry / part
    return entry / (last + SUFFIX)


def resolve(config: Path) -> Path:
    """``config`` itself where it exists, else the packaged config of that name."""
    if config.exists():
        return config
    entry = _entry(str(config))
    if entry is None and (config.suffix in (".yaml", ".yml") or config.is_absolute()):
        return config  # a path, not a name: the reader says it is not found
    if entry is None:
        listed = ", ".join(names()[:6])
        raise ConfigError(
            f"{config}: no such file, and no packaged config of that name "
            f"(packaged: {listed}, ...; see satmpc-bench validate --list)"
        )
    return Path(str(entry))


def write_out(name: str, dest: Path | None, force: bool = False) -> Path:
    """Copy the packaged config ``name`` to ``dest`` (default ``./<last part>.yaml``)."""
    entry = _entry(name)
    if entry is None:
        raise UserError(
            f"{name}: no packaged config of that name (see satmpc-bench validate --list)"
        )
    file_name = name.removesuffix(SUFFIX).split("/")[-1] + SUFFIX
    target = dest if dest is not None else Path(file_name)
    if target.is_dir():
        target = target / file_name
    if target.exists() and not force:
        raise UserError(f"{target}: exists (pass --force to replace it)")
    try:
        target.write_text(entry.read_text(encoding="utf-8"), encoding="utf-8")
    except OSError as err:
        raise UserError(f"{target}: cannot write: {err.strerror or err}") from None
    return target
