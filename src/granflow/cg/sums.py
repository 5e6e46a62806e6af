"""Field sums on the grid: per-snapshot kernel sums of particle quantities and contact stresses.

All sums are raw (not divided by the area A); see granflow.cg for the definitions. The
kernels release the GIL (nogil): a reader thread builds the next chunk meanwhile
(granflow.io.snapshots.read_ahead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from granflow.cg.kernels import _C, _EPS_RZ, _H, _NWIN, Kernel, _sphere_cdf, _windowed_cdf, kernel_cdf, kernel_dpdf
from granflow.cg.lattice import _add_moments, _cell, _cheb_t, _eval_table, lattice_table

__all__ = ["N_QUAD_VOLUME", "STRESS_COMPONENTS", "N_PARTICLE_FIELDS", "Grid", "make_grid", "volume_quadrature",
           "particle_sums", "particle_field_sums", "cell_momentum_sums", "contact_sums", "particle_fields"]

STRESS_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")
# (force index a, branch index b) of each stored component, sigma_ab ~ f_a r_b
_COMP_AB = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]], dtype=np.int64)
N_QUAD_VOLUME = 8


@dataclass(frozen=True)
class Grid:
    """Uniform grid z_k = z0 + k*dz, k = 0..nz-1 (window centres)."""

    z0: float
    dz: float
    nz: int

    @property
    def z(self) -> np.ndarray:
        return self.z0 + self.dz * np.arange(self.nz)


def make_grid(zmin: float, zmax: float, kernel: Kernel, dz: float, extra: float = 0.0) -> Grid:
    """Grid covering [zmin - reach - extra, zmax + reach + extra] plus one cell each side.

    zmin/zmax: lowest/highest particle centre (frozen included); extra: largest particle
    radius for volume weighting.
    """
    lo = zmin - kernel.reach - extra - dz
    hi = zmax + kernel.reach + extra + dz
    nz = int(math.ceil((hi - lo) / dz)) + 1
    return Grid(z0=float(lo), dz=float(dz), nz=nz)


def volume_quadrature(n: int = N_QUAD_VOLUME) -> tuple[np.ndarray, np.ndarray]:
    """Nodes x_n in [-1, 1] (units of the radius) and weights of a sphere's volume profile.

    The weights (3/4)(1 - x_n^2) g_n (Gauss-Legendre g_n) sum to 1 exactly for n >= 2.
    """
    x, g = np.polynomial.legendre.leggauss(n)
    wts = 0.75 * (1.0 - x * x) * g
    return x, wts / wts.sum()



@njit(cache=True)
def _fill_cdf_lattice(lat, kind, kp, base, dz, m0, m1, shift):
    """lat[m - m0] = Phi(base + m*dz - shift) for m in [m0, m1]."""
    for m in range(m0, m1 + 1):
        lat[m - m0] = kernel_cdf(kind, base + m * dz - shift, kp)


@njit(cache=True, nogil=True, inline="always")
def _add_direct(acc, v, nf, zc, R, xq, wq, sphere_exact, kind, kp, reach, base, z0, dz, nz, n, h, lat):
    """acc[k, f] += w_k v[f] over the grid windows k of one quadrature node, by the direct path:
    the window-averaged kernel from its CDF on the lattice (lat: scratch of nz + n + 2).

    zc, R: the particle's centre and radius; xq, wq: the node (units of R) and its weight,
    both unused for the exact sphere slice (sphere_exact), whose reach grows by R.
    """
    if sphere_exact:
        zq = zc
        wq = 1.0
        ext = reach + R
    else:
        zq = zc + xq * R
        ext = reach
    klo = max(0, int(math.floor((zq - ext - z0) / dz)) - 1)
    khi = min(nz - 1, int(math.ceil((zq + ext - z0) / dz)) + 1)
    if khi < klo:
        return
    if sphere_exact:
        for m in range(klo, khi + n + 1):
            lat[m - klo] = _sphere_cdf(base + m * dz - zq, R)
    else:
        _fill_cdf_lattice(lat, kind, kp, base, dz, klo, khi + n, zq)
    for k in range(klo, khi + 1):
        wgt = wq * (lat[k + n - klo] - lat[k - klo]) / h
        if wgt != 0.0:
            for f in range(nf):
                acc[k, f] += wgt * v[f]


@njit(cache=True, nogil=True, inline="always")
def _fields_of(p, mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5, row):
    """row[:] = the per-particle quantities of particle p (see `particle_fields`)."""
    fl = 0.0 if frozen[p] else 1.0
    m = mass[p] * fl
    d = diameter[p]
    a, b, c = vx[p], vy[p], vz[p]
    row[0] = m
    row[1] = math.pi * (d * d * d) / 6.0 * fl
    row[2] = m * a
    row[3] = m * b
    row[4] = m * c
    row[5] = m * a * a
    row[6] = m * b * b
    row[7] = m * c * c
    row[8] = m * a * b
    row[9] = m * a * c
    row[10] = m * b * c
    row[11] = m * d
    if row.shape[0] > 12:
        row[12] = s0[p]
        row[13] = s1[p]
        row[14] = s2[p]
        row[15] = s3[p]
        row[16] = s4[p]
        row[17] = s5[p]


@njit(cache=True, parallel=True, nogil=True)
def _particle_sums(z0, dz, nz, kind, kp, offsets, zp, radius, rscale, vals, nf, cols, qnodes, qweights, sphere_exact,
                   tab, j0, out, work):
    """Sum_i a_i,f * W(z_k - z_i) per snapshot, into out (n_snap, nz, n_fields).

    offsets: (n_snap+1,) row ranges of each snapshot; zp: (n,) centres; rscale *
    radius: (n,) radii (used by volume weighting); vals: (n, nf) quantities a_i,f, or
    (0, 0) with `cols` = (mass, frozen, diameter, vx, vy, vz, sxx .. syz) from which each
    particle's nf quantities are formed in the loop (`_fields_of`: no (n, nf) table);
    qnodes/qweights: quadrature over the sphere in units of the radius (point
    weighting: [0.], [1.]); sphere_exact: use the exact sphere slice CDF (delta kernel);
    work: (n_snap, 2, nd, nz or 0, nf) scratch for the cell moments.
    W is the window-averaged kernel, so sum_k W dz = 1 exactly.
    """
    nsnap = offsets.shape[0] - 1
    given = vals.shape[0] > 0
    mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5 = cols
    n = int(kp[_NWIN])
    h = kp[_H]
    reach = kp[_C] + 0.5 * h
    base = z0 - 0.5 * h  # lattice point m sits at z0 - h/2 + m dz; window k = [m=k, m=k+n]
    ntab = tab.shape[2]
    for s in prange(nsnap):
        lat = np.empty(nz + n + 2)
        b1 = np.empty(ntab)
        b2 = np.empty(ntab)
        wt = np.empty(ntab)
        vp = np.empty(nf)
        v0 = np.empty(nf)  # the quantities of particle p
        acc = out[s]
        acc[:] = 0.0
        nd = tab.shape[1]
        tk = np.empty(nd)
        moments = work[s]
        moments[:] = 0.0
        for p in range(offsets[s], offsets[s + 1]):
            if given:
                for f in range(nf):
                    v0[f] = vals[p, f]
            else:
                _fields_of(p, mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5, v0)
            R = rscale * radius[p]
            nq = 1 if sphere_exact else qnodes.shape[0]
            for q in range(nq):
                if ntab > 0:
                    zq = zp[p] + qnodes[q] * R
                    t = (zq - z0) / dz
                    kc = _cell(t)
                    if kc + j0 >= 0 and kc + j0 + ntab <= nz:
                        # window inside the grid: Chebyshev moments of the cell (_add_moments)
                        theta = t - kc
                        half = 1 if theta > 0.5 else 0
                        _cheb_t(4.0 * (theta - 0.25 - 0.5 * half), tk)
                        wq = qweights[q]
                        for f in range(nf):
                            vp[f] = wq * v0[f]
                        for d in range(nd):
                            td = tk[d]
                            for f in range(nf):
                                moments[half, d, kc, f] += td * vp[f]
                        continue
                    kq = _eval_table(tab, t, b1, b2, wt) + j0
                    jlo = max(0, -kq)
                    jhi = min(ntab, nz - kq)
                    wq = qweights[q]
                    for jj in range(jlo, jhi):
                        wgt = wq * wt[jj]
                        row = acc[kq + jj]
                        for f in range(nf):
                            row[f] += wgt * v0[f]
                    continue
                _add_direct(acc, v0, nf, zp[p], R, qnodes[q], qweights[q], sphere_exact, kind, kp, reach, base, z0,
                            dz, nz, n, h, lat)
        if ntab > 0:
            _add_moments(acc, moments, tab, j0, ntab)
    return out



@njit(cache=True, parallel=True, nogil=True)
def _cell_sums(z0, dz, nz, kind, kp, offsets, xp, yp, zp, radius, mass, frozen, vx, vy, vz, x0, lx, y0, ly, ncx,
               ncy, qnodes, qweights, sphere_exact, tab, j0, out):
    """out[s, k] = sum_c |J_c(z_k)|^2 / M_c(z_k) over the ncx x ncy lateral cells (see
    `cell_momentum_sums`); the weights are `_particle_sums`' (its table or direct path)."""
    nsnap = offsets.shape[0] - 1
    n = int(kp[_NWIN])
    h = kp[_H]
    reach = kp[_C] + 0.5 * h
    base = z0 - 0.5 * h
    ntab = tab.shape[2]
    ncell = ncx * ncy
    for s in prange(nsnap):
        lat = np.empty(nz + n + 2)
        b1 = np.empty(ntab)
        b2 = np.empty(ntab)
        wt = np.empty(ntab)
        acc = np.zeros((ncell, nz, 4))
        v4 = np.empty(4)  # m, m vx, m vy, m vz of particle p
        res = out[s]
        res[:] = 0.0
        for p in range(offsets[s], offsets[s + 1]):
            if frozen[p]:
                continue
            ix = int(math.floor((xp[p] - x0) / lx * ncx)) % ncx
            iy = int(math.floor((yp[p] - y0) / ly * ncy)) % ncy
            if ix < 0:
                ix += ncx
            if iy < 0:
                iy += ncy
            cell = acc[ix * ncy + iy]
            m = mass[p]
            v4[0], v4[1], v4[2], v4[3] = m, m * vx[p], m * vy[p], m * vz[p]
            R = radius[p]
            nq = 1 if sphere_exact else qnodes.shape[0]
            for q in range(nq):
                if ntab > 0:
                    t = (zp[p] + qnodes[q] * R - z0) / dz
                    kq = _eval_table(tab, t, b1, b2, wt) + j0
                    for jj in range(max(0, -kq), min(ntab, nz - kq)):
                        wgt = qweights[q] * wt[jj]
                        row = cell[kq + jj]
                        for f in range(4):
                            row[f] += wgt * v4[f]
                    continue
                _add_direct(cell, v4, 4, zp[p], R, qnodes[q], qweights[q], sphere_exact, kind, kp, reach, base, z0,
                            dz, nz, n, h, lat)
        for c in range(ncell):
            for k in range(nz):
                M = acc[c, k, 0]
                if M > 0.0:
                    res[k] += (acc[c, k, 1] ** 2 + acc[c, k, 2] ** 2 + acc[c, k, 3] ** 2) / M
    return out


