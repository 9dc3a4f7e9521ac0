"""The layers and the import graph of the project's own modules.

Layers, bottom up: ``mbappe`` (the planning library) < ``sumo_scenarios`` < ``reports`` < ``runner``;
a module imports only from its own layer or below, ``mbappe`` imports no SUMO simulation code, and
no two modules import each other, directly or round a longer circle (imports inside functions
count: a lazy import still ties the two modules together).

``python tests/test_architecture.py`` prints the graph between packages (folders).
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["mbappe", "sumo_scenarios", "reports", "runner"]
SIMULATION_MODULES = {"libsumo", "traci"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}


def imported_names(path: Path, name: str) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from a import b`` gives ``a.b`` too)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def import_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (itself and its parent packages left out)."""
    modules = project_modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for imported in imported_names(path, name):
            if imported in modules and imported != name and not name.startswith(imported + "."):
                targets.add(imported)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def package_of(module: str, modules: dict[str, Path]) -> str:
    """The folder a module lives in (a package is its own folder)."""
    path = modules[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0] or module


def test_no_module_imports_round_a_circle():
    assert cycles(import_graph()) == []


def test_no_layer_imports_a_layer_above_it():
    upward = []
    for name, targets in import_graph().items():
        layer = LAYERS.index(name.split(".")[0])
        upward += [f"{name} -> {t}" for t in targets if LAYERS.index(t.split(".")[0]) > layer]
    assert upward == []


def test_the_planning_library_imports_no_sumo_simulation_code():
    modules = project_modules()
    offenders = [f"{name} -> {imported}" for name, path in modules.items() if name.split(".")[0] == "mbappe"
                 for imported in imported_names(path, name) if imported.split(".")[0] in SIMULATION_MODULES]
    assert offenders == []


def test_the_graph_sees_lazy_and_relative_imports(tmp_path):
    """The checks above can fail: an import inside a function and a relative one are edges."""
    module = tmp_path / "pkg" / "mod.py"
    module.parent.mkdir()
    module.write_text("from . import sibling\ndef f():\n    from runner.batch import run\n")
    assert {"pkg.sibling", "runner.batch.run"} <= imported_names(module, "pkg.mod")
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def main() -> None:
    modules = project_modules()
    edges: dict[str, set[str]] = defaultdict(set)
    for name, targets in import_graph().items():
        source = package_of(name, modules)
        edges[source].update(package_of(t, modules) for t in targets if package_of(t, modules) != source)
    for source in sorted(modules[m].parent.relative_to(ROOT).as_posix() for m in modules if
                         modules[m].name == "__init__.py"):
        package = source.replace("/", ".")
        print(f"{package:32s} -> {', '.join(sorted(edges.get(package, ()))) or '-'}")
    print(f"module cycles: {cycles(import_graph()) or 'none'}")


if __name__ == "__main__":
    main()
