"""Lattice tables: Chebyshev interpolants of a kernel's lattice values in a particle's grid offset.

Used by granflow.cg.sums so that each particle's window weights and windowed CDF G cost
a few vectorised FMAs per grid point instead of one erfc.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granflow.cg.kernels import _C, _H, _windowed_cdf, kernel_cdf

__all__ = ["TABLE_DEGREE", "lattice_table"]

# A particle at t = (z_p - z0)/dz = k_p + theta sees the grid at u = (j - theta) dz. Every
# lattice function used above (window weight, windowed CDF G) is, for each offset j, a
# function of theta alone whose breakpoints (kernel cut, u = 0, window edges) fall at
# theta in {0, 1/2} whenever 2c/dz and h/dz are integers. On each half-cell it is then a
# polynomial (lucy, heaviside) or analytic (gaussian), so a Chebyshev interpolant of
# degree TABLE_DEGREE reproduces it to ~1e-15 and costs a few vectorised FMAs per grid
# point instead of one erfc. The tables are built from the kernel functions above; the
# numpy twins check the result to 1e-12. Other dz fall back to direct evaluation.
TABLE_DEGREE = 10  # max error 7e-16 (gaussian, dz = w/2); lucy/heaviside pieces are exact


@njit(cache=True)
def _cell(t):
    """Cell k of a source at lattice position t, with theta = t - k in (0, 1] (k = ceil(t) - 1).

    Half-open on the left, like the exact path's Phi(u) = 1 for u >= 0: a source exactly on
    a breakpoint (theta = 0 or 1/2; a heaviside window edge) takes the limit from below, so
    it lands in the (lo, hi] windows of the exact kernels and of the numpy twins.
    """
    return int(math.ceil(t)) - 1


@njit(cache=True)
def _cheb_t(y, tk):
    """tk[d] = T_d(y), Chebyshev polynomials of the first kind (|y| <= 1)."""
    tk[0] = 1.0
    if tk.shape[0] > 1:
        tk[1] = y
    for d in range(2, tk.shape[0]):
        tk[d] = 2.0 * y * tk[d - 1] - tk[d - 2]


@njit(cache=True)
def _add_moments(acc, moments, tab, j0, nj):
    """acc[k + j0 + jj, f] += sum_{half, d} tab[half, d, jj] moments[half, d, k, f], jj < nj.

    moments[half, d, k, f] = sum over the sources in cell k and half-cell `half` of their
    weight a_f times T_d(y): the table interpolant evaluated for all sources of a cell at
    once. Only cells k whose whole lattice window lies in the grid may hold moments; the
    product runs as flat axpys over the contiguous (cells x fields) blocks, on 1-d views
    (LLVM vectorises those; indexing the flat arrays at an offset it did not: 9x slower).
    """
    nz, nf = acc.shape
    klo = -j0
    khi = nz - nj - j0  # last cell k with k + j0 + nj - 1 <= nz - 1
    if khi < klo:
        return
    n = (khi - klo + 1) * nf
    accf = acc.reshape(nz * nf)
    for half in range(2):
        for d in range(tab.shape[1]):
            mf = moments[half, d].reshape(nz * nf)
            for jj in range(nj):
                cf = tab[half, d, jj]
                if cf == 0.0:
                    continue
                a0 = (klo + j0 + jj) * nf
                m0 = klo * nf
                a = accf[a0:a0 + n]
                m = mf[m0:m0 + n]
                for i in range(n):
                    a[i] += cf * m[i]


@njit(cache=True)
def _eval_table(tab, t, b1, b2, out):
    """out[jj] = lattice function at offset j0 + jj for a particle at t; returns k_p = _cell(t)."""
    kq = _cell(t)
    theta = t - kq
    half = 1 if theta > 0.5 else 0
    y = 4.0 * (theta - 0.25 - 0.5 * half)
    y2 = 2.0 * y
    nd = tab.shape[1]
    nj = tab.shape[2]
    for jj in range(nj):
        b1[jj] = 0.0
        b2[jj] = 0.0
    for k in range(nd - 1, 0, -1):
        for jj in range(nj):
            tmp = y2 * b1[jj] - b2[jj] + tab[half, k, jj]
            b2[jj] = b1[jj]
            b1[jj] = tmp
    for jj in range(nj):
        out[jj] = y * b1[jj] - b2[jj] + tab[half, 0, jj]
    return kq


@njit(cache=True)
def _lattice_values(kind, kp, dz, js, theta, what):
    out = np.empty((theta.shape[0], js.shape[0]))
    h = kp[_H]
    for a in range(theta.shape[0]):
        for b in range(js.shape[0]):
            u = (js[b] - theta[a]) * dz
            if what == 0:
                out[a, b] = (kernel_cdf(kind, u + 0.5 * h, kp) - kernel_cdf(kind, u - 0.5 * h, kp)) / h
            else:
                out[a, b] = _windowed_cdf(kind, kp, u)
    return out


_TABLES: dict = {}


def lattice_table(kind: int, kp: np.ndarray, dz: float, what: str) -> tuple[np.ndarray, int]:
    """Chebyshev table (2, TABLE_DEGREE+1, n_j) of `weight` or `cdf` (G) and its first offset j0.

    Returns an empty table (shape (2, 1, 0)) when the breakpoints are not on the half-cells.
    """
    key = (kind, tuple(kp), dz, what)
    if key in _TABLES:
        return _TABLES[key]
    c, h = kp[_C], kp[_H]
    aligned = abs(2 * c / dz - round(2 * c / dz)) < 1e-9 and abs(h / dz - round(h / dz)) < 1e-9
    if not aligned:
        res = (np.zeros((2, 1, 0)), 0)
    else:
        J = int(math.ceil((c + 0.5 * h) / dz - 1e-9))
        js = np.arange(-J, J + 2, dtype=np.float64)
        deg = TABLE_DEGREE
        x = np.cos(np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))
        tab = np.zeros((2, deg + 1, len(js)))
        for half in (0, 1):
            theta = 0.25 + 0.5 * half + x / 4.0
            vals = _lattice_values(kind, kp, dz, js, theta, 0 if what == "weight" else 1)
            tab[half] = np.polynomial.chebyshev.chebfit(x, vals, deg)
        if what == "cdf":  # the last offsets are exactly 1 (above the support)
            tab[:, :, -1] = 0.0
            tab[:, 0, -1] = 1.0
        res = (np.ascontiguousarray(tab), -J)
    _TABLES[key] = res
    return res

