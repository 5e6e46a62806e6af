"""Aggregate every case's ``profiles.nc`` into one training dataset on a common depth grid.

Output: ``results/dataset/dataset.nc`` (the data contract, docs/outputs.md) with dims ``case`` and
``xi``.

Flowing layer and the depth grid
--------------------------------
The material occupies ``z_bot <= z <= z_top`` where the solid fraction exceeds
``extent_phi_fraction`` (default 0.5) of its bulk value (the 90th percentile of phi over
the profile); the crossings are interpolated linearly between bins, so for a smooth
kernel they sit at the half-height of the wall ramp, i.e. at the material edge. A layer of
``wall_layer_d`` mean diameters is cut next to each boundary (rough base at the bottom;
top plate or free surface at the top), where the coarse-grained fields are dominated by
layering and kernel truncation. The rest, ``z_lo = z_bot + w d`` to
``z_hi = z_top - w d``, is mapped onto the normalised depth

    xi = (z - z_lo) / (z_hi - z_lo),   xi_j = (j + 1/2) / n_xi,  j = 0 .. n_xi - 1

(cell centres: xi = 0 at the bottom, 1 at the top). Cell centres make a grid of 2 n_xi
points cover exactly the same interval as n_xi points, which is what the FNO's FFT sees
in the resolution study. Every profile variable (and its ``_sem``) is interpolated
linearly in z; ``z_xi`` (case, xi) keeps the physical height of every grid point.
d is the bulk median of ``d_mean`` (falls back to the case parameter ``d``).

Dimensionless pressure
----------------------
``p_star = p d / k_n`` (the inverse of the local stiffness number, kappa(z)^-1 with
kappa = k_n/(p d), the stiffness number of the config). It is the one pressure scale that every flow has:
rho_p g d is zero without gravity and the imposed plate stress P does not exist on a
chute. It is local (a function of z, not of the case), so an operator can read the
pressure *gradient* from it (zero in couette, the hydrostatic slope with gravity), which
is what sets the size of a creeping zone. In the rigid limit (kappa -> infinity) the
rheology should not depend on p_star at all; the data say how far we are from that.
``log10_p_star`` is stored too (p spans decades under gravity).

Other derived variables: ``log10_I = log10(max(I, I_floor))`` (default floor 1e-6;
a creeping layer with a time-averaged shear rate at or below the noise has I ~ 0 or < 0),
``p_rel = p / max_xi p`` (pressure shape, 1 for couette), ``H_d`` (layer thickness
z_hi - z_lo in diameters, along ``case``), ``T_star = rho_p T / p`` (granular temperature
over the pressure scale; the fluctuation state that kinetic theory and fluidity models
carry; not a default input: see granflow.closure.train), and the same for the profiles'
``T_local`` and ``T_cell``: ``T_local_star``, ``T_cell_star``. T and T_local hold
fluctuations as long as the box (the whole plane's swings), T_cell only those inside
lateral cells of about ``coarse_grain.lateral_cell_d`` diameters, so T_cell_star is the
one of the three that a wider box does not change (docs/results/scaling.md). T_cell is NaN where a
profile has none (coarse_grain.lateral_cell_d null); ``cell_dx`` and ``cell_dy`` (case,
m) give its cells (NaN there). An input that is NaN over a whole case is
refused by granflow.closure.train.

Per-case parameters
-------------------
From ``case.yaml``: ``flow``, ``study``, ``case_name`` (strings), every scalar in
``parameters`` as ``param_<name>`` and in ``derived`` as ``derived_<name>`` (floats; NaN
where a case does not have it; the prefix avoids clashes such as the contact friction
``mu`` with the profile ``mu``). ``dem_wall_s`` (s) from the Snakemake benchmark file of
the simulate rule or ``wall_s`` of its run.yaml when given.

Split rules (whole cases, never time windows)
---------------------------------------------
Cases are grouped by study; inside a study, cases that differ only in ``seed`` (replicas)
form one *point* and always share a split. The *swept* parameters of a study are the
parameters that take >= 2 distinct values over its points (seed excluded); a swept
parameter with >= 3 values defines edges: a point at its min or max is an *edge* point,
a point at no edge is *interior*. Per study, in this order, each step only if train
keeps at least ``min_train_per_study`` points (default 2):

1. ``test_interp``: round(test_interp_fraction * n_points) interior points (default
   0.2, at least 1 when the study has an interior point), chosen by the seeded RNG;
2. ``test_extrap`` (when ``test_extrap == "edges"``): up to
   max(1, floor(extrap_fraction * n_points)) edge points (default 0.25), seeded choice;
3. ``val``: round(val_fraction * n_points) of what is left (default 0.15);
4. the rest is ``train``.

With n_points = 3 (min, mid, max) this gives interp = mid, train = {min, max}; with 4:
one interior in test_interp, one edge in test_extrap, two in train. Every study, hence
every flow, keeps training cases. ``assign: {case_name: split}`` overrides single cases.
The RNG is ``numpy.random.default_rng([seed, crc32(study)])``, so a split depends only on
the seed and the study's own cases, not on the order of the input files.

Arrested cases
--------------
A case whose largest I over its xi grid is below ``arrested_I`` (default 1e-4) does not
flow anywhere: a chute below its stopping angle decelerates and jams (chute 20.5 and 20.75
degrees of the first default sweep: max I 9e-8 and 5e-6, grain speeds below 1e-5 m/s).
The maximum, not the median: a plate-driven bed that creeps over most of its depth
(gravity_shear V = 0.1 m/s: median I 6e-5, max 0.05) flows in its shear band.
Its mu is a static friction (0.38-0.42, the same as flowing chutes at I ~ 0.04), so it
contradicts a steady-flow closure I(mu, ...) and it taught the FNO that mu ~ 0.38 means
I = I_floor (test_interp error 0.140 with it, 0.097 without, same everything else).
Such cases stay in the dataset with ``split = "excluded"`` and ``arrested = 1``; the split
rules run on the flowing cases only, so they never take a test slot, and ``granflow
dataset`` prints a WARNING line per excluded case. ``arrested_I: 0`` keeps every case.
``max_I`` (case) is stored for every case.

Unsteady cases
--------------
Every case folder's steady verdict (granflow.analysis.stationarity: run.yaml's ``steady:`` block,
or computed from thermo.parquet for runs made before it) is stored along ``case``:
``steady_verdict`` (steady | unsteady | arrested | unknown when the folder has no thermo),
``steady_reason``, ``statistical_inefficiency``, ``n_eff`` and ``tau_int_s`` of the
sampling window, ``time_to_steady_s``. With ``exclude_unsteady`` (default true) a case
whose verdict is unsteady or arrested gets split ``excluded`` like an arrested one, with a
WARNING line naming it and the reason: a drifting window is not a steady profile.
``exclude_unsteady: false`` keeps them (still warned), for sweeps too short to be steady.

Pooled seeds
------------
``--ensembles``: ensemble profiles of points run with several seeds (granflow.dataset.ensemble,
``results/ensembles/<point>/profiles{grid}.nc`` with its case{grid}.yaml). Each replaces its member
seeds: one case per point, named by the point, ``n_seeds`` (case) the seeds pooled (1 for
a single run). Its verdict is the ensemble's (steady when a steady seed was pooled).
"""

