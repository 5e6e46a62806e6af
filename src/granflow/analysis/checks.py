"""Physics checks of steady depth profiles against what each flow must satisfy.

    couette        no gravity: sigma_zz and sigma_xz uniform across the bulk
                   (spread = (max - min)/|mean| over the bulk)
    gravity_shear  hydrostatic: d sigma_zz/dz = rho g in the bulk (least-squares slope
                   against the bulk mean of rho g); below the shear band vx decays
                   exponentially, vx ~ exp(z/lambda): lambda from a fit of log vx
    chute          sigma_xz / sigma_zz = tan(theta) in the bulk (stress_ratio: the
                   ratio of the bulk sums; the steady momentum balance fixes it exactly);
                   mu = |sigma_xz| / p, p = -trace/3, exceeds tan(theta) by the normal-
                   stress differences (sigma_yy is ~17 % below sigma_zz at 24 deg: mu_bulk
                   +5 %), so mu_error measures those, not an error; vx(z) follows Bagnold's
                   v0 [h^1.5 - (h - z)^1.5] (R^2 of a one-parameter fit, h the surface)
    every flow     mass_error and momentum_residual as written by granflow.cg.profiles;
                   the steady verdict of granflow.analysis.stationarity (run.yaml's `steady:` block
                   or the case's thermo.parquet): steady, steady_reason,
                   statistical_inefficiency, n_eff, time_to_steady_s. The chute's errors
                   (stress_ratio_error, mu_error) and Bagnold fit are reported on steady
                   cases only (an accelerating or arresting chute has neither
                   sigma_xz / sigma_zz = tan(theta) nor a Bagnold profile), and
                   `granflow checks` prints a WARNING line per unsteady or arrested case.

The bulk is where phi exceeds 80 % of its maximum, shrunk by `margin_d` diameters (3.5:
a gaussian kernel of width d reaches 3 d) on each side: within the kernel's reach of the
frozen base or plate, whose grains are left out of the particle sums but not of the
contact stress, and of a free surface, the fields are not bulk fields.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr

from granflow.analysis.stationarity import case_steady
from granflow.config.case import Case


def bulk_mask(ds: xr.Dataset, d: float, margin_d: float = 3.5) -> np.ndarray:
    z = ds["z"].values
    phi = np.nan_to_num(ds["phi"].values)
    dense = phi > 0.8 * phi.max()
    if not dense.any():
        return np.zeros_like(z, dtype=bool)
    lo, hi = z[dense].min() + margin_d * d, z[dense].max() - margin_d * d
    return (z >= lo) & (z <= hi)


def spread(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float((values.max() - values.min()) / abs(values.mean()))


def hydrostatic(ds: xr.Dataset, mask: np.ndarray, g: float) -> dict:
    z, szz, rho = ds["z"].values[mask], ds["sigma_zz"].values[mask], ds["rho"].values[mask]
    slope = np.polyfit(z, szz, 1)[0]
    expected = float(np.mean(rho) * g)
    return {"dszz_dz": float(slope), "rho_g": expected,
            "hydrostatic_error": float(abs(slope - expected) / expected)}


def creep_decay_length(ds: xr.Dataset, d: float, V: float, mask: np.ndarray) -> dict:
    """Fit log vx = a + z/lambda over the creeping part of the bulk (vx < 0.1 V)."""
    z, vx = ds["z"].values, ds["vx"].values
    sel = mask & np.isfinite(vx) & (vx > 1e-6 * V) & (vx < 0.1 * V)
    if sel.sum() < 4:
        return {"decay_length_d": float("nan"), "decay_r2": float("nan"), "n_creep": int(sel.sum())}
    coef = np.polyfit(z[sel], np.log(vx[sel]), 1)
    fit = np.polyval(coef, z[sel])
    resid = np.log(vx[sel]) - fit
    r2 = 1 - np.sum(resid**2) / np.sum((np.log(vx[sel]) - np.log(vx[sel]).mean()) ** 2)
    return {"decay_length_d": float(1.0 / coef[0] / d), "decay_r2": float(r2),
            "n_creep": int(sel.sum())}


def bagnold(ds: xr.Dataset, mask: np.ndarray, d: float) -> dict:
    """R^2 of vx = v_b + v0 [h^1.5 - (h - z')^1.5], z' from the bottom of the bulk region."""
    z, vx = ds["z"].values, ds["vx"].values
    phi = np.nan_to_num(ds["phi"].values)
    dense = phi > 0.5 * phi.max()
    z_base, z_top = z[dense].min(), z[dense].max()
    h = z_top - z_base
    sel = mask & np.isfinite(vx)
    shape = h**1.5 - np.clip(z_top - z[sel], 0, None) ** 1.5
    design = np.column_stack([np.ones(sel.sum()), shape])
    coef, *_ = np.linalg.lstsq(design, vx[sel], rcond=None)
    resid = vx[sel] - design @ coef
    r2 = 1 - np.sum(resid**2) / np.sum((vx[sel] - vx[sel].mean()) ** 2)
    return {"bagnold_r2": float(r2), "bagnold_slip_m_s": float(coef[0]),
            "bagnold_v0": float(coef[1]), "height_d": float(h / d)}


def check_case(profile_path: str | Path, case_yaml: str | Path, margin_d: float = 3.5) -> dict:
    case = Case.from_yaml(case_yaml)
    p, flow = case.parameters, case.flow
    d = p["d"]
    with xr.open_dataset(profile_path) as ds:
        ds = ds.load()
    mask = bulk_mask(ds, d, margin_d)
    out = {"case": case.name, "flow": flow, "n_bulk": int(mask.sum()),
           "mass_error": float(ds.attrs.get("mass_error", np.nan)),
           "momentum_residual": float(ds.attrs.get("momentum_residual", np.nan)),
           "stress_method": ds.attrs.get("stress_method", "")}
    rec = case_steady(Path(case_yaml).parent, case) or {}
    out.update(steady=rec.get("verdict", "unknown"), steady_reason=rec.get("reason", "no thermo.parquet"),
               statistical_inefficiency=float(rec.get("statistical_inefficiency", np.nan)),
               n_eff=float(rec.get("n_eff", np.nan)),
               time_to_steady_s=float(rec.get("time_to_steady_s", np.nan)))
    if mask.sum() < 3:
        out["note"] = "bulk too thin for the checks"
        return out
    mu_bulk = ds["mu"].values[mask]
    out["mu_bulk"] = float(np.nanmean(mu_bulk))
    if flow == "couette":
        out["sigma_zz_spread"] = spread(ds["sigma_zz"].values[mask])
        out["sigma_xz_spread"] = spread(ds["sigma_xz"].values[mask])
        out["sigma_zz_over_P"] = float(-np.mean(ds["sigma_zz"].values[mask]) / p["P"])
    if flow in ("gravity_shear", "bidisperse_shear"):
        out.update(hydrostatic(ds, mask, p["g"]))
        out.update(creep_decay_length(ds, d, p["V"], mask))
    if flow == "chute":
        tan = math.tan(math.radians(p["theta"]))
        out["tan_theta"] = tan
        out["stress_ratio"] = float(abs(np.sum(ds["sigma_xz"].values[mask])
                                        / np.sum(ds["sigma_zz"].values[mask])))
        if out["steady"] == "steady":
            out["stress_ratio_error"] = float(abs(out["stress_ratio"] - tan) / tan)
            out["mu_error"] = float(abs(out["mu_bulk"] - tan) / tan)
            out.update(bagnold(ds, mask, d))
        else:
            out["note"] = f"{out['steady']}: no tan(theta) or Bagnold check"
    return out
