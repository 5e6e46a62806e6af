"""Shared rheology vocabulary: the local mu(I) laws, their inverses and the fluidity.

Ground floor: imports only numpy. Every module that speaks of mu(I) takes it from here
(sweep's Bagnold guess, the baselines, nonlocal granular fluidity, predict).

Jop, Forterre & Pouliquen 2006 (Nature 441:727), glass beads:

    mu(I) = mu_s + (mu_2 - mu_s) / (1 + I_0 / I),   mu_s = tan 20.9 deg, mu_2 = tan 32.76 deg,
    I_0 = 0.279;  inverse I(mu) = I_0 (mu - mu_s) / (mu_2 - mu) for mu_s < mu < mu_2.

Linear local law (the local limit of nonlocal granular fluidity, Kamrin & Koval 2012):

    mu = mu_s + b I,   inverse I(mu) = (mu - mu_s) / b for mu > mu_s, 0 otherwise.

Fluidity g = gamma_dot / mu, with gamma_dot = I sqrt(p / rho_p) / d; its local value

    g_loc(mu, p) = sqrt(p / (rho_p d^2)) (mu - mu_s) / (b mu)   for mu > mu_s, 0 otherwise.
"""

from __future__ import annotations

import numpy as np

# tan 20.9 deg and tan 32.76 deg to four places
JOP_2006 = {"mu_s": 0.3819, "mu_2": 0.6435, "I_0": 0.279}

# The chute start's mu(I) (granflow.config.sweep.bagnold_guess). Its I is the one whose Bagnold profile,
# set after prepare, starts the bed at its steady mean speed U: v_surface = (2 I / 3d) sqrt(phi
# g cos theta) h^1.5 = U / CHUTE_MEAN_OVER_SURFACE, the flowing grains' mean vx over v_surface in
# the first 0.25 s after the set (0.548-0.557, three 20 x 16 d runs at 22 and 24 deg; 0.6 for a
# bed of even density, less as the base shears it). mu_2 kept at Jop's; fitted (least squares)
# to the mean vx_flow of 15 runs of this workflow's default chute grains (Hookean,
# friction 0.5, restitution 0.9, d +- 20 %, kappa 2000, amorphous base, h_d 20; 10 x 8 d and
# 20 x 16 d boxes) over their last 1 s of 3-5 s of flow, some still creeping a few per cent:
#   theta, deg      22     23     24     25
#   U measured      0.221  0.329  0.455  0.621  m/s (means over 3, 3, 8, 1 runs)
#   I this law      0.090  0.135  0.189  0.257  (fit to 0.4 % of the measured means)
#   I Jop 2006      0.026  0.055  0.089  0.132  (started the bed at under half its speed)
# mu_s = tan 19.2 deg. Only the start's speed depends on it, not a result; a user with other
# grains sets the chute's `v_start` (m/s) from a measured run instead.
CHUTE_START = {"mu_s": 0.3475, "mu_2": 0.6435, "I_0": 0.3829}
CHUTE_MEAN_OVER_SURFACE = 0.553


def mu_of_I(I, mu_s: float, mu_2: float, I_0: float):
    """Jop et al. (2006) mu(I); mu(0) = mu_s."""
    I = np.asarray(I, float)
    return mu_s + (mu_2 - mu_s) * I / (I + I_0)


