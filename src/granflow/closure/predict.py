"""Forward use of a trained closure: predicted I(z), gamma_dot(z) and vx(z) of profiles.

``granflow predict MODEL PROFILES... -o DIR``: MODEL is a model.pt of `granflow train`;
PROFILES are profiles.nc files (each with its case.yaml beside it; they are resampled onto
the model's xi grid with the model's dataset conventions) or one dataset.nc (then
``--splits`` picks the cases, e.g. the test splits). For every profile and every model
(the FNO, the pointwise MLP and each baseline fit stored in model.pt: mu_I_couette, mu_I,
ngf_bc, ngf_v; and each hybrid model, model_stress_ngf.pt or model_stress_v_ngf.pt,
that MODEL lists as trained with it or that ``--hybrid FILE`` names, its FNO and MLP as
``fno_<task>``, ``mlp_<task>``, granflow.closure.hybrid; a model file is read as data,
granflow.closure.modelfile) it writes DIR/<case>.nc beside the DEM's own fields:

    I_<model>(xi)          predicted inertial number (10 ** predicted log10 I)
    gamma_dot_<model>(xi)  I sqrt(p / rho_p) / d  (the DEM's p, d = d_ref)
    vx_<model>(xi)         vx_DEM(z_0) + integral from z_0 of gamma_dot (trapezoid)

z_0 is the lowest grid point (the cut wall layer above the rough base: no model speaks
for it, so the DEM's velocity there is the starting value). DIR/predict_metrics.json,
per case and model: ``vx_err_max`` and ``vx_err_rms``, |vx_pred - vx_DEM| over the profile
normalised by U, the plate speed V (plate flows) or the DEM's surface speed vx(z_top)
(chute); ``decay_length_d``, the creep decay length in diameters from a straight-line
fit of ln gamma_dot against z on the DEM's creeping points (I < 1e-3; at least 4), and
``band_width_d``, the equivalent width of the shear-rate profile, integral gamma_dot dz
/ max gamma_dot, in diameters; each for the DEM and every model on the same points, and
their relative errors. DIR/velocity_profiles.png: predicted against DEM velocity.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import xarray as xr

from granflow.atomic import atomic_path, write_text
from granflow.closure import baselines as bl
from granflow.closure import hybrid as ch
from granflow.closure import modelfile, ngf
from granflow.errors import InputError

CREEP_I = 1e-3
MIN_CREEP_POINTS = 4
ALL_SPLITS = {"test_extrap": "none", "test_interp_fraction": 0.0, "val_fraction": 0.0}


def load(model_path: str | Path) -> dict:
    """The checkpoint of `granflow train` with its FNO (and MLP) rebuilt."""
    path = Path(model_path)
    ck = modelfile.load(path)  # data only: a file holding code is refused, nothing runs
    if ck["outputs"] != ["log10_I"]:
        raise InputError(f"model {path}: predicts {ck['outputs']}, `granflow predict` needs log10_I")
    try:
        fno = ch.build_fno(ck["model_config"])
        fno.load_state_dict(ck["state_dict"])
        fno.eval()
        ck["fno"] = fno
        if ck.get("mlp_state_dict") is not None:
            mlp = bl.PointwiseMLP(len(ck["inputs"]), 1, tuple(ck["mlp_hidden"]))
            if ck.get("mlp_residual_channel") is not None:
                mlp = ch.ResidualOnChannel(mlp, ck["mlp_residual_channel"], zero_init=False)
            mlp.load_state_dict(ck["mlp_state_dict"])
            mlp.eval()
            ck["mlp"] = mlp
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        why = " ".join(str(exc).split())[:160]
        raise InputError(f"model {path}: its weights do not fit its architecture ({why})") from None
    return ck


def inputs_dataset(paths: list[str], ck: dict, splits: list[str] | None) -> xr.Dataset:
    """One dataset of the profiles (or the cases of one dataset.nc in ``splits``)."""
    from granflow.dataset import build as gd
    paths = [Path(p) for p in paths]
    for p in paths:
        if not p.is_file():
            raise InputError(f"profile {p}: no such file")
    if len(paths) == 1:
        with xr.open_dataset(paths[0]) as probe:
            is_dataset = "case" in probe.dims
        if is_dataset:
            ds = xr.load_dataset(paths[0])
            if splits:
                keep = np.isin(np.asarray(ds["split"].values).astype(str), splits)
                if not keep.any():
                    raise InputError(f"dataset {paths[0]}: no case in split(s) {splits}")
                ds = ds.isel(case=np.flatnonzero(keep))
            return ds
    yamls = [p.parent / "case.yaml" for p in paths]
    for p, y in zip(paths, yamls):
        if not y.is_file():
            raise InputError(f"profile {p}: no case.yaml beside it ({y})")
    # the model's own dataset settings (what it was trained on); every profile is a test case
    conv = {k: v for k, v in (ck.get("dataset") or {}).items() if k in gd.DEFAULT_CONFIG}
    return gd.build_dataset([str(p) for p in paths], [str(y) for y in yamls],
                            {**conv, "split": ALL_SPLITS, "seed": 0})


def predict_log10_I(ds: xr.Dataset, ck: dict) -> dict:
    """{model: (case, xi) predicted log10 I} for the FNO, the MLP and every stored baseline."""
    from granflow.closure.train import Normaliser, field, prepare_inputs
    x_norm = Normaliser(**ck["normalisers"]["inputs"])
    y_norm = Normaliser(**ck["normalisers"]["outputs"])
    out = {}
    mu, I = field(ds, "mu"), field(ds, "I")
    fits = ck.get("baselines") or {}
    for name in bl.LOCAL_LAWS:
        if name in fits and "skipped" not in fits[name]:
            out[name] = bl.local_law_predict(mu, I, "log10_I", fits[name])
    cases = ngf.profile_inputs(ds)
    for name, closure in (("ngf_bc", "bc"), ("ngf_v", "velocity")):
        if name in fits:
            f = fits[name]
            Ip = ngf.predict_cases(cases, mu_s=f["mu_s"], b=f["b"], A=f["A"], closure=closure)
            out[name] = ngf.log10_clipped(Ip, f["I_floor"])
    hyb = ch.ngf_channel(ck["inputs"])
    if hyb is not None:  # a hybrid model: the stored NGF fit's solution is an input channel
        if hyb not in out:
            raise InputError(f"model: inputs {ck['inputs']} need the {hyb} fit, which model.pt lacks")
        ds = ch.with_ngf_channel(ds, hyb, out[hyb])
    x = prepare_inputs(ds, {"inputs": ck["inputs"]}, x_norm)
    for name in ("fno", "mlp"):
        if name in ck:
            with torch.no_grad():
                out[name] = y_norm.decode(ck[name](torch.tensor(x)).double().numpy())[:, 0]
    return out


def _trapz_cum(y, z):
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(z))])


def kinematics(I, p, z, d, rho_p, vx0):
    """gamma_dot and vx (from vx0 at z[0]) of an I profile; NaN I counts as no shear."""
    gd = np.nan_to_num(I * np.sqrt(np.maximum(p, 0.0) / rho_p) / d)
    return gd, vx0 + _trapz_cum(gd, z)


def decay_length(gd, z, creep: np.ndarray) -> float | None:
    """1/|slope| of ln gamma_dot against z on the creeping points (>= 4 positive); m."""
    sel = creep & np.isfinite(gd) & (gd > 0)
    if sel.sum() < MIN_CREEP_POINTS:
        return None
    slope = np.polyfit(z[sel], np.log(gd[sel]), 1)[0]
    return float(1.0 / abs(slope)) if slope != 0 else None


def band_width(gd, z) -> float | None:
    """Equivalent width of the shear-rate profile, integral gamma_dot dz / max gamma_dot; m."""
    g = np.nan_to_num(np.abs(gd))
    return float(_trapz_cum(g, z)[-1] / g.max()) if g.max() > 0 else None


def _rel(a, b):
    return None if a is None or b is None or b == 0 else float(a / b - 1.0)


def speed_scale(ds: xr.Dataset, c: int, vx: np.ndarray) -> float:
    """U: the plate speed V for plate flows, the DEM's surface speed for a chute."""
    flow = str(ds["flow"].values[c])
    if flow not in ngf.DRIVEN_AT_BASE and "param_V" in ds and np.isfinite(ds["param_V"].values[c]):
        return float(ds["param_V"].values[c])
    fin = vx[np.isfinite(vx)]
    return float(fin[-1]) if fin.size else np.nan


