"""Time-averaged depth profiles: particles.parquet (+ contacts.parquet) -> profiles.nc.

Definitions (tension positive, A = Lx Ly):

    rho  = sum m_i W(z - z_i) / A              (W: windowed kernel, see granflow.cg)
    phi  = sum V_i W(z - z_i) / A              (V_i = pi d_i^3 / 6)
    j    = sum m_i v_i W / A,   k = sum m_i v_i v_i W / A,   md = sum m_i d_i W / A
    sigma^c (contact)  = -(1/A) sum_pairs f_a r_b psi(z)     (closed-form line integral)
    sigma^c (virial)   = (1/A) sum_i S_i,ab W(z - z_i)       (LAMMPS stress/atom NULL virial)

Particle sums (rho, phi, j, k, md) leave frozen particles out; they enter the stress
through their contacts (contact method: contacts.parquet lists them) or, for the virial
method, through their own stress/atom (their half of each wall contact's virial).
`weighting`: `point` (mass at the centre) or `volume` (each sphere split by its slices).

Virial sign and transpose: LAMMPS stress/atom is S_ab = -(1/2) sum_j r_ij,a f_ij,b per
atom (pressure*volume, "xz" = -(1/2) sum r_x f_z), so sum_i S_i,ab = -sum_pairs r_a f_b.
The contact method's sigma_ab ~ -f_a r_b; the virial method stores sigma_ab = sum S_ab W/A,
whose global integral equals the contact method's sigma_ba: identical for the diagonal,
and for xy, xz, yz it is the transpose (f_z r_x instead of f_x r_z). The two differ by
the antisymmetric part, -sum r x f = total contact torque = d/dt of the total spin, which
vanishes on a steady time average. (LAMMPS stores only 6 components, so the f_x r_z
ordering cannot be recovered from stress/atom.)

Time averaging: the linear fields rho, phi, j, k, md, sigma^c are averaged over the
snapshots first; then V = j/rho, sigma^k = -(k - rho V V), sigma = sigma^c + sigma^k,
p = -tr(sigma)/3, tau = |sigma_xz|, mu = tau/p, gamma_dot = dV_x/dz (centred differences),
I = |gamma_dot| d_mean / sqrt(p/rho_p), T = tr(k - rho V V)/(3 rho), d_mean = md/rho
(mass-weighted mean diameter). T_local = <tr(k_s - j_s j_s / rho_s)>/(3 rho): the same
about each snapshot's own mean velocity, without the mean flow's swings over the window.
T_cell (only with `lateral_cell_d`): <tr(k_s) - sum_c |J_c,s|^2 / (M_c,s A)>/(3 rho), the
same about the mean velocity of each lateral cell c of about lateral_cell_d mean diameters
a side (nx x ny cells tiling the periodic plane; M_c, J_c: the kernel sums of m and m v in
the cell, granflow.cg.stream.cell_momentum). T_local is T_cell with one cell; T and
T_local hold waves as long as the box, T_cell at a set side does not (measured across
boxes in docs/results/scaling.md "The temperature at a set cell side in every profile").
Where rho <= 1e-10 max(rho) (no material), V, T, T_local, T_cell, d_mean, mu, I and gamma_dot are
NaN; mu and I are NaN where p <= 0. SEM: the snapshots are split
into `n_blocks` contiguous blocks, every derived field is computed per block from the
block-averaged linear fields, SEM = std(blocks, ddof=1)/sqrt(n_blocks). Blocks are honest
when at least two integrated autocorrelation times long: attributes tau_int_s,
statistical_inefficiency, n_eff, block_tau, tau_series (granflow.analysis.stationarity
.block_correlation of the depth-integrated j_x and sigma^c_xz per snapshot); `granflow
coarse-grain` warns when block_tau < 2.

Streaming: given particles.parquet (and contacts.parquet) paths, `coarse_grain` reads them
row group by row group (`granflow.io.snapshots`): a first pass over step, time, z, diameter,
frozen fixes the window, the grid and d_ref; the second reads only the columns the stress
method needs and sums each chunk of whole snapshots; memory holds a chunk and the
(n_snapshots, nz, 18) per-snapshot sums, not the particle table. A DataFrame goes the
same way (sorted by (step, id) first only if it is not).

Checks:
  mass_error = mean over snapshots of |sum_k rho_k A dz - M_flowing| / M_flowing.
  momentum_residual: R_a(z) = d(sigma^c_az - k_az)/dz + rho g_a (a = x, y, z), the steady
    momentum balance (d sigma_az/dz + rho g_a = 0 when V_z = 0; -k_az is sigma^k_az -
    rho V_a V_z, so this form also holds with a mean V_z), on the bulk points
    z_lo + 2 reach + d <= z <= z_hi - 2 reach - d (z_lo, z_hi: lowest/highest flowing
    centre, averaged over snapshots; reach: kernel support + window/2; d: mean diameter);
    momentum_residual = rms_bulk(|R|) * H_bulk / max_bulk |(sigma_xz, sigma_yz, sigma_zz)|.
    NaN when the bulk has fewer than 3 points. The workflow warns above 0.05.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from granflow import cg
from granflow.analysis import stationarity
from granflow.atomic import atomic_path
from granflow.cg import stream as cgstream
from granflow.config import schema as _settings
from granflow.errors import InputError
from granflow.io import cf, netcdf, snapshots

__all__ = ["coarse_grain", "read_particles", "read_contacts", "derive", "write_profiles"]

# coarse-graining defaults: the config schema's (granflow.config.schema, their one owner)
_CG = _settings.defaults("coarse_grain")
PARTICLE_COLUMNS = ["step", "time", "id", "x", "y", "z", "vx", "vy", "vz", "diameter", "mass", "frozen"]
VIRIAL_COLUMNS = ["sxx", "syy", "szz", "sxy", "sxz", "syz"]
CONTACT_COLUMNS = ["step", "i", "j", "fx", "fy", "fz", "dx", "dy", "dz"]
# linear (time-averageable) fields
LINEAR = ["rho", "phi", "jx", "jy", "jz", "kxx", "kyy", "kzz", "kxy", "kxz", "kyz", "md"] + [
    f"sc_{c}" for c in cg.STRESS_COMPONENTS
]
RHO_EPS = 1e-10


def add_snapshot_agitation(lin_snap: dict[str, np.ndarray]) -> None:
    """Add the linear field "kth" (n_snap, nz) to per-snapshot sums: tr(k - j j / rho) of
    each snapshot, the kinetic trace about that snapshot's own mean velocity at each
    height (0 where the snapshot has no material). Averaged over the snapshots it gives
    T_local = <kth> / (3 <rho>), which leaves out what T keeps: the swings of the mean flow
    itself over the window (T - T_local = tr(<j j / rho> - <j><j>/<rho>) / (3 <rho>) >= 0)."""
    rho = lin_snap["rho"]
    peak = np.max(rho, axis=-1, keepdims=True) if rho.size else 0.0
    has = rho > RHO_EPS * peak
    safe = np.where(has, rho, 1.0)
    jj = lin_snap["jx"] ** 2 + lin_snap["jy"] ** 2 + lin_snap["jz"] ** 2
    k = lin_snap["kxx"] + lin_snap["kyy"] + lin_snap["kzz"]
    lin_snap["kth"] = np.where(has, k - jj / safe, 0.0)


def add_cell_agitation(lin_snap: dict[str, np.ndarray], cell_jj: np.ndarray) -> None:
    """Add the linear field "kth_cell" (n_snap, nz): tr(k) - cell_jj, the kinetic trace
    about the mean velocity of each lateral cell (cell_jj = sum_c |J_c|^2 / (M_c A), from
    granflow.cg.stream.cell_momentum divided by the area; 0 where the snapshot has no
    material). T_cell = <kth_cell> / (3 <rho>)."""
    rho = lin_snap["rho"]
    peak = np.max(rho, axis=-1, keepdims=True) if rho.size else 0.0
    k = lin_snap["kxx"] + lin_snap["kyy"] + lin_snap["kzz"]
    lin_snap["kth_cell"] = np.where(rho > RHO_EPS * peak, k - cell_jj, 0.0)


VARIABLES = cf.FIELDS  # name: (units, long_name); granflow.io.cf owns the table


# ------------------------------------------------------------------------------ input


def read_particles(path: str | Path, columns: list[str] | None = None) -> tuple[pd.DataFrame, dict]:
    """Read particles.parquet whole (`columns` only, if given); returns (table, `granflow` metadata).

    `coarse_grain` streams the file itself when given its path; this is for small files.
    """
    import pyarrow.parquet as pq

    meta = snapshots.read_meta(path)
    return pq.read_table(path, columns=columns, page_checksum_verification=True).to_pandas(), meta


def read_contacts(path: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    import pyarrow.parquet as pq

    return pq.read_table(path, columns=columns, page_checksum_verification=True).to_pandas()


def _check_columns(table, needed: list[str], what: str) -> None:
    """table: a DataFrame or its column names."""
    have = set(getattr(table, "columns", table))
    missing = [c for c in needed if c not in have]
    if missing:
        raise InputError(f"{what}: missing columns {missing}; expected the data contract (docs/outputs.md)")


# ------------------------------------------------------------------------- derivation


def derive(lin: dict[str, np.ndarray], z: np.ndarray, rho_p: float) -> dict[str, np.ndarray]:
    """Derived profile fields from (time-averaged) linear fields; arrays along the last axis z."""
    rho = lin["rho"]
    peak = np.max(rho, axis=-1, keepdims=True) if rho.size else 0.0
    mask = rho > RHO_EPS * peak
    out: dict[str, np.ndarray] = {"phi": lin["phi"].copy(), "rho": rho.copy()}
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        safe = np.where(mask, rho, 1.0)
        V = {a: np.where(mask, lin[f"j{a}"] / safe, np.nan) for a in "xyz"}
        V0 = {a: np.where(mask, V[a], 0.0) for a in "xyz"}
        for a in "xyz":
            out[f"v{a}"] = V[a]
        tr = 0.0
        for c in cg.STRESS_COMPONENTS:
            a, b = c
            kin = lin[f"k{c}"] - rho * V0[a] * V0[b]  # k - rho V V (= k where no material)
            out[f"sigma_{c}"] = lin[f"sc_{c}"] - kin
            if a == b:
                tr = tr + kin
        p = -(out["sigma_xx"] + out["sigma_yy"] + out["sigma_zz"]) / 3.0
        out["p"] = p
        out["tau"] = np.abs(out["sigma_xz"])
        ok = mask & (p > 0)
        psafe = np.where(ok, p, 1.0)
        out["mu"] = np.where(ok, out["tau"] / psafe, np.nan)
        gd = np.gradient(V["x"], z, axis=-1) if z.size > 1 else np.full_like(rho, np.nan)
        out["gamma_dot"] = np.where(mask, gd, np.nan)
        out["d_mean"] = np.where(mask, lin["md"] / safe, np.nan)
        out["I"] = np.where(ok, np.abs(out["gamma_dot"]) * out["d_mean"] / np.sqrt(psafe / rho_p), np.nan)
        out["T"] = np.where(mask, tr / (3.0 * safe), np.nan)
        out["T_local"] = np.where(mask, lin["kth"] / (3.0 * safe), np.nan)
        if "kth_cell" in lin:
            out["T_cell"] = np.where(mask, lin["kth_cell"] / (3.0 * safe), np.nan)
    return out


def _momentum_residual(lin, z, gravity, zlo, zhi, reach, d, sigma):
    dz = z[1] - z[0]
    bulk = (z >= zlo + reach + 0.5 * d) & (z <= zhi - reach - 0.5 * d)
    if bulk.sum() < 3:
        return float("nan")
    res2 = np.zeros(bulk.sum())
    for ia, a in enumerate("xyz"):
        flux = lin[f"sc_{a}z" if a != "z" else "sc_zz"] - lin[f"k{a}z" if a != "z" else "kzz"]
        r = np.gradient(flux, dz) + lin["rho"] * gravity[ia]
        res2 += r[bulk] ** 2
    scale = np.sqrt(sigma["sigma_xz"] ** 2 + sigma["sigma_yz"] ** 2 + sigma["sigma_zz"] ** 2)[bulk].max()
    if not scale > 0:
        return float("nan")
    height = z[bulk][-1] - z[bulk][0]
    return float(np.sqrt(res2.mean()) * height / scale)


# ------------------------------------------------------------------------- main entry


RHO_P_RTOL = 1e-6


def grain_density(df: pd.DataFrame) -> float:
    """rho_p = mass / (pi d^3 / 6) of the flowing grains, for a dump without a case.

    Refused (InputError) where it differs by more than RHO_P_RTOL relative between
    grains of one type, or between the flowing types (then rho_p must be given)."""
    from granflow.errors import InputError

    rho = df["mass"].to_numpy(float) / (np.pi * df["diameter"].to_numpy(float) ** 3 / 6.0)
    types = df["type"].to_numpy() if "type" in df else np.zeros(len(rho), int)
    per_type = {}
    for t in np.unique(types):
        r = rho[types == t]
        lo, hi = float(r.min()), float(r.max())
        if hi - lo > RHO_P_RTOL * hi:
            raise InputError(f"grain density mass/(pi d^3/6) of type {int(t)} ranges over "
                             f"{lo:.7g} .. {hi:.7g} kg/m^3 (more than {RHO_P_RTOL:g} relative): "
                             "no single rho_p; give a case (--case) with rho_p")
        per_type[int(t)] = float(r.mean())
    values = list(per_type.values())
    if max(values) - min(values) > RHO_P_RTOL * max(values):
        raise InputError(f"flowing grain types have densities {per_type} kg/m^3: no single "
                         "rho_p; give a case (--case) with rho_p")
    return float(np.mean(values))


def coarse_grain(
    particles,
    meta: dict | None = None,
    contacts=None,
    *,
    kernel: str = _CG["kernel"],
    width_d: float = _CG["width_d"],
    stress: str = _CG["stress"],
    weighting: str = _CG["weighting"],
    n_blocks: int = _CG["n_blocks"],
    lateral_cell_d: float | tuple[float, float] | None = _CG["lateral_cell_d"],
    dz_d: float | None = None,
    grid_refine: int = 1,
    cutoff: float | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    attrs: dict | None = None,
    chunk_rows: int = snapshots.CHUNK_ROWS,
):
    """Coarse-grain particle (and contact) snapshots into a time-averaged xarray.Dataset.

    particles: particles.parquet (a path: streamed row group by row group, memory
    independent of the number of snapshots) or its table (DataFrame); meta: its `granflow`
    metadata (box, gravity, rho_p; read from the file when None); contacts:
    contacts.parquet (path) or its table (required for stress='contact'); width_d: kernel
    width in mean flowing diameters; lateral_cell_d: also T_cell, about the mean velocity
    of lateral cells of about this side (in mean flowing diameters; a pair: the x and y
    sides; None: not); dz_d: grid spacing in diameters (default per kernel, see
    granflow.cg.make_kernel); grid_refine: the default spacing divided by this
    (the resolution study: a finer grid at the same width); cutoff: gaussian cutoff in widths (default 3);
    t_start/t_end: steady window (inclusive, s); attrs: extra attributes (case params);
    chunk_rows: particle rows per streamed chunk (whole snapshots, at least one per numba
    thread). Returns the profiles.nc Dataset (the data contract, docs/outputs.md).
    """
    src, csrc, meta = _sources(particles, meta, contacts, stress, weighting)
    src, scan, min_snap = _scan(src, t_start, t_end, chunk_rows)
    setup = _setup(src, meta, scan, kernel=kernel, width_d=width_d, weighting=weighting,
                   lateral_cell_d=lateral_cell_d, dz_d=dz_d, grid_refine=grid_refine, cutoff=cutoff,
                   chunk_rows=chunk_rows)
    sums, m_tot, cell_jj = _chunk_sums(src, csrc, scan, setup, stress, chunk_rows, min_snap)
    return _finish(sums, m_tot, cell_jj, scan, setup, kernel=kernel, width_d=width_d, stress=stress,
                   weighting=weighting, n_blocks=n_blocks, lateral_cell_d=lateral_cell_d, attrs=attrs)


# The stages of coarse_grain: open and check the sources; scan them (snapshots in the window,
# the height range, d_ref); set up the kernel and grid; sum chunk by chunk; finish (time
# average, blocks, checks, the Dataset).


def _sources(particles, meta, contacts, stress: str, weighting: str):
    """The particle source (and the contact source for stress='contact'), their columns
    checked, and the particles' metadata (read from the file when None)."""
    if stress not in ("virial", "contact"):
        raise InputError(f"stress method must be 'virial' or 'contact', got {stress!r}")
    if weighting not in ("point", "volume"):
        raise InputError(f"weighting must be 'point' or 'volume', got {weighting!r}")
    if stress == "contact" and contacts is None:
        raise InputError("stress='contact' needs contacts.parquet (--contacts); or use --stress virial")
    src = snapshots.ParticleSource(particles)
    if meta is None:
        meta = snapshots.read_meta(particles)
    _check_columns(src.columns, PARTICLE_COLUMNS + (VIRIAL_COLUMNS if stress == "virial" else []), src.what)
    csrc = None
    if stress == "contact":
        csrc = snapshots.ContactSource(contacts)
        _check_columns(csrc.columns, CONTACT_COLUMNS, csrc.what)
    return src, csrc, meta