@njit(cache=True, parallel=True, nogil=True)
def _contact_sums(z0, dz, nz, kind, kp, p_offsets, zp, c_offsets, ci, cj, force, branch, tab, j0):
    """-sum_pairs f_a r_b psi(z_k) per snapshot, window-averaged; returns (n_snap, nz, 6).

    p_offsets/zp: particle rows per snapshot and their heights (frozen included);
    c_offsets: contact rows per snapshot; ci, cj: row indices (into zp) of i and j;
    force: (n, 3) force on i from j; branch: (n, 3) r_i - r_j, of which r_x, r_y are used
    (minimum image); r_z = z_i - z_j from the heights (z is not periodic).
    Components xx yy zz xy xz yz with sigma_ab ~ f_a r_b.

    Per-particle form. For |r_z| >= eps every component of a pair is its weight
    c_ab = f_a r_b / r_z (for b = z simply f_a) times r_z psi = G(z - z_j) - G(z - z_i),
    G the window-averaged CDF, so
        -sum_pairs c (G_j - G_i) = sum_p C_p G_p(z),  C_p = sum_{i=p} c - sum_{j=p} c
    (for b = z, C_p is the total contact force on p, frozen partners included). The
    contacts are only scattered into C (O(1) each); the lattice work is one pass over the
    particles, G_p on its lattice window plus a step (G = 1 above the window) whose
    prefix sum is taken once per snapshot. Pairs with |r_z| < eps use the midpoint
    expansion directly, as before. Algebraically identical to the pairwise sum.
    """
    nsnap = c_offsets.shape[0] - 1
    h = kp[_H]
    reach = kp[_C] + 0.5 * h
    eps = kp[_EPS_RZ]
    ntab = tab.shape[2]
    span = ntab if ntab > 0 else int(math.ceil(2.0 * reach / dz)) + 4  # lattice values per particle
    out = np.zeros((nsnap, nz, 6))
    for s in prange(nsnap):
        acc = out[s]
        p0, p1 = p_offsets[s], p_offsets[s + 1]
        npart = p1 - p0
        wp = np.zeros((npart, 6))  # C_p
        step = np.zeros((nz + 1, 6))  # C_p added where G_p becomes 1
        g = np.empty(span)
        kmax = 0
        nd = tab.shape[1]
        tk = np.empty(nd)
        moments = np.zeros((2, nd, nz if ntab > 0 else 0, 6))  # sum_{p in cell, half} C_p T_d(y_p)
        b1 = np.empty(ntab)
        b2 = np.empty(ntab)
        for q in range(c_offsets[s], c_offsets[s + 1]):
            fx, fy, fz = force[q, 0], force[q, 1], force[q, 2]
            rx, ry = branch[q, 0], branch[q, 1]
            za = zp[ci[q]]
            zb = zp[cj[q]]
            rz = za - zb
            if abs(rz) >= eps:
                inv = 1.0 / rz
                a = ci[q] - p0
                b = cj[q] - p0
                c0 = fx * rx * inv
                c1 = fy * ry * inv
                c3 = fx * ry * inv
                wp[a, 0] += c0
                wp[a, 1] += c1
                wp[a, 2] += fz
                wp[a, 3] += c3
                wp[a, 4] += fx
                wp[a, 5] += fy
                wp[b, 0] -= c0
                wp[b, 1] -= c1
                wp[b, 2] -= fz
                wp[b, 3] -= c3
                wp[b, 4] -= fx
                wp[b, 5] -= fy
                continue
            # small |r_z|: psi = phi(u_m) + (r_z^2/24) phi''(u_m), window-averaged
            zm = 0.5 * (za + zb)
            c2 = rz * rz / 24.0
            klo = int(math.floor((zm - reach - z0) / dz)) - 1
            khi = int(math.ceil((zm + reach - z0) / dz)) + 1
            if klo < 0:
                klo = 0
            if khi > nz - 1:
                khi = nz - 1
            for k in range(klo, khi + 1):
                u = z0 + k * dz - zm
                psi = (kernel_cdf(kind, u + 0.5 * h, kp) - kernel_cdf(kind, u - 0.5 * h, kp)) / h
                psi += c2 * (kernel_dpdf(kind, u + 0.5 * h, kp) - kernel_dpdf(kind, u - 0.5 * h, kp)) / h
                if psi != 0.0:
                    acc[k, 0] -= fx * rx * psi
                    acc[k, 1] -= fy * ry * psi
                    acc[k, 2] -= fz * rz * psi
                    acc[k, 3] -= fx * ry * psi
                    acc[k, 4] -= fx * rz * psi
                    acc[k, 5] -= fy * rz * psi
        for p in range(npart):
            w0, w1, w2, w3, w4, w5 = wp[p, 0], wp[p, 1], wp[p, 2], wp[p, 3], wp[p, 4], wp[p, 5]
            if w0 == 0.0 and w1 == 0.0 and w2 == 0.0 and w3 == 0.0 and w4 == 0.0 and w5 == 0.0:
                continue  # no (large-r_z) contacts
            zq = zp[p0 + p]
            if ntab > 0:
                t = (zq - z0) / dz
                kq = _cell(t)
                if kq + j0 >= 0 and kq + j0 + ntab - 1 <= nz:
                    # window inside the grid: accumulate the Chebyshev moments of its cell
                    theta = t - kq
                    half = 1 if theta > 0.5 else 0
                    _cheb_t(4.0 * (theta - 0.25 - 0.5 * half), tk)
                    for d in range(nd):
                        td = tk[d]
                        moments[half, d, kq, 0] += w0 * td
                        moments[half, d, kq, 1] += w1 * td
                        moments[half, d, kq, 2] += w2 * td
                        moments[half, d, kq, 3] += w3 * td
                        moments[half, d, kq, 4] += w4 * td
                        moments[half, d, kq, 5] += w5 * td
                    ks = kq + j0 + ntab - 1
                    if ks > kmax:
                        kmax = ks
                    if ks < nz:
                        step[ks, 0] += w0
                        step[ks, 1] += w1
                        step[ks, 2] += w2
                        step[ks, 3] += w3
                        step[ks, 4] += w4
                        step[ks, 5] += w5
                    continue
                k0 = _eval_table(tab, t, b1, b2, g) + j0
            else:
                k0 = int(math.floor((zq - reach - z0) / dz)) - 1
                for m in range(span):
                    g[m] = _windowed_cdf(kind, kp, z0 + (k0 + m) * dz - zq)
            # g[span - 1] is exactly 1 (table: by construction; direct: u >= reach + dz),
            # so it starts the step instead of the window (with any exact ones below it)
            top = span - 1
            while top > 0 and g[top - 1] == 1.0:
                top -= 1
            mlo = max(0, -k0)
            mhi = min(top, nz - k0)
            for m in range(mlo, mhi):
                gm = g[m]
                row = acc[k0 + m]
                row[0] += w0 * gm
                row[1] += w1 * gm
                row[2] += w2 * gm
                row[3] += w3 * gm
                row[4] += w4 * gm
                row[5] += w5 * gm
            ks = k0 + top  # G_p = 1 from here up
            if ks < 0:
                ks = 0
            if ks > kmax:
                kmax = ks
            if ks < nz:
                srow = step[ks]
                srow[0] += w0
                srow[1] += w1
                srow[2] += w2
                srow[3] += w3
                srow[4] += w4
                srow[5] += w5
        # G_p(k) = sum_d T_d(y_p) tab[half_p, d, k - k_p - j0], the last offset (exactly 1)
        # being the step: a short convolution of the moments with the table
        if ntab > 0:
            _add_moments(acc, moments, tab, j0, ntab - 1)
        # from kmax up every G_p = 1 and sum_p C_p = 0 exactly (each pair adds c and -c):
        # leave those rows at exactly zero instead of the running sum's round-off
        for c in range(6):
            run = 0.0
            for k in range(min(kmax, nz)):
                run += step[k, c]
                acc[k, c] += run
    return out



