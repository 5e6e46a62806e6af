"""Plate flows between amorphous walls (walls: amorphous): RSA base and plate whose density
does not change with the box, and a real tiny couette run between them."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granflow.cli import simulate as simulate_cli
from granflow.config.sweep import expand, write_case_yaml
from granflow.lammps.render import render

from conftest import tiny_config


def _couette(lx_d, ly_d, walls, **extra):
    cfg = tiny_config(lx_d=lx_d, ly_d=ly_d, **extra)
    cfg["studies"] = [{"name": "couette", "flow": "couette",
                       "base": {"P": 200, "V": 0.2, "walls": walls}}]
    return expand(cfg)[0]


def test_amorphous_walls_keep_their_density_in_any_box():
    """Wall grains per d^2: a square lattice of spacing L / floor(L / d) packs 0.83 per d^2 in
    boxes of 9.9 or 7.7 d (9 or 7 grains of spacing 1.1 d) and 1.0 in 11 x 11 d; RSA layers
    stay at their saturation density, 1.03-1.08 per d^2 (a box of 30-100 d^2 holds 30-110)."""
    lattice, rsa = [], []
    for lx, ly in ((6, 5), (11, 11), (10, 8), (12, 9)):
        for walls, out in (("lattice", lattice), ("amorphous", rsa)):
            case = _couette(lx, ly, walls)
            g = case.derived["geometry"]
            area = g["lx"] * g["ly"] / case.parameters["d"] ** 2
            out.append((g["n_base"] / area, g["n_plate"] / area))
            text = render(case)
            singles = text.count("create_atoms    3 single"), text.count("create_atoms    4 single")
            assert singles == ((g["n_base"], g["n_plate"]) if walls == "amorphous" else (0, 0))
    lattice, rsa = np.array(lattice), np.array(rsa)
    assert np.ptp(lattice) / lattice.mean() > 0.15
    assert np.ptp(rsa) / rsa.mean() < 0.08
    assert 1.0 < rsa.mean() < 1.15  # saturated RSA at 0.8 d: ~0.69 / (0.8 d)^2 = 1.08 per d^2


def test_walls_is_refused_for_a_flow_without_a_plate():
    from granflow.errors import InputError

    cfg = tiny_config()
    cfg["studies"] = [{"name": "chute", "flow": "chute", "base": {"walls": "amorphous"}}]
    with pytest.raises(InputError, match=r"'walls' does not apply to flow 'chute'"):
        expand(cfg)


@pytest.mark.lammps
def test_polydisperse_couette_between_amorphous_walls_runs(tmp_path, lmp_available):
    case = _couette(6, 5, "amorphous", polydispersity=0.2)
    folder = tmp_path / "couette"
    write_case_yaml(case, folder / "case.yaml")
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    thermo = pd.read_parquet(folder / "thermo.parquet")
    assert (thermo["atoms"] == case.derived["n_particles"]).all()
    moving = thermo[thermo["phase"].isin(["steady", "sample"])]
    assert np.allclose(moving["vx_plate"], 0.2, rtol=1e-9)
    assert np.nanmax(thermo["overlap_max_d"]) < 0.05