from __future__ import annotations

import json
import math
import sys
import zlib
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

from granflow import yamlsafe
from granflow.analysis.stationarity import case_steady
from granflow.atomic import atomic_path
from granflow.cg.profilemath import interp_finite as _interp_finite
from granflow.config import schema as _settings
from granflow.config.case import Case
from granflow.dataset.ensemble import replace_members
from granflow.errors import InputError, report
from granflow.io import cf

SPLITS = ("train", "val", "test_interp", "test_extrap")
EXCLUDED = "excluded"  # split of an arrested case (see "Arrested cases")

PROFILE_VARS = (
    "phi", "rho", "vx", "vy", "vz",
    "sigma_xx", "sigma_yy", "sigma_zz", "sigma_xy", "sigma_xz", "sigma_yz",
    "p", "tau", "mu", "gamma_dot", "I", "T", "T_local", "T_cell", "d_mean",
)
# the lateral cells of T_cell (profiles.nc attributes; NaN along case where it has none)
CELL_ATTRS = ("cell_dx", "cell_dy")  # units and long names: granflow.io.cf

# the defaults are the config schema's (workflow/schemas/config.schema.yaml, their one owner)
DEFAULT_CONFIG = _settings.defaults("dataset")
DEFAULT_SPLIT_RULES = DEFAULT_CONFIG["split"]


