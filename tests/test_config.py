"""Config validation, sweep expansion and derived contact quantities."""
from __future__ import annotations

import copy
import math

import pytest

from granflow.config.sweep import ConfigError, collision_time, expand, gamma_n_for_restitution

from conftest import tiny_config


def _bad(mutate) -> str:
    cfg = tiny_config()
    mutate(cfg)
    with pytest.raises(ConfigError) as info:
        expand(cfg)
    return str(info.value)


def test_unknown_key_names_key_and_study():
    msg = _bad(lambda c: c["studies"][2]["base"].update(thetta=20))
    assert "thetta" in msg and "'chute'" in msg


def test_unknown_top_level_key():
    msg = _bad(lambda c: c.update(studys=[]))
    assert "studys" in msg


def test_wrong_type_names_key_and_study():
    msg = _bad(lambda c: c["studies"][0]["base"].update(V="fast"))
    assert "V" in msg and "'couette'" in msg and "number" in msg


@pytest.mark.parametrize("value", [0.0, -1e-3])
def test_non_positive_diameter(value):
    msg = _bad(lambda c: c["studies"][1]["base"].update(d=value))
    assert ".d" in msg and "'gravity_shear'" in msg


def test_negative_friction():
    msg = _bad(lambda c: c["studies"][3]["base"].update(mu=-0.1))
    assert "mu" in msg and "'bidisperse'" in msg


def test_unknown_flow():
    msg = _bad(lambda c: c["studies"][0].update(flow="hopper"))
    assert "hopper" in msg and "'couette'" in msg and "flow" in msg


def test_dt_above_tc_over_10():
    msg = _bad(lambda c: c["studies"][2]["base"].update(steps_per_collision=5))
    assert "chute/" in msg and "t_c/10" in msg


def test_parameter_of_another_flow():
    msg = _bad(lambda c: c["studies"][2]["base"].update(P=100))
    assert "'P'" in msg and "chute" in msg


def test_varied_unknown_parameter():
    msg = _bad(lambda c: c["studies"][0].update(vary={"speed": [1, 2]}))
    assert "speed" in msg and "'couette'" in msg


def test_case_names_deterministic_and_readable():
    cfg = tiny_config()
    cfg["studies"][2]["vary"] = {"theta": [22, 24.5], "mu": [0.5]}
    cfg["studies"][2]["seeds"] = [1, 2]
    names = [c.name for c in expand(cfg)]
    assert names == [c.name for c in expand(copy.deepcopy(cfg))]
    assert "chute/theta~24.5_mu~0.5_seed~2" in names
    assert sum(n.startswith("chute/") for n in names) == 4


def test_derived_contact_quantities():
    """t_c, e_n and dt against the closed forms of the Hookean spring-dashpot."""
    case = expand(tiny_config())[0]
    p, dv = case.parameters, case.derived
    m = p["rho_p"] * math.pi * p["d"] ** 3 / 6
    assert dv["m_eff"] == pytest.approx(m / 2, rel=1e-12)
    kn = p["kappa"] * p["P"] * p["d"]
    assert dv["kn"] == pytest.approx(kn, rel=1e-12)
    w = math.sqrt(kn / (m / 2) - dv["gamma_n"] ** 2 / 4)
    assert dv["t_c"] == pytest.approx(math.pi / w, rel=1e-12)
    # the damping reproduces the requested restitution of the lightest pair
    assert math.exp(-dv["gamma_n"] * dv["t_c"] / 2) == pytest.approx(p["restitution"], rel=1e-12)
    assert dv["dt"] == pytest.approx(dv["t_c"] / 25, rel=1e-12)
    assert dv["kappa"] == pytest.approx(2000, rel=1e-12)
    assert dv["overlap_expected_d"] == pytest.approx(1 / 2000)


