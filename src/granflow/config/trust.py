"""What may reach a LAMMPS input: the checks of a case record and of a template context.

A case.yaml is data that people edit, copy and share, and its values are written into
in.lmp and collision.lmp, which lmp executes (LAMMPS has a `shell` command and `#`, `$`,
`&`, quotes and newlines change what a line means). So nothing reaches a template that
was not checked here:

- `check_record(doc, where)`: every field of a case.yaml document, by type, range and
  pattern: the names (`case`, `study`) full-match NAME patterns (no whitespace, no
  control or separator characters), `flow` and the coarse-graining words are one of
  their enumerated values, `seed` is a LAMMPS seed (`check_seed`), the parameters obey
  the config schema (others are plain numbers), every derived quantity is a finite
  number (the only word, the Bagnold guess's `source`, is enumerated), and keys of the
  record's own (an ensemble's, say) hold one-line plain data. Fields may be absent
  (records written by tools and tests carry what they need);
- `check_renderable(...)`, before a template is rendered: every parameter of the flow
  and every derived quantity the templates read is present, with its type;
- `check_context(ctx, where)`: the context handed to a template holds only finite
  numbers, booleans, None and words that full-match WORD (file names of the run,
  enumerated names): a second guard, so a value that bypassed the record check cannot
  write a line of its own either.

Seeds. The templates add SEED_OFFSETS to the case seed (`{{ 1000 + p.seed }}`, ...) for
LAMMPS' random streams: displace_atoms and set type/fraction take positive 32-bit
integers (LAMMPS reads a larger number modulo 2**32: 4294967297 ran as seed 1), random()
in an atom variable (the polydisperse diameters, offset 5000) at most 900000000. So a
seed is an integer (not a bool, not 1.0) in [SEED_MIN, SEED_MAX] = [1, 899995000]: every
offset seed then lies in [1001, 900000000] and distinct seeds give distinct LAMMPS seeds
(`lammps_seeds`, which granflow.config.sweep uses to refuse duplicates).
"""

from __future__ import annotations

import math
import numbers
import re
import unicodedata
from typing import Any

from granflow.errors import InputError

# the offsets the templates add to p.seed (tests/test_trust.py reads the templates for them)
SEED_OFFSETS = (1000, 2000, 3000, 4000, 5000)
# LAMMPS seeds are positive signed 32-bit integers (RanPark: displace_atoms, set
# type/fraction), and those of random() in a variable (RanMars, the polydisperse
# diameters) at most 900000000 (random_mars.cpp: "Invalid seed for Marsaglia random #
# generator"); one range for all keeps the rule simple
LAMMPS_SEED_MAX = 900_000_000
SEED_MIN = 1
SEED_MAX = LAMMPS_SEED_MAX - max(SEED_OFFSETS)

STUDY_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")
# <study>/<k1>~<v1>_..._seed~<s> (granflow.config.sweep) or an ensemble's point <study>/<k1>~<v1>
LABEL_RE = re.compile(r"[A-Za-z0-9_.~+-]{1,200}")
# a word a template may write: file names of the run (particles.0.bin, restart.*) and names
WORD_RE = re.compile(r"[A-Za-z0-9_.~+*/-]{1,255}")
KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]{0,63}")
BAGNOLD_SOURCES = ("v_start", "CHUTE_START")
ENSEMBLE_KEYS = ("n_seeds", "seeds", "members", "steady")
RECORD_KEYS = ("case", "study", "flow", "seed", "varied", "parameters", "derived", "coarse_grain")


def _bad(where: str, key: str, value: Any, must: str) -> InputError:
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return InputError(f"{where}: case.yaml key {key} = {shown}: {must}")


def plain_text(s: str) -> bool:
    """No control, format, line- or paragraph-separator character (\\n, \\r, \\x85,
    U+2028, U+2029, U+200B, ...): text that cannot start a line of its own."""
    return not any(unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn")
                   for ch in s)


def is_number(v: Any) -> bool:
    """A finite real number that is not a bool."""
    return (isinstance(v, numbers.Real) and not isinstance(v, bool)
            and math.isfinite(float(v)))


def is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def check_name(value: Any, pattern: re.Pattern, where: str, key: str, what: str) -> str:
    if not isinstance(value, str) or not pattern.fullmatch(value) or not plain_text(value):
        raise _bad(where, key, value, f"must be {what} (full match of {pattern.pattern})")
    return value


