"""The package's shape, checked from its source: no import cycles (function-level imports
count), no module importing another's private name, and the folders stacked as layers.

The graph is read with :mod:`ast`, so an import hidden inside a function is an edge like
any other, and nothing is imported to find it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "satmpc_bench"

# Top to bottom: a folder may import the folders below it, never one above.
LAYERS = (
    "interface",
    "execution",
    "simulation",
    "feasibility",
    "solvers",
    "reporting",
    "config",
    "core",
    "storage",
    "native",
)

# Arrows that run back up, each with its reason. Keep this list short and explained.
UPWARD: dict[tuple[str, str], str] = {
    ("storage", "core"): "run directories raise the tool's error types (core.errors)",
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources(*folders: Path) -> dict[str, Path]:
    return {_module_name(p): p for f in folders for p in sorted(f.rglob("*.py"))}


MODULES = _sources(PACKAGE)


def _resolve(current: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = current.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(name: str, path: Path) -> list[tuple[str, str | None]]:
    """(imported module, imported name or None) for every import in the file."""
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(name, path.name == "__init__.py", node)
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub, None) if sub in MODULES else (target, a.name))
    return out


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, path in MODULES.items():
        for target, _ in _imports(name, path):
            if target in MODULES and target != name:
                graph[name].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[1] in LAYERS else None


def test_the_graph_is_read() -> None:
    # The checks below mean something only if the parser sees the known edges,
    # a function-level one among them (the notebook API imports plots lazily).
    graph = _graph()
    assert "satmpc_bench.solvers.nlp" in graph["satmpc_bench.solvers.buffered"]
    assert "satmpc_bench.reporting.plots" in graph["satmpc_bench.interface.api"]
    assert len(MODULES) > 40


def test_cycle_detection_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycles() -> None:
    assert _cycles(_graph()) == []


@pytest.mark.parametrize("folder", ["satmpc_bench", "tests", "benchmarks"])
def test_no_private_names_cross_modules(folder: str) -> None:
    sources = _sources(ROOT / folder)
    crossing = [
        f"{name} imports {target}.{imported}"
        for name, path in sources.items()
        for target, imported in _imports(name, path)
        if imported is not None
        and imported.startswith("_")
        and not imported.startswith("__")
        and target.split(".")[0] in ("satmpc_bench", "tests", "benchmarks")
    ]
    assert crossing == []


def test_tests_import_no_other_test_module() -> None:
    tests = _sources(ROOT / "tests")
    imported = [
        f"{name} imports {target}"
        for name, path in tests.items()
        for target, _ in _imports(name, path)
        if target.startswith("tests.") and target.split(".")[-1].startswith(("test_", "conftest"))
    ]
    assert imported == []


def test_every_module_lives_in_a_layer() -> None:
    loose = [
        m
        for m in MODULES
        if _layer(m) is None
        and m not in ("satmpc_bench", "satmpc_bench.__main__")
        and m.split(".")[1] not in LAYERS
    ]
    assert loose == []


def test_layers_point_down() -> None:
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = set()
    for name, targets in _graph().items():
        src = _layer(name)
        for target in targets:
            dst = _layer(target)
            if src and dst and rank[dst] < rank[src]:
                upward.add((src, dst))
    assert upward <= set(UPWARD), sorted(upward - set(UPWARD))
    assert len(UPWARD) <= 1
