"""granflow.analysis.checks on a manufactured chute profile whose stresses are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr
import yaml

from granflow.analysis import checks
from granflow.config.sweep import expand, write_case_yaml

from conftest import tiny_config


def test_chute_stress_ratio_is_checked_against_tan_theta_not_mu(tmp_path):
    """A steady chute bed with sigma_xz / sigma_zz = 1.01 tan theta everywhere and
    sigma_yy 17 % below sigma_zz: stress_ratio_error is 0.01, mu_error is what the
    normal-stress difference gives (mu = sigma_xz / p, p = -trace/3), and a Bagnold
    profile fits with R^2 = 1."""
    case = [c for c in expand(tiny_config()) if c.flow == "chute"][0]
    folder = tmp_path / "chute" / "x"
    write_case_yaml(case, folder / "case.yaml")
    (folder / "run.yaml").write_text(yaml.safe_dump({"steady": {"verdict": "steady", "reason": "",
                                                                 "n_eff": 10.0}}))
    p = case.parameters
    d, theta = p["d"], math.radians(p["theta"])
    tan = math.tan(theta)
    h = 20 * d
    z = np.linspace(-2 * d, h + 2 * d, 121)
    phi = np.where((z >= 0) & (z <= h), 0.57, 0.0)
    weight = p["rho_p"] * 0.57 * p["g"] * np.clip(h - z, 0, h) * (phi > 0)
    szz = -weight * math.cos(theta)
    sxz = -1.01 * tan * szz
    sxx, syy = szz, 0.83 * szz
    pressure = -(sxx + syy + szz) / 3
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.where(pressure > 0, sxz / pressure, np.nan)
    vx = np.where(phi > 0, 0.05 + 0.3 * (h**1.5 - np.clip(h - z, 0, h) ** 1.5) / h**1.5, 0.0)
    ds = xr.Dataset({"phi": ("z", phi), "vx": ("z", vx), "sigma_zz": ("z", szz),
                     "sigma_xz": ("z", sxz), "mu": ("z", mu)}, coords={"z": z},
                    attrs={"mass_error": 0.0, "momentum_residual": 0.0, "stress_method": "virial"})
    ds.to_netcdf(folder / "profiles.nc")
    out = checks.check_case(folder / "profiles.nc", folder / "case.yaml")
    assert out["steady"] == "steady"
    assert out["stress_ratio"] == pytest.approx(1.01 * tan, rel=1e-12)
    assert out["stress_ratio_error"] == pytest.approx(0.01, rel=1e-9)
    mu_expected = 1.01 * tan * 3 / (1 + 0.83 + 1)  # sigma_xz / p with p = -szz (2.83 / 3)
    assert out["mu_error"] == pytest.approx(mu_expected / tan - 1, rel=1e-9)
    assert out["bagnold_r2"] == pytest.approx(1.0, abs=1e-4)  # h from the phi grid, to 0.2 d


def _vertical_chute_profile(tmp_path, *, z_shift_d=0.0, rho_factor=1.0, lam_d=1.5,
                            asym=0.0):
    """A manufactured vertical-chute profile: phi 0.6 over W = 20 d (smooth edges, even about
    mid-channel on a grid even about it), sigma_xz = -rho g (z - z0)
    with its zero z0 = mid-channel + z_shift_d d and slope rho_factor times -rho g, vx even
    about mid-channel plus asym times an odd part, gamma_dot = -A sinh((z - z_c)/lambda)."""
    cfg = tiny_config()
    case = [c for c in expand(cfg) if c.flow == "vertical_chute"][0]
    folder = tmp_path / "vertical_chute" / "x"
    write_case_yaml(case, folder / "case.yaml")
    (folder / "run.yaml").write_text(yaml.safe_dump({"steady": {"verdict": "steady", "reason": "",
                                                                 "n_eff": 10.0}}))
    p = case.parameters
    d, g = p["d"], p["g"]
    W = 20 * d
    z = np.linspace(-2 * d, W + 2 * d, 241)
    phi = 0.3 * (np.tanh(z / (0.3 * d)) - np.tanh((z - W) / (0.3 * d)))
    inside = phi > 0.3
    rho = p["rho_p"] * phi
    zc = W / 2
    sxz = np.where(inside, -rho_factor * p["rho_p"] * 0.6 * g * (z - zc - z_shift_d * d), 0.0)
    lam = lam_d * d
    gd = np.where(inside, -0.01 * np.sinh((z - zc) / lam), np.nan)
    vx = np.where(inside, 0.2 - 0.01 * lam * (np.cosh((z - zc) / lam) - 1)
                  + asym * 0.01 * (z - zc) / d, np.nan)
    ds = xr.Dataset({"phi": ("z", phi), "rho": ("z", rho), "vx": ("z", vx),
                     "gamma_dot": ("z", gd), "sigma_xz": ("z", sxz),
                     "sigma_zz": ("z", np.where(inside, -p["P"], 0.0)),
                     "mu": ("z", np.where(inside, np.abs(sxz) / p["P"], np.nan))},
                    coords={"z": z},
                    attrs={"mass_error": 0.0, "momentum_residual": 0.0, "stress_method": "virial"})
    ds.to_netcdf(folder / "profiles.nc")
    return checks.check_case(folder / "profiles.nc", folder / "case.yaml"), d, W


def test_vertical_chute_checks_recover_a_manufactured_profile(tmp_path):
    """The exact balance: no momentum error, the zero at mid-channel, a symmetric vx, and the
    sinh's lambda = 1.5 d back from the creeping points."""
    out, d, W = _vertical_chute_profile(tmp_path)
    assert out["momentum_error"] == pytest.approx(0.0, abs=1e-9)
    assert out["sigma_xz_linear_r2"] == pytest.approx(1.0, abs=1e-12)
    assert out["z_centre"] == pytest.approx(W / 2, abs=1e-9)
    assert out["zero_crossing_error"] == pytest.approx(0.0, abs=1e-9)
    assert out["vx_asymmetry"] == pytest.approx(0.0, abs=1e-12)
    assert out["plug_decay_length_d"] == pytest.approx(1.5, rel=1e-3)
    assert out["plug_decay_r2"] == pytest.approx(1.0, abs=1e-6)
    assert out["channel_width_d"] == pytest.approx(20.0, abs=0.2)


def test_vertical_chute_checks_see_a_shifted_zero_a_wrong_slope_and_asymmetry(tmp_path):
    """sigma_xz's zero 0.5 d off mid-channel is 0.5 / 20 = 2.5 % of W; a slope 10 % steep is a
    momentum error of 0.10; an odd part in vx shows as asymmetry."""
    out, d, W = _vertical_chute_profile(tmp_path, z_shift_d=0.5, rho_factor=1.1, asym=1.0)
    assert out["zero_crossing_error"] == pytest.approx(0.5 / out["channel_width_d"], rel=1e-6)
    assert out["momentum_error"] == pytest.approx(0.10, rel=1e-6)
    assert out["vx_asymmetry"] > 0.1
