"""The modules of src/granflow import each other without a cycle (read with ast, no import)."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "granflow"


def _graph() -> dict[str, set[str]]:
    """Module -> granflow modules it imports anywhere (top level or inside functions)."""
    modules = {p.stem for p in PACKAGE.glob("*.py")}
    graph: dict[str, set[str]] = {}
    for path in PACKAGE.glob("*.py"):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    parts = alias.name.split(".")
                    if parts[0] == "granflow" and len(parts) > 1:
                        deps.add(parts[1])
            elif isinstance(node, ast.ImportFrom):
                if node.level == 1 or (node.level == 0 and node.module
                                       and node.module.split(".")[0] == "granflow"):
                    base = (node.module or "").split(".")
                    if node.level == 0:
                        base = base[1:]
                    if base and base[0]:
                        deps.add(base[0])
                    else:  # from . import a, b
                        deps.update(a.name for a in node.names)
        graph[path.stem] = {d for d in deps if d in modules and d != path.stem}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return stack[stack.index(dep):] + [dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_graph_is_read():
    graph = _graph()
    # known edges, so that an empty graph (a broken walker) cannot pass
    assert "lammps" in graph["simulate"] and "lammps" in graph["integration"]
    assert "render" in graph["integration"] and "errors" in graph["lammps"]


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_lammps_is_ground_floor():
    assert _graph()["lammps"] <= {"errors", "atomic"}
    assert "simulate" not in _graph()["integration"]
