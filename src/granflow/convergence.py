"""Convergence study: what every DEM choice costs and what it changes (issue 5).

Per *scene* (one flow at one reference parameter point) the study varies one choice at
a time around a reference run and compares every variant with the most refined run of
the same choice:

    choice               parameter             refined direction (the comparison target)
    steps_per_collision  steps_per_collision   max  (smallest dt: least integration error)
    kappa                kappa                 max  (stiffest: closest to rigid glass beads)
    lateral              lx_d (+ ly_d)         max  (widest: least finite-size effect)
    t_steady             t_steady              max  (longest transient removed before sampling)
    t_sample             t_sample              max  (longest averaging window)
    n_snapshots          n_snapshots           max  (densest sampling of the window)
    cg_width             width_d               min  (narrowest kernel: least smoothing bias,
                                                     w^2 f''/2 for the Gaussian; no new run)

Every direction is the expensive one, so within a choice cost grows toward the refined
end. The CG width is the one choice whose "refined" end is not obviously the truth: a
narrow kernel resolves grain layering and is noisier. The narrowest width tested is the
target because smoothing bias is the error a wider kernel adds; widths below ~0.5 d are
not continuum fields and should not be listed.

Errors (all on the refined run's z grid, restricted to the bulk: the material extent is
where phi >= `phi_frac` max(phi), and `wall_d` diameters are left out next to each wall
or surface; the variant is interpolated linearly onto that grid and the points outside
its own bulk are dropped too):

    rel_l2_<f> = ||f_variant - f_refined|| / ||f_refined||      f in vx, phi, mu, I
    rel_err_<q> = |q_variant - q_refined| / |q_refined|         q in mu_s, mu_2, I_0

with (mu_s, mu_2, I_0) from granflow.baselines.fit_mu_I on the bulk points of each run.
A fit is *ill-posed*, and its parameters NaN, when the bulk has fewer than 4 points with
I > 0, when I spans less than a factor `min_I_span` (uniform flows such as plane Couette
or a steady chute sit at one point of the mu(I) curve: three parameters cannot be read
from one point), when curve_fit fails, when a parameter ends on a bound, or when a
parameter's 1-sigma error exceeds `max_rel_sigma` of its value. `fit_status` says which.

Noise floor: the same errors between replicate seeds of the reference run, averaged
over ordered pairs (a, b), a != b. A variant is *within tolerance* when, for every
metric in `metrics` that is finite for it, error <= max(noise_factor * noise floor,
tolerance): a difference below the noise cannot be resolved by this study, and
`tolerance` (default 5 %) is accepted when the noise floor is smaller. noise_factor
defaults to 2: the noise floor is a *mean*, and the error of an unbiased variant is
distributed like one replicate pair's, so with a factor of 1 about half of the unbiased
variants would fail; below 2x the mean holds 90 to 97 % of them (a chi distribution with
1 to 3 degrees of freedom). NaN noise floors fall back to the tolerance; NaN errors
(ill-posed fits) are left out of the test. When noise_factor * noise floor exceeds the
tolerance, the reference is *underpowered* and the recommendations say so.

Shared trajectories: LAMMPS on one rank is deterministic, so runs with the same seed,
dt and box that differ only in t_steady, t_sample or n_snapshots follow the *same*
trajectory and sample different windows or subsets of it. Their differences hold the
effect of the choice without the seed noise (common random numbers), which makes the
noise-floor test lenient by about one replicate variance. Runs that change dt, kn or the
box diverge chaotically and are independent realisations. The CG-width variants
coarse-grain the very same particles, so their error is pure smoothing bias.

Cost: wall and CPU seconds from the Snakemake benchmark files of simulate, parse and
coarse_grain (the CG-width variants: the reference's simulate and parse plus their own
coarse-graining), and atom-steps (case.yaml derived.atom_steps, deterministic). The
conventional setting is the reference scene with kn = 2e5 m g / d (Silbert et al. 2001;
m the small-grain mass, g = 9.81 m/s^2 as the unit even without gravity) and
dt = t_c/50; its atom-steps come from granflow.sweep.derive, and

    speedup_vs_conventional      = atom_steps(conventional) / atom_steps(variant)
    speedup_wall_vs_conventional = wall(conventional, estimated) / wall(variant)

where the conventional wall is its atom-steps at the reference replicates' measured
simulate throughput plus the reference's measured parse + CG wall.

Recommendation, per scene and choice: walking from the refined end toward the cheap end,
the last variant before the first one outside tolerance (`monotone: true`, the default:
a cheap variant that passes by luck after a more refined one failed is not trusted), or
the cheapest variant within tolerance (`monotone: false`). The combined setting applies
every simulation choice's recommendation to the reference scene at once; its cost is
computed, not measured, and the combination itself has not been run by this study.
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from granflow.atomic import atomic_path, write_text
from granflow.errors import InputError

PROFILE_FIELDS = ("vx", "phi", "mu", "I")
FIT_PARAMS = ("mu_s", "mu_2", "I_0")
ERROR_COLUMNS = tuple(f"rel_l2_{f}" for f in PROFILE_FIELDS) + tuple(f"rel_err_{q}" for q in FIT_PARAMS)
METRIC_COLUMN = {**{f: f"rel_l2_{f}" for f in PROFILE_FIELDS}, **{q: f"rel_err_{q}" for q in FIT_PARAMS}}

# parameter -> direction of the most refined run ("max": the largest value is refined)
REFINED = {
    "steps_per_collision": "max",
    "kappa": "max",
    "lx_d": "max",
    "ly_d": "max",
    "t_steady": "max",
    "t_sample": "max",
    "n_snapshots": "max",
    "width_d": "min",
}
# choice name -> (parameter, parameters that may change with it)
CHOICES = {
    "steps_per_collision": ("steps_per_collision", ("dt",)),
    "kappa": ("kappa", ("kn",)),
    "lateral": ("lx_d", ("ly_d",)),
    "t_steady": ("t_steady", ()),
    "t_sample": ("t_sample", ()),
    "n_snapshots": ("n_snapshots", ()),
    "cg_width": ("width_d", ()),
}
SIMULATION_PARAMETERS = ("steps_per_collision", "kappa", "lx_d", "ly_d", "t_steady", "t_sample",
                         "n_snapshots")

DEFAULT_SETTINGS: dict[str, Any] = {
    "tolerance": 0.05,
    "noise_factor": 2.0,
    "wall_d": 2.0,
    "phi_frac": 0.5,
    "metrics": ["vx", "phi", "mu", "mu_s", "mu_2", "I_0"],
    "monotone": True,
    "min_I_span": 3.0,
    "max_rel_sigma": 0.5,
    "min_points": 3,
    "pareto_cost": "atom_steps",
    "conventional": {"kn_mgd": 2.0e5, "steps_per_collision": 50, "g": 9.81},
}


class ConvergenceError(InputError):
    """A convergence block that cannot be evaluated; the message names the scene and key."""


def settings_of(conv: dict | None) -> dict[str, Any]:
    """The convergence block's settings with the defaults filled in."""
    conv = conv or {}
    out = copy.deepcopy(DEFAULT_SETTINGS)
    for key, value in conv.items():
        if key == "flows":
            continue
        if key == "conventional":
            unknown = set(value or {}) - set(out["conventional"])
            if unknown:
                raise ConvergenceError(f"convergence.conventional: unknown key(s) {sorted(unknown)} "
                                       "(kn_mgd, steps_per_collision, g)")
            try:
                out["conventional"].update({k: float(v) for k, v in (value or {}).items()})
            except (TypeError, ValueError):
                raise ConvergenceError(f"convergence.conventional: numbers expected, got {value!r} "
                                       "(kn_mgd, steps_per_collision, g)") from None
        elif key in out:
            out[key] = value
        else:
            raise ConvergenceError(f"convergence.{key}: unknown key (known: flows, "
                                   f"{', '.join(sorted(DEFAULT_SETTINGS))})")
    unknown = [m for m in out["metrics"] if m not in METRIC_COLUMN]
    if unknown:
        raise ConvergenceError(f"convergence.metrics: unknown {unknown} (choose from {list(METRIC_COLUMN)})")
    if out["pareto_cost"] not in ("atom_steps", "cpu_s", "wall_s"):
        raise ConvergenceError("convergence.pareto_cost: atom_steps, cpu_s or wall_s")
    return out


