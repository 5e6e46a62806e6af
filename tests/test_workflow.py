"""The whole workflow, end to end, on the smoke sweep; failures as a user sees them."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr
import yaml

from conftest import ROOT, snakemake, tiny_config

pytestmark = pytest.mark.workflow


@pytest.fixture(scope="module")
def smoke(smoke_run):
    """The shared session run of config/smoke.yaml (conftest.smoke_run)."""
    return smoke_run


def test_smoke_outputs_follow_the_contract(smoke):
    cfg = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    runs = sorted((smoke / "results" / "runs").glob("*/*/case.yaml"))
    assert len(runs) == sum(np.prod([len(v) for v in s.get("vary", {}).values()])
                            for s in cfg["studies"])
    for case_yaml in runs:
        folder = case_yaml.parent
        for name in ("in.lmp", "log.lammps", "thermo.parquet", "particles.parquet",
                     "profiles.nc", "profiles.png", "run.yaml"):
            assert (folder / name).exists(), folder / name
        assert not (folder / "particles.bin").exists()  # temp(): removed after parsing
        with xr.open_dataset(folder / "profiles.nc") as ds:
            assert float(ds.attrs["mass_error"]) < 1e-10
            for var in ("phi", "rho", "vx", "sigma_zz", "p", "mu", "I", "gamma_dot", "T"):
                assert var in ds and f"{var}_sem" in ds, var
                assert not np.isinf(ds[var].values).any(), var
    with xr.open_dataset(smoke / "results" / "dataset" / "dataset.nc") as ds:
        assert ds.sizes["case"] == len(runs)
        assert set(np.unique(ds["split"].values)) >= {"train"}
    metrics = json.loads((smoke / "results" / "model" / "metrics.json").read_text())
    assert metrics["fno"]["n_params"] > 0 and metrics["fno"]["train_seconds"] > 0
    assert set(metrics["metrics"]) >= {"train", "test_interp"}
    import pandas as pd
    checks = pd.read_csv(smoke / "results" / "reports" / "physics_checks.csv")
    assert len(checks) == len(runs) and (checks["mass_error"] < 1e-10).all()
    for bench in ("simulate", "parse", "coarse_grain"):
        assert len(list((smoke / "results" / "benchmarks" / bench).glob("*/*.tsv"))) == len(runs)


def test_second_run_has_nothing_to_do(smoke):
    proc = snakemake(smoke, ROOT / "config" / "smoke.yaml", "-n")
    assert "Nothing to be done" in proc.stdout + proc.stderr


def _planned(proc) -> dict[str, int]:
    """The job counts of a dry run's "Job stats" table."""
    lines = (proc.stdout + proc.stderr).splitlines()
    start = lines.index("Job stats:") + 3   # the header and its rule
    jobs = {}
    for line in lines[start:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            break
        jobs[parts[0]] = int(parts[1])
    return jobs


@pytest.mark.parametrize("change, reruns_simulation", [
    ({"width_d": 1.3, "lateral_cell_d": 2.0}, False),   # read by the coarse-graining only
    ({"stress": "contact"}, True),                      # the dump's columns depend on it
])
def test_a_coarse_graining_setting_reruns_only_what_reads_it(smoke, tmp_path, change,
                                                             reruns_simulation):
    cfg = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    cfg["coarse_grain"] = {**(cfg.get("coarse_grain") or {}), **change}
    path = tmp_path / "changed.yaml"
    path.write_text(yaml.safe_dump(cfg))
    jobs = _planned(snakemake(smoke, path, "-n"))   # a dry run: the smoke run is unchanged
    n_runs = len(list((smoke / "results" / "runs").glob("*/*/case.yaml")))
    assert sum(n for rule, n in jobs.items() if rule.startswith("coarse_grain")) >= n_runs, jobs
    simulation = {rule for rule in jobs if rule in ("case_yaml", "parse")
                  or rule.startswith("simulate")}
    assert bool(simulation) == reruns_simulation, jobs


def test_report_holds_every_figure(smoke):
    snakemake(smoke, ROOT / "config" / "smoke.yaml", "--report", str(smoke / "report.zip"))
    import zipfile
    names = zipfile.ZipFile(smoke / "report.zip").namelist()
    assert sum(n.endswith("profiles.png") for n in names) >= 1
    assert any(n.endswith("mu_I.png") for n in names)


def test_bad_config_fails_before_any_job(tmp_path):
    cfg = tiny_config()
    cfg["studies"][2]["base"]["tehta"] = 20
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    proc = snakemake(tmp_path, path, check=False)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "tehta" in out and "'chute'" in out
    assert not (tmp_path / "results").exists()


def test_failing_case_names_case_and_cause(tmp_path, lmp_available):
    cfg = tiny_config(steps_per_collision=2, unsafe_allow_large_dt=True)
    cfg["studies"] = [s for s in cfg["studies"] if s["name"] == "gravity_shear"]
    path = tmp_path / "unstable.yaml"
    path.write_text(yaml.safe_dump(cfg))
    target = "results/runs/gravity_shear/seed~1/run.yaml"
    proc = snakemake(tmp_path, path, target, check=False)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "case gravity_shear/seed~1: " in out
    # t_c/2 is refused by the integration check before the flow runs (granflow.lammps.collision)
    assert "case gravity_shear/seed~1: integration check failed: dt = t_c/2" in out
    folder = tmp_path / "results" / "runs" / "gravity_shear" / "seed~1"
    assert not (folder / "run.yaml").exists() and not (folder / "particles.bin").exists()


def test_checks_report_only_the_cases_they_are_given(smoke, tmp_path):
    # a case folder left over from an earlier sweep is not a case of this config
    import shutil

    import pandas as pd

    from granflow.cli import checks as checks_cli
    runs = tmp_path / "runs"
    shutil.copytree(smoke / "results" / "runs", runs)
    cases = sorted(runs.glob("*/*/case.yaml"))
    shutil.copytree(cases[0].parent, runs / "old_study" / "x~1_seed~1")
    assert checks_cli.main([str(runs), "-o", str(tmp_path / "all.csv")]) == 0
    assert checks_cli.main([str(runs), "-o", str(tmp_path / "mine.csv"), "--cases", *map(str, cases)]) == 0
    assert len(pd.read_csv(tmp_path / "all.csv")) == len(cases) + 1
    assert len(pd.read_csv(tmp_path / "mine.csv")) == len(cases)


def test_chute_starts_down_slope_on_bagnold_profile(smoke):
    """After prepare, a chute's grains are set on v = v_s (1 - s^1.5) over the bed as it is
    then (s: depth over the current thickness, in [0, 1]): the mean flowing vx is v_s times
    the mean of 1 - s^1.5: 0.6 for grains spread evenly in depth, as the smoke chutes' lattice
    still is after its 0.02 s of prepare (measured 0.58). With the nominal height h in place
    of the current thickness, a bed still settling from its lattice, up to 2.6 h tall,
    started with its lower part thrown up-slope (smoke: 0.29; a study chute: mean vx < 0)."""
    for case in sorted((smoke / "results" / "runs" / "chute").iterdir()):
        v_s = yaml.safe_load((case / "case.yaml").read_text())["derived"]["bagnold_guess"]["v_surface"]
        th = pd.read_parquet(case / "thermo.parquet")
        first = th[th["phase"] == "steady"].sort_values("step", kind="stable").iloc[0]
        assert 0.45 < first["vx_flow"] / v_s < 0.75, (case.name, first["vx_flow"], v_s)


def test_solver_rules_fit_on_training_folds_and_solve_to_the_momentum_balance(smoke):
    """rules solve_fit, solve_train(_lofo), solve: no fold trains on a flow it scores, and
    every solved profile obeys its flow's momentum balance and wall law (numbers the
    balance fixes, recomputed here from the case's parameters and the closure's record)."""
    from granflow.config.case import Case
    from granflow.rheology import mu_of_I
    from granflow.solver.spec import FlowSpec

    res = smoke / "results"
    doc = json.loads((res / "solve" / "solve_metrics.json").read_text())
    assert set(doc["folds"]) == {"all", "lofo_gravity_shear", "lofo_chute", "lofo_bidisperse_shear"}
    for fold, rec in doc["folds"].items():
        flows = {n.split("/")[0] for n in rec["training_cases"]}
        assert rec["training_cases"] and "vertical_chute" not in flows, fold
        if fold != "all":
            assert fold[len("lofo_"):].replace("bidisperse_shear", "bidisperse") not in flows, fold
    assert len(list((res / "solve" / "fits" / "all").glob("learned_*.pt"))) == doc["folds"]["all"]["members"] == 3
    # the vertical chute, never trained, is scored from parameters alone with the full fold
    assert "vertical_chute" in doc["per_flow"]["lofo"]
    assert doc["per_flow"]["lofo"]["vertical_chute"]["ngf"]["n_cases"] >= 1
    for group in ("held_out", "lofo"):
        for flow, cov in doc["ensemble"][group].items():
            assert cov["vx"]["n_points"] > 0 and 0.0 <= cov["vx"]["coverage"] <= 1.0, (group, flow)
    closures = json.loads((res / "solve" / "fits" / "all" / "closures.json").read_text())["closures"]
    checked = set()
    for name, row in doc["per_case"].items():
        spec = FlowSpec.from_case(Case.from_yaml(res / "runs" / name / "case.yaml"))
        path = res / "solve" / f"{name}.nc"
        for closure in ("local", "ngf"):
            if "error" in row["closures"][closure]:
                continue
            with xr.open_dataset(path, group=closure) as ds:
                f = {k: ds[k].values for k in ("z", "p", "tau", "mu", "I", "gamma_dot", "phi", "vx",
                                               "sigma_xz")}
                prm = json.loads(ds.attrs["closure_params"])
            c = prm["normal_ratio"]
            loaded = f["p"] > 0   # a free surface has p = 0 (mu there is tan(theta) / c)
            assert np.allclose(f["mu"][loaded], f["tau"][loaded] / f["p"][loaded], rtol=1e-9), (name, closure)
            if spec.plate:
                assert np.ptp(f["tau"]) <= 1e-9 * f["tau"].max(), (name, closure)   # tau uniform
                rg = spec.rho_p * spec.g
                overburden = rg * np.trapezoid(f["phi"], f["z"]) if spec.flow != "couette" else 0.0
                assert f["p"][-1] == pytest.approx(c * spec.P, rel=1e-9)
                assert f["p"][0] == pytest.approx(c * (spec.P + overburden), rel=1e-6), (name, closure)
                # the plate moves at V: the bulk's vx at the plate plus the wall law's slip there
                wall, kind = prm["wall"], spec.walls[1]
                cw = wall["slip_coef"][kind] if kind else 0.0
                if wall["slip_law"] == "navier":
                    slip = cw * spec.d_mean * abs(f["gamma_dot"][-1])
                else:
                    slip = cw * np.sqrt(f["p"][-1] / spec.rho_p) * max(f["mu"][-1] - prm["mu_s"], 0.0)
                assert f["vx"][-1] + slip == pytest.approx(spec.V, rel=1e-5), (name, closure)
                checked.add(("plate", closure))
            if spec.flow == "chute":   # tau / s_zz = tan(theta) at every height
                assert np.allclose(f["mu"][:-1], np.tan(np.radians(spec.theta)) / c, rtol=1e-9)
                assert f["p"][-1] == pytest.approx(0.0, abs=1e-9 * f["p"][0])
                checked.add(("chute", closure))
            if spec.flow == "vertical_chute":   # the wall-to-wall shear stress is odd about mid-channel
                assert np.allclose(f["sigma_xz"], -f["sigma_xz"][::-1], atol=1e-9 * np.abs(f["sigma_xz"]).max())
                checked.add(("vertical_chute", closure))
            if closure == "local" and prm.get("law") == "jop":   # the local law holds where it flows
                j = closures["local"]
                flowing = f["I"] > 1e-9   # a bed below mu_s everywhere does not flow at all
                if not flowing.any():
                    continue
                assert np.allclose(f["mu"][flowing], mu_of_I(f["I"][flowing], j["mu_s"], j["mu_2"], j["I_0"]),
                                   rtol=1e-6), name
                checked.add(("local_law", spec.flow))
        comp = json.loads((res / "solve" / f"{name}.comparison.json").read_text())
        assert comp["split"] == row["split"] and comp["closures"]["ngf"].get("n_points", 1) > 0
        assert (res / "solve" / f"{name}.png").stat().st_size > 0
    assert {("plate", "ngf"), ("chute", "ngf"), ("vertical_chute", "ngf"), ("local_law", "couette"),
            ("local_law", "gravity_shear")} <= checked, checked
    page = (res / "index.html").read_text()
    assert "Steady solver from parameters alone" in page
    assert all(f'src="solve/{n}.png"' in page for n in doc["per_case"])
