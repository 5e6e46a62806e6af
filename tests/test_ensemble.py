"""granflow.dataset.ensemble on real tiny runs: one couette point with 3 seeds, through Snakemake."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import xarray as xr
import yaml

from granflow.analysis.stationarity import case_steady
from granflow.dataset import ensemble
from granflow.errors import InputError

from conftest import ROOT, tiny_config

pytestmark = pytest.mark.workflow
POINTS = ("couette/V~0.1", "couette/V~0.2")


@pytest.fixture(scope="module")
def seeds3(tmp_path_factory, lmp_available):
    """couette V = 0.1 and 0.2, seeds 1-3 (6 tiny LAMMPS runs) up to the dataset."""
    work = tmp_path_factory.mktemp("seeds3")
    cfg = tiny_config()
    cfg["studies"] = [{"name": "couette", "flow": "couette", "base": {"P": 200},
                       "vary": {"V": [0.1, 0.2]}, "seeds": [1, 2, 3]}]
    cfg["results"] = "results"
    cfg["coarse_grain"] = {"n_blocks": 2}
    cfg["dataset"] = {"n_xi": 12, "wall_layer_d": 1.0}
    path = work / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    cmd = [str(ROOT / ".venv" / "bin" / "snakemake"), "--snakefile", str(ROOT / "Snakefile"),
           "--directory", str(work), "--configfile", str(path), "--cores", "2",
           "results/dataset/dataset.nc"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return work / "results"


def test_point_names():
    assert ensemble.point_of("couette/V~0.1_P~100_seed~2") == "couette/V~0.1_P~100"
    assert ensemble.point_of("chute/seed~1") == "chute/base"
    assert ensemble.seed_of("couette/V~0.1_seed~12") == "12"
    pts = ensemble.points(["a/V~1_seed~1", "a/V~1_seed~2", "a/V~2_seed~1"])
    assert pts == {"a/V~1": ["a/V~1_seed~1", "a/V~1_seed~2"]}
    with pytest.raises(InputError, match="no `_seed~<s>` part"):
        ensemble.point_of("couette/V~0.1")


def test_ensemble_mean_and_sem_of_real_seeds(seeds3):
    for point in POINTS:
        folder = seeds3 / "ensembles" / point
        ens = xr.load_dataset(folder / "profiles.nc")
        doc = yaml.safe_load((folder / "case.yaml").read_text())
        runs = [seeds3 / "runs" / f"{point}_seed~{s}" for s in (1, 2, 3)]
        verdicts = [case_steady(r)["verdict"] for r in runs]
        pooled = [r for r, v in zip(runs, verdicts) if v == "steady"] or runs
        assert doc["members"] == [f"{point}_seed~{r.name[-1]}" for r in pooled]
        assert ens.attrs["n_seeds"] == doc["n_seeds"] == len(pooled)
        assert json.loads(ens.attrs["members"]) == doc["members"]
        assert "seed" not in doc["parameters"] and doc["case"] == point
        # independent: xarray's own linear interpolation onto the ensemble grid
        members = [xr.load_dataset(r / "profiles.nc").interp(z=ens["z"]) for r in pooled]
        s = len(members)
        for name in ("vx", "sigma_xz", "phi", "p"):
            x = np.stack([m[name].values for m in members])
            e = np.stack([m[f"{name}_sem"].values for m in members])
            ok = np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(e), axis=0)
            assert ok.sum() > 10
            np.testing.assert_allclose(ens[name].values[ok], x[:, ok].mean(axis=0), rtol=1e-9,
                                       atol=1e-12 * np.abs(x[:, ok]).max())
            if s > 1:
                sd = x[:, ok].std(axis=0, ddof=1)
                sem = np.sqrt(np.maximum(sd**2, (e[:, ok] ** 2).mean(axis=0)) / s)
                np.testing.assert_allclose(ens[f"{name}_seed_sd"].values[ok], sd, rtol=1e-9,
                                           atol=1e-12 * np.abs(x[:, ok]).max())
                np.testing.assert_allclose(ens[f"{name}_sem"].values[ok], sem, rtol=1e-9,
                                           atol=1e-12 * np.abs(x[:, ok]).max())
                # the pooled error bar is never below a single run's averaged SEM / sqrt(S)
                assert np.all(ens[f"{name}_sem"].values[ok] >=
                              np.sqrt((e[:, ok] ** 2).mean(axis=0) / s) * (1 - 1e-12))
        # profiles.nc records the autocorrelation time of its SEM blocks
        for m in pooled:
            a = xr.open_dataset(m / "profiles.nc").attrs
            assert a["statistical_inefficiency"] >= 1 and a["n_eff"] == pytest.approx(
                a["n_snapshots"] / a["statistical_inefficiency"])
            assert a["block_tau"] == pytest.approx(a["n_eff"] / a["n_blocks"])


def test_dataset_uses_the_ensembles(seeds3):
    ds = xr.load_dataset(seeds3 / "dataset" / "dataset.nc")
    names = list(ds["case_name"].values.astype(str))
    assert sorted(names) == sorted(POINTS)  # one case per point, no member left beside it
    for point in POINTS:
        doc = yaml.safe_load((seeds3 / "ensembles" / point / "case.yaml").read_text())
        assert int(ds["n_seeds"].values[names.index(point)]) == doc["n_seeds"]
        assert str(ds["steady_verdict"].values[names.index(point)]) == doc["steady"]["verdict"]


def test_replace_members_names_a_missing_member(tmp_path):
    for name in ("a/V~1_seed~1", "a/V~1_seed~2"):
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "case.yaml").write_text(yaml.safe_dump(
            {"case": name, "study": "a", "flow": "couette", "seed": int(name[-1]),
             "parameters": {}, "derived": {}}))
    ens = tmp_path / "ensembles" / "a" / "V~1"
    ens.mkdir(parents=True)
    point = {"case": "a/V~1", "study": "a", "flow": "couette", "parameters": {}, "derived": {}}
    (ens / "case.yaml").write_text(yaml.safe_dump({**point,
                                                   "members": ["a/V~1_seed~1", "a/V~1_seed~3"]}))
    cases = [str(tmp_path / n / "case.yaml") for n in ("a/V~1_seed~1", "a/V~1_seed~2")]
    profs = [c.replace("case.yaml", "profiles.nc") for c in cases]
    with pytest.raises(InputError, match=r"member\(s\) \['a/V~1_seed~3'\] are not among"):
        ensemble.replace_members(profs, cases, [str(ens / "profiles.nc")])
    (ens / "case.yaml").write_text(yaml.safe_dump({**point,
                                                   "members": ["a/V~1_seed~1", "a/V~1_seed~2"]}))
    p, c, b = ensemble.replace_members(profs, cases, [str(ens / "profiles.nc")], ["w1", "w2"])
    assert p == [str(ens / "profiles.nc")] and c == [str(ens / "case.yaml")] and b == [["w1", "w2"]]
