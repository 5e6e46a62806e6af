"""Compare the big box of config/big_steady.yaml with the smaller boxes (issue 14.3).

Usage:
    .venv/bin/python benchmarks/big_steady_compare.py results/big_steady [--md FILE]

Each study of the results folder (big, medium, small) is a group of runs of the same
parameter point in boxes of different lateral size. For each pair (group A against a
reference group R with several seeds) it prints, per variable, over the bulk of the bed:

* the bulk means of A and R (R's with its between-seed standard deviation);
* ``rms z``: the RMS over the bulk grid points of (A - mean R) / noise, where
  noise = sd_R(z) * sqrt(1/n_R + a_R / a_A) is the between-seed spread of R at that height,
  scaled for the mean of n_R seeds and for A's own noise (a box of area a_A fluctuates as
  a_R / a_A times the variance of R's box; one seed of A). A value near 1 means agreement
  within noise; the grid points are correlated over about a kernel width, so a handful of
  independent values stand behind each rms;
* ``mean z``: the same for the bulk-averaged profile (one number per run, the sharper test
  of an offset).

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

VARIABLES = ("vx", "phi", "mu", "sigma_zz", "tau", "I", "T")


def _load(runs: Path) -> dict[str, list[xr.Dataset]]:
    groups: dict[str, list[xr.Dataset]] = {}
    for nc in sorted(runs.glob("*/*/profiles.nc")):
        ds = xr.load_dataset(nc)
        run = yaml.safe_load((nc.parent / "run.yaml").read_text())
        ds.attrs["steady_verdict"] = run.get("steady", {}).get("verdict", "?")
        groups.setdefault(nc.parent.parent.name, []).append(ds)
    return groups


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
    for var in VARIABLES:
        r = np.array([_on(x, var, zb) for x in ref])
        v = np.array([_on(x, var, zb) for x in a])
        if var == "I":                      # I spans decades: compare log10 I
            r, v = np.log10(r), np.log10(v)
        mean_r, sd_r = r.mean(axis=0), r.std(axis=0, ddof=1)
        mean_a = v.mean(axis=0)
        noise = sd_r * np.sqrt(1 / n_r + area_ratio / n_a)
        zscore = (mean_a - mean_r) / noise
        bulk_r = r.mean(axis=1)
        noise_bulk = bulk_r.std(ddof=1) * math.sqrt(1 / n_r + area_ratio / n_a)
        rows.append({
            "var": "log10_I" if var == "I" else var,
            "a": float(v.mean()), "ref": float(bulk_r.mean()), "ref_sd": float(bulk_r.std(ddof=1)),
            "rms_z": float(np.sqrt(np.nanmean(zscore ** 2))),
            "mean_z": float((v.mean() - bulk_r.mean()) / noise_bulk),
        })
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--md", type=Path, help="also write the tables to this markdown file")
    args = ap.parse_args(argv)
    groups = _load(args.results / "runs")
    if not groups:
        raise SystemExit(f"big_steady_compare: no profiles.nc under {args.results / 'runs'}")
    d = float(next(iter(groups.values()))[0].attrs["parameters_d"])
    lines = []
    for name, runs in groups.items():
        verdicts = ", ".join(_steady(r) for r in runs)
        lines.append(f"- {name}: {len(runs)} run(s), {runs[0].attrs['parameters_lx_d']:g} x "
                     f"{runs[0].attrs['parameters_ly_d']:g} d; steady test: {verdicts}")
    pairs = [(a, r) for a in ("big", "medium") for r in ("medium", "small")
             if a != r and a in groups and r in groups and len(groups[r]) >= 2]
    for a, r in pairs:
        lines += ["", f"### {a} against {r} (mean of {len(groups[a])} against {len(groups[r])} seeds)",
                  "", f"| variable | {a} bulk | {r} bulk (sd of seeds) | rms z | mean z |",
                  "|---|---|---|---|---|"]
        for row in compare(groups[a], groups[r], d):
            lines.append(f"| {row['var']} | {row['a']:.4g} | {row['ref']:.4g} ({row['ref_sd']:.2g}) "
                         f"| {row['rms_z']:.2f} | {row['mean_z']:+.2f} |")
    text = "\n".join(lines)
    print(text)
    if args.md:
        args.md.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
