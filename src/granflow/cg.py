"""Coarse-graining kernels (numba) for 1-D depth profiles of periodic-in-x,y DEM data.

Everything resolves along z only; x and y are periodic and integrated out, so every sum
below is divided by the area A = Lx*Ly by the caller (`granflow.profiles`). References:
Goldhirsch (2010) Granular Matter 12:239; Weinhart, Thornton, Luding & Bokhove (2012)
Granular Matter 14:289; MercuryDPM `Kernel/CG`; ../shared/reference/cg.md (formulas B).

Three orthogonal pieces
-----------------------
1. **Kernels** (functions of u = z - z_i). Each kernel is three small numba functions:
   its CDF Phi(u), the antiderivative of the CDF Phi2(u) = int_{-inf}^u Phi, and the
   derivative of the density phi'(u). Width convention (MercuryDPM's): `width` w is
     * `gaussian`: the standard deviation; cut at c = `cutoff`*w (default 3) and
       renormalised by erf(c/(sqrt(2) w)); Phi clipped to [0, 1];
     * `lucy`: the cutoff (support radius) c = w, phi(u) = 5/(4c) (1+3q)(1-q)^3,
       q = |u|/c; standard deviation 0.309 w;
     * `heaviside`: plain bins of width w (a point kernel averaged over a bin, below).
   `Kernel.cutoff` is the support radius in widths (3, 1, 0.5).
2. **Grid representation** (the "window"). The value stored at grid point z_k is the CG
   field averaged over the window [z_k - h/2, z_k + h/2]:
       f_k = (1/h) int f dz = sum_i a_i [Phi(z_k + h/2 - z_i) - Phi(z_k - h/2 - z_i)] / h.
   Smooth kernels use h = dz (cell averages; equivalent to the point CG with the kernel
   convolved with a box of width dz, variance w^2 + dz^2/12). `heaviside` is the delta
   kernel (Phi = step) with h = w = n dz, i.e. overlapping plain bins of width w sampled
   every dz. In both cases sum_k f_k dz = int f dz *exactly* (the CDFs telescope), so
   mass and the global stress integral hold to round-off for every kernel, including the
   cut Gaussian, whose point-sampled grid sums would err by ~1e-3 from the jump at the
   cut. The grid spans the whole support of every particle and contact.
3. **Field sums** (per snapshot, parallel over snapshots with `prange`):
   * `particle_sums`: any set of per-particle quantities a_i (mass, momentum, m v v,
     volume, stress/atom, ...) spread from the particle centre with one kernel
     evaluation shared by all quantities. `volume` weighting replaces the centre by the
     sphere's volume profile 3(R^2 - s^2)/(4R^3) (each sphere split by its slices along
     z): exact for `heaviside` (the sphere's cumulative volume is a cubic), Gauss-Legendre
     quadrature (`N_QUAD_VOLUME` nodes, weights (3/4)(1-x^2) g_n that sum to 1, so mass
     stays exact) for the smooth kernels.
   * `contact_sums`: the closed-form line integral along each branch vector,
         sigma^c_ab(z) = -(1/A) sum_pairs f_a r_b psi(z),  r_z psi = Phi(z-z_j) - Phi(z-z_i),
     window-averaged with Phi2; for b = x, y and |r_z| < 1e-3 (kernel scale) the expansion
     psi = phi(u_m) + (r_z^2/24) phi''(u_m), u_m = z - (z_i+z_j)/2 (cg.md B).
     Component order: xx yy zz xy xz yz, where sigma_ab uses f_a r_b (first index = force,
     second = the branch-vector / derivative direction, so the steady balance reads
     d sigma_az/dz + rho g_a = 0). r_z = z_i - z_j is taken from the particle heights
     (z is not periodic), r_x and r_y from the contact's minimum-image branch vector.
   Speed: per snapshot each particle's lattice values (window weights, windowed CDF G)
   come from a Chebyshev table in its fractional grid offset (`lattice_table`, exact to
   ~1e-15) and are shared by all fields and all of its contacts; `prange` runs over
   snapshots (deterministic sums, no per-thread buffers). The contact sums use the
   per-particle form: since every pair term is linear in G(z - z_j) - G(z - z_i),
   -sum_pairs c_ab (G_j - G_i) = sum_p C_p,ab G_p with C_p = sum_{i=p} c - sum_{j=p} c,
   c_ab = f_a r_b / r_z (= f_a for b = z, so C_p,az is p's total contact force, cg.md
   identity 1). Contacts are only scattered into C_p; the lattice work (6 components) is
   one pass over particles, not over contacts (`_contact_sums_pairwise` keeps the pairwise
   loop as the reference).

All sums here are raw (not divided by A). fastmath is off so that the numpy twins in
tests/cg_numpy_twin.py agree to 1e-12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

__all__ = [
    "KERNELS",
    "N_QUAD_VOLUME",
    "STRESS_COMPONENTS",
    "Grid",
    "Kernel",
    "make_kernel",
    "make_grid",
    "volume_quadrature",
    "particle_sums",
    "contact_sums",
    "kernel_cdf",
    "kernel_cdf2",
    "kernel_dpdf",
]

GAUSSIAN, LUCY, HEAVISIDE = 0, 1, 2
KERNELS = {"gaussian": GAUSSIAN, "lucy": LUCY, "heaviside": HEAVISIDE}
STRESS_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")
# (force index a, branch index b) of each stored component, sigma_ab ~ f_a r_b
_COMP_AB = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]], dtype=np.int64)
N_QUAD_VOLUME = 8
SMALL_RZ = 1e-3  # |r_z| below SMALL_RZ * Kernel.scale uses the midpoint expansion

# kernel parameter vector layout (float64 array `kp`)
_W, _C, _H, _NORM, _ERFC_C, _EPS_RZ, _NWIN = range(7)
_SQRT2 = math.sqrt(2.0)
_SQRTPI = math.sqrt(math.pi)


# --------------------------------------------------------------------------- kernels
# Each kernel: cdf(u, kp), cdf2(u, kp) = int_{-inf}^u cdf, dpdf(u, kp) = phi'(u).
# Tails are evaluated from the small side for accuracy; symmetric kernels satisfy
# Phi(u) = 1 - Phi(-u) and Phi2(u) = u + Phi2(-u).


@njit(cache=True)
def _gauss_cdf(u, kp):
    w, c = kp[_W], kp[_C]
    if u <= -c:
        return 0.0
    if u >= c:
        return 1.0
    t = (math.erfc(abs(u) / (_SQRT2 * w)) - kp[_ERFC_C]) / (2.0 * kp[_NORM])  # Phi(-|u|)
    return t if u < 0.0 else 1.0 - t


@njit(cache=True)
def _gauss_cdf2_neg(v, kp):
    """Phi2(v) for v <= 0."""
    w, c = kp[_W], kp[_C]
    if v <= -c:
        return 0.0
    s2w = _SQRT2 * w
    xc = c / s2w
    t = -v / s2w
    hc = xc * kp[_ERFC_C] - math.exp(-xc * xc) / _SQRTPI
    ht = t * math.erfc(t) - math.exp(-t * t) / _SQRTPI
    return (s2w * (hc - ht) - (v + c) * kp[_ERFC_C]) / (2.0 * kp[_NORM])


@njit(cache=True)
def _gauss_cdf2(u, kp):
    if u >= kp[_C]:
        return u
    if u <= 0.0:
        return _gauss_cdf2_neg(u, kp)
    return u + _gauss_cdf2_neg(-u, kp)


@njit(cache=True)
def _gauss_dpdf(u, kp):
    w = kp[_W]
    if abs(u) >= kp[_C]:
        return 0.0
    return -u / (w * w) * math.exp(-0.5 * u * u / (w * w)) / (math.sqrt(2.0 * math.pi) * w * kp[_NORM])


@njit(cache=True)
def _lucy_cdf(u, kp):
    c = kp[_C]
    if u <= -c:
        return 0.0
    if u >= c:
        return 1.0
    s = 1.0 - abs(u) / c
    t = 1.25 * s**4 * (1.0 - 0.6 * s)  # Phi(-|u|)
    return t if u < 0.0 else 1.0 - t


@njit(cache=True)
def _lucy_cdf2_neg(v, kp):
    c = kp[_C]
    if v <= -c:
        return 0.0
    s = 1.0 + v / c
    return c * s**5 * (0.25 - 0.125 * s)


@njit(cache=True)
def _lucy_cdf2(u, kp):
    if u >= kp[_C]:
        return u
    if u <= 0.0:
        return _lucy_cdf2_neg(u, kp)
    return u + _lucy_cdf2_neg(-u, kp)


@njit(cache=True)
def _lucy_dpdf(u, kp):
    c = kp[_C]
    q = abs(u) / c
    if q >= 1.0:
        return 0.0
    return -15.0 * u / c**3 * (1.0 - q) ** 2


@njit(cache=True)
def _delta_cdf(u, kp):
    return 1.0 if u >= 0.0 else 0.0


@njit(cache=True)
def _delta_cdf2(u, kp):
    return u if u > 0.0 else 0.0


@njit(cache=True)
def _delta_dpdf(u, kp):
    return 0.0


@njit(cache=True)
def kernel_cdf(kind, u, kp):
    """Phi(u) of kernel `kind` (GAUSSIAN, LUCY, HEAVISIDE)."""
    if kind == GAUSSIAN:
        return _gauss_cdf(u, kp)
    if kind == LUCY:
        return _lucy_cdf(u, kp)
    return _delta_cdf(u, kp)


@njit(cache=True)
def kernel_cdf2(kind, u, kp):
    """Phi2(u) = int_{-inf}^u Phi."""
    if kind == GAUSSIAN:
        return _gauss_cdf2(u, kp)
    if kind == LUCY:
        return _lucy_cdf2(u, kp)
    return _delta_cdf2(u, kp)


@njit(cache=True)
def kernel_dpdf(kind, u, kp):
    """phi'(u) (zero for the delta kernel)."""
    if kind == GAUSSIAN:
        return _gauss_dpdf(u, kp)
    if kind == LUCY:
        return _lucy_dpdf(u, kp)
    return _delta_dpdf(u, kp)