def test_silbert_reference_collision_time():
    """LJ-scaled check, the chute-flow contact of Silbert et al. (2001): kn=2e5, gamma_n=50, m_eff=0.5."""
    assert collision_time(2e5, 0.5, 50.0) == pytest.approx(4.97e-3, rel=2e-3)
    g = gamma_n_for_restitution(2e5, 0.5, 0.883)
    assert g == pytest.approx(50.0, rel=5e-3)


def test_bidisperse_lightest_pair_sets_dt_and_en_differs():
    cfg = tiny_config()
    case = [c for c in expand(cfg) if c.flow == "bidisperse_shear"][0]
    dv = case.derived
    assert dv["e_n"]["small-small"] == pytest.approx(0.9)
    # same gamma_n, heavier pair: longer t_c, so more damping per collision and lower e_n
    assert dv["e_n"]["large-large"] < dv["e_n"]["small-large"] < dv["e_n"]["small-small"]
    assert dv["dt"] == pytest.approx(dv["t_c"] / 25)


def test_packing_has_no_overlap_by_construction():
    for case in expand(tiny_config()):
        g = case.derived["geometry"]
        d_max = case.parameters["d"] * case.parameters.get("size_ratio", 1.0)
        assert g["lattice_spacing"] - 2 * g["jitter"] > d_max
        assert g["lx"] == pytest.approx(g["nx"] * g["lattice_spacing"])


def _walls(**base) -> dict:
    cfg = {"studies": [{"name": "w", "flow": "couette", "base": {"P": 200, "V": 0.1, **base}}],
           "max_atom_steps": 1e13}  # geometry only: nothing runs
    return expand(cfg)[0].derived["geometry"]


def test_wall_spacing_sets_the_wall_lattice_and_matches_boxes():
    """The base and plate hold floor(L / (wall_spacing_d d)) grains along each periodic
    length L, so their spacing is L / that count. The default box's walls are what they
    were before the parameter (1.1 d: one wall grain per lattice column of 1.1 d); two boxes
    of 7 and 63 lattice columns (1.32 d, d +- 20 %) get the same walls with 1.02."""
    mono = _walls(lx_d=10, ly_d=8)
    assert (mono["base_nx"], mono["base_ny"]) == (9, 7)        # 9.9 d and 7.7 d long
    assert mono["base_dx"] == pytest.approx(1.1e-3) and mono["base_dy"] == pytest.approx(1.1e-3)
    poly = _walls(lx_d=10, ly_d=8, polydispersity=0.2)        # 10.56 x 7.92 d
    assert poly["base_dx"] == pytest.approx(10.56e-3 / 10) and poly["base_dy"] == pytest.approx(7.92e-3 / 7)
    small = _walls(lx_d=9.24, ly_d=9.24, polydispersity=0.2, wall_spacing_d=1.02)
    big = _walls(lx_d=83.16, ly_d=83.16, polydispersity=0.2, wall_spacing_d=1.02)
    assert (small["nx"], big["nx"], small["base_nx"], big["base_nx"]) == (7, 63, 9, 81)
    assert big["base_dx"] == pytest.approx(small["base_dx"], rel=1e-12) == pytest.approx(9.24e-3 / 9)
    sparse = _walls(lx_d=9.24, ly_d=9.24, polydispersity=0.2, wall_spacing_d=1.1)
    assert sparse["base_nx"] == 8 and sparse["base_dx"] == pytest.approx(1.155e-3)
    assert sparse["n_base"] == sparse["n_plate"] == 64


def test_wall_spacing_below_touching_or_on_a_chute_is_refused():
    msg = _bad(lambda c: c["studies"][0]["base"].update(wall_spacing_d=0.9))
    assert "wall_spacing_d" in msg and "0.9" in msg
    chute = [i for i, s in enumerate(tiny_config()["studies"]) if s["flow"] == "chute"][0]
    msg = _bad(lambda c: c["studies"][chute]["base"].update(wall_spacing_d=1.1))
    assert "wall_spacing_d" in msg and "does not apply to flow 'chute'" in msg
