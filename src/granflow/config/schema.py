"""The config schema: the one owner of every default and of every check of a config.

`workflow/schemas/config.schema.yaml` states, for every key of a config, its type, its
range and its default. This module reads it and

- `validate(config)`: checks a whole config against it, refuses non-finite numbers
  anywhere (NaN, inf: YAML's ``.nan``, ``.inf``) and words each refusal on one line that
  names the key, the study and the value (with a "did you mean" for a misspelt key);
- `defaults(section)`: the defaults of one section (``parameters``, ``coarse_grain``,
  ``dataset``, ``train``, ``solve``), which the library modules take as their own;
- `fill(config)`: the config with every section's defaults filled in (the workflow and
  `granflow cases` both resolve a config through it);
- `merge(base, over)` and `with_default_config(config)`: Snakemake's merge of a
  ``--configfile`` over ``config/config.yaml`` (the Snakefile's ``configfile:``), so that
  `granflow cases FILE` resolves FILE exactly as ``snakemake --configfile FILE`` does.

Ground floor: imports nothing from granflow but `granflow.errors` and `granflow.yamlsafe`.
"""

from __future__ import annotations

import copy
import difflib
import functools
import math
from pathlib import Path
from typing import Any

import yaml

from granflow import yamlsafe
from granflow.errors import InputError

SECTIONS = ("coarse_grain", "dataset", "train", "solve")


class ConfigError(InputError):
    """A config that cannot run; the message names the key, the study and the value."""


def repo_root() -> Path:
    """The repository that holds workflow/schemas (the package lives in its src/)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "workflow" / "schemas" / "config.schema.yaml").exists():
            return parent
    raise FileNotFoundError("workflow/schemas/config.schema.yaml not found above " + str(here))


def schema_path() -> Path:
    return repo_root() / "workflow" / "schemas" / "config.schema.yaml"


def default_config_path() -> Path:
    """config/config.yaml: the Snakefile's `configfile:`, merged under any --configfile."""
    return repo_root() / "config" / "config.yaml"


@functools.lru_cache(maxsize=1)
def _schema() -> dict:
    return yaml.safe_load(schema_path().read_text())


def schema() -> dict:
    return copy.deepcopy(_schema())


def _section_schema(section: str) -> dict:
    s = _schema()
    if section == "top":
        return {"properties": {k: v for k, v in s["properties"].items()
                               if k not in SECTIONS and "default" in v}}
    if section == "parameters":
        return s["$defs"]["parameters"]
    if section == "coarse_grain":
        return s["$defs"]["coarse_grain"]
    return s["properties"][section]


def _defaults_of(node: dict) -> dict:
    out = {}
    for key, sub in (node.get("properties") or {}).items():
        if "default" in sub:
            out[key] = copy.deepcopy(sub["default"])
        elif sub.get("type") == "object" and sub.get("properties"):
            out[key] = _defaults_of(sub)
    return out


def defaults(section: str) -> dict:
    """The schema's defaults of one section (a fresh copy: callers may change it)."""
    return _defaults_of(_section_schema(section))