@njit(cache=True)
def _sphere_cdf(s, radius):
    """Cumulative volume fraction of a sphere of radius R below height s from its centre."""
    if s <= -radius:
        return 0.0
    if s >= radius:
        return 1.0
    x = s / radius
    return 0.5 + 0.75 * x - 0.25 * x * x * x


# ----------------------------------------------------------------------- python side


@dataclass(frozen=True)
class Kernel:
    """A CG kernel with its grid window.

    name: gaussian | lucy | heaviside; width: w in m (see module docstring);
    cutoff: support radius in widths; window: h in m (grid averaging window).
    """

    name: str
    width: float
    cutoff: float
    window: float

    @property
    def kind(self) -> int:
        return KERNELS[self.name]

    @property
    def support(self) -> float:
        """Support radius c (m) of the kernel itself (0 for the delta kernel)."""
        return 0.0 if self.name == "heaviside" else self.cutoff * self.width

    @property
    def reach(self) -> float:
        """Half-extent (m) of the windowed kernel: c + h/2."""
        return self.support + 0.5 * self.window

    @property
    def std(self) -> float:
        """Standard deviation (m) of the windowed kernel (point weighting)."""
        w, h = self.width, self.window
        base = {"gaussian": w, "lucy": math.sqrt(2.0 / 21.0) * w, "heaviside": 0.0}[self.name]
        if self.name == "gaussian":  # cut Gaussian: variance of the truncated normal
            a = self.cutoff
            base = w * math.sqrt(1.0 - 2.0 * a * math.exp(-0.5 * a * a) / (math.sqrt(2 * math.pi) * math.erf(a / math.sqrt(2))))
        return math.sqrt(base * base + h * h / 12.0)

    @property
    def scale(self) -> float:
        """Length scale for the small-r_z switch."""
        return {"gaussian": self.width, "lucy": 0.309 * self.width, "heaviside": self.window}[self.name]

    def params(self, dz: float) -> np.ndarray:
        """Parameter vector `kp` for the numba functions on a grid of spacing dz."""
        n = int(round(self.window / dz))
        if n < 1 or abs(n * dz - self.window) > 1e-9 * self.window:
            raise ValueError(f"grid spacing dz={dz:g} m must divide the kernel window {self.window:g} m")
        kp = np.zeros(7)
        kp[_W] = self.width
        kp[_C] = self.support if self.name != "heaviside" else 0.0
        kp[_H] = self.window
        if self.name == "gaussian":
            xc = self.cutoff / math.sqrt(2.0)
            kp[_NORM] = math.erf(xc)
            kp[_ERFC_C] = math.erfc(xc)
        kp[_EPS_RZ] = SMALL_RZ * self.scale
        kp[_NWIN] = n
        return kp


