"""CF-1.11 metadata of every NetCDF file granflow writes: profiles.nc, dataset.nc, predictions.nc.

One owner for the attributes (units, long_name, standard_name, ancillary_variables,
cell_methods, the time coordinate, the global title/source/history) and for the encoding
that keeps `_FillValue` off coordinates. The writers call `profiles`, `dataset` or
`predictions` on the Dataset just before `to_netcdf(path, encoding=encoding(ds))`.

Conventions followed (CF-1.11; docs/outputs.md lists every variable):
- units in UDUNITS-2 spelling, one spelling per quantity (`FIELDS`): "kg m-3", "m s-1",
  "s-1", "m2 s-2", "Pa", "m", "1" for dimensionless.
- standard_name only where the CF standard-name table has one that means the same thing:
  `height` (z, z_xi) and `time`. The granular fields (phi, mu, I, ...) have none; they
  carry a long_name. A `<name>_sem` variable is the standard error of the mean of its
  field over `n_blocks` contiguous blocks of the sampling window: the field names it in
  `ancillary_variables`, and it has the `standard_error` modifier where the field has a
  standard_name, a long_name "standard error of the mean of ..." otherwise.
- Time: profiles.nc holds a scalar coordinate `time` (units "s", simulated time since the
  start of the LAMMPS run; the midpoint of the sampling window) with `bounds` =
  `time_bnds` = [t_start, t_end] (first and last snapshot); each averaged field has
  `cell_methods` = "time: mean". dataset.nc holds the same per case, as an auxiliary
  coordinate `time(case)` with `time_bnds(case, nv)`.
- z has axis "Z" and positive "up"; no coordinate or bounds variable has a `_FillValue`.
"""

from __future__ import annotations

import datetime as _dt
import re

import numpy as np

CONVENTIONS = "CF-1.11"

# Every physical field of a profile: (units, long_name). profiles.VARIABLES is this table.
_STRESS = ("xx", "yy", "zz", "xy", "xz", "yz")
FIELDS = {
    "phi": ("1", "solid volume fraction"),
    "rho": ("kg m-3", "mass density"),
    "vx": ("m s-1", "velocity x (mass-weighted, j/rho)"),
    "vy": ("m s-1", "velocity y (mass-weighted, j/rho)"),
    "vz": ("m s-1", "velocity z (mass-weighted, j/rho)"),
    **{f"sigma_{c}": ("Pa", f"Cauchy stress {c} (contact + kinetic, tension positive)") for c in _STRESS},
    "p": ("Pa", "pressure -trace(sigma)/3"),
    "tau": ("Pa", "shear stress |sigma_xz|"),
    "mu": ("1", "stress ratio tau/p"),
    "gamma_dot": ("s-1", "shear rate dvx/dz"),
    "I": ("1", "inertial number |gamma_dot| d_mean / sqrt(p/rho_p)"),
    "T": ("m2 s-2", "granular temperature tr(k - rho V V)/(3 rho)"),
    "T_local": ("m2 s-2", "granular temperature about each snapshot's mean velocity <tr(k - j j/rho)>/(3 rho)"),
    "T_cell": ("m2 s-2", "granular temperature about each snapshot's mean velocity in lateral cells of side "
                         "cell_dx x cell_dy (profiles.nc attributes)"),
    "d_mean": ("m", "mass-weighted mean diameter"),
}
# fields dataset.nc adds (dimensionless unless listed)
DATASET_FIELDS = {
    "p_star": ("1", "dimensionless pressure p d / kn (inverse stiffness number)"),
    "log10_p_star": ("1", "log10(p_star)"),
    "log10_I": ("1", "log10(max(I, I_floor))"),
    "p_rel": ("1", "pressure over the case's largest pressure"),
    "T_star": ("1", "dimensionless granular temperature rho_p T / p"),
    "T_local_star": ("1", "dimensionless granular temperature rho_p T_local / p"),
    "T_cell_star": ("1", "dimensionless granular temperature rho_p T_cell / p (cells: cell_dx, cell_dy)"),
    "cell_dx": ("m", "x side of T_cell's lateral cells (NaN: no T_cell)"),
    "cell_dy": ("m", "y side of T_cell's lateral cells (NaN: no T_cell)"),
    "z_xi": ("m", "height of each xi grid point"),
}
# per-case geometry of dataset.nc (granflow.dataset.build.resample_profile)
GEOMETRY = {
    "z_bot": "lowest height where phi crosses extent_phi_fraction of its bulk value",
    "z_top": "highest height where phi crosses extent_phi_fraction of its bulk value",
    "z_lo": "bottom of the cut layer, z_bot + wall_layer_d d_ref (xi = 0)",
    "z_hi": "top of the cut layer, z_top - wall_layer_d d_ref (xi = 1)",
    "d_ref": "median mass-weighted mean diameter inside the layer",
}
# simulated time; CF asks for a reference time, which stands here for the start of the LAMMPS
# run (xarray decodes it as a date: open with decode_times=False, or read the global
# attributes t_start / t_end, for seconds)
TIME_UNITS = "s since 1970-01-01 00:00:00"
TIME_CALENDAR = "proleptic_gregorian"
MODELS = {"true": "DEM (coarse-grained LAMMPS profile)", "fno": "Fourier neural operator",
          "mu_I": "local mu(I) law and below-yield floor fitted on train in log10 I",
          "mu_I_couette": "local law calibrated on couette, below-yield floor fitted on train",
          "ngf_bc": "nonlocal granular fluidity, DEM boundary fluidity",
          "ngf_v": "nonlocal granular fluidity, closed by the velocity",
          "mlp": "pointwise MLP", "mean": "mean training profile"}


