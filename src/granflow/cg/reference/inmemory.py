"""The whole-table coarse-graining of granflow before streaming, kept as the in-memory
twin that tests/test_cg.py compares `granflow.cg.profiles.coarse_grain` against.

It holds every snapshot in one pandas table, sorts it by (step, id), and builds the
per-snapshot sums in one call; the streamed version must give the same profiles to
rounding. Not used by the package.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from granflow import cg
from granflow.cg.profiles import (
    CONTACT_COLUMNS,
    LINEAR,
    PARTICLE_COLUMNS,
    VARIABLES,
    VIRIAL_COLUMNS,
    _check_columns,
    _flatten,
    _momentum_residual,
    add_snapshot_agitation,
    derive,
)


def coarse_grain_in_memory(
    particles: pd.DataFrame,
    meta: dict,
    contacts: pd.DataFrame | None = None,
    *,
    kernel: str = "gaussian",
    width_d: float = 1.0,
    stress: str = "virial",
    weighting: str = "point",
    n_blocks: int = 5,
    dz_d: float | None = None,
    cutoff: float | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    attrs: dict | None = None,
):
    """Coarse-grain particle (and contact) snapshots into a time-averaged xarray.Dataset.

    particles: particles.parquet table; meta: its `granflow` metadata (box, gravity, rho_p);
    contacts: contacts.parquet table (required for stress='contact'); width_d: kernel
    width in mean flowing diameters; dz_d: grid spacing in diameters (default per
    kernel, see granflow.cg.make_kernel); cutoff: gaussian cutoff in widths (default 3);
    t_start/t_end: steady window (inclusive, s); attrs: extra attributes (case params).
    Returns the profiles.nc Dataset (the data contract, docs/outputs.md).
    """
    import xarray as xr

    if stress not in ("virial", "contact"):
        raise ValueError(f"stress method must be 'virial' or 'contact', got {stress!r}")
    if weighting not in ("point", "volume"):
        raise ValueError(f"weighting must be 'point' or 'volume', got {weighting!r}")
    if stress == "contact" and contacts is None:
        raise ValueError("stress='contact' needs contacts.parquet (--contacts); or use --stress virial")
    _check_columns(particles, PARTICLE_COLUMNS + (VIRIAL_COLUMNS if stress == "virial" else []), "particles")
    if contacts is not None and stress == "contact":
        _check_columns(contacts, CONTACT_COLUMNS, "contacts")

    df = particles
    if t_start is not None:
        df = df[df["time"] >= t_start]
    if t_end is not None:
        df = df[df["time"] <= t_end]
    if len(df) == 0:
        raise ValueError(f"no particle snapshots in the window t_start={t_start}, t_end={t_end}")
    df = df.sort_values(["step", "id"], kind="stable")
    steps, first = np.unique(df["step"].to_numpy(), return_index=True)
    nsnap = len(steps)
    offsets = np.append(first, len(df)).astype(np.int64)
    times = df["time"].to_numpy()[first]

    box = np.asarray(meta["box"], dtype=float)
    area = float((box[0, 1] - box[0, 0]) * (box[1, 1] - box[1, 0]))
    gravity = np.asarray(meta.get("gravity", [0.0, 0.0, 0.0]), dtype=float)
    rho_p = float(meta["rho_p"])

    frozen = df["frozen"].to_numpy().astype(bool)
    flowing = ~frozen
    if not flowing.any():
        raise ValueError("every particle is frozen: nothing to coarse-grain")
    z = df["z"].to_numpy(dtype=float)
    diam = df["diameter"].to_numpy(dtype=float)
    mass = df["mass"].to_numpy(dtype=float)
    vel = df[["vx", "vy", "vz"]].to_numpy(dtype=float)
    d_ref = float(diam[flowing].mean())

    width = width_d * d_ref
    kern, dz = cg.make_kernel(kernel, width, cutoff=cutoff, dz=None if dz_d is None else dz_d * d_ref)
    radius = 0.5 * diam
    extra = float(radius.max()) if weighting == "volume" else 0.0
    grid = cg.make_grid(float(z.min()), float(z.max()), kern, dz, extra=extra)
    kp = kern.params(dz)
    zg = grid.z

    # per-particle linear quantities (frozen rows carry zeros except their stress/atom)
    fl = flowing.astype(float)
    m = mass * fl
    vx, vy, vz = vel.T
    cols = [m, np.pi * diam**3 / 6.0 * fl, m * vx, m * vy, m * vz, m * vx * vx, m * vy * vy, m * vz * vz,
            m * vx * vy, m * vx * vz, m * vy * vz, m * diam]
    if stress == "virial":
        cols += [df[c].to_numpy(dtype=float) for c in VIRIAL_COLUMNS]
    vals = np.ascontiguousarray(np.column_stack(cols))
    if weighting == "volume":
        qn, qw = cg.volume_quadrature()
    else:
        qn, qw = np.zeros(1), np.ones(1)
    sphere_exact = weighting == "volume" and kernel == "heaviside"
    sums = cg.particle_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, offsets, z, radius, vals, qn, qw, sphere_exact)
    sums /= area
    if stress == "virial":
        sc = sums[:, :, 12:18]
    else:
        sc = _contact_stress(contacts, df, steps, offsets, grid, kern, kp) / area
    lin_snap = {name: sums[:, :, i] for i, name in enumerate(LINEAR[:12])}
    for i, c in enumerate(cg.STRESS_COMPONENTS):
        lin_snap[f"sc_{c}"] = sc[:, :, i]
    add_snapshot_agitation(lin_snap)

    # checks per snapshot
    # flowing mass per snapshot (bincount, not reduceat: an empty snapshot sums to 0)
    counts = np.diff(offsets)
    m_tot = np.bincount(np.repeat(np.arange(len(counts)), counts), weights=m, minlength=len(counts))
    has_mass = m_tot > 0
    cg_mass = lin_snap["rho"].sum(axis=1) * area * dz
    mass_error = (float(np.mean(np.abs(cg_mass[has_mass] - m_tot[has_mass]) / m_tot[has_mass]))
                  if has_mass.any() else float("nan"))

    # time average, blocks
    lin = {k: v.mean(axis=0) for k, v in lin_snap.items()}
    fields = derive(lin, zg, rho_p)
    nb = min(int(n_blocks), nsnap)
    if nb >= 2:
        blocks = np.array_split(np.arange(nsnap), nb)
        lin_b = {k: np.stack([v[b].mean(axis=0) for b in blocks]) for k, v in lin_snap.items()}
        fb = derive(lin_b, zg, rho_p)
        sem = {k: np.std(v, axis=0, ddof=1) / math.sqrt(nb) for k, v in fb.items()}
    else:
        sem = {k: np.full_like(v, np.nan) for k, v in fields.items()}

    zlo = float(np.mean([z[a:b][flowing[a:b]].min() for a, b in zip(offsets[:-1], offsets[1:]) if flowing[a:b].any()]))
    zhi = float(np.mean([z[a:b][flowing[a:b]].max() for a, b in zip(offsets[:-1], offsets[1:]) if flowing[a:b].any()]))
    mom = _momentum_residual(lin, zg, gravity, zlo, zhi, kern.reach, d_ref, fields)

    ds = xr.Dataset(coords={"z": ("z", zg, {"units": "m", "long_name": "height (window centre)"})})
    for name, (units, long_name) in VARIABLES.items():
        if name not in fields:  # T_cell: the twin has no lateral cells
            continue
        ds[name] = ("z", fields[name], {"units": units, "long_name": long_name})
        ds[f"{name}_sem"] = ("z", sem[name], {"units": units, "long_name": f"standard error of {name} ({nb} blocks)"})
    at = dict(_flatten(attrs or {}))
    at.update(
        kernel=kernel, width=float(width), width_d=float(width_d), cutoff=float(kern.cutoff),
        kernel_std=float(kern.std), dz=float(dz), window=float(kern.window), stress_method=stress,
        weighting=weighting, t_start=float(times[0]), t_end=float(times[-1]), n_snapshots=int(nsnap),
        n_blocks=int(nb), area=area, rho_p=rho_p, d_ref=d_ref, mass_error=mass_error,
        momentum_residual=mom,
        conventions=("tension-positive Cauchy stress; sigma_ab ~ f_a r_b (contact) or sum S_ab "
                     "(virial, transpose for off-diagonals); values are kernel fields averaged over "
                     "the window [z-window/2, z+window/2]; d_mean mass-weighted"),
    )
    ds.attrs = at
    return ds


def _contact_stress(contacts, df, steps, offsets, grid, kern, kp):
    """Raw contact-stress sums (n_snap, nz, 6) for the snapshots `steps` (df sorted by step, id)."""
    c = contacts[contacts["step"].isin(steps)]
    rows = pd.DataFrame({"step": df["step"].to_numpy(), "id": df["id"].to_numpy(), "row": np.arange(len(df))})
    c = c.merge(rows.rename(columns={"id": "i", "row": "ri"}), on=["step", "i"], how="left", sort=False)
    c = c.merge(rows.rename(columns={"id": "j", "row": "rj"}), on=["step", "j"], how="left", sort=False)
    for col, end in (("ri", "i"), ("rj", "j")):
        if c[col].isna().any():
            bad = c[c[col].isna()].iloc[0]
            raise ValueError(f"contacts: particle {end}={int(bad[end])} at step {int(bad['step'])} is not in "
                             "particles.parquet (dump contacts and particles at the same steps)")
    c = c.sort_values("step", kind="stable")
    cs = c["step"].to_numpy()
    coff = np.searchsorted(cs, np.append(steps, steps[-1] + 1)).astype(np.int64)
    force = np.ascontiguousarray(c[["fx", "fy", "fz"]].to_numpy(dtype=float))
    branch = np.ascontiguousarray(c[["dx", "dy", "dz"]].to_numpy(dtype=float))
    ci = c["ri"].to_numpy(dtype=np.int64)
    cj = c["rj"].to_numpy(dtype=np.int64)
    zp = np.ascontiguousarray(df["z"].to_numpy(dtype=float))
    # r_z comes from the heights; a contact whose dz disagrees is a data error, not round-off
    mismatch = np.abs(zp[ci] - zp[cj] - branch[:, 2])
    tol = 1e-3 * float(df["diameter"].mean())
    if mismatch.size and mismatch.max() > tol:
        q = int(mismatch.argmax())
        raise ValueError(f"contacts: step {int(cs[q])} pair i={int(c['i'].iloc[q])} j={int(c['j'].iloc[q])}: dz="
                         f"{branch[q, 2]:.6g} m but z_i - z_j = {zp[ci[q]] - zp[cj[q]]:.6g} m; dz must be r_i - r_j "
                         "(z is not periodic)")
    return cg.contact_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, offsets, zp, coff, ci, cj, force, branch)