def check_seed(value: Any, where: str, key: str = "seed") -> int:
    """`value` as a case seed: an int in [SEED_MIN, SEED_MAX]; InputError naming `where`
    and `key` otherwise."""
    if not is_int(value) or not SEED_MIN <= int(value) <= SEED_MAX:
        raise InputError(
            f"{where}: {key} = {value!r}: a seed must be an integer from {SEED_MIN} to {SEED_MAX} "
            f"(the templates add up to {max(SEED_OFFSETS)} to it and LAMMPS' random() takes "
            f"seeds up to {LAMMPS_SEED_MAX})")
    return int(value)


def lammps_seeds(seed: int) -> tuple[int, ...]:
    """The seeds LAMMPS runs with for case seed `seed` (one per template offset)."""
    return tuple(int(seed) + o for o in SEED_OFFSETS)


def case_label(name: str, study: str) -> str:
    """The part of a case name after `<study>/`."""
    return name[len(study) + 1:]


def _numbers(node: Any, where: str, key: str) -> None:
    """Derived data of unknown shape: finite numbers, None, bools, lists and name-keyed
    mappings of them; no strings."""
    stack = [(node, key, 0)]
    while stack:
        v, k, depth = stack.pop()
        if depth > 8:
            raise _bad(where, k, v, "nested too deep for a derived quantity")
        if v is None or isinstance(v, bool) or is_number(v):
            continue
        if isinstance(v, list):
            stack.extend((x, f"{k}[{i}]", depth + 1) for i, x in enumerate(v))
        elif isinstance(v, dict):
            for kk, x in v.items():
                if not isinstance(kk, str) or not KEY_RE.fullmatch(kk):
                    raise _bad(where, f"{k}.{kk!r}", x, f"a key must full-match {KEY_RE.pattern}")
                stack.append((x, f"{k}.{kk}", depth + 1))
        else:
            raise _bad(where, k, v, "must be a finite number")


_POSITIVE = ("kn", "gamma_n", "m_small", "m_eff", "t_c", "dt", "steps_per_collision", "kappa",
             "p_ref")
_NONNEG = ("kt", "gamma_t", "overlap_expected_d", "atom_steps")
_COUNTS = ("n_particles", "n_flowing")
_GEOMETRY_INTS = ("nx", "ny", "nz", "base_nx", "base_ny", "n_flow", "n_base", "n_plate")
_GEOMETRY = ("lattice_spacing", "d_max", "d_pair_min", "jitter", "lx", "ly", "lz", "base_dx",
             "base_dy", "z_base", "z_fill_first", "z_fill_last", "z_plate")


def _check_derived(dv: dict, where: str, complete: bool) -> None:
    """Type and range of the derived quantities present (all the templates use, when
    `complete`)."""
    def num(key, value, lo=None, strict=False):
        if not is_number(value):
            raise _bad(where, key, value, "must be a finite number")
        if lo is not None and (value <= lo if strict else value < lo):
            raise _bad(where, key, value, f"must be {'>' if strict else '>='} {lo}")

    def count(key, value, lo=0):
        if not is_int(value) or value < lo:
            raise _bad(where, key, value, f"must be an integer >= {lo}")

    if complete:
        lacking = [k for k in _POSITIVE + _COUNTS + ("sample_every", "steps", "gravity",
                                                      "geometry") if k not in dv]
        if lacking:
            raise _bad(where, f"derived.{lacking[0]}", None,
                       "missing: the record cannot be rendered (write case.yaml with "
                       "`granflow cases CONFIG --case NAME`)")
    for k in _POSITIVE:
        if k in dv:
            num(f"derived.{k}", dv[k], 0, strict=True)
    for k in _NONNEG:
        if k in dv:
            num(f"derived.{k}", dv[k], 0)
    for k in _COUNTS + ("sample_every",):
        if k in dv:
            count(f"derived.{k}", dv[k], 1)
    if dv.get("m_large") is not None:
        num("derived.m_large", dv["m_large"], 0, strict=True)
    if "steps" in dv:
        steps = dv["steps"]
        if not isinstance(steps, dict) or set(steps) != {"prepare", "steady", "sample"}:
            raise _bad(where, "derived.steps", steps,
                       "must map prepare, steady, sample to step counts")
        for k, v in steps.items():
            count(f"derived.steps.{k}", v)
    if "gravity" in dv:
        grav = dv["gravity"]
        if not isinstance(grav, list) or len(grav) != 3:
            raise _bad(where, "derived.gravity", grav, "must be a list of 3 numbers")
        for i, v in enumerate(grav):
            num(f"derived.gravity[{i}]", v)
    if "geometry" in dv or complete:
        geo = dv["geometry"]
        if not isinstance(geo, dict):
            raise _bad(where, "derived.geometry", geo, "must be a mapping")
        for k in _GEOMETRY_INTS:
            if k in geo or complete:
                count(f"derived.geometry.{k}", geo.get(k))
        for k in _GEOMETRY:
            if k in geo or complete:
                num(f"derived.geometry.{k}", geo.get(k))
    bg = dv.get("bagnold_guess")
    if bg is not None:
        if not isinstance(bg, dict):
            raise _bad(where, "derived.bagnold_guess", bg, "must be a mapping")
        if bg.get("source") not in BAGNOLD_SOURCES:
            raise _bad(where, "derived.bagnold_guess.source", bg.get("source"),
                       f"must be one of {list(BAGNOLD_SOURCES)}")
        _numbers({k: v for k, v in bg.items() if k != "source"}, where, "derived.bagnold_guess")
    _numbers({k: v for k, v in dv.items() if k != "bagnold_guess"}, where, "derived")