# ----------------------------------------------------------------------------- metrics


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


def material_extent(z, phi, phi_frac: float = 0.5) -> tuple[float, float]:
    """[z_lo, z_hi]: first and last grid point where phi >= phi_frac * max(phi)."""
    z, phi = np.asarray(z, float), np.asarray(phi, float)
    if not np.isfinite(phi).any():
        return float("nan"), float("nan")
    idx = np.flatnonzero(np.isfinite(phi) & (phi >= phi_frac * np.nanmax(phi)))
    return float(z[idx[0]]), float(z[idx[-1]])


def bulk_range(ds, wall_d: float = 2.0, phi_frac: float = 0.5) -> tuple[float, float]:
    """The bulk [z_lo + wall_d d, z_hi - wall_d d] of a profiles.nc."""
    lo, hi = material_extent(ds["z"].values, ds["phi"].values, phi_frac)
    d = diameter_of(ds)
    eps = 1e-6 * d  # round-off: a grid point exactly wall_d d from the edge is in the bulk
    return lo + wall_d * d - eps, hi - wall_d * d + eps


def bulk_mask(ds, wall_d: float = 2.0, phi_frac: float = 0.5) -> np.ndarray:
    lo, hi = bulk_range(ds, wall_d, phi_frac)
    z = ds["z"].values
    return (z >= lo) & (z <= hi)


