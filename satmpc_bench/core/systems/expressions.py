"""A small arithmetic language for user systems in YAML, parsed through an AST whitelist.

An equation is numbers, declared names (states, inputs, parameters), the constants
``pi`` and ``e``, ``+ - * / **``,
unary minus, parentheses and calls of whitelisted functions. The text is parsed by
:func:`ast.parse` and every node is checked against the whitelist; the checked tree is
turned into a tree of closures over an operator table, so the same equation builds a
CasADi expression (for the NLP) and evaluates on floats (for the simulation). Python
never evaluates the text itself: there is no ``eval``, no attribute access, no call
outside the whitelist, no comprehension, lambda or string.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca

Env = Mapping[str, Any]
Node = Callable[[Env, "Ops"], Any]


@dataclass(frozen=True)
class Ops:
    """The functions an equation may call, for one kind of value (float or CasADi)."""

    name: str
    functions: Mapping[str, Callable[..., Any]]


def _fmin(a: Any, b: Any) -> Any:
    return min(a, b)


def _fmax(a: Any, b: Any) -> Any:
    return max(a, b)


FLOAT_OPS = Ops(
    "float",
    {
        "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin,
        "acos": math.acos, "atan": math.atan, "atan2": math.atan2, "sinh": math.sinh,
        "cosh": math.cosh, "tanh": math.tanh, "exp": math.exp, "log": math.log,
        "sqrt": math.sqrt, "abs": abs, "min": _fmin, "max": _fmax,
    },
)  # fmt: skip
CASADI_OPS = Ops(
    "casadi",
    {
        "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos,
        "atan": ca.atan, "atan2": ca.atan2, "sinh": ca.sinh, "cosh": ca.cosh,
        "tanh": ca.tanh, "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "abs": ca.fabs,
        "min": ca.fmin, "max": ca.fmax,
    },
)  # fmt: skip
# Names every equation knows; a declared state, input or parameter of the same name wins.
CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}
ARITY = {name: (2 if name in ("atan2", "min", "max") else 1) for name in FLOAT_OPS.functions}
FUNCTIONS = tuple(sorted(ARITY))
# A constant exponent larger than this is refused: 10**10**10 must not hang the parser.
MAX_EXPONENT = 1000.0
MAX_LENGTH = 10_000


class ExpressionError(ValueError):
    """An equation outside the language; the message says what and where (column)."""


def _where(node: ast.AST) -> str:
    col = getattr(node, "col_offset", None)
    return f" (column {col + 1})" if col is not None else ""


_BINARY: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}


def _constant(node: ast.AST) -> float | None:
    """The value of a subtree of numbers and operators only (else None), in floats.

    Folding constants at parse time is what catches ``10**10**10``: the exponent of the
    outer power is itself a constant, too large to be allowed.
    """
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
        if isinstance(node.value, bool):
            return None
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        inner = _constant(node.operand)
        if inner is not None:
            return -inner if isinstance(node.op, ast.USub) else inner
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        a, b = _constant(node.left), _constant(node.right)
        if a is None or b is None:
            return None
        if isinstance(node.op, ast.Pow) and abs(b) > MAX_EXPONENT:
            raise ExpressionError(
                f"exponent {b:g} is too large (at most {MAX_EXPONENT:g}){_where(node)}"
            )
        try:
            value = _BINARY[type(node.op)](a, b)
        except (OverflowError, ZeroDivisionError) as err:
            raise ExpressionError(f"constant arithmetic fails: {err}{_where(node)}") from None
        if not isinstance(value, float) or not math.isfinite(value):
            raise ExpressionError(f"constant arithmetic overflows or is complex{_where(node)}")
        return value
    return None


def _compile(node: ast.AST, names: frozenset[str]) -> Node:
    if isinstance(node, ast.Expression):
        return _compile(node.body, names)
    if isinstance(node, ast.Constant):
        raw = node.value
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            kind = "string" if isinstance(raw, str) else type(raw).__name__
            raise ExpressionError(f"a {kind} literal is not allowed{_where(node)}")
        value = float(raw)
        if not math.isfinite(value):
            raise ExpressionError(f"number {node.value!r} is not finite{_where(node)}")
        return lambda env, ops: value
    if isinstance(node, ast.Name):
        name = node.id
        if name not in names and name in CONSTANTS:
            constant = CONSTANTS[name]
            return lambda env, ops: constant
        if name not in names:
            known = ", ".join(sorted(names)) or "none"
            raise ExpressionError(
                f"unknown name {name!r}{_where(node)}: declare it under states, inputs or "
                f"params (declared: {known}; constants: {', '.join(CONSTANTS)})"
            )
        return lambda env, ops: env[name]
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        inner = _compile(node.operand, names)
        if isinstance(node.op, ast.UAdd):
            return inner
        return lambda env, ops: -inner(env, ops)
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        if isinstance(node.op, ast.Pow):
            exponent = _constant(node.right)
            if exponent is not None and abs(exponent) > MAX_EXPONENT:
                raise ExpressionError(
                    f"exponent {exponent:g} is too large (at most {MAX_EXPONENT:g}){_where(node)}"
                )
        _constant(node)  # a constant subtree must evaluate to a finite number
        op = _BINARY[type(node.op)]
        left, right = _compile(node.left, names), _compile(node.right, names)
        return lambda env, ops: op(left(env, ops), right(env, ops))
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name):
            raise ExpressionError(f"only plain function calls are allowed{_where(node)}")
        fname = node.func.id
        if fname not in ARITY:
            raise ExpressionError(
                f"function {fname!r} is not allowed (allowed: {', '.join(FUNCTIONS)}){_where(node)}"
            )
        if node.keywords or len(node.args) != ARITY[fname]:
            raise ExpressionError(
                f"{fname} takes {ARITY[fname]} positional argument(s){_where(node)}"
            )
        args = [_compile(a, names) for a in node.args]
        return lambda env, ops: ops.functions[fname](*(a(env, ops) for a in args))
    if isinstance(node, ast.BinOp):
        symbol = {ast.Mod: "%", ast.FloorDiv: "//", ast.MatMult: "@"}.get(type(node.op))
        raise ExpressionError(
            f"the operator {symbol or type(node.op).__name__} is not allowed (allowed: "
            f"+ - * / **){_where(node)}"
        )
    what = {
        ast.Attribute: "attribute access",
        ast.Lambda: "a lambda",
        ast.Subscript: "indexing",
        ast.Compare: "a comparison",
        ast.BoolOp: "a boolean operator",
        ast.IfExp: "a conditional expression",
        ast.ListComp: "a comprehension",
        ast.GeneratorExp: "a comprehension",
        ast.SetComp: "a comprehension",
        ast.DictComp: "a comprehension",
        ast.JoinedStr: "a string",
    }.get(type(node), type(node).__name__)
    raise ExpressionError(f"{what} is not allowed{_where(node)}")


@dataclass(frozen=True)
class Expression:
    """One checked equation, evaluable on floats or CasADi symbols."""

    text: str
    node: Node

    def __call__(self, env: Env, ops: Ops) -> Any:
        return self.node(env, ops)


def parse(text: str, names: Sequence[str]) -> Expression:
    """Check ``text`` against the language with the declared ``names``; raise if outside."""
    if not isinstance(text, str):
        raise ExpressionError(f"expected an expression as a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    if "^" in text:  # MATLAB's power; Python reads it as a bitwise xor of lower precedence
        column = text.strip().find("^") + 1
        raise ExpressionError(f"^ is not a power here: use ** for powers (x**2) (column {column})")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        column = err.offset or len(text.strip()) + 1  # None at the end of the text
        raise ExpressionError(f"syntax error: {err.msg} (column {column})") from None
    except (ValueError, RecursionError, MemoryError) as err:
        raise ExpressionError(f"cannot parse: {type(err).__name__}") from None
    try:
        return Expression(text, _compile(tree, frozenset(names)))
    except RecursionError:
        raise ExpressionError("expression nested too deeply") from None
