"""Scoring a solver profile against the DEM's profiles.nc, and the solve's cost.

The bed: the DEM's material spans z_bot..z_top, the outermost heights where phi crosses
half its bulk value (the 90th percentile; the rule of granflow.dataset.material_extent,
repeated here so that the solver depends on no closure module). Every DEM bin inside, wall
layers included, is compared with the solver at the same fraction of the bed height,
s = (z - z_bot) / (z_top - z_bot) (the solver's own bed height H may differ: `H_err_d`).

Per case (`compare`):
- ``rmse_log10_I_creeping`` / ``_flowing``: RMSE of log10 max(I, I_FLOOR) in decades over
  the DEM points with I < CREEP_I (1e-3, creeping) and I >= CREEP_I (flowing);
- ``vx_rmse_U``, ``vx_max_U``: |vx_solver - vx_DEM| / U over the whole bed, U the plate
  speed V (plate flows), the DEM's speed at z_top (chute) or its largest speed (vertical
  chute);
- each with its DEM noise floor, pooled over the same points: ``noise_vx_U`` =
  sqrt(mean vx_sem^2) / U; ``noise_log10_I_<zone>`` = sqrt(mean s_L^2) with the per-point
  half-width in decades s_L = (log10(I + I_sem) - log10(max(I - I_sem, I_FLOOR))) / 2
  (bounded where I_sem > I, where the DEM resolves no rate); and the ratios
  ``*_over_noise`` = RMSE / floor;
- ``phi_rmse``, ``H_err_d`` (solver bed height minus the DEM's, in mean diameters).
`loss` is what the end-to-end fits minimise on training cases (granflow.solver.fit).
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import numpy as np
import xarray as xr

from granflow.errors import InputError

CREEP_I = 1e-3
I_FLOOR = 1e-6
EXTENT_FRACTION = 0.5
# the end-to-end fits' loss: per case (vx_rmse_U / VX_SCALE)^2 + (rmse_log10_I / LOG_SCALE)^2,
# each error over a scale set before any fit: 5 % of U (the vx goal) and 0.25 decades
VX_SCALE, LOG_SCALE = 0.05, 0.25


def material_extent(z, phi, fraction: float = EXTENT_FRACTION) -> tuple[float, float]:
    """(z_bot, z_top): outermost crossings of fraction * (90th percentile of phi)."""
    z = np.asarray(z, float)
    ph = np.nan_to_num(np.asarray(phi, float), nan=0.0)
    if not np.any(ph > 0):
        raise InputError("phi is zero or NaN everywhere: no material in this profile")
    thr = fraction * np.percentile(ph[ph > 0], 90)
    above = np.flatnonzero(ph > thr)
    i0, i1 = above[0], above[-1]

    def cross(ia, ib):
        if ia < 0 or ia >= len(z):
            return float(z[ib])
        fa, fb = ph[ia] - thr, ph[ib] - thr
        return float(z[ia] + (z[ib] - z[ia]) * (-fa) / (fb - fa))

    return cross(i0 - 1, i0), cross(i1 + 1, i1)


def dem_profile(path, spec) -> dict:
    """The DEM points of one profiles.nc inside its bed (module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (a profiles.nc)")
    with xr.open_dataset(path, decode_times=False) as ds:
        need = [v for v in ("phi", "vx", "I", "vx_sem", "I_sem") if v not in ds]
        if need:
            raise InputError(f"{path}: profiles.nc lacks {', '.join(need)}")
        f = {k: np.asarray(ds[k].values, float) for k in ("phi", "vx", "vx_sem", "I", "I_sem", "p", "mu")}
        z = np.asarray(ds["z"].values, float)
    z_bot, z_top = material_extent(z, f["phi"])
    inside = (z >= z_bot) & (z <= z_top) & np.isfinite(f["vx"]) & np.isfinite(f["I"])
    if inside.sum() < 3:
        raise InputError(f"{path}: fewer than 3 finite points inside the bed")
    out = {k: v[inside] for k, v in f.items()}
    out.update(z=z[inside], s=(z[inside] - z_bot) / (z_top - z_bot), z_bot=z_bot, z_top=z_top,
               H=z_top - z_bot, path=str(path))
    if spec.plate:
        U = spec.V
    elif spec.flow == "chute":
        U = float(np.interp(z_top, z[np.isfinite(f["vx"])], f["vx"][np.isfinite(f["vx"])]))
    else:
        U = float(np.nanmax(np.abs(f["vx"])))
    out["U"] = U
    return out


def _log10(I):
    return np.log10(np.maximum(np.nan_to_num(np.asarray(I, float), nan=I_FLOOR), I_FLOOR))


def log_halfwidth(I, I_sem):
    I, s = np.maximum(np.asarray(I, float), 0.0), np.abs(np.asarray(I_sem, float))
    return 0.5 * (np.log10(np.maximum(I + s, I_FLOOR)) - np.log10(np.maximum(I - s, I_FLOOR)))


def on_dem_points(sol: dict, dem: dict) -> dict:
    """Solver fields at the DEM points (same fraction of the bed height)."""
    z = np.asarray(sol["z"], float)
    s = z / z[-1]
    return {"vx": np.interp(dem["s"], s, sol["vx"]),
            "log10_I": np.interp(dem["s"], s, _log10(sol["I"])),
            "phi": np.interp(dem["s"], s, sol["phi"])}


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else None


def compare(sol: dict, dem: dict, d_mean: float) -> dict:
    """Per-case metrics (module docstring). ``sol``: granflow.solver.core.solve_profile's
    dict or a solver Dataset."""
    if isinstance(sol, xr.Dataset):
        sol = {k: np.asarray(sol[k].values, float) for k in ("z", "vx", "I", "phi")}
    at = on_dem_points(sol, dem)
    U = dem["U"]
    L = _log10(dem["I"])
    sL = log_halfwidth(dem["I"], dem["I_sem"])
    out = {"U": U, "n_points": int(L.size)}
    e = (at["vx"] - dem["vx"]) / U
    out["vx_rmse_U"], out["vx_max_U"] = _rms(e), float(np.max(np.abs(e)))
    out["noise_vx_U"] = _rms(np.nan_to_num(dem["vx_sem"])) / U
    out["vx_rmse_over_noise"] = out["vx_rmse_U"] / out["noise_vx_U"] if out["noise_vx_U"] > 0 else None
    dl = at["log10_I"] - L
    out["rmse_log10_I"] = _rms(dl)
    for zone, sel in (("creeping", dem["I"] < CREEP_I), ("flowing", dem["I"] >= CREEP_I)):
        out[f"n_{zone}"] = int(sel.sum())
        r, nfl = _rms(dl[sel]), _rms(np.nan_to_num(sL[sel]))
        out[f"rmse_log10_I_{zone}"] = r
        out[f"noise_log10_I_{zone}"] = nfl
        out[f"rmse_log10_I_{zone}_over_noise"] = (r / nfl) if (r is not None and nfl) else None
    out["phi_rmse"] = _rms(at["phi"] - dem["phi"])
    out["H_err_d"] = float((sol["z"][-1] - dem["H"]) / d_mean)
    return out


def loss(metrics: dict) -> float:
    """The end-to-end fits' per-case loss (module docstring)."""
    return (metrics["vx_rmse_U"] / VX_SCALE) ** 2 + (metrics["rmse_log10_I"] / LOG_SCALE) ** 2


def dem_cpu_seconds(benchmarks: Path, case_name: str) -> dict:
    """The DEM's cost of one case from the workflow's Snakemake benchmark files
    (results/benchmarks/<stage>/<case>.tsv, columns s and cpu_time): per stage and summed."""
    out = {}
    for stage in ("simulate", "parse", "coarse_grain"):
        f = Path(benchmarks) / stage / f"{case_name}.tsv"
        if not f.is_file():
            continue
        head, row = (line.rstrip("\n").split("\t") for line in f.read_text().splitlines()[:2])
        rec = dict(zip(head, row))
        out[stage] = {"wall_s": float(rec["s"]), "cpu_s": float(rec.get("cpu_time", "nan"))}
    if out:
        out["total_cpu_s"] = float(sum(v["cpu_s"] for v in out.values()))
    return out


def solve_seconds(fn, repeats: int = 7) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls (process CPU time is not
    used: one core, the calls are single-threaded numpy/scipy)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def figure(dem: dict, sols: dict, path, *, title: str, d_mean: float) -> None:
    """vx / U, log10 I and phi against z / d: the DEM (with 2 SEM bars) and each solver
    profile of ``sols`` {label: solve_profile dict}, all on the DEM's bed fraction."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from granflow.atomic import atomic_path

    fig, ax = plt.subplots(1, 3, figsize=(11, 4), sharey=True)
    zd = (dem["z"] - dem["z_bot"]) / d_mean
    U = dem["U"]
    ax[0].errorbar(dem["vx"] / U, zd, xerr=2 * np.nan_to_num(dem["vx_sem"]) / U, fmt="k.",
                   ms=4, lw=0.8, label="DEM")
    L = _log10(dem["I"])
    ax[1].errorbar(L, zd, xerr=log_halfwidth(dem["I"], dem["I_sem"]) * 2, fmt="k.", ms=4, lw=0.8)
    ax[2].plot(dem["phi"], zd, "k.", ms=4)
    for label, sol in sols.items():
        zs = np.asarray(sol["z"]) / np.asarray(sol["z"])[-1] * dem["H"] / d_mean
        ax[0].plot(np.asarray(sol["vx"]) / U, zs, lw=1.4, label=label)
        ax[1].plot(_log10(sol["I"]), zs, lw=1.4)
        ax[2].plot(sol["phi"], zs, lw=1.4)
    ax[1].axvline(math.log10(CREEP_I), color="0.6", ls=":", lw=0.8)
    ax[0].set_xlabel("vx / U")
    ax[1].set_xlabel("log10 I")
    ax[2].set_xlabel("phi")
    ax[0].set_ylabel("z / d above the base (DEM bed height)")
    ax[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ pooling, intervals
def pooled(rows: list[dict]) -> dict:
    """Summary over cases of `compare`'s per-case metrics (rows carry ``case``; a row with
    ``error`` had no steady solution): the point-weighted RMS of each RMSE and noise floor
    (sqrt of the point-weighted mean square), the worst vx error, the ratios to the noise
    floors, and the cases."""
    out = {"n_cases": len(rows), "cases": [r["case"] for r in rows]}
    ok = [r for r in rows if "error" not in r]
    out["n_failed"] = len(rows) - len(ok)
    if not ok:
        return out

    def pool(key, nkey):
        num = sum(r[nkey] * r[key] ** 2 for r in ok if r.get(key) is not None and r[nkey])
        den = sum(r[nkey] for r in ok if r.get(key) is not None and r[nkey])
        return float(np.sqrt(num / den)) if den else None

    out["vx_rmse_U"] = pool("vx_rmse_U", "n_points")
    out["vx_max_U"] = max(r["vx_max_U"] for r in ok)
    out["noise_vx_U"] = pool("noise_vx_U", "n_points")
    for zone in ("creeping", "flowing"):
        out[f"rmse_log10_I_{zone}"] = pool(f"rmse_log10_I_{zone}", f"n_{zone}")
        out[f"noise_log10_I_{zone}"] = pool(f"noise_log10_I_{zone}", f"n_{zone}")
        out[f"n_{zone}"] = int(sum(r[f"n_{zone}"] for r in ok))
    for a, b in (("vx_rmse_U", "noise_vx_U"), ("rmse_log10_I_creeping", "noise_log10_I_creeping"),
                 ("rmse_log10_I_flowing", "noise_log10_I_flowing")):
        out[f"{a}_over_noise"] = (out[a] / out[b]) if out.get(a) is not None and out.get(b) else None
    out["phi_rmse"] = pool("phi_rmse", "n_points")
    out["H_err_d_mean"] = float(np.mean([r["H_err_d"] for r in ok]))
    return out


BOOT_METRICS = ("vx_rmse_U", "vx_max_U", "rmse_log10_I_creeping", "rmse_log10_I_flowing")


def bootstrap_pooled(rows: list[dict], *, n: int = 2000, seed: int = 0,
                     metrics=BOOT_METRICS) -> dict:
    """95 % percentile intervals over cases of `pooled`'s figures: whole cases resampled
    with replacement (a case's points move together), granflow.stats'
    resampler. {metric: [lo, hi]}; None for a metric with no value (and for one case,
    where a resample is the case itself: [value, value])."""
    from granflow.stats import percentile_bootstrap, percentile_interval

    ok = [r for r in rows if "error" not in r]
    if not ok:
        return {m: None for m in metrics}

    def statistic(pick):
        p = pooled([ok[i] for i in pick])
        return {m: (np.nan if p.get(m) is None else p[m]) for m in metrics}

    draws = percentile_bootstrap(np.arange(len(ok)), statistic, n=n, seed=seed)
    return {m: (None if np.all(np.isnan(draws[m])) else percentile_interval(draws[m]))
            for m in metrics}


def ensemble_points(members: list[dict], dem: dict, *, interval: float = 0.9) -> dict:
    """The ensemble's interval at the DEM points of one case: ``members`` are the solver
    profiles of the ensemble's closures (solve_profile dicts or Datasets). At each point
    the centre is the members' mean and the standard deviation sqrt(s_m^2 + s_d^2), s_m
    the members' spread (ddof 1) and s_d the DEM's standard error there (vx_sem; for log10
    I the half-width `log_halfwidth`); the interval is centre +- z sigma with z the normal
    quantile of (1 + interval) / 2. Returns the per-point arrays and the covered flags."""
    from scipy.stats import norm

    at = []
    for sol in members:
        if isinstance(sol, xr.Dataset):
            sol = {k: np.asarray(sol[k].values, float) for k in ("z", "vx", "I", "phi")}
        at.append(on_dem_points(sol, dem))
    zq = float(norm.ppf(0.5 * (1.0 + interval)))
    out = {"z_quantile": zq, "n_members": len(at)}
    dem_val = {"vx": np.asarray(dem["vx"], float), "log10_I": _log10(dem["I"])}
    dem_sd = {"vx": np.abs(np.nan_to_num(dem["vx_sem"])),
              "log10_I": np.nan_to_num(log_halfwidth(dem["I"], dem["I_sem"]))}
    for key in ("vx", "log10_I"):
        v = np.stack([a[key] for a in at])
        centre = v.mean(axis=0)
        spread = v.std(axis=0, ddof=1) if len(at) > 1 else np.zeros_like(centre)
        sigma = np.sqrt(spread ** 2 + dem_sd[key] ** 2)
        out[key] = {"centre": centre, "spread": spread, "sigma": sigma,
                    "covered": np.abs(dem_val[key] - centre) <= zq * sigma}
    return out


def coverage(points: list[dict]) -> dict:
    """Pooled coverage of `ensemble_points` over cases: the fraction of DEM points inside
    the interval, for vx and for log10 I, and both together (a point counts once per
    field), with the point counts and the median ratio of the members' spread to sigma."""
    out = {}
    both = []
    for key in ("vx", "log10_I"):
        cov = np.concatenate([p[key]["covered"] for p in points]) if points else np.zeros(0, bool)
        sig = np.concatenate([p[key]["sigma"] for p in points]) if points else np.zeros(0)
        spr = np.concatenate([p[key]["spread"] for p in points]) if points else np.zeros(0)
        both.append(cov)
        out[key] = {"coverage": float(cov.mean()) if cov.size else None, "n_points": int(cov.size),
                    "spread_share_median": float(np.nanmedian(spr / np.where(sig > 0, sig, np.nan)))
                    if cov.size and np.any(sig > 0) else None}
    allc = np.concatenate(both)
    out["all"] = {"coverage": float(allc.mean()) if allc.size else None, "n_points": int(allc.size)}
    return out
