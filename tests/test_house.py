"""The package's house: its import graph has no circle, and each layer imports only the layers below it.
(What identifies a model is an explicit version, lego/compute/versions.py, guarded by tests/test_golden.py.)"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import lego

PACKAGE = Path(lego.__file__).resolve().parent
# From the ground up; a module may import its own layer and the layers below it.
LAYERS = ("base", "compute", "model", "data", "engine", "jobs", "experiments", "viz", "commands")
FLOOR = {"base": 0, "compute": 1, "model": 1, "data": 1, "engine": 2, "jobs": 3, "experiments": 4, "viz": 4,
         "commands": 5}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """lego module -> the lego modules it imports anywhere (top level or inside a function)."""
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
            else:
                continue
            for t in targets:
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t.startswith("lego.") and t != name:
                    deps.add(t)
        graph[name] = deps
    return graph


def floor(module: str) -> int | None:
    parts = module.split(".")
    return FLOOR.get(parts[1]) if len(parts) > 2 else None


def test_no_import_circle():
    graph = import_graph()
    # package __init__ files that only re-export lazily are nodes like any other
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                cycle = stack[stack.index(dep):] + [dep]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_each_layer_imports_only_layers_below_it():
    graph = import_graph()
    upward = [f"{m} imports {d}" for m, deps in graph.items() for d in deps
              if floor(m) is not None and floor(d) is not None and floor(d) > floor(m)]
    assert not upward, "imports from a higher layer: " + "; ".join(sorted(upward))
    loose = sorted(m for m in graph if m.count(".") == 1 and m not in ("lego.__main__",) and m.split(".")[1] not in FLOOR)
    assert not loose, f"modules outside the layer folders {LAYERS}: {loose}"
