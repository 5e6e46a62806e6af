"""Pool the seeds of one parameter point into an ensemble profile.

A *point* is a case name without its seed: `<study>/<k1>~<v1>_..._seed~<s>` (granflow.config.sweep)
-> `<study>/<k1>~<v1>_...` (`<study>/base` when the study varies nothing). A point run with
two or more seeds (study key `seeds: [1, 2, 3]`) gets

    results/ensembles/<point>/profiles.nc   (profiles{grid}.nc: also for the fine grid)
    results/ensembles/<point>/case.yaml

The members are the point's steady seeds (granflow.analysis.stationarity verdict steady, or unknown
for a folder without thermo); an unsteady or arrested seed is left out with a WARNING. Every
member is interpolated linearly onto one grid (the spacing of the first member, spanning
all of them; NaN outside a member's own grid), then per variable and grid point over the
S members with a finite value:

    mean      x = (1/S) sum_s x_s
    spread    s_b = std(x_s, ddof=1): between-seed standard deviation   (<name>_seed_sd)
    SEM       sqrt(max(s_b^2, mean_s(sem_s^2)) / S)                      (<name>_sem)

The SEM is that of a random-effects mean, x_s = mu + a_s + e_s: the between-seed variance
s_b^2 estimates var(a) + var(e) but from S - 1 = 2 degrees of freedom with three seeds,
so it is floored by the members' own time-averaging variance mean(sem_s^2), which it can
never be below in expectation. Attributes: those the members share, `case` (the point),
`n_seeds`, `seeds`, `members`, `left_out` (JSON: member -> reason), and per member
`tau_int_s`/`n_eff` summed as `n_eff` (total effective samples) and `tau_int_s` (max).
case.yaml: the first member's, with `case` the point, `seed` dropped from `parameters`,
`n_seeds`, `seeds`, `members` and `steady` (verdict steady when any member is; otherwise
that of the first member, so the dataset excludes the point with its reason).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import xarray as xr

from granflow.analysis.stationarity import case_steady
from granflow.config.case import Case
from granflow.errors import InputError

SEED_RE = re.compile(r"(?:^|_)seed~([^_/]+)$")
POOLED = ("steady", "unknown")


def point_of(case_name: str) -> str:
    """`couette/V~0.1_seed~2` -> `couette/V~0.1`; `chute/seed~1` -> `chute/base`."""
    study, _, label = str(case_name).rpartition("/")
    base = SEED_RE.sub("", label)
    if base == label:
        raise InputError(f"case {case_name}: name has no `_seed~<s>` part (granflow.sweep names)")
    return f"{study}/{base or 'base'}" if study else (base or "base")


def seed_of(case_name: str) -> str:
    m = SEED_RE.search(str(case_name).rpartition("/")[2])
    if not m:
        raise InputError(f"case {case_name}: name has no `_seed~<s>` part (granflow.sweep names)")
    return m.group(1)


def points(case_names: list[str], min_seeds: int = 2) -> dict[str, list[str]]:
    """{point: member case names} of the points with at least `min_seeds` seeds."""
    out: dict[str, list[str]] = {}
    for name in case_names:
        out.setdefault(point_of(name), []).append(name)
    return {p: sorted(m, key=seed_of) for p, m in out.items() if len(m) >= min_seeds}


def _common_grid(profiles: list[xr.Dataset]) -> np.ndarray:
    z0 = np.asarray(profiles[0]["z"].values, float)
    dz = float(np.median(np.diff(z0))) if len(z0) > 1 else 1.0
    lo = min(float(p["z"].values.min()) for p in profiles)
    hi = max(float(p["z"].values.max()) for p in profiles)
    k_lo = int(np.floor((lo - z0[0]) / dz + 1e-9))
    k_hi = int(np.ceil((hi - z0[0]) / dz - 1e-9))
    return z0[0] + dz * np.arange(k_lo, k_hi + 1)


def _on_grid(z: np.ndarray, prof: xr.Dataset, name: str) -> np.ndarray:
    zp = np.asarray(prof["z"].values, float)
    v = np.asarray(prof[name].values, float)
    out = np.interp(z, zp, v, left=np.nan, right=np.nan)
    # a NaN neighbour (no material) makes the point NaN, never a blend with a NaN
    nan_near = np.interp(z, zp, np.isnan(v).astype(float), left=1.0, right=1.0) > 0
    out[nan_near] = np.nan
    return out


def pool(profiles: list[xr.Dataset], *, point: str, members: list[str],
         left_out: dict[str, str] | None = None) -> xr.Dataset:
    """Ensemble profile of `profiles` (one per member, same order), module docstring."""
    if len(profiles) != len(members) or not profiles:
        raise InputError(f"ensemble {point}: {len(profiles)} profiles for {len(members)} members")
    z = _common_grid(profiles)
    names = [v for v in profiles[0].data_vars
             if not v.endswith("_sem") and f"{v}_sem" in profiles[0].data_vars
             and all(v in p.data_vars and f"{v}_sem" in p.data_vars for p in profiles)]
    ds = xr.Dataset(coords={"z": ("z", z, dict(profiles[0]["z"].attrs))})
    s = len(profiles)
    for name in names:
        x = np.stack([_on_grid(z, p, name) for p in profiles])
        e = np.stack([_on_grid(z, p, f"{name}_sem") for p in profiles])
        count = np.sum(np.isfinite(x), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.nansum(x, axis=0) / count
            dev = np.where(np.isfinite(x), x - mean, 0.0)
            sd = np.sqrt(np.sum(dev**2, axis=0) / (count - 1))
            within = np.nansum(e**2, axis=0) / np.sum(np.isfinite(e), axis=0)
            sem = np.sqrt(np.fmax(sd**2, within) / count)
        mean = np.where(count > 0, mean, np.nan)
        sd = np.where(count > 1, sd, np.nan)
        sem = np.where(count > 1, sem, np.where(count == 1, np.sqrt(within), np.nan))
        attrs = dict(profiles[0][name].attrs)
        ds[name] = ("z", mean, {**attrs, "long_name": f"{attrs.get('long_name', name)}, mean over seeds"})
        ds[f"{name}_sem"] = ("z", sem, {"units": attrs.get("units", ""), "long_name":
                                        f"standard error of the seed mean of {name} "
                                        "(max of between-seed and within-run variance)"})
        ds[f"{name}_seed_sd"] = ("z", sd, {"units": attrs.get("units", ""),
                                           "long_name": f"between-seed standard deviation of {name}"})
    shared = {}
    for key, val in profiles[0].attrs.items():
        same = all(key in p.attrs and np.array_equal(np.asarray(p.attrs[key]), np.asarray(val))
                   for p in profiles[1:])
        if same and key not in ("case", "seed", "parameters.seed"):
            shared[key] = val
    n_eff = [float(p.attrs.get("n_eff", np.nan)) for p in profiles]
    tau = [float(p.attrs.get("tau_int_s", np.nan)) for p in profiles]
    shared.update(case=point, n_seeds=int(s), seeds=json.dumps([seed_of(m) for m in members]),
                  members=json.dumps(list(members)), left_out=json.dumps(left_out or {}),
                  n_eff=float(np.nansum(n_eff)) if np.isfinite(n_eff).any() else np.nan,
                  tau_int_s=float(np.nanmax(tau)) if np.isfinite(tau).any() else np.nan,
                  ensemble="mean over seeds; SEM sqrt(max(between-seed var, mean member SEM^2)/S)")
    ds.attrs = shared
    return ds


def build(profile_paths: list[str], *, point: str) -> tuple[xr.Dataset, dict, list[str]]:
    """Read the members (profiles.nc with case.yaml beside), choose the steady ones, pool.

    Returns (ensemble profiles, ensemble case record, WARNING lines)."""
    cases, verdicts = [], []
    for path in profile_paths:
        folder = Path(path).parent
        if not (folder / "case.yaml").exists():
            raise InputError(f"ensemble {point}: no case.yaml beside {path}")
        case = Case.from_yaml(folder / "case.yaml")
        if point_of(case.name) != point:
            raise InputError(f"ensemble {point}: {path} is case {case.name!r}, "
                             "not a seed of this point")
        cases.append(case)
        verdicts.append(case_steady(folder, case) or {"verdict": "unknown", "reason": "no thermo"})
    keep = [i for i, v in enumerate(verdicts) if v.get("verdict") in POOLED]
    warnings = [f"WARNING: ensemble {point}: seed {seed_of(cases[i].name)} left out: "
                f"{verdicts[i]['verdict']} ({verdicts[i].get('reason', '')})"
                for i in range(len(cases)) if i not in keep]
    left_out = {cases[i].name: f"{verdicts[i]['verdict']}: {verdicts[i].get('reason', '')}"
                for i in range(len(cases)) if i not in keep}
    use = keep or list(range(len(cases)))  # no steady seed: pool all, verdict says why
    profs = []
    for i in use:
        with xr.open_dataset(profile_paths[i]) as p:
            profs.append(p.load())
    members = [cases[i].name for i in use]
    ds = pool(profs, point=point, members=members, left_out=left_out)
    if keep:
        steady = {"verdict": "steady", "reason": f"{len(keep)} steady seed(s) pooled"}
    else:
        first = verdicts[0]
        steady = {"verdict": first.get("verdict", "unsteady"),
                  "reason": f"no steady seed; seed {seed_of(cases[0].name)}: "
                            f"{first.get('reason', '')}"}
    steady.update(n_eff=float(ds.attrs["n_eff"]), tau_int_s=float(ds.attrs["tau_int_s"]))
    # the first member's record, as the point: no seed, and the pooled seeds
    rec = dataclasses.replace(
        cases[use[0]], name=point, seed=None,
        parameters={k: v for k, v in cases[use[0]].parameters.items() if k != "seed"},
        extra={"n_seeds": len(use), "seeds": [seed_of(m) for m in members],
               "members": members, "steady": steady})
    return ds, rec, warnings


def replace_members(profiles: list[str], case_paths: list[str], ensembles: list[str],
                   benchmarks: list[str] | None = None):
    """Replace the member seeds of each ensemble (its case.yaml `members`) by the ensemble.

    Returns (profiles, case.yaml paths, benchmarks); an ensemble's benchmark entry is the
    list of its members' (dem_wall_s sums them)."""
    if len(profiles) != len(case_paths):
        raise InputError(f"{len(profiles)} profiles but {len(case_paths)} case.yaml files")
    names = [Case.from_yaml(c).name for c in case_paths]
    bench = dict(zip(names, benchmarks)) if benchmarks else None
    replaced: set[str] = set()
    out_p, out_c, out_b = [], [], []
    for ens in ensembles or []:
        # profiles{grid}.nc -> case{grid}.yaml (granflow.dataset.ensemble writes both)
        cpath = Path(ens).parent / Path(ens).name.replace("profiles", "case", 1).replace(".nc", ".yaml")
        if not cpath.exists():
            raise InputError(f"{ens}: no {cpath.name} beside the ensemble profile")
        members = [str(m) for m in (Case.from_yaml(cpath).extra.get("members") or [])]
        missing = [m for m in members if m not in names]
        if missing:
            raise InputError(f"{cpath}: member(s) {missing} are not among the given cases")
        replaced.update(members)
        out_p.append(str(ens))
        out_c.append(str(cpath))
        if bench is not None:
            out_b.append([bench[m] for m in members])
    for p, c, n in zip(profiles, case_paths, names):
        if n not in replaced:
            out_p.append(p)
            out_c.append(c)
            if bench is not None:
                out_b.append(bench[n])
    return out_p, out_c, (out_b if bench is not None else None)
