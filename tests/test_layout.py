"""The package's layout is its architecture (docs/architecture.md): no import cycles among
``cei_sumo``'s modules, and no module imports from a layer above its own.

The import graph is read from the source with :mod:`ast`, not by importing: every ``import`` and
``from … import`` anywhere in a module (also inside functions, where imports hide from a
reader), relative ones resolved against the module's package. ``from pkg import name`` is an
edge to ``pkg.name`` when that is a module, else to ``pkg``. Importing a submodule also runs its
package's ``__init__``; that implicit edge is not counted (otherwise every package whose
``__init__`` re-exports a submodule would be a "cycle").
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = "cei_sumo"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

LAYERS = ("model", "sumo", "control", "runs", "analysis", "cli")
"""Bottom to top: a module may import from its own layer and the layers below, never above."""
UNLAYERED = ("params", "resources", "helptext")
"""Top-level modules every layer may use (typed parameters, packaged data by name, --help formatting)."""
SHIMS = ("cei_sumo.plugin", "cei_sumo.controller", "cei_sumo.bench")
"""Kept-name re-exports of modules now in their layer: exempt from the layer rule."""


def _module_names() -> dict[str, Path]:
    names = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join((PACKAGE, *parts))] = path
    return names


MODULES = _module_names()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(module: str, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import …`` written in ``module``."""
    if level == 0:
        return target or ""
    base = module.split(".")
    if not _is_package(module):
        base = base[:-1]  # a plain module's relative imports start at its package
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _internal(name: str) -> str | None:
    """``name`` or its longest prefix that is one of the package's modules."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str) -> dict[str, int]:
    """Every cei_sumo module that ``module`` imports, with the line of the first import."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    found: dict[str, int] = {}
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node.level, node.module)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                targets.append(full if full in MODULES else base)
        for target in targets:
            internal = _internal(target)
            if internal is not None and internal != module:
                found.setdefault(internal, node.lineno)
    return found


GRAPH = {module: imports_of(module) for module in MODULES}


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as a sorted
    list: every set of modules that import each other in a circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _describe(component: list[str]) -> str:
    inside = set(component)
    edges = [f"{a} -> {b} (line {line})" for a in component for b, line in sorted(GRAPH[a].items()) if b in inside]
    return "; ".join(edges)


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) == 1:
        return None  # cei_sumo/__init__.py
    top = parts[1]
    return top if top in LAYERS else None


def test_the_graph_sees_relative_and_function_level_imports():
    """The walker itself: a relative import at the top (``from .common import …``) and one inside
    a function (``cei_sumo.cli._run``'s ``from .runs.simulation import …``) are both edges."""
    assert "cei_sumo.analysis.report.common" in GRAPH["cei_sumo.analysis.report.build"]
    assert "cei_sumo.runs.simulation" in GRAPH["cei_sumo.cli"]
    assert "cei_sumo.model.planner" in GRAPH["cei_sumo.model.driver"] or any(
        m.startswith("cei_sumo.model.") for m in GRAPH["cei_sumo.model.driver"])
    # a cycle is found when there is one
    assert _cycles({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}, "d": {"a": 1}}) == [["a", "b", "c"]]


def test_no_import_cycles():
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles among cei_sumo's modules:\n" + "\n".join(
        f"- {', '.join(c)}: {_describe(c)}" for c in cycles)


def test_no_module_imports_from_a_layer_above_its_own():
    violations = []
    for module, imported in sorted(GRAPH.items()):
        layer = _layer(module)
        if layer is None or module in SHIMS:
            continue
        for target, line in sorted(imported.items()):
            other = _layer(target)
            if other is not None and LAYERS.index(other) > LAYERS.index(layer):
                violations.append(f"{module} (line {line}) imports {target}: {layer}/ may not import from {other}")
    assert not violations, "layer rule (model < sumo < control < runs < analysis < cli):\n" + "\n".join(violations)


def test_top_level_helpers_import_no_layer():
    """``params`` and ``resources`` sit beside every layer: they import none of them."""
    violations = [f"{module} imports {target}" for module in MODULES if module.split(".")[-1] in UNLAYERED
                  and len(module.split(".")) == 2 for target in GRAPH[module] if _layer(target) is not None]
    assert not violations, violations
