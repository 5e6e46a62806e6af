"""Bounded YAML: a config or record file is read within fixed limits, or refused on one line.

PyYAML's safe loader builds no Python objects beyond plain data, but it has no limits:

- anchors and aliases share one node, so nine levels of nine aliases ("billion laughs")
  load in a millisecond into 9**9 = 387 million leaves for every walker (validation,
  copying) that follows;
- nesting is composed and constructed by recursion, so 50,000 levels end in a
  RecursionError;
- bytes that are not UTF-8 end in a UnicodeDecodeError.

`load_text`/`load_file` refuse each before it costs anything: the file's size
(MAX_BYTES), its encoding (strict UTF-8), the nesting depth (MAX_DEPTH, counted while
composing, before any recursion deep enough to matter), the number of aliases
(MAX_ALIASES) and the size of the document with every alias expanded (MAX_NODES,
counted on the node graph, each shared node once). `check_tree` applies the depth and
expanded-size bounds to data already loaded by someone else (the config Snakemake parsed
from ``--configfile``), counting each shared object once.

Every refusal is a `YamlBoundError` (an InputError: exit code 2) naming the file.

Ground floor: imports nothing from granflow but `granflow.errors`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from granflow.errors import InputError

MAX_BYTES = 8 * 1024 * 1024     # 8 MiB: the largest shipped config is a few kB
MAX_DEPTH = 64                  # nesting levels; a config or case.yaml uses at most 5
MAX_ALIASES = 256               # alias uses (*name) in one document
MAX_NODES = 500_000             # scalars + collections with every alias expanded


class YamlBoundError(InputError):
    """A YAML file outside the bounds (size, encoding, depth, aliases, expanded size)."""


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that counts nesting depth and alias uses while composing."""

    def __init__(self, stream, where: str):
        super().__init__(stream)
        self._where = where
        self._depth = 0
        self._aliases = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                mark = self.peek_event().start_mark
                raise YamlBoundError(f"{self._where}: line {mark.line + 1}: more than "
                                     f"{MAX_ALIASES} YAML aliases (*name); write the values out")
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            mark = self.peek_event().start_mark
            raise YamlBoundError(f"{self._where}: line {mark.line + 1}: nested deeper than "
                                 f"{MAX_DEPTH} levels")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _expanded_nodes(root: yaml.Node) -> int:
    """Nodes of the document with every alias expanded; each shared node counted once
    (iterative, memoised by identity: linear in the nodes actually stored)."""
    size: dict[int, int] = {}
    open_: set[int] = set()  # nodes whose children are still being counted
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        if id(node) in size:
            continue
        if isinstance(node, yaml.ScalarNode):
            size[id(node)] = 1
            continue
        children = ([c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode)
                    else list(node.value))
        if done:
            size[id(node)] = 1 + sum(size[id(c)] for c in children)
            open_.discard(id(node))
            continue
        if id(node) in open_:
            return -1  # an alias inside its own anchor: a recursive document
        open_.add(id(node))
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in size)
    return size[id(root)]


def decode(data: bytes, where: str) -> str:
    """`data` as text: refused above MAX_BYTES or when not valid UTF-8 (naming the byte)."""
    if len(data) > MAX_BYTES:
        raise YamlBoundError(f"{where}: {len(data)} bytes, more than the {MAX_BYTES} a YAML "
                             "file may hold")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise YamlBoundError(f"{where}: line {line}: not valid UTF-8 (byte 0x{data[exc.start]:02x} "
                             f"at offset {exc.start})") from None


def load_text(text: str, where: str) -> Any:
    """The document of `text` (None when empty), within the bounds; YamlBoundError or
    InputError (not valid YAML, with line and column) naming `where`."""
    if len(text) > MAX_BYTES:
        raise YamlBoundError(f"{where}: more than {MAX_BYTES} characters")
    loader = _BoundedLoader(text, where)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        n = _expanded_nodes(node)
        if n < 0:
            raise YamlBoundError(f"{where}: a YAML alias inside its own anchor (a recursive "
                                 "document)")
        if n > MAX_NODES:
            raise YamlBoundError(f"{where}: {n:.3g} values once its YAML aliases are expanded "
                                 f"(at most {MAX_NODES}); write the values out")
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" line {mark.line + 1} column {mark.column + 1}:" if mark else ""
        raise InputError(f"{where}:{at} not valid YAML "
                         f"({getattr(exc, 'problem', None) or exc})") from None
    finally:
        loader.dispose()


def load_file(path: str | Path, what: str = "YAML file") -> Any:
    """Read and load `path` within the bounds; a missing or unreadable file is an
    InputError naming it and `what` it should be."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_BYTES:
            raise YamlBoundError(f"{path}: {size} bytes, more than the {MAX_BYTES} a {what} "
                                 "may hold")
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (cannot read the {what})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    return load_text(decode(data, str(path)), str(path))


def check_tree(doc: Any, where: str) -> None:
    """Refuse loaded data nested deeper than MAX_DEPTH or larger than MAX_NODES values
    when every shared object (a YAML alias) is counted where it is used; each shared
    object is visited once, so a billion-laughs document is refused in microseconds."""
    size: dict[int, int] = {}
    stack: list[tuple[Any, int, bool]] = [(doc, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        if not isinstance(node, (dict, list, tuple)):
            continue
        if depth > MAX_DEPTH:
            raise YamlBoundError(f"{where}: nested deeper than {MAX_DEPTH} levels")
        if id(node) in size:
            continue
        children = list(node.values()) if isinstance(node, dict) else list(node)
        if done:
            size[id(node)] = 1 + sum(size.get(id(c), 1) for c in children)
            if size[id(node)] > MAX_NODES:
                raise YamlBoundError(f"{where}: more than {MAX_NODES} values once its YAML "
                                     "aliases are expanded; write the values out")
            continue
        stack.append((node, depth, True))
        stack.extend((c, depth + 1, False) for c in children
                     if isinstance(c, (dict, list, tuple)) and id(c) not in size)
