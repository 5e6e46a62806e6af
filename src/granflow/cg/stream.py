"""The streamed passes of `granflow.cg.profiles.coarse_grain` over particle snapshots.

First pass, `scan`: only step, time, z, diameter, frozen are read; it fixes the snapshots
in the window, the grid's extent (lowest and highest centre, largest radius), d_ref (mean
flowing diameter, the unit of the kernel width) and z_lo/z_hi (lowest/highest flowing
centre, averaged over the snapshots) for the momentum balance. The grid depends on all
of them, so the sums of the second pass cannot start before the scan has seen every
snapshot. It reads the row groups on as many threads as the kernels have
(`ParticleSource.map_groups`: the decoding and the numba loop release the GIL, and the
pass has nothing else to run beside it); per group the extremes are one numba loop
(`_extent`), the diameter sums numpy's, and the pieces of a frame cut by a group's edge
are joined afterwards.

`kernel_threads` starts numba's worker threads so that they sleep, not spin, between
the kernels of two chunks. Second pass (the particle loop in coarse_grain): `contact_stress` gives the contact
method's raw stress sums of a chunk, matching its contacts to particle rows;
`mass_per_snapshot` the flowing mass that the mass check compares with;
`cell_momentum` the lateral cells' sum of |J_c|^2 / M_c that T_cell takes away from k
(coarse_grain's `lateral_cell_d`).
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from numba import njit

from granflow import cg
from granflow.errors import InputError

__all__ = ["CG_COLUMNS", "SCAN_COLUMNS", "CELL_COLUMNS", "kernel_threads", "scan", "contact_stress",
           "mass_per_snapshot", "lateral_cells", "cell_momentum"]

# columns of particles.parquet the coarse-graining reads (+ the six virial ones for stress='virial')
CG_COLUMNS = ["step", "z", "vx", "vy", "vz", "diameter", "mass", "frozen"]
SCAN_COLUMNS = ["time", "z", "diameter", "frozen"]
CELL_COLUMNS = ["x", "y"]  # read as well when T_cell is asked for (lateral_cell_d)


def kernel_threads() -> int:
    """The number of numba threads, starting them (if not yet) with idle workers that sleep.

    numba's OpenMP layer (libgomp) keeps an idle worker spinning for a while after each
    parallel loop when OMP_WAIT_POLICY is unset: between two chunks' kernels the workers
    burn the cores that the reader thread and the Python between the kernels need
    (1e6-row bench at load ~6: 0.37 -> 0.23 CPU-s end to end, wall 0.97 -> 0.52 s, with
    PASSIVE). libgomp reads the variable once, when numba loads it at its first thread
    launch: it is set to PASSIVE for that moment only, unless the user has set it, and
    removed after, so an OpenMP runtime loaded later in the process (torch's) keeps its
    default. Threads started earlier (another parallel kernel ran first) are left as they are.
    """
    if "OMP_WAIT_POLICY" in os.environ:
        return numba.get_num_threads()
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    try:
        return numba.get_num_threads()
    finally:
        del os.environ["OMP_WAIT_POLICY"]


@njit(cache=True, nogil=True)
def _extent(off, z, diam, frozen, zlo, zhi):
    """zlo[s], zhi[s] = lowest/highest flowing centre of snapshot s (inf/-inf: none flowing).

    Returns (lowest centre, highest centre, largest diameter, number of flowing rows) of
    the chunk, frozen included in the first three."""
    zmin, zmax, dmax = math.inf, -math.inf, -math.inf
    nfl = 0
    for s in range(off.shape[0] - 1):
        lo, hi = math.inf, -math.inf
        for p in range(off[s], off[s + 1]):
            zp = z[p]
            zmin = min(zmin, zp)
            zmax = max(zmax, zp)
            dmax = max(dmax, diam[p])
            if not frozen[p]:
                nfl += 1
                lo = min(lo, zp)
                hi = max(hi, zp)
        zlo[s] = lo
        zhi[s] = hi
    return zmin, zmax, dmax, nfl


@njit(cache=True, nogil=True)
def mass_per_snapshot(off, mass, frozen):
    """out[s] = sum of the flowing grains' mass over the rows of snapshot s, in row order."""
    out = np.zeros(off.shape[0] - 1)
    for s in range(off.shape[0] - 1):
        acc = 0.0
        for p in range(off[s], off[s + 1]):
            acc += mass[p] * (0.0 if frozen[p] else 1.0)
        out[s] = acc
    return out


def _scan_part(ch, t_start, t_end) -> dict:
    """The scan's sums over one row group (`ParticleSource.map_groups`): per frame piece its
    step, time, lowest/highest flowing centre; over the rows the extremes and diameter sums."""
    c, off = ch.cols, ch.offsets
    t = c["time"][off[:-1]]
    inside = np.ones(len(t), dtype=bool)
    if t_start is not None:
        inside &= t >= t_start
    if t_end is not None:
        inside &= t <= t_end
    out = dict(windowed=not inside.all(), steps=ch.steps[inside], times=t[inside])
    if not inside.all():
        rows = np.repeat(inside, np.diff(off))
        c = {k: v[rows] for k, v in c.items()}
        off = np.append(0, np.cumsum(np.diff(off)[inside])).astype(np.int64)
    z, diam = c["z"], c["diameter"]
    frozen = c["frozen"].astype(bool, copy=False)
    lo, hi = np.empty(len(off) - 1), np.empty(len(off) - 1)
    out["z_min"], out["z_max"], out["d_max"], out["n_fl"] = _extent(off, z, diam, frozen, lo, hi)
    out.update(lo=lo, hi=hi, d_fl=float(diam[~frozen].sum()), d_all=float(diam.sum()), n_all=len(diam))
    return out


def scan(src, t_start, t_end, chunk_rows, workers: int = 2) -> dict:
    """First pass (4 columns): the snapshots in the window and what the grid needs.

    steps, times; z_min/z_max (all centres), r_max; d_ref (mean flowing diameter), d_all
    (mean diameter); z_lo/z_hi (lowest/highest flowing centre, averaged over the snapshots
    that have flowing particles); windowed (whether some snapshots are left out). The row
    groups are read `workers` at a time (`ParticleSource.map_groups`); the pieces of a
    frame cut by a group's edge are joined here (min / max of their extremes).
    """
    parts = src.map_groups(SCAN_COLUMNS, lambda ch: _scan_part(ch, t_start, t_end), chunk_rows=chunk_rows,
                           workers=workers)
    windowed = any(p["windowed"] for p in parts)
    parts = [p for p in parts if len(p["steps"])]
    if not parts:
        raise InputError(f"{src.what}: no particle snapshots in the window t_start={t_start}, t_end={t_end}")
    steps = np.concatenate([p["steps"] for p in parts])
    first = np.flatnonzero(np.append(True, steps[1:] != steps[:-1]))  # a frame's first piece
    lo = np.minimum.reduceat(np.concatenate([p["lo"] for p in parts]), first)
    hi = np.maximum.reduceat(np.concatenate([p["hi"] for p in parts]), first)
    n_fl = sum(p["n_fl"] for p in parts)
    if n_fl == 0:
        raise InputError(f"{src.what}: every particle is frozen: nothing to coarse-grain")
    has = lo <= hi
    return dict(steps=steps[first], times=np.concatenate([p["times"] for p in parts])[first],
                z_min=min(p["z_min"] for p in parts), z_max=max(p["z_max"] for p in parts),
                r_max=0.5 * max(p["d_max"] for p in parts), d_ref=sum(p["d_fl"] for p in parts) / n_fl,
                d_all=sum(p["d_all"] for p in parts) / sum(p["n_all"] for p in parts),
                z_lo=float(np.mean(lo[has])), z_hi=float(np.mean(hi[has])), windowed=windowed)


@njit(cache=True, nogil=True)
def _contact_rows(p_off, ids, c_off, cid, K):
    """Row of each contact end among the chunk's particle rows; -1 where its id is absent.

    Snapshot s: particle rows p_off[s]:p_off[s+1] (ids 0 <= id < K, each once), contacts
    c_off[s]:c_off[s+1] with end ids cid. One id -> row table per snapshot: O(rows + contacts)."""
    lut = np.full(K, -1, np.int64)
    out = np.empty(cid.shape[0], np.int64)
    for s in range(p_off.shape[0] - 1):
        for p in range(p_off[s], p_off[s + 1]):
            if 0 <= ids[p] < K:
                lut[ids[p]] = p
        for q in range(c_off[s], c_off[s + 1]):
            k = cid[q]
            out[q] = lut[k] if 0 <= k < K else -1
        for p in range(p_off[s], p_off[s + 1]):
            if 0 <= ids[p] < K:
                lut[ids[p]] = -1
    return out


@njit(cache=True, nogil=True)
def _pair_vectors(fx, fy, fz, bx, by, bz, zp, ci, cj, force, branch):
    """force, branch (n, 3) from the contact columns, in one pass; returns (q, m) of the
    largest |z_i - z_j - dz| (q = -1 without contacts): the dz check without temporaries."""
    worst, q_worst = -1.0, -1
    for q in range(fx.shape[0]):
        force[q, 0], force[q, 1], force[q, 2] = fx[q], fy[q], fz[q]
        branch[q, 0], branch[q, 1], branch[q, 2] = bx[q], by[q], bz[q]
        m = abs(zp[ci[q]] - zp[cj[q]] - bz[q])
        if m > worst:
            worst, q_worst = m, q
    return q_worst, worst


def contact_stress(csrc, ch, columns, grid, kern, kp, d_mean, scratch: dict | None = None):
    """Raw contact-stress sums (n_snap, nz, 6) for the snapshots of chunk `ch` (sorted by step, id).

    csrc: a snapshots.ContactSource; columns: the contact columns to read (step, i, j,
    fx, fy, fz, dx, dy, dz); d_mean: mean diameter (the tolerance of the dz check);
    scratch: a dict kept across a coarse-graining's chunks (the pair vectors' buffers)."""
    c = csrc.for_steps(ch.steps, columns)
    ids, off = ch.cols["id"], ch.offsets
    cs = c["step"]
    coff = np.searchsorted(cs, np.append(ch.steps, ch.steps[-1] + 1)).astype(np.int64)
    # row of (step, id): ids increase within a snapshot of the chunk (sorted by step, id)
    K = int(max(ids.max(), c["i"].max() if c["i"].size else 0, c["j"].max() if c["j"].size else 0)) + 1
    rows = {}
    for end in ("i", "j"):
        r = _contact_rows(off, np.asarray(ids, np.int64), coff, np.asarray(c[end], np.int64), K)
        if r.size and r.min() < 0:
            q = int(np.flatnonzero(r < 0)[0])
            raise InputError(f"contacts: particle {end}={int(c[end][q])} at step {int(c['step'][q])} is not in "
                             "particles.parquet (dump contacts and particles at the same steps)")
        rows[end] = r
    n = len(cs)
    force = cg.scratch_buffer(scratch, "contact_force", (n, 3))
    branch = cg.scratch_buffer(scratch, "contact_branch", (n, 3))
    ci, cj = rows["i"], rows["j"]
    zp = np.ascontiguousarray(ch.cols["z"], dtype=float)
    f8 = lambda a: np.asarray(a, dtype=np.float64)
    # r_z comes from the heights; a contact whose dz disagrees is a data error, not round-off
    q, worst = _pair_vectors(f8(c["fx"]), f8(c["fy"]), f8(c["fz"]), f8(c["dx"]), f8(c["dy"]), f8(c["dz"]),
                             zp, ci, cj, force, branch)
    if q >= 0 and worst > 1e-3 * d_mean:
        raise InputError(f"contacts: step {int(cs[q])} pair i={int(c['i'][q])} j={int(c['j'][q])}: dz="
                         f"{branch[q, 2]:.6g} m but z_i - z_j = {zp[ci[q]] - zp[cj[q]]:.6g} m; dz must be r_i - r_j "
                         "(z is not periodic)")
    return cg.contact_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, off, zp, coff, ci, cj, force, branch)