# ----------------------------------------------------------------------------- geometry
def material_extent(z: np.ndarray, phi: np.ndarray, fraction: float) -> tuple[float, float]:
    """Return (z_bot, z_top): the outermost heights where phi crosses fraction * phi_bulk.

    phi_bulk is the 90th percentile of the finite phi values. Crossings are interpolated
    linearly between neighbouring bins. NaN phi (no mass) counts as 0.
    """
    z = np.asarray(z, float)
    ph = np.nan_to_num(np.asarray(phi, float), nan=0.0)
    if not np.any(ph > 0):
        raise ValueError("phi is zero or NaN everywhere: no material in this profile")
    bulk = np.percentile(ph[ph > 0], 90)
    thr = fraction * bulk
    above = np.flatnonzero(ph > thr)
    i0, i1 = above[0], above[-1]

    def cross(ia: int, ib: int) -> float:  # ia below threshold, ib above
        if ia < 0 or ia >= len(z):
            return float(z[ib])
        fa, fb = ph[ia] - thr, ph[ib] - thr
        return float(z[ia] + (z[ib] - z[ia]) * (-fa) / (fb - fa))

    return cross(i0 - 1, i0), cross(i1 + 1, i1)


def xi_grid(n_xi: int) -> np.ndarray:
    """Cell-centred normalised depth grid xi_j = (j + 1/2)/n_xi."""
    if n_xi < 4:
        raise ValueError(f"n_xi must be >= 4, got {n_xi}")
    return (np.arange(n_xi) + 0.5) / n_xi


def _scalar(v):
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    return None


def read_benchmark_seconds(path: str | Path) -> float:
    """DEM wall time (s): ``wall_s`` of a run.yaml (granflow.lammps.simulate), or column ``s``
    (first row) of a Snakemake benchmark tsv."""
    if str(path).endswith((".yaml", ".yml")):
        with open(path) as fh:
            doc = yaml.safe_load(fh) or {}
        if "wall_s" not in doc:
            raise ValueError(f"{path}: run.yaml has no wall_s")
        return float(doc["wall_s"])
    with open(path) as fh:
        header = fh.readline().rstrip("\n").split("\t")
        row = fh.readline().rstrip("\n").split("\t")
    if "s" not in header:
        raise ValueError(f"{path}: no 's' column in benchmark file header {header}")
    return float(row[header.index("s")])


def resample_profile(prof: xr.Dataset, xi: np.ndarray, *, wall_layer_d: float,
                     extent_phi_fraction: float, d_param: float | None = None) -> dict:
    """Resample one profile onto xi. Returns dict of arrays plus geometry scalars."""
    z = np.asarray(prof["z"].values, float)
    phi = np.asarray(prof["phi"].values, float)
    z_bot, z_top = material_extent(z, phi, extent_phi_fraction)
    d = np.nan
    if "d_mean" in prof:
        inside = (z >= z_bot) & (z <= z_top)
        dm = np.asarray(prof["d_mean"].values, float)[inside]
        if np.any(np.isfinite(dm)):
            d = float(np.nanmedian(dm))
    if not np.isfinite(d):
        if d_param is None or not np.isfinite(d_param):
            raise ValueError("profile has no d_mean and the case no parameter d")
        d = float(d_param)
    z_lo, z_hi = z_bot + wall_layer_d * d, z_top - wall_layer_d * d
    if z_hi <= z_lo + 2 * d:
        raise ValueError(
            f"flowing layer [{z_bot:.4g}, {z_top:.4g}] m is too thin to cut "
            f"wall_layer_d={wall_layer_d} diameters (d={d:.3g} m) from each side; "
            "lower dataset wall_layer_d or make the layer thicker")
    zq = z_lo + xi * (z_hi - z_lo)
    out = {}
    for name in PROFILE_VARS:
        for nm in (name, f"{name}_sem"):
            out[nm] = (_interp_finite(zq, z, np.asarray(prof[nm].values, float))
                       if nm in prof else np.full_like(xi, np.nan))
    out["z_xi"] = zq
    return {"fields": out, "z_bot": z_bot, "z_top": z_top, "z_lo": z_lo, "z_hi": z_hi, "d": d}


