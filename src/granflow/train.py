"""Fit the FNO closure and its baselines on dataset.nc; write model.pt, metrics.json, plots.

Task (config): ``inputs`` and ``outputs`` name fields of dataset.nc along (case, xi):
any data variable, ``xi`` (the coordinate as a channel), ``log10_<var>`` (log10 of a
positive variable), or a per-case variable (``H_d``, ``param_theta``...) broadcast along
xi. Default (``direction: inverse``): mu, p_star, phi, xi -> log10_I; ``direction:
forward``: log10_I, phi, xi -> mu. Explicit ``inputs``/``outputs`` override the direction.

Normalisers: per channel mean and std over the training split only (NaN ignored). NaN
inputs become 0 after normalising; NaN targets are masked out of the loss and metrics.

Loss: masked relative L2 per case and output channel, ||m (y_hat - y)|| / ||m y||, in the
output's own units (not normalised), averaged over cases and channels (Li et al. 2021).
``loss_min_snr`` > 0 also masks the targets the DEM does not resolve, |v| < loss_min_snr
v_sem (v = I for log10_I): deep in a creeping zone the time-averaged shear rate is below
its standard error, and an FNO fitted to those points learns their noise (training rel
L2 0.004 against 0.09 on test_interp, default sweep). They are left out of the output
normaliser too, and they still count in every metric.

Metrics per split and output (FNO and each baseline, same masks): ``rel_l2`` (mean over
cases of the per-case masked relative L2), ``rmse`` (all points), ``rmse_creeping`` (points
with the DEM's I < 1e-3) and ``rmse_flowing`` (I >= 1e-3), in the output's units
(decades for log10_I). ``rmse_creeping_resolved``: the creeping points where the DEM
resolves I at all, I_sem <= I / RESOLVED_SNR (SNR 2). Deep in a creeping layer the
time-averaged shear rate is below its own standard error (gravity_shear V = 0.2 of the
default sweep: 14 of 32 points have I_sem > I), so there the "truth" is noise that no
model can predict; the goal is still stated on the plain creeping zone, as asked.

Determinism: torch.manual_seed(seed), numpy seed, torch.use_deterministic_algorithms,
torch.set_num_threads(num_threads); the batch order comes from a seeded generator.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import xarray as xr

from granflow import baselines as bl
from granflow.fno import FNO1d, count_parameters

CREEP_I = 1e-3
RESOLVED_SNR = 2.0  # a creeping point counts as resolved when I >= RESOLVED_SNR * I_sem

DEFAULT_CONFIG = {
    "direction": "inverse",
    "inputs": None,          # None: from direction
    "outputs": None,
    "modes": 12,
    "width": 32,
    "n_layers": 4,
    "padding": 0.25,
    "epochs": 500,
    "lr": 3e-3,
    "scheduler": "cosine",   # cosine | step | none
    "step_size": None,       # step scheduler: epochs // 4 when None
    "gamma": 0.5,
    "batch_size": 8,
    "weight_decay": 1e-4,
    "seed": 0,
    "num_threads": 2,
    "select_best": True,     # keep the epoch with the lowest val loss, when val is not empty
    "mlp_hidden": [64, 64],
    "mlp_epochs": None,      # None: same as epochs
    "mu_I_fit_min_I": 1e-3,  # the fits in mu (law (a); the start of (b)) use train points with I above this
    "mu_I_fit_flows": None,  # fit baseline (b) only on training cases of these flows (None: all)
    "mu_I_calib_flows": ["couette"],  # baseline (a): the local law calibrated on these (homogeneous shear)
    "ngf": True,             # nonlocal granular fluidity baselines (log10_I outputs only)
    "extra_tasks": ["stress", "stress_v"],  # trained after the main task by `granflow train`
    "loss_min_snr": 0.0,     # > 0: leave target points with |v| < loss_min_snr * v_sem out of the loss
    "cv_folds": 0,           # 0: off; k >= 2: k-fold over training cases; "loco": leave one case out
    "cv_grid": {},           # {train key: [values]}: pick the combination with the best CV score
    "cv_metric": "rel_l2",   # rel_l2 (FNO CV rel L2) | goal (max of the CV ratios / goal ratios)
    "inference_repeats": 20,
}

TASKS = {
    "inverse": (["mu", "p_star", "phi", "xi"], ["log10_I"]),
    "forward": (["log10_I", "phi", "xi"], ["mu"]),
    # issue 13.2: what a continuum solver knows in a steady 1-D flow. `state` is today's
    # inverse task; `stress` adds the position in diameters and the DEM's I at both ends of
    # the profile (the information of NGF-bc); `stress_v` the velocity difference across
    # the profile instead (the information of NGF-velocity).
    "state": (["mu", "p_star", "phi", "xi"], ["log10_I"]),
    "stress": (["mu", "p_star", "z_d", "H_d", "bc_log10_I_lo", "bc_log10_I_hi"], ["log10_I"]),
    "stress_v": (["mu", "p_star", "z_d", "H_d", "log10_dv_star"], ["log10_I"]),
}
# which boundary information each model gets (metrics.json "information")
INFORMATION = {
    "mu_I_couette": "mu pointwise; law calibrated on couette training cases, floor on all training cases",
    "mu_I": "mu pointwise; law and floor fitted on all training cases in log10 I",
    "ngf_bc": "mu(z), p(z), d, rho_p of the profile + the DEM's I at both ends (z_xi[0], z_xi[-1])",
    "ngf_v": "mu(z), p(z), d, rho_p of the profile + dv = vx[-1] - vx[0] across the profile "
             "(DEM); driven end shot, zero flux at the other",
    "mean": "nothing (mean training profile)",
}


def resolve_config(cfg: dict | None) -> dict:
    cfg = dict(cfg or {})
    cfg = cfg.get("train", cfg)
    unknown = set(cfg) - set(DEFAULT_CONFIG)
    if unknown:
        raise ValueError(f"unknown train config key(s) {sorted(unknown)}; known: {sorted(DEFAULT_CONFIG)}")
    out = {**DEFAULT_CONFIG, **cfg}
    if out["direction"] not in TASKS:
        raise ValueError(f"train.direction must be one of {sorted(TASKS)}, got {out['direction']!r}")
    ins, outs = TASKS[out["direction"]]
    out["inputs"] = list(out["inputs"] or ins)
    out["outputs"] = list(out["outputs"] or outs)
    if out["scheduler"] not in ("cosine", "step", "none"):
        raise ValueError(f"train.scheduler must be cosine, step or none, got {out['scheduler']!r}")
    cv = out["cv_folds"]
    if not (cv == "loco" or (isinstance(cv, int) and (cv == 0 or cv >= 2))):
        raise ValueError(f"train.cv_folds must be 0, an integer >= 2 or 'loco', got {cv!r}")
    bad = set(out["cv_grid"] or {}) - (set(DEFAULT_CONFIG) - {"cv_folds", "cv_grid", "cv_metric"})
    if bad:
        raise ValueError(f"train.cv_grid names unknown or forbidden key(s) {sorted(bad)}")
    if out["cv_metric"] not in ("rel_l2", "goal"):
        raise ValueError(f"train.cv_metric must be rel_l2 or goal, got {out['cv_metric']!r}")
    return out


# ----------------------------------------------------------------------------- data
def field(ds: xr.Dataset, name: str) -> np.ndarray:
    """A (case, xi) float array for a field name (see module docstring)."""
    nc, nx = ds.sizes["case"], ds.sizes["xi"]
    if name == "xi":
        return np.broadcast_to(ds["xi"].values, (nc, nx)).astype(float).copy()
    if name == "z_d":  # height above the lower end of the profile, in diameters
        return (field(ds, "z_xi") - field(ds, "z_xi")[:, :1]) / field(ds, "d_ref")
    if name in ("bc_log10_I_lo", "bc_log10_I_hi"):  # the DEM's log10 I at one end, broadcast
        v = field(ds, "log10_I")[:, 0 if name.endswith("lo") else -1]
        return np.repeat(v[:, None], nx, axis=1)
    if name == "log10_dv_star":  # dv d / (H sqrt(<p>/rho_p)): the layer's mean I from its velocity
        from granflow.ngf import profile_inputs
        dv = np.array([c["dv"] for c in profile_inputs(ds)])
        z = field(ds, "z_xi")
        scale = (z[:, -1] - z[:, 0]) / ds["d_ref"].values * np.sqrt(
            np.nanmean(field(ds, "p"), axis=1) / ds["param_rho_p"].values)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(dv > 0, np.log10(np.where(dv > 0, dv, 1.0) / scale), np.nan)
        return np.repeat(v[:, None], nx, axis=1)
    if name in ds:
        v = ds[name]
        if v.dims == ("case", "xi"):
            return np.asarray(v.values, float)
        if v.dims == ("case",):
            return np.repeat(np.asarray(v.values, float)[:, None], nx, axis=1)
    if name.startswith("log10_") and name[6:] in ds:
        x = field(ds, name[6:])
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(x > 0, np.log10(np.where(x > 0, x, 1.0)), np.nan)
    raise ValueError(f"field {name!r} is not in the dataset (variables: {sorted(ds.data_vars)})")


def stack(ds: xr.Dataset, names: list[str]) -> np.ndarray:
    return np.stack([field(ds, n) for n in names], axis=1)  # (case, C, xi)


class Normaliser:
    """Per-channel affine map fitted on the training split: (x - mean) / std."""

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        self.mean, self.std = np.asarray(mean, float), np.asarray(std, float)

    @classmethod
    def fit(cls, x: np.ndarray) -> "Normaliser":
        mean = np.nanmean(x, axis=(0, 2))
        std = np.nanstd(x, axis=(0, 2))
        std = np.where(np.isfinite(std) & (std > 1e-12), std, 1.0)
        return cls(np.nan_to_num(mean), std)

    def encode(self, x):
        return (x - self.mean[None, :, None]) / self.std[None, :, None]

    def decode(self, x):
        return x * self.std[None, :, None] + self.mean[None, :, None]

    def state(self):
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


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


# ----------------------------------------------------------------------------- fitting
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


def resolved(ds: xr.Dataset, outputs: list[str], min_snr: float) -> np.ndarray:
    """(case, C, xi) mask: True where the DEM resolves the output's variable v (v of
    ``log10_v``), |v| >= min_snr * v_sem. All True when min_snr <= 0 or v has no ``_sem``."""
    nc, nx = ds.sizes["case"], ds.sizes["xi"]
    out = np.ones((nc, len(outputs), nx), bool)
    if min_snr <= 0:
        return out
    for j, o in enumerate(outputs):
        base = o[6:] if o.startswith("log10_") else o
        if base in ds and f"{base}_sem" in ds:
            v, sem = field(ds, base), field(ds, f"{base}_sem")
            with np.errstate(invalid="ignore"):
                out[:, j] = ~(np.abs(v) < min_snr * sem)
    return out


def prepare_inputs(ds, cfg, x_norm: Normaliser):
    x = stack(ds, cfg["inputs"])
    return np.nan_to_num(x_norm.encode(x)).astype(np.float32)


# ----------------------------------------------------------------------------- metrics
def zone_metrics(pred: np.ndarray, true: np.ndarray, I_true: np.ndarray,
                 I_sem: np.ndarray | None = None) -> dict:
    """rel_l2, rmse, rmse_creeping, rmse_flowing for (case, xi) arrays (NaN masked); with
    ``I_sem`` also rmse_creeping_resolved (creeping points with I >= RESOLVED_SNR I_sem)."""
    ok = np.isfinite(pred) & np.isfinite(true)
    out = {"n_cases": int(pred.shape[0])}
    if not ok.any():
        return {**out, "rel_l2": None, "rmse": None, "rmse_creeping": None, "rmse_flowing": None,
                "n_points_creeping": 0, "n_points_flowing": 0}
    e = np.where(ok, pred - true, 0.0)
    t = np.where(ok, true, 0.0)
    per = np.sqrt((e ** 2).sum(1)) / np.maximum(np.sqrt((t ** 2).sum(1)), 1e-12)
    out["rel_l2"] = float(np.mean(per[ok.any(1)]))
    out["rmse"] = float(np.sqrt(np.mean((pred - true)[ok] ** 2)))
    zones = [("creeping", I_true < CREEP_I), ("flowing", I_true >= CREEP_I)]
    if I_sem is not None:
        with np.errstate(invalid="ignore"):
            zones.append(("creeping_resolved", (I_true < CREEP_I) & (I_true >= RESOLVED_SNR * I_sem)))
    for zone, sel in zones:
        z = ok & sel & np.isfinite(I_true)
        out[f"n_points_{zone}"] = int(z.sum())
        out[f"rmse_{zone}"] = float(np.sqrt(np.mean((pred - true)[z] ** 2))) if z.any() else None
    return out


def split_metrics(preds: dict, true: np.ndarray, I_true: np.ndarray, split: np.ndarray,
                  outputs: list[str], I_sem: np.ndarray | None = None) -> dict:
    """{split: {output: {model: zone_metrics}}} for every split present."""
    res = {}
    for s in ("train", "val", "test_interp", "test_extrap"):
        sel = split == s
        if not sel.any():
            continue
        sem = None if I_sem is None else I_sem[sel]
        res[s] = {o: {name: zone_metrics(p[sel, j], true[sel, j], I_true[sel], sem)
                      for name, p in preds.items()} for j, o in enumerate(outputs)}
    return res


# ----------------------------------------------------------------------------- train
def fit_baselines(ds: xr.Dataset, cfg: dict, tr: np.ndarray) -> tuple[dict, dict]:
    """Fit the physics baselines on the training cases ``tr`` (bool over case) and predict
    every case: (a) ``mu_I_couette``, (b) ``mu_I`` (granflow.baselines), and for a log10_I
    output (c) ``ngf_bc`` and ``ngf_v`` (granflow.ngf: mu_s, b from (a), A fitted on train
    per closure). Returns ({name: (case, C, xi)}, {name: fit})."""
    from granflow import ngf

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
                             for o in cfg["outputs"]], axis=1) for name in bl.LOCAL_LAWS}
    need = ("z_xi", "p", "vx", "d_ref", "param_rho_p", "flow")
    if cfg["ngf"] and cfg["outputs"] == ["log10_I"] and all(v in ds for v in need):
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
    (case, C, xi), fits, histories and the FNO training time."""
    set_determinism(cfg["seed"], cfg["num_threads"])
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
    t0 = time.perf_counter()
    model, hist = fit_operator(model, x[tr], y[tr], m[tr], y_norm, cfg, epochs=cfg["epochs"], val=val)
    train_seconds = time.perf_counter() - t0
    out = {"x": x, "y": y, "x_norm": x_norm, "y_norm": y_norm, "model": model, "hist": hist,
           "train_seconds": train_seconds, "preds": {"fno": predict(model, x, y_norm)}}
    if with_mlp:
        torch.manual_seed(cfg["seed"])
        mlp = bl.PointwiseMLP(cin, cout, tuple(cfg["mlp_hidden"]))
        mlp, hist_mlp = fit_operator(mlp, x[tr], y[tr], m[tr], y_norm, cfg,
                                     epochs=cfg["mlp_epochs"] or cfg["epochs"], val=val)
        out.update(mlp=mlp, hist_mlp=hist_mlp)
        out["preds"]["mlp"] = predict(mlp, x, y_norm)
    bpreds, fits = fit_baselines(ds, cfg, tr)
    out["preds"].update(bpreds)
    out["preds"]["mean"] = np.broadcast_to(bl.mean_profile(y[tr]), y.shape).copy()
    out["fits"] = fits
    return out


