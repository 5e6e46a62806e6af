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
    vertical_chute gravity g along +x between two rough walls, wall-normal stress P: the
                   steady balance d sigma_xz/dz + rho g = 0 (tension positive) makes
                   sigma_xz linear, -rho g (z - z_c), zero at mid-channel z_c (the
                   scene is symmetric). Over the bulk: the
                   least-squares line's slope against -<rho> g (momentum_error), its zero
                   z0 against z_c (zero_crossing_error = |z0 - z_c| / W, W the width of
                   the material, phi > 0.5 max; z_c halves the flowing mass, so the error
                   is the two walls' unequal share of the weight), its R^2 (sigma_xz_linear_r2); vx against
                   its mirror image vx(2 z_c - z) (vx_asymmetry: rms difference over the
                   velocity span, in the material); the plug's creep: where the shear rate
                   is below 0.1 of its largest value, gamma_dot = -A sinh((z - z_c)/lambda)
                   (the creep that decays into the plug from both walls, odd about z_c),
                   lambda in d (plug_decay_length_d, plug_decay_r2, n_plug)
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


def material_extent(ds: xr.Dataset, fraction: float = 0.5) -> tuple[float, float]:
    """Lowest and highest z where phi exceeds `fraction` of its largest value."""
    z = ds["z"].values
    phi = np.nan_to_num(ds["phi"].values)
    dense = phi > fraction * phi.max()
    return float(z[dense].min()), float(z[dense].max())


def channel_centre(ds: xr.Dataset) -> float:
    """Mid-channel: the height that halves the flowing mass (the mass median of rho(z)).
    In steady flow sigma_xz vanishes where the mass below is the one the lower wall
    carries, so it vanishes here exactly when the two walls carry half the weight each."""
    z, rho = ds["z"].values, np.nan_to_num(ds["rho"].values)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (rho[1:] + rho[:-1]) * np.diff(z))])
    return float(np.interp(0.5 * cum[-1], cum, z))


def shear_stress_line(ds: xr.Dataset, mask: np.ndarray, g: float) -> dict:
    """sigma_xz = a + b z over the bulk of a vertical chute: the momentum balance
    (b against -<rho> g), the zero crossing against mid-channel, the line's R^2."""
    z, sxz, rho = ds["z"].values[mask], ds["sigma_xz"].values[mask], ds["rho"].values[mask]
    b, a = np.polyfit(z, sxz, 1)
    resid = sxz - (a + b * z)
    r2 = 1.0 - np.sum(resid**2) / np.sum((sxz - sxz.mean()) ** 2)
    rho_g = float(np.mean(rho) * g)
    z_c = channel_centre(ds)
    lo, hi = material_extent(ds)
    z0 = -a / b
    return {"dsxz_dz": float(b), "rho_g": rho_g,
            "momentum_error": float(abs(b + rho_g) / rho_g),
            "sigma_xz_linear_r2": float(r2), "z_centre": z_c, "z_sigma_xz_zero": float(z0),
            "channel_width_m": float(hi - lo),
            "zero_crossing_error": float(abs(z0 - z_c) / (hi - lo))}


def vx_asymmetry(ds: xr.Dataset) -> float:
    """rms of vx(z) - vx(2 z_c - z) over the material, over the span of vx there."""
    z, vx = ds["z"].values, ds["vx"].values
    lo, hi = material_extent(ds)
    z_c = channel_centre(ds)
    sel = (z >= lo) & (z <= hi) & np.isfinite(vx)
    zs, vs = z[sel], vx[sel]
    mirror = np.interp(2 * z_c - zs, zs, vs, left=np.nan, right=np.nan)
    ok = np.isfinite(mirror)
    span = float(np.ptp(vs))
    if ok.sum() < 3 or not span > 0:
        return float("nan")
    return float(np.sqrt(np.mean((vs[ok] - mirror[ok]) ** 2)) / span)


def plug_decay_length(ds: xr.Dataset, d: float, creep_fraction: float = 0.1) -> dict:
    """Fit gamma_dot = -A sinh((z - z_c)/lambda) where |gamma_dot| is below `creep_fraction`
    of its largest value in the material (phi > 0.5 max; the creeping plug lies well
    inside it, beyond the kernel's reach of the walls): lambda by a scan over
    0.1-100 d refined by a bounded scalar search, A by least squares at each lambda."""
    from scipy.optimize import minimize_scalar

    z, gd = ds["z"].values, ds["gamma_dot"].values
    lo, hi = material_extent(ds)
    inside = (z >= lo) & (z <= hi) & np.isfinite(gd)
    peak = float(np.nanmax(np.abs(gd[inside]))) if inside.any() else float("nan")
    sel = inside & (np.abs(gd) < creep_fraction * peak)
    nan = {"plug_decay_length_d": float("nan"), "plug_decay_r2": float("nan"),
           "n_plug": int(sel.sum())}
    if sel.sum() < 4:
        return nan
    x = (z[sel] - channel_centre(ds)) / d
    y = gd[sel]

    def sse(log_lam: float) -> float:
        s = -np.sinh(x / math.exp(log_lam))
        amp = float(s @ y / (s @ s))
        return float(np.sum((y - amp * s) ** 2))

    grid = np.linspace(math.log(0.1), math.log(100.0), 120)
    k = int(np.argmin([sse(v) for v in grid]))
    res = minimize_scalar(sse, bounds=(grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]),
                          method="bounded")
    lam = math.exp(res.x)
    r2 = 1.0 - res.fun / float(np.sum((y - y.mean()) ** 2))
    return {"plug_decay_length_d": lam, "plug_decay_r2": float(r2), "n_plug": int(sel.sum())}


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
    if flow == "vertical_chute":
        out.update(shear_stress_line(ds, mask, p["g"]))
        out["channel_width_d"] = out.pop("channel_width_m") / d
        out["vx_asymmetry"] = vx_asymmetry(ds)
        out.update(plug_decay_length(ds, d))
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