def _scan(src, t_start, t_end, chunk_rows: int):
    """The first pass (granflow.cg.stream.scan): (the source, sorted in memory if its file is
    not sorted by step, the scan, the snapshots per chunk that the kernels' threads need)."""
    min_snap = max(1, cgstream.kernel_threads())  # prange runs over the snapshots of a chunk
    try:
        scan = cgstream.scan(src, t_start, t_end, chunk_rows, workers=min_snap)
    except snapshots.Unsorted:
        src = src.sorted_in_memory()
        scan = cgstream.scan(src, t_start, t_end, chunk_rows, workers=min_snap)
    return src, scan, min_snap


@dataclass
class _Setup:
    """What the sums and the finish share: the box, the grain density, the kernel and grid."""
    box: np.ndarray
    area: float
    gravity: np.ndarray
    rho_p: float
    d_ref: float
    width: float
    kern: object
    dz: float
    grid: object
    kp: object
    qn: np.ndarray
    qw: np.ndarray
    sphere_exact: bool
    cells: tuple | None


def _setup(src, meta: dict, scan: dict, *, kernel: str, width_d: float, weighting: str, lateral_cell_d,
           dz_d, grid_refine: int, cutoff, chunk_rows: int) -> _Setup:
    """The box and its area, gravity, the grain density, the kernel at width_d d_ref and its
    grid over the scanned height range, the volume quadrature, the lateral cells."""
    box = np.asarray(meta["box"], dtype=float)
    area = float((box[0, 1] - box[0, 0]) * (box[1, 1] - box[1, 0]))
    # a dump from outside the workflow has no case: no gravity unless given, and the
    # grain density from mass and diameter (of the first chunk's flowing grains)
    gravity = np.asarray(meta.get("gravity") or [0.0, 0.0, 0.0], dtype=float)
    if meta.get("rho_p") is not None:
        rho_p = float(meta["rho_p"])
    else:
        first = next(src.chunks(["type", "mass", "diameter", "frozen"], chunk_rows=chunk_rows,
                                by_id=False, ahead=False))
        cols = pd.DataFrame(first.cols)
        rho_p = grain_density(cols[~cols["frozen"].astype(bool)])
    d_ref = scan["d_ref"]

    width = width_d * d_ref
    kern, dz = cg.make_kernel(kernel, width, cutoff=cutoff, dz=None if dz_d is None else dz_d * d_ref,
                              refine=int(grid_refine))
    extra = scan["r_max"] if weighting == "volume" else 0.0
    grid = cg.make_grid(scan["z_min"], scan["z_max"], kern, dz, extra=extra)
    kp = kern.params(dz)
    if weighting == "volume":
        qn, qw = cg.volume_quadrature()
    else:
        qn, qw = np.zeros(1), np.ones(1)
    sphere_exact = weighting == "volume" and kernel == "heaviside"
    cells = None if lateral_cell_d is None else cgstream.lateral_cells(box, d_ref, lateral_cell_d)
    return _Setup(box=box, area=area, gravity=gravity, rho_p=rho_p, d_ref=d_ref, width=width, kern=kern, dz=dz,
                  grid=grid, kp=kp, qn=qn, qw=qw, sphere_exact=sphere_exact, cells=cells)


