"""What the README and the docs cite exists, and config/README.md's keys are the schema's.

Checked files: README.md, NOTES.md, CHANGELOG.md, config/README.md and docs/**/*.md.
Cited paths are
- markdown link and image targets, `[text](target)`, resolved against the citing file's
  folder (web addresses, mail addresses and bare `#anchors` are not paths; a `#fragment`
  after a path is dropped);
- anchors: `page.md#heading` and `#heading` must name a heading of the page (GitHub's slugs);
- repository paths written out in the text or in code, `docs/outputs.md`,
  `config/smoke.yaml`, `src/granflow/cg/`: a word that starts with one of the top-level
  folders of the repository (REPO_DIRS) or is one of its top-level files (REPO_FILES),
  resolved against the repository root. A word holding a placeholder or a pattern (`<`,
  `{`, `*`, `$`, `~`, ...) names no single path and is skipped.
Modules are cited too: a dotted name `granflow.a.b...` must start with a module or package
of src/granflow (the longest such prefix is taken; what follows a module is an attribute,
not checked; what follows a package must be a name its __init__ defines or imports),
and `python -m studies.x` / `python -m benchmarks.x` must name a file of the package.
A repository that points outside itself (`../shared`, DESIGN.md, reference notes) fails too.
The code, rules, configs and templates are held to the same two rules: every `docs/...`
path they cite exists, and none cites a file outside the repository.
config/README.md's key tables are kept exact against workflow/schemas/config.schema.yaml:
every key of the schema has a row, no row names a key the schema lacks, and each row's
default is the schema's.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
REPO_DIRS = ("docs", "config", "src", "tests", "workflow", "benchmarks", "studies",
             "templates", "profiles")
REPO_FILES = ("README.md", "NOTES.md", "CHANGELOG.md", "CITATION.cff", "Makefile",
              "Snakefile", "pyproject.toml", "requirements.txt", "requirements.lock")
OUTSIDE = re.compile(r"\.\./shared|\bDESIGN\.md\b|\breference/[\w-]+\.md\b")

_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_WORD = re.compile(r"[A-Za-z0-9_./<>{}*$~+=@%-]+")
_PLACEHOLDER = re.compile(r"[<>{}*$~+=@%]")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)
_DOTTED = re.compile(r"(?<![\w./-])granflow(?:\.[A-Za-z_]\w*)+")
_RUN_MODULE = re.compile(r"-m\s+((?:studies|benchmarks)(?:\.\w+)+)")


def documents(root: Path = ROOT) -> list[Path]:
    """The markdown files whose citations are checked."""
    docs = [root / n for n in ("README.md", "NOTES.md", "CHANGELOG.md", "config/README.md")]
    return [p for p in docs if p.is_file()] + sorted((root / "docs").rglob("*.md"))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The anchors of a markdown file's headings (outside code blocks)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.DOTALL | re.MULTILINE)
    return {slug(m) for m in re.findall(r"^#+\s+(.*?)\s*#*$", text, flags=re.MULTILINE)}


def broken_anchors(doc: Path, text: str) -> list[str]:
    """`[x](page.md#anchor)` and `[x](#anchor)` whose page has no such heading."""
    bad = []
    for target in _LINK.findall(text):
        if _SCHEME.match(target) or "#" not in target:
            continue
        page, frag = target.split("#", 1)
        if not page:
            heads = anchors(text)
        elif page.endswith(".md") and (doc.parent / page).is_file():
            heads = anchors((doc.parent / page).read_text())
        else:
            continue  # a missing page is the path check's; other files have no headings
        if frag not in heads:
            bad.append(target)
    return sorted(set(bad))


def links(text: str) -> list[str]:
    """Markdown link and image targets that are relative paths (no fragment)."""
    out = []
    for target in _LINK.findall(text):
        if _SCHEME.match(target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if path:
            out.append(path)
    return out


def repo_paths(text: str) -> list[str]:
    """Repository paths written out (in prose, backticks or code blocks), root-relative."""
    text = _LINK.sub(" ", text)  # link targets are resolved against their file instead
    text = re.sub(r"<!--.*?-->", " ", text, flags=re.DOTALL)  # comments (a study's splice markers)
    out = []
    for word in _WORD.findall(text):
        word = word.rstrip(".,:;")
        if _PLACEHOLDER.search(word) or "//" in word:
            continue
        head = word.split("/", 1)[0]
        if (head in REPO_DIRS and "/" in word) or word in REPO_FILES:
            out.append(word)
    return out


def modules(text: str) -> list[str]:
    """Dotted granflow names and the modules of `python -m studies.x` / `benchmarks.x`."""
    return _DOTTED.findall(text) + _RUN_MODULE.findall(text)


def module_exists(name: str, root: Path = ROOT) -> bool:
    """`granflow.a.b` starts with a module or package of src/granflow; `studies.x` is a file."""
    parts = name.split(".")
    if parts[0] == "granflow":
        base, parts = root / "src" / "granflow", parts[1:]
        if not parts:
            return base.is_dir()
    else:
        base, parts = root / parts[0], parts[1:]
        return (base / "/".join(parts)).with_suffix(".py").is_file()
    found = False
    for part in parts:
        if (base / part).is_dir() and (base / part / "__init__.py").is_file():
            base, found = base / part, True
        elif (base / f"{part}.py").is_file():
            return True
        else:
            # after a package: a name its __init__ defines or imports, not a missing module
            return found and base != root / "src" / "granflow" and re.search(
                rf"\b{re.escape(part)}\b", (base / "__init__.py").read_text()) is not None
    return found


def missing_modules(text: str, root: Path = ROOT) -> list[str]:
    return sorted({m for m in modules(text) if not module_exists(m, root)})


def missing(doc: Path, text: str, root: Path = ROOT) -> list[str]:
    """The citations of `text` (the contents of `doc`) that name no file or folder."""
    bad = [t for t in links(text) if not (doc.parent / t).exists()]
    bad += [t for t in repo_paths(text) if not (root / t).exists()]
    return sorted(set(bad))


def test_extractor_finds_links_and_paths_and_flags_the_broken_ones(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "a.md").write_text("a")
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "smoke.yaml").write_text("studies: []")
    doc = tmp_path / "docs" / "page.md"
    text = ("See [a](results/a.md#top), ![fig](results/missing.png), [web](https://x.org/a.md),\n"
            "[here](#anchor), `config/smoke.yaml`, `config/gone.yaml` and docs/results/a.md.\n"
            "Patterns name no path: `config/*.yaml`, docs/results/<name>.md, results/runs/x.\n"
            "<!-- a splice marker: benchmarks/old.py -->\n"
            "```bash\nsnakemake --configfile config/nothere.yaml\n```\n")
    assert links(text) == ["results/a.md", "results/missing.png"]
    assert repo_paths(text) == ["config/smoke.yaml", "config/gone.yaml", "docs/results/a.md",
                                "config/nothere.yaml"]
    assert missing(doc, text, tmp_path) == ["config/gone.yaml", "config/nothere.yaml",
                                            "results/missing.png"]
    assert missing(doc, "[a](results/a.md) `config/smoke.yaml`", tmp_path) == []
    (tmp_path / "docs" / "results" / "a.md").write_text("# Title\n## The data, by file (x.nc)\n")
    text = "[ok](results/a.md#the-data-by-file-xnc) [bad](results/a.md#nothing) [top](#title)"
    assert broken_anchors(doc, text) == ["#title", "results/a.md#nothing"]


def test_module_check_finds_modules_and_flags_the_missing_ones(tmp_path):
    pkg = tmp_path / "src" / "granflow"
    (pkg / "io").mkdir(parents=True)
    for f in ("__init__.py", "rheology.py", "io/__init__.py", "io/parquet.py"):
        (pkg / f).write_text("")
    (pkg / "io" / "__init__.py").write_text("from granflow.io.parquet import AtomicParquet\n")
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "study_report.py").write_text("")
    text = ("`granflow.rheology.CHUTE_START`, granflow.io.parquet.WRITER_OPTIONS, "
            "`granflow.io`, `granflow.settings`, granflow.iox.parquet, "
            "`granflow.io.AtomicParquet`, `granflow.io.basepack`, "
            "`python -m studies.study_report x`, `python -m benchmarks.bench_cg`; "
            "a file: `src/granflow/io/parquet.py`")
    assert modules(text) == ["granflow.rheology.CHUTE_START", "granflow.io.parquet.WRITER_OPTIONS",
                             "granflow.io", "granflow.settings", "granflow.iox.parquet",
                             "granflow.io.AtomicParquet", "granflow.io.basepack",
                             "studies.study_report", "benchmarks.bench_cg"]
    assert missing_modules(text, tmp_path) == ["benchmarks.bench_cg", "granflow.io.basepack",
                                               "granflow.iox.parquet", "granflow.settings"]


def test_documents_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in documents()}
    assert {"README.md", "docs/outputs.md"} <= names


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_cited_path_exists(doc):
    bad = missing(doc, doc.read_text())
    assert bad == [], f"{doc.relative_to(ROOT)} cites what does not exist: {bad}"


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_cited_anchor_exists(doc):
    bad = broken_anchors(doc, doc.read_text())
    assert bad == [], f"{doc.relative_to(ROOT)} links to headings that do not exist: {bad}"


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_cited_module_exists(doc):
    bad = missing_modules(doc.read_text())
    assert bad == [], f"{doc.relative_to(ROOT)} cites modules that do not exist: {bad}"


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_nothing_cited_lies_outside_the_repository(doc):
    outside = sorted({m.group(0) for m in OUTSIDE.finditer(doc.read_text())})
    assert outside == [], f"{doc.relative_to(ROOT)} cites files outside the repository: {outside}"


# config/README.md's key tables, kept exact against the schema that owns every key

SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"


def schema_keys(schema: dict) -> dict[str, object]:
    """Every config key as config/README.md names it, with its schema default (or None)."""
    out: dict[str, object] = {}

    def walk(props: dict, pre: str) -> None:
        for k, node in props.items():
            key = pre + k
            if key == "studies":
                out[key] = None
                walk(node["items"]["properties"], "studies[].")
            elif key == "coarse_grain":
                walk(schema["$defs"]["coarse_grain"]["properties"], "coarse_grain.")
            elif node.get("type") == "object" and "properties" in node:
                if key == "convergence":
                    out[key] = None
                walk(node["properties"], key + ".")
            else:
                out[key] = node.get("default")
    walk(schema["properties"], "")
    for k, node in schema["$defs"]["parameters"]["properties"].items():
        out[k] = node.get("default")
    return out


def readme_keys(text: str) -> dict[str, str]:
    """First and third cells of every key-table row of config/README.md: key -> default."""
    rows = {}
    for line in text.splitlines():
        m = re.match(r"\|\s*`([^`]+)`\s*\|(.*?[^\\])\|\s*(.*?)\s*\|", line)
        if m and not m.group(1).startswith("config/"):
            rows[m.group(1)] = m.group(3)
    return rows


def _same_default(cell: str, default) -> bool:
    if cell in ("required", "-", "absent"):
        return default is None or cell == "required"
    code = re.match(r"`([^`]*)`", cell)  # the default is the cell's first code span
    value = yaml.safe_load(code.group(1) if code else cell)
    if isinstance(default, float) or isinstance(value, float):
        scale = max(1.0, abs(float(default)))
        return value is not None and abs(float(value) - float(default)) <= 1e-12 * scale
    return value == default


def test_config_readme_lists_every_key_with_its_schema_default():
    schema = yaml.safe_load(SCHEMA.read_text())
    want = schema_keys(schema)
    have = readme_keys((ROOT / "config" / "README.md").read_text())
    assert sorted(set(want) - set(have)) == [], "keys of the schema missing from config/README.md"
    assert sorted(set(have) - set(want)) == [], "keys in config/README.md the schema does not have"
    wrong = {k: (have[k], want[k]) for k in want if not _same_default(have[k], want[k])}
    assert wrong == {}, f"config/README.md defaults differ from the schema: {wrong}"


# the code and the configs: the docs paths they cite exist, and nothing points outside

CODE_DIRS = ("src", "workflow", "benchmarks", "studies", "tests", "config", "templates", "profiles")
_DOCS_PATH = re.compile(r"(?<![\w./-])docs/[\w./-]*[\w/]")


def code_files(root: Path = ROOT) -> list[Path]:
    """Source, rule, config and template files (not this test, whose examples are made up)."""
    out = [root / n for n in ("Makefile", "Snakefile", "pyproject.toml") if (root / n).is_file()]
    for d in CODE_DIRS:
        out += [p for p in sorted((root / d).rglob("*")) if p.is_file() and p.suffix in
                (".py", ".smk", ".yaml", ".yml", ".rst", ".j2", ".sh", ".toml", ".cfg", ".txt")
                and "__pycache__" not in p.parts and p.name != Path(__file__).name]
    return out


def missing_docs_paths(text: str, root: Path = ROOT) -> list[str]:
    """`docs/...` paths in a code file's text that name no file or folder."""
    return sorted({m.rstrip(".") for m in _DOCS_PATH.findall(text)
                   if not (root / m.rstrip(".")).exists()})


def test_docs_path_check_on_a_string(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "outputs.md").write_text("x")
    text = '"""See docs/outputs.md, docs/results/ and docs/interfaces.md."""  # not mydocs/x.md'
    assert missing_docs_paths(text, tmp_path) == ["docs/interfaces.md"]


def test_code_cites_only_docs_that_exist():
    bad = {p.relative_to(ROOT).as_posix(): m for p in code_files()
           if (m := missing_docs_paths(p.read_text(errors="replace")))}
    assert bad == {}, f"code and configs cite docs that do not exist: {bad}"


def test_code_cites_nothing_outside_the_repository():
    bad = {p.relative_to(ROOT).as_posix(): sorted({m.group(0) for m in OUTSIDE.finditer(t)})
           for p in code_files() if OUTSIDE.search(t := p.read_text(errors="replace"))}
    assert bad == {}, f"code and configs cite files outside the repository: {bad}"