def particle_sums(z0, dz, nz, kind, kp, offsets, zp, radius, vals, qnodes, qweights, sphere_exact):
    """Sum_i a_i,f * W(z_k - z_i) per snapshot; returns (n_snap, nz, n_fields).

    offsets: (n_snap+1,) row ranges of each snapshot; zp: (n,) centres; radius: (n,)
    radii (used by volume weighting); vals: (n, n_fields) quantities a_i,f;
    qnodes/qweights: quadrature over the sphere in units of the radius (point
    weighting: [0.], [1.]); sphere_exact: use the exact sphere slice CDF (delta kernel).
    W is the window-averaged kernel, so sum_k W dz = 1 exactly.
    """
    vals = np.ascontiguousarray(vals, dtype=np.float64)
    none = np.zeros(0)
    cols = (none, np.zeros(0, np.bool_), *[none] * 10)
    return _sums(z0, dz, nz, kind, kp, offsets, zp, radius, 1.0, vals, vals.shape[1], cols, qnodes, qweights,
                 sphere_exact, None)


def particle_field_sums(z0, dz, nz, kind, kp, offsets, zp, mass, frozen, diameter, vx, vy, vz, virial, qnodes,
                        qweights, sphere_exact, scratch=None):
    """`particle_sums` of `particle_fields(mass, frozen, diameter, vx, vy, vz, virial)`, radius d/2.

    The same sums to the last bit, without the (n, 12 or 18) table: each particle's
    quantities are formed in the kernel's loop. scratch: a dict kept across the calls of
    one coarse-graining (its chunks): the result and the kernel's working arrays live in
    it and are reused (no fresh memory, so no page faults, per chunk); the returned array
    is then valid until the next call with the same scratch.
    """
    f8 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    vir = [f8(v) for v in virial] if virial is not None else [np.zeros(0)] * 6
    nf = N_PARTICLE_FIELDS + (6 if virial is not None else 0)
    diameter = f8(diameter)
    cols = (f8(mass), np.ascontiguousarray(frozen, dtype=np.bool_), diameter, f8(vx), f8(vy), f8(vz), *vir)
    return _sums(z0, dz, nz, kind, kp, offsets, zp, diameter, 0.5, np.zeros((0, 0)), nf, cols, qnodes, qweights,
                 sphere_exact, scratch)