def make_kernel(name: str, width: float, cutoff: float | None = None, dz: float | None = None) -> tuple[Kernel, float]:
    """Build a kernel of width `width` (m) and choose the grid spacing.

    Returns (kernel, dz). Default dz: w/2 (gaussian, heaviside: bins of width w sampled
    every w/2), w/4 (lucy, whose width is its cutoff). dz must be <= w/2; for
    heaviside w/dz must be an integer. `cutoff` (in widths) only applies to gaussian.
    """
    if name not in KERNELS:
        raise ValueError(f"unknown kernel {name!r}: choose one of {', '.join(KERNELS)}")
    if not (width > 0 and math.isfinite(width)):
        raise ValueError(f"kernel width must be a positive length, got {width!r}")
    if cutoff is not None and name != "gaussian":
        raise ValueError(f"cutoff applies to the gaussian kernel only (lucy: width = cutoff), got kernel {name!r}")
    cut = {"gaussian": 3.0 if cutoff is None else float(cutoff), "lucy": 1.0, "heaviside": 0.5}[name]
    if dz is None:
        dz = width / 4.0 if name == "lucy" else width / 2.0
    if dz > 0.5 * width * (1 + 1e-12):
        raise ValueError(f"grid spacing dz={dz:g} m exceeds w/2={0.5 * width:g} m")
    window = width if name == "heaviside" else dz
    k = Kernel(name=name, width=float(width), cutoff=cut, window=float(window))
    k.params(dz)  # validates dz against the window
    return k, float(dz)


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


