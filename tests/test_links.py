"""Every relative path that the README and the docs cite exists in the repository.

Checked files: README.md, NOTES.md, CHANGELOG.md, config/README.md and docs/**/*.md.
Cited paths are
- markdown link and image targets, `[text](target)`, resolved against the citing file's
  folder (web addresses, mail addresses and bare `#anchors` are not paths; a `#fragment`
  after a path is dropped);
- repository paths written out in the text or in code, `docs/outputs.md`,
  `config/smoke.yaml`, `src/granflow/cg/`: a word that starts with one of the top-level
  folders of the repository (REPO_DIRS) or is one of its top-level files (REPO_FILES),
  resolved against the repository root. A word holding a placeholder or a pattern (`<`,
  `{`, `*`, `$`, `~`, ...) names no single path and is skipped.
A repository that points outside itself (`../shared`, DESIGN.md, reference notes) fails too.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REPO_DIRS = ("docs", "config", "src", "tests", "workflow", "benchmarks", "studies",
             "templates", "profiles")
REPO_FILES = ("README.md", "NOTES.md", "CHANGELOG.md", "CITATION.cff", "Makefile",
              "Snakefile", "pyproject.toml", "requirements.txt", "requirements.lock")
OUTSIDE = re.compile(r"\.\./shared|\bDESIGN\.md\b|\breference/[\w-]+\.md\b")

_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_WORD = re.compile(r"[A-Za-z0-9_./<>{}*$~+=@%-]+")
_PLACEHOLDER = re.compile(r"[<>{}*$~+=@%]")
_SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)


def documents(root: Path = ROOT) -> list[Path]:
    """The markdown files whose citations are checked."""
    docs = [root / n for n in ("README.md", "NOTES.md", "CHANGELOG.md", "config/README.md")]
    return [p for p in docs if p.is_file()] + sorted((root / "docs").rglob("*.md"))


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
    out = []
    for word in _WORD.findall(text):
        word = word.rstrip(".,:;")
        if _PLACEHOLDER.search(word) or "//" in word:
            continue
        head = word.split("/", 1)[0]
        if (head in REPO_DIRS and "/" in word) or word in REPO_FILES:
            out.append(word)
    return out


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
            "```bash\nsnakemake --configfile config/nothere.yaml\n```\n")
    assert links(text) == ["results/a.md", "results/missing.png"]
    assert repo_paths(text) == ["config/smoke.yaml", "config/gone.yaml", "docs/results/a.md",
                                "config/nothere.yaml"]
    assert missing(doc, text, tmp_path) == ["config/gone.yaml", "config/nothere.yaml",
                                            "results/missing.png"]
    assert missing(doc, "[a](results/a.md) `config/smoke.yaml`", tmp_path) == []


def test_documents_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in documents()}
    assert {"README.md", "docs/outputs.md"} <= names


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_cited_path_exists(doc):
    bad = missing(doc, doc.read_text())
    assert bad == [], f"{doc.relative_to(ROOT)} cites what does not exist: {bad}"


@pytest.mark.parametrize("doc", documents(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_nothing_cited_lies_outside_the_repository(doc):
    outside = sorted({m.group(0) for m in OUTSIDE.finditer(doc.read_text())})
    assert outside == [], f"{doc.relative_to(ROOT)} cites files outside the repository: {outside}"