def cell_momentum_sums(z0, dz, nz, kind, kp, offsets, x, y, zp, mass, frozen, diameter, vx, vy, vz, lo, lengths,
                       cells, qnodes, qweights, sphere_exact):
    """sum_c |J_c(z_k)|^2 / M_c(z_k) per snapshot; returns (n_snap, nz), raw (not / A).

    The periodic plane [lo[0], lo[0] + lengths[0]) x [lo[1], ...) is cut into cells[0] x
    cells[1] equal cells (a centre outside it counts in its image's cell); M_c and J_c are
    the kernel sums of m and m v of the flowing grains (frozen left out) whose centres lie
    in cell c, with the weights of `particle_field_sums` (radius d/2, the same quadrature).
    Cells where M_c = 0 add nothing. Memory: (cells, nz, 4) per snapshot being summed.
    """
    f8 = lambda a: np.ascontiguousarray(a, dtype=np.float64)
    tab, j0 = (np.zeros((2, 1, 0)), 0) if sphere_exact else lattice_table(kind, kp, dz, "weight")
    nsnap, nz = len(offsets) - 1, int(nz)
    out = np.empty((nsnap, nz))
    return _cell_sums(float(z0), float(dz), nz, int(kind), kp, np.asarray(offsets, np.int64), f8(x), f8(y), f8(zp),
                      0.5 * f8(diameter), f8(mass), np.ascontiguousarray(frozen, dtype=np.bool_), f8(vx), f8(vy),
                      f8(vz), float(lo[0]), float(lengths[0]), float(lo[1]), float(lengths[1]), int(cells[0]),
                      int(cells[1]), np.asarray(qnodes, np.float64), np.asarray(qweights, np.float64),
                      bool(sphere_exact), tab, j0, out)


