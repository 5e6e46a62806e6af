"""The vertical chute on a real, tiny LAMMPS run: the steady momentum balance along the
walls, its zero at mid-channel, the symmetry of the velocity, the servo wall."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from granflow.analysis import checks
from granflow.cli import coarse_grain as profiles_cli
from granflow.cli import parse as parse_cli
from granflow.cli import simulate as simulate_cli
from granflow.config.sweep import expand, write_case_yaml
from granflow.errors import InputError

pytestmark = pytest.mark.lammps

# 6 x 5 d, a channel 14 d wide (~600 grains), P = 250 Pa: mu at the walls
# rho_p phi g W / (2 P) = 0.42, above mu_s ~ 0.37, so the walls shear and the middle creeps;
# 0.1 s reaches a steady mean speed, 0.2 s of 200 snapshots averages out the bed's breathing
# (20 snapshots left the momentum balance off by 10 %); ~5 s of CPU
TINY_VC = {
    "defaults": {"kappa": 2000, "steps_per_collision": 25, "lx_d": 6, "ly_d": 5, "h_d": 14,
                 "t_prepare": 0.02, "t_steady": 0.1, "t_sample": 0.2, "n_snapshots": 200},
    "studies": [{"name": "vertical_chute", "flow": "vertical_chute", "base": {"P": 250}}],
}


@pytest.fixture(scope="module")
def vchute(tmp_path_factory, lmp_available):
    case = expand(TINY_VC)[0]
    folder = tmp_path_factory.mktemp("vchute") / "case"
    write_case_yaml(case, folder / "case.yaml")
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0, \
        (folder / "log.lammps.failed").read_text()[-3000:]
    assert parse_cli.main([str(folder / "particles.bin"), "-o", str(folder / "particles.parquet"),
                       "--case", str(folder / "case.yaml"), "--run", str(folder / "run.yaml")]) == 0
    assert profiles_cli.main([str(folder / "particles.parquet"), "-o", str(folder / "profiles.nc"),
                          "--case", str(folder / "case.yaml")]) == 0
    row = checks.check_case(folder / "profiles.nc", folder / "case.yaml")
    return case, folder, row


def test_the_run_is_steady_and_the_servo_wall_holds_P_at_rest(vchute):
    case, folder, row = vchute
    assert row["steady"] == "steady", row["steady_reason"]
    thermo = pd.read_parquet(folder / "thermo.parquet")
    assert (thermo["vx_plate"] == 0.0).all()  # the second wall never moves along the flow
    moving = thermo[thermo["phase"] != "initial"]["z_plate"]
    assert np.ptp(moving) > 0.5 * case.parameters["d"]  # it closes onto the bed (servo)
    with xr.open_dataset(folder / "profiles.nc") as ds:
        mask = checks.bulk_mask(ds, case.parameters["d"])
        szz = float(np.mean(ds["sigma_zz"].values[mask]))
    # d sigma_zz / dz = 0 across the channel: the bulk carries the wall's P (tension positive)
    assert szz == pytest.approx(-case.parameters["P"], rel=0.03)


def test_shear_stress_balances_the_weight_and_vanishes_at_mid_channel(vchute):
    """d sigma_xz / dz = -rho g (0.7 % on this run; a factor of phi or a sign would be off by
    > 40 %), sigma_xz a straight line (R^2 0.9999), zero within 0.37 d of the mass median
    (2.7 % of W: the two walls' shares of the weight differ by 5 % over a 0.2 s window of this
    box; a wall that held no shear would put the zero at the other wall, 50 %)."""
    _, _, row = vchute
    assert row["dsxz_dz"] < 0
    assert row["momentum_error"] < 0.03
    assert row["sigma_xz_linear_r2"] > 0.999
    assert row["zero_crossing_error"] < 0.05


def test_velocity_is_symmetric_and_the_plug_creeps(vchute):
    case, folder, row = vchute
    assert row["vx_asymmetry"] < 0.15  # 0.07 on this run
    with xr.open_dataset(folder / "profiles.nc") as ds:
        z, vx, gd = ds["z"].values, ds["vx"].values, ds["gamma_dot"].values
        lo, hi = checks.material_extent(ds)
        zc = checks.channel_centre(ds)
    inside = (z >= lo) & (z <= hi)
    # fastest in the middle, shear of opposite signs at the two walls
    assert abs(z[inside][np.nanargmax(vx[inside])] - zc) < 2 * case.parameters["d"]
    near_lo = inside & (z < lo + 2 * case.parameters["d"])
    near_hi = inside & (z > hi - 2 * case.parameters["d"])
    assert np.nanmean(gd[near_lo]) > 0 > np.nanmean(gd[near_hi])
    # the plug shears far less than the walls' layers
    mid = inside & (np.abs(z - zc) < 1.5 * case.parameters["d"])
    assert np.nanmax(np.abs(gd[mid])) < 0.1 * np.nanmax(np.abs(gd[inside]))
    assert row["n_plug"] >= 4 and 0.2 < row["plug_decay_length_d"] < 10


def test_wall_stress_ratio_is_the_weight_over_two_walls(vchute):
    """derived mu_wall = M g / (2 P Lx Ly), M the flowing mass; the measured sigma_xz line
    reaches mu_wall P at the material's edges within the edges' width of a grain."""
    case, folder, row = vchute
    p, g = case.parameters, case.derived["geometry"]
    mass = g["n_flow"] * p["rho_p"] * math.pi * p["d"] ** 3 / 6
    assert case.derived["mu_wall"] == pytest.approx(mass * p["g"] / (2 * p["P"] * g["lx"] * g["ly"]))
    assert 0.37 < case.derived["mu_wall"] < 0.5
    # the line's half-difference across the material (width W, phi > 0.5 max) is the wall
    # stress: -dsxz_dz W / 2 = mu_wall P (4 % low on this run: the material's edges sit about
    # a quarter grain inside the walls' contact planes)
    tau_wall = -row["dsxz_dz"] * row["channel_width_d"] * p["d"] / 2
    assert tau_wall == pytest.approx(case.derived["mu_wall"] * p["P"], rel=0.1)


def test_a_vertical_chute_takes_no_plate_speed():
    cfg = {"defaults": dict(TINY_VC["defaults"]),
           "studies": [{"name": "vc", "flow": "vertical_chute", "base": {"P": 250, "V": 0.1}}]}
    with pytest.raises(InputError, match=r"'V' does not apply to flow 'vertical_chute'"):
        expand(cfg)


def test_adaptive_window_stops_where_its_floor_is_reached_and_agrees_with_the_fixed_one(vchute):
    """On the same run: the floor (median SEM of log10 I over the layer) of a quarter of the
    window is about twice the whole window's (1 / sqrt(window): 1.6 on this run, its blocks
    of 0.01 s shorter than tau_int ~0.02 s make the short window's SEM low); a target just
    above the half window's floor stops there, and that profile's log10 I lies within 3
    combined SEM of the whole window's."""
    from granflow.cg import adaptive

    case, folder, _ = vchute
    first = adaptive.adaptive_window(folder / "particles.parquet", case, target=0.0)
    floors = {f: s for f, s, _ in first["floors"]}
    assert np.isnan(first["stop_fraction"])  # a zero target is never reached
    assert 1.2 < floors[0.25] / floors[1.0] < 3.5
    res = adaptive.adaptive_window(folder / "particles.parquet", case,
                                   target=1.01 * min(floors[0.25], floors[0.5]))
    assert res["stop_fraction"] <= 0.5
    assert res["within_3sem"] >= 0.8 and res["rms_diff"] < 0.2