def cv_folds(ds: xr.Dataset, tr: np.ndarray, folds) -> list[np.ndarray]:
    """Held-out case indices per fold, over the training cases only.

    ``folds == "loco"``: one training case per fold. An integer k: the training cases,
    sorted by (study, case), are dealt round-robin into k folds, so each fold mixes studies.
    """
    idx = np.flatnonzero(tr)
    if folds == "loco":
        return [np.array([i]) for i in idx]
    k = int(folds)
    if k < 2 or k > idx.size:
        raise ValueError(f"cv_folds={k} needs 2 <= k <= {idx.size} (the number of training cases)")
    study = np.asarray(ds["study"].values).astype(str) if "study" in ds else np.array([""] * tr.size)
    order = sorted(idx, key=lambda i: (study[i], i))
    return [np.array(sorted(order[f::k])) for f in range(k)]


def cross_validate(ds: xr.Dataset, cfg: dict | None = None, *, folds=None,
                   with_mlp: bool = False) -> dict:
    """Cross-validate FNO and local mu(I) over the training split (test splits untouched).

    Each fold refits everything (normalisers, FNO, mu(I)) on the other training cases and
    predicts the held-out ones. Returns pooled held-out metrics per model (zone_metrics on
    the first output: rel_l2 = mean over held-out cases, rmse_creeping pooled over points),
    the CV ratios FNO / mu(I), the score (cv_metric) and the mean FNO training time.
    """
    cfg = resolve_config(cfg)
    folds = folds if folds is not None else (cfg["cv_folds"] or "loco")
    split = np.asarray(ds["split"].values).astype(str)
    tr = split == "train"
    held = {}
    secs = []
    for hold in cv_folds(ds, tr, folds):
        sub = tr.copy()
        sub[hold] = False
        res = fit_predict(ds, cfg, sub, with_mlp=with_mlp)
        secs.append(res["train_seconds"])
        for name, p in res["preds"].items():
            held.setdefault(name, {})
            for i in hold:
                held[name][int(i)] = p[i]
    y = stack(ds, cfg["outputs"])
    I_true = field(ds, "I")
    cases = sorted(held["fno"])
    out = {"folds": folds, "n_folds": len(secs), "cases": cases, "train_seconds_mean": float(np.mean(secs)),
           "models": {}}
    for name in held:
        p = np.stack([held[name][i] for i in cases])
        out["models"][name] = zone_metrics(p[:, 0], y[cases, 0], I_true[cases])
    names = np.asarray(ds["case_name"].values).astype(str) if "case_name" in ds else np.array(cases).astype(str)
    out["per_case_rel_l2"] = {
        name: {str(names[i]): zone_metrics(np.stack([held[name][i]])[:, 0], y[[i], 0], I_true[[i]])["rel_l2"]
               for i in cases} for name in held}
    f, b = out["models"]["fno"], out["models"]["mu_I"]
    r = lambda a, c: (a / c) if (a is not None and c) else None  # noqa: E731
    out["rel_l2_ratio"] = r(f["rel_l2"], b["rel_l2"])
    out["rmse_creeping_ratio"] = r(f["rmse_creeping"], b["rmse_creeping"])
    if cfg["cv_metric"] == "goal" and out["rel_l2_ratio"] is not None:
        out["score"] = max(out["rel_l2_ratio"] / 0.5, (out["rmse_creeping_ratio"] or 0.0) / 0.3)
    else:
        out["score"] = f["rel_l2"]
    return out


