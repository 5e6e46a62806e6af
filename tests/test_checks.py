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
