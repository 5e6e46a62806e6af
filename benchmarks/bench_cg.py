"""Coarse-graining throughput: numba kernels vs the plain numpy twin, in one process.

Synthetic dense bed (periodic 25d x 25d, ~10^4 particles, 40 d deep, 3 contact pairs per
particle), 100 snapshots = 10^6 particle-snapshots, all fields, each stress method,
gaussian w = d (dz = d/2), point weighting. Reports the median of 3 repeats, in
particle-snapshots per second, for
  * kernels: granflow.cg.particle_sums (+ contact_sums) on all snapshots, and
  * end to end: granflow.profiles.coarse_grain (pandas grouping, averaging, blocks),
and the numpy twin (tests/cg_numpy_twin.py) on a few snapshots, scaled.
Prints figures, no pass/fail. Run: NUMBA_NUM_THREADS=2 .venv/bin/python benchmarks/bench_cg.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numba  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import cg_numpy_twin as twin  # noqa: E402
from granflow import cg, profiles  # noqa: E402


def synthetic(n=10_000, nsnap=100, d=1e-3, seed=0):
    rng = np.random.default_rng(seed)
    L, H = 25 * d, 40 * d
    m = 2500 * np.pi * d**3 / 6
    parts, conts = [], []
    for s in range(nsnap):
        z = np.sort(rng.uniform(0, H, n))
        v = np.column_stack([z * 20 + 0.01 * rng.normal(size=n), 0.01 * rng.normal(size=n), 0.01 * rng.normal(size=n)])
        i = np.repeat(np.arange(n), 3)
        j = np.clip(i + rng.integers(1, 40, i.size), 0, n - 1)
        keep = i != j
        i, j = i[keep], j[keep]
        rz = z[i] - z[j]
        rz = np.clip(rz, -0.95 * d, 0.95 * d)
        ang = rng.uniform(0, 2 * np.pi, i.size)
        rh = np.sqrt(d * d - rz * rz)
        r = np.column_stack([rh * np.cos(ang), rh * np.sin(ang), rz])
        f = rng.normal(size=(i.size, 3)) * 1e-3
        S = np.zeros((n, 6))
        ids = np.arange(1, n + 1)
        parts.append(pd.DataFrame(dict(step=s, time=s * 1e-3, id=ids, type=1, x=rng.uniform(0, L, n),
                                       y=rng.uniform(0, L, n), z=z, vx=v[:, 0], vy=v[:, 1], vz=v[:, 2], omegax=0.0,
                                       omegay=0.0, omegaz=0.0, diameter=d, mass=m, fx=0.0, fy=0.0, fz=0.0,
                                       sxx=S[:, 0] - 1e-9, syy=S[:, 1] - 1e-9, szz=S[:, 2] - 2e-9, sxy=0.0,
                                       sxz=1e-10, syz=0.0, frozen=z < 2 * d)))
        conts.append(pd.DataFrame(dict(step=s, i=ids[i], j=ids[j], fx=f[:, 0], fy=f[:, 1], fz=f[:, 2],
                                       dx=r[:, 0], dy=r[:, 1], dz=r[:, 2])))
    meta = {"box": [[0, L], [0, L], [0, H]], "periodic": [True, True, False], "gravity": [0, 0, -9.81], "rho_p": 2500}
    return pd.concat(parts, ignore_index=True), pd.concat(conts, ignore_index=True), meta, d


def arrays(P, C, stress):
    P = P.sort_values(["step", "id"])
    steps, first = np.unique(P.step.to_numpy(), return_index=True)
    off = np.append(first, len(P)).astype(np.int64)
    m, dd = P.mass.to_numpy() * ~P.frozen.to_numpy(), P.diameter.to_numpy()
    vx, vy, vz = P.vx.to_numpy(), P.vy.to_numpy(), P.vz.to_numpy()
    cols = [m, np.pi * dd**3 / 6, m * vx, m * vy, m * vz, m * vx * vx, m * vy * vy, m * vz * vz, m * vx * vy,
            m * vx * vz, m * vy * vz, m * dd]
    if stress == "virial":
        cols += [P[c].to_numpy() for c in profiles.VIRIAL_COLUMNS]
    vals = np.ascontiguousarray(np.column_stack(cols))
    C = C.sort_values("step")
    n = P.groupby("step").size().iloc[0]  # same ids 1..n in every snapshot
    base = (C.step.to_numpy() - steps[0]) * n
    ci, cj = base + C.i.to_numpy() - 1, base + C.j.to_numpy() - 1
    coff = np.searchsorted(C.step.to_numpy(), np.append(steps, steps[-1] + 1)).astype(np.int64)
    return (off, P.z.to_numpy(), 0.5 * dd, vals, coff, ci, cj, np.ascontiguousarray(C[["fx", "fy", "fz"]].to_numpy()),
            np.ascontiguousarray(C[["dx", "dy", "dz"]].to_numpy()))


def median_time(fn, repeats=3, cpu=False):
    """Median wall time (or process CPU time, all threads summed, with cpu=True)."""
    clock = time.process_time if cpu else time.perf_counter
    ts = []
    for _ in range(repeats):
        t = clock()
        fn()
        ts.append(clock() - t)
    return float(np.median(ts))


def main():
    P, C, meta, d = synthetic()
    nps = len(P)
    print(f"numba threads: {numba.get_num_threads()}; {nps:.3g} particle-snapshots, {len(C):.3g} contact-snapshots, "
          f"{P.step.nunique()} snapshots")
    kern, dz = cg.make_kernel("gaussian", d)
    grid = cg.make_grid(P.z.min(), P.z.max(), kern, dz)
    kp = kern.params(dz)
    qn, qw = np.zeros(1), np.ones(1)
    w, c = twin.kernel_wc("gaussian", d, kern.cutoff)
    print(f"grid: {grid.nz} points, dz = {dz / d:.2f} d, kernel reach {kern.reach / d:.2f} d")
    for stress in ("virial", "contact"):
        off, z, rad, vals, coff, ci, cj, f, r = arrays(P, C, stress)

        def run_numba():
            cg.particle_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, rad, vals, qn, qw, False)
            if stress == "contact":
                cg.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, coff, ci, cj, f, r)

        run_numba()  # compile / warm up
        t_nb = median_time(run_numba)
        t_cpu = median_time(run_numba, cpu=True)
        nsub = 3  # twin on the first snapshots, scaled
        soff, scoff = off[: nsub + 1], coff[: nsub + 1]

        def run_twin():
            twin.particle_sums(grid.z, "gaussian", w, c, kern.window, soff, z, rad, vals, qn, qw)
            if stress == "contact":
                twin.contact_sums(grid.z, "gaussian", w, c, kern.window, cg.SMALL_RZ * kern.scale, scoff, z, ci, cj, f, r)

        t_tw = median_time(run_twin, repeats=1) * (nps / soff[-1])
        t_e2e = median_time(lambda: profiles.coarse_grain(P, meta, C, kernel="gaussian", width_d=1.0, stress=stress))
        t_tw_cpu = median_time(run_twin, repeats=1, cpu=True) * (nps / soff[-1])
        print(f"{stress:8s} kernels {nps / t_nb:9.3g} /s wall, {nps / t_cpu:9.3g} /CPU-s "
              f"(x{numba.get_num_threads()} threads = {numba.get_num_threads() * nps / t_cpu:9.3g} /s uncontended) | "
              f"numpy twin {nps / t_tw:9.3g} /s wall, {nps / t_tw_cpu:9.3g} /CPU-s | "
              f"ratio wall {t_tw / t_nb:6.1f}x, CPU {t_tw_cpu / t_cpu:6.1f}x | "
              f"end-to-end coarse_grain {nps / t_e2e:9.3g} /s ({t_e2e:.2f} s)")
    print(f"load average during the run: {os.getloadavg()}")


if __name__ == "__main__":
    main()