# --------------------------------------------------------------------- field sums


@njit(cache=True)
def _fill_cdf_lattice(lat, kind, kp, base, dz, m0, m1, shift):
    """lat[m - m0] = Phi(base + m*dz - shift) for m in [m0, m1]."""
    for m in range(m0, m1 + 1):
        lat[m - m0] = kernel_cdf(kind, base + m * dz - shift, kp)


@njit(cache=True, parallel=True)
def _particle_sums(z0, dz, nz, kind, kp, offsets, zp, radius, vals, qnodes, qweights, sphere_exact, tab, j0):
    """Sum_i a_i,f * W(z_k - z_i) per snapshot; returns (n_snap, nz, n_fields).

    offsets: (n_snap+1,) row ranges of each snapshot; zp: (n,) centres; radius: (n,)
    radii (used by volume weighting); vals: (n, n_fields) quantities a_i,f;
    qnodes/qweights: quadrature over the sphere in units of the radius (point
    weighting: [0.], [1.]); sphere_exact: use the exact sphere slice CDF (delta kernel).
    W is the window-averaged kernel, so sum_k W dz = 1 exactly.
    """
    nsnap = offsets.shape[0] - 1
    nf = vals.shape[1]
    n = int(kp[_NWIN])
    h = kp[_H]
    reach = kp[_C] + 0.5 * h
    out = np.zeros((nsnap, nz, nf))
    base = z0 - 0.5 * h  # lattice point m sits at z0 - h/2 + m dz; window k = [m=k, m=k+n]
    ntab = tab.shape[2]
    for s in prange(nsnap):
        lat = np.empty(nz + n + 2)
        b1 = np.empty(ntab)
        b2 = np.empty(ntab)
        wt = np.empty(ntab)
        vp = np.empty(nf)
        acc = out[s]
        nd = tab.shape[1]
        tk = np.empty(nd)
        moments = np.zeros((2, nd, nz if ntab > 0 else 0, nf))
        for p in range(offsets[s], offsets[s + 1]):
            R = radius[p]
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
                            vp[f] = wq * vals[p, f]
                        for d in range(nd):
                            td = tk[d]
                            for f in range(nf):
                                moments[half, d, kc, f] += td * vp[f]
                        continue
                    kq = _eval_table(tab, t, b1, b2, wt) + j0
                    jlo = max(0, -kq)
                    jhi = min(ntab, nz - kq)
                    wq = qweights[q]
                    for f in range(nf):
                        vp[f] = vals[p, f]
                    for jj in range(jlo, jhi):
                        wgt = wq * wt[jj]
                        row = acc[kq + jj]
                        for f in range(nf):
                            row[f] += wgt * vp[f]
                    continue
                if sphere_exact:
                    zq = zp[p]
                    wq = 1.0
                    ext = reach + R
                else:
                    zq = zp[p] + qnodes[q] * R
                    wq = qweights[q]
                    ext = reach
                klo = int(math.floor((zq - ext - z0) / dz)) - 1
                khi = int(math.ceil((zq + ext - z0) / dz)) + 1
                if klo < 0:
                    klo = 0
                if khi > nz - 1:
                    khi = nz - 1
                if khi < klo:
                    continue
                if sphere_exact:
                    for m in range(klo, khi + n + 1):
                        lat[m - klo] = _sphere_cdf(base + m * dz - zq, R)
                else:
                    _fill_cdf_lattice(lat, kind, kp, base, dz, klo, khi + n, zq)
                for k in range(klo, khi + 1):
                    wgt = wq * (lat[k + n - klo] - lat[k - klo]) / h
                    if wgt != 0.0:
                        for f in range(nf):
                            acc[k, f] += wgt * vals[p, f]
        if ntab > 0:
            _add_moments(acc, moments, tab, j0, ntab)
    return out


