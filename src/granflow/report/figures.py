"""Figures a user looks at: a case's profiles and run history, and the closure's parity.

- `plot_profiles(ds, path)`: phi, vx, p, mu and I of a profiles.nc dataset against z
  with SEM bands (granflow coarse-grain --plot / rule coarse_grain -> runs/<case>/profiles.png).

- `plot_thermo(thermo, run, path)`: kinetic energy of the flowing grains and the plate
  velocity (plate flows: `vx_plate`) or the mean flowing velocity (chute: `vx_flow`, no
  plate) against time, from thermo.parquet, with the phases (prepare, steady, sample)
  shaded; the title holds the steady verdict of run.yaml (`steady: {verdict: ...}`) when
  it has one. `python -m granflow.figures` / rule thermo_plot -> runs/<case>/thermo.png.
- `plot_parity(predictions, path)`: per model (FNO, local mu(I), MLP, mean) predicted
  against DEM log10 I at every (case, xi) point, test cases filled, the creeping zone
  (DEM I < granflow.train.CREEP_I) shaded; called by granflow.train's plot step -> model/parity.png.
  With `direction: forward` (output mu) it draws mu instead, without the creeping shade.

Matplotlib's Agg canvas, no pyplot global state; the caller owns the paths.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from granflow.rheology import JOP_2006, fit_linear_law

PHASE_COLOURS = {"prepare": "0.85", "steady": "#fde9c9", "sample": "#d4ecd4"}
MODEL_LABELS = {"fno": "FNO", "mlp": "pointwise MLP", "mu_I": "local mu(I), fit on train (b)",
                "mu_I_couette": "local law, couette-calibrated (a)", "ngf_bc": "NGF, DEM boundary I",
                "ngf_v": "NGF, velocity-closed", "mean": "mean profile"}


def _figure(w, h, nrows=1, ncols=1, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def _save(fig, path, dpi=110) -> Path:
    from granflow.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")
    return Path(path)


def steady_verdict(run: dict | None) -> str | None:
    """run.yaml's `steady.verdict` (another stage may write it), or None."""
    steady = (run or {}).get("steady")
    if isinstance(steady, dict) and steady.get("verdict") is not None:
        return str(steady["verdict"])
    return None


def plot_thermo(thermo, run: dict | None, path: str | Path, case: str = "") -> Path:
    """KE and plate / mean flow velocity against time with the phases shaded (thermo.parquet)."""
    needed = {"time", "ke_flow", "phase"}
    missing = needed - set(thermo.columns)
    if missing:
        raise ValueError(f"thermo table of {case or path}: missing columns {sorted(missing)}")
    t = thermo["time"].to_numpy(float)
    phase = thermo["phase"].astype(str).to_numpy()
    if "vx_plate" in thermo.columns and np.isfinite(thermo["vx_plate"].to_numpy(float)).any():
        vcol, vlabel = "vx_plate", "plate velocity vx_plate [m s-1]"
    else:
        vcol, vlabel = "vx_flow", "mean flowing velocity vx_flow [m s-1]"
    fig, axes = _figure(7.5, 5.2, 2, 1, sharex=True)
    ax_ke, ax_v = axes[0, 0], axes[1, 0]
    ax_ke.plot(t, thermo["ke_flow"].to_numpy(float), color="C0", lw=1.2)
    ax_ke.set_ylabel("kinetic energy ke_flow [J]")
    if vcol in thermo.columns:
        ax_v.plot(t, thermo[vcol].to_numpy(float), color="C1", lw=1.2)
    ax_v.set_ylabel(vlabel)
    ax_v.set_xlabel("time [s]")
    for name, colour in PHASE_COLOURS.items():
        sel = phase == name
        if not sel.any():
            continue
        # a phase spans from the end of the one before it to its own last row
        first = int(np.flatnonzero(sel)[0])
        t0 = t[first - 1] if first > 0 else t[first]
        t1 = t[np.flatnonzero(sel)[-1]]
        for ax in (ax_ke, ax_v):
            ax.axvspan(t0, t1, color=colour, lw=0, zorder=0, label=name if ax is ax_ke else None)
    ax_ke.legend(loc="best", fontsize="small", title="phase")
    for ax in (ax_ke, ax_v):
        ax.grid(alpha=0.3)
    verdict = steady_verdict(run)
    title = f"{case}: run history" + (f" (steady: {verdict})" if verdict else "")
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path)


def plot_parity(pred, path: str | Path, output: str | None = None) -> Path:
    """Predicted against DEM `output` per model (default log10_I if predicted, else the first
    output); for log10_I the creeping zone (I < CREEP_I) is shaded."""
    from granflow.closure.metrics import CREEP_I  # the closure metrics' creeping zone

    outs = [v[:-5] for v in pred.data_vars if v.endswith("_true")]
    if output is None:
        output = "log10_I" if "log10_I" in outs else (outs[0] if outs else None)
    if output not in outs:
        raise ValueError(f"predictions: no {output}_true variable (outputs: {outs})")
    true_name = f"{output}_true"
    models = [m for m in MODEL_LABELS if f"{output}_{m}" in pred]
    y = np.asarray(pred[true_name].values, float)
    split = np.asarray(pred["split"].values).astype(str) if "split" in pred else np.full(y.shape[0], "?")
    test = np.isin(split, ["test_interp", "test_extrap"])[:, None] & np.ones_like(y, bool)
    fig, axes = _figure(3.4 * max(len(models), 1), 4.3, 1, max(len(models), 1))
    finite = y[np.isfinite(y)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (-6.0, 0.0)
    pad = 0.05 * (hi - lo or 1.0)
    lo, hi = lo - pad, hi + pad
    creep = float(np.log10(CREEP_I))
    for ax, m in zip(axes[0], models):
        p = np.asarray(pred[f"{output}_{m}"].values, float)
        ok = np.isfinite(p) & np.isfinite(y)
        if output == "log10_I":
            ax.axvspan(lo, creep, color="#dbe8f6", lw=0, zorder=0, label=f"creeping (DEM I < {CREEP_I:g})")
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="y = x")
        ax.scatter(y[ok & ~test], p[ok & ~test], s=6, color="0.55", alpha=0.6, label="train/val")
        ax.scatter(y[ok & test], p[ok & test], s=8, color="C3", alpha=0.8, label="test (interp, extrap)")
        tz = ok & test
        rmse = float(np.sqrt(np.mean((p[tz] - y[tz]) ** 2))) if tz.any() else float("nan")
        ax.set(xlim=(lo, hi), ylim=(lo, hi), xlabel=f"DEM {output}", title=f"{MODEL_LABELS[m]}\ntest RMSE {rmse:.2f}")
        ax.set_box_aspect(1)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel(f"predicted {output}")
    axes[0, 0].legend(loc="upper left", fontsize="x-small")
    fig.suptitle(f"closure parity: predicted against DEM {output}, every (case, xi) point", fontsize="medium")
    return _save(fig, path)