def grid_points(grid: dict) -> list[dict]:
    """Every combination of a {key: [values]} grid, in declared order."""
    import itertools
    keys = list(grid or {})
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]


def select_by_cv(ds: xr.Dataset, cfg: dict) -> tuple[dict, list[dict]]:
    """Return (cfg with the best cv_grid point applied, table of every point's CV result)."""
    table = []
    for point in grid_points(cfg["cv_grid"]):
        c = {**cfg, **point, "cv_grid": {}}
        t0 = time.perf_counter()
        res = cross_validate(ds, c)
        table.append({"point": point, "score": res["score"], "cv_seconds": time.perf_counter() - t0,
                      "fno_rel_l2": res["models"]["fno"]["rel_l2"],
                      "fno_rmse_creeping": res["models"]["fno"]["rmse_creeping"],
                      "mu_I_rel_l2": res["models"]["mu_I"]["rel_l2"],
                      "mu_I_rmse_creeping": res["models"]["mu_I"]["rmse_creeping"],
                      "rel_l2_ratio": res["rel_l2_ratio"], "rmse_creeping_ratio": res["rmse_creeping_ratio"],
                      "train_seconds_mean": res["train_seconds_mean"]})
    best = min(table, key=lambda r: r["score"])
    return {**cfg, **best["point"]}, table


