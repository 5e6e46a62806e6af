"""granflow predict: kinematics from predicted I, against independent computations."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch
import xarray as xr
from test_dataset import RULES, write_sweep

from granflow.cli import predict as gp_cli
from granflow.closure import predict as gp
from granflow.closure import train as gt
from granflow.dataset import build as gd

torch.set_num_threads(1)
SMALL = {"modes": 4, "width": 8, "n_layers": 1, "epochs": 10, "batch_size": 4, "mlp_epochs": 10,
         "mlp_hidden": [8], "inference_repeats": 1, "lr": 5e-3}


def test_decay_length_band_width_and_kinematics_closed_forms():
    lam = 1.7e-3
    z = np.linspace(0, 0.02, 401)
    gd_ = 3.0 * np.exp(z / lam)
    assert gp.decay_length(gd_, z, z < 0.01) == pytest.approx(lam, rel=1e-10)
    assert gp.decay_length(gd_, z, z < 1e-4) is None  # fewer than 4 points
    # exp(-|z - z0| / lam) on a wide domain: integral / max = 2 lam (trapezoid error O(h^2))
    band = np.exp(-np.abs(z - 0.01) / lam)
    assert gp.band_width(band, z) == pytest.approx(2 * lam * (1 - math.exp(-0.01 / lam)), rel=1e-3)
    # constant I and p: gamma_dot = I sqrt(p/rho)/d, vx linear from vx0
    I, p, d, rho = 0.02, 150.0, 1e-3, 2500.0
    gdot, vx = gp.kinematics(np.full(z.size, I), np.full(z.size, p), z, d, rho, 0.01)
    np.testing.assert_allclose(gdot, I * math.sqrt(p / rho) / d, rtol=1e-12)
    np.testing.assert_allclose(vx, 0.01 + I * math.sqrt(p / rho) / d * z, rtol=1e-12)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("predict")
    profs, yamls = write_sweep(tmp / "runs")
    ds = gd.build_dataset(profs, yamls, {"n_xi": 32, "wall_layer_d": 2.0, "split": RULES, "seed": 0})
    ds.to_netcdf(tmp / "dataset.nc")
    model, metrics, history = gt.train(ds, {**SMALL, "extra_tasks": []})
    gt.save(model, metrics, history, tmp / "model")
    return tmp, ds, profs


def test_predict_writes_kinematics_of_every_model(trained):
    tmp, ds, profs = trained
    out = tmp / "pred"
    assert gp_cli.main([str(tmp / "model" / "model.pt"), str(tmp / "dataset.nc"), "-o", str(out),
                    "--splits", "test_interp", "test_extrap"]) == 0
    res = json.loads((out / "predict_metrics.json").read_text())
    split = ds["split"].values.astype(str)
    names = ds["case_name"].values.astype(str)[np.isin(split, ["test_interp", "test_extrap"])]
    assert sorted(res["cases"]) == sorted(names)
    models = {"fno", "mlp", "mu_I", "mu_I_couette", "ngf_bc", "ngf_v"}
    assert set(res["summary"]) == models
    assert (out / "velocity_profiles.png").stat().st_size > 0
    for name in names:
        o = xr.load_dataset(out / (name.replace("/", "__") + ".nc"))
        c = int(np.flatnonzero(ds["case_name"].values.astype(str) == name)[0])
        z, p = ds["z_xi"].values[c], ds["p"].values[c]
        d, rho = float(ds["d_ref"].values[c]), float(ds["param_rho_p"].values[c])
        vx_dem = ds["vx"].values[c]
        for m in models:
            gdot = np.nan_to_num(o[f"I_{m}"].values * np.sqrt(p / rho) / d)
            vx = vx_dem[0] + np.concatenate([[0], np.cumsum(0.5 * (gdot[1:] + gdot[:-1]) * np.diff(z))])
            np.testing.assert_allclose(o[f"vx_{m}"].values, vx, rtol=1e-10, atol=1e-12)
        # the velocity closure of NGF reproduces the DEM's velocity difference across the profile
        U = res["cases"][name]["U"]
        assert abs(o["vx_ngf_v"].values[-1] - vx_dem[-1]) < 1e-3 * U
        err = np.abs(o["vx_fno"].values - vx_dem).max() / U
        assert res["cases"][name]["vx_err_max"]["fno"] == pytest.approx(err, rel=1e-9)


def test_predict_from_profiles_equals_predict_from_dataset(trained, tmp_path):
    tmp, ds, profs = trained
    model = str(tmp / "model" / "model.pt")
    gp_cli.main([model, *profs[:2], "-o", str(tmp_path / "a")])
    gp_cli.main([model, str(tmp / "dataset.nc"), "-o", str(tmp_path / "b")])
    a = json.loads((tmp_path / "a" / "predict_metrics.json").read_text())["cases"]
    b = json.loads((tmp_path / "b" / "predict_metrics.json").read_text())["cases"]
    assert len(a) == 2
    for name in a:
        for m, v in a[name]["vx_err_max"].items():
            assert v == pytest.approx(b[name]["vx_err_max"][m], rel=1e-6), (name, m)


def test_predict_bad_input_is_one_line(trained, tmp_path, capsys):
    from granflow import cli
    tmp, _, _ = trained
    rc = cli.main(["predict", str(tmp / "nope.pt"), str(tmp / "dataset.nc"), "-o", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.pt" in err[0]


def test_hybrid_model_predicts_as_trained(trained, tmp_path):
    """A `stress_ngf` model.pt rebuilds its NGF channel from the stored ngf_bc fit: the FNO
    and MLP of `granflow predict` equal the predictions made at training time."""
    tmp, ds, profs = trained
    model, metrics, history = gt.train(ds, {**SMALL, "direction": "stress_ngf", "extra_tasks": []})
    gt.save(model, metrics, history, tmp_path / "model")
    ck = gp.load(tmp_path / "model" / "model.pt")
    out = gp.predict_log10_I(ds, ck)
    for name in ("fno", "mlp"):
        want = history["predictions"][f"log10_I_{name}"].values
        ok = np.isfinite(want)
        np.testing.assert_allclose(out[name][ok], want[ok], atol=1e-5)
    # named by --hybrid, `granflow predict` adds the hybrid's FNO and MLP as fno_stress_ngf, ...
    # (a file merely lying beside model.pt, not listed in it, is not opened)
    both = tmp_path / "both"
    both.mkdir()
    shutil.copy(tmp / "model" / "model.pt", both / "model.pt")
    shutil.copy(tmp_path / "model" / "model.pt", both / "model_stress_ngf.pt")
    assert gp_cli.main([str(both / "model.pt"), str(tmp / "dataset.nc"), "-o", str(tmp_path / "q"),
                    "--splits", "test_interp"]) == 0
    res = json.loads((tmp_path / "q" / "predict_metrics.json").read_text())
    assert "fno_stress_ngf" not in res["summary"]
    assert gp_cli.main([str(both / "model.pt"), str(tmp / "dataset.nc"), "-o", str(tmp_path / "p"),
                    "--splits", "test_interp", "--hybrid", str(both / "model_stress_ngf.pt")]) == 0
    res = json.loads((tmp_path / "p" / "predict_metrics.json").read_text())
    assert {"fno", "fno_stress_ngf", "mlp_stress_ngf", "ngf_bc"} <= set(res["summary"])
    name = next(iter(res["cases"]))
    c = int(np.flatnonzero(ds["case_name"].values.astype(str) == name)[0])
    o = xr.load_dataset(tmp_path / "p" / (name.replace("/", "__") + ".nc"))
    ok = np.isfinite(out["fno"][c])
    np.testing.assert_allclose(o["I_fno_stress_ngf"].values[ok], 10.0 ** out["fno"][c][ok], rtol=1e-9)