def I_of_mu(mu, mu_s: float, mu_2: float, I_0: float):
    """Inverse of `mu_of_I`: 0 for mu <= mu_s, inf for mu >= mu_2, NaN for NaN mu."""
    mu = np.asarray(mu, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        I = I_0 * (mu - mu_s) / (mu_2 - mu)
    I = np.where(mu <= mu_s, 0.0, np.where(mu >= mu_2, np.inf, I))
    return np.where(np.isfinite(mu), I, np.nan)


def chute_relaxation_time(theta_deg: float, U: float, mu_s: float, mu_2: float, I_0: float,
                          g: float = 9.81) -> float:
    """Relaxation time T (s) of a chute bed's mean speed U (m/s) about its steady state.

    Depth-averaged momentum balance dU/dt = g (sin theta - cos theta mu(I)), with I
    proportional to U (Bagnold) and the steady I where mu(I) = tan theta, linearised:
    T = U / (g cos theta I dmu/dI). The bed's mean speed then fluctuates as an
    Ornstein-Uhlenbeck series of relaxation time T, whose integrated autocorrelation time is
    2T: a steady test on it needs windows many times 2T long (granflow.analysis.stationarity).
    """
    mu = np.tan(np.radians(theta_deg))
    if not mu_s < mu < mu_2:
        raise ValueError(f"tan({theta_deg} deg) = {mu:.4g} is outside (mu_s, mu_2) = "
                         f"({mu_s:g}, {mu_2:g}): no steady flow on this law")
    inertial = float(I_of_mu(mu, mu_s, mu_2, I_0))
    dmu_di = (mu_2 - mu_s) * I_0 / (inertial + I_0) ** 2
    return float(U / (g * np.cos(np.radians(theta_deg)) * inertial * dmu_di))


def mu_linear(I, mu_s: float, b: float):
    """Linear local law mu = mu_s + b I."""
    return mu_s + b * np.asarray(I, float)


def I_linear(mu, mu_s: float, b: float):
    """Inverse of `mu_linear`: (mu - mu_s)/b above yield, 0 at and below it, NaN for NaN mu."""
    mu = np.asarray(mu, float)
    I = np.where(mu > mu_s, (mu - mu_s) / b, 0.0)
    return np.where(np.isfinite(mu), I, np.nan)


def shear_rate(I, p, d, rho_p):
    """gamma_dot = I sqrt(p / rho_p) / d."""
    return np.asarray(I, float) * np.sqrt(np.asarray(p, float) / rho_p) / d


def fluidity_of_I(I, mu, p, d, rho_p):
    """g = gamma_dot / mu for an inertial number I at stress ratio mu and pressure p."""
    return shear_rate(I, p, d, rho_p) / np.asarray(mu, float)


def I_of_fluidity(g, mu, p, d, rho_p):
    """Back to the target: I = mu g d sqrt(rho_p / p)."""
    return np.asarray(mu, float) * np.asarray(g, float) * d * np.sqrt(rho_p / np.asarray(p, float))


def g_loc(mu, p, mu_s: float, b: float, d: float, rho_p: float):
    """Local fluidity of the linear law (module docstring); 0 where mu <= mu_s."""
    mu, p = np.asarray(mu, float), np.asarray(p, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.sqrt(np.maximum(p, 0.0) / (rho_p * d * d)) * (mu - mu_s) / (b * mu)
    return np.where(mu > mu_s, g, 0.0)


def fit_linear_law(mu, I, *, I_min: float = 0.0) -> dict:
    """Least squares in mu of mu = mu_s + b I on points with finite mu and I > I_min.
    Returns {"mu_s", "b", "mu_s_err", "b_err", "n_points", "rms"}."""
    mu, I = np.ravel(np.asarray(mu, float)), np.ravel(np.asarray(I, float))
    ok = np.isfinite(mu) & np.isfinite(I) & (I > max(I_min, 0.0))
    if ok.sum() < 3:
        raise ValueError(f"linear mu(I) fit needs at least 3 points with I > {I_min}, got {int(ok.sum())}")
    A = np.stack([np.ones(ok.sum()), I[ok]], axis=1)
    coef, *_ = np.linalg.lstsq(A, mu[ok], rcond=None)
    res = mu[ok] - A @ coef
    cov = np.linalg.pinv(A.T @ A) * (res @ res) / max(ok.sum() - 2, 1)
    err = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"mu_s": float(coef[0]), "b": float(coef[1]), "mu_s_err": float(err[0]),
            "b_err": float(err[1]), "n_points": int(ok.sum()), "rms": float(np.sqrt(np.mean(res ** 2)))}