def train(dataset: xr.Dataset, cfg: dict | None = None, *, fine_dataset: xr.Dataset | None = None):
    """Train the FNO and the baselines. Returns (model, metrics, history).

    With ``cv_folds`` and a ``cv_grid``, the grid point with the best cross-validated score
    over the training cases is chosen first (test splits are never looked at), then
    everything is refitted on all training cases. The val split, when not empty, still
    drives ``select_best``.

    history: {"fno": {...}, "mlp": {...}, "predictions": xr.Dataset, "normalisers": {...}}.
    """
    cfg = resolve_config(cfg)
    ds = dataset
    split = np.asarray(ds["split"].values).astype(str)
    tr, va = split == "train", split == "val"
    if not tr.any():
        raise ValueError("the dataset has no case in split 'train'; check the dataset split rules")
    cv_table, cv_seconds = None, 0.0
    if cfg["cv_folds"] and cfg["cv_grid"]:
        t0 = time.perf_counter()
        cfg, cv_table = select_by_cv(ds, cfg)
        cv_seconds = time.perf_counter() - t0
    res = fit_predict(ds, cfg, tr, va=va)
    model, mlp, hist, hist_mlp = res["model"], res["mlp"], res["hist"], res["hist_mlp"]
    x, y, x_norm, y_norm = res["x"], res["y"], res["x_norm"], res["y_norm"]
    fits = res["fits"]
    train_seconds = res["train_seconds"]
    val = va.any()
    I_true = field(ds, "I")
    xt = torch.tensor(x)
    with torch.no_grad():
        model(xt)
        t1 = time.perf_counter()
        for _ in range(cfg["inference_repeats"]):
            model(xt)
        infer = (time.perf_counter() - t1) / cfg["inference_repeats"] / x.shape[0]

    preds = dict(res["preds"])
    I_sem = field(ds, "I_sem") if "I_sem" in ds else None
    per_split = split_metrics(preds, y, I_true, split, cfg["outputs"], I_sem)
    flows = np.asarray(ds["flow"].values).astype(str) if "flow" in ds else np.array(["?"] * split.size)
    per_flow = {fl: split_metrics(preds, y, I_true, np.where(flows == fl, split, ""), cfg["outputs"], I_sem)
                for fl in sorted(set(flows))}

    n_params = count_parameters(model)
    metrics = {
        "task": {"direction": cfg["direction"], "inputs": cfg["inputs"], "outputs": cfg["outputs"],
                 "creeping_zone": f"I < {CREEP_I:g}"},
        "splits": {s: int((split == s).sum()) for s in ("train", "val", "test_interp", "test_extrap")},
        "metrics": per_split,
        "metrics_per_flow": per_flow,
        "information": {"fno": f"inputs {cfg['inputs']}", "mlp": f"inputs {cfg['inputs']}, pointwise",
                        **{k: v for k, v in INFORMATION.items() if k in preds}},
        "baselines": {k: v for k, v in fits.items() if k != "phi_I"},
        "mu_I_fit": {**fits["mu_I"], "fit_flows": cfg["mu_I_fit_flows"]},
        "mu_I_jop_2006": dict(bl.JOP_2006),
        "phi_I_fit": fits["phi_I"],
        "fno": {"n_params": n_params, "train_seconds": train_seconds,
                "inference_seconds_per_profile": infer, "epochs": cfg["epochs"],
                "final_train_loss": hist["train_loss"][-1],
                "best_val_loss": (float(np.nanmin(hist["val_loss"])) if val else None)},
        "mlp": {"n_params": count_parameters(mlp)},
        "config": cfg,
        "dataset": {k: ds.attrs[k] for k in ("n_xi", "wall_layer_d", "extent_phi_fraction", "I_floor",
                                             "arrested_I") if k in ds.attrs},
    }
    if cv_table is not None:
        metrics["cv"] = {"folds": cfg["cv_folds"], "metric": cfg["cv_metric"], "seconds": cv_seconds,
                         "table": cv_table}
    if "dem_wall_s" in ds:
        w = np.asarray(ds["dem_wall_s"].values, float)
        sp = w / infer
        metrics["fno"]["speedup_vs_dem"] = {
            "median": float(np.nanmedian(sp)),
            "per_case": {str(n): float(s) for n, s in zip(ds["case_name"].values, sp)},
        }
    metrics["goal"] = goal_summary(per_split, cfg["outputs"], cfg["direction"], per_flow)

    if fine_dataset is not None:
        fx = prepare_inputs(fine_dataset, cfg, x_norm)
        fy = stack(fine_dataset, cfg["outputs"])
        fsplit = np.asarray(fine_dataset["split"].values).astype(str)
        fp = predict(model, fx, y_norm)
        fine = split_metrics({"fno": fp}, fy, field(fine_dataset, "I"), fsplit, cfg["outputs"])
        ratio = {s: {o: (fine[s][o]["fno"]["rel_l2"] / per_split[s][o]["fno"]["rel_l2"]
                         if s in per_split and per_split[s][o]["fno"]["rel_l2"] else None)
                     for o in cfg["outputs"]} for s in fine}
        metrics["resolution"] = {"n_xi": int(ds.sizes["xi"]), "n_xi_fine": int(fine_dataset.sizes["xi"]),
                                 "fine": fine, "rel_l2_ratio_fine_over_coarse": ratio}

    pred_ds = xr.Dataset(coords={"case": ds["case"].values, "xi": ds["xi"].values})
    for j, o in enumerate(cfg["outputs"]):
        pred_ds[f"{o}_true"] = (("case", "xi"), y[:, j])
        for name, p in preds.items():
            pred_ds[f"{o}_{name}"] = (("case", "xi"), p[:, j])
    for v in ("split", "flow", "case_name"):
        if v in ds:
            pred_ds[v] = ("case", np.asarray(ds[v].values).astype(str).astype(object))
    history = {"fno": hist, "mlp": hist_mlp, "predictions": pred_ds, "mlp_model": mlp,
               "normalisers": {"inputs": x_norm.state(), "outputs": y_norm.state()}}
    return model, metrics, history


