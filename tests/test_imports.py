"""The package's modules import one another one way: no import cycle, lazy imports included."""

from __future__ import annotations

import ast
from pathlib import Path

import wbloc

PACKAGE = Path(wbloc.__file__).parent


def _module_names() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name)."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ("wbloc", *path.relative_to(PACKAGE).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(tree: ast.AST, modules: set[str]) -> set[str]:
    """The package's modules an AST imports, anywhere in it (at the top, in a function, under TYPE_CHECKING):
    ``from a.b import c`` is a.b.c if that is a module, else a.b."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module in modules:
            for alias in node.names:
                found.add(f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules else node.module)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = _module_names()
    return {name: _imports(ast.parse(path.read_text()), set(modules)) - {name} for name, path in modules.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of the graph as the modules along it, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    return next((c for n in sorted(graph) if n not in state and (c := visit(n))), None)


def test_the_package_has_no_import_cycle() -> None:
    graph = import_graph()
    assert len(graph) > 50 and "wbloc.hedac.policy" in graph["wbloc.hedac.explorer"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_finds_a_cycle() -> None:
    graph = import_graph()
    graph["wbloc.hedac.policy"] = graph["wbloc.hedac.policy"] | {"wbloc.hedac.explorer"}
    cycle = _cycle(graph)
    assert cycle[0] == cycle[-1] and sorted(cycle[1:]) == ["wbloc.hedac.explorer", "wbloc.hedac.policy"]


#: The base modules: every layer uses them, and they import no other module of wbloc but each other.
BASE = {"wbloc.config", "wbloc.errors", "wbloc.files", "wbloc.portable", "wbloc.cache", "wbloc.meshes", "wbloc.shapes",
        "wbloc.models"}


def test_the_base_modules_import_nothing_above_them() -> None:
    graph = import_graph()
    assert BASE <= set(graph)
    above = {name: sorted(graph[name] - BASE) for name in BASE if graph[name] - BASE}
    assert not above, above
