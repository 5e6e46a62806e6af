"""The solver's profiles as a CF-1.11 Dataset like profiles.nc, and its writer.

Variables along ``z`` (height above the base, m; the material's lower edge is z = 0):
phi, p (the mean pressure), sigma_zz, tau (|sigma_xz|), sigma_xz, mu, I, gamma_dot,
g (fluidity gamma_dot / mu, s-1), vx,
with the units and long names of granflow.io.cf.FIELDS; ``z_d`` = z / d_mean (the grid in
diameters) as a second coordinate. Global attributes: case, flow, closure (name), closure_params
(JSON), the bed height H and H_d, d_mean, iterations, residual, and for plate flows the
plate shear stress tau_plate and the velocity residual V_residual (relative).
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from granflow.atomic import atomic_path
from granflow.io import cf, netcdf

VARIABLES = ("phi", "p", "sigma_zz", "tau", "sigma_xz", "mu", "I", "gamma_dot", "g", "vx")
EXTRA = {"g": ("s-1", "fluidity gamma_dot / mu"),
         "sigma_xz": ("Pa", "shear stress sigma_xz from the momentum balance (tension positive)"),
         "sigma_zz": ("Pa", "normal stress sigma_zz from the momentum balance (tension positive)")}


def to_dataset(spec, closure, prof: dict) -> xr.Dataset:
    z = np.asarray(prof["z"], float)
    data = {}
    for name in VARIABLES:
        units, long_name = EXTRA.get(name) or cf.FIELDS[name]
        if name in ("p", "tau", "mu"):
            long_name = {"p": "mean pressure normal_ratio * (-sigma_zz)",
                         "tau": "shear stress |sigma_xz| from the momentum balance",
                         "mu": "stress ratio tau/p"}[name]
        data[name] = ("z", np.asarray(prof[name], float), {"units": units, "long_name": long_name})
    ds = xr.Dataset(data, coords={
        "z": ("z", z, {"units": "m", "standard_name": "height", "axis": "Z", "positive": "up",
                       "long_name": "height above the base (the material's lower edge)"}),
        "z_d": ("z", z / spec.d_mean, {"units": "1", "long_name": "height above the base in mean "
                                                                  "diameters z / d_mean"})})
    attrs = {"case": spec.name, "flow": spec.flow, "closure": closure.name,
             "closure_params": json.dumps(closure.params(), sort_keys=True),
             "H": float(prof["H"]), "H_d": float(prof["H"] / spec.d_mean),
             "d_mean": spec.d_mean, "rho_p": spec.rho_p, "h_s": spec.h_s,
             "iterations": int(prof["iterations"]), "residual": float(prof["residual"]),
             "Conventions": cf.CONVENTIONS,
             "title": f"granflow steady continuum solution {spec.name} ({closure.name})",
             "source": "granflow.solver: steady 1-D momentum balance with a closure (no DEM input)",
             "history": cf.history_line(f"solve {spec.name} with closure {closure.name}")}
    for key in ("tau_plate", "V_residual"):
        if key in prof:
            attrs[key] = float(prof[key])
    for key in ("V", "P", "theta"):
        v = getattr(spec, key)
        if np.isfinite(v):
            attrs[key] = float(v)
    ds.attrs.update(attrs)
    return ds


def write(ds: xr.Dataset, path) -> None:
    """Write atomically (granflow.atomic) as netCDF4 with CF encoding."""
    with atomic_path(path) as tmp:
        netcdf.write(ds, tmp, encoding=cf.encoding(ds))
