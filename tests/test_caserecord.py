"""The case record (granflow.config.case): case.yaml round trip, refusals naming file and key,
and the facts copied from it (and from run.yaml) into parquet metadata and NetCDF attributes."""
from __future__ import annotations

import dataclasses
import json
import re
import subprocess

import netCDF4
import pyarrow.parquet as pq
import pytest
import yaml

from granflow import cli
from granflow.config import sweep
from granflow.config.case import REQUIRED, Case
from granflow.errors import InputError
from granflow.lammps import runner as lammps

from conftest import tiny_config


def run_cli(capsys, *argv) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


@pytest.fixture(scope="module")
def cases():
    """Every flow's tiny case, and a polydisperse one (its derived e_n has a `lightest` pair)."""
    poly = tiny_config(polydispersity=0.2)
    poly["studies"] = poly["studies"][:1]  # monodisperse flows only (bidisperse refuses it)
    return sweep.expand(tiny_config()) + sweep.expand(poly)


def test_round_trip_equal_and_derived_stored_not_recomputed(cases, tmp_path):
    for case in cases:
        path = tmp_path / case.name / "case.yaml"
        case.to_yaml(path)
        back = Case.from_yaml(path)
        assert back == case, case.name
        assert back.to_yaml_dict() == case.to_yaml_dict()
        # the derived block written is sweep.derive of the parameters (computed once, in expand)
        assert back.derived == sweep.derive(case.flow, case.parameters)
        # the file's format: keys in the documented order
        assert list(yaml.safe_load(path.read_text())) == [
            "case", "study", "flow", "seed", "varied", "parameters", "derived", "coarse_grain"]
    # the record is read as written: a derived value edited in the file is what a reader gets
    doc = cases[0].to_yaml_dict()
    doc["derived"]["dt"] = 1.25e-7
    path = tmp_path / "edited.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    assert Case.from_yaml(path).derived["dt"] == 1.25e-7


def test_ensemble_record_round_trip(cases, tmp_path):
    """An ensemble's record (granflow.dataset.ensemble): no seed, its pooled seeds in `extra`."""
    first = cases[0]
    ens = dataclasses.replace(
        first, name="couette/base", seed=None,
        parameters={k: v for k, v in first.parameters.items() if k != "seed"},
        extra={"n_seeds": 2, "seeds": ["1", "2"], "members": ["couette/seed~1", "couette/seed~2"],
               "steady": {"verdict": "steady", "reason": "2 steady seed(s) pooled",
                          "n_eff": 12.5, "tau_int_s": 0.01}})
    ens.to_yaml(tmp_path / "case.yaml")
    doc = yaml.safe_load((tmp_path / "case.yaml").read_text())
    assert "seed" not in doc and "seed" not in doc["parameters"]
    assert list(doc)[-4:] == ["n_seeds", "seeds", "members", "steady"]
    back = Case.from_yaml(tmp_path / "case.yaml")
    assert back == ens and back.seed is None and back.extra["members"] == ens.extra["members"]


@pytest.mark.parametrize("key", REQUIRED)
def test_a_missing_key_is_named_with_the_file(cases, tmp_path, key):
    doc = cases[1].to_yaml_dict()
    del doc[key]
    path = tmp_path / "run" / "case.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(InputError) as err:
        Case.from_yaml(path)
    assert str(err.value) == f"{path}: case.yaml lacks key(s) {key} (see docs/outputs.md)"


def test_every_reader_refuses_a_bad_case_yaml_in_one_line(cases, tmp_path, capsys):
    """simulate, parse, coarse-grain, checks and dataset all read case.yaml through the record:
    the same one-line message, exit code 2."""
    doc = cases[0].to_yaml_dict()
    del doc["derived"]
    folder = tmp_path / "runs" / "couette" / "seed~1"
    folder.mkdir(parents=True)
    bad = folder / "case.yaml"
    bad.write_text(yaml.safe_dump(doc, sort_keys=False))
    (folder / "profiles.nc").write_bytes(b"")  # never opened: the record is read first
    want = f"{bad}: case.yaml lacks key(s) derived"
    for argv in (["simulate", bad],
                 ["parse", tmp_path / "none.dump", "-o", tmp_path / "p.parquet", "--case", bad],
                 ["checks", tmp_path / "runs"],
                 ["dataset", folder / "profiles.nc", "--cases", bad, "-o", tmp_path / "d.nc"]):
        rc, err = run_cli(capsys, *argv)
        assert rc == 2 and want in err and len(err.strip().splitlines()) == 1, (argv, err)
    # missing, unreadable as YAML, not a mapping, a key of the wrong type
    with pytest.raises(InputError, match=re.escape(f"{tmp_path / 'no.yaml'}: no such file")):
        Case.from_yaml(tmp_path / "no.yaml")
    bad.write_text("case: [unclosed\n")
    with pytest.raises(InputError, match=re.escape(f"{bad}: line 2 column 1: not valid YAML")):
        Case.from_yaml(bad)
    bad.write_text("just a string\n")
    with pytest.raises(InputError, match=re.escape(f"{bad}: not a case.yaml")):
        Case.from_yaml(bad)
    doc = cases[0].to_yaml_dict()
    doc["parameters"] = [1, 2]
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=re.escape(f"{bad}: case.yaml key 'parameters' must be "
                                                   "a mapping, not list")):
        Case.from_yaml(bad)


def test_version_of_a_log_header():
    assert lammps.version("LAMMPS (29 Sep 2021 - Update 2)\nOMP_NUM_THREADS ...\n") == \
        "29 Sep 2021 - Update 2"
    assert lammps.version("no header\n") is None


def printed_version() -> str:
    """What this machine's lmp prints as its first line, `LAMMPS (<version>)` (read here
    with a regex of its own, not granflow.lammps.runner.version)."""
    out = subprocess.run([lammps.find_lmp(), "-log", "none"], input="", capture_output=True,
                         text=True, timeout=60).stdout
    first = out.splitlines()[0]
    assert first.startswith("LAMMPS (") and first.endswith(")"), first
    return first[len("LAMMPS ("):-1]


@pytest.mark.workflow
def test_lammps_version_is_that_of_the_lmp_that_ran(smoke_run):
    """run.yaml, particles.parquet's metadata and profiles.nc carry the version lmp printed;
    the other facts the parquet repeats are the case record's."""
    version = printed_version()
    runs = sorted((smoke_run / "results" / "runs").glob("*/*/run.yaml"))
    assert runs, "no run.yaml in the smoke run"
    for run in runs:
        folder = run.parent
        case = Case.from_yaml(folder / "case.yaml")
        assert yaml.safe_load(run.read_text())["lammps_version"] == version
        meta = json.loads(pq.read_schema(folder / "particles.parquet").metadata[b"granflow"])
        assert meta["lammps_version"] == version
        assert (meta["case"], meta["flow"], meta["dt"], meta["rho_p"], meta["gravity"]) == (
            case.name, case.flow, case.derived["dt"], case.parameters["rho_p"],
            case.derived["gravity"])
        with netCDF4.Dataset(folder / "profiles.nc") as nc:
            assert nc.getncattr("lammps_version") == version
            assert nc.getncattr("source").startswith(f"LAMMPS {version} DEM")
            assert nc.getncattr("case") == case.name
            assert nc.getncattr("derived_kn") == case.derived["kn"]
