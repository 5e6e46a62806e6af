"""The pairwise (loop over contacts) form of granflow.cg's contact sums: the reference that
tests/test_cg.py and benchmarks/bench_cg.py compare the per-particle form against.
Not used by the package."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from granflow.cg.kernels import _C, _EPS_RZ, _H, _windowed_cdf, kernel_cdf, kernel_dpdf
from granflow.cg.lattice import _eval_table, lattice_table


@njit(cache=True, parallel=True)
def _contact_sums_pairwise(z0, dz, nz, kind, kp, p_offsets, zp, c_offsets, ci, cj, force, branch, tab, j0):
    """Reference (pairwise) form of `_contact_sums`: the loop over contacts, kept for the
    benchmark and the equivalence test; returns (n_snap, nz, 6).

    p_offsets/zp: particle rows per snapshot and their heights (frozen included);
    c_offsets: contact rows per snapshot; ci, cj: row indices (into zp) of i and j;
    force: (n, 3) force on i from j; branch: (n, 3) r_i - r_j, of which r_x, r_y are used
    (minimum image); r_z = z_i - z_j from the heights (z is not periodic).
    r_z psi = G(z - z_j) - G(z - z_i), G the window-averaged CDF (closed form). G of each
    particle is evaluated once per snapshot on its lattice range and shared by all its
    contacts; the small-|r_z| expansion is evaluated directly.
    Components xx yy zz xy xz yz with sigma_ab ~ f_a r_b.
    """
    nsnap = c_offsets.shape[0] - 1
    h = kp[_H]
    reach = kp[_C] + 0.5 * h
    eps = kp[_EPS_RZ]
    ntab = tab.shape[2]
    span = ntab if ntab > 0 else int(math.ceil(2.0 * reach / dz)) + 4  # lattice values kept per particle
    out = np.zeros((nsnap, nz, 6))
    for s in prange(nsnap):
        acc = out[s]
        p0, p1 = p_offsets[s], p_offsets[s + 1]
        npart = p1 - p0
        gval = np.empty((npart, span))
        gk0 = np.empty(npart, dtype=np.int64)
        b1 = np.empty(ntab)
        b2 = np.empty(ntab)
        for p in range(npart):
            zq = zp[p0 + p]
            if ntab > 0:
                gk0[p] = _eval_table(tab, (zq - z0) / dz, b1, b2, gval[p]) + j0
                continue
            k0 = int(math.floor((zq - reach - z0) / dz)) - 1
            gk0[p] = k0
            for m in range(span):
                gval[p, m] = _windowed_cdf(kind, kp, z0 + (k0 + m) * dz - zq)
        # pad each particle's row with D zeros before and D ones after, D = the largest
        # lattice offset between the two ends of a contact, so lookups need no branches
        D = 0
        for q in range(c_offsets[s], c_offsets[s + 1]):
            dk = abs(gk0[ci[q] - p0] - gk0[cj[q] - p0])
            if dk > D:
                D = dk
        width = span + 2 * D
        gpad = np.empty((npart, width))
        for p in range(npart):
            for m in range(D):
                gpad[p, m] = 0.0
                gpad[p, D + span + m] = 1.0
            for m in range(span):
                gpad[p, D + m] = gval[p, m]
        for q in range(c_offsets[s], c_offsets[s + 1]):
            a = ci[q] - p0
            b = cj[q] - p0
            fx, fy, fz = force[q, 0], force[q, 1], force[q, 2]
            rx, ry = branch[q, 0], branch[q, 1]
            za = zp[ci[q]]
            zb = zp[cj[q]]
            rz = za - zb
            ka, kb = gk0[a], gk0[b]
            klo = min(ka, kb)
            khi = max(ka, kb) + span - 1
            if klo < 0:
                klo = 0
            if khi > nz - 1:
                khi = nz - 1
            if abs(rz) >= eps:
                inv = 1.0 / rz
                fxrx, fyry, fxry = fx * rx, fy * ry, fx * ry
                ga_row = gpad[a]
                gb_row = gpad[b]
                oa = D - ka
                ob = D - kb
                for k in range(klo, khi + 1):
                    dg = gb_row[k + ob] - ga_row[k + oa]
                    psi = dg * inv
                    acc[k, 0] -= fxrx * psi
                    acc[k, 1] -= fyry * psi
                    acc[k, 2] -= fz * dg
                    acc[k, 3] -= fxry * psi
                    acc[k, 4] -= fx * dg
                    acc[k, 5] -= fy * dg
            else:
                zm = 0.5 * (za + zb)
                c2 = rz * rz / 24.0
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
    return out



def contact_sums_pairwise(z0, dz, nz, kind, kp, p_offsets, zp, c_offsets, ci, cj, force, branch):
    """granflow.cg.contact_sums computed pair by pair (same arguments, same result to round-off)."""
    tab, j0 = lattice_table(kind, kp, dz, "cdf")
    return _contact_sums_pairwise(float(z0), float(dz), int(nz), int(kind), kp, np.asarray(p_offsets, np.int64),
                                  np.ascontiguousarray(zp, dtype=np.float64), np.asarray(c_offsets, np.int64),
                                  np.asarray(ci, np.int64), np.asarray(cj, np.int64),
                                  np.ascontiguousarray(force, dtype=np.float64),
                                  np.ascontiguousarray(branch, dtype=np.float64), tab, j0)
