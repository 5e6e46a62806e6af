"""Closure inputs and targets from dataset.nc: named fields, stacks, normalisers, masks.

Field names (``field``): any data variable along (case, xi) or (case,) (broadcast along
xi), ``xi``, ``log10_<var>``, and the derived channels ``z_d`` (height above the lower
end of the profile in diameters), ``bc_log10_I_lo``/``bc_log10_I_hi`` (the DEM's log10 I
at the two ends, broadcast) and ``log10_dv_star`` (dv d / (H sqrt(<p>/rho_p)), the
velocity difference across the profile as a mean inertial number).

Normalisers: per channel mean and std over the training split only (NaN ignored). NaN
inputs become 0 after normalising; NaN targets are masked out of the loss and metrics.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from granflow.errors import InputError


def field(ds: xr.Dataset, name: str) -> np.ndarray:
    """A (case, xi) float array for a field name (see module docstring)."""
    nc, nx = ds.sizes["case"], ds.sizes["xi"]
    if name == "xi":
        return np.broadcast_to(ds["xi"].values, (nc, nx)).astype(float).copy()
    if name == "z_d":  # height above the lower end of the profile, in diameters
        return (field(ds, "z_xi") - field(ds, "z_xi")[:, :1]) / field(ds, "d_ref")
    if name in ("bc_log10_I_lo", "bc_log10_I_hi"):  # the DEM's log10 I at one end, broadcast
        v = field(ds, "log10_I")[:, 0 if name.endswith("lo") else -1]
        return np.repeat(v[:, None], nx, axis=1)
    if name == "log10_dv_star":  # dv d / (H sqrt(<p>/rho_p)): the layer's mean I from its velocity
        from granflow.closure.ngf import profile_inputs
        dv = np.array([c["dv"] for c in profile_inputs(ds)])
        z = field(ds, "z_xi")
        scale = (z[:, -1] - z[:, 0]) / ds["d_ref"].values * np.sqrt(
            np.nanmean(field(ds, "p"), axis=1) / ds["param_rho_p"].values)
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(dv > 0, np.log10(np.where(dv > 0, dv, 1.0) / scale), np.nan)
        return np.repeat(v[:, None], nx, axis=1)
    if name in ds:
        v = ds[name]
        if v.dims == ("case", "xi"):
            return np.asarray(v.values, float)
        if v.dims == ("case",):
            return np.repeat(np.asarray(v.values, float)[:, None], nx, axis=1)
    if name.startswith("log10_") and name[6:] in ds:
        x = field(ds, name[6:])
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(x > 0, np.log10(np.where(x > 0, x, 1.0)), np.nan)
    raise InputError(f"field {name!r} is not in the dataset (variables: {sorted(ds.data_vars)})")


def check_inputs(ds: xr.Dataset, names: list[str], use: np.ndarray) -> None:
    """Refuse an input that is NaN over the whole xi grid of a case in ``use`` (a field the
    profile does not have, e.g. T_cell_star without coarse_grain.lateral_cell_d): it would
    become a constant 0 after normalising and the model would learn from nothing."""
    names_ = np.asarray(ds["case_name"].values).astype(str) if "case_name" in ds else None
    for name in names:
        x = field(ds, name)
        empty = use & ~np.isfinite(x).any(axis=1)
        if empty.any():
            which = (names_[empty] if names_ is not None else np.flatnonzero(empty)).tolist()
            hint = (" (T_cell needs coarse_grain.lateral_cell_d in the config)"
                    if "T_cell" in name else "")
            raise InputError(f"closure input {name!r} is NaN over the whole profile of "
                             f"{int(empty.sum())} case(s): {', '.join(map(str, which[:5]))}"
                             f"{' ...' if len(which) > 5 else ''}{hint}")


def stack(ds: xr.Dataset, names: list[str]) -> np.ndarray:
    return np.stack([field(ds, n) for n in names], axis=1)  # (case, C, xi)


class Normaliser:
    """Per-channel affine map fitted on the training split: (x - mean) / std."""

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        self.mean, self.std = np.asarray(mean, float), np.asarray(std, float)

    @classmethod
    def fit(cls, x: np.ndarray) -> "Normaliser":
        mean = np.nanmean(x, axis=(0, 2))
        std = np.nanstd(x, axis=(0, 2))
        std = np.where(np.isfinite(std) & (std > 1e-12), std, 1.0)
        return cls(np.nan_to_num(mean), std)

    def encode(self, x):
        return (x - self.mean[None, :, None]) / self.std[None, :, None]

    def decode(self, x):
        return x * self.std[None, :, None] + self.mean[None, :, None]

    def state(self):
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


def resolved(ds: xr.Dataset, outputs: list[str], min_snr: float) -> np.ndarray:
    """(case, C, xi) mask: True where the DEM resolves the output's variable v (v of
    ``log10_v``), |v| >= min_snr * v_sem. All True when min_snr <= 0 or v has no ``_sem``."""
    nc, nx = ds.sizes["case"], ds.sizes["xi"]
    out = np.ones((nc, len(outputs), nx), bool)
    if min_snr <= 0:
        return out
    for j, o in enumerate(outputs):
        base = o[6:] if o.startswith("log10_") else o
        if base in ds and f"{base}_sem" in ds:
            v, sem = field(ds, base), field(ds, f"{base}_sem")
            with np.errstate(invalid="ignore"):
                out[:, j] = ~(np.abs(v) < min_snr * sem)
    return out


def prepare_inputs(ds, cfg, x_norm: Normaliser):
    x = stack(ds, cfg["inputs"])
    return np.nan_to_num(x_norm.encode(x)).astype(np.float32)