def _check_text_tree(node: Any, where: str, key: str) -> None:
    """An ensemble's `steady` block: numbers, None, bools and one-line plain strings."""
    stack = [(node, key, 0)]
    while stack:
        v, k, depth = stack.pop()
        if depth > 4:
            raise _bad(where, k, v, "nested too deep")
        if isinstance(v, str):
            if not plain_text(v) or len(v) > 2000:
                raise _bad(where, k, v, "must be one line of plain text")
        elif isinstance(v, dict):
            for kk, x in v.items():
                if not isinstance(kk, str) or not KEY_RE.fullmatch(kk):
                    raise _bad(where, f"{k}.{kk!r}", x, f"a key must full-match {KEY_RE.pattern}")
                stack.append((x, f"{k}.{kk}", depth + 1))
        elif isinstance(v, list):
            stack.extend((x, f"{k}[{i}]", depth + 1) for i, x in enumerate(v))
        elif not (v is None or isinstance(v, bool) or is_number(v)):
            raise _bad(where, k, v, "must be a number or plain text")


def flows() -> tuple[str, ...]:
    """The flows a record may name: the schema's `studies[].flow` enum (its one owner)."""
    from granflow.config import schema as settings

    return tuple(settings.schema()["properties"]["studies"]["items"]["properties"]["flow"]["enum"])


