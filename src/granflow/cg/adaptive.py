"""The sampling window a target noise floor needs: the SEM of log10 I against the window.

A run's sampling window is fixed in its config (t_sample). The dataset needs a noise floor:
the SEM of log10 I, SEM(I) / (I ln 10), over the profile the dataset keeps (the material
between its edges, phi >= 0.5 of the bulk, less `wall_layer_d` d at each end). `window_sem`
coarse-grains the first part [t0, t0 + f (t1 - t0)] of a run's sampling window and gives
that floor (median over the layer, and over its creeping points, I < creep_I); the SEM is
granflow.cg.profiles' block SEM (n_blocks blocks). `adaptive_window` takes the shortest of the
prefixes f (in order) whose floor reaches `target` and compares its log10 I with the whole
window's on the same run (the same seed): the stop an adaptive window would make, judged
against the fixed one. For a stationary run the SEM falls as 1 / sqrt(window), so a
window f of the fixed one has a floor about f^-1/2 times the fixed one's.

This judges the stop on a finished run, after the fact; it does not stop a run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from granflow.cg import profiles
from granflow.config.case import Case


def _layer(ds, wall_layer_d: float, fraction: float = 0.5) -> np.ndarray:
    z = ds["z"].values
    phi = np.nan_to_num(ds["phi"].values)
    dense = phi > fraction * phi.max()
    d = float(np.nanmedian(ds["d_mean"].values[dense]))
    lo, hi = z[dense].min() + wall_layer_d * d, z[dense].max() - wall_layer_d * d
    return (z >= lo) & (z <= hi)


def sample_times(particles: str | Path) -> np.ndarray:
    """The snapshot times (s) of a particles.parquet, in order."""
    import pyarrow.parquet as pq

    return np.unique(pq.read_table(particles, columns=["time"])["time"].to_numpy())


def window_sem(particles: str | Path, case: Case, t_start: float, t_end: float, *,
               wall_layer_d: float = 2.0, creep_I: float = 1e-3, n_blocks: int = 5) -> dict:
    """Profiles of [t_start, t_end] and their floor: median SEM of log10 I over the layer
    (`sem_log10_I`) and over its creeping points (`sem_log10_I_creep`, NaN if none)."""
    ds = profiles.coarse_grain(str(particles), t_start=t_start, t_end=t_end, n_blocks=n_blocks,
                               width_d=case.coarse_grain.get("width_d", 1.0))
    layer = _layer(ds, wall_layer_d)
    I, sem = ds["I"].values, ds["I_sem"].values
    ok = layer & np.isfinite(I) & (I > 0) & np.isfinite(sem)
    s = sem / (np.where(ok, I, 1.0) * math.log(10.0))
    creep = ok & (I < creep_I)
    return {"t_start": float(t_start), "t_end": float(t_end), "z": ds["z"].values,
            "log10_I": np.where(ok, np.log10(np.where(ok, I, 1.0)), np.nan),
            "sem": np.where(ok, s, np.nan),
            "sem_log10_I": float(np.median(s[ok])) if ok.any() else float("nan"),
            "sem_log10_I_creep": float(np.median(s[creep])) if creep.any() else float("nan"),
            "n_snapshots": int(ds.attrs.get("n_snapshots", 0))}


def adaptive_window(particles: str | Path, case: Case, target: float, *,
                    fractions=(0.25, 0.5, 0.75, 1.0), creeping: bool = False,
                    wall_layer_d: float = 2.0, n_blocks: int = 5) -> dict:
    """The first prefix of the sampling window whose floor (over the creeping points when
    `creeping`) is <= target, against the whole window: rms and largest difference of log10 I
    in decades, and the fraction of the layer's points within 3 combined SEM."""
    times = sample_times(particles)
    t0, t1 = float(times[0]), float(times[-1])
    key = "sem_log10_I_creep" if creeping else "sem_log10_I"
    rows = []
    for f in sorted(fractions):
        r = window_sem(particles, case, t0, t0 + f * (t1 - t0), wall_layer_d=wall_layer_d,
                       n_blocks=n_blocks)
        rows.append({"fraction": float(f), **r})
    full = rows[-1] if rows[-1]["fraction"] == 1.0 else window_sem(
        particles, case, t0, t1, wall_layer_d=wall_layer_d, n_blocks=n_blocks)
    stop = next((r for r in rows if np.isfinite(r[key]) and r[key] <= target), None)
    out = {"target": float(target), "series": key, "window_s": t1 - t0,
           "floors": [(r["fraction"], r["sem_log10_I"], r["sem_log10_I_creep"]) for r in rows],
           "stop_fraction": stop["fraction"] if stop else float("nan")}
    if stop is not None:
        a, b = stop["log10_I"], np.interp(stop["z"], full["z"], full["log10_I"])
        sa, sb = stop["sem"], np.interp(stop["z"], full["z"], full["sem"])
        ok = np.isfinite(a) & np.isfinite(b) & np.isfinite(sa) & np.isfinite(sb)
        diff = np.abs(a - b)[ok]
        out.update(rms_diff=float(np.sqrt(np.mean(diff**2))), max_diff=float(diff.max()),
                   within_3sem=float(np.mean(diff <= 3 * np.hypot(sa, sb)[ok])))
    return out