def interp_finite(z_to, z_from, f_from) -> np.ndarray:
    """Linear interpolation through the finite points of f_from; NaN outside their span."""
    z_from, f_from = np.asarray(z_from, float), np.asarray(f_from, float)
    z_to = np.asarray(z_to, float)
    ok = np.isfinite(f_from)
    if ok.sum() < 2:
        return np.full(z_to.shape, np.nan)
    zs, fs = z_from[ok], f_from[ok]
    out = np.interp(z_to, zs, fs)
    out[(z_to < zs[0]) | (z_to > zs[-1])] = np.nan
    return out


def comparison_mask(variant, refined, wall_d: float = 2.0, phi_frac: float = 0.5) -> np.ndarray:
    """Points of the refined grid in the bulk of both runs."""
    z = refined["z"].values
    lo_v, hi_v = bulk_range(variant, wall_d, phi_frac)
    return bulk_mask(refined, wall_d, phi_frac) & (z >= lo_v) & (z <= hi_v)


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
    mask = bulk_mask(ds, wall_d, phi_frac)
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
    from granflow.baselines import fit_mu_I  # imports torch: only when a fit is possible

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


# ------------------------------------------------------------------------------ cost


def conventional_parameters(flow: str, parameters: dict, conventional: dict | None = None) -> dict:
    """The scene's parameters at the conventional setting kn = 2e5 m g/d, dt = t_c/50."""
    from granflow.sweep import masses

    conv = {**DEFAULT_SETTINGS["conventional"], **(conventional or {})}
    p = dict(parameters)
    m = masses(flow, p)["small"]
    p["kn"] = float(conv["kn_mgd"]) * m * float(conv["g"]) / p["d"]
    p["steps_per_collision"] = float(conv["steps_per_collision"])
    p["dt"] = None
    return p


def atom_steps_of(flow: str, parameters: dict) -> float:
    from granflow.sweep import derive

    return float(derive(flow, parameters, where="convergence")["atom_steps"])


def conventional_atom_steps(flow: str, parameters: dict, conventional: dict | None = None) -> float:
    return atom_steps_of(flow, conventional_parameters(flow, parameters, conventional))


def read_benchmark(path: str | Path | None) -> dict[str, float]:
    """Wall (s) and CPU (cpu_time) seconds of a Snakemake benchmark tsv (mean over repeats)."""
    nan = {"s": float("nan"), "cpu_time": float("nan")}
    if path is None or not Path(path).exists():
        return nan
    with open(path) as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    if not rows:
        return nan
    out = {}
    for key in nan:
        vals = [float(r[key]) for r in rows if r.get(key) not in (None, "", "NA", "-")]
        out[key] = float(np.mean(vals)) if vals else float("nan")
    return out


def member_cost(member: dict) -> dict[str, float]:
    """Summed wall and CPU seconds of a member's jobs; simulate alone beside them."""
    b = {stage: read_benchmark(p) for stage, p in (member.get("benchmarks") or {}).items()}
    sim = b.get("simulate", {"s": float("nan"), "cpu_time": float("nan")})
    stages = list(b.values())
    wall = float(sum(x["s"] for x in stages)) if stages else float("nan")
    cpu = float(sum(x["cpu_time"] for x in stages)) if stages else float("nan")
    post = [x for k, x in b.items() if k != "simulate"]
    return {"wall_s": wall, "cpu_s": cpu, "wall_simulate_s": sim["s"], "cpu_simulate_s": sim["cpu_time"],
            "wall_post_s": float(sum(x["s"] for x in post)) if post else float("nan")}


# ------------------------------------------------------------------------------- plan


def _norm_choice(scene: str, choice: str, spec) -> dict:
    if isinstance(spec, list):
        spec = {"studies": spec}
    spec = dict(spec or {})
    default_param, default_also = CHOICES.get(choice, (choice, ()))
    parameter = spec.get("parameter", default_param)
    out = {
        "parameter": parameter,
        "also": list(spec.get("also", default_also)),
        "refined": spec.get("refined", REFINED.get(parameter)),
        "studies": list(spec.get("studies", [])),
        "widths": [float(w) for w in spec.get("widths", [])],
    }
    if out["refined"] not in ("max", "min"):
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: say `refined: max` or "
                               f"`refined: min` for parameter {parameter!r}")
    if parameter == "width_d":
        if not out["widths"]:
            raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: list `widths` (CG widths in d)")
    elif not out["studies"]:
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: list the `studies` that vary "
                               f"{parameter!r}")
    unknown = set(spec) - {"parameter", "also", "refined", "studies", "widths"}
    if unknown:
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: unknown key(s) {sorted(unknown)}")
    return out


def _value(case, parameter: str) -> float:
    # the configured number where it sets the choice; the derived one where kn or dt override it
    if parameter == "kappa" and case.parameters.get("kn"):
        return float(case.derived["kappa"])
    if parameter == "steps_per_collision" and case.parameters.get("dt"):
        return float(case.derived["steps_per_collision"])
    return float(case.parameters[parameter])