def check_record(doc: dict, where: str) -> None:
    """Check every field of a case.yaml document (a mapping that has the required keys);
    InputError naming `where` and the key otherwise."""
    from granflow.config import schema as settings

    study = check_name(doc["study"], STUDY_RE, where, "study", "a study name")
    name = doc["case"]
    if not isinstance(name, str) or not name.startswith(f"{study}/") \
            or not LABEL_RE.fullmatch(case_label(name, study)) or not plain_text(name):
        raise _bad(where, "case", name, f"must be <study>/<label> with study {study!r} and the "
                                        f"label a full match of {LABEL_RE.pattern}")
    if doc["flow"] not in flows():
        raise _bad(where, "flow", doc["flow"], f"must be one of {list(flows())}")
    ensemble = "members" in doc
    for k in doc:  # keys of its own (kept in Case.extra): one-line plain data only
        if k not in RECORD_KEYS and not (ensemble and k in ENSEMBLE_KEYS):
            if not isinstance(k, str) or not KEY_RE.fullmatch(k):
                raise _bad(where, repr(k), doc[k], f"a key must full-match {KEY_RE.pattern}")
            _check_text_tree(doc[k], where, k)
    params = doc["parameters"] or {}
    seed = doc.get("seed")
    if seed is not None:
        seed = check_seed(seed, where, "case.yaml key seed")
    if "seed" in params:
        if seed is None or not is_int(params["seed"]) or params["seed"] != seed:
            raise _bad(where, "parameters.seed", params["seed"], f"must equal seed ({seed})")
    names = set(settings.schema()["$defs"]["parameter_names"]["enum"])
    for k, v in params.items():
        if not isinstance(k, str) or not KEY_RE.fullmatch(k):
            raise _bad(where, f"parameters.{k!r}", v, f"a key must full-match {KEY_RE.pattern}")
        if k not in names and not (v is None or isinstance(v, bool) or is_number(v)):
            raise _bad(where, f"parameters.{k}", v, "must be a finite number")
    try:  # the schema's types and ranges of every parameter it knows
        settings.check_parameters({k: v for k, v in params.items() if k in names},
                                  where, lambda k: f"case.yaml key parameters.{k}")
    except InputError as exc:
        raise InputError(str(exc).split("; ")[0]) from None
    for k, v in (doc.get("varied") or {}).items():
        if not isinstance(k, str) or not KEY_RE.fullmatch(k):
            raise _bad(where, f"varied.{k!r}", v, f"a key must full-match {KEY_RE.pattern}")
        if not (isinstance(v, bool) or is_number(v)):
            raise _bad(where, f"varied.{k}", v, "must be a finite number or a boolean")
    cg = doc.get("coarse_grain") or {}
    cg_schema = settings.schema()["$defs"]["coarse_grain"]["properties"]
    for k, v in cg.items():
        if k not in cg_schema:
            raise _bad(where, f"coarse_grain.{k}", v, "unknown coarse-graining key")
        allowed = cg_schema[k].get("enum")
        if allowed is not None and v not in allowed:
            raise _bad(where, f"coarse_grain.{k}", v, f"must be one of {allowed}")
        if allowed is None:
            _numbers(v, where, f"coarse_grain.{k}")
    _check_derived(doc["derived"] or {}, where, complete=False)
    if ensemble:
        if "n_seeds" in doc and (not is_int(doc["n_seeds"]) or doc["n_seeds"] < 1):
            raise _bad(where, "n_seeds", doc["n_seeds"], "must be an integer >= 1")
        members = doc.get("members")
        if not isinstance(members, list):
            raise _bad(where, "members", members, "must be a list of case names")
        for i, m in enumerate(members):
            if not isinstance(m, str) or not m.startswith(f"{study}/") \
                    or not LABEL_RE.fullmatch(case_label(m, study)):
                raise _bad(where, f"members[{i}]", m, "must be a case name of the study")
        seeds = doc.get("seeds", [])
        if not isinstance(seeds, list) or not all(
                (isinstance(s, str) and LABEL_RE.fullmatch(s)) or is_int(s) for s in seeds):
            raise _bad(where, "seeds", seeds, "must be a list of seeds")
        _check_text_tree(doc.get("steady"), where, "steady")


def check_renderable(parameters: dict, derived: dict, needed: set[str], where: str) -> None:
    """What a template reads of a record is there, with its type: the flow's parameters
    (`needed`) and every derived quantity the templates use; InputError otherwise."""
    from granflow.config import schema as settings

    lacking = sorted(k for k in needed | {"seed"} if k not in parameters)
    if lacking:
        raise _bad(where, f"parameters.{lacking[0]}", None,
                   "missing: the record cannot be rendered (write case.yaml with "
                   "`granflow cases CONFIG --case NAME`)")
    check_seed(parameters["seed"], where, "parameters.seed")
    names = set(settings.schema()["$defs"]["parameter_names"]["enum"])
    try:
        settings.check_parameters({k: v for k, v in parameters.items() if k in names},
                                  where, lambda k: f"parameters.{k}")
    except InputError as exc:
        raise InputError(str(exc).split("; ")[0]) from None
    _check_derived(derived, where, complete=True)


def check_context(ctx: Any, where: str) -> None:
    """Refuse a template context holding anything but finite numbers, booleans, None and
    words that full-match WORD_RE (in mappings keyed by names, lists and tuples)."""
    stack = [(ctx, "context", 0)]
    while stack:
        v, k, depth = stack.pop()
        if depth > 8:
            raise InputError(f"{where}: template value {k} nested too deep")
        if v is None or isinstance(v, bool) or is_number(v):
            continue
        if isinstance(v, str):
            if not WORD_RE.fullmatch(v):
                raise InputError(f"{where}: template value {k} = {v[:60]!r} is not a plain word "
                                 f"(full match of {WORD_RE.pattern}): refused")
        elif isinstance(v, dict):
            for kk, x in v.items():
                if not isinstance(kk, str) or not KEY_RE.fullmatch(kk):
                    raise InputError(f"{where}: template key {k}.{kk!r} is not a name")
                stack.append((x, f"{k}.{kk}", depth + 1))
        elif isinstance(v, (list, tuple)):
            stack.extend((x, f"{k}[{i}]", depth + 1) for i, x in enumerate(v))
        elif isinstance(v, numbers.Real):
            raise InputError(f"{where}: template value {k} = {v!r}: not a finite number")
        else:
            raise InputError(f"{where}: template value {k} is a {type(v).__name__}, not a "
                             "number or a word")