def _version() -> str:
    from granflow import __version__
    return __version__


def history_line(what: str) -> str:
    """One `history` entry: '<UTC time> granflow <version>: <what>'."""
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return f"{now} granflow {_version()}: {what}"


def _globals(ds, title: str, source: str, what: str) -> None:
    # attribute names of letters, digits and underscores (CF 2.3): "e_n_small-small" -> "e_n_small_small"
    for key in [k for k in ds.attrs if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", k)]:
        clean = re.sub(r"[^A-Za-z0-9_]", "_", key)
        ds.attrs[clean if clean[:1].isalpha() else f"a_{clean}"] = ds.attrs.pop(key)
    old = ds.attrs.pop("conventions", None)  # the pre-CF free-text note
    if old and "comment" not in ds.attrs:
        ds.attrs["comment"] = str(old)
    prev = ds.attrs.get("history")
    ds.attrs.update(Conventions=CONVENTIONS, title=title, source=source,
                    history=(f"{prev}\n" if prev else "") + history_line(what))


def _field(var, units: str, long_name: str, *, mean_over_time: bool) -> None:
    var.attrs["units"] = units
    var.attrs["long_name"] = long_name
    if mean_over_time:
        var.attrs["cell_methods"] = "time: mean"


def _link_sem(ds, name: str, how: str) -> None:
    """`name_sem` as the ancillary standard error of `name`."""
    sem = f"{name}_sem"
    if sem not in ds:
        return
    ds[name].attrs["ancillary_variables"] = sem
    field = ds[name].attrs
    ds[sem].attrs["units"] = field.get("units", "1")
    if "standard_name" in field:
        ds[sem].attrs["standard_name"] = f"{field['standard_name']} standard_error"
    ds[sem].attrs["long_name"] = f"standard error of the mean of {name} ({how})"
    ds[sem].attrs.pop("cell_methods", None)


def _z_coordinate(var, long_name: str) -> None:
    var.attrs.update(units="m", standard_name="height", axis="Z", positive="up", long_name=long_name)


def profiles(ds):
    """CF attributes of profiles.nc (in place; returns ds). Needs attrs t_start, t_end, n_blocks."""
    import xarray as xr

    a = ds.attrs
    _z_coordinate(ds["z"], "height above the simulation box floor (window centre)")
    t0, t1 = float(a["t_start"]), float(a["t_end"])
    ds.coords["time"] = ((), 0.5 * (t0 + t1), {
        "units": TIME_UNITS, "calendar": TIME_CALENDAR, "units_metadata": "leap_seconds: none",
        "standard_name": "time", "axis": "T",
        "bounds": "time_bnds",
        "long_name": "simulated time since the start of the run, midpoint of the sampling window"})
    ds["time_bnds"] = xr.DataArray(np.array([t0, t1]), dims=("nv",))
    nb = a.get("n_blocks", "?")
    for name, (units, long_name) in FIELDS.items():
        if name in ds:
            _field(ds[name], units, long_name, mean_over_time=True)
            _link_sem(ds, name, f"{nb} contiguous blocks of the sampling window")
    case = str(a.get("case", "")).strip()
    lammps = str(a.get("lammps_version", "")).strip()  # the lmp that ran (run.yaml)
    _globals(ds, title=" ".join(["granflow steady depth profiles", case]).strip(),
             source=(f"LAMMPS{' ' + lammps if lammps else ''} DEM (gran/hooke/history), coarse-grained by "
                     f"granflow {_version()} ({a.get('kernel')} kernel, {a.get('stress_method')} stress)"),
             what=f"coarse-grain{' ' + case if case else ''}, t in [{t0:.6g}, {t1:.6g}] s")
    return ds


def dataset(ds, windows=None):
    """CF attributes of dataset.nc (in place; returns ds). windows: per case (t_start, t_end)
    of its profile, or None (then no time coordinate and no cell_methods)."""
    import xarray as xr

    ds["case"].attrs.update(long_name="case index (case_name holds the name)", units="1")
    ds["xi"].attrs.update(long_name="normalised depth (z - z_lo)/(z_hi - z_lo), cell centres", units="1")
    have_time = (windows is not None and len(windows) == ds.sizes["case"]
                 and bool(np.isfinite(np.asarray(windows, float)).all()))
    if have_time:
        w = np.asarray(windows, float)
        ds.coords["time"] = ("case", w.mean(axis=1), {
            "units": TIME_UNITS, "calendar": TIME_CALENDAR, "units_metadata": "leap_seconds: none",
            "standard_name": "time",
            "bounds": "time_bnds",
            "long_name": "simulated time, midpoint of the case's sampling window"})
        ds["time_bnds"] = xr.DataArray(w, dims=("case", "nv"))
    table = {**FIELDS, **DATASET_FIELDS}
    for name in list(ds.data_vars):
        if name in table:
            units, long_name = table[name]
            _field(ds[name], units, long_name, mean_over_time=have_time and name in FIELDS)
    for name in list(ds.data_vars):
        if name.endswith("_sem") and name[:-4] in ds:
            _link_sem(ds, name[:-4], "blocks of the sampling window, interpolated onto xi")
    if "z_xi" in ds:
        ds["z_xi"].attrs.update(standard_name="height", positive="up")
    for name, long_name in GEOMETRY.items():
        if name in ds:
            ds[name].attrs.update(units="m", long_name=long_name)
    for name in ("case_name", "flow", "study", "split"):
        if name in ds:
            ds[name].attrs.setdefault("long_name", {"case_name": "case name (study/parameters)",
                                                    "flow": "flow kind", "study": "study name",
                                                    "split": "train | val | test_interp | test_extrap | excluded",
                                                    }[name])
    for name in list(ds.data_vars):
        if name.startswith(("param_", "derived_")) and "long_name" not in ds[name].attrs:
            section, key = name.split("_", 1)
            ds[name].attrs["long_name"] = f"case.yaml {'parameters' if section == 'param' else 'derived'}.{key}"
    _globals(ds, title="granflow closure training dataset (depth profiles on a normalised grid)",
             source=f"granflow {_version()} dataset from coarse-grained LAMMPS DEM profiles",
             what=f"dataset of {ds.sizes['case']} cases x {ds.sizes['xi']} xi")
    return ds


def predictions(ds, outputs):
    """CF attributes of predictions.nc (in place; returns ds): `<output>_<model>` per model."""
    table = {**FIELDS, **DATASET_FIELDS}
    ds["case"].attrs.update(long_name="case index (as in dataset.nc)", units="1")
    ds["xi"].attrs.update(long_name="normalised depth (z - z_lo)/(z_hi - z_lo), cell centres", units="1")
    for o in outputs:
        units, long_name = table.get(o, ("1", o))
        prefix = f"{o}_"
        for name in [v for v in ds.data_vars if str(v).startswith(prefix)]:
            model = str(name)[len(prefix):]
            what = MODELS.get(model, f"model {model}")
            ds[name].attrs.update(units=units, long_name=f"{long_name}: {what}")
    for name, ln in (("split", "train | val | test_interp | test_extrap | excluded"),
                     ("flow", "flow kind"), ("case_name", "case name (study/parameters)")):
        if name in ds:
            ds[name].attrs.setdefault("long_name", ln)
    _globals(ds, title="granflow closure predictions against the DEM profiles",
             source=f"granflow {_version()} train (FNO and baselines) on dataset.nc",
             what=f"predictions of {', '.join(outputs)} for {ds.sizes['case']} cases")
    return ds


def encoding(ds) -> dict:
    """to_netcdf encoding: no `_FillValue` on coordinates and bounds (CF 5, 7.1)."""
    names = set(ds.coords) | {v for v in ds.data_vars if v.endswith("_bnds")}
    return {n: {"_FillValue": None} for n in names if ds[n].dtype.kind in "fiu"}