def _setting(case, parameter: str, also: list[str]) -> str:
    """'lx_d=9, ly_d=8': the choice's parameter and its companions that are set."""
    keys = [parameter, *also]
    return ", ".join(f"{k}={_fmt(case.parameters[k])}" for k in keys if case.parameters.get(k) is not None)


def width_tag(width: float) -> str:
    return f"{width:g}"


def plan(conv: dict, cases, results: str = "results") -> dict:
    """Resolve a convergence block against the expanded cases (granflow.sweep.expand).

    Returns plain data (JSON-able): per scene the reference case, its replicates, and per
    choice the members with their value, profiles.nc, benchmark files and atom-steps;
    plus the CG jobs the workflow must run. Raises ConvergenceError when a choice study
    changes anything but its parameter, or a reference study varies a parameter.
    """
    if isinstance(cases, dict):
        cases = list(cases.values())
    settings = settings_of(conv)
    by_study: dict[str, list] = {}
    for c in cases:
        by_study.setdefault(c.study, []).append(c)
    flows = (conv or {}).get("flows") or {}
    if not flows:
        raise ConvergenceError("convergence.flows: name at least one scene (flow label -> reference, choices)")

    def paths(case) -> dict:
        run = f"{results}/runs/{case.name}"
        return {
            "profiles": f"{run}/profiles.nc",
            "case_yaml": f"{run}/case.yaml",
            "run_yaml": f"{run}/run.yaml",
            "benchmarks": {stage: f"{results}/benchmarks/{stage}/{case.name}.tsv"
                           for stage in ("simulate", "parse", "coarse_grain")},
        }

    scenes: dict[str, Any] = {}
    cg_jobs: list[dict] = []
    for label, spec in flows.items():
        where = f"convergence.flows.{label}"
        spec = spec or {}
        ref_study = spec.get("reference", f"{label}_ref")
        refs = sorted(by_study.get(ref_study, []), key=lambda c: c.seed)
        if not refs:
            raise ConvergenceError(f"{where}.reference: no study named {ref_study!r} in `studies`")
        if any(c.varied for c in refs):
            raise ConvergenceError(f"{where}.reference: study {ref_study!r} varies "
                                   f"{sorted(refs[0].varied)}; the reference is one parameter point "
                                   "(replicates come from `seeds`)")
        ref = refs[0]
        flow = ref.flow
        ref_member = {"id": ref.name, "case": ref.name, "kind": "run", "is_reference": True,
                      "atom_steps": float(ref.derived["atom_steps"]), "parameters": dict(ref.parameters),
                      **paths(ref)}
        choices: dict[str, Any] = {}
        for choice, cspec in (spec.get("choices") or {}).items():
            c = _norm_choice(label, choice, cspec)
            param = c["parameter"]
            if param == "width_d":
                ref_w = float(ref.coarse_grain.get("width_d", 1.0))
                members = [{**ref_member, "value": ref_w, "setting": f"width_d={ref_w:g}"}]
                for w in c["widths"]:
                    if math.isclose(w, ref_w):
                        continue
                    tag = width_tag(w)
                    prof = f"{results}/convergence/{label}/cg_width~{tag}/profiles.nc"
                    members.append({
                        "id": f"{ref.name}@cg_width~{tag}", "case": ref.name, "kind": "cg", "is_reference": False,
                        "value": w, "setting": f"width_d={w:g}", "atom_steps": ref_member["atom_steps"],
                        "profiles": prof, "case_yaml": ref_member["case_yaml"], "run_yaml": ref_member["run_yaml"],
                        "benchmarks": {"simulate": ref_member["benchmarks"]["simulate"],
                                       "parse": ref_member["benchmarks"]["parse"],
                                       "coarse_grain": f"{results}/benchmarks/convergence_cg/{label}/cg_width~{tag}.tsv"},
                    })
                    cg_jobs.append({"scene": label, "width": tag, "case": ref.name, "profiles": prof})
            else:
                members = [{**ref_member, "value": _value(ref, param), "setting": _setting(ref, param, c["also"])}]
                allowed = {param, *c["also"], "seed", "ranks"}  # ranks: same physics, other cost
                if param == "kappa":
                    allowed |= {"kn"}
                if param == "steps_per_collision":
                    allowed |= {"dt"}
                for study in c["studies"]:
                    if study not in by_study:
                        raise ConvergenceError(f"{where}.choices.{choice}: no study named {study!r} in `studies`")
                    for case in by_study[study]:
                        if case.flow != flow:
                            raise ConvergenceError(f"{where}.choices.{choice}: study {study!r} is flow "
                                                   f"{case.flow!r}, the reference is {flow!r}")
                        diff = sorted(k for k in set(case.parameters) | set(ref.parameters)
                                      if case.parameters.get(k) != ref.parameters.get(k) and k not in allowed)
                        if diff:
                            raise ConvergenceError(
                                f"{where}.choices.{choice}: case {case.name} differs from the reference "
                                f"{ref.name} in {diff}, not only in {param!r}: vary one choice at a time")
                        if case.coarse_grain != ref.coarse_grain:
                            raise ConvergenceError(f"{where}.choices.{choice}: case {case.name} coarse-grains "
                                                   "differently from the reference")
                        members.append({
                            "id": case.name, "case": case.name, "kind": "run", "is_reference": False,
                            "value": _value(case, param),
                            "setting": _setting(case, param, c["also"]),
                            "atom_steps": float(case.derived["atom_steps"]),
                            "parameters": dict(case.parameters), **paths(case)})
            values = [m["value"] for m in members]
            try:
                refined = pick_refined(values, c["refined"])
            except ConvergenceError as exc:
                raise ConvergenceError(f"{where}.choices.{choice}: {exc}") from None
            choices[choice] = {**c, "members": members, "refined_index": refined}
        if not choices:
            raise ConvergenceError(f"{where}.choices: name at least one choice")
        scenes[label] = {
            "flow": flow,
            "reference": ref_member,
            "replicates": [{"case": r.name, **paths(r)} for r in refs],
            "parameters": dict(ref.parameters),
            "coarse_grain": dict(ref.coarse_grain),
            "conventional_atom_steps": conventional_atom_steps(flow, ref.parameters, settings["conventional"]),
            "choices": choices,
        }
    return {"settings": settings, "scenes": scenes, "cg_jobs": cg_jobs, "results": results}


