"""The study sweep's report: docs/results/study.md and its figures from a results folder.

    .venv/bin/python -m studies.study_report results/study \
        --md docs/results/study.md --figures docs/results/study [--config config/study.yaml] [--wall-s S]

Reads only: runs/<study>/<case>/{case.yaml, run.yaml, profiles.nc}, ensembles/<point>/
{case.yaml, profiles.nc}, benchmarks/<rule>/**.tsv, dataset/dataset.nc. Writes the markdown
and the PNGs. Per flow (study): steady verdicts, time to steady, tau_int; the plate flows'
compaction (z_plate, monitored); the noise floors of one seed against the pooled seeds;
the cost per rule; the dataset's splits.

Noise floors (one point = one parameter set, S >= 2 steady seeds x_1 .. x_S on one z grid)
-----------------------------------------------------------------------------------------
Material region: the ensemble mean phi is finite and above half its bulk value (the 90th
percentile of the positive phi, as granflow.dataset.build.material_extent), and every member and
the ensemble are finite there. RMS_z is the root mean square over those grid points.

    single   error of one seed against the true mean, from the leave-one-out residual
             r_i = x_i - mean_{j != i} x_j: var(r_i) = sigma^2 S/(S-1), so
             single = sqrt((S-1)/S * mean_{i,z} r_i^2)   (= RMS_z of the between-seed sd)
    pooled   the ensemble profile's own error bar: RMS_z(<name>_sem) of ensembles/<point>/
             profiles.nc (sqrt(max(between-seed var, mean member SEM^2)/S), granflow.dataset.ensemble)
    calib    RMS_z(between-seed sd) / RMS_z(member block SEM) (1: the single-run block
             error bars are honest; >> 1: they underestimate the run-to-run spread)

vx and phi are relative to RMS_z of the point's mean profile; log10 I is in decades
(I floored at 1e-6 as in the dataset; its SEM by the delta method, I_sem / (I ln 10)).
Per flow: the median over points.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

from granflow.analysis.stationarity import drift_resolution, tau_floor
from granflow.config.sweep import PLATE_FLOWS
from granflow.dataset.ensemble import point_of, pool, seed_of
from granflow.errors import GranflowError, InputError

I_FLOOR = 1e-6
FLOOR_VARS = ("vx", "phi", "log10_I")
LN10 = math.log(10.0)


# ----------------------------------------------------------------------------- noise floors
def material_mask(phi: np.ndarray, fraction: float = 0.5) -> np.ndarray:
    """phi finite and above `fraction` of its bulk (90th percentile of the positive phi)."""
    phi = np.asarray(phi, float)
    ok = np.isfinite(phi) & (phi > 0)
    if not ok.any():
        return np.zeros(phi.shape, bool)
    return ok & (phi > fraction * np.percentile(phi[ok], 90))


def _values(ds: xr.Dataset, name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(value, block SEM) of variable `name` (or log10_I) of `ds` on the grid z."""
    zs = np.asarray(ds["z"].values, float)
    base = "I" if name == "log10_I" else name
    x = np.interp(z, zs, np.asarray(ds[base].values, float), left=np.nan, right=np.nan)
    e = np.interp(z, zs, np.asarray(ds[f"{base}_sem"].values, float), left=np.nan, right=np.nan)
    if name == "log10_I":
        xf = np.maximum(x, I_FLOOR)
        return np.log10(xf), e / (xf * LN10)
    return x, e


def point_floors(members: list[xr.Dataset], ens: xr.Dataset,
                 names: tuple[str, ...] = FLOOR_VARS) -> dict[str, dict[str, float]]:
    """{name: {single, pooled, calib, scale, single_rel, pooled_rel, n_z, n_seeds}} of one
    point (module docstring); NaN where fewer than 2 members or no material point."""
    z = np.asarray(ens["z"].values, float)
    mask0 = material_mask(ens["phi"].values)
    s = len(members)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        xs, es = zip(*(_values(m, name, z) for m in members))
        x, e = np.stack(xs), np.stack(es)
        if name == "log10_I":
            i_mean = np.asarray(ens["I"].values, float)
            i_mean_f = np.maximum(i_mean, I_FLOOR)
            ens_sem = np.asarray(ens["I_sem"].values, float) / (i_mean_f * LN10)
        else:
            ens_sem = np.asarray(ens[f"{name}_sem"].values, float)
        m = mask0 & np.all(np.isfinite(x), axis=0) & np.all(np.isfinite(e), axis=0) & np.isfinite(ens_sem)
        rec = {"n_z": int(m.sum()), "n_seeds": s}
        if s < 2 or not m.any():
            out[name] = {**rec, **{k: float("nan") for k in
                                   ("single", "pooled", "calib", "scale", "single_rel", "pooled_rel")}}
            continue
        xm = x[:, m]
        others = (xm.sum(axis=0)[None, :] - xm) / (s - 1)
        single = math.sqrt((s - 1) / s * float(np.mean((xm - others) ** 2)))
        pooled = math.sqrt(float(np.mean(ens_sem[m] ** 2)))
        between = np.var(xm, axis=0, ddof=1)
        calib = math.sqrt(float(np.mean(between)) / float(np.mean(e[:, m] ** 2)))
        scale = 1.0 if name == "log10_I" else math.sqrt(float(np.mean(xm.mean(axis=0) ** 2)))
        out[name] = {**rec, "single": single, "pooled": pooled, "calib": calib, "scale": scale,
                     "single_rel": single / scale, "pooled_rel": pooled / scale}
    return out