def _ratio(a, c):
    return (a / c) if (a is not None and c) else None


NGF_OF_TASK = {"stress": "ngf_bc", "stress_v": "ngf_v"}
BASELINES = ("mu_I_couette", "mu_I", "ngf_bc", "ngf_v", "mlp")


def goal_summary(per_split: dict, outputs: list[str], task: str = "inverse",
                 per_flow: dict | None = None) -> dict:
    """Goal ratios on test_interp (issue 13). Every task: FNO / baseline (b) ``mu_I``
    (state goal: rel. L2 <= 0.5) and the creeping ratio. ``stress``/``stress_v``: against
    the NGF closure with the same boundary information, creeping RMSE <= 0.5x, rel. L2 <= 1x,
    and rel. L2 <= 0.7x the MLP's. Per flow: FNO rel. L2 <= 1.1x that flow's best baseline."""
    if "test_interp" not in per_split:
        return {"test_interp": None, "note": "no test_interp cases"}
    out = {}
    for o in outputs:
        m = per_split["test_interp"][o]
        f, b = m["fno"], m["mu_I"]
        ro, rc = _ratio(f["rel_l2"], b["rel_l2"]), _ratio(f["rmse_creeping"], b["rmse_creeping"])
        g = {"baseline": "mu_I", "rel_l2_ratio": ro, "rmse_creeping_ratio": rc}
        if "rmse_creeping_resolved" in f:  # reported beside the goal, not part of it
            g["rmse_creeping_resolved_ratio"] = _ratio(f["rmse_creeping_resolved"], b["rmse_creeping_resolved"])
        ngf = NGF_OF_TASK.get(task)
        if ngf in m:
            n = m[ngf]
            g.update(ngf=ngf, rel_l2_ratio_ngf=_ratio(f["rel_l2"], n["rel_l2"]),
                     rmse_creeping_ratio_ngf=_ratio(f["rmse_creeping"], n["rmse_creeping"]),
                     rel_l2_ratio_mlp=_ratio(f["rel_l2"], m["mlp"]["rel_l2"]) if "mlp" in m else None)
            g["met"] = bool(g["rmse_creeping_ratio_ngf"] is not None and g["rmse_creeping_ratio_ngf"] <= 0.5
                            and g["rel_l2_ratio_ngf"] is not None and g["rel_l2_ratio_ngf"] <= 1.0
                            and g["rel_l2_ratio_mlp"] is not None and g["rel_l2_ratio_mlp"] <= 0.7)
        else:
            g["met"] = bool(ro is not None and ro <= 0.5)
        if per_flow:
            pf = {}
            for fl, res in per_flow.items():
                mm = res.get("test_interp", {}).get(o)
                if not mm:
                    continue
                best = min(((k, mm[k]["rel_l2"]) for k in BASELINES if k in mm and mm[k]["rel_l2"] is not None),
                           key=lambda t: t[1], default=(None, None))
                r = _ratio(mm["fno"]["rel_l2"], best[1])
                pf[fl] = {"best_baseline": best[0], "ratio": r, "met": bool(r is not None and r <= 1.1)}
            g["per_flow"] = pf
        out[o] = g
    return out


