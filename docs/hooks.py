"""mkdocs hooks: the configuration reference generated from the pydantic models (so it
cannot drift from the code), and the committed figures under ``results/`` served with
the site (the docs show the reference runs' own pictures, not copies)."""

from __future__ import annotations

import importlib.util
import sys
import types
import typing
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from satmpc_bench.config.models import Experiment

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- config-reference -->"


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args if a is not type(None)) + (
            " or null" if type(None) in args else ""
        )
    if origin in (list, dict):
        return f"{origin.__name__}[{', '.join(_type_name(a) for a in args)}]"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return f"[{tp.__name__}](#{tp.__name__.lower()})"
    return getattr(tp, "__name__", str(tp))


def _constraints(field: FieldInfo) -> str:
    out = []
    for meta in field.metadata:
        for key, sign in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            value = getattr(meta, key, None)
            if value is not None:
                out.append(f"{sign} {value}")
    return ", ".join(out)


def _default(field: FieldInfo) -> str:
    extra = field.json_schema_extra
    if isinstance(extra, dict) and isinstance(extra.get("default_text"), str):
        return str(extra["default_text"])  # a default that depends on the rest of the config
    if field.default_factory is not None:
        value = field.default_factory()  # type: ignore[call-arg]
        return "(its defaults)" if isinstance(value, BaseModel) else f"`{value!r}`"
    if field.default is PydanticUndefined:
        return "**required**"
    return f"`{field.default!r}`"


def _models(model: type[BaseModel], seen: list[type[BaseModel]]) -> list[type[BaseModel]]:
    if model in seen:
        return seen
    seen.append(model)
    for field in model.model_fields.values():
        stack = [field.annotation]
        while stack:
            tp = stack.pop()
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                _models(tp, seen)
            stack.extend(typing.get_args(tp))
    return seen


def config_reference() -> str:
    """Every block of an experiment config: its keys, types, defaults, bounds and what each
    means (the field's docstring: ``use_attribute_docstrings``)."""
    parts = []
    for model in _models(Experiment, []):
        doc = " ".join((model.__doc__ or "").split())
        rows = [
            f"| `{name}` | {_type_name(f.annotation)} | {_default(f)} | {_constraints(f)} "
            f"| {' '.join((f.description or '').split())} |"
            for name, f in model.model_fields.items()
        ]
        parts.append(
            f"### {model.__name__}\n\n{doc}\n\n| key | type | default | bounds | meaning |\n"
            "|---|---|---|---|---|\n" + "\n".join(rows) + "\n"
        )
    return "\n".join(parts)


def _facts() -> Any:
    """docs/facts.py (loaded by path: mkdocs imports this file outside any package)."""
    spec = importlib.util.spec_from_file_location("satmpc_docs_facts", ROOT / "docs" / "facts.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


FACTS = _facts()


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """The config reference, and every ``{{ fact:... }}`` rendered from the committed
    results (an unknown one fails the build)."""
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, config_reference())
    return str(FACTS.render_page(markdown))


def on_files(files: Files, config: Any, **kwargs: Any) -> Files:
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    files.append(File.generated(config, "changelog.md", content=changelog))
    for png in sorted((ROOT / "results").glob("**/figures/*.png")):
        rel = png.relative_to(ROOT).as_posix()
        files.append(File.generated(config, rel, abs_src_path=str(png)))
    return files