def merge(base: dict, over: dict) -> dict:
    """`over` merged into a copy of `base`: mappings key by key, anything else replaced
    (snakemake.utils.update_config, which merges a --configfile over the Snakefile's)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def with_default_config(config: dict) -> dict:
    """`config` merged over config/config.yaml, as `snakemake --configfile` does."""
    base = yaml.safe_load(default_config_path().read_text()) or {}
    return merge(base, config)


def fill(config: dict) -> dict:
    """A copy of `config` with the defaults of coarse_grain, dataset, train and solve filled in
    (a study's own coarse_grain is filled from the top-level one by granflow.config.sweep)."""
    out = copy.deepcopy(config)
    for key, value in defaults("top").items():
        out.setdefault(key, value)
    for section in SECTIONS:
        out[section] = merge(defaults(section), out.get(section) or {})
    return out


# ------------------------------------------------------------------------ validation


def _nonfinite(node: Any, path: list) -> list[tuple[list, float]]:
    if isinstance(node, float) and not math.isfinite(node):
        return [(path, node)]
    found = []
    if isinstance(node, dict):
        for k, v in node.items():
            found += _nonfinite(v, path + [k])
    elif isinstance(node, list):
        for i, v in enumerate(node):
            found += _nonfinite(v, path + [i])
    return found


def where(config: dict, path: list) -> str:
    """Readable location of a key: "studies[1] (study 'chute').base.theta"."""
    parts: list[str] = []
    node: Any = config
    for i, key in enumerate(path):
        if isinstance(key, int):
            label = f"[{key}]"
            if i >= 1 and path[i - 1] == "studies" and isinstance(node, list) \
                    and key < len(node) and isinstance(node[key], dict) and node[key].get("name"):
                label += f" (study {node[key]['name']!r})"
            if parts:
                parts[-1] += label
            else:
                parts.append(label)
        else:
            parts.append(str(key))
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            node = None
    return ".".join(parts) or "<top level>"


def _suggest(key: str, known) -> str:
    close = difflib.get_close_matches(str(key), sorted(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _message(err) -> str:
    """One schema error in words: the key, the value, what it must be."""
    if err.validator == "additionalProperties":
        known = set((err.schema.get("properties") or {}))
        extra = sorted(set(err.instance) - known)
        return "; ".join(f"unknown key {k!r}{_suggest(k, known)}" for k in extra)
    if err.validator == "propertyNames":
        names = err.schema.get("propertyNames", {})
        known = names.get("enum") or _schema()["$defs"]["parameter_names"]["enum"]
        return f"unknown parameter {err.instance!r}{_suggest(err.instance, known)}"
    if err.validator == "enum":
        return f"{err.instance!r} is not one of {err.validator_value}" + \
            (_suggest(err.instance, err.validator_value) if isinstance(err.instance, str) else "")
    value = err.instance
    rule = {
        "type": lambda v: f"must be of type {v}",
        "minimum": lambda v: f"must be >= {v}",
        "exclusiveMinimum": lambda v: f"must be > {v}",
        "maximum": lambda v: f"must be <= {v}",
        "exclusiveMaximum": lambda v: f"must be < {v}",
        "minItems": lambda v: f"must have at least {v} item(s)",
        "required": lambda v: "lacks a required key",
    }.get(err.validator)
    if rule is None:
        return err.message
    if err.validator == "required":
        return err.message
    return f"= {value!r}: {rule(err.validator_value)}"


def validate(config: dict) -> None:
    """Check a whole config (before expansion); raise ConfigError naming every problem."""
    import jsonschema

    if not isinstance(config, dict):
        raise ConfigError("config: a config must be a mapping with a `studies` list")
    try:  # bounded before any walk: aliases expanded, depth (granflow.yamlsafe)
        yamlsafe.check_tree(config, "config")
    except InputError as exc:
        raise ConfigError(str(exc)) from None
    lines = [f"config {where(config, path)} = {value!r}: only finite numbers are allowed"
             for path, value in _nonfinite(config, [])]
    validator = jsonschema.Draft202012Validator(_schema())
    errors = sorted(validator.iter_errors(config), key=lambda e: [str(p) for p in e.absolute_path])
    unknown_at = {tuple(e.absolute_path) for e in errors if e.validator == "additionalProperties"}
    for err in errors:
        path = list(err.absolute_path)
        if "propertyNames" in err.relative_schema_path:
            if tuple(path) in unknown_at:
                continue  # the same unknown key, already worded with its "did you mean"
            known = _schema()["$defs"]["parameter_names"]["enum"]
            lines.append(f"config {where(config, path)}: unknown parameter {err.instance!r}"
                         f"{_suggest(err.instance, known)}")
            continue
        if err.validator in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum") \
                and isinstance(err.instance, float) and not math.isfinite(err.instance):
            continue  # already worded above
        msg = _message(err)
        lines.append(f"config {where(config, path)}{'' if msg.startswith('=') else ':'} {msg}")
    if lines:
        raise ConfigError("invalid config: " + "; ".join(lines) if len(lines) == 1
                          else "invalid config:\n  " + "\n  ".join(lines))


def check_parameters(params: dict, where_: str, source_of) -> None:
    """Check one case's resolved parameters against the parameter schema.

    `source_of(key)` names where a key's value came from (``vary.V``, ``base.V``,
    ``defaults.V``) for the message."""
    import jsonschema

    bad = [(k, v) for k, v in params.items() if isinstance(v, float) and not math.isfinite(v)]
    lines = [f"{where_}: {source_of(k)} = {v!r}: only finite numbers are allowed" for k, v in bad]
    validator = jsonschema.Draft202012Validator(
        {**_section_schema("parameters"), "$defs": _schema()["$defs"]})
    for err in validator.iter_errors({k: v for k, v in params.items() if k != "seed"}):
        path = list(err.absolute_path)
        if not path:
            lines.append(f"{where_}: {_message(err)}")
            continue
        key = path[0]
        if isinstance(err.instance, float) and not math.isfinite(err.instance):
            continue
        lines.append(f"{where_}: {source_of(key)} {_message(err)}")
    if lines:
        raise ConfigError("; ".join(lines))
