"""Baselines for the closure model, all fitted on the training split only.

Local mu(I) (Jop, Forterre & Pouliquen, Nature 441, 727, 2006):

    mu(I) = mu_s + (mu_2 - mu_s) / (1 + I_0 / I)

fitted by least squares (scipy.optimize.curve_fit) on (I, mu) points with I > 0;
1-sigma uncertainties are the square roots of the covariance diagonal (scaled by the
residual variance, absolute_sigma=False). Jop et al. give mu_s = 0.38, mu_2 = 0.64,
I_0 = 0.279 for glass beads.

Inverted pointwise, I(mu) = I_0 (mu - mu_s) / (mu_2 - mu) for mu_s < mu < mu_2. For
mu <= mu_s the law predicts no flow (I = 0) and for mu >= mu_2 no steady state (I -> inf):
we clip I to [I_floor, I_ceil], with I_floor the smallest positive I seen in the training
split and I_ceil the largest, so log10 I stays finite. The creeping zone, where the DEM
gives I > 0 at mu < mu_s, is exactly where this local law fails.

phi(I) = phi_0 - b I (linear, least squares on train), the companion of mu(I).

PointwiseMLP: the same inputs as the FNO, point by point (no coupling across depth), so
the FNO's gain over it is the nonlocal part. Mean profile: the mean training output at
every xi.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import curve_fit
from torch import nn

JOP_2006 = {"mu_s": 0.38, "mu_2": 0.64, "I_0": 0.279}


def mu_of_I(I, mu_s: float, mu_2: float, I_0: float):
    """Local mu(I) law of Jop et al. (2006); mu(0) = mu_s."""
    I = np.asarray(I, float)
    return mu_s + (mu_2 - mu_s) * I / (I + I_0)


def fit_mu_I(mu, I, *, I_min: float = 0.0, p0=(0.38, 0.64, 0.279)) -> dict:
    """Fit mu(I) to points with finite mu and I > I_min. Returns params and 1-sigma errors.

    Returns {"mu_s", "mu_2", "I_0", "mu_s_err", "mu_2_err", "I_0_err", "n_points", "rms"}.
    """
    mu, I = np.ravel(np.asarray(mu, float)), np.ravel(np.asarray(I, float))
    ok = np.isfinite(mu) & np.isfinite(I) & (I > max(I_min, 0.0))
    if ok.sum() < 4:
        raise ValueError(f"mu(I) fit needs at least 4 points with I > {I_min}, got {int(ok.sum())}")
    x, y = I[ok], mu[ok]
    lo, hi = [0.0, 0.0, 1e-8], [2.0, 5.0, 1e3]
    start = np.clip(np.asarray(p0, float), np.add(lo, 1e-6), np.subtract(hi, 1e-6))
    if start[1] <= start[0]:
        start[1] = start[0] + 0.1
    popt, pcov = curve_fit(mu_of_I, x, y, p0=start, bounds=(lo, hi), maxfev=20000)
    err = np.sqrt(np.clip(np.diag(pcov), 0, None))
    rms = float(np.sqrt(np.mean((mu_of_I(x, *popt) - y) ** 2)))
    out = {k: float(v) for k, v in zip(("mu_s", "mu_2", "I_0"), popt)}
    out.update({f"{k}_err": float(e) for k, e in zip(("mu_s", "mu_2", "I_0"), err)})
    out.update(n_points=int(ok.sum()), rms=rms)
    return out


def I_of_mu(mu, mu_s: float, mu_2: float, I_0: float, *, I_floor: float, I_ceil: float = np.inf):
    """Pointwise inversion of mu(I), clipped to [I_floor, I_ceil] (see module docstring)."""
    mu = np.asarray(mu, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        I = I_0 * (mu - mu_s) / (mu_2 - mu)
    I = np.where(mu <= mu_s, I_floor, I)
    I = np.where(mu >= mu_2, I_ceil if np.isfinite(I_ceil) else np.nan, I)
    I = np.clip(I, I_floor, I_ceil)
    return np.where(np.isfinite(mu), I, np.nan)


def fit_phi_I(phi, I) -> dict:
    """Linear phi(I) = phi_0 - b I on finite points. Returns phi_0, b and 1-sigma errors."""
    phi, I = np.ravel(np.asarray(phi, float)), np.ravel(np.asarray(I, float))
    ok = np.isfinite(phi) & np.isfinite(I)
    A = np.stack([np.ones(ok.sum()), -I[ok]], axis=1)
    coef, *_ = np.linalg.lstsq(A, phi[ok], rcond=None)
    res = phi[ok] - A @ coef
    dof = max(ok.sum() - 2, 1)
    cov = np.linalg.pinv(A.T @ A) * (res @ res) / dof
    err = np.sqrt(np.clip(np.diag(cov), 0, None))
    return {"phi_0": float(coef[0]), "b": float(coef[1]),
            "phi_0_err": float(err[0]), "b_err": float(err[1])}


def phi_of_I(I, phi_0: float, b: float):
    return phi_0 - b * np.asarray(I, float)


def mean_profile(y_train: np.ndarray) -> np.ndarray:
    """Mean training profile: nanmean over cases of (case, ..., xi)."""
    return np.nanmean(np.asarray(y_train, float), axis=0)


class PointwiseMLP(nn.Module):
    """MLP applied at every grid point independently: (B, C_in, N) -> (B, C_out, N)."""

    def __init__(self, in_channels: int, out_channels: int, hidden: tuple[int, ...] = (64, 64)):
        super().__init__()
        layers, c = [], in_channels
        for h in hidden:
            layers += [nn.Conv1d(c, h, 1), nn.GELU()]
            c = h
        layers.append(nn.Conv1d(c, out_channels, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
