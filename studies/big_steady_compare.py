"""Compare runs of one parameter point in boxes of different lateral size.

Usage:
    .venv/bin/python -m studies.big_steady_compare results/big_steady [--md FILE] [--figure PNG]
        [--settling] [--order] [--lateral] [--lateral-figure PNG]
    .venv/bin/python -m studies.big_steady_compare results/lateral
    .venv/bin/python -m studies.big_steady_compare results/wall_spacing --between wall_spacing_d

Each study of the results folder is a group of seeds. Studies whose runs differ only in
lx_d, ly_d and ranks are one point in different boxes (config/big_steady.yaml: big, large,
large_2ranks, medium, small; config/lateral.yaml: <flow>_<box>). For each pair of them, the
larger box A (or the same box on more MPI ranks) against a smaller reference box R (fewer
ranks) with at least 2 seeds, it prints, per variable, over the bulk of the bed:

* the bulk means of A and R (R's with its between-seed standard deviation);
* ``rms z``: the RMS over the bulk grid points of (A - mean R) / noise, where
  noise = sd_R(z) * sqrt(1/n_R + (a_R / a_A) / n_A) is the between-seed spread of R at that
  height, scaled for the mean of n_R seeds and for the mean of A's n_A seeds (a box of area
  a_A fluctuates with a_R / a_A times the variance of R's box). A value near 1 means agreement
  within noise; the grid points are correlated over about a kernel width, so a handful of
  independent values stand behind each rms;
* ``mean z``: the same for the bulk-averaged profile (one number per run, the sharper test
  of an offset).
* ``mu at I`` (R with at least 3 seeds): A's bulk mu against the mu that a line through R's
  seeds' (bulk log10 I, bulk mu) predicts at A's bulk I: the rheology rather than the state,
  since walls that let the bed slip more lower the bulk I and mu with it.

``--lateral`` reads each run's particles.parquet over the profiles' window and prints the
bulk's granular temperature about the mean velocity of n x n lateral cells (T_n, each
frame; T_time_n, the window; granflow.analysis.agitation) at cell sides that divide the boxes, the
correlation C(r) of the velocity fluctuations, and each larger box against each smaller
one of the same point at the cell sides both hold: a box's T keeps the agitation of every
wavelength its box holds, T_n only that shorter than a cell.

The bulk: where the reference mean phi exceeds half its maximum, less 3 d at each edge
(the walls' layering and the kernel's reach). Profiles are interpolated onto R's z grid.
No result of this script is used to choose a setting.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

# T_local and T_cell: only in profiles.nc files that hold them (T_cell: runs coarse-grained with
# coarse_grain.lateral_cell_d)
VARIABLES = ("vx", "phi", "mu", "sigma_zz", "tau", "I", "T", "T_local", "T_cell")


def _load(runs: Path) -> dict[str, list[xr.Dataset]]:
    groups: dict[str, list[xr.Dataset]] = {}
    for nc in sorted(runs.glob("*/*/profiles.nc")):
        ds = xr.load_dataset(nc)
        run = yaml.safe_load((nc.parent / "run.yaml").read_text())
        ds.attrs["steady_verdict"] = run.get("steady", {}).get("verdict", "?")
        groups.setdefault(nc.parent.parent.name, []).append(ds)
    return groups


BOX_KEYS = ("parameters_lx_d", "parameters_ly_d", "parameters_ranks", "parameters_seed")


def _point(ds: xr.Dataset, between: str | None = None) -> tuple:
    """What makes runs one parameter point: the flow and every parameter but box and seed
    (and `between`, the parameter whose values are compared)."""
    skip = set(BOX_KEYS) | ({f"parameters_{between}"} if between else set())
    return (ds.attrs["flow"],) + tuple(sorted(
        (k, str(v)) for k, v in ds.attrs.items()
        if k.startswith("parameters_") and k not in skip))


def _area(ds: xr.Dataset) -> float:
    return float(ds.attrs["parameters_lx_d"]) * float(ds.attrs["parameters_ly_d"])


def _steady(ds: xr.Dataset) -> str:
    return str(ds.attrs["steady_verdict"])


def _on(ds: xr.Dataset, var: str, z: np.ndarray) -> np.ndarray:
    return np.interp(z, ds.z.values, ds[var].values, left=np.nan, right=np.nan)


def compare(a: list[xr.Dataset], ref: list[xr.Dataset], d: float) -> list[dict]:
    """Rows (one per variable) for group ``a`` (its seeds' mean) against ``ref``."""
    z = ref[0].z.values
    phi = np.mean([_on(r, "phi", z) for r in ref], axis=0)
    mat = z[phi > 0.5 * np.nanmax(phi)]
    bulk = (z >= mat.min() + 3 * d) & (z <= mat.max() - 3 * d)
    zb = z[bulk]
    n_r, n_a = len(ref), len(a)
    area_ratio = _area(ref[0]) / _area(a[0])
    rows = []
    per_run = {}  # var: (R's and A's per-run bulk means)
    for var in VARIABLES:
        if not all(var in x for x in a + ref):   # runs coarse-grained before the field existed
            continue
        r = np.array([_on(x, var, zb) for x in ref])
        v = np.array([_on(x, var, zb) for x in a])
        if var == "I":                      # I spans decades: compare log10 I
            r, v = np.log10(r), np.log10(v)
        mean_r, sd_r = r.mean(axis=0), r.std(axis=0, ddof=1)
        mean_a = v.mean(axis=0)
        noise = sd_r * np.sqrt(1 / n_r + area_ratio / n_a)
        with np.errstate(invalid="ignore", divide="ignore"):   # seeds identical at a point
            zscore = (mean_a - mean_r) / noise
        bulk_r = r.mean(axis=1)
        per_run[var] = (bulk_r, v.mean(axis=1))
        noise_bulk = bulk_r.std(ddof=1) * math.sqrt(1 / n_r + area_ratio / n_a)
        rows.append({
            "var": _label(var, a, ref),
            "a": float(v.mean()), "ref": float(bulk_r.mean()), "ref_sd": float(bulk_r.std(ddof=1)),
            "rms_z": float(np.sqrt(np.nanmean(zscore ** 2))),
            "mean_z": float((v.mean() - bulk_r.mean()) / noise_bulk),
        })
    if n_r >= 3:
        rows.append(_mu_at_i(*per_run["I"], *per_run["mu"], area_ratio))
    return rows


def _label(var: str, a: list[xr.Dataset], ref: list[xr.Dataset]) -> str:
    """The row's name: log10_I for I; T_cell with both groups' cell sides (in d_ref)."""
    if var == "I":
        return "log10_I"
    if var != "T_cell":
        return var
    side = lambda g: np.mean([math.sqrt(x.attrs["cell_dx"] * x.attrs["cell_dy"]) / x.attrs["d_ref"]
                              for x in g])
    return f"T_cell ({side(a):.3g} / {side(ref):.3g} d)"


def _mu_at_i(x_r: np.ndarray, x_a: np.ndarray, y_r: np.ndarray, y_a: np.ndarray,
             area_ratio: float) -> dict:
    """The rheology rather than the state: is A's bulk mu the one R's seeds give at A's bulk
    I? R's seeds differ in the I their walls let the flow take, and their bulk mu follows it;
    a least-squares line mu = c0 + c1 log10 I through R's seeds predicts mu at A's mean
    log10 I. x: per-run bulk log10 I, y: per-run bulk mu (compare's). Noise: the line's
    prediction error at that I and the residual scatter scaled to A's area and seeds (a row
    "mu at I" with ref_sd the residual sd, no rms z)."""
    n_r, n_a = len(x_r), len(x_a)
    c1, c0 = np.polyfit(x_r, y_r, 1)
    resid = y_r - (c0 + c1 * x_r)
    s = float(np.sqrt(np.sum(resid ** 2) / (n_r - 2)))
    x_a, y_a = float(x_a.mean()), float(y_a.mean())
    sxx = float(np.sum((x_r - x_r.mean()) ** 2))
    se = s * math.sqrt(1 / n_r + (x_a - x_r.mean()) ** 2 / sxx + area_ratio / n_a)
    pred = c0 + c1 * x_a
    return {"var": f"mu at I (slope {c1:.3f} per decade)", "a": y_a, "ref": float(pred),
            "ref_sd": s, "rms_z": float("nan"), "mean_z": (y_a - pred) / se}


def bulk_means(runs: list[xr.Dataset], d: float) -> dict[str, float]:
    """The seeds' mean of each variable over the group's own bulk (log10 I for I)."""
    z = runs[0].z.values
    phi = np.mean([_on(r, "phi", z) for r in runs], axis=0)
    mat = z[phi > 0.5 * np.nanmax(phi)]
    zb = z[(z >= mat.min() + 3 * d) & (z <= mat.max() - 3 * d)]
    out = {}
    for var in VARIABLES:
        if not all(var in r for r in runs):
            continue
        v = np.array([_on(r, var, zb) for r in runs])
        out["log10_I" if var == "I" else var] = float(np.mean(np.log10(v) if var == "I" else v))
    return out


def settling(runs: Path, bin_s: float = 0.5) -> list[str]:
    """Is a bed still settling? Per run: the plate height z_plate (the bed's height under
    the imposed pressure: it falls as the bed compacts) and ke_flow in bins of `bin_s` from
    the start of the steady phase, each bin's mean relative to the last bin's."""
    import pandas as pd

    lines = []
    for th_path in sorted(runs.glob("*/*/thermo.parquet")):
        th = pd.read_parquet(th_path).sort_values("step").drop_duplicates("step", keep="last")
        th = th[th["phase"].isin(["steady", "sample"])]
        if th.empty or "z_plate" not in th.columns:
            continue
        t = th["time"].to_numpy() - float(th["time"].iloc[0])
        nbins = max(int(round(t[-1] / bin_s)), 1)  # the last row lands a step short of the end
        k = np.minimum((t / bin_s).astype(int), nbins - 1)
        z = th.groupby(k)["z_plate"].mean().to_numpy()
        ke = th.groupby(k)["ke_flow"].mean().to_numpy()
        if not lines:
            lines = ["| run | quantity | " + " | ".join(
                f"{i * bin_s:g}-{(i + 1) * bin_s:g} s" for i in range(len(z))) + " |",
                "|---|---|" + "---|" * len(z)]
        name = "/".join(th_path.parts[-3:-1])
        lines.append(f"| {name} | z_plate / last - 1 | " + " | ".join(
            f"{v / z[-1] - 1:+.2e}" for v in z) + " |")
        lines.append(f"| {name} | ke_flow / last - 1 | " + " | ".join(
            f"{v / ke[-1] - 1:+.3f}" for v in ke) + " |")
    return lines


def _frames(path: Path, columns: list[str], steps: np.ndarray | None = None):
    """(step, {column: array}) for each whole frame of particles.parquet (only `steps`, if
    given), streamed: a frame that straddles two row groups comes out whole."""
    from granflow.io import snapshots

    for ch in snapshots.ParticleSource(path).chunks(columns, steps=steps, by_id=False):
        for k, step in enumerate(ch.steps):
            yield int(step), {c: v[int(ch.offsets[k]):int(ch.offsets[k + 1])] for c, v in ch.cols.items()}


def order(runs: Path, frames: int = 5) -> list[str]:
    """Is a bed ordering? Per run: the bulk's crystalline fraction and mean q6
    (granflow.analysis.structure.bulk_order) at `frames` snapshots spread evenly over the sampling
    window of particles.parquet (whole frames, streamed), and the frame's bulk stress
    ratio |sum sxz / sum szz| over the same grains (stress/atom; one frame, so noisier than
    a profile's mean). The bulk: flowing grains more than 3 d from the lowest and highest
    flowing centre."""
    import json

    import pyarrow.parquet as pq

    from granflow.analysis import structure

    lines = []
    for path in sorted(runs.glob("*/*/particles.parquet")):
        f = pq.ParquetFile(path)
        meta = json.loads(f.schema_arrow.metadata[b"granflow"])
        box = np.asarray(meta["box"], dtype=float)
        lengths = tuple(float(hi - lo) if per else None
                        for (lo, hi), per in zip(box, meta["periodic"]))
        steps = np.unique(f.read(columns=["step"]).column(0).to_numpy())
        want = steps[np.linspace(0, len(steps) - 1, min(frames, len(steps))).round().astype(int)]
        stress = {"sxz", "szz"} <= set(f.schema_arrow.names)  # virial runs only
        cols = ["step", "time", "x", "y", "z", "diameter", "frozen"] + (["sxz", "szz"] if stress else [])
        res = {}
        # whole frames (a frame can straddle two row groups), only the steps wanted
        for step, fr in _frames(path, [c for c in cols if c != "step"], steps=want):
            flowing = ~fr["frozen"].astype(bool)
            d = float(fr["diameter"][flowing].mean())
            o = structure.bulk_order(np.column_stack([fr["x"], fr["y"], fr["z"]]), lengths, d, flowing)
            bulk = structure.bulk_mask(fr["z"], flowing, d)
            o["mu"] = (float(abs(fr["sxz"][bulk].sum() / fr["szz"][bulk].sum())) if stress else float("nan"))
            res[step] = (float(fr["time"][0]), o)
        if not res:
            continue
        keys = sorted(res)
        t0 = res[keys[0]][0]
        if not lines:
            lines = ["| run | quantity | " + " | ".join(f"frame {i + 1}" for i in range(len(keys)))
                     + " |", "|---|---|" + "---|" * len(keys)]
        name = "/".join(path.parts[-3:-1])
        lines.append(f"| {name} | t - t_window s | " + " | ".join(
            f"{res[k][0] - t0:.2f}" for k in keys) + " |")
        lines.append(f"| {name} | crystalline fraction | " + " | ".join(
            f"{res[k][1]['crystalline_fraction']:.4f}" for k in keys) + " |")
        lines.append(f"| {name} | mean q6 | " + " | ".join(
            f"{res[k][1]['q6']:.4f}" for k in keys) + " |")
        lines.append(f"| {name} | bulk mu of the frame | " + " | ".join(
            f"{res[k][1]['mu']:.4f}" for k in keys) + " |")
    return lines


SCALE_TOL = 0.02  # cells of two boxes are one scale when their sides agree this closely


def lateral_runs(runs: Path, groups: dict[str, list[xr.Dataset]], d: float, divisions=(1, 2, 4, 8),
                 slab_d: float = 1.0, grid_d: float = 0.5) -> dict[str, list[dict]]:
    """Per group, per run: the bulk's granular temperature at lateral scales and the
    correlation C(r) of its velocity fluctuations on a grid of `grid_d` d, in bins of
    `grid_d` d (granflow.analysis.agitation). The scales: every run's box lengths divided by
    `divisions`; a run takes the sides that its own lengths divide into whole numbers of
    cells nx, ny (within SCALE_TOL), and always its whole plane (1, 1). The bulk: slabs of
    `slab_d` d between 3 d above the lowest and 3 d below the highest flowing centre of the
    window's first frame; the frames: the profiles' window."""
    from granflow.analysis import agitation
    from granflow.io import snapshots

    found = []
    for name, runs_of in groups.items():
        for ds in runs_of:
            path = runs / name / f"seed~{int(ds.attrs['parameters_seed'])}" / "particles.parquet"
            if path.exists():
                box = np.asarray(snapshots.read_meta(path)["box"], dtype=float)
                found.append((name, ds, path, box))
    sides = sorted({float(b[k, 1] - b[k, 0]) / n for *_, b in found for k in (0, 1) for n in divisions})
    out: dict[str, list[dict]] = {}
    for name, ds, path, box in found:
        a = ds.attrs
        lx, ly = box[0, 1] - box[0, 0], box[1, 1] - box[1, 0]
        scale = {(1, 1): (lx / d, ly / d)}
        for side in sides:
            nx, ny = int(round(lx / side)), int(round(ly / side))
            if min(nx, ny) >= 1 and abs(lx / (nx * side) - 1) < SCALE_TOL and abs(ly / (ny * side) - 1) < SCALE_TOL:
                scale.setdefault((nx, ny), (lx / nx / d, ly / ny / d))
        acc = corr = None
        cols = ["time", "x", "y", "z", "vx", "vy", "vz", "mass", "frozen"]
        for _, fr in _frames(path, cols):
            t = float(fr["time"][0])
            if t < a["t_start"] - 1e-12 or t > a["t_end"] + 1e-12:
                continue
            flowing = ~fr["frozen"].astype(bool)
            grains = tuple(fr[k][flowing] for k in ("x", "y", "z", "vx", "vy", "vz", "mass"))
            if acc is None:
                z = grains[2]
                lo, hi = z.min() + 3 * d, z.max() - 3 * d
                edges = lo + slab_d * d * np.arange(int((hi - lo) / (slab_d * d)) + 1)
                acc = agitation.LateralAgitation(list(scale), (lx, ly), (box[0, 0], box[1, 0]), edges)
                corr = agitation.LateralCorrelation((lx, ly), (box[0, 0], box[1, 0]), edges,
                                                    grid_side=grid_d * d)
            acc.add(*grains)
            corr.add(*grains)
        if acc is None:
            continue
        r_edges = grid_d * d * (np.arange(int(min(lx, ly) / 2 / (grid_d * d)) + 1) + 0.5)
        r, cr = corr.correlation(r_edges)
        out.setdefault(name, []).append({"scale": scale, "T": acc.bulk(), "T_time": acc.bulk_time(),
                                         "sem": acc.bulk_sem(), "frames": acc.frames, "area": lx * ly / d**2,
                                         "r": r / d, "C": cr, "point": _point(ds)})
    return out


def _side(s: tuple[float, float]) -> str:
    return f"{s[0]:.4g}" if abs(s[0] / s[1] - 1) < SCALE_TOL else f"{s[0]:.4g} x {s[1]:.4g}"


def _same_side(s: tuple[float, float], t: tuple[float, float]) -> bool:
    return abs(s[0] / t[0] - 1) < SCALE_TOL and abs(s[1] / t[1] - 1) < SCALE_TOL


def lateral(res: dict[str, list[dict]]) -> list[str]:
    """Tables of `lateral_runs`' results: each group's bulk T_n (about cell means in each
    frame) and T_time_n (about cell means over the window) by cell side, and C(r); then each
    larger box against each smaller one of the same point at the scales both hold, with
    noise from the smaller box's seeds as in `compare`."""
    lines = ["| study | runs | frames | cell side (d) | T_n (m^2/s^2) | sd of runs (or block SEM) "
             "| T_time_n | T_n / T_1 |", "|---|---|---|---|---|---|---|---|"]
    for name, rs in res.items():
        t1 = np.mean([r["T"][(1, 1)] for r in rs])
        for n in sorted(rs[0]["scale"], key=lambda n: -rs[0]["scale"][n][0]):
            v = np.array([r["T"][n] for r in rs])
            spread = np.std(v, ddof=1) if len(v) >= 2 else rs[0]["sem"][n]
            tt = np.mean([r["T_time"][n] for r in rs])
            lines.append(f"| {name} | {len(rs)} | {rs[0]['frames']} | {_side(rs[0]['scale'][n])} | {v.mean():.4g} "
                         f"| {spread:.2g} | {tt:.4g} | {v.mean() / t1:.4f} |")
    show = np.array([0.5, 1, 1.5, 2, 3, 4, 6, 8, 12, 20, 40])
    lines += ["", "The correlation C(r) / C(0) of the velocity fluctuations about each slab's plane "
              "mean, at lateral separation r (granflow.agitation.LateralCorrelation; runs' mean "
              "+- sd):", "", "| study | " + " | ".join(f"r = {x:g} d" for x in show) + " |",
              "|---|" + "---|" * len(show)]
    for name, rs in res.items():
        r = rs[0]["r"]
        cells = []
        for x in show:
            i = int(np.nanargmin(np.abs(r - x)))
            if abs(r[i] - x) > 0.3:
                cells.append("")
                continue
            v = np.array([q["C"][i] for q in rs])
            cells.append(f"{v.mean():.3f}" + (f" +- {v.std(ddof=1):.3f}" if len(v) >= 2 else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    names = sorted(res, key=lambda g: -res[g][0]["area"])
    for i, a in enumerate(names):
        for r in names[i + 1:]:
            ra, rr = res[a], res[r]
            if len(rr) < 2 or ra[0]["area"] <= rr[0]["area"] or ra[0]["point"] != rr[0]["point"]:
                continue
            rows = []
            for na, side in sorted(ra[0]["scale"].items(), key=lambda kv: kv[1][0]):
                nr = [n for n, s in rr[0]["scale"].items() if _same_side(s, side)]
                if not nr:
                    continue
                row = f"| {_side(side)} "
                for key in ("T", "T_time"):
                    va = np.array([x[key][na] for x in ra])
                    vr = np.array([x[key][nr[0]] for x in rr])
                    sd = np.std(vr, ddof=1)
                    noise = sd * np.sqrt(1 / len(vr) + (rr[0]["area"] / ra[0]["area"]) / len(va))
                    row += (f"| {va.mean():.4g} | {vr.mean():.4g} ({sd:.2g}) | {va.mean() / vr.mean():.4f} "
                            f"| {(va.mean() - vr.mean()) / noise:+.2f} ")
                rows.append(row + "|")
            lines += ["", f"### {a} against {r}: bulk T_n and T_time_n at the same cell side", ""]
            lines += ([f"| cell side (d) | T_n {a} | T_n {r} (sd of seeds) | ratio | mean z "
                       f"| T_time_n {a} | T_time_n {r} (sd) | ratio | mean z |",
                       "|---|---|---|---|---|---|---|---|---|"] + rows if rows else
                      ["No cell side in common (both boxes' lengths over 1, 2, 4, 8, within 2 %)."])
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--md", type=Path, help="also write the tables to this markdown file")
    ap.add_argument("--figure", type=Path, help="also draw each box's mean profiles (PNG)")
    ap.add_argument("--settling", action="store_true",
                    help="also print each run's bed height and ke_flow per 0.5 s after prepare")
    ap.add_argument("--order", action="store_true",
                    help="also print each run's crystalline fraction over its sampling window")
    ap.add_argument("--lateral", action="store_true",
                    help="also print the bulk's granular temperature about cell means at lateral "
                         "scales (granflow.agitation), and each larger box against each smaller one")
    ap.add_argument("--lateral-figure", type=Path, metavar="PNG",
                    help="also draw --lateral's T_n and T_time_n against the cell side")
    ap.add_argument("--between", metavar="PARAMETER",
                    help="compare groups of the same box that differ in this parameter (its "
                         "larger value against its smaller) instead of boxes")
    args = ap.parse_args(argv)
    groups = _load(args.results / "runs")
    if not groups:
        raise SystemExit(f"big_steady_compare: no profiles.nc under {args.results / 'runs'}")
    d = float(next(iter(groups.values()))[0].attrs["parameters_d"])
    lines = ["| study | box | wall spacing | grains | ranks | seeds | mu | phi | log10 I | T (m^2/s^2) "
             "| steady test |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, runs in groups.items():
        a = runs[0].attrs
        m = bulk_means(runs, d)
        verdicts = ", ".join(_steady(r) for r in runs)
        walls = (f"{a['derived_geometry_base_dx'] / d:.4g} x {a['derived_geometry_base_dy'] / d:.4g} d"
                 if "derived_geometry_base_dx" in a else "-")
        lines.append(f"| {name} | {a['parameters_lx_d']:g} x {a['parameters_ly_d']:g} d | {walls} | "
                     f"{int(a['derived_n_particles']):,} | {int(a['parameters_ranks'])} | {len(runs)} | "
                     f"{m['mu']:.4f} | {m['phi']:.4f} | {m['log10_I']:.3f} | {m['T']:.3g} | {verdicts} |")
    def box(g: str) -> tuple[float, int]:
        return _area(groups[g][0]), int(groups[g][0].attrs["parameters_ranks"])

    if args.between:
        key = f"parameters_{args.between}"
        missing = [g for g in groups if key not in groups[g][0].attrs]
        if missing:
            raise SystemExit(f"big_steady_compare: --between {args.between}: no attribute {key} "
                             f"in the profiles of {', '.join(missing)}")
        def value(g: str) -> float:
            return float(groups[g][0].attrs[key])
        # the same box and point, the parameter's larger value against its smaller
        ordered = sorted(groups, key=lambda g: -value(g))
        def differ(a: str, r: str) -> bool:
            return box(a) == box(r) and value(a) != value(r)
    else:
        # a larger box against a smaller one, or the same box on more MPI ranks against fewer
        ordered = sorted(groups, key=lambda g: tuple(-x for x in box(g)))
        def differ(a: str, r: str) -> bool:
            return box(a) != box(r)
    pairs = [(a, r) for i, a in enumerate(ordered) for r in ordered[i + 1:]
             if _point(groups[a][0], args.between) == _point(groups[r][0], args.between)
             and len(groups[r]) >= 2 and differ(a, r)]
    for a, r in pairs:
        lines += ["", f"### {a} against {r} (mean of {len(groups[a])} against {len(groups[r])} seeds)",
                  "", f"| variable | {a} bulk | {r} bulk (sd of seeds) | rms z | mean z |",
                  "|---|---|---|---|---|"]
        for row in compare(groups[a], groups[r], d):
            rms = "" if math.isnan(row["rms_z"]) else f"{row['rms_z']:.2f}"   # mu at I: one number
            lines.append(f"| {row['var']} | {row['a']:.4g} | {row['ref']:.4g} ({row['ref_sd']:.2g}) "
                         f"| {rms} | {row['mean_z']:+.2f} |")
    if args.settling:
        lines += ["", "### Settling: bed height and ke_flow per 0.5 s from the start of the "
                  "steady phase, against the last 0.5 s", ""] + settling(args.results / "runs")
    if args.order:
        lines += ["", "### Order: the bulk's crystalline fraction (ten Wolde-Frenkel) and mean q6 "
                  "over the sampling window (granflow.structure)", ""] + order(args.results / "runs")
    if args.lateral or args.lateral_figure:
        res = lateral_runs(args.results / "runs", groups, d)
        lines += ["", "### Lateral scales: the bulk's granular temperature about the mean of n x n "
                  "cells in each frame (T_n) and over the window (T_time_n; granflow.agitation)", ""] + \
            lateral(res)
        if args.lateral_figure:
            _lateral_figure(res, args.lateral_figure)
    text = "\n".join(lines)
    print(text)
    if args.md:
        args.md.write_text(text + "\n")
    if args.figure:
        _figure(groups, args.figure)
    return 0


def _figure(groups: dict[str, list[xr.Dataset]], path: Path) -> None:
    """mu, phi, T and vx against z/d for each box, one row per point: the seeds' mean,
    +- their sd shaded."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [("mu", "mu"), ("phi", "phi"), ("T", "T (m$^2$/s$^2$)"), ("vx", "vx (m/s)")]
    points: dict[tuple, list[str]] = {}
    for group, runs in groups.items():
        points.setdefault(_point(runs[0]), []).append(group)
    fig, axes = plt.subplots(len(points), len(names), figsize=(13, 3.6 * len(points)),
                             squeeze=False)
    for row, members in zip(axes, points.values()):
        for group in sorted(members, key=lambda g: -_area(groups[g][0])):
            runs = groups[group]
            z = runs[0].z.values
            d = float(runs[0].attrs["parameters_d"])
            label = (f"{group}: {runs[0].attrs['parameters_lx_d']:g} x "
                     f"{runs[0].attrs['parameters_ly_d']:g} d, {len(runs)} seed(s)")
            for ax, (var, title) in zip(row, names):
                v = np.array([_on(r, var, z) for r in runs])
                m = v.mean(axis=0)
                line, = ax.plot(m, z / d, label=label)
                if len(runs) > 1:
                    sd = v.std(axis=0, ddof=1)
                    ax.fill_betweenx(z / d, m - sd, m + sd, color=line.get_color(), alpha=0.25)
                ax.set_xlabel(title)
        row[0].set_ylabel(f"z / d ({groups[members[0]][0].attrs['flow']})")
        row[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("lateral box size: each box's mean profiles over its seeds (+- sd)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _lateral_figure(res: dict[str, list[dict]], path: Path) -> None:
    """Left: bulk T_n (solid, +- the runs' sd or the block SEM) and T_time_n (dashed)
    against the cell side; right: C(r) / C(0) (the runs' mean); one colour per group."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.4))
    for name, rs in sorted(res.items(), key=lambda kv: -kv[1][0]["area"]):
        ns = sorted(rs[0]["scale"], key=lambda n: rs[0]["scale"][n][0])
        side = np.array([np.sqrt(rs[0]["scale"][n][0] * rs[0]["scale"][n][1]) for n in ns])
        v = np.array([[r["T"][n] for n in ns] for r in rs])
        err = v.std(axis=0, ddof=1) if len(rs) >= 2 else np.array([rs[0]["sem"][n] for n in ns])
        line = ax.errorbar(side, v.mean(axis=0), yerr=err, marker="o", capsize=3,
                           label=f"{name}: T_n ({len(rs)} run(s))")[0]
        ax.plot(side, np.mean([[r["T_time"][n] for n in ns] for r in rs], axis=0), ls="--",
                color=line.get_color(), label=f"{name}: T_time_n")
        bx.plot(rs[0]["r"], np.mean([r["C"] for r in rs], axis=0), marker=".", color=line.get_color(),
                label=name)
    bx.axhline(0, color="k", lw=0.5)
    for axis, ticks, xlabel, ylabel, title in (
            (ax, [1, 2, 5, 10, 20, 50, 100], "cell side (d; a rectangle's geometric mean)",
             "bulk granular temperature (m$^2$/s$^2$)", "agitation about cell means, by cell side"),
            (bx, [0.5, 1, 2, 5, 10, 20, 50], "lateral separation r (d)", "C(r) / C(0)",
             "correlation of the velocity fluctuations")):
        axis.set_xscale("log")
        axis.set_xticks(ticks)
        axis.xaxis.set_major_formatter(ScalarFormatter())
        axis.xaxis.set_minor_formatter(NullFormatter())
        axis.set(xlabel=xlabel, ylabel=ylabel, title=title)
        axis.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