def plan_inputs(p: dict) -> dict[str, list[str]]:
    """Every file the report reads, grouped (profiles, benchmarks), deduplicated, ordered."""
    profiles, benches = [], []
    for scene in p["scenes"].values():
        for r in scene["replicates"]:
            profiles.append(r["profiles"])
            benches += list(r["benchmarks"].values())
        for ch in scene["choices"].values():
            for m in ch["members"]:
                profiles.append(m["profiles"])
                benches += list(m["benchmarks"].values())
    return {"profiles": list(dict.fromkeys(profiles)), "benchmarks": list(dict.fromkeys(benches))}


# ------------------------------------------------------------------------------ table


def _open(path: str):
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return ds.load()


def build_table(p: dict, loader=_open) -> tuple[list[dict], dict]:
    """One row per (scene, choice, member); and per scene its noise floor and throughput."""
    s = p["settings"]
    kw = dict(wall_d=s["wall_d"], phi_frac=s["phi_frac"], min_I_span=s["min_I_span"],
              max_rel_sigma=s["max_rel_sigma"])
    cache: dict[str, Any] = {}
    fits: dict[str, dict] = {}

    def get(path):
        if path not in cache:
            cache[path] = loader(path)
            fits[path] = fit_bulk(cache[path], **kw)
        return cache[path], fits[path]

    rows: list[dict] = []
    scene_info: dict[str, dict] = {}
    for label, scene in p["scenes"].items():
        reps = [get(r["profiles"]) for r in scene["replicates"]]
        noise = noise_floor([r[0] for r in reps], s, fits=[r[1] for r in reps])
        # measured throughput of the reference (mean over replicates) -> conventional wall estimate
        rep_costs = [member_cost(r) for r in scene["replicates"]]
        sim_walls = [c["wall_simulate_s"] for c in rep_costs if np.isfinite(c["wall_simulate_s"])]
        post_walls = [c["wall_post_s"] for c in rep_costs if np.isfinite(c["wall_post_s"])]
        ref_as = scene["reference"]["atom_steps"]
        conv_as = scene["conventional_atom_steps"]
        if sim_walls:
            throughput = ref_as / float(np.mean(sim_walls))
            conv_wall = conv_as / throughput + (float(np.mean(post_walls)) if post_walls else 0.0)
        else:
            throughput, conv_wall = float("nan"), float("nan")
        scene_info[label] = {"noise": noise, "throughput_atom_steps_per_s": throughput,
                             "conventional_wall_s": conv_wall, "conventional_atom_steps": conv_as,
                             "n_replicates": len(reps)}
        for choice, ch in scene["choices"].items():
            members = ch["members"]
            refined = members[ch["refined_index"]]
            ds_r, fit_r = get(refined["profiles"])
            for m in members:
                ds_m, fit_m = get(m["profiles"])
                err = compare(ds_m, ds_r, s, fit_variant=fit_m, fit_refined=fit_r)
                within, worst = within_tolerance(err, noise, s["tolerance"], s["metrics"], s["noise_factor"])
                cost = member_cost(m)
                row = {
                    "flow": label, "flow_type": scene["flow"], "choice": choice, "parameter": ch["parameter"],
                    "value": m["value"], "setting": m["setting"], "case": m["case"], "variant": m["id"],
                    "is_reference": bool(m["is_reference"]), "is_refined": m is refined,
                    "refined_value": refined["value"], "n_bulk": err["n_bulk"],
                    **{c: err[c] for c in ERROR_COLUMNS},
                    **{q: err[q] for q in FIT_PARAMS}, "fit_status": err["fit_status"],
                    **{f"noise_{c}": noise[c] for c in ERROR_COLUMNS},
                    "worst_ratio": worst, "within_tolerance": bool(within),
                    **cost,
                    "atom_steps": m["atom_steps"], "conventional_atom_steps": conv_as,
                    "speedup_vs_conventional": conv_as / m["atom_steps"],
                    "speedup_wall_vs_conventional": (conv_wall / cost["wall_s"]
                                                     if np.isfinite(cost["wall_s"]) and cost["wall_s"] > 0
                                                     else float("nan")),
                }
                rows.append(row)
    return rows, scene_info