def profile_results(ds: xr.Dataset, preds: dict) -> tuple[list[xr.Dataset], dict]:
    """Per case: a Dataset of DEM and predicted I, gamma_dot, vx; and its metrics."""
    outs, metrics = [], {}
    for c in range(ds.sizes["case"]):
        name = str(ds["case_name"].values[c]) if "case_name" in ds else str(c)
        z = np.asarray(ds["z_xi"].values[c], float)
        p = np.asarray(ds["p"].values[c], float)
        I_dem = np.asarray(ds["I"].values[c], float)
        vx_dem = np.asarray(ds["vx"].values[c], float)
        d, rho_p = float(ds["d_ref"].values[c]), float(ds["param_rho_p"].values[c])
        gd_dem = np.asarray(ds["gamma_dot"].values[c], float)
        fin = np.flatnonzero(np.isfinite(vx_dem))
        vx0 = float(vx_dem[fin[0]]) if fin.size else 0.0
        U = speed_scale(ds, c, vx_dem)
        creep = np.isfinite(I_dem) & (I_dem < CREEP_I)
        lam_dem = decay_length(np.abs(gd_dem), z, creep)
        w_dem = band_width(gd_dem, z)
        out = xr.Dataset(coords={"xi": ds["xi"].values})
        out["z"] = ("xi", z, {"units": "m"})
        for v, arr, units in (("I", I_dem, "1"), ("gamma_dot", gd_dem, "s-1"), ("vx", vx_dem, "m s-1")):
            out[f"{v}_dem"] = ("xi", arr, {"units": units})
        m = {"flow": str(ds["flow"].values[c]), "U": U,
             "decay_length_d": {"dem": None if lam_dem is None else lam_dem / d},
             "band_width_d": {"dem": None if w_dem is None else w_dem / d},
             "n_creep_points": int(creep.sum()), "vx_err_max": {}, "vx_err_rms": {},
             "decay_length_rel_err": {}, "band_width_rel_err": {}}
        for model, L in preds.items():
            I = np.where(np.isfinite(L[c]), 10.0 ** L[c], np.nan)
            gd, vx = kinematics(I, p, z, d, rho_p, vx0)
            out[f"I_{model}"] = ("xi", I, {"units": "1"})
            out[f"gamma_dot_{model}"] = ("xi", gd, {"units": "s-1"})
            out[f"vx_{model}"] = ("xi", vx, {"units": "m s-1"})
            ok = np.isfinite(vx_dem)
            err = np.abs(vx - vx_dem)[ok] / U if ok.any() and np.isfinite(U) and U > 0 else None
            m["vx_err_max"][model] = None if err is None else float(err.max())
            m["vx_err_rms"][model] = None if err is None else float(np.sqrt(np.mean(err ** 2)))
            lam = decay_length(gd, z, creep) if lam_dem is not None else None
            w = band_width(gd, z)
            m["decay_length_d"][model] = None if lam is None else lam / d
            m["band_width_d"][model] = None if w is None else w / d
            m["decay_length_rel_err"][model] = _rel(lam, lam_dem)
            m["band_width_rel_err"][model] = _rel(w, w_dem)
        out.attrs.update({"case": name, "flow": m["flow"], "U": U, "d_ref": d,
                          "vx_start": "vx_DEM at the lowest grid point, then the integral of gamma_dot"})
        outs.append(out)
        metrics[name] = m
    return outs, metrics


