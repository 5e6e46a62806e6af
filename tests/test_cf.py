"""CF-1.11 on profiles.nc, dataset.nc and predictions.nc of the shared real smoke run (granflow.io.cf).

The IOOS compliance checker's cf:1.11 suite (PyPI compliance-checker) must report no
error on any of the three, and no warning but one: it asks the bounds of a *scalar*
time coordinate for two dimensions, while CF 7.1 gives a scalar coordinate's bounds
one (nv). The attributes are also checked against independent facts: the time bounds
are the first and last snapshot of particles.parquet, every units string parses in
UDUNITS-2 (cf_units), one spelling per quantity across the files.
"""
from __future__ import annotations

import json

import netCDF4
import numpy as np
import pandas as pd
import pytest
import xarray as xr

pytestmark = [pytest.mark.workflow,
              pytest.mark.filterwarnings("ignore:The ioos_sos checker is deprecated:DeprecationWarning")]

SCALAR_BOUNDS_WARNING = "Boundary variable time_bnds specified by time should have at least two dimensions"


@pytest.fixture(scope="module")
def results(smoke_run):
    """results/ of the shared smoke run (conftest.smoke_run)."""
    return smoke_run / "results"


def cf_failures(path, tmp_path) -> dict[str, list[str]]:
    """{priority: [messages]} of every failed cf:1.11 check of `path`."""
    from compliance_checker.runner import CheckSuite, ComplianceChecker

    CheckSuite().load_all_available_checkers()
    out = tmp_path / f"{path.stem}.cc.json"
    ComplianceChecker.run_checker(str(path), ["cf:1.11"], 0, "normal", output_filename=str(out),
                                  output_format="json")
    report = json.loads(out.read_text())["cf:1.11"]
    failed = {}
    for pr in ("high_priorities", "medium_priorities", "low_priorities"):
        failed[pr] = [f"{it['name']}: {m}" for it in report[pr] if it["value"][0] < it["value"][1]
                      for m in (it["msgs"] or ["(no message)"])]
    return failed


def the_files(results):
    case = sorted((results / "runs").glob("*/*/profiles.nc"))[0]
    return {"profiles": case, "dataset": results / "dataset" / "dataset.nc",
            "predictions": results / "model" / "predictions.nc"}


@pytest.mark.parametrize("which", ["profiles", "dataset", "predictions"])
def test_cf_checker_finds_no_error(results, tmp_path, which):
    path = the_files(results)[which]
    failed = cf_failures(path, tmp_path)
    assert failed["high_priorities"] == [], f"{path}: CF errors {failed['high_priorities']}"
    warnings = [m for m in failed["medium_priorities"] if SCALAR_BOUNDS_WARNING not in m]
    assert warnings == [], f"{path}: CF warnings {warnings}"


def test_checker_catches_what_cf_forbids(results, tmp_path):
    """The same profiles with a _FillValue on z and CF's `Conventions` dropped: the checker objects."""
    with xr.open_dataset(the_files(results)["profiles"], decode_times=False) as ds:
        bad = ds.load()
    bad.attrs.pop("Conventions")
    bad["z"].attrs["units"] = "metres per grain"
    path = tmp_path / "bad.nc"
    bad.to_netcdf(path, encoding={"z": {"_FillValue": -1.0}})
    failed = cf_failures(path, tmp_path)
    assert failed["high_priorities"], "the checker passed a file with bad units on z"


def test_profiles_attributes_match_the_run(results):
    paths = the_files(results)
    with netCDF4.Dataset(paths["profiles"]) as nc:
        assert nc.getncattr("Conventions") == "CF-1.11"
        for key in ("title", "source", "history"):
            assert nc.getncattr(key).strip()
        assert "conventions" not in nc.ncattrs()
        z = nc["z"]
        assert "_FillValue" not in z.ncattrs() and "_FillValue" not in nc["time_bnds"].ncattrs()
        assert (z.standard_name, z.axis, z.positive, z.units) == ("height", "Z", "up", "m")
        for name in ("vx", "mu", "I", "p", "phi"):
            v = nc[name]
            assert v.ancillary_variables == f"{name}_sem" and v.cell_methods == "time: mean"
            assert nc[f"{name}_sem"].units == v.units
            assert nc[f"{name}_sem"].long_name.startswith(f"standard error of the mean of {name}")
        bounds = np.asarray(nc["time_bnds"][:], float)
        assert nc["time"].bounds == "time_bnds"
        assert abs(float(nc["time"][:]) - bounds.mean()) < 1e-12
    # the window is the first and last snapshot the coarse-graining read
    times = pd.read_parquet(paths["profiles"].parent / "particles.parquet", columns=["time"])["time"]
    np.testing.assert_allclose(bounds, [times.min(), times.max()], rtol=1e-12)


def test_units_one_spelling_udunits(results):
    import cf_units

    spelled: dict[str, set[str]] = {}
    for path in the_files(results).values():
        with netCDF4.Dataset(path) as nc:
            for name, var in nc.variables.items():
                if "units" in var.ncattrs():
                    cf_units.Unit(var.units)  # raises on a string UDUNITS-2 does not parse
                    spelled.setdefault(name.removesuffix("_sem"), set()).add(var.units)
    assert spelled["rho"] == {"kg m-3"} and spelled["vx"] == {"m s-1"} and spelled["T"] == {"m2 s-2"}
    assert {k: v for k, v in spelled.items() if len(v) > 1} == {}
    with netCDF4.Dataset(the_files(results)["dataset"]) as nc:
        assert len(nc["time"][:]) == nc.dimensions["case"].size
        assert nc["I"].ancillary_variables == "I_sem" and nc["I"].cell_methods == "time: mean"
