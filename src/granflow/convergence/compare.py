"""Comparing a run with the refined run of its choice: errors on the bulk, the mu(I) fit,
the noise floor of the replicates, the tolerance test, and the refined and recommended
member of a choice (the docstring of granflow.convergence has the definitions)."""

from __future__ import annotations

import itertools
from typing import Any, Iterable

import numpy as np

from granflow.cg.profilemath import interp_finite
from granflow.convergence.settings import (
    ERROR_COLUMNS,
    FIT_PARAMS,
    METRIC_COLUMN,
    PROFILE_FIELDS,
    ConvergenceError,
    settings_of,
)


def rel_l2(a, b) -> float:
    """||a - b|| / ||b|| over the points where both are finite; NaN if none or ||b|| = 0."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return float("nan")
    den = float(np.linalg.norm(b[ok]))
    if den == 0.0:
        return float("nan")
    return float(np.linalg.norm(a[ok] - b[ok]) / den)


def rel_err(a: float, b: float) -> float:
    """|a - b| / |b|; NaN if either is NaN or b = 0."""
    if not (np.isfinite(a) and np.isfinite(b)) or b == 0:
        return float("nan")
    return float(abs(a - b) / abs(b))


def diameter_of(ds) -> float:
    """Reference diameter of a profiles.nc: attribute d_ref (mean flowing diameter), else d."""
    for key in ("d_ref", "parameters_d", "d"):
        if key in ds.attrs:
            return float(np.asarray(ds.attrs[key]).ravel()[0])
    dm = np.asarray(ds["d_mean"].values, float) if "d_mean" in ds else np.array([np.nan])
    if np.isfinite(dm).any():
        return float(np.nanmean(dm))
    raise ConvergenceError("profiles.nc has neither a d_ref attribute nor d_mean: cannot size the wall layer")


def peak_fraction_extent(z, phi, phi_frac: float = 0.5) -> tuple[float, float]:
    """[z_lo, z_hi]: the first and last *grid point* where phi >= phi_frac * max(phi).

    Not `granflow.dataset.build.material_extent`, which interpolates where phi crosses a fraction
    of its 90th percentile: here the bulk of two runs is compared on grid points.
    """
    z, phi = np.asarray(z, float), np.asarray(phi, float)
    if not np.isfinite(phi).any():
        return float("nan"), float("nan")
    idx = np.flatnonzero(np.isfinite(phi) & (phi >= phi_frac * np.nanmax(phi)))
    return float(z[idx[0]]), float(z[idx[-1]])


def bulk_range(ds, wall_d: float = 2.0, phi_frac: float = 0.5) -> tuple[float, float]:
    """The bulk [z_lo + wall_d d, z_hi - wall_d d] of a profiles.nc (peak_fraction_extent)."""
    lo, hi = peak_fraction_extent(ds["z"].values, ds["phi"].values, phi_frac)
    d = diameter_of(ds)
    eps = 1e-6 * d  # round-off: a grid point exactly wall_d d from the edge is in the bulk
    return lo + wall_d * d - eps, hi - wall_d * d + eps


def trimmed_bulk_mask(ds, wall_d: float = 2.0, phi_frac: float = 0.5) -> np.ndarray:
    """Grid points inside bulk_range: phi >= phi_frac max(phi), less wall_d diameters (d
    from the profile's d_ref) at each edge, both ends inclusive. Not `granflow.analysis.checks.bulk_mask`
    (phi > 0.8 max(phi) strictly, less margin_d = 3.5 diameters of the case's d)."""
    lo, hi = bulk_range(ds, wall_d, phi_frac)
    z = ds["z"].values
    return (z >= lo) & (z <= hi)

def comparison_mask(variant, refined, wall_d: float = 2.0, phi_frac: float = 0.5) -> np.ndarray:
    """Points of the refined grid in the bulk of both runs."""
    z = refined["z"].values
    lo_v, hi_v = bulk_range(variant, wall_d, phi_frac)
    return trimmed_bulk_mask(refined, wall_d, phi_frac) & (z >= lo_v) & (z <= hi_v)


def profile_errors(variant, refined, *, wall_d: float = 2.0, phi_frac: float = 0.5,
                   fields: Iterable[str] = PROFILE_FIELDS, min_points: int = 3) -> dict[str, Any]:
    """rel_l2_<f> of the variant against the refined run on the refined bulk grid."""
    z = refined["z"].values
    mask = comparison_mask(variant, refined, wall_d, phi_frac)
    out: dict[str, Any] = {"n_bulk": int(mask.sum())}
    for f in fields:
        if int(mask.sum()) < min_points:
            out[f"rel_l2_{f}"] = float("nan")
            continue
        a = interp_finite(z[mask], variant["z"].values, variant[f].values)
        out[f"rel_l2_{f}"] = rel_l2(a, refined[f].values[mask])
    return out


def fit_bulk(ds, *, wall_d: float = 2.0, phi_frac: float = 0.5, min_I_span: float = 3.0,
             max_rel_sigma: float = 0.5) -> dict[str, Any]:
    """mu(I) fit on the bulk points of one run; NaN parameters and a reason when ill-posed."""
    nan = {q: float("nan") for q in FIT_PARAMS}
    mask = trimmed_bulk_mask(ds, wall_d, phi_frac)
    mu = np.asarray(ds["mu"].values, float)[mask]
    I = np.asarray(ds["I"].values, float)[mask]
    ok = np.isfinite(mu) & np.isfinite(I) & (I > 0)
    n = int(ok.sum())
    if n < 4:
        return {**nan, "fit_status": f"ill-posed: {n} bulk points with I > 0 (< 4)"}
    span = float(I[ok].max() / I[ok].min())
    if span < min_I_span:
        return {**nan, "fit_status": (f"ill-posed: I spans x{span:.2g} over the bulk (< x{min_I_span:g}); "
                                      "one flow state cannot fix three mu(I) parameters")}
    from granflow.closure.baselines import fit_mu_I  # imports torch: only when a fit is possible

    try:
        fit = fit_mu_I(mu[ok], I[ok])
    except (RuntimeError, ValueError) as exc:
        return {**nan, "fit_status": f"ill-posed: fit failed ({exc})"}
    bounds = {"mu_s": (0.0, 2.0), "mu_2": (0.0, 5.0), "I_0": (1e-8, 1e3)}
    for q in FIT_PARAMS:
        lo, hi = bounds[q]
        v, e = fit[q], fit[f"{q}_err"]
        if min(abs(v - lo), abs(hi - v)) <= 1e-6 * max(1.0, abs(hi)):
            return {**nan, "fit_status": f"ill-posed: {q} = {v:.3g} on its bound"}
        if not np.isfinite(e) or e > max_rel_sigma * abs(v):
            return {**nan, "fit_status": f"ill-posed: {q} = {v:.3g} +- {e:.2g} (sigma > {max_rel_sigma:g} of it)"}
    return {**{q: fit[q] for q in FIT_PARAMS}, "fit_status": "ok"}


def fit_errors(fit_variant: dict, fit_refined: dict) -> dict[str, float]:
    return {f"rel_err_{q}": rel_err(fit_variant[q], fit_refined[q]) for q in FIT_PARAMS}


def compare(variant, refined, settings: dict | None = None, *, fit_variant=None, fit_refined=None) -> dict:
    """Every error of one variant against the refined run (profile rel L2 and fit params)."""
    s = settings_of(None) if settings is None else settings
    kw = dict(wall_d=s["wall_d"], phi_frac=s["phi_frac"])
    out = profile_errors(variant, refined, min_points=s["min_points"], **kw)
    fv = fit_variant or fit_bulk(variant, min_I_span=s["min_I_span"], max_rel_sigma=s["max_rel_sigma"], **kw)
    fr = fit_refined or fit_bulk(refined, min_I_span=s["min_I_span"], max_rel_sigma=s["max_rel_sigma"], **kw)
    out.update(fit_errors(fv, fr))
    out.update({q: fv[q] for q in FIT_PARAMS})
    out["fit_status"] = fv["fit_status"] if fv["fit_status"] != "ok" else (
        "ok" if fr["fit_status"] == "ok" else "refined run: " + fr["fit_status"])
    return out


def noise_floor(replicates: list, settings: dict | None = None, fits: list | None = None) -> dict[str, float]:
    """Mean of every error over ordered pairs of replicate runs (NaN with fewer than two)."""
    s = settings_of(None) if settings is None else settings
    out = {c: float("nan") for c in ERROR_COLUMNS}
    if len(replicates) < 2:
        return out
    kw = dict(wall_d=s["wall_d"], phi_frac=s["phi_frac"])
    if fits is None:
        fits = [fit_bulk(r, min_I_span=s["min_I_span"], max_rel_sigma=s["max_rel_sigma"], **kw) for r in replicates]
    values: dict[str, list[float]] = {c: [] for c in ERROR_COLUMNS}
    for i, j in itertools.permutations(range(len(replicates)), 2):
        e = compare(replicates[i], replicates[j], s, fit_variant=fits[i], fit_refined=fits[j])
        for c in ERROR_COLUMNS:
            if np.isfinite(e[c]):
                values[c].append(e[c])
    return {c: (float(np.mean(v)) if v else float("nan")) for c, v in values.items()}


def threshold(noise: float, tolerance: float, noise_factor: float = 1.0) -> float:
    """The error a variant may have: max(noise_factor * noise floor, tolerance); the
    tolerance if the noise floor is NaN."""
    return float(max(noise_factor * noise, tolerance)) if np.isfinite(noise) else float(tolerance)


def within_tolerance(errors: dict, noise: dict, tolerance: float, metrics: Iterable[str],
                     noise_factor: float = 1.0) -> tuple[bool, float]:
    """(within, worst ratio error/threshold) over the finite metrics; (False, nan) if none is finite."""
    ratios = []
    for m in metrics:
        col = METRIC_COLUMN[m]
        e = errors.get(col, float("nan"))
        if e is None or not np.isfinite(e):
            continue
        ratios.append(e / threshold(noise.get(col, float("nan")), tolerance, noise_factor))
    if not ratios:
        return False, float("nan")
    worst = float(max(ratios))
    return worst <= 1.0, worst



# ------------------------------------------------------------------- refined and recommended

def pick_refined(values: list[float], direction: str) -> int:
    """Index of the most refined value (direction 'max' or 'min'); it must be unique."""
    if direction not in ("max", "min"):
        raise ConvergenceError(f"refined direction must be 'max' or 'min', got {direction!r}")
    vals = np.asarray(values, float)
    target = vals.max() if direction == "max" else vals.min()
    idx = np.flatnonzero(np.isclose(vals, target, rtol=1e-12, atol=0))
    if len(idx) != 1:
        raise ConvergenceError(f"{len(idx)} runs share the most refined value {target:g}: "
                               "the comparison target must be unique")
    return int(idx[0])


def cheap_order(values: list[float], direction: str) -> list[int]:
    """Indices from the cheapest to the most refined value."""
    vals = np.asarray(values, float)
    order = np.argsort(vals, kind="stable")
    return [int(i) for i in (order if direction == "max" else order[::-1])]


def recommend(values: list[float], within: list[bool], direction: str, *, monotone: bool = True,
              costs: list[float] | None = None) -> int:
    """Index of the recommended variant of one choice (see the module docstring).

    The refined run is always acceptable (its error is zero by construction). With
    monotone, walk from the refined end to the cheap end and stop before the first
    failure; otherwise the cheapest within tolerance (by `costs`, ties by value).
    """
    order = cheap_order(values, direction)  # cheap -> refined
    refined = order[-1]
    ok = list(within)
    ok[refined] = True
    if monotone:
        best = refined
        for i in reversed(order):
            if not ok[i]:
                break
            best = i
        return best
    candidates = [i for i in order if ok[i]]
    if costs is None:
        return candidates[0]
    rank = {i: r for r, i in enumerate(order)}
    return min(candidates, key=lambda i: (costs[i], rank[i]))