def summary(metrics: dict) -> dict:
    """Per model over the cases: median vx_err_max, the worst vx_err_max of gravity_shear
    cases (goal 0.1), the median |decay length error| (goal 0.25)."""
    models = sorted({k for m in metrics.values() for k in m["vx_err_max"]})
    out = {}
    for k in models:
        vmax = [m["vx_err_max"][k] for m in metrics.values() if m["vx_err_max"].get(k) is not None]
        gs = [m["vx_err_max"][k] for m in metrics.values()
              if m["flow"] == "gravity_shear" and m["vx_err_max"].get(k) is not None]
        lam = [abs(m["decay_length_rel_err"][k]) for m in metrics.values()
               if m["decay_length_rel_err"].get(k) is not None]
        out[k] = {"vx_err_max_median": float(np.median(vmax)) if vmax else None,
                  "vx_err_max_gravity_shear_worst": float(max(gs)) if gs else None,
                  "decay_length_abs_rel_err_median": float(np.median(lam)) if lam else None,
                  "n_cases_with_decay_length": len(lam)}
    return out


def plot(outs: list[xr.Dataset], models: list[str], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(outs)
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n, 3.6), squeeze=False)
    styles = {"fno": "C0-", "mlp": "C2:", "mu_I": "C3--", "mu_I_couette": "C4--", "ngf_bc": "C1-.",
              "ngf_v": "C5-.", "fno_stress_ngf": "C6-", "fno_stress_v_ngf": "C7-"}
    for a, o in zip(axes[0], outs):
        zd = (o["z"].values - o["z"].values[0]) / o.attrs["d_ref"]
        a.plot(o["vx_dem"].values / o.attrs["U"], zd, "k-", lw=2.5, label="DEM")
        for k in models:
            a.plot(o[f"vx_{k}"].values / o.attrs["U"], zd, styles.get(k, "-"), label=k)
        a.set(xlabel="vx / U", title=o.attrs["case"])
        a.title.set_fontsize(7)
    axes[0, 0].set_ylabel("(z - z_0) / d")
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def hybrid_models(model_path, ck: dict, named: list[str] | None = None) -> list[Path]:
    """The hybrid closures predict adds: those the user names (`--hybrid`) and the
    siblings model.pt lists itself (granflow.closure.modelfile); never a file found by its name
    alone, since anyone who can write the folder could place one there."""
    out = [Path(p) for p in named or []]
    out += [p for p in modelfile.siblings(model_path, ck) if p not in out]
    return [p for p in out if p.resolve() != Path(model_path).resolve()]