def cell_sides(cell_d) -> tuple[float, float]:
    """(x, y) sides in diameters of `lateral_cell_d`: one number (square cells) or a pair
    [x, y] (a non-square small box's own cells). Refuses anything else, naming the key."""
    sides = list(cell_d) if isinstance(cell_d, (list, tuple, np.ndarray)) else [cell_d]
    try:
        vals = [float(v) for v in sides]
    except (TypeError, ValueError):
        vals = []
    if len(vals) not in (1, 2) or not all(v > 0 and math.isfinite(v) for v in vals):
        raise InputError("lateral_cell_d must be a positive number of diameters or a pair "
                         f"[x, y] of them, got {cell_d!r}")
    return (vals[0], vals[-1])


def lateral_cells(box, d_ref: float, cell_d) -> tuple[int, int, float, float]:
    """(nx, ny, dx, dy): cells of sides about cell_d * d_ref tiling the periodic plane of
    `box` ((3, 2) bounds), n = max(1, round(L / (side d_ref))) along each length L;
    cell_d: one side for both or (x, y) sides, in diameters (cell_sides)."""
    out = []
    for a, side in enumerate(cell_sides(cell_d)):
        length = float(box[a][1] - box[a][0])
        out.append(max(1, round(length / (side * d_ref))))
    nx, ny = out
    return nx, ny, float(box[0][1] - box[0][0]) / nx, float(box[1][1] - box[1][0]) / ny


def cell_momentum(ch, box, cells: tuple[int, int], grid, kern, kp, qnodes, qweights, sphere_exact) -> np.ndarray:
    """sum_c |J_c(z)|^2 / M_c(z) of each snapshot of chunk `ch`: (n_snap, nz), raw (not / A).

    The plane of `box` is cut into cells[0] x cells[1] lateral cells; M_c and J_c are the
    kernel sums of the flowing grains' m and m v in cell c, with the profiles' kernel and
    grid (granflow.cg.cell_momentum_sums). k - (this) / A is the kinetic trace about each
    cell's own mean velocity: with one cell it is T_local's, to rounding.
    """
    c = ch.cols
    lo = (float(box[0][0]), float(box[1][0]))
    lengths = (float(box[0][1] - box[0][0]), float(box[1][1] - box[1][0]))
    return cg.cell_momentum_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, ch.offsets, c["x"], c["y"], c["z"],
                                 c["mass"], c["frozen"], c["diameter"], c["vx"], c["vy"], c["vz"], lo, lengths,
                                 cells, qnodes, qweights, sphere_exact)
