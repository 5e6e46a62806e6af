"""Nonlocal granular fluidity (Kamrin & Koval 2012; Henann & Kamrin 2013), steady and 1-D.

Fluidity g = gamma_dot / mu obeys, along the depth z of a steady profile,

    g = g_loc(mu, p) + xi(mu)^2 d^2 g'',     xi(mu) = A d / sqrt|mu - mu_s|

with g_loc of the linear local law mu = mu_s + b I (granflow.rheology). Multiplied by
k = |mu - mu_s| it is regular at yield (xi diverges there, k vanishes):

    -A^2 d^2 g'' + k g = k g_loc,

solved by second-order finite differences on the case's own grid z (three-point
Laplacian, non-uniform spacing allowed) as one tridiagonal system. Boundary conditions,
one per end: ("value", g_w), the fluidity given, or ("flux", 0), zero flux g' = 0 (a
mirror ghost node). With constant mu < mu_s and g_loc = 0 the solution is the
exponential g_w exp(-z / xi): the analytic test.

Two closures of the same equation (`predict_I`):
- ``bc``: the fluidity at both ends of the profile given (from the DEM: g = gamma_dot/mu
  at the first and last grid point).
- ``velocity``: the velocity difference across the profile, dv = integral of gamma_dot =
  integral of mu g dz (trapezoid), closes the problem. The driven end (the plate for
  plate flows; the rough base for a chute) has an unknown fluidity s and the other end
  zero flux (the rough base far below a shear band; the free surface of a chute). g is
  affine in s (g = g_0 + s h), so the shooting on s is one linear solve: s = (dv - int mu
  g_0) / int mu h, clipped at s >= 0.

NaN in mu or p (gaps of the coarse-grained profile) is filled by linear interpolation
along z before the solve; a profile with fewer than 3 finite points gives NaN.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_banded
from scipy.optimize import minimize_scalar

from granflow import rheology as rh

DRIVEN_AT_BASE = ("chute",)  # flows driven from the base (free surface on top)
SYMMETRIC = ("vertical_chute",)  # two walls at rest, the flow even about mid-channel


def solve_linear(z, k, rhs, c2: float, bc_lo: tuple, bc_hi: tuple) -> np.ndarray:
    """Solve -c2 g'' + k g = rhs on the nodes z (increasing) with one condition per end,
    ("value", v) or ("flux", 0.0). Second-order finite differences."""
    z, k, rhs = (np.asarray(a, float) for a in (z, k, rhs))
    n = z.size
    if n < 3:
        raise ValueError(f"the fluidity equation needs at least 3 grid points, got {n}")
    h = np.diff(z)
    if np.any(h <= 0):
        raise ValueError("grid z must be strictly increasing")
    ab = np.zeros((3, n))  # banded: ab[0, 1:] upper, ab[1] diagonal, ab[2, :-1] lower
    b = rhs.copy()
    for i in range(1, n - 1):
        hl, hr = h[i - 1], h[i]
        cl, cr = 2 * c2 / (hl * (hl + hr)), 2 * c2 / (hr * (hl + hr))
        ab[1, i] = cl + cr + k[i]
        ab[2, i - 1] = -cl  # coefficient of g[i-1] in row i
        ab[0, i + 1] = -cr  # coefficient of g[i+1] in row i
    for end, (kind, val) in ((0, bc_lo), (n - 1, bc_hi)):
        nb = 1 if end == 0 else n - 2
        if kind == "value":
            ab[1, end], b[end] = 1.0, float(val)
            if end == 0:
                ab[0, 1] = 0.0
            else:
                ab[2, n - 2] = 0.0
        elif kind == "flux":
            if float(val) != 0.0:
                raise ValueError("only zero flux is supported")
            hh = h[0] if end == 0 else h[-1]
            c = 2 * c2 / hh ** 2  # mirror ghost node: g'' = 2 (g_nb - g_end) / h^2
            ab[1, end] = c + k[end]
            if end == 0:
                ab[0, nb] = -c
            else:
                ab[2, nb] = -c
        else:
            raise ValueError(f"boundary condition must be 'value' or 'flux', got {kind!r}")
    return solve_banded((1, 1), ab, b)


def solve_fluidity(z, mu, p, *, mu_s: float, b: float, A: float, d: float, rho_p: float,
                   bc_lo: tuple, bc_hi: tuple) -> np.ndarray:
    """Steady NGF fluidity g(z) (module docstring) for given mu(z), p(z) and end conditions."""
    k = np.abs(np.asarray(mu, float) - mu_s)
    gl = rh.g_loc(mu, p, mu_s, b, d, rho_p)
    return solve_linear(z, k, k * gl, (A * d) ** 2, bc_lo, bc_hi)


def _filled(z, v):
    ok = np.isfinite(v)
    if ok.sum() < 3:
        return None
    return np.interp(z, z[ok], v[ok])


def _trapz(y, z):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(z)))


def predict_I(z, mu, p, *, mu_s: float, b: float, A: float, d: float, rho_p: float,
              closure: str, I_ends=None, dv: float | None = None,
              driven_at_base: bool = False) -> np.ndarray:
    """I(z) of the NGF solution on one profile. ``closure`` "bc": I_ends = (I at z[0],
    I at z[-1]) from which the end fluidities follow; "velocity": dv, the velocity
    difference across the profile, and which end is driven (module docstring)."""
    z = np.asarray(z, float)
    mu_f, p_f = _filled(z, np.asarray(mu, float)), _filled(z, np.asarray(p, float))
    if mu_f is None or p_f is None:
        return np.full(z.shape, np.nan)
    mu_f = np.maximum(mu_f, 1e-6)
    p_f = np.maximum(p_f, 1e-12)
    kw = dict(mu_s=mu_s, b=b, A=A, d=d, rho_p=rho_p)
    if closure == "bc":
        if I_ends is None or not np.all(np.isfinite(I_ends)):
            return np.full(z.shape, np.nan)
        g_lo, g_hi = (float(rh.fluidity_of_I(max(I_ends[j], 0.0), mu_f[e], p_f[e], d, rho_p))
                      for j, e in ((0, 0), (1, -1)))
        g = solve_fluidity(z, mu_f, p_f, bc_lo=("value", g_lo), bc_hi=("value", g_hi), **kw)
    elif closure == "velocity":
        if dv is None or not np.isfinite(dv):
            return np.full(z.shape, np.nan)
        flux = ("flux", 0.0)
        if driven_at_base:
            g0 = solve_fluidity(z, mu_f, p_f, bc_lo=("value", 0.0), bc_hi=flux, **kw)
            k = np.abs(mu_f - mu_s)
            h = solve_linear(z, k, np.zeros_like(z), (A * d) ** 2, ("value", 1.0), flux)
        else:
            g0 = solve_fluidity(z, mu_f, p_f, bc_lo=flux, bc_hi=("value", 0.0), **kw)
            k = np.abs(mu_f - mu_s)
            h = solve_linear(z, k, np.zeros_like(z), (A * d) ** 2, flux, ("value", 1.0))
        denom = _trapz(mu_f * h, z)
        s = max((max(dv, 0.0) - _trapz(mu_f * g0, z)) / denom, 0.0) if denom > 0 else 0.0
        g = g0 + s * h
    else:
        raise ValueError(f"NGF closure must be 'bc' or 'velocity', got {closure!r}")
    return rh.I_of_fluidity(np.maximum(g, 0.0), mu_f, p_f, d, rho_p)


def profile_inputs(ds) -> list[dict]:
    """Per case of a dataset.nc: what the NGF solve needs (z, mu, p, d, rho_p, the DEM's
    end values of I, the velocity difference dv = vx[-1] - vx[0], which end is driven).
    On a vertical chute (both ends walls at rest, vx even about mid-channel, so vx[-1] -
    vx[0] is only noise) dv is the plug's speed over the walls' layers instead,
    max vx - (vx[0] + vx[-1]) / 2."""
    out = []
    for c in range(ds.sizes["case"]):
        I = np.asarray(ds["I"].values[c], float)
        vx = np.asarray(ds["vx"].values[c], float) if "vx" in ds else np.full(I.shape, np.nan)
        fin = np.flatnonzero(np.isfinite(vx))
        dv = float(vx[fin[-1]] - vx[fin[0]]) if fin.size >= 2 else np.nan
        if fin.size >= 2 and str(ds["flow"].values[c]) in SYMMETRIC:
            dv = float(np.nanmax(vx) - 0.5 * (vx[fin[0]] + vx[fin[-1]]))
        out.append({
            "z": np.asarray(ds["z_xi"].values[c], float), "mu": np.asarray(ds["mu"].values[c], float),
            "p": np.asarray(ds["p"].values[c], float), "d": float(ds["d_ref"].values[c]),
            "rho_p": float(ds["param_rho_p"].values[c]),
            "I_ends": (I[0], I[-1]),
            "dv": dv,
            "driven_at_base": str(ds["flow"].values[c]) in DRIVEN_AT_BASE,
        })
    return out


def predict_cases(cases: list[dict], *, mu_s: float, b: float, A: float, closure: str) -> np.ndarray:
    """I (case, xi) of the NGF solution for every case of `profile_inputs`."""
    return np.stack([predict_I(c["z"], c["mu"], c["p"], mu_s=mu_s, b=b, A=A, d=c["d"],
                               rho_p=c["rho_p"], closure=closure, I_ends=c["I_ends"], dv=c["dv"],
                               driven_at_base=c["driven_at_base"]) for c in cases])


def log10_clipped(I, floor: float) -> np.ndarray:
    """log10(max(I, floor)), NaN where I is NaN (the dataset's log10_I convention)."""
    I = np.asarray(I, float)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(I), np.log10(np.maximum(I, floor)), np.nan)