def _chunk_sums(src, csrc, scan: dict, su: _Setup, stress: str, chunk_rows: int, min_snap: int):
    """The sums, chunk by chunk: (n_snap, nz, 18) linear fields, m_tot per snapshot, and the
    lateral cells' sum |J_c|^2/M_c (or None); the per-particle quantities are formed in the
    kernel (cg.particle_field_sums), whose working memory is reused from chunk to chunk
    (`scratch`)."""
    steps = scan["steps"]
    nsnap = len(steps)
    grid, kern, kp = su.grid, su.kern, su.kp
    sums = np.empty((nsnap, grid.nz, len(LINEAR)))
    m_tot = np.empty(nsnap)
    names = [c for c in cgstream.CG_COLUMNS if c != "step"] + (VIRIAL_COLUMNS if stress == "virial" else [])
    cell_jj = None
    if su.cells is not None:
        names += cgstream.CELL_COLUMNS
        cell_jj = np.empty((nsnap, grid.nz))
    window = steps if scan["windowed"] else None
    scratch: dict = {}
    s0 = 0
    for ch in src.chunks(names, steps=window, chunk_rows=chunk_rows, min_snapshots=min_snap):
        col = ch.cols
        n = len(ch.steps)
        frozen = col["frozen"].astype(bool, copy=False)
        virial = [col[c] for c in VIRIAL_COLUMNS] if stress == "virial" else None
        part = cg.particle_field_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, ch.offsets, col["z"], col["mass"],
                                      frozen, col["diameter"], col["vx"], col["vy"], col["vz"], virial, su.qn, su.qw,
                                      su.sphere_exact, scratch)
        nf = part.shape[2]
        sums[s0:s0 + n, :, :nf] = part
        if stress == "contact":
            sums[s0:s0 + n, :, nf:] = cgstream.contact_stress(csrc, ch, CONTACT_COLUMNS, grid, kern, kp,
                                                              scan["d_all"], scratch)
        m_tot[s0:s0 + n] = cgstream.mass_per_snapshot(ch.offsets, col["mass"], frozen)  # flowing mass
        if su.cells is not None:
            cell_jj[s0:s0 + n] = cgstream.cell_momentum(ch, su.box, su.cells[:2], grid, kern, kp, su.qn, su.qw,
                                                        su.sphere_exact)
        s0 += n
    if s0 != nsnap:
        raise InputError(f"{src.what}: {s0} snapshots on the second read, {nsnap} on the first (file changed?)")
    return sums, m_tot, cell_jj


