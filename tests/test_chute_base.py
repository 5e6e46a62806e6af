"""The chute's amorphous base (granflow.config.basepack) and polydisperse flowing grains."""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_simulate import _dump_frames

from granflow.cli import simulate as simulate_cli
from granflow.config import basepack
from granflow.config.sweep import expand, write_case_yaml

from conftest import tiny_config

LX, LY, D = 0.0121, 0.0088, 0.001


def _nearest(points, centres):
    """Periodic distance from each point to its nearest centre (brute force)."""
    box = np.array([LX, LY])
    diff = points[:, None, :] - centres[None, :, :]
    diff -= box * np.round(diff / box)
    return np.sqrt((diff**2).sum(-1)).min(axis=1)


def test_rsa_layer_is_saturated_and_keeps_its_spacing():
    sites = np.array(basepack.rsa_layer(LX, LY, D, 6.5e-4, 0.15, seed=7))
    s = basepack.SPACING_D * D
    xy = sites[:, :2]
    # no two centres closer than the exclusion distance (periodic)
    box = np.array([LX, LY])
    diff = xy[:, None, :] - xy[None, :, :]
    diff -= box * np.round(diff / box)
    dist = np.sqrt((diff**2).sum(-1)) + np.eye(len(xy)) * 1.0
    assert dist.min() >= s * (1 - 1e-9)
    # saturated: no point of the cell (an independent random sample) farther than s from
    # every centre, beyond the free-point grid's resolution (0.04 s, half-diagonal 0.03 s)
    probe = np.random.default_rng(0).uniform([0, 0], [LX, LY], size=(20000, 2))
    assert _nearest(probe, xy).max() < s * 1.03
    # density of saturated RSA: coverage 0.547 (Feder 1980) = 0.697 centres per s^2
    density = len(xy) * s**2 / (LX * LY)
    assert abs(density - 0.697) < 0.07
    # z within +-roughness d of z_base, and the layer is a function of its seed only
    assert np.all(np.abs(sites[:, 2] - 6.5e-4) <= 0.15 * D)
    assert basepack.rsa_layer(LX, LY, D, 6.5e-4, 0.15, seed=7) == tuple(map(tuple, sites))
    assert basepack.rsa_layer(LX, LY, D, 6.5e-4, 0.15, seed=8) != tuple(map(tuple, sites))


@pytest.mark.lammps
def test_polydisperse_chute_grains_and_base(tmp_path, lmp_available):
    cfg = tiny_config(polydispersity=0.2)
    cfg["studies"] = [s for s in cfg["studies"] if s["name"] == "chute"]
    (case,) = expand(cfg)
    folder = tmp_path / case.name
    write_case_yaml(case, folder / "case.yaml")
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    cols, rows = _dump_frames(folder / "particles.bin")[-1]
    frozen = rows[:, cols.index("i_frozen")] == 1
    d = rows[:, cols.index("diameter")]
    m = rows[:, cols.index("mass")]
    # the base is the RSA layer the case derives, grains of diameter d
    g = case.derived["geometry"]
    assert frozen.sum() == g["n_base"] == len(
        basepack.rsa_layer(g["lx"], g["ly"], D, g["z_base"], 0.15, 1000 + case.seed))
    assert np.allclose(d[frozen], D)
    # flowing diameters uniform in d (1 +- 0.2): range, mean and variance (w^2 d^2 / 3)
    df = d[~frozen] / D
    n = df.size
    assert df.min() >= 0.8 - 1e-9 and df.max() <= 1.2 + 1e-9
    assert df.min() < 0.83 and df.max() > 1.17
    assert abs(df.mean() - 1.0) < 4 * 0.2 / math.sqrt(3 * n)
    assert abs(df.var() / (0.04 / 3) - 1.0) < 0.25
    # each grain's mass is rho_p pi d^3 / 6 of its own diameter
    rho = case.parameters["rho_p"]
    assert np.allclose(m[~frozen], rho * math.pi * d[~frozen] ** 3 / 6, rtol=1e-6)
    # dt resolves the lightest pair (diameter 0.8 d): t_c scales with m_eff^(1/2)
    dv = case.derived
    assert dv["e_n"]["small-small"] == pytest.approx(0.9)
    # damping is m_eff gamma_n (LAMMPS): the lightest pair rebounds a little more
    m_d = rho * math.pi * D**3 / 6
    ln_e = math.log(0.9)
    gamma = 2 * math.sqrt(dv["kn"] / (m_d / 2)) * abs(ln_e) / math.sqrt(math.pi**2 + ln_e**2)
    t_light = math.pi / math.sqrt(dv["kn"] / (m_d * 0.8**3 / 2) - gamma**2 / 4)
    assert dv["e_n"]["lightest"] == pytest.approx(math.exp(-gamma * t_light / 2), rel=1e-9)
    assert 0.9 < dv["e_n"]["lightest"] < 0.95
    mono = expand(tiny_config())
    t_c_mono = next(c for c in mono if c.study == "chute").derived["t_c"]
    assert dv["t_c"] == pytest.approx(t_c_mono * 0.8**1.5, rel=0.02)


def test_polydispersity_is_refused_for_the_bidisperse_flow():
    from granflow.config.schema import ConfigError
    cfg = tiny_config(polydispersity=0.1)
    cfg["studies"] = [s for s in cfg["studies"] if s["name"] == "bidisperse"]
    with pytest.raises(ConfigError, match=r"bidisperse/seed~1: polydispersity = 0.1 is for monodisperse"):
        expand(cfg)