def scratch_buffer(scratch: dict | None, name: str, shape: tuple) -> np.ndarray:
    """An uninitialised float64 array of `shape`: scratch[name]'s memory when it is large
    enough (a dict kept across a coarse-graining's chunks; None: a new array)."""
    size = math.prod(shape)
    if scratch is None:
        return np.empty(shape)
    buf = scratch.get(name)
    if buf is None or buf.size < size:
        buf = scratch[name] = np.empty(int(1.25 * size))  # chunks differ by a frame or so
    return buf[:size].reshape(shape)


def _sums(z0, dz, nz, kind, kp, offsets, zp, radius, rscale, vals, nf, cols, qnodes, qweights, sphere_exact, scratch):
    tab, j0 = (np.zeros((2, 1, 0)), 0) if sphere_exact else lattice_table(kind, kp, dz, "weight")
    nsnap, nz = len(offsets) - 1, int(nz)
    out = scratch_buffer(scratch, "out", (nsnap, nz, int(nf)))
    work = scratch_buffer(scratch, "moments", (nsnap, 2, tab.shape[1], nz if tab.shape[2] > 0 else 0, int(nf)))
    return _particle_sums(float(z0), float(dz), nz, int(kind), kp, np.asarray(offsets, np.int64),
                          np.ascontiguousarray(zp, dtype=np.float64), np.ascontiguousarray(radius, dtype=np.float64),
                          float(rscale), vals, int(nf), cols, np.asarray(qnodes, np.float64),
                          np.asarray(qweights, np.float64), bool(sphere_exact), tab, j0, out, work)