def recommendations(p: dict, rows: list[dict]) -> list[dict]:
    """Per scene and choice the recommended value; then the combined setting of the scene."""
    s = p["settings"]
    out = []
    for label, scene in p["scenes"].items():
        combined = dict(scene["parameters"])
        cg_width = scene["coarse_grain"].get("width_d", 1.0)
        for choice, ch in scene["choices"].items():
            sub = [r for r in rows if r["flow"] == label and r["choice"] == choice]
            values = [r["value"] for r in sub]
            idx = recommend(values, [r["within_tolerance"] for r in sub], ch["refined"],
                            monotone=bool(s["monotone"]), costs=[r["atom_steps"] for r in sub])
            r = sub[idx]
            ref = next(x for x in sub if x["is_reference"])
            only_refined = r["is_refined"] and len(sub) > 1
            out.append({
                "flow": label, "choice": choice, "parameter": ch["parameter"],
                "reference_value": ref["value"], "refined_value": r["refined_value"],
                "recommended_value": r["value"], "setting": r["setting"], "variant": r["variant"],
                "worst_ratio": r["worst_ratio"], "atom_steps": r["atom_steps"],
                "speedup_vs_conventional": r["speedup_vs_conventional"],
                "speedup_wall_vs_conventional": r["speedup_wall_vs_conventional"],
                "note": ("only the refined run passes: not converged over the tested range" if only_refined
                         else ""),
            })
            if ch["parameter"] == "width_d":
                cg_width = r["value"]
            elif ch["parameter"] in SIMULATION_PARAMETERS:
                member = next(m for m in ch["members"] if m["id"] == r["variant"])
                if member["kind"] == "run":
                    # take the parameter (and its companions) from that member's case
                    case_params = _case_parameters(member, p)
                    for k in [ch["parameter"], *ch["also"]]:
                        if k in case_params:
                            combined[k] = case_params[k]
                    if ch["parameter"] == "kappa":
                        combined["kn"] = case_params.get("kn")
                    if ch["parameter"] == "steps_per_collision":
                        combined["dt"] = case_params.get("dt")
        as_comb = atom_steps_of(scene["flow"], combined)
        conv = scene["conventional_atom_steps"]
        keys = [k for k in SIMULATION_PARAMETERS if combined.get(k) != scene["parameters"].get(k)]
        note = "every recommendation at once; computed, not run (interactions untested)"
        loud = underpowered(rows, label, s)
        if loud:
            note += "; UNDERPOWERED: " + loud
        out.append({
            "flow": label, "choice": "combined", "parameter": "+".join(keys) or "-",
            "reference_value": float("nan"), "refined_value": float("nan"), "recommended_value": float("nan"),
            "setting": ", ".join(f"{k}={combined[k]:g}" for k in SIMULATION_PARAMETERS if k in combined)
            + f", width_d={cg_width:g}",
            "variant": "", "worst_ratio": float("nan"), "atom_steps": as_comb,
            "speedup_vs_conventional": conv / as_comb, "speedup_wall_vs_conventional": float("nan"),
            "note": note,
        })
    return out


def underpowered(rows: list[dict], label: str, settings: dict) -> str:
    """'' or which noise floors exceed the tolerance: errors below them are not resolved,
    so 'within tolerance' means 'hidden by noise' (a longer or wider reference is needed)."""
    row = next((r for r in rows if r["flow"] == label), None)
    if row is None:
        return ""
    loud = []
    for m in settings["metrics"]:
        n = row.get(f"noise_{METRIC_COLUMN[m]}", float("nan"))
        if np.isfinite(n) and settings["noise_factor"] * n > settings["tolerance"]:
            loud.append(f"{m} {n:.2g}")
    if not loud:
        return ""
    return (f"noise floor ({', '.join(loud)}) x {settings['noise_factor']:g} exceeds the "
            f"{settings['tolerance']:.0%} tolerance")


def _case_parameters(member: dict, p: dict) -> dict:
    """Resolved parameters of a member's case: from the plan if carried, else its case.yaml."""
    if "parameters" in member:
        return member["parameters"]
    import yaml

    return (yaml.safe_load(Path(member["case_yaml"]).read_text()) or {}).get("parameters", {})