@njit(cache=True)
def _windowed_cdf(kind, kp, u):
    """G(u) = window average of Phi = (Phi2(u + h/2) - Phi2(u - h/2))/h, G(u) = 1 - G(-u)."""
    h = kp[_H]
    a = -abs(u)
    g = (kernel_cdf2(kind, a + 0.5 * h, kp) - kernel_cdf2(kind, a - 0.5 * h, kp)) / h
    return g if u <= 0.0 else 1.0 - g


@njit(cache=True, parallel=True)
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


# ----------------------------------------------------------- lattice tables (speed)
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
    product runs as flat axpys over the contiguous (cells x fields) blocks.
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
                for i in range(n):
                    accf[a0 + i] += cf * mf[m0 + i]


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


def particle_sums(z0, dz, nz, kind, kp, offsets, zp, radius, vals, qnodes, qweights, sphere_exact):
    """Sum_i a_i,f * W(z_k - z_i) per snapshot; returns (n_snap, nz, n_fields).

    offsets: (n_snap+1,) row ranges of each snapshot; zp: (n,) centres; radius: (n,)
    radii (used by volume weighting); vals: (n, n_fields) quantities a_i,f;
    qnodes/qweights: quadrature over the sphere in units of the radius (point
    weighting: [0.], [1.]); sphere_exact: use the exact sphere slice CDF (delta kernel).
    W is the window-averaged kernel, so sum_k W dz = 1 exactly.
    """
    tab, j0 = (np.zeros((2, 1, 0)), 0) if sphere_exact else lattice_table(kind, kp, dz, "weight")
    return _particle_sums(float(z0), float(dz), int(nz), int(kind), kp, np.asarray(offsets, np.int64),
                          np.ascontiguousarray(zp, dtype=np.float64), np.ascontiguousarray(radius, dtype=np.float64),
                          np.ascontiguousarray(vals, dtype=np.float64), np.asarray(qnodes, np.float64),
                          np.asarray(qweights, np.float64), bool(sphere_exact), tab, j0)


