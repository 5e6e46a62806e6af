"""Plain numpy twins of the numba kernels in granflow.cg (independent code, same definitions).

Vectorised over all particles x all grid points (no index ranges, no symmetry tricks, the
textbook erf forms), so they are slow and simple. Used by tests/test_cg.py (to 1e-12) and
benchmarks/bench_cg.py (speed ratio); not by the workflow.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

SQRT2 = np.sqrt(2.0)


def cdf(name, u, w, c):
    u = np.asarray(u, dtype=float)
    if name == "gaussian":
        val = 0.5 + 0.5 * erf(u / (SQRT2 * w)) / erf(c / (SQRT2 * w))
        return np.clip(np.where(u <= -c, 0.0, np.where(u >= c, 1.0, val)), 0.0, 1.0)
    if name == "lucy":
        q = np.minimum(np.abs(u) / c, 1.0)
        return 0.5 + np.sign(u) * 1.25 * (q - 2 * q**3 + 2 * q**4 - 0.6 * q**5)
    return (u >= 0).astype(float)  # heaviside: delta kernel


def cdf2(name, u, w, c):
    """int_{-inf}^u cdf."""
    u = np.asarray(u, dtype=float)
    if name == "gaussian":
        E = erf(c / (SQRT2 * w))

        def F(x):
            return x * erf(x) + np.exp(-x * x) / np.sqrt(np.pi)

        uc = np.clip(u, -c, c)
        val = 0.5 * (uc + c) + w / (SQRT2 * E) * (F(uc / (SQRT2 * w)) - F(c / (SQRT2 * w)))
        return np.where(u <= -c, 0.0, np.where(u >= c, u, val))
    if name == "lucy":
        q = np.minimum(np.abs(u) / c, 1.0)
        val = 0.125 * c + 0.5 * u + 1.25 * c * (q**2 / 2 - q**4 / 2 + 0.4 * q**5 - q**6 / 10)
        return np.where(u <= -c, 0.0, np.where(u >= c, u, val))
    return np.maximum(u, 0.0)


def dpdf(name, u, w, c):
    u = np.asarray(u, dtype=float)
    if name == "gaussian":
        E = erf(c / (SQRT2 * w))
        phi = np.exp(-u * u / (2 * w * w)) / (np.sqrt(2 * np.pi) * w * E)
        return np.where(np.abs(u) < c, -u / w**2 * phi, 0.0)
    if name == "lucy":
        q = np.abs(u) / c
        # d/du of 5/(4c) (1 - 6q^2 + 8q^3 - 3q^4)
        val = 5 / (4 * c) * (-12 * q + 24 * q**2 - 12 * q**3) * np.sign(u) / c
        return np.where(q < 1, val, 0.0)
    return np.zeros_like(u)


def kernel_wc(name, width, cutoff):
    """(w, c) as the twins take them."""
    if name == "gaussian":
        return width, cutoff * width
    if name == "lucy":
        return width, width
    return width, 0.0


def window_weight(name, u, w, c, h):
    return (cdf(name, u + h / 2, w, c) - cdf(name, u - h / 2, w, c)) / h


def sphere_cdf(s, R):
    x = np.clip(s / R, -1.0, 1.0)
    return 0.5 + 0.75 * x - 0.25 * x**3


def particle_sums(zgrid, name, w, c, h, offsets, zp, radius, vals, qnodes, qweights, sphere_exact=False):
    nsnap = len(offsets) - 1
    out = np.zeros((nsnap, len(zgrid), vals.shape[1]))
    for s in range(nsnap):
        sl = slice(offsets[s], offsets[s + 1])
        zs, rs, vs = zp[sl], radius[sl], vals[sl]
        if sphere_exact:
            U = zgrid[:, None] - zs[None, :]
            W = (sphere_cdf(U + h / 2, rs[None, :]) - sphere_cdf(U - h / 2, rs[None, :])) / h
        else:
            W = 0.0
            for xq, wq in zip(qnodes, qweights):
                U = zgrid[:, None] - (zs + xq * rs)[None, :]
                W = W + wq * window_weight(name, U, w, c, h)
        out[s] = W @ vs
    return out


def contact_sums(zgrid, name, w, c, h, eps, c_offsets, zp, ci, cj, force, branch):
    """Twin of granflow.cg.contact_sums (r_z = z_i - z_j from the heights; r_x, r_y from branch)."""
    nsnap = len(c_offsets) - 1
    ab = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    out = np.zeros((nsnap, len(zgrid), 6))

    def G(u):
        return (cdf2(name, u + h / 2, w, c) - cdf2(name, u - h / 2, w, c)) / h

    for s in range(nsnap):
        sl = slice(c_offsets[s], c_offsets[s + 1])
        f, za, zb = force[sl], zp[ci[sl]], zp[cj[sl]]
        r = branch[sl].copy()
        r[:, 2] = za - zb
        rz = r[:, 2]
        small = np.abs(rz) < eps
        Z = zgrid[:, None]
        dg = G(Z - zb[None, :]) - G(Z - za[None, :])  # r_z psi
        with np.errstate(divide="ignore", invalid="ignore"):
            psi = dg / rz[None, :]
        um = Z - 0.5 * (za + zb)[None, :]
        psi_small = window_weight(name, um, w, c, h) + rz[None, :] ** 2 / 24 * (
            dpdf(name, um + h / 2, w, c) - dpdf(name, um - h / 2, w, c)) / h
        psi = np.where(small[None, :], psi_small, psi)
        for n, (a, b) in enumerate(ab):
            out[s, :, n] = -(psi @ (f[:, a] * r[:, b]))
    return out
