"""FNO, baselines and training: each checked against an independent computation."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch
from test_dataset import RULES, TRUE, mu_law, write_sweep

from granflow.cli import train as gt_cli
from granflow.closure import baselines as bl
from granflow.closure import train as gt
from granflow.closure.fno import FNO1d, SpectralConv1d, count_parameters
from granflow.dataset import build as gd

torch.set_num_threads(2)


# ----------------------------------------------------------------------------- mu(I) fit
def test_mu_I_fit_recovers_parameters_noise_free():
    I = np.logspace(-4, 0, 60)
    fit = bl.fit_mu_I(mu_law(I), I, p0=(0.38, 0.64, 0.279))
    for k in ("mu_s", "mu_2", "I_0"):
        assert fit[k] == pytest.approx(TRUE[k], rel=1e-6)


def test_mu_I_fit_recovers_parameters_within_uncertainty_noisy():
    rng = np.random.default_rng(1)
    I = np.logspace(-4, 0, 400)
    hits = 0
    for _ in range(5):
        mu = mu_law(I) + 0.01 * rng.standard_normal(I.size)
        fit = bl.fit_mu_I(mu, I)
        hits += all(abs(fit[k] - TRUE[k]) < 3 * fit[f"{k}_err"] for k in TRUE)
        assert 0 < fit["mu_s_err"] < 0.01 and fit["rms"] == pytest.approx(0.01, rel=0.15)
    assert hits >= 4  # 3 sigma on 3 parameters: almost always


def test_mu_I_inversion_and_floor():
    I = np.logspace(-3, -0.5, 20)
    np.testing.assert_allclose(bl.I_of_mu(mu_law(I), **TRUE, I_floor=1e-6), I, rtol=1e-10)
    below = bl.I_of_mu(np.array([0.1, TRUE["mu_s"]]), **TRUE, I_floor=1e-5)
    np.testing.assert_array_equal(below, [1e-5, 1e-5])
    phi = bl.fit_phi_I(0.6 - 0.2 * I, I)
    assert phi["phi_0"] == pytest.approx(0.6) and phi["b"] == pytest.approx(0.2)


# ----------------------------------------------------------------------------- FNO
def test_spectral_conv_equals_direct_dft():
    torch.manual_seed(0)
    cin, cout, modes, n = 3, 4, 5, 24
    layer = SpectralConv1d(cin, cout, modes).double()
    x = torch.randn(2, cin, n, dtype=torch.float64)
    got = layer(x).detach().numpy()
    w = layer.weight.detach().numpy()
    R = w[..., 0] + 1j * w[..., 1]                       # (cin, cout, modes)
    xn = x.numpy()
    nn_ = np.arange(n)
    want = np.zeros((2, cout, n))
    for k in range(modes):
        e = np.exp(-2j * np.pi * k * nn_ / n)
        ck = (xn * e).sum(-1) / n                         # (B, cin), forward-normalised DFT
        wk = np.einsum("bi,io->bo", ck, R[:, :, k])      # (B, cout)
        basis = np.exp(2j * np.pi * k * nn_ / n)
        # Hermitian reconstruction of a real signal: DC counted once (real part), others twice
        term = wk.real[..., None] * np.ones(n) if k == 0 else 2 * (wk[..., None] * basis).real
        want += term
    np.testing.assert_allclose(got, want, atol=1e-10, rtol=1e-6)


def test_parameter_count():
    m = FNO1d(4, 1, modes=8, width=16, n_layers=3, padding=0.25)
    lift = (4 * 32 + 32) + (32 * 16 + 16)
    spec = 3 * 16 * 16 * 8 * 2
    skip = 3 * (16 * 16 + 16)
    proj = (16 * 32 + 32) + (32 * 1 + 1)
    assert count_parameters(m) == m.n_params() == lift + spec + skip + proj


def test_fno_resolution_consistent():
    torch.manual_seed(0)
    model = FNO1d(2, 1, modes=8, width=16, n_layers=3, padding=0.25).double().eval()

    def inp(n):
        xi = (np.arange(n) + 0.5) / n
        f = np.sin(2 * np.pi * xi) + 0.5 * np.cos(np.pi * xi)
        return torch.tensor(np.stack([f, xi])[None])

    with torch.no_grad():
        y1 = model(inp(64))[0, 0].numpy()
        y2 = model(inp(128))[0, 0].numpy()
    y2c = 0.5 * (y2[0::2] + y2[1::2])  # fine cells pairwise onto the coarse cell centres
    inner = slice(4, -4)  # the two-cell average is second-order off only where curvature is high
    rel = np.linalg.norm(y2c[inner] - y1[inner]) / np.linalg.norm(y1[inner])
    assert rel < 0.02, rel


def _smoothing_task(n_samples, n=64, seed=0):
    """u random smooth; v = Gaussian smoothing (sigma 0.08) of u on [0,1], non-periodic."""
    rng = np.random.default_rng(seed)
    xi = (np.arange(n) + 0.5) / n
    K = np.exp(-0.5 * ((xi[:, None] - xi[None]) / 0.08) ** 2)
    K /= K.sum(1, keepdims=True)
    u = np.zeros((n_samples, n))
    for k in range(1, 6):
        u += (rng.standard_normal((n_samples, 1)) * np.sin(np.pi * k * xi)
              + rng.standard_normal((n_samples, 1)) * np.cos(np.pi * k * xi)) / k
    v = u @ K.T + 2.0
    x = np.stack([u, np.broadcast_to(xi, u.shape)], axis=1).astype(np.float32)
    return x, v[:, None, :]


def test_fno_learns_nonlocal_operator_and_beats_pointwise_mlp():
    x, y = _smoothing_task(64)
    xt, yt = _smoothing_task(40, seed=1)
    cfg = gt.resolve_config({"lr": 1e-2, "batch_size": 32, "seed": 0, "weight_decay": 0.0})
    norm = gt.Normaliser.fit(y)
    gt.set_determinism(0, 2)
    m = np.ones_like(y, dtype=np.float32)
    t0 = time.perf_counter()
    fno, _ = gt.fit_operator(FNO1d(2, 1, modes=8, width=16, n_layers=2, padding=0.25),
                             x, y, m, norm, cfg, epochs=80)
    t_fno = time.perf_counter() - t0
    mlp, _ = gt.fit_operator(bl.PointwiseMLP(2, 1, (64, 64)), x, y, m, norm, cfg, epochs=80)
    e_fno = gt.zone_metrics(gt.predict(fno, xt, norm)[:, 0], yt[:, 0], np.ones_like(yt[:, 0]))["rel_l2"]
    e_mlp = gt.zone_metrics(gt.predict(mlp, xt, norm)[:, 0], yt[:, 0], np.ones_like(yt[:, 0]))["rel_l2"]
    print(f"smoothing operator: FNO rel L2 {e_fno:.4f} ({t_fno:.1f} s), pointwise MLP {e_mlp:.4f}")
    assert e_fno < 0.02   # measured 0.0136 (1.4 s on 2 cores)
    assert e_fno < 0.2 * e_mlp  # the MLP cannot see neighbours: measured 0.072


# ----------------------------------------------------------------------------- train
SMALL = {"modes": 6, "width": 12, "n_layers": 2, "epochs": 25, "batch_size": 4, "mlp_epochs": 25,
         "mlp_hidden": [16], "inference_repeats": 2, "lr": 5e-3}


@pytest.fixture(scope="module")
def synthetic_dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    profs, yamls = write_sweep(tmp)
    bench = [p.replace("profiles.nc", "bench.tsv") for p in profs]
    ds = gd.build_dataset(profs, yamls, {"n_xi": 32, "wall_layer_d": 2.0, "split": RULES, "seed": 0},
                          benchmark_paths=bench)
    fine = gd.build_dataset(profs, yamls, {"n_xi": 64, "wall_layer_d": 2.0, "split": RULES, "seed": 0})
    return ds, fine


def test_train_is_deterministic(synthetic_dataset):
    ds, _ = synthetic_dataset
    _, m1, _ = gt.train(ds, SMALL)
    _, m2, _ = gt.train(ds, SMALL)
    for s, per in m1["metrics"].items():
        for o, models in per.items():
            for name, v in models.items():
                for k, a in v.items():
                    b = m2["metrics"][s][o][name][k]
                    if a is None:
                        assert b is None
                    else:
                        assert b == pytest.approx(a, abs=1e-6, rel=1e-6), (s, o, name, k)


def test_train_metrics_and_outputs(synthetic_dataset, tmp_path):
    ds, fine = synthetic_dataset
    model, metrics, history = gt.train(ds, SMALL, fine_dataset=fine)
    met = metrics["metrics"]
    assert set(met) >= {"train", "test_interp", "test_extrap"}
    ti = met["test_interp"]["log10_I"]
    assert set(ti) == {"fno", "mu_I", "mu_I_couette", "ngf_bc", "ngf_v", "mlp", "mean"}
    for k in ("rel_l2", "rmse", "rmse_creeping", "rmse_flowing"):
        assert k in ti["fno"]
    # the local law fitted in mu on train (I > 1e-3), the start of baseline (b), follows the
    # synthetic law in the flowing range; mu_2 and I_0 are correlated when train has I <~ 0.4
    # only, so compare the curve
    b = metrics["baselines"]["mu_I"]
    start = b["start_fit_in_mu"]
    Ig = np.logspace(-1.5, -0.5, 20)
    dev = np.abs(bl.mu_of_I(Ig, start["mu_s"], start["mu_2"], start["I_0"]) - mu_law(Ig)).max()
    assert dev < 0.02, (start, dev)  # measured 0.011: the creeping tail (I > 1e-3, mu < mu_s) pulls mu_s down
    # (b) is fitted in log10 I: on train it beats the mu-space fit with its own best floor
    tr = ds["split"].values.astype(str) == "train"
    mu_tr, y_tr = gt.field(ds, "mu")[tr], gt.field(ds, "log10_I")[tr]
    L = bl.law_log10_I(mu_tr, "jop", start, -np.inf, b["ceil"])
    sse_start = np.nansum((bl.law_log10_I(mu_tr, "jop", start, bl.fit_floor(L, y_tr), b["ceil"]) - y_tr) ** 2)
    assert b["sse"] <= sse_start + 1e-9 and b["sse"] < 0.8 * sse_start, (b["sse"], sse_start)
    # (a), the linear law calibrated on the couette training cases: close to the synthetic
    # law over the couette range of I
    a = metrics["baselines"]["mu_I_couette"]
    cou = tr & (ds["flow"].values.astype(str) == "couette")
    Ic = gt.field(ds, "I")[cou]
    Ic = Ic[np.isfinite(Ic) & (Ic > 1e-3)]
    assert np.abs(a["mu_s"] + a["b"] * Ic - mu_law(Ic)).max() < 0.01, a
    assert set(metrics["information"]) >= {"fno", "mlp", "mu_I", "mu_I_couette", "ngf_bc", "ngf_v"}
    # mean-profile baseline: exactly the train nanmean
    y = gt.stack(ds, ["log10_I"])
    np.testing.assert_allclose(history["predictions"]["log10_I_mean"].values[0], np.nanmean(y[tr, 0], 0))
    assert metrics["fno"]["n_params"] == model.n_params()
    sp = metrics["fno"]["speedup_vs_dem"]["median"]
    assert sp == pytest.approx(12.5 / metrics["fno"]["inference_seconds_per_profile"], rel=1e-9)
    assert metrics["resolution"]["n_xi_fine"] == 64
    r = metrics["resolution"]["rel_l2_ratio_fine_over_coarse"]["train"]["log10_I"]
    assert 0.5 < r < 2.0
    gt.save(model, metrics, history, tmp_path / "model", ds)
    for f in ("model.pt", "metrics.json", "predictions.nc", "mu_I.png", "predictions.png", "training.png"):
        assert (tmp_path / "model" / f).stat().st_size > 0
    json.loads((tmp_path / "model" / "metrics.json").read_text())
    loaded, ck = gt.load_model(tmp_path / "model" / "model.pt")
    x = gt.prepare_inputs(ds, metrics["config"], gt.Normaliser(**ck["normalisers"]["inputs"]))
    pred = gt.predict(loaded, x, gt.Normaliser(**ck["normalisers"]["outputs"]))
    np.testing.assert_allclose(pred[:, 0], history["predictions"]["log10_I_fno"].values, atol=1e-6)


def test_forward_direction_and_cli(synthetic_dataset, tmp_path):
    ds, _ = synthetic_dataset
    path = tmp_path / "dataset.nc"
    ds.to_netcdf(path)
    cfg = tmp_path / "train.json"
    cfg.write_text(json.dumps({**SMALL, "direction": "forward", "epochs": 5, "mlp_epochs": 5}))
    assert gt_cli.main([str(path), "-o", str(tmp_path / "m"), "--config", str(cfg)]) == 0
    met = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert met["task"]["inputs"] == ["log10_I", "phi", "xi"] and met["task"]["outputs"] == ["mu"]
    # forward local mu(I) on the flowing points of train is the fitted law itself: small error
    assert met["metrics"]["train"]["mu"]["mu_I"]["rmse_flowing"] < 0.01
    with pytest.raises(ValueError, match="unknown train config"):
        gt.resolve_config({"epoch": 3})


def test_unresolved_targets_are_left_out_of_the_loss(synthetic_dataset):
    # loss_min_snr: targets with I < snr * I_sem do not enter the loss or the normaliser, so
    # garbage there changes nothing; they still count in the metrics
    ds, _ = synthetic_dataset
    d = ds.copy(deep=True)
    I = d["I"].values
    sem = 0.01 * np.abs(I)
    sem[:, :6] = 2.0 * np.abs(I[:, :6])  # SNR 0.5 in the 6 lowest points of every case
    d["I_sem"] = (("case", "xi"), sem)
    mask = gt.resolved(d, ["log10_I"], 1.0)
    assert mask.shape == (d.sizes["case"], 1, d.sizes["xi"])
    assert not mask[:, 0, :6].any() and mask[:, 0, 6:].all()
    assert gt.resolved(d, ["log10_I"], 0.0).all() and gt.resolved(d, ["mu"], 1.0).all()
    bad = d.copy(deep=True)
    y = bad["log10_I"].values.copy()
    y[:, :6] += 3.0
    bad["log10_I"] = (("case", "xi"), y)
    cfg = {**SMALL, "loss_min_snr": 1.0, "epochs": 60}
    _, m1, h1 = gt.train(d, cfg)
    _, m2, h2 = gt.train(bad, cfg)
    np.testing.assert_allclose(h2["predictions"]["log10_I_fno"].values,
                               h1["predictions"]["log10_I_fno"].values, atol=1e-6)
    np.testing.assert_allclose(h2["predictions"]["log10_I_mlp"].values,
                               h1["predictions"]["log10_I_mlp"].values, atol=1e-6)
    # ... while the metrics see the garbage (3 decades on 6 of 32 points)
    r1 = m1["metrics"]["train"]["log10_I"]["fno"]["rmse"]
    r2 = m2["metrics"]["train"]["log10_I"]["fno"]["rmse"]
    assert r2 > r1 + 0.4  # measured 0.55 -> 1.04
    # without the mask the garbage is learnt
    _, m3, h3 = gt.train(bad, {**cfg, "loss_min_snr": 0.0})
    assert np.abs(h3["predictions"]["log10_I_fno"].values - h1["predictions"]["log10_I_fno"].values).max() > 0.3
    # the resolved creeping metric counts only the resolved points
    z = m1["metrics"]["train"]["log10_I"]["fno"]
    assert z["n_points_creeping_resolved"] <= z["n_points_creeping"]


def test_baselines_on_the_dataset(synthetic_dataset):
    ds, _ = synthetic_dataset
    split, flows = ds["split"].values.astype(str), ds["flow"].values.astype(str)
    cfg = gt.resolve_config({})
    preds, fits = gt.fit_baselines(ds, cfg, split == "train")
    assert set(preds) == {"mu_I_couette", "mu_I", "ngf_bc", "ngf_v"}
    # NGF-bc is given the DEM's I at both ends: it returns them there
    y = gt.field(ds, "log10_I")
    for j in (0, -1):
        ok = np.isfinite(y[:, j])
        np.testing.assert_allclose(preds["ngf_bc"][ok, 0, j], y[ok, j], atol=1e-9)
    # NGF's mu_s and b are those of law (a)
    assert fits["ngf_bc"]["mu_s"] == fits["mu_I_couette"]["mu_s"] and fits["ngf_v"]["b"] == fits["mu_I_couette"]["b"]
    # without a couette training case, law (a) and NGF are skipped (said so), (b) still runs
    preds, fits = gt.fit_baselines(ds, cfg, (split == "train") & (flows != "couette"))
    assert "skipped" in fits["mu_I_couette"] and set(preds) == {"mu_I"}


def test_hybrid_with_zero_residual_is_ngf_bc(synthetic_dataset):
    """The NGF channel of `stress_ngf` is ngf_bc's own solution (A fitted on train), and a
    hybrid whose residual net is zero (its initial state) predicts exactly that solution."""
    from granflow.closure import hybrid as ch
    ds, _ = synthetic_dataset
    split = ds["split"].values.astype(str)
    cfg = gt.resolve_config({**SMALL, "direction": "stress_ngf", "extra_tasks": []})
    res = gt.fit_predict(ds, cfg, split == "train")
    ngf = res["preds"]["ngf_bc"][:, 0]
    plain, _ = gt.fit_baselines(ds, gt.resolve_config({**SMALL, "direction": "stress"}), split == "train")
    np.testing.assert_array_equal(ngf, plain["ngf_bc"][:, 0])  # same fit, same train-only A
    k = cfg["inputs"].index("ngf_bc_log10_I")
    np.testing.assert_allclose(res["x_norm"].decode(res["x"])[:, k], np.nan_to_num(ngf, nan=res["x_norm"].mean[k]),
                               atol=1e-5)
    for net in (FNO1d(len(cfg["inputs"]), 1, modes=4, width=8, n_layers=2),
                bl.PointwiseMLP(len(cfg["inputs"]), 1, (8,))):
        zero = ch.wrap(net, cfg["inputs"], res["x_norm"], res["y_norm"])
        p = gt.predict(zero, res["x"], res["y_norm"])[:, 0]
        ok = np.isfinite(ngf)
        assert ok.sum() > 100
        np.testing.assert_allclose(p[ok], ngf[ok], atol=2e-5)  # float32 rounding only


def test_hybrid_fit_lowers_training_loss_below_ngf(synthetic_dataset):
    """A real small fit of the hybrid FNO starts at NGF's training loss and ends below it."""
    ds, _ = synthetic_dataset
    split = ds["split"].values.astype(str)
    tr = split == "train"
    cfg = gt.resolve_config({**SMALL, "direction": "stress_ngf", "epochs": 60, "batch_size": 64,
                             "extra_tasks": []})
    res = gt.fit_predict(ds, cfg, tr, with_mlp=False)
    y = gt.field(ds, "log10_I")[tr]
    m = torch.tensor(np.isfinite(y), dtype=torch.float32)
    yt = torch.tensor(np.nan_to_num(y))

    def loss(p):
        return float(gt.masked_rel_l2(torch.tensor(np.nan_to_num(p[tr, 0])), yt, m))

    l_ngf, l_fno = loss(res["preds"]["ngf_bc"]), loss(res["preds"]["fno"])
    # one full batch per epoch: the first epoch's loss is the zero-residual model's, NGF's own
    assert res["hist"]["train_loss"][0] == pytest.approx(l_ngf, rel=1e-4)
    assert l_fno < 0.9 * l_ngf, (l_fno, l_ngf)
