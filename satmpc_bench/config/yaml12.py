"""YAML as a person who writes a config reads it: the YAML 1.2 core schema's numbers and
booleans on top of PyYAML's safe loader (which implements YAML 1.1).

Under YAML 1.1, ``1e-6`` and ``7.2e10`` are strings (a float needs a dot and a signed
exponent there) and ``off``, ``no`` and ``y`` are booleans; under 1.2, the former are
numbers and the latter strings. The configs' ``sqp.compiled: off`` and ``tol: 1e-6`` mean
what they look like. Only ``yaml.SafeLoader`` is used: no tag constructs an object.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

_BOOL = "tag:yaml.org,2002:bool"
_FLOAT = "tag:yaml.org,2002:float"
_FLOAT_12 = re.compile(
    r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_BOOL_12 = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")


class Yaml12Loader(yaml.SafeLoader):
    """SafeLoader with the YAML 1.2 core schema's float and bool resolution."""


Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in (_BOOL, _FLOAT)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
# Added after the integer resolver: "12" stays an int, "12.0" and "1e3" are floats.
Yaml12Loader.add_implicit_resolver(_FLOAT, _FLOAT_12, list("-+0123456789."))
Yaml12Loader.add_implicit_resolver(_BOOL, _BOOL_12, list("tTfF"))


def _float(loader: yaml.SafeLoader, node: yaml.Node) -> float:
    text = str(loader.construct_scalar(node)).lower()  # type: ignore[arg-type]
    if text.endswith("nan"):
        return float("nan")
    return float(text.replace(".inf", "inf"))


Yaml12Loader.add_constructor(_FLOAT, _float)

YAML_ERRORS = (yaml.YAMLError,)


def load_yaml(text: str) -> Any:
    """The data of one YAML document, read with :class:`Yaml12Loader`."""
    return yaml.load(text, Loader=Yaml12Loader)