# ----------------------------------------------------------------------------- splits
def assign_splits(cases: list[dict], rules: dict, seed: int,
                  excluded: set[int] | frozenset = frozenset()) -> list[str]:
    """Split whole cases by the rules in the module docstring.

    ``cases``: dicts with ``case``, ``study`` and ``parameters`` (numeric values).
    ``excluded``: indices of cases that get split ``"excluded"`` and take no part in the
    rules (arrested cases); ``assign`` still overrides them. Returns one split per case.
    """
    r = {**DEFAULT_SPLIT_RULES, **(rules or {})}
    unknown = set(rules or {}) - set(DEFAULT_SPLIT_RULES)
    if unknown:
        raise ValueError(f"unknown split rule(s) {sorted(unknown)}; known: {sorted(DEFAULT_SPLIT_RULES)}")
    if r["test_extrap"] not in ("edges", "none"):
        raise ValueError(f"split.test_extrap must be 'edges' or 'none', got {r['test_extrap']!r}")
    excl = set(r["exclude_params"])
    min_train = int(r["min_train_per_study"])
    split = [EXCLUDED if i in excluded else "train" for i in range(len(cases))]
    studies: dict[str, list[int]] = {}
    for i, c in enumerate(cases):
        if i not in excluded:
            studies.setdefault(str(c["study"]), []).append(i)
    for study in sorted(studies):
        idx = studies[study]
        names = sorted({k for i in idx for k, v in cases[i]["parameters"].items()
                        if k not in excl and _scalar(v) is not None})

        def key(i):
            p = cases[i]["parameters"]
            return tuple(round(_scalar(p.get(k)) if _scalar(p.get(k)) is not None else math.nan, 12)
                         for k in names)

        points: dict[tuple, list[int]] = {}
        for i in idx:
            points.setdefault(key(i), []).append(i)
        pkeys = sorted(points, key=lambda t: tuple((math.isnan(x), x) for x in t))
        n = len(pkeys)
        vals = {k: sorted({p[j] for p in pkeys if not math.isnan(p[j])}) for j, k in enumerate(names)}
        edge_dims = [j for j, k in enumerate(names) if len(vals[k]) >= 3]
        is_edge = [any(p[j] in (vals[names[j]][0], vals[names[j]][-1]) for j in edge_dims)
                   for p in pkeys]
        rng = np.random.default_rng([int(seed), zlib.crc32(study.encode())])
        remaining = list(range(n))
        assigned: dict[int, str] = {}

        def take(cands, count, name):
            cands = [c for c in cands if c in remaining]
            count = min(count, len(cands), len(remaining) - min_train)
            if count <= 0:
                return
            for c in rng.permutation(cands)[:count]:
                assigned[int(c)] = name
                remaining.remove(int(c))

        interior = [k for k in range(n) if not is_edge[k] and edge_dims]
        if interior and r["test_interp_fraction"] > 0:
            take(interior, max(1, round(r["test_interp_fraction"] * n)), "test_interp")
        if r["test_extrap"] == "edges":
            edges = [k for k in range(n) if is_edge[k]]
            take(edges, max(1, math.floor(r["extrap_fraction"] * n)), "test_extrap")
        if r["val_fraction"] > 0:
            take(list(remaining), round(r["val_fraction"] * n), "val")
        for k, name in assigned.items():
            for i in points[pkeys[k]]:
                split[i] = name
    for name, s in (r["assign"] or {}).items():
        if s not in SPLITS:
            raise ValueError(f"split.assign[{name!r}] = {s!r}; must be one of {SPLITS}")
        hits = [i for i, c in enumerate(cases) if c["case"] == name]
        if not hits:
            raise ValueError(f"split.assign names case {name!r}, which is not in the dataset")
        for i in hits:
            split[i] = s
    return split


