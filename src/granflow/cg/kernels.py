"""Coarse-graining kernels: the registry, their numba functions, the `Kernel` with its grid window.

Each kernel is three small numba functions of u = z - z_i: its CDF Phi(u), the
antiderivative of the CDF Phi2(u) = int_{-inf}^u Phi, and the derivative of the density
phi'(u) (width conventions in granflow.cg). Everything else about a kernel (its cutoff in
widths, default grid spacing, window rule, standard deviation, length scale of the
small-r_z switch) is one `KernelSpec` entry of `REGISTRY`; the numba side dispatches on
the entry's `kind` in `_kernel_eval`, the one branch a new kernel adds there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

__all__ = ["REGISTRY", "KERNELS", "KernelSpec", "Kernel", "make_kernel", "kernel_cdf", "kernel_cdf2", "kernel_dpdf",
           "SMALL_RZ"]

GAUSSIAN, LUCY, HEAVISIDE = 0, 1, 2
SMALL_RZ = 1e-3  # |r_z| below SMALL_RZ * Kernel.scale uses the midpoint expansion

# kernel parameter vector layout (float64 array `kp`)
_W, _C, _H, _NORM, _ERFC_C, _EPS_RZ, _NWIN = range(7)
_SQRT2 = math.sqrt(2.0)
_SQRTPI = math.sqrt(math.pi)
_CDF, _CDF2, _DPDF = 0, 1, 2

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
def _kernel_eval(kind, what, u, kp):
    """Phi (what=_CDF), Phi2 (_CDF2) or phi' (_DPDF) of kernel `kind`: one branch per registry entry."""
    if kind == GAUSSIAN:
        return _gauss_cdf(u, kp) if what == _CDF else _gauss_cdf2(u, kp) if what == _CDF2 else _gauss_dpdf(u, kp)
    if kind == LUCY:
        return _lucy_cdf(u, kp) if what == _CDF else _lucy_cdf2(u, kp) if what == _CDF2 else _lucy_dpdf(u, kp)
    return _delta_cdf(u, kp) if what == _CDF else _delta_cdf2(u, kp) if what == _CDF2 else _delta_dpdf(u, kp)


@njit(cache=True)
def kernel_cdf(kind, u, kp):
    """Phi(u) of kernel `kind` (REGISTRY[name].kind)."""
    return _kernel_eval(kind, _CDF, u, kp)


@njit(cache=True)
def kernel_cdf2(kind, u, kp):
    """Phi2(u) = int_{-inf}^u Phi."""
    return _kernel_eval(kind, _CDF2, u, kp)


@njit(cache=True)
def kernel_dpdf(kind, u, kp):
    """phi'(u) (zero for the delta kernel)."""
    return _kernel_eval(kind, _DPDF, u, kp)


@njit(cache=True)
def _sphere_cdf(s, radius):
    """Cumulative volume fraction of a sphere of radius R below height s from its centre."""
    if s <= -radius:
        return 0.0
    if s >= radius:
        return 1.0
    x = s / radius
    return 0.5 + 0.75 * x - 0.25 * x * x * x



@njit(cache=True)
def _windowed_cdf(kind, kp, u):
    """G(u) = window average of Phi = (Phi2(u + h/2) - Phi2(u - h/2))/h, G(u) = 1 - G(-u)."""
    h = kp[_H]
    a = -abs(u)
    g = (kernel_cdf2(kind, a + 0.5 * h, kp) - kernel_cdf2(kind, a - 0.5 * h, kp)) / h
    return g if u <= 0.0 else 1.0 - g



# ------------------------------------------------------------------------ registry


def _gauss_std(w: float, cutoff: float) -> float:
    """Standard deviation of the normal of std w cut at +-cutoff*w (truncated normal)."""
    a = cutoff
    return w * math.sqrt(1.0 - 2.0 * a * math.exp(-0.5 * a * a) / (math.sqrt(2 * math.pi) * math.erf(a / math.sqrt(2))))


def _gauss_params(kp: np.ndarray, cutoff: float) -> None:
    xc = cutoff / math.sqrt(2.0)
    kp[_NORM] = math.erf(xc)
    kp[_ERFC_C] = math.erfc(xc)


@dataclass(frozen=True)
class KernelSpec:
    """One kernel. kind: its number in the numba dispatch; cutoff: support radius in widths
    (None: set by the caller, `default_cutoff`); dz_per_width: default grid spacing;
    window_is_width: the grid window is the width (plain bins) instead of dz; std(w, cutoff):
    the kernel's own standard deviation; scale_per_width: the small-r_z length scale in
    widths (None: the window); support: whether the kernel has a support of its own (the
    delta kernel has none); extra_params(kp, cutoff): fills kernel-specific entries of kp."""

    kind: int
    default_cutoff: float
    cutoff_settable: bool
    dz_per_width: float
    window_is_width: bool
    std: Callable[[float, float], float]
    scale_per_width: float | None
    support: bool = True
    extra_params: Callable[[np.ndarray, float], None] | None = None


