"""The case record: one case's resolved parameters and derived quantities, and case.yaml.

`Case` is what every stage knows about a case. `granflow.config.sweep.expand` makes it from a
config (its `derived` block computed there, once, by `sweep.derive`); `to_yaml` writes
case.yaml and `from_yaml` reads it back, equal. Every reader of case.yaml (simulate,
parse, coarse-grain, dataset, checks, ensemble, stationarity) goes through `from_yaml`,
which refuses a missing or unreadable file, invalid or unbounded YAML
(granflow.yamlsafe), a document that is not a mapping, one that lacks a required key or
one whose fields fail granflow.config.trust.check_record (type, range, full-match name
patterns: the values reach in.lmp) with one InputError naming the file (and the key).
The derived block is read as written, never recomputed: the file is the one
source of the facts that parquet metadata and NetCDF attributes repeat.

case.yaml (docs/outputs.md) is a simulation's record, `Case.simulation()`: `case` (the
name), `study`, `flow`, `seed`, `varied`, `parameters`, `derived`, `coarse_grain` (only the
settings the simulation depends on, SIMULATED_CG), in that order; an ensemble's record
(granflow.dataset.ensemble) has no `seed` and adds `n_seeds`, `seeds`, `members` and `steady`,
kept in `extra` in the order written.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from granflow import yamlsafe
from granflow.atomic import write_text
from granflow.config import trust
from granflow.errors import InputError

REQUIRED = ("case", "study", "flow", "seed", "parameters", "derived")
MAPPINGS = ("parameters", "derived", "varied", "coarse_grain")
# the keys of the record itself; any other key of a case.yaml is kept in `extra`
KEYS = ("case", "study", "flow", "seed", "varied", "parameters", "derived", "coarse_grain")
# the coarse-graining settings a simulation depends on: the stress method picks the dump's
# columns and the contact dump (granflow.lammps.render, granflow.io.parse). The others only the
# coarse-graining reads (its rule's params; profiles.nc records them), so case.yaml leaves
# them out: changing one reruns the coarse-graining, not case.yaml, lmp and the parse.
SIMULATED_CG = ("stress",)


@dataclass(frozen=True)
class Case:
    """One parameter point of a study: its name, resolved parameters (SI) and the derived
    quantities of `granflow.config.sweep.derive` (stored, not recomputed)."""

    name: str
    study: str
    flow: str
    seed: int | None  # None: an ensemble of seeds (granflow.dataset.ensemble)
    parameters: dict[str, Any]
    varied: dict[str, Any]
    coarse_grain: dict[str, Any]
    derived: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)  # an ensemble's n_seeds, seeds, ...

    def simulation(self) -> "Case":
        """The record case.yaml holds: this case with `coarse_grain` cut to SIMULATED_CG."""
        return replace(self, coarse_grain={k: v for k, v in self.coarse_grain.items()
                                           if k in SIMULATED_CG})

    def to_yaml_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"case": self.name, "study": self.study, "flow": self.flow}
        if self.seed is not None:
            doc["seed"] = self.seed
        doc.update(varied=dict(self.varied), parameters=dict(self.parameters),
                   derived=dict(self.derived), coarse_grain=dict(self.coarse_grain))
        doc.update(self.extra)
        return doc

    def to_yaml(self, path: str | Path) -> None:
        """Write case.yaml atomically (granflow.atomic)."""
        write_text(path, yaml.safe_dump(self.to_yaml_dict(), sort_keys=False))

    @classmethod
    def from_dict(cls, doc: Any, where: str) -> "Case":
        """The record of a case.yaml document; `where` names its source in errors."""
        if not isinstance(doc, dict):
            raise InputError(f"{where}: not a case.yaml (a mapping with the keys "
                             f"{', '.join(REQUIRED)})")
        # an ensemble's record (it has members) pools seeds: it has no seed of its own
        required = [k for k in REQUIRED if not (k == "seed" and "members" in doc)]
        missing = [k for k in required if k not in doc]
        if missing:
            raise InputError(f"{where}: case.yaml lacks key(s) {', '.join(missing)} "
                             "(see docs/outputs.md)")
        for key in MAPPINGS:
            if doc.get(key) is not None and not isinstance(doc[key], dict):
                raise InputError(f"{where}: case.yaml key {key!r} must be a mapping, "
                                 f"not {type(doc[key]).__name__}")
        for key in ("case", "study", "flow"):
            if not isinstance(doc[key], str) or not doc[key]:
                raise InputError(f"{where}: case.yaml key {key!r} must be a non-empty "
                                 f"string, not {doc[key]!r}")
        seed = doc.get("seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise InputError(f"{where}: case.yaml key 'seed' must be an integer, not {seed!r}")
        # every field by type, range and full-match pattern: its values reach in.lmp
        trust.check_record(doc, where)
        return cls(name=doc["case"], study=doc["study"], flow=doc["flow"], seed=seed,
                   parameters=dict(doc["parameters"] or {}), varied=dict(doc.get("varied") or {}),
                   coarse_grain=dict(doc.get("coarse_grain") or {}),
                   derived=dict(doc["derived"] or {}),
                   extra={k: v for k, v in doc.items() if k not in KEYS})

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Case":
        """Read case.yaml; InputError (naming the file) when it is missing, unreadable,
        not valid YAML or outside granflow.yamlsafe's bounds, not a mapping, lacks a
        required key or has a field granflow.config.trust refuses."""
        doc = yamlsafe.load_file(path, "case.yaml")
        return cls.from_dict(doc, str(path))
