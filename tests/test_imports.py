"""The modules of src/granflow import each other without a cycle (read with ast, no import)."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "granflow"


def _name(path: Path) -> str:
    """Dotted module name below granflow: "simulate", "convergence" (its __init__),
    "convergence.plan"."""
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _graph() -> dict[str, set[str]]:
    """Module -> granflow modules it imports anywhere (top level or inside functions).

    An import of granflow.a.b counts as an edge to a.b when that is a module, else to a;
    a package's own __init__ importing its submodules is the usual edge, and a submodule
    importing a sibling is an edge to that sibling (not to the package)."""
    paths = [p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts]
    modules = {_name(p) for p in paths} - {""}

    def target(dotted: str) -> str | None:
        parts = [x for x in dotted.split(".") if x]
        while parts:
            name = ".".join(parts)
            if name in modules:
                return name
            parts.pop()
        return None

    graph: dict[str, set[str]] = {}
    for path in paths:
        me = _name(path)
        if not me:
            continue  # granflow/__init__.py
        package = me if path.name == "__init__.py" else me.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("granflow."):
                        deps.add(target(alias.name[len("granflow."):]))
            elif isinstance(node, ast.ImportFrom):
                if node.level == 0:
                    if not (node.module or "").split(".")[0] == "granflow":
                        continue
                    base = node.module[len("granflow"):].lstrip(".")
                else:
                    up = package.split(".") if package else []
                    up = up[:len(up) - (node.level - 1)] if node.level > 1 else up
                    base = ".".join(up + ([node.module] if node.module else []))
                for alias in node.names:  # from X import name: a submodule, or a name of X
                    full = f"{base}.{alias.name}" if base else alias.name
                    deps.add(full if full in modules else target(base))
        graph[me] = {d for d in deps if d and d != me}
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
    assert "lammps.runner" in graph["lammps.simulate"] and "lammps.runner" in graph["lammps.collision"]
    assert "lammps.render" in graph["lammps.collision"] and "errors" in graph["lammps.runner"]
    assert "convergence.settings" in graph["convergence.plan"]  # a subpackage's siblings


def test_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_lammps_is_ground_floor():
    assert _graph()["lammps.runner"] <= {"errors", "atomic"}
    assert "lammps.simulate" not in _graph()["lammps.collision"]


def _script_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_workflow_scripts_pass_params_straight():
    # issue 10.3: a rule's script hands its params to a library call; no settings file
    # (JSON, YAML, pickle, temp file) is written between the rule and the library
    scripts = sorted((Path(__file__).resolve().parents[1] / "workflow" / "scripts").glob("*.py"))
    assert len(scripts) >= 10
    for path in scripts:
        bad = _script_imports(path) & {"json", "yaml", "pickle", "tempfile"}
        assert not bad, f"{path.name} imports {sorted(bad)}: pass the params to the library call"
        assert "granflow" in _script_imports(path), path.name
