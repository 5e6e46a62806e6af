"""Fitting the closure: the operator (FNO, MLP) by Adam on the masked relative L2, and the
physics baselines, on a set of training cases; predictions for every case.

Loss: masked relative L2 per case and output channel, ||m (y_hat - y)|| / ||m y||, in the
output's own units, averaged over cases and channels (Li et al. 2021); ``loss_min_snr``
masks targets the DEM does not resolve (granflow.closure.data.resolved).
Determinism: torch.manual_seed(seed), numpy seed, torch.use_deterministic_algorithms,
torch.set_num_threads(num_threads); the batch order comes from a seeded generator.
"""

from __future__ import annotations

import copy
import math
import sys
import time

import numpy as np
import torch
import xarray as xr

from granflow.closure import baselines as bl
from granflow.closure import hybrid as ch
from granflow.closure.data import Normaliser, field, resolved, stack
from granflow.closure.fno import FNO1d


def masked_rel_l2(pred: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over (case, channel) of ||m (pred - y)|| / ||m y||."""
    num = torch.sqrt(torch.sum(mask * (pred - y) ** 2, dim=-1))
    den = torch.sqrt(torch.sum(mask * y ** 2, dim=-1)).clamp_min(1e-12)
    valid = mask.sum(dim=-1) > 0
    return (num / den)[valid].mean()


def set_determinism(seed: int, num_threads: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(max(1, int(num_threads)))


def fit_operator(model: torch.nn.Module, x: np.ndarray, y: np.ndarray, m: np.ndarray,
                 y_norm: Normaliser, cfg: dict, *, epochs: int, val: tuple | None = None):
    """Adam + schedule on the masked relative L2. Returns (model, history)."""
    xt = torch.tensor(x, dtype=torch.float32)
    yt = torch.tensor(np.nan_to_num(y), dtype=torch.float32)
    mt = torch.tensor(m, dtype=torch.float32)
    ym = torch.tensor(y_norm.mean, dtype=torch.float32)[None, :, None]
    ys = torch.tensor(y_norm.std, dtype=torch.float32)[None, :, None]
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    if cfg["scheduler"] == "cosine":
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1))
    elif cfg["scheduler"] == "step":
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg["step_size"] or max(epochs // 4, 1),
                                                gamma=cfg["gamma"])
    else:
        sched = None
    gen = torch.Generator().manual_seed(int(cfg["seed"]))
    n = xt.shape[0]
    bs = min(int(cfg["batch_size"]), n)
    if val is not None:
        xv = torch.tensor(val[0], dtype=torch.float32)
        yv = torch.tensor(np.nan_to_num(val[1]), dtype=torch.float32)
        mv = torch.tensor(val[2], dtype=torch.float32)
    hist = {"epoch": [], "train_loss": [], "val_loss": [], "lr": []}
    best, best_state = math.inf, None
    for ep in range(epochs):
        model.train()
        perm = torch.randperm(n, generator=gen)
        tot = 0.0
        for s in range(0, n, bs):
            b = perm[s:s + bs]
            opt.zero_grad()
            loss = masked_rel_l2(model(xt[b]) * ys + ym, yt[b], mt[b])
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(b)
        hist["epoch"].append(ep)
        hist["train_loss"].append(tot / n)
        hist["lr"].append(opt.param_groups[0]["lr"])
        if sched is not None:
            sched.step()
        vl = math.nan
        if val is not None:
            model.eval()
            with torch.no_grad():
                vl = float(masked_rel_l2(model(xv) * ys + ym, yv, mv))
            if cfg["select_best"] and vl < best:
                best, best_state = vl, copy.deepcopy(model.state_dict())
        hist["val_loss"].append(vl)
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return model, hist


def predict(model, x_norm: np.ndarray, y_norm: Normaliser) -> np.ndarray:
    with torch.no_grad():
        out = model(torch.tensor(x_norm, dtype=torch.float32)).double().numpy()
    return y_norm.decode(out)


def fit_baselines(ds: xr.Dataset, cfg: dict, tr: np.ndarray) -> tuple[dict, dict]:
    """Fit the physics baselines on the training cases ``tr`` (bool over case) and predict
    every case: (a) ``mu_I_couette``, (b) ``mu_I`` (granflow.closure.baselines), and for a log10_I
    output (c) ``ngf_bc`` and ``ngf_v`` (granflow.closure.ngf: mu_s, b from (a), A fitted on train
    per closure). Returns ({name: (case, C, xi)}, {name: fit})."""
    from granflow.closure import ngf

    I_true, mu, y = field(ds, "I"), field(ds, "mu"), field(ds, "log10_I")
    flows = np.asarray(ds["flow"].values).astype(str) if "flow" in ds else np.array([""] * tr.size)
    tr_b = tr.copy()
    if cfg["mu_I_fit_flows"]:
        tr_b &= np.isin(flows, list(cfg["mu_I_fit_flows"]))
        if not tr_b.any():
            raise ValueError(f"train.mu_I_fit_flows={cfg['mu_I_fit_flows']} selects no training case")
    fits = bl.fit_local_laws(mu, I_true, y, flows, tr, tr_b=tr_b, fit_min_I=cfg["mu_I_fit_min_I"],
                             calib_flows=tuple(cfg["mu_I_calib_flows"]))
    phi_fit = bl.fit_phi_I(field(ds, "phi")[tr], I_true[tr])
    fits["phi_I"] = phi_fit
    preds = {name: np.stack([bl.local_law_predict(mu, I_true, o, fits[name], phi_fit)
                             for o in cfg["outputs"]], axis=1)
             for name in bl.LOCAL_LAWS if "skipped" not in fits[name]}
    need = ("z_xi", "p", "vx", "d_ref", "param_rho_p", "flow")
    if "skipped" in fits["mu_I_couette"]:
        print(f"WARNING: baselines mu_I_couette, ngf_bc, ngf_v skipped: {fits['mu_I_couette']['skipped']}",
              file=sys.stderr)
    elif cfg["ngf"] and cfg["outputs"] == ["log10_I"] and all(v in ds for v in need):
        I_floor = float(ds.attrs.get("I_floor", 1e-6))
        a = fits["mu_I_couette"]
        cases = ngf.profile_inputs(ds)
        cases_tr = [cases[i] for i in np.flatnonzero(tr)]
        for name, closure in (("ngf_bc", "bc"), ("ngf_v", "velocity")):
            fA = ngf.fit_A(cases_tr, y[tr], mu_s=a["mu_s"], b=a["b"], closure=closure, I_floor=I_floor)
            fits[name] = {**fA, "mu_s": a["mu_s"], "b": a["b"], "I_floor": I_floor}
            I = ngf.predict_cases(cases, mu_s=a["mu_s"], b=a["b"], A=fA["A"], closure=closure)
            preds[name] = ngf.log10_clipped(I, I_floor)[:, None, :]
    return preds, fits


def fit_predict(ds: xr.Dataset, cfg: dict, tr: np.ndarray, *, va: np.ndarray | None = None,
                with_mlp: bool = True) -> dict:
    """Fit normalisers, FNO (+ MLP) and the local mu(I) baseline on the cases ``tr``;
    predict every case. ``cfg`` must be resolved. Returns a dict of models, predictions
    (case, C, xi), fits, histories and the FNO training time. A hybrid task (an NGF input
    channel, granflow.closure.hybrid) fits the baselines first and wraps both nets as
    residuals of NGF."""
    set_determinism(cfg["seed"], cfg["num_threads"])
    hyb = ch.ngf_channel(cfg["inputs"])
    if hyb is not None:  # hybrid task: NGF fitted on ``tr`` first, its solution an input channel
        bpreds, fits = fit_baselines(ds, cfg, tr)
        if hyb not in bpreds:
            raise ValueError(f"input {ch.CHANNEL[hyb]!r} needs the {hyb} baseline (train.ngf, "
                             f"couette training cases, log10_I output)")
        ds = ch.with_ngf_channel(ds, hyb, bpreds[hyb][:, 0])
    x_raw, y = stack(ds, cfg["inputs"]), stack(ds, cfg["outputs"])
    keep = np.isfinite(y) & resolved(ds, cfg["outputs"], cfg["loss_min_snr"])
    x_norm, y_norm = Normaliser.fit(x_raw[tr]), Normaliser.fit(np.where(keep, y, np.nan)[tr])
    x = np.nan_to_num(x_norm.encode(x_raw)).astype(np.float32)
    m = keep.astype(np.float32)
    cin, cout = len(cfg["inputs"]), len(cfg["outputs"])
    val = (x[va], y[va], m[va]) if va is not None and va.any() else None

    torch.manual_seed(cfg["seed"])
    model = FNO1d(cin, cout, modes=cfg["modes"], width=cfg["width"], n_layers=cfg["n_layers"],
                  padding=cfg["padding"])
    model = ch.wrap(model, cfg["inputs"], x_norm, y_norm)
    t0 = time.perf_counter()
    model, hist = fit_operator(model, x[tr], y[tr], m[tr], y_norm, cfg, epochs=cfg["epochs"], val=val)
    train_seconds = time.perf_counter() - t0
    out = {"x": x, "y": y, "x_norm": x_norm, "y_norm": y_norm, "model": model, "hist": hist,
           "train_seconds": train_seconds, "preds": {"fno": predict(model, x, y_norm)}}
    if with_mlp:
        torch.manual_seed(cfg["seed"])
        mlp = ch.wrap(bl.PointwiseMLP(cin, cout, tuple(cfg["mlp_hidden"])), cfg["inputs"], x_norm, y_norm)
        mlp, hist_mlp = fit_operator(mlp, x[tr], y[tr], m[tr], y_norm, cfg,
                                     epochs=cfg["mlp_epochs"] or cfg["epochs"], val=val)
        out.update(mlp=mlp, hist_mlp=hist_mlp)
        out["preds"]["mlp"] = predict(mlp, x, y_norm)
    if hyb is None:
        bpreds, fits = fit_baselines(ds, cfg, tr)
    out["preds"].update(bpreds)
    out["preds"]["mean"] = np.broadcast_to(bl.mean_profile(y[tr]), y.shape).copy()
    out["fits"] = fits
    return out