def _task_of(path: Path, ck: dict) -> str:
    task = str(ck.get("task") or path.stem.removeprefix("model_"))
    return task if task in ch.HYBRID_TASKS else path.stem.removeprefix("model_")


def run(model_path, profiles: list[str], outdir, splits: list[str] | None = None,
        hybrids: list[str] | None = None) -> dict:
    ck = load(model_path)
    ds = inputs_dataset(profiles, ck, splits)
    for v in ("z_xi", "p", "vx", "I", "gamma_dot", "d_ref", "param_rho_p", "flow", "mu"):
        if v not in ds:
            raise InputError(f"profiles {profiles[0]}...: no variable {v!r} (need a granflow dataset)")
    preds = predict_log10_I(ds, ck)
    for sib in hybrid_models(model_path, ck, hybrids):  # named, or listed in model.pt
        sck = load(sib)
        task = _task_of(sib, sck)
        for name, L in predict_log10_I(ds, sck).items():
            if name in ("fno", "mlp"):
                preds[f"{name}_{task}"] = L
    outs, metrics = profile_results(ds, preds)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    for o in outs:
        with atomic_path(outdir / (o.attrs["case"].replace("/", "__") + ".nc")) as tmp:
            o.to_netcdf(tmp)
    res = {"model": str(model_path), "task": ck.get("task"), "inputs": ck["inputs"],
           "summary": summary(metrics), "cases": metrics}
    write_text(outdir / "predict_metrics.json", json.dumps(res, indent=2))
    plot(outs, list(preds), outdir / "velocity_profiles.png")
    return res