def _finish(sums, m_tot, cell_jj, scan: dict, su: _Setup, *, kernel: str, width_d: float, stress: str,
            weighting: str, n_blocks: int, lateral_cell_d, attrs: dict | None):
    """Snapshot fields, the mass check, the time average and its block SEM, the momentum
    residual, and the Dataset with its attributes."""
    import xarray as xr

    times = scan["times"]
    nsnap = len(scan["steps"])
    area, dz, zg, kern, cells = su.area, su.dz, su.grid.z, su.kern, su.cells
    sums /= area
    lin_snap = {name: sums[:, :, i] for i, name in enumerate(LINEAR)}
    add_snapshot_agitation(lin_snap)
    if cells is not None:
        add_cell_agitation(lin_snap, cell_jj / area)

    # checks per snapshot
    has_mass = m_tot > 0
    cg_mass = lin_snap["rho"].sum(axis=1) * area * dz
    mass_error = (float(np.mean(np.abs(cg_mass[has_mass] - m_tot[has_mass]) / m_tot[has_mass]))
                  if has_mass.any() else float("nan"))

    # time average, blocks
    lin = {k: v.mean(axis=0) for k, v in lin_snap.items()}
    fields = derive(lin, zg, su.rho_p)
    nb = min(int(n_blocks), nsnap)
    if nb >= 2:
        blocks = np.array_split(np.arange(nsnap), nb)
        lin_b = {k: np.stack([v[b].mean(axis=0) for b in blocks]) for k, v in lin_snap.items()}
        fb = derive(lin_b, zg, su.rho_p)
        sem = {k: np.std(v, axis=0, ddof=1) / math.sqrt(nb) for k, v in fb.items()}
    else:
        sem = {k: np.full_like(v, np.nan) for k, v in fields.items()}
    # are the blocks longer than the correlation time? (momentum and shear stress integrals)
    corr = stationarity.block_correlation({"jx": lin_snap["jx"].sum(axis=1), "sigma_xz":
                                           lin_snap["sc_xz"].sum(axis=1)}, times, nb)

    mom = _momentum_residual(lin, zg, su.gravity, scan["z_lo"], scan["z_hi"], kern.reach, su.d_ref, fields)

    data = {}
    for name, (units, long_name) in VARIABLES.items():
        if name not in fields:  # T_cell without lateral_cell_d
            continue
        data[name] = ("z", fields[name], {"units": units, "long_name": long_name})
        data[f"{name}_sem"] = ("z", sem[name], {"units": units, "long_name": f"standard error of {name} ({nb} blocks)"})
    ds = xr.Dataset(data, coords={"z": ("z", zg, {"units": "m", "long_name": "height (window centre)"})})
    at = dict(_flatten(attrs or {}))
    at.update(
        kernel=kernel, width=float(su.width), width_d=float(width_d), cutoff=float(kern.cutoff),
        kernel_std=float(kern.std), dz=float(dz), window=float(kern.window), stress_method=stress,
        weighting=weighting, t_start=float(times[0]), t_end=float(times[-1]), n_snapshots=int(nsnap),
        n_blocks=int(nb), area=area, rho_p=su.rho_p, d_ref=su.d_ref, mass_error=mass_error,
        momentum_residual=mom, **corr,
        conventions=("tension-positive Cauchy stress; sigma_ab ~ f_a r_b (contact) or sum S_ab "
                     "(virial, transpose for off-diagonals); values are kernel fields averaged over "
                     "the window [z-window/2, z+window/2]; d_mean mass-weighted"),
    )
    if cells is not None:
        sides = cgstream.cell_sides(lateral_cell_d)
        at.update(lateral_cell_d=sides[0] if sides[0] == sides[1] else list(sides),  # as asked
                  cell_nx=int(cells[0]), cell_ny=int(cells[1]), cell_dx=cells[2], cell_dy=cells[3])
    ds.attrs = at
    return ds


def _flatten(d: dict, prefix: str = ""):
    """Flatten nested case parameters into netCDF-safe attributes (str or number)."""
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _flatten(v, key + "_")
        elif isinstance(v, bool):
            yield key, int(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            yield key, v
        elif (isinstance(v, (list, tuple)) and v
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            yield key, np.asarray(v, dtype=float)
        elif v is None:
            yield key, "null"
        elif isinstance(v, (list, tuple)):
            yield key, json.dumps(v)
        else:
            yield key, str(v)


# ------------------------------------------------------------------------------ output


def write_profiles(ds, path: str | Path) -> None:
    """Write profiles.nc (netCDF4, CF-1.11 attributes from granflow.io.cf; `ds` is not changed)."""
    out = cf.profiles(ds.copy())
    with atomic_path(path) as tmp:
        netcdf.write(out, tmp, encoding=cf.encoding(out))


# --------------------------------------------------------------------------------- CLI


MOMENTUM_RESIDUAL_WARN = 0.05