def summarise_floors(per_point: list[dict[str, dict[str, float]]],
                     names: tuple[str, ...] = FLOOR_VARS) -> dict[str, dict[str, float]]:
    """Median over points of single_rel, pooled_rel, calib per variable (NaNs skipped)."""
    out = {}
    for name in names:
        rows = [p[name] for p in per_point if name in p and np.isfinite(p[name]["single"])]
        out[name] = {k: (float(np.median([r[k] for r in rows])) if rows else float("nan"))
                     for k in ("single_rel", "pooled_rel", "calib")}
        out[name]["n_points"] = len(rows)
    return out


# ----------------------------------------------------------------------------- reading
def _yaml(path: Path) -> dict:
    try:
        return yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None


def read_cases(results: Path, config: str | None) -> list[dict]:
    """One record per case: name, study, flow, point, seed, varied, run (bool), steady."""
    expected = {}
    if config:
        from granflow.config import sweep
        for c in sweep.expand(sweep.resolve(config)):
            expected[c.name] = {"case": c.name, "study": c.study, "flow": c.flow,
                                "varied": dict(c.varied), "h_d": c.parameters.get("h_d"),
                                "theta": c.parameters.get("theta"),
                                "dir": results / "runs" / c.name}
    found = {}
    runs = results / "runs"
    for cpath in sorted(runs.glob("*/*/case.yaml")):
        doc = _yaml(cpath)
        name = str(doc.get("case") or f"{cpath.parent.parent.name}/{cpath.parent.name}")
        rec = {"case": name, "study": doc.get("study", cpath.parent.parent.name),
               "flow": doc.get("flow", "?"), "varied": doc.get("varied") or {},
               "h_d": (doc.get("parameters") or {}).get("h_d"),
               "theta": (doc.get("parameters") or {}).get("theta"), "dir": cpath.parent}
        run = cpath.parent / "run.yaml"
        rec["run"] = run.exists()
        rec["steady"] = (_yaml(run).get("steady") or {}) if run.exists() else {}
        rec["profiles"] = (cpath.parent / "profiles.nc").exists()
        rec["parameters"] = doc.get("parameters") or {}
        found[name] = rec
    for name, rec in expected.items():
        found.setdefault(name, {**rec, "run": False, "steady": {}, "profiles": False})
    out = []
    for name in sorted(found):
        rec = found[name]
        try:
            rec["point"], rec["seed"] = point_of(name), seed_of(name)
        except InputError:
            rec["point"], rec["seed"] = name, "1"
        out.append(rec)
    return out


def short_reason(steady: dict) -> str:
    """`ke_flow +52 % (7.5 SEM)` style summary of a verdict's reason."""
    reason = str(steady.get("reason", ""))
    parts = re.findall(r"(\w+) drifts \S+ \(([+-][\d.e+-]+) of its mean, ([\d.]+) SEM"
                       r"(?: > ([\d.e+-]+))?\)", reason)
    if parts:
        return ", ".join(f"{k} {100 * float(r):+.0f} % ({float(n):.1f} SEM"
                         + (f" > {c}" if c else "") + ")" for k, r, n, c in parts)
    if "too short to tell" in reason:
        return "too short to tell (n_eff < 4)"
    return reason[:90]