REGISTRY: dict[str, KernelSpec] = {
    # width = standard deviation, cut at cutoff*w (default 3) and renormalised
    "gaussian": KernelSpec(GAUSSIAN, 3.0, True, 0.5, False, _gauss_std, 1.0, extra_params=_gauss_params),
    # width = cutoff c; phi = 5/(4c) (1+3q)(1-q)^3; std sqrt(2/21) w = 0.309 w
    "lucy": KernelSpec(LUCY, 1.0, False, 0.25, False, lambda w, c: math.sqrt(2.0 / 21.0) * w, 0.309),
    # plain bins of width w (the delta kernel averaged over a window of width w)
    "heaviside": KernelSpec(HEAVISIDE, 0.5, False, 0.5, True, lambda w, c: 0.0, None, support=False),
}
KERNELS = {name: spec.kind for name, spec in REGISTRY.items()}


@dataclass(frozen=True)
class Kernel:
    """A CG kernel with its grid window.

    name: a REGISTRY key; width: w in m (see granflow.cg); cutoff: support radius in
    widths; window: h in m (grid averaging window).
    """

    name: str
    width: float
    cutoff: float
    window: float

    @property
    def spec(self) -> KernelSpec:
        return REGISTRY[self.name]

    @property
    def kind(self) -> int:
        return self.spec.kind

    @property
    def support(self) -> float:
        """Support radius c (m) of the kernel itself (0 for the delta kernel)."""
        return self.cutoff * self.width if self.spec.support else 0.0

    @property
    def reach(self) -> float:
        """Half-extent (m) of the windowed kernel: c + h/2."""
        return self.support + 0.5 * self.window

    @property
    def std(self) -> float:
        """Standard deviation (m) of the windowed kernel (point weighting)."""
        base = self.spec.std(self.width, self.cutoff)
        return math.sqrt(base * base + self.window * self.window / 12.0)

    @property
    def scale(self) -> float:
        """Length scale for the small-r_z switch."""
        s = self.spec.scale_per_width
        return self.window if s is None else s * self.width

    def params(self, dz: float) -> np.ndarray:
        """Parameter vector `kp` for the numba functions on a grid of spacing dz."""
        n = int(round(self.window / dz))
        if n < 1 or abs(n * dz - self.window) > 1e-9 * self.window:
            raise ValueError(f"grid spacing dz={dz:g} m must divide the kernel window {self.window:g} m")
        kp = np.zeros(7)
        kp[_W] = self.width
        kp[_C] = self.support
        kp[_H] = self.window
        if self.spec.extra_params is not None:
            self.spec.extra_params(kp, self.cutoff)
        kp[_EPS_RZ] = SMALL_RZ * self.scale
        kp[_NWIN] = n
        return kp


def make_kernel(name: str, width: float, cutoff: float | None = None, dz: float | None = None,
                refine: int = 1) -> tuple[Kernel, float]:
    """Build a kernel of width `width` (m) and choose the grid spacing.

    Returns (kernel, dz). Default dz: the entry's dz_per_width times w (gaussian, heaviside:
    w/2, bins of width w sampled every w/2; lucy: w/4, its width being its cutoff), divided
    by `refine` (a grid `refine` times finer at the same width: the resolution study). dz
    must be <= w/2; for heaviside w/dz must be an integer. `cutoff` (in widths) only
    applies to kernels whose cutoff is settable (gaussian).
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown kernel {name!r}: choose one of {', '.join(REGISTRY)}")
    spec = REGISTRY[name]
    if not (width > 0 and math.isfinite(width)):
        raise ValueError(f"kernel width must be a positive length, got {width!r}")
    if cutoff is not None and not spec.cutoff_settable:
        raise ValueError(f"cutoff applies to the gaussian kernel only (lucy: width = cutoff), got kernel {name!r}")
    cut = spec.default_cutoff if cutoff is None else float(cutoff)
    if not (isinstance(refine, int) and refine >= 1):
        raise ValueError(f"grid refine must be a positive integer, got {refine!r}")
    if dz is None:
        dz = width * spec.dz_per_width / refine
    elif refine != 1:
        raise ValueError("give the grid spacing dz or a refine factor of the default, not both")
    if dz > 0.5 * width * (1 + 1e-12):
        raise ValueError(f"grid spacing dz={dz:g} m exceeds w/2={0.5 * width:g} m")
    window = width if spec.window_is_width else dz
    k = Kernel(name=name, width=float(width), cutoff=cut, window=float(window))
    k.params(dz)  # validates dz against the window
    return k, float(dz)