# ------------------------------------------------------------------------------ output


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)


def write_csv(rows: list[dict], path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not rows:
        write_text(path, "")
        return
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(v) for k, v in r.items()})


def recommendations_markdown(recs: list[dict], scene_info: dict, settings: dict) -> str:
    f = settings["noise_factor"]
    lines = [
        f"Cheapest setting per choice whose error (rel. L2 of vx, phi, mu in the bulk; mu(I) "
        f"parameters where identifiable) stays within max({f:g} x noise floor, {settings['tolerance']:.0%}) "
        "of the most refined run; speed-up in atom-steps against the conventional setting "
        "(kn = 2e5 m g/d, dt = t_c/50) of the same scene.", "",
        "| flow | choice | reference | recommended | worst error/threshold | speed-up vs conventional | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in recs:
        if r["choice"] == "combined":
            lines.append(f"| {r['flow']} | **combined** | | {r['setting']} | | "
                         f"**{r['speedup_vs_conventional']:.3g}x** | {r['note']} |")
        else:
            name = r["choice"] if r["choice"] == r["parameter"] else f"{r['choice']} ({r['parameter']})"
            lines.append(f"| {r['flow']} | {name} | {r['reference_value']:g} | "
                         f"{r['recommended_value']:g} | {_fmt(r['worst_ratio'])} | "
                         f"{r['speedup_vs_conventional']:.3g}x | {r['note']} |")
    lines += ["", "Noise floor (mean pairwise error between replicate seeds of the reference):", "",
              "| flow | replicates | vx | phi | mu | I | mu_s | mu_2 | I_0 |", "|---|---|---|---|---|---|---|---|---|"]
    for label, info in scene_info.items():
        n = info["noise"]
        lines.append(f"| {label} | {info['n_replicates']} | " + " | ".join(_fmt(n[c]) for c in ERROR_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


MARKERS = {"steps_per_collision": "o", "kappa": "s", "lateral": "^", "t_steady": "v", "t_sample": "D",
           "n_snapshots": "P", "cg_width": "X"}


def plot_pareto(rows: list[dict], scene_info: dict, settings: dict, path: str | Path) -> None:
    """Cost against error, one curve per choice; rows: scenes, columns: vx, phi, mu."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fields = ["vx", "phi", "mu"]
    scenes = list(dict.fromkeys(r["flow"] for r in rows))
    cost_key = settings["pareto_cost"]
    fig = Figure(figsize=(4.2 * len(fields), 3.4 * max(1, len(scenes))), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(max(1, len(scenes)), len(fields), squeeze=False))
    tol = settings["tolerance"]
    for i, label in enumerate(scenes):
        noise = scene_info[label]["noise"]
        sub = [r for r in rows if r["flow"] == label]
        for j, f in enumerate(fields):
            ax = axes[i, j]
            col = f"rel_l2_{f}"
            pos = [r[col] for r in sub if np.isfinite(r[col]) and r[col] > 0]
            floor = min(pos + [tol] + ([noise[col]] if np.isfinite(noise[col]) and noise[col] > 0 else [])) / 3.0
            for k, choice in enumerate(dict.fromkeys(r["choice"] for r in sub)):
                pts = sorted((r for r in sub if r["choice"] == choice), key=lambda r: r[cost_key])
                x = np.array([r[cost_key] for r in pts], float)
                y = np.array([r[col] if r[col] > 0 else floor for r in pts], float)
                ln, = ax.plot(x, y, "-", marker=MARKERS.get(choice, "o"), color=f"C{k}", ms=5, lw=1,
                              label=choice)
                for r, xx, yy in zip(pts, x, y):
                    if r["is_refined"]:
                        ax.plot(xx, yy, marker=MARKERS.get(choice, "o"), mfc="white", mec=ln.get_color(), ms=7)
                    if r["is_reference"]:
                        ax.plot(xx, yy, "*", color="k", ms=9, zorder=5)
            if np.isfinite(noise[col]) and noise[col] > 0:
                ax.axhspan(floor / 10, noise[col], color="0.6", alpha=0.3, lw=0, label="noise floor")
                if settings["noise_factor"] != 1:
                    ax.axhline(settings["noise_factor"] * noise[col], color="0.4", ls=":", lw=1,
                               label=f"{settings['noise_factor']:g} x noise floor")
            ax.axhline(tol, color="k", ls="--", lw=0.8, label=f"{tol:.0%}")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_ylim(bottom=floor / 1.5)
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{label}: {f}", fontsize="medium")
            ax.set_xlabel({"atom_steps": "cost [atom-steps]", "cpu_s": "cost [CPU s]",
                           "wall_s": "cost [wall s]"}[cost_key])
            if j == 0:
                ax.set_ylabel("rel. L2 error vs refined")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize="small",
                   title="star: reference\nhollow: refined\n(plotted at the floor)", title_fontsize="x-small")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def plot_scene_profiles(p: dict, label: str, path: str | Path, loader=_open) -> None:
    """vx, phi, mu against z of every member of every choice (refined in black)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scene = p["scenes"][label]
    choices = list(scene["choices"])
    fields = ["vx", "phi", "mu"]
    fig = Figure(figsize=(3.2 * len(fields), 2.8 * len(choices)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(len(choices), len(fields), squeeze=False, sharey=True))
    s = p["settings"]
    for i, choice in enumerate(choices):
        ch = scene["choices"][choice]
        for k, m in enumerate(ch["members"]):
            ds = loader(m["profiles"])
            lo, hi = bulk_range(ds, s["wall_d"], s["phi_frac"])
            refined = k == ch["refined_index"]
            for j, f in enumerate(fields):
                ax = axes[i, j]
                ax.plot(ds[f].values, ds["z"].values * 1e3, color="k" if refined else f"C{k}",
                        lw=1.6 if refined else 1.0, label=f"{m['value']:g}" + (" (refined)" if refined else ""))
                if refined:
                    ax.axhspan(lo * 1e3, hi * 1e3, color="0.85", alpha=0.5, lw=0, zorder=0)
        for j, f in enumerate(fields):
            axes[i, j].set_xlabel(f)
            axes[i, j].grid(alpha=0.3)
        axes[i, 0].set_ylabel(f"{choice}\nz [mm]")
        axes[i, -1].legend(fontsize="x-small", title=ch["parameter"], title_fontsize="x-small")
    fig.suptitle(f"{label}: profiles of every variant (shaded: bulk of the refined run)", fontsize="medium")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)


def write_reports(p: dict, outputs: dict, loader=_open) -> tuple[list[dict], list[dict]]:
    """speed_vs_error.csv, recommendations.csv/.md, pareto.png (+ per-scene profile plots).

    outputs: {"table", "recommendations", "recommendations_md", "pareto"} and optionally
    {"profiles": {scene: png}}; returns (rows, recommendations).
    """
    rows, scene_info = build_table(p, loader)
    recs = recommendations(p, rows)
    write_csv(rows, outputs["table"])
    write_csv(recs, outputs["recommendations"])
    write_text(outputs["recommendations_md"], recommendations_markdown(recs, scene_info, p["settings"]))
    plot_pareto(rows, scene_info, p["settings"], outputs["pareto"])
    for label, png in (outputs.get("profiles") or {}).items():
        plot_scene_profiles(p, label, png, loader)
    for label, info in scene_info.items():
        print(f"{label}: {info['n_replicates']} replicates, noise floor "
              + ", ".join(f"{c[7:]}={info['noise'][c]:.3g}" for c in ERROR_COLUMNS[:4])
              + f"; conventional {info['conventional_atom_steps']:.3g} atom-steps")
    for r in recs:
        print(f"  {r['flow']:>16s} {r['choice']:>20s}: {r['setting']}  "
              f"(speed-up {r['speedup_vs_conventional']:.3g}x) {r['note']}")
    return rows, recs


def report_paths(outdir: str | Path, scenes: Iterable[str]) -> dict:
    outdir = Path(outdir)
    return {"table": str(outdir / "speed_vs_error.csv"),
            "recommendations": str(outdir / "recommendations.csv"),
            "recommendations_md": str(outdir / "recommendations.md"),
            "pareto": str(outdir / "pareto.png"),
            "profiles": {s: str(outdir / f"convergence_{s}.png") for s in scenes}}


# -------------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    """granflow convergence CONFIG: the reports from an existing results folder."""
    import argparse

    from granflow import sweep

    ap = argparse.ArgumentParser(prog="granflow convergence",
                                 description="speed against error of every DEM choice (reports from results/)")
    ap.add_argument("config", help="a config with a `convergence:` block (config/convergence.yaml)")
    ap.add_argument("--results", default=None, help="results folder (default: the config's `results`)")
    ap.add_argument("--outdir", default=None, help="where the reports go (default RESULTS/reports)")
    ap.add_argument("--plan", action="store_true", help="print the resolved plan (JSON) and stop")
    args = ap.parse_args(argv)
    try:
        config = sweep.resolve(args.config)  # merged over config/config.yaml, as Snakemake does
        conv = config.pop("convergence", None)
        if not conv:
            raise ConvergenceError(f"{args.config}: no `convergence:` block")
        results = args.results or config.get("results", "results")
        cases = sweep.expand(config)
        p = plan(conv, cases, results)
        if args.plan:
            print(json.dumps(p, indent=1))
            return 0
        missing = [f for f in plan_inputs(p)["profiles"] if not Path(f).exists()]
        if missing:
            raise ConvergenceError(f"{len(missing)} profiles.nc missing, e.g. {missing[0]}: run the workflow first")
        write_reports(p, report_paths(args.outdir or f"{results}/reports", p["scenes"]))
    except (InputError, OSError) as exc:
        from granflow.errors import report

        return report("granflow convergence", exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