def contact_sums(z0, dz, nz, kind, kp, p_offsets, zp, c_offsets, ci, cj, force, branch):
    """-sum_pairs f_a r_b psi(z_k) per snapshot (see `_contact_sums`); returns (n_snap, nz, 6).

    p_offsets/zp: particle rows per snapshot and heights (frozen included); c_offsets:
    contact rows per snapshot; ci, cj: row indices into zp of i and j; force: force on i
    from j; branch: r_i - r_j (r_x, r_y used; r_z = z_i - z_j from the heights).
    The pair-by-pair reference (same result to round-off) is tests/cg_pairwise_reference.py.
    """
    tab, j0 = lattice_table(kind, kp, dz, "cdf")
    return _contact_sums(float(z0), float(dz), int(nz), int(kind), kp, np.asarray(p_offsets, np.int64),
                         np.ascontiguousarray(zp, dtype=np.float64), np.asarray(c_offsets, np.int64),
                         np.asarray(ci, np.int64), np.asarray(cj, np.int64),
                         np.ascontiguousarray(force, dtype=np.float64), np.ascontiguousarray(branch, dtype=np.float64),
                         tab, j0)


N_PARTICLE_FIELDS = 12  # rho phi jx jy jz kxx kyy kzz kxy kxz kyz md (before A), + 6 stress/atom