# ----------------------------------------------------------------------------- build
def build_dataset(profile_paths: list[str], case_yaml_paths: list[str], settings: dict | None, *,
                  benchmark_paths: list[str] | None = None) -> xr.Dataset:
    """Resample every profile onto the common xi grid; add parameters and the split.

    `settings`: the dataset section of a config (its keys over the schema's defaults, see
    `resolve_config`). The steady verdict of each case comes from the folder of its
    case.yaml (granflow.analysis.stationarity.case_steady); see "Unsteady cases".
    """
    cfg = resolve_config(settings)
    n_xi, wall_layer_d, split_rules, seed = cfg["n_xi"], cfg["wall_layer_d"], cfg["split"], cfg["seed"]
    extent_phi_fraction, I_floor = cfg["extent_phi_fraction"], cfg["I_floor"]
    arrested_I, exclude_unsteady = cfg["arrested_I"], bool(cfg["exclude_unsteady"])
    if len(profile_paths) != len(case_yaml_paths):
        raise ValueError(f"{len(profile_paths)} profiles but {len(case_yaml_paths)} case.yaml files; "
                         "pass them in the same order, one case.yaml per profiles.nc")
    if benchmark_paths and len(benchmark_paths) != len(profile_paths):
        raise ValueError("benchmark files must be given one per case, in the order of the profiles")
    if not profile_paths:
        raise ValueError("no profiles given")
    xi = xi_grid(int(n_xi))
    cases, fields, geom, steady, windows = [], [], [], [], []
    for ppath, cpath in zip(profile_paths, case_yaml_paths):
        case, f, g, window = _case_fields(ppath, cpath, xi, cfg)
        cases.append(case)
        windows.append(window)
        fields.append(f)
        geom.append(g)
        steady.append(case_steady(Path(cpath).parent, case) or {})
    ds = _per_case_variables(xi, cases, fields, geom, benchmark_paths)
    _verdicts_and_split(ds, cases, fields, steady, cfg)
    ds.attrs.update({
        "n_xi": int(n_xi), "wall_layer_d": float(wall_layer_d),
        "extent_phi_fraction": float(extent_phi_fraction), "I_floor": float(I_floor),
        "arrested_I": float(arrested_I), "exclude_unsteady": int(bool(exclude_unsteady)),
        "seed": int(seed), "split_rules": json.dumps({**DEFAULT_SPLIT_RULES, **(split_rules or {})}),
        "p_star": "p * d_ref / kn", "comment": "see the granflow.dataset docstring",
    })
    cf.dataset(ds, windows)  # units, long_names, time bounds, Conventions (granflow.io.cf)
    ds["log10_I"].attrs["long_name"] = f"log10(max(I, {I_floor:g}))"
    return ds


# The stages of build_dataset: each case's fields on the xi grid (_case_fields), the
# per-case variables of the Dataset (_per_case_variables), the verdicts and the split
# (_verdicts_and_split); build_dataset adds the attributes.


def _case_fields(ppath, cpath, xi: np.ndarray, cfg: dict):
    """One case: (its record, its fields on the xi grid with the derived inputs, its
    geometry, its sampling window (t_start, t_end))."""
    wall_layer_d, extent_phi_fraction, I_floor = cfg["wall_layer_d"], cfg["extent_phi_fraction"], cfg["I_floor"]
    case = Case.from_yaml(cpath)
    prof = _open_profile(ppath)
    if "case" in prof.attrs and str(prof.attrs["case"]) != case.name:
        raise ValueError(f"{ppath} is case {prof.attrs['case']!r} but {cpath} is {case.name!r}")
    try:
        res = resample_profile(prof, xi, wall_layer_d=wall_layer_d,
                               extent_phi_fraction=extent_phi_fraction,
                               d_param=_scalar(case.parameters.get("d")))
    except (ValueError, KeyError, IndexError) as err:
        why = err.args[0] if isinstance(err, KeyError) and err.args else err
        raise InputError(f"{ppath}: {'no variable ' if isinstance(err, KeyError) else ''}"
                         f"{why}") from None
    kn = _scalar(case.derived.get("kn"))  # the kn of the run (sweep.derive)
    if kn is None:
        raise InputError(f"{cpath}: case.yaml has no number derived.kn; "
                         "it is needed for p_star = p d / kn")
    f = res["fields"]
    f["p_star"] = f["p"] * res["d"] / kn
    with np.errstate(invalid="ignore", divide="ignore"):
        f["log10_p_star"] = np.log10(np.where(f["p_star"] > 0, f["p_star"], np.nan))
        f["log10_I"] = np.where(np.isfinite(f["I"]), np.log10(np.maximum(f["I"], I_floor)), np.nan)
        f["p_rel"] = f["p"] / np.nanmax(f["p"])
        rho_p = _scalar(case.parameters.get("rho_p"))
        for t in ("T", "T_local", "T_cell"):
            f[f"{t}_star"] = f[t] * rho_p / f["p"] if rho_p else np.full_like(f["p"], np.nan)
    window = (float(prof.attrs.get("t_start", np.nan)), float(prof.attrs.get("t_end", np.nan)))
    geom = {**res, **{k: float(prof.attrs.get(k, np.nan)) for k in CELL_ATTRS}}
    return case, f, geom, window


