"""The import structure, read with ast (nothing is imported): src/granflow is layered, a
package importing only the packages below it; benchmarks/ and studies/ import the library,
never tests/, and none of them has an import cycle."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "granflow"

# The layers of src/granflow, bottom first: a module may import its own package and the
# packages of lower layers, nothing above. Packages of one layer do not import each other.
LAYERS = [
    {"errors"},       # the ground floor: exit codes and error types
    {"atomic", "rheology", "yamlsafe", "stats"},  # atomic writes, mu(I), bounded YAML, bootstrap
    {"config"},       # schema and defaults, the sweep, the case record, the chute base
    {"io"},           # dumps, parquet, snapshots, NetCDF, CF
    {"analysis"},     # stationarity, physics checks, structure, agitation
    {"lammps"},       # render, run lmp, judge the run (reads binary dumps, the steady test)
    {"cg"},           # kernels, sums, streamed passes, profiles.nc
    {"dataset"},      # dataset.nc, seed ensembles
    {"report"},       # figures and results/index.html (the closure's plots draw with it)
    {"solver"},       # the steady 1-D continuum solver
    {"closure"},      # FNO, baselines, NGF, fit, train, predict
    {"convergence"},  # what every DEM choice costs and changes
    {"cli"},          # the `granflow` command on top
]
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}
# the script packages beside src/: they may import the library, and their own package
SCRIPT_PACKAGES = ("benchmarks", "studies")


def _name(path: Path, base: Path = PACKAGE) -> str:
    """Dotted module name below `base`: "simulate", "convergence" (its __init__),
    "convergence.plan"."""
    parts = list(path.relative_to(base).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, package: str) -> list[str]:
    """Every dotted name `path` imports (top level or inside functions), relative imports
    resolved against `package` (the module's own package, dotted)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module or ""
            else:
                up = package.split(".") if package else []
                up = up[:len(up) - (node.level - 1)] if node.level > 1 else up
                base = ".".join(up + ([node.module] if node.module else []))
            out.append(base)
            out += [f"{base}.{alias.name}" for alias in node.names]  # maybe submodules
    return out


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
        for dotted in _imports(path, ".".join(["granflow", package]).rstrip(".")):
            if dotted == "granflow" or dotted.startswith("granflow."):
                deps.add(target(dotted[len("granflow."):]))
        graph[me] = {d for d in deps if d and d != me}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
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


def _upward(graph: dict[str, set[str]], layer: dict[str, int]) -> list[str]:
    """The edges that break the layers: into a package of the same or a higher layer."""
    bad = []
    for me, deps in sorted(graph.items()):
        mine = me.split(".")[0]
        for dep in sorted(deps):
            theirs = dep.split(".")[0]
            if theirs != mine and layer[theirs] >= layer[mine]:
                bad.append(f"{me} -> {dep}")
    return bad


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


def test_every_package_has_a_layer():
    top = {_name(p).split(".")[0] for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts} - {""}
    assert top - set(LAYER) == set(), "packages without a layer in LAYERS"
    assert {"config", "io", "cg", "closure", "cli"} <= top


def test_layer_check_finds_an_upward_import():
    layer = {"errors": 0, "config": 1, "cli": 2}
    assert _upward({"config.sweep": {"errors"}, "cli.cases": {"config.sweep"}}, layer) == []
    assert _upward({"config.sweep": {"cli"}}, layer) == ["config.sweep -> cli"]
    assert _upward({"errors": {"atomic"}}, {"errors": 0, "atomic": 0}) == ["errors -> atomic"]


def test_packages_import_only_lower_layers():
    bad = _upward(_graph(), LAYER)
    assert not bad, "imports against the layers (see LAYERS): " + "; ".join(bad)


def _script_modules() -> dict[str, Path]:
    """benchmarks.X and studies.X -> their files."""
    return {_name(p, ROOT): p for pkg in SCRIPT_PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))
            if "__pycache__" not in p.parts}


def test_benchmarks_and_studies_are_packages():
    for pkg in SCRIPT_PACKAGES:
        assert (ROOT / pkg / "__init__.py").exists(), f"{pkg}/ is run with `python -m {pkg}.X`"
    names = set(_script_modules())
    assert {"benchmarks.bench_parse", "studies.study_report"} <= names


def test_benchmarks_and_studies_import_the_library_not_tests():
    tests = {_name(p, ROOT / "tests") for p in (ROOT / "tests").glob("*.py")}
    for name, path in _script_modules().items():
        package = name.rpartition(".")[0] if path.name != "__init__.py" else name
        for dotted in _imports(path, package):
            first = dotted.split(".")[0]
            assert first not in {"tests", "conftest"} | tests, f"{path.relative_to(ROOT)} imports {dotted} (tests/)"
            if first in SCRIPT_PACKAGES:
                assert first == name.split(".")[0], f"{path.relative_to(ROOT)} imports {dotted}"


def test_no_sys_path_changes():
    # `python -m benchmarks.X` from the repository root finds both the library (installed)
    # and its own package: nothing needs sys.path
    for path in _script_modules().values():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
                raise AssertionError(f"{path.relative_to(ROOT)}:{node.lineno} uses sys.path")


def test_no_cycle_in_benchmarks_and_studies():
    modules = _script_modules()
    graph = {}
    for name, path in modules.items():
        package = name.rpartition(".")[0] if path.name != "__init__.py" else name
        graph[name] = {d for d in _imports(path, package) if d in modules and d != name}
    assert any(graph.values()), "no import between the scripts found: is the walker broken?"
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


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
    # a rule's script hands its params to a library call; no settings file (JSON, YAML,
    # pickle, temp file) is written between the rule and the library
    scripts = sorted((ROOT / "workflow" / "scripts").glob("*.py"))
    assert len(scripts) >= 10
    for path in scripts:
        bad = _script_imports(path) & {"json", "yaml", "pickle", "tempfile"}
        assert not bad, f"{path.name} imports {sorted(bad)}: pass the params to the library call"
        assert "granflow" in _script_imports(path), path.name