@njit(cache=True, parallel=True, nogil=True)
def _particle_fields(mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5, out):
    for p in prange(mass.shape[0]):
        _fields_of(p, mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5, out[p])


def particle_fields(mass, frozen, diameter, vx, vy, vz, virial=None, out=None) -> np.ndarray:
    """Per-particle quantities a_i,f summed by `particle_sums`: (n, 12) or (n, 18) with stress/atom.

    m, V = pi d^3/6, m v (3), m v v (xx yy zz xy xz yz), m d, all zero for frozen particles,
    then the six stress/atom columns (`virial`: six (n,) arrays xx yy zz xy xz yz, frozen
    included) as given. out: a C-contiguous float64 (n, 12 or 18) array to fill (a buffer
    reused across chunks), else a new one.
    """
    n = len(mass)
    f8 = lambda a: np.asarray(a, dtype=np.float64)
    vir = [f8(v) for v in virial] if virial is not None else [np.zeros(0)] * 6
    shape = (n, N_PARTICLE_FIELDS + (6 if virial is not None else 0))
    if out is None:
        out = np.empty(shape)
    elif out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        raise ValueError(f"particle_fields: out must be a C-contiguous float64 array of shape {shape}")
    _particle_fields(f8(mass), np.asarray(frozen, dtype=np.bool_), f8(diameter), f8(vx), f8(vy), f8(vz), *vir, out)
    return out