def contact_sums(z0, dz, nz, kind, kp, p_offsets, zp, c_offsets, ci, cj, force, branch, *, pairwise=False):
    """-sum_pairs f_a r_b psi(z_k) per snapshot (see `_contact_sums`); returns (n_snap, nz, 6).

    p_offsets/zp: particle rows per snapshot and heights (frozen included); c_offsets:
    contact rows per snapshot; ci, cj: row indices into zp of i and j; force: force on i
    from j; branch: r_i - r_j (r_x, r_y used; r_z = z_i - z_j from the heights).
    pairwise: use the reference loop over contacts (`_contact_sums_pairwise`, slower,
    same result to round-off) instead of the per-particle form.
    """
    tab, j0 = lattice_table(kind, kp, dz, "cdf")
    fn = _contact_sums_pairwise if pairwise else _contact_sums
    return fn(float(z0), float(dz), int(nz), int(kind), kp, np.asarray(p_offsets, np.int64),
                         np.ascontiguousarray(zp, dtype=np.float64), np.asarray(c_offsets, np.int64),
                         np.asarray(ci, np.int64), np.asarray(cj, np.int64),
                         np.ascontiguousarray(force, dtype=np.float64), np.ascontiguousarray(branch, dtype=np.float64),
                         tab, j0)


N_PARTICLE_FIELDS = 12  # rho phi jx jy jz kxx kyy kzz kxy kxz kyz md (before A), + 6 stress/atom


@njit(cache=True, parallel=True)
def _particle_fields(mass, frozen, diameter, vx, vy, vz, s0, s1, s2, s3, s4, s5, out):
    n = mass.shape[0]
    vir = out.shape[1] > 12
    for p in prange(n):
        fl = 0.0 if frozen[p] else 1.0
        m = mass[p] * fl
        d = diameter[p]
        a, b, c = vx[p], vy[p], vz[p]
        row = out[p]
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
        if vir:
            row[12] = s0[p]
            row[13] = s1[p]
            row[14] = s2[p]
            row[15] = s3[p]
            row[16] = s4[p]
            row[17] = s5[p]


def particle_fields(mass, frozen, diameter, vx, vy, vz, virial=None) -> np.ndarray:
    """Per-particle quantities a_i,f summed by `particle_sums`: (n, 12) or (n, 18) with stress/atom.

    m, V = pi d^3/6, m v (3), m v v (xx yy zz xy xz yz), m d, all zero for frozen particles,
    then the six stress/atom columns (`virial`: six (n,) arrays xx yy zz xy xz yz, frozen
    included) as given.
    """
    n = len(mass)
    f8 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    vir = [f8(v) for v in virial] if virial is not None else [np.zeros(0)] * 6
    out = np.empty((n, N_PARTICLE_FIELDS + (6 if virial is not None else 0)))
    _particle_fields(f8(mass), np.asarray(frozen, dtype=np.bool_), f8(diameter), f8(vx), f8(vy), f8(vz), *vir, out)
    return out