# ----------------------------------------------------------------------------- output
def plot_all(ds, metrics, history, outdir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fit, jop = metrics["mu_I_fit"], metrics["mu_I_jop_2006"]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    I, mu = field(ds, "I"), field(ds, "mu")
    flows = np.asarray(ds["flow"].values).astype(str) if "flow" in ds else np.array(["?"] * I.shape[0])
    split = np.asarray(ds["split"].values).astype(str)
    for fl in sorted(set(flows)):
        s = flows == fl
        ax.scatter(I[s].ravel(), mu[s].ravel(), s=6, alpha=0.6, label=fl)
    Ig = np.logspace(-6, 0, 200)
    ax.plot(Ig, bl.mu_of_I(Ig, fit["mu_s"], fit["mu_2"], fit["I_0"]), "k-",
            label=f"fit: mu_s={fit['mu_s']:.3f}, mu_2={fit['mu_2']:.3f}, I_0={fit['I_0']:.3f}")
    ax.plot(Ig, bl.mu_of_I(Ig, **jop), "k--", label="Jop et al. 2006")
    ax.axvline(CREEP_I, color="0.6", lw=0.8, ls=":")
    ax.set(xscale="log", xlabel="I", ylabel="mu", title="mu(I), every case")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(outdir / "mu_I.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    pred = history["predictions"]
    test = np.flatnonzero(np.isin(split, ["test_interp", "test_extrap"]))
    if test.size == 0:
        test = np.arange(min(4, len(split)))
    test = test[:8]
    outputs = metrics["task"]["outputs"]
    fig, axes = plt.subplots(len(outputs), len(test), figsize=(2.6 * len(test), 3 * len(outputs)),
                             squeeze=False)
    names = np.asarray(ds["case_name"].values).astype(str) if "case_name" in ds else test.astype(str)
    for j, o in enumerate(outputs):
        for k, c in enumerate(test):
            a = axes[j, k]
            xi = pred["xi"].values
            a.plot(pred[f"{o}_true"].values[c], xi, "k-", lw=2, label="DEM")
            for name, st in (("fno", "C0-"), ("mu_I", "C3--"), ("mlp", "C2:"), ("mean", "0.6"),
                             ("ngf_bc", "C1-.")):
                if f"{o}_{name}" not in pred:
                    continue
                a.plot(pred[f"{o}_{name}"].values[c], xi, st, label=name)
            a.set(xlabel=o, title=f"{names[c]}\n({split[c]})")
            a.title.set_fontsize(7)
            if k == 0:
                a.set_ylabel("xi")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(outdir / "predictions.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, h, st in (("FNO", history["fno"], "C0"), ("MLP", history["mlp"], "C2")):
        ax.plot(h["epoch"], h["train_loss"], color=st, label=f"{key} train")
        if np.isfinite(h["val_loss"]).any():
            ax.plot(h["epoch"], h["val_loss"], color=st, ls="--", label=f"{key} val")
    ax.set(yscale="log", xlabel="epoch", ylabel="relative L2", title="training")
    ax.legend()
    fig.tight_layout()
    paths.append(outdir / "training.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def save_model(model, metrics, normalisers, path: str | Path, mlp=None) -> None:
    """model.pt: FNO weights and architecture, task, normalisers, train config, the
    pointwise MLP's weights, every baseline's fit and the dataset conventions (n_xi,
    wall_layer_d, ...) that `granflow predict` needs to rebuild inputs from profiles.nc."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": model.state_dict(), "model_config": model.config,
                "inputs": metrics["task"]["inputs"], "outputs": metrics["task"]["outputs"],
                "task": metrics["task"]["direction"], "normalisers": normalisers,
                "train_config": metrics["config"], "baselines": metrics.get("baselines", {}),
                "phi_I_fit": metrics.get("phi_I_fit"), "dataset": metrics.get("dataset", {}),
                "mlp_state_dict": None if mlp is None else mlp.state_dict(),
                "mlp_hidden": list(metrics["config"]["mlp_hidden"])}, path)


def save(model, metrics, history, outdir: str | Path, ds: xr.Dataset | None = None) -> None:
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    save_model(model, metrics, history["normalisers"], outdir / "model.pt", history.get("mlp_model"))
    with open(outdir / "metrics.json", "w") as fh:
        json.dump(metrics, fh, indent=2, default=float)
    history["predictions"].to_netcdf(outdir / "predictions.nc")
    with open(outdir / "history.json", "w") as fh:
        json.dump({k: history[k] for k in ("fno", "mlp")}, fh)
    if ds is not None:
        plot_all(ds, metrics, history, outdir)


def load_model(path: str | Path) -> tuple[FNO1d, dict]:
    ck = torch.load(path, weights_only=False)
    model = FNO1d(**ck["model_config"])
    model.load_state_dict(ck["state_dict"])
    model.eval()
    return model, ck


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow train", description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("-o", "--output", required=True, help="output folder (results/model/)")
    ap.add_argument("--config", default=None, help="train.json|yaml (keys: %s)" % ", ".join(DEFAULT_CONFIG))
    ap.add_argument("--fine-dataset", default=None, help="same cases on a 2x finer grid")
    a = ap.parse_args(argv)
    cfg = {}
    if a.config:
        with open(a.config) as fh:
            if a.config.endswith(".json"):
                cfg = json.load(fh)
            else:
                import yaml
                cfg = yaml.safe_load(fh) or {}
    ds = xr.load_dataset(a.dataset)
    fine = xr.load_dataset(a.fine_dataset) if a.fine_dataset else None
    model, metrics, history = train(ds, cfg, fine_dataset=fine)
    extra = resolve_config(cfg)["extra_tasks"] if resolve_config(cfg)["direction"] in ("inverse", "state") else []
    metrics["tasks"] = {metrics["task"]["direction"]: {"see": "top level"}}
    for task in extra:
        m_t, met_t, hist_t = train(ds, {**(cfg.get("train", cfg)), "direction": task, "inputs": None,
                                   "outputs": None})
        metrics["tasks"][task] = {k: met_t[k] for k in ("task", "metrics", "metrics_per_flow", "goal",
                                                        "information", "baselines", "fno")}
        save_model(m_t, met_t, hist_t["normalisers"], Path(a.output) / f"model_{task}.pt",
                   hist_t["mlp_model"])
    save(model, metrics, history, a.output, ds)
    g = metrics["goal"]
    print(f"granflow train: {metrics['fno']['n_params']} params, "
          f"{metrics['fno']['train_seconds']:.1f} s; goal {json.dumps(g)} -> {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