def _per_case_variables(xi: np.ndarray, cases: list, fields: list[dict], geom: list[dict],
                        benchmark_paths) -> xr.Dataset:
    """The Dataset of the fields (case, xi), the names, the geometry, the parameters and
    derived quantities, the DEM wall time."""
    ds = xr.Dataset(coords={"case": np.arange(len(cases)), "xi": xi})
    for name in fields[0]:
        ds[name] = (("case", "xi"), np.stack([f[name] for f in fields]))
    ds["case_name"] = ("case", np.array([c.name for c in cases], dtype=object))
    ds["flow"] = ("case", np.array([c.flow for c in cases], dtype=object))
    ds["study"] = ("case", np.array([c.study for c in cases], dtype=object))
    for key in ("z_bot", "z_top", "z_lo", "z_hi", "d"):
        ds[key if key != "d" else "d_ref"] = ("case", np.array([g[key] for g in geom]), {"units": "m"})
    for key in CELL_ATTRS:
        ds[key] = ("case", np.array([g[key] for g in geom]))
    ds["H_d"] = ("case", (ds["z_hi"] - ds["z_lo"]).values / ds["d_ref"].values,
                 {"units": "1", "long_name": "cut flowing-layer thickness in diameters"})
    for section, prefix in (("parameters", "param_"), ("derived", "derived_")):
        tables = [getattr(c, section) for c in cases]
        keys = sorted({k for t in tables for k, v in t.items() if _scalar(v) is not None})
        for k in keys:
            ds[prefix + k] = ("case", np.array(
                [(_scalar(t.get(k)) if _scalar(t.get(k)) is not None else np.nan)
                 for t in tables], float))
    if benchmark_paths:
        ds["dem_wall_s"] = ("case", np.array([sum(read_benchmark_seconds(x) for x in b)
                                              if isinstance(b, (list, tuple)) else
                                              read_benchmark_seconds(b) for b in benchmark_paths]),
                            {"units": "s", "long_name": "DEM (simulate rule) wall time"})
    return ds


def _verdicts_and_split(ds: xr.Dataset, cases: list, fields: list[dict], steady: list[dict], cfg: dict) -> None:
    """The seed counts, the arrested and steady verdicts, and the split (excluded cases
    aside), added to `ds`."""
    split_rules, seed = cfg["split"], cfg["seed"]
    arrested_I, exclude_unsteady = cfg["arrested_I"], bool(cfg["exclude_unsteady"])
    split_cases = [{"case": c.name, "study": c.study,
                    "parameters": {k: v for k, v in c.parameters.items() if _scalar(v) is not None}}
                   for c in cases]
    ds["n_seeds"] = ("case", np.array([int(c.extra.get("n_seeds", 1)) for c in cases], np.int32),
                     {"long_name": "seeds pooled in the profile (granflow.ensemble; 1: one run)"})
    with np.errstate(invalid="ignore"):
        max_I = np.array([np.nanmax(f["I"]) if np.isfinite(f["I"]).any() else np.nan
                          for f in fields])
    arrested = np.isfinite(max_I) & (max_I < float(arrested_I))
    ds["max_I"] = ("case", max_I, {"units": "1", "long_name": "largest I over the xi grid"})
    ds["arrested"] = ("case", arrested.astype(np.int8),
                      {"long_name": f"1: no flow anywhere (max I < arrested_I = {arrested_I:g}), split 'excluded'"})
    verdict = np.array([str(r.get("verdict", "unknown")) for r in steady], dtype=object)
    ds["steady_verdict"] = ("case", verdict, {"long_name": "steady | unsteady | arrested | unknown "
                                              "(granflow.stationarity)"})
    ds["steady_reason"] = ("case", np.array([str(r.get("reason", "no thermo.parquet"))
                                             for r in steady], dtype=object))
    for key, unit, long_name in (
            ("statistical_inefficiency", "1", "g = tau_int in thermo samples, sampling window"),
            ("n_eff", "1", "effective independent thermo samples in the sampling window"),
            ("tau_int_s", "s", "integrated autocorrelation time, sampling window"),
            ("time_to_steady_s", "s", "time from the start of the steady phase to steady")):
        ds[key] = ("case", np.array([float(r.get(key, np.nan)) for r in steady]),
                   {"units": unit, "long_name": long_name})
    unsteady = np.isin(verdict, ["unsteady", "arrested"]) if exclude_unsteady else np.zeros(len(cases), bool)
    excluded = arrested | unsteady
    ds["split"] = ("case", np.array(assign_splits(split_cases, split_rules, seed,
                                                  excluded=set(np.flatnonzero(excluded).tolist())),
                                    dtype=object))