def _fmt(x, spec=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _med(vals) -> float:
    v = [float(x) for x in vals if x is not None and np.isfinite(float(x))]
    return float(np.median(v)) if v else float("nan")


def chute_tau_ratio(case: dict) -> float:
    """A chute's measured tau_int (the window's own estimate, before the test's floor) over
    the 2T that physics gives for its measured mean speed (stationarity.tau_floor at
    vx_flow's mean); NaN if unknown."""
    st = case["steady"]
    try:
        floor = tau_floor(case, float(st["series"]["vx_flow"]["mean"]))
        own = st.get("tau_int_window_s", st["tau_int_s"])  # runs before the floor: tau_int_s
        return float(own) / floor if floor else float("nan")
    except (KeyError, TypeError, ValueError):
        return float("nan")


def steady_section(cases: list[dict]) -> tuple[list[str], dict]:
    """Markdown lines of item 1 and {study: {(h_d, theta): [verdicts]}} for the chute map."""
    lines = ["## Steady state per flow", "",
             "| study (flow) | cases run / planned | points (>= 2 steady seeds) | steady | "
             "unsteady | arrested | time to steady s, median [min, max] | tau_int s | g (rows) "
             "| n_eff | drift it rules out |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    reasons, tau_lines, maps = [], [], {}
    by_study = defaultdict(list)
    for c in cases:
        by_study[c["study"]].append(c)
    for study, cs in by_study.items():
        done = [c for c in cs if c["run"]]
        v = [c["steady"].get("verdict", "unknown") for c in done]
        st_c = [c for c in done if c["steady"].get("verdict") == "steady"]
        st = [c["steady"] for c in st_c]
        tts = [float(s.get("time_to_steady_s", np.nan)) for s in st]
        tts = [t for t in tts if np.isfinite(t)]
        tts_s = (f"{_fmt(_med(tts))} [{_fmt(min(tts))}, {_fmt(max(tts))}]" if tts else "-")
        lines.append(
            f"| {study} ({cs[0]['flow']}) | {len(done)} / {len(cs)} | {len({c['point'] for c in cs})} "
            f"({sum(n >= 2 for n in Counter(c['point'] for c in st_c).values())}) | "
            f"{v.count('steady')} | {v.count('unsteady')} | {v.count('arrested')} | {tts_s} | "
            f"{_fmt(_med(s.get('tau_int_s') for s in st))} | "
            f"{_fmt(_med(s.get('statistical_inefficiency') for s in st))} | "
            f"{_fmt(_med(s.get('n_eff') for s in st), '.0f')} | "
            f"{_fmt(100 * _med(drift_resolution(s.get('series') or {}) for s in st), '.2g')} % |")
        for c in done:
            if c["steady"].get("verdict") != "steady":
                reasons.append(f"- `{c['case']}`: {c['steady'].get('verdict', 'no verdict')}: "
                               f"{short_reason(c['steady'])}")
        if cs[0]["flow"] == "chute":
            grid = defaultdict(list)
            for c in cs:
                key = (float(c["varied"].get("h_d", c.get("h_d", np.nan))),
                       float(c["varied"].get("theta", c.get("theta", np.nan))))
                grid[key].append(c["steady"].get("verdict") if c["run"] else None)
            maps[study] = dict(grid)
            ratios = [r for r in (chute_tau_ratio(c) for c in st_c) if np.isfinite(r)]
            if ratios:
                tau_lines.append(f"- {study}: measured tau_int / physics 2T on the {len(ratios)} "
                               f"steady runs: median {_med(ratios):.2g} [{min(ratios):.2g}, "
                               f"{max(ratios):.2g}] (2T = 2 rheology.chute_relaxation_time at "
                               "the run's mean speed: below 1, the window underestimates its "
                               "error bars; docs/results/steady_test.md)")
    lines += ["", "Medians over the steady cases (tau_int, g = statistical inefficiency in thermo "
              "rows, n_eff = effective samples in the sampling window: run.yaml `steady`; a case "
              "without run.yaml is pending or its simulate job failed). "
              "Time to steady: from the start of phase `steady` to the earliest start, on a grid of "
              "half the sampling window, from which the rest of the run passes the test (0: "
              "steady from the start of the phase, to that resolution). Drift it rules out: the "
              "smallest drift over the window, relative to the series' mean, that the test would "
              "have flagged (c x SEM of the drift, the largest over the tested series), with the "
              "window's own g: a steady verdict says nothing about smaller drifts "
              "(docs/results/steady_test.md).", ""]
    if reasons:
        lines += ["Non-steady cases (the drifting series: drift over the window relative to its "
                  "mean, in SEM; `> c`: the critical multiple it exceeded):", ""] + reasons + [""]
    if tau_lines:
        lines += tau_lines + [""]
    for study, grid in maps.items():
        lines += chute_lines(study, grid)
    return lines, maps


def chute_lines(study: str, grid: dict) -> list[str]:
    lines = [f"### {study}: steady seeds per (h_d, theta)", "",
             "| h_d | " + " | ".join(f"{t:g} deg" for t in sorted({k[1] for k in grid})) + " |",
             "|---|" + "---|" * len({k[1] for k in grid})]
    thetas = sorted({k[1] for k in grid})
    for h in sorted({k[0] for k in grid}):
        cells = []
        for t in thetas:
            v = grid.get((h, t), [])
            done = [x for x in v if x is not None]
            cells.append(f"{sum(x == 'steady' for x in done)}/{len(done)}"
                         + (f" ({len(v) - len(done)} pending)" if len(done) < len(v) else ""))
        lines.append(f"| {h:g} | " + " | ".join(cells) + " |")
    lines.append("")
    for h in sorted({k[0] for k in grid}):
        cls = {"all": [], "some": [], "none": []}
        for t in thetas:
            done = [x for x in grid.get((h, t), []) if x is not None]
            if done:
                n = sum(x == "steady" for x in done)
                cls["all" if n == len(done) else "some" if n else "none"].append(t)
        passing = sorted(cls["all"] + cls["some"])
        holds = len(cls["all"]) >= 4 and max(cls["all"]) - min(cls["all"]) >= 2
        major = [t for t in thetas
                 if 2 * sum(x == "steady" for x in grid.get((h, t), []) if x is not None)
                 > len([x for x in grid.get((h, t), []) if x is not None])]
        holds_major = len(major) >= 4 and max(major) - min(major) >= 2
        pending = sum(x is None for t in thetas for x in grid.get((h, t), []))
        ang = {k: ", ".join(f"{t:g}" for t in v) or "-" for k, v in cls.items()}
        lines.append(f"- h_d {h:g}: steady in all seeds run at {ang['all']}, in some at "
                     f"{ang['some']}, in none at {ang['none']} (deg). The study's goal "
                     f"(>= 4 angles spanning >= 2 deg, all seeds steady): "
                     f"{'holds' if holds else 'does not hold'}"
                     + ("" if holds or len(passing) < 4 or max(passing) - min(passing) < 2
                        else "; counting angles steady in some seeds it would")
                     + (f" ({pending} seed(s) not run yet)" if pending else "") + "."
                     + f" Steady in most seeds at {', '.join(f'{t:g}' for t in major) or '-'}"
                     f" (deg): >= 4 angles spanning >= 2 deg {'hold' if holds_major else 'do not hold'}.")
    lines += ["", "All seeds steady at four angles is a strict bar: the test's false alarms are 5 % "
              "per case, so 12 stationary runs all pass with probability 0.95^12 = 0.54; most "
              "seeds (2 of 3) at each of four angles, with 0.993^4 = 0.97."]
    return lines + [""]


def compaction_section(cases: list[dict]) -> list[str]:
    """Markdown lines: how much the plate flows' beds still compact over their windows.

    z_plate (the bed height under the imposed pressure) is monitored, not tested
    (granflow.analysis.stationarity.MONITORED): per plate-flow study, over its steady cases, the drift
    of z_plate over the sampling window relative to its mean (median [min, max], and per
    second of window), how many of them drift by more than the test's c SEM, i.e. would
    not be steady if z_plate entered the verdict, and the bed's compaction speed
    |drift| / window against the plate speed V (NaN where the case has no V).
    """
    rows = []
    by_study = defaultdict(list)
    for c in cases:
        if c["flow"] in PLATE_FLOWS and c["steady"].get("verdict") == "steady":
            z = (c["steady"].get("series") or {}).get("z_plate") or {}
            if all(k in z for k in ("relative_drift", "drift", "drift_sem", "critical_sigmas")):
                sig = abs(float(z["drift"])) / float(z["drift_sem"]) if z["drift_sem"] else math.inf
                window = float(c["steady"].get("window_s", np.nan))
                v = float((c.get("parameters") or {}).get("V") or np.nan)
                by_study[c["study"]].append((100 * float(z["relative_drift"]), sig,
                                             float(z["critical_sigmas"]), window,
                                             abs(float(z["drift"])) / window / v
                                             if window > 0 and v > 0 else math.nan))
    for study, recs in by_study.items():
        rel = [r[0] for r in recs]
        rate = [r[0] / r[3] for r in recs if np.isfinite(r[3]) and r[3] > 0]
        beyond = sum(r[1] > r[2] for r in recs)
        rows.append(f"| {study} | {len(recs)} | {_fmt(_med(rel), '.2g')} [{_fmt(min(rel), '.2g')}, "
                    f"{_fmt(max(rel), '.2g')}] | {_fmt(_med(rate), '.2g')} | "
                    f"{_fmt(_med(r[1] for r in recs), '.2g')} | {beyond} / {len(recs)} | "
                    f"{_fmt(_med(r[4] for r in recs), '.2g')} |")
    if not rows:
        return []
    return ["## Compaction of the plate flows (z_plate, monitored)", "",
            "| study | steady cases | z_plate drift over the window, % of its mean, median "
            "[min, max] | median % per s | median SEM | beyond c SEM | compaction speed / V, "
            "median |", "|---|---|---|---|---|---|---|"
            ] + rows + ["", "z_plate is reported by the steady test but does not enter the verdict "
                        "(granflow.stationarity.MONITORED): a negative drift is a bed still "
                        "compacting under the plate while its kinetic energy and velocity pass. "
                        "`beyond c SEM`: the steady cases that would be unsteady if z_plate were "
                        "tested. Why it stays out: a drift this slow and steady is a change of "
                        "state, not of the momentum balance. Its speed |drift| / window is the "
                        "last column's fraction of the plate speed, and the inertia it carries is "
                        "smaller still. A window's mean profile is then the state at the window's "
                        "middle to first order, in every variable at once, so a closure that maps "
                        "the local state to the flow sees a consistent pair. What it does shift "
                        "is phi (by up to half the drift, the bed's mass being fixed), against the "
                        "phi noise floors of the next section.", ""]


# ----------------------------------------------------------------------------- pooled seeds
def _open(path: Path) -> xr.Dataset:
    try:
        with xr.open_dataset(path) as ds:
            return ds.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable NetCDF file ({exc})") from None


def load_points(results: Path, cases: list[dict]) -> list[dict]:
    """Points with >= 2 steady seeds that have profiles: {point, study, flow, members
    (datasets), ens (dataset), source}; the ensemble file where it exists, else the steady
    members pooled here by granflow.dataset.ensemble.pool (the rule's own function)."""
    by_point = defaultdict(list)
    for c in cases:
        by_point[c["point"]].append(c)
    out = []
    for point, cs in sorted(by_point.items()):
        epath = results / "ensembles" / point / "profiles.nc"
        if epath.exists():
            ens = _open(epath)
            names = json.loads(ens.attrs.get("members", "[]"))
            steady = [c for c in cs if c["case"] in names]
            source = "ensemble file"
        else:
            steady = [c for c in cs if c["steady"].get("verdict") == "steady" and c["profiles"]]
            ens, source = None, "pooled here"
        steady = [c for c in steady if c["steady"].get("verdict") == "steady" and c["profiles"]]
        if len(steady) < 2:
            continue
        members = [_open(results / "runs" / c["case"] / "profiles.nc") for c in steady]
        if ens is None or len(names) != len(steady):
            ens = pool(members, point=point, members=[c["case"] for c in steady])
            source = "pooled here"
        out.append({"point": point, "study": cs[0]["study"], "flow": cs[0]["flow"],
                    "members": members, "ens": ens, "source": source})
    return out


def floors_section(points: list[dict]) -> tuple[list[str], dict]:
    by_study = defaultdict(list)
    for p in points:
        p["floors"] = point_floors(p["members"], p["ens"])
        by_study[p["study"]].append(p)
    summary = {s: summarise_floors([p["floors"] for p in ps]) for s, ps in by_study.items()}
    hdr = " | ".join(f"{n} single | {n} pooled | {n} calib" for n in FLOOR_VARS)
    lines = ["## Noise floors: pooled seeds against single seeds", "",
             "Over the points with >= 2 steady seeds (median over points). single: the error "
             "of one seed (leave-one-out residual, corrected by sqrt((S-1)/S)); pooled: the "
             "ensemble profile's own `<name>_sem`; calib: between-seed sd / the members' block "
             "SEM (1: honest single-run error bars). vx and phi relative to the RMS of the "
             "point's mean profile, log10 I in decades; RMS over the material region (phi > "
             "half its bulk). Definitions: the docstring of studies/study_report.py. (The "
             "convergence study's rel. L2 between two seeds is sqrt(2) x the single floor.)", "",
             f"| study | points | {hdr} |", "|---|---|" + "---|" * (3 * len(FLOOR_VARS))]
    for study, sm in summary.items():
        cells = []
        for n in FLOOR_VARS:
            r = sm[n]
            if n == "log10_I":
                cells += [_fmt(r["single_rel"], ".3f"), _fmt(r["pooled_rel"], ".3f"), _fmt(r["calib"], ".2f")]
            else:
                cells += [_fmt(100 * r["single_rel"], ".2f") + " %", _fmt(100 * r["pooled_rel"], ".2f") + " %",
                          _fmt(r["calib"], ".2f")]
        lines.append(f"| {study} | {sm['vx']['n_points']} | " + " | ".join(cells) + " |")
    src = sorted({p["source"] for p in points})
    lines += ["", f"Ensemble profiles: {', '.join(src) or 'none'} ('pooled here': no "
              "ensembles/<point>/profiles.nc yet, the steady members pooled by "
              "granflow.ensemble.pool).", ""]
    return lines, summary


# ----------------------------------------------------------------------------- cost, dataset
def read_tsv(path: Path) -> tuple[float, float]:
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) < 2:
        raise InputError(f"{path}: benchmark file without a data row")
    head, row = lines[0].split("\t"), lines[1].split("\t")
    try:
        rec = dict(zip(head, row))
        return float(rec["s"]), float(rec.get("cpu_time", "nan"))
    except (KeyError, ValueError):
        raise InputError(f"{path}: line 2: no numeric `s` / `cpu_time` column") from None


def cost_section(results: Path, studies: list[str], wall_s: float | None) -> list[str]:
    bench = results / "benchmarks"
    tot = defaultdict(lambda: [0.0, 0.0, 0])
    for path in sorted(bench.glob("**/*.tsv")) if bench.is_dir() else []:
        rel = path.relative_to(bench).parts
        rule = rel[0]
        study = rel[1] if len(rel) > 2 and rel[1] in studies else "(whole study)"
        s, cpu = read_tsv(path)
        for key in ((rule, study), (rule, "*"), ("all rules", study), ("all rules", "*")):
            t = tot[key]
            t[0] += s
            t[1] += cpu if np.isfinite(cpu) else 0.0
            t[2] += 1
    rules = sorted({k[0] for k in tot if k[0] != "all rules"}) + ["all rules"]
    cols = [s for s in studies if any(k[1] == s for k in tot)] + \
        (["(whole study)"] if any(k[1] == "(whole study)" for k in tot) else []) + ["*"]
    lines = ["## Cost", "",
             "Sums of the Snakemake benchmark files (`s` = job wall time, `cpu_time`), in "
             "minutes: wall / CPU (jobs); `(whole study)`: the jobs of no one study (dataset, "
             "train, ...).", "",
             "| rule | " + " | ".join("all studies" if c == "*" else c for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for r in rules:
        cells = [(f"{tot[(r, c)][0] / 60:.1f} / {tot[(r, c)][1] / 60:.1f} ({tot[(r, c)][2]})"
                  if (r, c) in tot else "-") for c in cols]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    a = tot.get(("all rules", "*"), [0.0, 0.0, 0])
    lines += ["", f"Sum of job wall times {a[0] / 3600:.2f} h, CPU {a[1] / 3600:.2f} h; "
              + (f"the sweep's wall time (measured by the coordinator): {wall_s / 3600:.2f} h "
                 f"({wall_s:.0f} s), {a[0] / wall_s:.2f} jobs running on average."
                 if wall_s else "the sweep's wall time: not given (--wall-s)."), ""]
    return lines


def dataset_section(results: Path) -> list[str]:
    path = results / "dataset" / "dataset.nc"
    if not path.exists():
        return ["## Dataset", "", f"No {path.relative_to(results.parent)} yet.", ""]
    ds = _open(path)
    for v in ("split", "flow"):
        if v not in ds:
            raise InputError(f"{path}: no variable {v!r}")
    split = np.asarray(ds["split"].values).astype(str)
    flow = np.asarray(ds["study"].values if "study" in ds else ds["flow"].values).astype(str)
    splits = [s for s in ("train", "val", "test_interp", "test_extrap", "excluded") if s in split] + \
        sorted(set(split) - {"train", "val", "test_interp", "test_extrap", "excluded"})
    nseeds = np.asarray(ds["n_seeds"].values) if "n_seeds" in ds else np.ones(len(split), int)
    lines = ["## Dataset", "", f"`dataset/dataset.nc`: {len(split)} profiles "
             f"({int(nseeds.sum())} runs pooled), {ds.sizes.get('xi', 0)} xi points.", "",
             "| study | " + " | ".join(splits) + " | n_seeds (profiles: count) |",
             "|---|" + "---|" * (len(splits) + 1)]
    for f in list(dict.fromkeys(flow)) + ["all"]:
        sel = np.ones(len(flow), bool) if f == "all" else flow == f
        ns = ", ".join(f"{int(k)}: {int(np.sum(nseeds[sel] == k))}" for k in np.unique(nseeds[sel]))
        lines.append(f"| {f} | " + " | ".join(str(int(np.sum(sel & (split == s)))) for s in splits)
                     + f" | {ns} |")
    exc = np.flatnonzero(split == "excluded")
    if len(exc):
        names = np.asarray(ds["case_name"].values).astype(str)
        lines += ["", "Excluded:", ""]
        for i in exc:
            if "arrested" in ds and int(ds["arrested"].values[i]):
                why = f"arrested (max I {float(ds['max_I'].values[i]):.2g})"
            else:
                why = (f"{ds['steady_verdict'].values[i]}: "
                       f"{short_reason({'reason': str(ds['steady_reason'].values[i])})}"
                       if "steady_verdict" in ds else "?")
            lines.append(f"- `{names[i]}` (n_seeds {int(nseeds[i])}): {why}")
    return lines + [""]


# ----------------------------------------------------------------------------- main
PREAMBLE = [
    "How it runs: `snakemake --cores 2 --configfile config/study.yaml` (results/study; the "
    "run folders are not committed) or `snakemake --profile profiles/slurm --configfile "
    "config/study.yaml`; then `.venv/bin/python -m studies.study_report "
    "results/study --md docs/results/study.md --figures docs/results/study --config config/study.yaml "
    "--wall-s <sweep wall time>` writes this page. Every point has 3 seeds; the steady ones "
    "are pooled into ensembles/<point>/profiles.nc (granflow.ensemble), which the dataset uses.",
    "",
    "The chute runs polydisperse grains (d +- 20 %) on an amorphous random-sequential-"
    "adsorption base (granflow.basepack): a monodisperse bed on the square base ordered into "
    "sliding layers and accelerated (found when config/study.yaml was written, commit "
    "36f04b4; not re-measured for this page).",
    ""]


CHECK_COLUMNS = {  # physics_checks.csv columns shown per flow (granflow.analysis.checks), with a label
    "chute": (("stress_ratio_error", "sigma_xz / sigma_zz vs tan theta (rel., abs)"),
              ("mu_error", "mu_bulk vs tan theta (rel., abs)"), ("bagnold_r2", "Bagnold R^2")),
    "gravity_shear": (("hydrostatic_error", "hydrostatic error"),),
    "couette": (("sigma_zz_over_P", "sigma_zz / P"),),
    "bidisperse_shear": (("sigma_zz_over_P", "sigma_zz / P"),),
}


def checks_section(results: Path) -> list[str]:
    """The physics checks of the steady cases, per study: reports/physics_checks.csv
    (rule physics_checks) summarised as median [min, max]; a one-line note when it is absent."""
    import pandas as pd

    path = results / "reports" / "physics_checks.csv"
    if not path.exists():
        return ["## Physics checks", "", f"No {Path(*path.parts[-3:])} yet (rule physics_checks).", ""]
    table = pd.read_csv(path)
    table["study"] = table["case"].str.split("/").str[0]
    lines = ["## Physics checks (steady cases only)", "",
             f"From {Path(*path.parts[-3:])} (granflow.checks: a case that is not steady has no "
             "tan(theta) or Bagnold check). Median [min, max] over the steady cases; "
             "momentum residual: granflow.profiles' rms residual of the steady momentum balance "
             "over the bulk, relative to the largest stress. A chute's sigma_xz / sigma_zz "
             "must equal tan theta; its mu = |sigma_xz| / p differs from it by the normal-stress "
             "differences.", "",
             "| study (flow) | steady / cases | momentum residual | flow checks |", "|---|---|---|---|"]
    for study, rows in table.groupby("study", sort=False):
        flow = rows["flow"].iloc[0]
        ok = rows[rows["steady"] == "steady"]

        def span(col):
            v = ok[col].dropna().to_numpy(dtype=float) if col in ok else np.array([])
            return (f"{np.median(v):.4g} [{v.min():.4g}, {v.max():.4g}]" if len(v) else "-")

        flow_checks = "; ".join(f"{label} {span(col)}" for col, label in CHECK_COLUMNS.get(flow, ()))
        lines.append(f"| {study} ({flow}) | {len(ok)} / {len(rows)} | {span('momentum_residual')} | "
                     f"{flow_checks or '-'} |")
    return lines + [""]


def write_floors_csv(points: list[dict], path: Path) -> None:
    """One row per point and variable: the per-point figures behind the floors table."""
    from granflow.atomic import write_text
    keys = ("single", "pooled", "calib", "scale", "single_rel", "pooled_rel", "n_z", "n_seeds")
    rows = ["study,point,variable," + ",".join(keys)]
    for p in points:
        for name, r in p["floors"].items():
            rows.append(f"{p['study']},{p['point']},{name}," + ",".join(f"{r[k]:.6g}" for k in keys))
    write_text(path, "\n".join(rows) + "\n")


def report(results: Path, md: Path, figures: Path, config: str | None, wall_s: float | None,
           note: str | None = None, title: str | None = None) -> list[str]:
    if not results.is_dir():
        raise InputError(f"results folder {results}: does not exist")
    if not (results / "runs").is_dir():
        raise InputError(f"results folder {results}: no runs/ folder in it")
    cases = read_cases(results, config)
    if not cases:
        raise InputError(f"{results}/runs: no case.yaml in any runs/<study>/<case>/")
    studies = list(dict.fromkeys(c["study"] for c in cases))
    figures.mkdir(parents=True, exist_ok=True)
    done = sum(c["run"] for c in cases)
    lines = [f"# {title or 'The study sweep'}", "",
             f"Generated by `python -m studies.study_report {Path(*results.parts[-2:])}` at "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from the results folder "
             f"(not committed): {done} of {len(cases)} cases have run "
             f"({sum(c['profiles'] for c in cases)} with profiles), "
             f"{len({c['point'] for c in cases})} parameter points.", ""] \
        + ([f"Note: {note}", ""] if note else []) + ([] if title else PREAMBLE)
    st_lines, maps = steady_section(cases)
    lines += st_lines + compaction_section(cases)
    from studies import study_figures as sf
    figs = []
    for study, grid in maps.items():
        p = figures / f"{study}_steady_map.png"
        sf.fig_chute_map(study, grid, p)
        series = figures / f"{study}_vx_flow.png"
        sf.fig_chute_series(study, [c for c in cases if c["study"] == study and c["run"]], series)
        figs += [p, series]
    points = load_points(results, cases)
    if points:
        fl_lines, summary = floors_section(points)
        lines += fl_lines
        sf.fig_profiles(points, figures / "vx_profiles.png", material_mask)
        sf.fig_floors(summary, figures / "noise_floors.png", FLOOR_VARS)
        figs += [figures / "vx_profiles.png", figures / "noise_floors.png"]
        write_floors_csv(points, figures / "noise_floors.csv")
        lines += [f"Per point: [{_relpath(figures / 'noise_floors.csv', md.parent)}]"
                  f"({_relpath(figures / 'noise_floors.csv', md.parent)}).", ""]
    else:
        lines += ["## Noise floors", "", "No point has two steady seeds with profiles yet.", ""]
    lines += checks_section(results)
    lines += cost_section(results, studies, wall_s)
    lines += dataset_section(results)
    lines += ["## Figures", ""] + [f"![{p.stem}]({_relpath(p, md.parent)})" for p in figs] + [""]
    from granflow.atomic import write_text
    write_text(md, "\n".join(lines))
    return [str(md)] + [str(p) for p in figs]


def _relpath(p: Path, base: Path) -> str:
    import os
    return os.path.relpath(p.resolve(), base.resolve())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", help="the study's results folder (results/study)")
    ap.add_argument("--md", default="docs/results/study.md")
    ap.add_argument("--figures", default="docs/results/study")
    ap.add_argument("--config", help="the study config (config/study.yaml): counts the cases not run yet")
    ap.add_argument("--wall-s", type=float, help="the sweep's wall time in s (measured by whoever ran it)")
    ap.add_argument("--note", help="one paragraph printed under the title (how the folder was made)")
    ap.add_argument("--title", help="the page's title (default: the study sweep's, with its how-to)")
    a = ap.parse_args(argv)
    try:
        out = report(Path(a.results), Path(a.md), Path(a.figures), a.config, a.wall_s, a.note,
                     a.title)
    except (GranflowError, FileNotFoundError) as exc:
        print(f"study_report: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    print("study_report: wrote " + ", ".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
