"""Reading a config: the YAML file (with its bases), validated once into an
:class:`~satmpc_bench.config.models.Experiment`, every problem reported at once as one
line each (``file: field: reason``), CLI overrides applied."""

from __future__ import annotations

import difflib
import re
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError

from satmpc_bench.config.bases import with_bases
from satmpc_bench.config.models import Experiment
from satmpc_bench.config.yaml12 import YAML_ERRORS, load_yaml
from satmpc_bench.core.errors import ConfigError


def _unwrap(tp: Any) -> Any:
    """The type inside ``Annotated[...]`` and ``X | None``."""
    while True:
        args = get_args(tp)
        if get_origin(tp) is Annotated:
            tp = args[0]
        elif get_origin(tp) in (Union, UnionType) and len(args) == 2 and type(None) in args:
            tp = next(a for a in args if a is not type(None))
        else:
            return tp


def _keys_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> list[str] | None:
    """The keys the model at ``loc`` (a path below ``root``) accepts; None where no model
    stands there (a list item, a dict of parameters, a policy's own options)."""
    tp: Any = root
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            field = tp.model_fields.get(str(part))
            if field is None:
                return None
            tp = field.annotation
        elif get_origin(tp) is list and isinstance(part, int):
            tp = get_args(tp)[0]
        else:
            return None
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    return None


def _dotted(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _reason(error: Any) -> str:
    msg = str(error["msg"]).removeprefix("Value error, ")
    if error["type"] in ("float_type", "int_type", "list_type", "dict_type", "model_type"):
        given = error.get("input")
        if isinstance(given, str):
            # A quoted number is a string in YAML; the docs promise it is refused.
            msg += f" (got the string {given!r}: write numbers without quotes)"
    return msg


def format_errors(
    path: Path | str, err: ValidationError, root: type[BaseModel] | None = None
) -> list[str]:
    """Every problem of ``err``, one line each: ``path: field: reason``.

    An unknown key is named as unknown, with the valid key it most resembles at that
    place; the "missing" error that a misspelt required key causes is then left out (it
    is the same mistake, seen from the other side).
    """
    root = root or Experiment
    errors = err.errors()
    unknown: dict[tuple[int | str, ...], list[str]] = {}
    for e in errors:
        if e["type"] == "extra_forbidden":
            unknown.setdefault(tuple(e["loc"][:-1]), []).append(str(e["loc"][-1]))
    lines: list[str] = []
    for e in errors:
        loc = tuple(e["loc"])
        if e["type"] == "missing" and loc[:-1] in unknown:
            close = difflib.get_close_matches(str(loc[-1]), unknown[loc[:-1]], n=1, cutoff=0.6)
            if close:
                continue  # reported as the unknown key that misspells it
        if e["type"] == "extra_forbidden":
            keys = _keys_at(root, loc[:-1]) or []
            close = difflib.get_close_matches(str(loc[-1]), keys, n=1, cutoff=0.6)
            hint = (
                f"; did you mean {close[0]}?"
                if close
                else (f" (known keys: {', '.join(keys)})" if keys else "")
            )
            lines.append(f"{path}: {_dotted(loc)}: unknown key{hint}")
            continue
        where = _dotted(loc)
        for msg in _reason(e).split("\n"):
            field = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)([.\[][^:]*)?: ", msg)
            if where and field:  # a model's own check naming its field: one dotted path
                lines.append(f"{path}: {where}.{msg}")
            elif where:
                lines.append(f"{path}: {where}: {msg}")
            else:  # whole-experiment checks name their field in the message
                lines.append(f"{path}: {msg}")
    return list(dict.fromkeys(lines))


def parse_config(data: Any, source: Path) -> Experiment:
    """Validate already-parsed YAML data; ``source`` only names the file in errors."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: (top level): expected a mapping, got {type(data).__name__}")
    try:
        return Experiment.model_validate(data)
    except ValidationError as err:
        raise ConfigError(*format_errors(source, err)) from None


def load_config(path: Path) -> Experiment:
    """Read and validate a YAML experiment (``yaml.safe_load`` only: nothing is executed)."""
    data = read_yaml(path)
    if isinstance(data, dict) and "sweep" in data:
        raise ConfigError(f"{path}: sweep: a sweep config runs with satmpc-bench run, not here")
    return parse_config(data, path)


def read_yaml(path: Path) -> Any:
    """The parsed YAML of a config file merged over the bases it names (``base: paper``:
    config.bases), or a ConfigError naming the file and the place."""
    return with_bases(_read_one(path), path, _read_one)


def _read_one(path: Path) -> Any:
    """One file's parsed YAML, its ``base`` not followed."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read: {err}") from None
    try:
        data = load_yaml(text)
    except YAML_ERRORS as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path}: malformed YAML: {where}{problem}") from None
    return data


def apply_overrides(exp: Experiment, **overrides: Any) -> Experiment:
    """Return a copy with CLI overrides applied (``None`` means "not given")."""
    sampling: dict[str, Any] = {}
    """How initial states are drawn."""
    parallel: dict[str, Any] = {}
    """Where the work runs."""
    if overrides.get("samples") is not None:
        sampling["n_samples"] = overrides["samples"]
    if overrides.get("seed") is not None:
        sampling["seed"] = overrides["seed"]
    for key in ("jobs", "backend", "scheduler"):
        if overrides.get(key) is not None:
            parallel[key] = overrides[key]
    if parallel.get("backend") == "loky":
        parallel.setdefault("scheduler", None)  # a recorded scheduler means nothing to loky
    data = exp.model_dump()
    data["sampling"].update(sampling)
    data["parallel"].update(parallel)
    try:
        return Experiment.model_validate(data)
    except ValidationError as err:
        raise ConfigError(*format_errors("command line", err)) from None
