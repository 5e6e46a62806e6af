"""docs/outputs.md's contract table against the real outputs of the shared smoke run.

The table (the ```yaml block under "## Contract table" in docs/outputs.md) lists, per
file, the names it `requires` (each must be in every such file the smoke run wrote) and
the names it allows as `optional` (flow- or method-dependent); names are fnmatch patterns
(`param_*`). Both directions are checked: every documented required name exists, and
every name written is documented, so nothing a reader can rely on is undocumented.
Names: yaml/json keys as dotted paths to depth 2 (`derived.t_c`); parquet columns as
`col:<name>` and the `granflow` metadata's keys as `meta:<key>`; NetCDF `var:`, `attr:`,
`dim:`.
"""
from __future__ import annotations

import fnmatch
import json
import re
from pathlib import Path

import netCDF4
import pyarrow.parquet as pq
import pytest
import yaml

from conftest import ROOT

pytestmark = pytest.mark.workflow
DOC = ROOT / "docs" / "outputs.md"
FILES = ("case.yaml", "run.yaml", "thermo.parquet", "particles.parquet", "profiles.nc",
         "dataset.nc", "metrics.json", "predictions.nc")


def contract() -> dict:
    text = DOC.read_text()
    m = re.search(r"^## Contract table.*?^```yaml\n(.*?)^```", text, re.S | re.M)
    assert m, f"{DOC}: no ```yaml block under '## Contract table'"
    table = yaml.safe_load(m.group(1))
    assert set(table) == set(FILES), f"{DOC}: contract table files {sorted(table)}"
    return table


def dotted(doc: dict, depth: int = 2, pre: str = "") -> set[str]:
    out = set()
    for k, v in doc.items():
        out.add(pre + str(k))
        if isinstance(v, dict) and depth > 1:
            out |= dotted(v, depth - 1, f"{pre}{k}.")
    return out


def names(path: Path) -> set[str]:
    """Every name the file holds, spelled as in the contract table."""
    if path.suffix == ".yaml":
        return dotted(yaml.safe_load(path.read_text()))
    if path.suffix == ".json":
        return dotted(json.loads(path.read_text()))
    if path.suffix == ".parquet":
        schema = pq.read_schema(path)
        meta = json.loads((schema.metadata or {}).get(b"granflow", b"{}"))
        return {f"col:{c}" for c in schema.names} | {f"meta:{k}" for k in meta}
    with netCDF4.Dataset(path) as nc:
        return ({f"var:{v}" for v in nc.variables} | {f"attr:{a}" for a in nc.ncattrs()}
                | {f"dim:{d}" for d in nc.dimensions})


def outputs(results: Path, name: str) -> list[Path]:
    if name == "dataset.nc":
        return [results / "dataset" / name]
    if name in ("metrics.json", "predictions.nc"):
        return [results / "model" / name]
    return sorted((results / "runs").glob(f"*/*/{name}"))


@pytest.fixture(scope="module")
def results(smoke_run):
    return smoke_run / "results"


def test_contract_table_parses_and_names_are_unique():
    for name, entry in contract().items():
        assert set(entry) <= {"required", "optional"}, (name, set(entry))
        listed = list(entry.get("required", [])) + list(entry.get("optional", []))
        assert len(listed) == len(set(listed)), f"{name}: a name listed twice"


@pytest.mark.parametrize("name", FILES)
def test_outputs_hold_every_documented_name_and_nothing_undocumented(results, name):
    entry = contract()[name]
    required, optional = entry.get("required", []), entry.get("optional", [])
    paths = outputs(results, name)
    assert paths and all(p.is_file() for p in paths), f"no {name} in {results}"
    seen: set[str] = set()
    for path in paths:
        have = names(path)
        seen |= have
        missing = [r for r in required if not fnmatch.filter(have, r)]
        assert missing == [], f"{path.relative_to(results)}: documented but not written: {missing}"
    undocumented = sorted(n for n in seen
                          if not any(fnmatch.fnmatchcase(n, p) for p in (*required, *optional)))
    assert undocumented == [], f"{name}: written but not in docs/outputs.md: {undocumented}"
