"""The steady 1-D continuum solve: momentum balance + closure + phi(I), base to top.

Nodes: n uniform nodes (odd, so the mid-channel is one) from the base z = 0 (the material's
lower edge) to the plate, free surface or second wall z = H, spacing about ``dz_d`` mean
diameters. H is not given: the bed holds the case's solid height h_s, so
H = h_s / mean(phi) over the bed (trapezoid), updated with phi.

Momentum balance per flow (x the flow, z across it; sigma tension positive; s_zz = -sigma_zz
from the balance, and the mean pressure p = c s_zz with c = closure.normal_ratio):
- couette: s_zz = P, sigma_xz = tau uniform;
- gravity_shear, bidisperse_shear: s_zz(z) = P + rho_p g int_z^H phi dz', sigma_xz = tau
  uniform; tau (both plate flows) is fixed by the plate speed
      V = v_slip(base) + int_0^H gamma_dot dz + v_slip(plate)
  (the wall law's slip at both walls, granflow.solver.closures.WallLaw), found by a bracketed root
  find (Brent) on tau: V(tau) increases with tau;
- chute: s_zz(z) = rho_p g cos(theta) int_z^H phi dz', sigma_xz = tan(theta) s_zz, so
  tau / s_zz = tan(theta) everywhere; vx(0) = v_slip(base);
- vertical_chute: s_zz = P, sigma_xz(z) = rho_p g int_z^{H/2} phi dz' (gravity along +x),
  zero at mid-channel; vx(0) = v_slip(base), and by symmetry the same at z = H.
Then mu = |sigma_xz| / p, g = closure.fluidity(...), gamma_dot = sign(sigma_xz) mu g,
I = |gamma_dot| d / sqrt(p / rho_p), vx(z) = vx(0) + int_0^z gamma_dot (trapezoid).

phi: phi = phi_law(I), iterated with p and H (fixed point started from phi_c, Anderson
acceleration of depth ANDERSON_M, clipped to phi_law's range) until max |phi_law(I) - phi|
<= tol. A case that does not converge in max_iter iterations, a plate
speed no stress ratio below the closure's mu_max reaches, or a chute steeper than mu_max
raises `NoSteadySolution` (an InputError: exit code 2) naming the case and the residual.

At a free surface p = 0: mu there is tan(theta) / c and I (0/0) is taken from the node below.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from granflow.errors import InputError
from granflow.solver.closures import PHI_MIN

ANDERSON_M = 4


class NoSteadySolution(InputError):
    """The solver found no steady state for a case (message: case and residual)."""


def _cumtrapz(y, h):
    out = np.empty_like(y)
    out[0] = 0.0
    np.cumsum(0.5 * (y[1:] + y[:-1]) * h, out=out[1:])
    return out


def n_nodes(spec, phi_c: float, dz_d: float) -> int:
    H_d = spec.h_s / (phi_c * spec.d_mean)
    n = max(math.ceil(H_d / dz_d), 20)
    return n + 1 if n % 2 == 0 else n + 2  # odd: a node at mid-height


class _State:
    """Profiles of one iteration (arrays on the nodes)."""

    __slots__ = ("I", "V_model", "g", "gd", "h", "mu", "p", "sxz", "tau", "vx", "z")


def _profiles(spec, closure, z, h, p, phi, sxz):
    walls = spec.walls
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = np.abs(sxz) / p
    if spec.flow == "chute":  # tau / s_zz = tan(theta), also at the free surface (0/0)
        mu = np.full_like(z, math.tan(math.radians(spec.theta)) / closure.normal_ratio)
    g = closure.fluidity(z, mu, p, phi, spec, walls)
    gd = np.sign(sxz) * mu * g
    if spec.flow == "chute":
        gd[-1] = mu[-1] * g[-1]
    return mu, g, gd


def _slips(spec, closure, gd, mu, p):
    """Slip speeds at the base and at the top wall (0 at a free surface)."""
    w = closure.wall
    return tuple(w.slip_speed(kind, gd[e], mu[e], p[e], spec, closure.mu_s) if kind else 0.0
                 for kind, e in zip(spec.walls, (0, -1)))


def _plate_speed(spec, closure, h, gd, mu, p):
    sb, st = _slips(spec, closure, gd, mu, p)
    return sb + float(np.sum(0.5 * (gd[1:] + gd[:-1])) * h) + st


def _solve_tau(spec, closure, z, h, p, phi, tau_guess):
    """tau with V(tau) = V (module docstring), and the profiles it gives."""
    def speed(tau):
        sxz = np.full_like(z, tau)
        mu, _, gd = _profiles(spec, closure, z, h, p, phi, sxz)
        return _plate_speed(spec, closure, h, gd, mu, p)

    cap = closure.mu_max * float(p.min()) * (1 - 1e-9) if math.isfinite(closure.mu_max) else math.inf
    f = lambda tau: speed(tau) - spec.V
    if tau_guess is not None and tau_guess < cap:
        lo, hi = tau_guess * 0.98, min(tau_guess * 1.02, cap)
    else:
        lo, hi = 0.0, min(float(p.max()), cap)
    flo = f(lo)
    while flo > 0 and lo > 0:
        lo *= 0.5
        lo = 0.0 if lo < 1e-12 * float(p.max()) else lo
        flo = f(lo)
    fhi = f(hi)
    while fhi < 0:
        if hi >= cap:
            raise NoSteadySolution(
                f"case {spec.name}: no plate stress below mu_max = {closure.mu_max:.4g} reaches "
                f"V = {spec.V:g} m/s with closure {closure.name} (residual "
                f"{-fhi / spec.V:.3g} V at tau/P = {hi / float(p.min()):.4g})")
        lo, flo = hi, fhi
        hi = min(hi * 2.0, cap)
        fhi = f(hi)
    tau = brentq(f, lo, hi, xtol=1e-14 * max(hi, 1.0), rtol=1e-12, maxiter=200)
    return tau


def solve_profile(spec, closure, *, dz_d: float = 0.1, tol: float = 1e-9,
                  max_iter: int = 100) -> dict:
    """The converged profiles of one case (module docstring) as a dict of arrays and
    scalars: z, phi, p, sigma_zz, sigma_xz, mu, I, gamma_dot, g, vx, H, tau, iterations, residual."""
    law = closure.phi_law
    n = n_nodes(spec, law.phi_c, dz_d)
    s = np.linspace(0.0, 1.0, n)
    phi = np.full(n, law.phi_c)
    tau = None
    res = math.inf
    hist_x, hist_f = [], []
    rg = spec.rho_p * spec.g
    for it in range(1, max_iter + 1):
        H = spec.h_s / float(np.sum(0.5 * (phi[1:] + phi[:-1])) / (n - 1))
        z = s * H
        h = H / (n - 1)
        C = _cumtrapz(phi, h)  # int_0^z phi
        above = C[-1] - C      # int_z^H phi
        if spec.flow == "couette":
            szz = np.full(n, spec.P)
        elif spec.plate:
            szz = spec.P + rg * above
        elif spec.flow == "chute":
            szz = rg * math.cos(math.radians(spec.theta)) * above
        else:
            szz = np.full(n, spec.P)
        p = closure.normal_ratio * szz
        if spec.plate:
            tau = _solve_tau(spec, closure, z, h, p, phi, tau)
            sxz = np.full(n, tau)
        elif spec.flow == "chute":
            mu_c = math.tan(math.radians(spec.theta))
            if mu_c / closure.normal_ratio >= closure.mu_max:
                raise NoSteadySolution(
                    f"case {spec.name}: tan(theta) = {mu_c:.4g} is at or above mu_max = "
                    f"{closure.mu_max:.4g} of closure {closure.name}: no steady flow (residual: "
                    "the bed accelerates)")
            sxz = mu_c * szz
        else:
            sxz = rg * (C[n // 2] - C)
        mu, g, gd = _profiles(spec, closure, z, h, p, phi, sxz)
        with np.errstate(divide="ignore", invalid="ignore"):
            I = np.abs(gd) * spec.d_mean / np.sqrt(p / spec.rho_p)
        if spec.flow == "chute":
            I[-1] = I[-2]
        if not np.all(np.isfinite(I)):
            raise NoSteadySolution(f"case {spec.name}: closure {closure.name} gave a non-finite "
                                   f"inertial number at iteration {it} (residual nan)")
        phi_new = law(I)
        f = phi_new - phi
        res = float(np.max(np.abs(f)))
        if res <= tol:
            phi = phi_new
            break
        # Anderson acceleration of the fixed point phi = phi_law(I(phi)) (depth ANDERSON_M)
        hist_x.append(phi.copy())
        hist_f.append(f)
        del hist_x[:-ANDERSON_M - 1], hist_f[:-ANDERSON_M - 1]
        if len(hist_x) > 1:
            dF = np.diff(np.asarray(hist_f), axis=0).T
            dX = np.diff(np.asarray(hist_x), axis=0).T
            gamma = np.linalg.lstsq(dF, f, rcond=None)[0]
            phi = phi + f - (dX + dF) @ gamma
        else:
            phi = phi_new
        phi = np.clip(phi, PHI_MIN, law.phi_c)
    else:
        raise NoSteadySolution(f"case {spec.name}: the phi-p iteration did not converge in "
                               f"{max_iter} iterations (residual max |d phi| = {res:.3g}, "
                               f"tol {tol:g}) with closure {closure.name}")
    vx = _slips(spec, closure, gd, mu, p)[0] + _cumtrapz(gd, h)
    out = {"z": z, "phi": phi, "p": p, "sigma_zz": -szz, "sigma_xz": sxz, "tau": np.abs(sxz), "mu": mu, "I": I,
           "gamma_dot": gd, "g": g, "vx": vx, "H": H, "iterations": it, "residual": res}
    if spec.plate:
        out["tau_plate"] = tau
        out["V_residual"] = float(_plate_speed(spec, closure, h, gd, mu, p) - spec.V) / spec.V
    return out
