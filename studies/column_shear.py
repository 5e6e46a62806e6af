"""Shear-rate fluctuations of lateral columns of a set side, box against box.

For each snapshot of each particles.parquet, the flowing grains of the bulk (the middle
`--bulk` fraction of the flowing grains' height range, 0.5 to 99.5 percentiles) are cut
into lateral columns of side D d (n = max(1, round(L / (D d))) along each periodic length
L, as profiles.nc's T_cell). In each column and snapshot:
  * gdot: the mass-weighted least-squares slope of vx against z (the column's shear rate),
  * T_col: the mass-weighted mean of |v - (a + gdot z) x - <vy> y - <vz> z|^2 / 3, the
    temperature about the column's own linear vx(z) and its mean vy, vz.
A box whose side is D d is one column per snapshot: its gdot is the whole plane's. Printed
per study and side: <gdot>, its coefficient of variation over columns and snapshots,
<gdot^2> / <gdot>^2, <T_col>, and the correlation of T_col with gdot^2; then each study's
<gdot^2> and <T_col> over the first study's, and each run's <T_col> as a z against the
first study's runs (their sample sd). Figures only, no pass or fail.

Run: .venv/bin/python -m studies.column_shear --side 2.31,4.62,9.24 \
    'dense=results/wall_spacing/runs/dense/seed~*/particles.parquet' \
    'big_dense=results/wall_spacing/runs/big_dense/seed~1/particles.parquet'
(each argument label=glob, quoted so that the script expands it; the first label is the
reference). It reads the tables whole into pandas: 3.9 GB for big_dense with dense.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys

import numpy as np
import pyarrow.parquet as pq

COLUMNS = ["step", "x", "y", "z", "vx", "vy", "vz", "mass", "frozen", "diameter"]


def load_bulk(path: str, bulk: float):
    """The flowing grains of the bulk and the periodic box (x0, lx, y0, ly) of one parquet."""
    f = pq.ParquetFile(path)
    meta = json.loads(f.metadata.metadata[b"granflow"])
    (x0, x1), (y0, y1), _ = meta["box"]
    t = f.read(columns=COLUMNS).to_pandas()
    t = t[~t["frozen"].astype(bool)]
    lo, hi = np.percentile(t["z"], [0.5, 99.5])
    a, b = lo + 0.5 * (1 - bulk) * (hi - lo), lo + 0.5 * (1 + bulk) * (hi - lo)
    t = t[(t["z"] > a) & (t["z"] < b)]
    return t, (x0, x1 - x0, y0, y1 - y0), float(t["diameter"].mean())


def columns(t, box, d: float, side_d: float):
    """gdot and T_col per (snapshot, column): two (n_snap * n_col,) arrays and n_col."""
    x0, lx, y0, ly = box
    nx, ny = max(1, round(lx / (side_d * d))), max(1, round(ly / (side_d * d)))
    ix = np.floor((t["x"].to_numpy() - x0) / lx * nx).astype(np.int64) % nx
    iy = np.floor((t["y"].to_numpy() - y0) / ly * ny).astype(np.int64) % ny
    _, snap = np.unique(t["step"].to_numpy(), return_inverse=True)
    key = (snap * nx + ix) * ny + iy
    nk = int(key.max()) + 1
    m, z = t["mass"].to_numpy(), t["z"].to_numpy()
    vx, vy, vz = (t[c].to_numpy() for c in ("vx", "vy", "vz"))

    def mean(w):
        return np.bincount(key, m * w, minlength=nk) / M

    M = np.bincount(key, m, minlength=nk)
    zc, vxc = mean(z), mean(vx)
    gdot = (mean(z * vx) - zc * vxc) / (mean(z * z) - zc * zc)
    a = vxc - gdot * zc
    r2 = (vx - a[key] - gdot[key] * z) ** 2 + (vy - mean(vy)[key]) ** 2 + (vz - mean(vz)[key]) ** 2
    return gdot, mean(r2) / 3.0, nx * ny


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs="+", help="label=glob of particles.parquet files (first: the reference)")
    ap.add_argument("--side", default="2.31,4.62,9.24", help="column sides in d, comma-separated")
    ap.add_argument("--bulk", type=float, default=0.4, help="middle fraction of the flowing height (default 0.4)")
    args = ap.parse_args(argv)
    sides = [float(s) for s in args.side.split(",")]
    studies = {}
    for arg in args.studies:
        label, _, pattern = arg.partition("=")
        paths = sorted(glob.glob(pattern))
        if not label or not paths:
            sys.exit(f"column_shear: {arg!r}: give label=glob matching particles.parquet files")
        studies[label] = paths
    res = {}
    for label, paths in studies.items():
        loaded = [load_bulk(p, args.bulk) for p in paths]
        for side in sides:
            gs, ts, ncol = [], [], 0
            for t, box, d in loaded:
                g, T, ncol = columns(t, box, d, side)
                gs.append(g)
                ts.append(T)
            g, T = np.concatenate(gs), np.concatenate(ts)
            res[label, side] = (np.mean(g ** 2), T.mean(), [t.mean() for t in ts])
            print(f"{label:12s} side {side:5.2f} d: {len(paths)} runs x {ncol} columns, <gdot> {g.mean():.3f} 1/s, "
                  f"CV {g.std() / g.mean():.3f}, <gdot^2>/<gdot>^2 {np.mean(g ** 2) / g.mean() ** 2:.4f}, "
                  f"<T_col> {T.mean():.4e} m2/s2, corr(T_col, gdot^2) {np.corrcoef(T, g ** 2)[0, 1]:+.3f}")
    ref = next(iter(studies))
    for label in list(studies)[1:]:
        for side in sides:
            (g2, T, runs), (g2r, Tr, runs_r) = res[label, side], res[ref, side]
            line = f"{label} / {ref}, side {side:5.2f} d: <gdot^2> x{g2 / g2r:.3f}, <T_col> x{T / Tr:.3f}"
            if len(runs_r) > 1:  # each run's <T_col> in sd of the reference's runs
                sd = np.std(runs_r, ddof=1)
                line += f" (z of each run against {ref}'s {len(runs_r)}: " + ", ".join(
                    f"{(t - Tr) / sd:+.2f}" for t in runs) + ")"
            print(line)


if __name__ == "__main__":
    main()