def plot_profiles(ds, path: str | Path, *, mu_s: float | None = None) -> None:
    """phi, vx, p, mu and I against z with mean +- SEM bands (Agg, no global state).

    vx and I also get a log-axis panel beside the linear one (the creeping zone decays
    over decades). The mu panel draws mu_s, dashed: `mu_s` if given (a couette
    calibration), else the profile's own fit of mu = mu_s + b I on its points with
    I > 1e-3; Jop et al. (2006)'s 0.38 for reference; for a chute also tan(theta), dotted.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    panels = [("phi", False), ("vx", False), ("vx", True), ("p", False), ("mu", False), ("I", False), ("I", True)]
    fig = Figure(figsize=(2.5 * len(panels), 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), sharey=True)
    z = ds["z"].values
    a = ds.attrs
    for ax, (name, log) in zip(axes, panels):
        v = np.asarray(ds[name].values, float)
        e = np.asarray(ds[f"{name}_sem"].values, float)
        lo, hi = v - e, v + e
        units = ds[name].attrs.get("units", "")
        if log:
            with np.errstate(invalid="ignore"):
                pos = np.isfinite(v) & (v > 0)
            if pos.any():
                floor = 0.3 * float(np.min(v[pos]))
                v = np.where(pos, v, np.nan)
                lo = np.where(pos, np.maximum(lo, floor), np.nan)
                hi = np.where(pos, hi, np.nan)
                ax.set_xscale("log")
                top = float(np.nanmax(hi))
                ax.set_xlim(min(floor, top / 30.0), 1.5 * top)  # a decade at least: labelled ticks
                ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_xlabel(f"{name} [{units}], log ({name} > 0)")
        else:
            ax.set_xlabel(f"{name} [{units}]")
        ax.plot(v, z, color="C0", lw=1.2)
        with np.errstate(invalid="ignore"):
            ax.fill_betweenx(z, lo, hi, color="C0", alpha=0.3, lw=0, label="± SEM")
        ax.grid(alpha=0.3)
        if name == "mu":
            if mu_s is not None:
                ax.axvline(mu_s, color="k", ls="--", lw=1, label=f"mu_s = {mu_s:.3g} (couette calibration)")
            else:  # fitted on this profile: mu = mu_s + b I on its flowing points (I > 1e-3)
                try:
                    own = fit_linear_law(ds["mu"].values, ds["I"].values, I_min=1e-3)["mu_s"]
                except ValueError:  # fewer than 3 flowing points
                    own = None
                if own is not None and 0.0 < own < 1.0:
                    ax.axvline(own, color="k", ls="--", lw=1,
                               label=f"mu_s = {own:.3g} (fit mu_s + b I, I > 1e-3)")
            ax.axvline(JOP_2006["mu_s"], color="0.5", ls="-.", lw=1,
                       label=f"mu_s = {JOP_2006['mu_s']:.2f} (Jop et al. 2006)")
            theta = a.get("parameters_theta")
            if str(a.get("flow", "")) == "chute" and theta is not None:
                tan = math.tan(math.radians(float(theta)))
                ax.axvline(tan, color="C3", ls=":", lw=1.5, label=f"tan(theta) = {tan:.3f}")
            ax.legend(loc="best", fontsize="x-small")
    axes[0].set_ylabel("z [m]")
    axes[0].legend(loc="best", fontsize="small")
    fig.suptitle(f"{a.get('case', '')} {a.get('kernel')} w={a.get('width', float('nan')):.3g} m, "
                 f"{a.get('stress_method')}, {a.get('weighting')}, {a.get('n_snapshots')} snapshots", fontsize="medium")
    _save(fig, path)


def main(argv: list[str] | None = None) -> int:
    import pandas as pd
    import yaml

    ap = argparse.ArgumentParser(prog="python -m granflow.figures",
                                 description="thermo.parquet (+ run.yaml) -> KE and velocity against time")
    ap.add_argument("thermo", help="thermo.parquet")
    ap.add_argument("-o", "--output", required=True, help="thermo.png to draw")
    ap.add_argument("--run", help="run.yaml (its steady verdict goes in the title)")
    ap.add_argument("--case", default="", help="case name for the title")
    a = ap.parse_args(argv)
    try:
        thermo = pd.read_parquet(a.thermo, page_checksum_verification=True)
        run = None
        if a.run:
            with open(a.run) as fh:
                run = yaml.safe_load(fh) or {}
        plot_thermo(thermo, run, a.output, case=a.case)
    except (OSError, ValueError) as exc:
        print(f"granflow.figures: {a.thermo}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