def resolve_config(user: dict | None, where: str = "dataset config") -> dict:
    """The dataset settings: `user`'s keys over the schema's defaults (`split` merged key by
    key); an unknown key is refused, naming `where`."""
    cfg = json.loads(json.dumps(DEFAULT_CONFIG))
    user = dict(user or {})
    user = dict(user.get("dataset", user))
    unknown = set(user) - set(DEFAULT_CONFIG)
    if unknown:
        raise InputError(f"{where}: unknown dataset config key(s) {sorted(unknown)}; "
                         f"known: {sorted(DEFAULT_CONFIG)}")
    split = {**cfg["split"], **(user.pop("split", None) or {})}
    cfg.update(user)
    cfg["split"] = split
    return cfg


def _open_profile(path) -> xr.Dataset:
    """profiles.nc loaded; an InputError naming the file when it is missing, empty, not
    NetCDF, or a NetCDF without the profile's coordinate z."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file (a profiles.nc of granflow coarse-grain)")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: empty file, not a profiles.nc (re-run its coarse-graining)")
    try:
        with xr.open_dataset(p) as prof:
            prof = prof.load()
    except (OSError, ValueError, RuntimeError, KeyError, TypeError) as exc:
        why = " ".join(str(exc).split())[:160]
        if "did not find a match" in why:  # xarray: no backend knows the bytes
            why = "neither NetCDF-4/HDF5 nor NetCDF-3"
        raise InputError(f"{p}: not a readable NetCDF profiles.nc ({why})") from None
    if "z" not in prof.coords and "z" not in prof.variables:
        raise InputError(f"{p}: a NetCDF without the coordinate z: not a profiles.nc of "
                         "granflow coarse-grain")
    return prof


def load_config(path: str | None) -> dict:
    """The dataset settings of a YAML or JSON file (its `dataset:` section or the whole file)."""
    if not path:
        return resolve_config(None)
    if str(path).endswith(".json"):
        with open(path) as fh:
            user = json.load(fh) or {}
    else:
        user = yamlsafe.load_file(path, "dataset config") or {}
    return resolve_config(user, where=str(path))


def run(profiles: list[str], cases: list[str], output: str, settings: dict | None, *,
        runs: list[str] | None = None, ensembles: list[str] = (), n_xi: int | None = None) -> int:
    """Build dataset.nc from profiles.nc files and their case.yaml (same order); the
    entry point of `granflow dataset` and of the dataset rule, which passes its params
    straight here. `runs`: run.yaml or benchmark files, one per case (dem_wall_s);
    `ensembles`: ensemble profiles that replace their member seeds; `n_xi` overrides the
    setting (the resolution study). Returns the exit code: 0 done, 2 bad input (one line).
    """
    try:
        cfg = resolve_config(settings)
        if n_xi:
            cfg["n_xi"] = int(n_xi)
        profiles, case_paths, benchmarks = replace_members(list(profiles), list(cases),
                                                           list(ensembles), list(runs) if runs else None)
        ds = build_dataset(profiles, case_paths, cfg, benchmark_paths=benchmarks)
    except (OSError, ValueError, KeyError) as exc:  # bad input: exit 2, one line
        return report("granflow dataset", exc)
    for name, mi, s, stopped, verdict, reason in zip(
            ds["case_name"].values, ds["max_I"].values, ds["split"].values, ds["arrested"].values,
            ds["steady_verdict"].values, ds["steady_reason"].values):
        if stopped:
            print(f"WARNING: dataset: case {name} is arrested (max I = {mi:.2g} < arrested_I = "
                  f"{cfg['arrested_I']:g}): split {s!r}, no steady flow to learn a closure from",
                  file=sys.stderr)
        elif verdict in ("unsteady", "arrested"):
            print(f"WARNING: dataset: case {name} is {verdict} ({reason}): split {s!r}"
                  + ("" if s == EXCLUDED else ", kept because exclude_unsteady is false"),
                  file=sys.stderr)
    with atomic_path(output) as tmp:
        ds.to_netcdf(tmp, encoding=cf.encoding(ds))
    counts = {s: int((ds["split"] == s).sum()) for s in SPLITS + (EXCLUDED,)}
    print(f"granflow dataset: {ds.sizes['case']} cases x {ds.sizes['xi']} xi -> {output}; {counts}")
    return 0