def mean_rel_l2(pred, true) -> float:
    """Mean over cases of ||pred - true|| / ||true|| on finite points."""
    ok = np.isfinite(pred) & np.isfinite(true)
    e = np.where(ok, pred - true, 0.0)
    t = np.where(ok, true, 0.0)
    per = np.sqrt((e ** 2).sum(1)) / np.maximum(np.sqrt((t ** 2).sum(1)), 1e-12)
    return float(np.mean(per[ok.any(1)])) if ok.any() else np.inf


def fit_A(cases: list[dict], y_log10: np.ndarray, *, mu_s: float, b: float, closure: str,
          I_floor: float, bounds=(0.02, 5.0)) -> dict:
    """A minimising the mean per-case rel. L2 of log10 I over ``cases`` (training cases):
    a bounded scalar search in log A, after a coarse grid of 25 values."""
    def cost(logA):
        I = predict_cases(cases, mu_s=mu_s, b=b, A=float(np.exp(logA)), closure=closure)
        r = mean_rel_l2(log10_clipped(I, I_floor), y_log10)
        return r if np.isfinite(r) else 1e9

    grid = np.linspace(np.log(bounds[0]), np.log(bounds[1]), 25)
    costs = [cost(g) for g in grid]
    k = int(np.argmin(costs))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    r = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    logA, best = (r.x, r.fun) if r.fun <= costs[k] else (grid[k], costs[k])
    return {"A": float(np.exp(logA)), "train_rel_l2": float(best), "closure": closure}
