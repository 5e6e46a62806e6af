"""Baselines for the closure model, all fitted on the training split only.

Local laws (vocabulary in granflow.rheology), scored in log10 I like the operator:

(a) ``mu_I_couette``: the linear law mu = mu_s + b I calibrated as the field does, on
    homogeneous shear (the couette training cases, least squares in mu, points with
    I > fit_min_I), with a below-yield floor fitted on all training points in log10 I.
(b) ``mu_I``: the Jop et al. (2006) law mu(I) = mu_s + (mu_2 - mu_s)/(1 + I_0/I) and its
    floor, all four numbers fitted on all training points by least squares in log10 I
    (Nelder-Mead from the least-squares fit in mu; `fit_jop_log10`).

Prediction of either law: log10 I = clip(log10 I_law(mu), floor, ceil), I_law = 0 at and
below yield (so the floor there) and inf at or above mu_2 (so the ceiling: the largest
training log10 I). The floor is one number, fitted by a 1-D search (`fit_floor`).

phi(I) = phi_0 - b I (linear, least squares on train), the companion of mu(I).

PointwiseMLP: the same inputs as the FNO, point by point (no coupling across depth), so
the FNO's gain over it is the nonlocal part. Mean profile: the mean training output at
every xi. Nonlocal granular fluidity is in granflow.closure.ngf.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import curve_fit, minimize, minimize_scalar
from torch import nn

from granflow import rheology as rh
from granflow.rheology import JOP_2006, fit_linear_law, mu_of_I  # noqa: F401  (re-exported)


def fit_mu_I(mu, I, *, I_min: float = 0.0, p0=tuple(JOP_2006.values())) -> dict:  # noqa: B008  (a constant tuple)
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
    """Jop inversion (granflow.rheology.I_of_mu) clipped to [I_floor, I_ceil]: I_floor at
    and below yield, I_ceil (NaN when infinite) at and above mu_2."""
    I = rh.I_of_mu(mu, mu_s, mu_2, I_0)
    I = np.where(np.isinf(I), I_ceil if np.isfinite(I_ceil) else np.nan, I)
    return np.where(np.isfinite(np.asarray(mu, float)), np.clip(I, I_floor, I_ceil), np.nan)


def law_log10_I(mu, law: str, params: dict, floor: float, ceil: float = np.inf) -> np.ndarray:
    """log10 I of a local law ("linear": mu_s, b; "jop": mu_s, mu_2, I_0), clipped to
    [floor, ceil] (decades); NaN where mu is NaN."""
    if law == "linear":
        I = rh.I_linear(mu, params["mu_s"], params["b"])
    elif law == "jop":
        I = rh.I_of_mu(mu, params["mu_s"], params["mu_2"], params["I_0"])
    else:
        raise ValueError(f"unknown local law {law!r} (linear | jop)")
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.log10(I)
    return np.where(np.isnan(np.asarray(I, float)), np.nan, np.clip(L, floor, ceil))


def _sse(pred, y):
    ok = np.isfinite(pred) & np.isfinite(y)
    return float(np.sum((pred[ok] - y[ok]) ** 2))


def fit_floor(law_log10, y, *, lo: float = -8.0, hi: float = 0.0) -> float:
    """The floor c (decades) minimising sum (max(law_log10, c) - y)^2 over finite points:
    a grid of 801 values on [lo, hi], refined by a bounded scalar search around the best."""
    L, y = np.ravel(np.asarray(law_log10, float)), np.ravel(np.asarray(y, float))
    grid = np.linspace(lo, hi, 801)
    cost = [_sse(np.maximum(L, c), y) for c in grid]
    k = int(np.argmin(cost))
    step = grid[1] - grid[0]
    r = minimize_scalar(lambda c: _sse(np.maximum(L, c), y), method="bounded",
                        bounds=(grid[k] - step, grid[k] + step))
    return float(r.x if r.fun <= cost[k] else grid[k])


def fit_jop_log10(mu, y, *, start: dict, ceil: float = np.inf) -> dict:
    """Fit (mu_s, mu_2, I_0, floor) of the Jop law by least squares in log10 I (y, decades)
    on finite points; Nelder-Mead from ``start`` (mu_s, mu_2, I_0; its floor from `fit_floor`).
    Returns {"mu_s", "mu_2", "I_0", "floor", "sse", "n_points"}."""
    mu, y = np.ravel(np.asarray(mu, float)), np.ravel(np.asarray(y, float))
    ok = np.isfinite(mu) & np.isfinite(y)
    mu, y = mu[ok], y[ok]

    def unpack(v):
        return {"mu_s": v[0], "mu_2": v[0] + np.exp(v[1]), "I_0": 10.0 ** v[2]}, v[3]

    def cost(v):
        par, c = unpack(v)
        return _sse(law_log10_I(mu, "jop", par, c, ceil), y)

    f0 = fit_floor(law_log10_I(mu, "jop", start, -np.inf, ceil), y)
    v0 = np.array([start["mu_s"], np.log(max(start["mu_2"] - start["mu_s"], 1e-3)),
                   np.log10(max(start["I_0"], 1e-8)), f0])
    r = minimize(cost, v0, method="Nelder-Mead",
                 options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 20000, "maxfev": 20000})
    v = r.x if r.fun <= cost(v0) else v0
    par, c = unpack(v)
    return {**{k: float(x) for k, x in par.items()}, "floor": float(c), "sse": float(cost(v)),
            "n_points": int(ok.sum())}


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


# ----------------------------------------------------------------------------- per dataset
LOCAL_LAWS = {"mu_I_couette": "linear", "mu_I": "jop"}


def fit_local_laws(mu, I, y, flows, tr, *, tr_b=None, fit_min_I: float,
                   calib_flows=("couette",)) -> dict:
    """Fit baselines (a) and (b) (module docstring) on the training cases ``tr`` (bool over
    case; ``tr_b``, default ``tr``, for (b)). mu, I, y = log10 I target: (case, xi); flows: (case,). Returns
    {"mu_I_couette": {law, mu_s, b, floor, ceil, ...}, "mu_I": {law, mu_s, mu_2, I_0, floor, ceil, ...}}."""
    mu, I, y = (np.asarray(a, float) for a in (mu, I, y))
    flows = np.asarray(flows).astype(str)
    ceil = float(np.nanmax(y[tr]))
    sel = tr & np.isin(flows, list(calib_flows))
    tr_b = tr if tr_b is None else tr_b
    start = fit_mu_I(mu[tr_b], I[tr_b], I_min=fit_min_I)
    jop = fit_jop_log10(mu[tr_b], y[tr_b], start=start, ceil=ceil)
    out = {"mu_I": {"law": "jop", **jop, "ceil": ceil, "start_fit_in_mu": start}}
    ok = np.isfinite(mu[sel]) & np.isfinite(I[sel]) & (I[sel] > fit_min_I)
    if ok.sum() < 3:  # (a) cannot be calibrated: said in metrics.json, no prediction
        out["mu_I_couette"] = {"skipped": f"fewer than 3 points with I > {fit_min_I} in training cases "
                                          f"of flow {list(calib_flows)}"}
        return out
    lin = fit_linear_law(mu[sel], I[sel], I_min=fit_min_I)
    lin["floor"] = fit_floor(law_log10_I(mu[tr], "linear", lin, -np.inf, ceil), y[tr])
    out["mu_I_couette"] = {"law": "linear", **lin, "ceil": ceil, "calibration_flows": list(calib_flows),
                           "fit_min_I": fit_min_I}
    return out


def local_law_predict(mu, I_true, output: str, fit: dict, phi_fit: dict | None = None):
    """One output (``log10_I``, ``I``, ``mu`` or ``phi``) of a fitted local law, (case, xi).
    ``mu`` and ``phi`` are the forward direction: from the DEM's I (floored); there (b) uses
    its least-squares fit in mu (``start_fit_in_mu``), the metric that judges it."""
    if output in ("log10_I", "I"):
        L = law_log10_I(mu, fit["law"], fit, fit["floor"], fit["ceil"])
        return L if output == "log10_I" else 10.0 ** L
    Ipos = np.maximum(np.asarray(I_true, float), 10.0 ** fit["floor"])
    if output == "mu":
        if fit["law"] == "linear":
            return rh.mu_linear(Ipos, fit["mu_s"], fit["b"])
        f = fit.get("start_fit_in_mu", fit)
        return rh.mu_of_I(Ipos, f["mu_s"], f["mu_2"], f["I_0"])
    if output == "phi" and phi_fit is not None:
        return phi_of_I(Ipos, phi_fit["phi_0"], phi_fit["b"])
    return np.full(np.shape(mu), np.nan)
