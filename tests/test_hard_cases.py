"""Hard cases: time steps beyond the limit, shear near jamming, CG edge cases.

Every LAMMPS run here is a tiny case of tests/conftest.py (350 grains, a second or two).

What a too-large time step does, measured (tiny couette and gravity_shear, kappa 2000,
e = 0.9, mu = 0.5; LAMMPS 29Sep2021, one rank):

    t_c/dt   caught?                              max overlap (d)        binary e_eff   elastic-gas energy error
    25       -                                    0.013 / 0.019          0.8995         4.9e-4 over 1000 t_c
    10       -                                    -                      0.9008         2.8e-3
    5        yes, integration check (run time)    0.012 / 0.020          0.9148         3.9e-2
    3        yes, integration check (run time)    0.013 / 0.023          0.8273         3.1e-1
    2        yes, overlap guard, step 360/100 (*)                                       lost atoms
    1.5      yes, energy guard step 32 / overlap guard step 30 (*)

(binary e_eff: one collision phase; max overlap and the guards: the flow run itself.
(*) with the overlap guard every 10 thermo rows; on every row: overlap guard,
steps 354/82 and 22/25.)
Velocity Verlet on one Hookean contact is stable for omega dt < 2 (t_c/dt > pi/2); the
packings here go unstable between t_c/3 and t_c/2. At t_c/5 nothing blows up: the run is
*inaccurate*, not unstable, so no overlap or kinetic-energy guard of the flow run can see
it. Two guards do: the validation (dt <= t_c/10, first test) and, for a dt forced past it
(`unsafe_allow_large_dt`), the integration check that `granflow simulate` runs before the
flow (granflow.lammps.collision: binary collisions of the case's contact law at its dt, 8
contact phases per pair kind). Its figures, LAMMPS, phase mean of the restitution error /
phase max of the elastic kinetic-energy error, limits 1 % / 2.5 %:

    t_c/dt   small-small        small-large        large-large        verdict
    5        3.2e-4 / 3.0e-2    2.0e-3 / 2.8e-2    1.1e-3 / 1.2e-2    fails (energy)
    10       5.1e-4 / 4.4e-3    1.4e-3 / 1.2e-2    2.0e-4 / 5.5e-3    passes
    25       3.0e-4 / 4.4e-4    3.6e-4 / 2.0e-4    3.0e-4 / 3.8e-4    passes

The run-time overlap and energy guards are tested where the integration really is
unstable (t_c/dt = 1.5 < pi/2, run_case alone).
"""
from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
import yaml
from test_cg import meta, particle_table

from granflow import cg
from granflow.cg import profiles
from granflow.cg.reference import numpy_twin as twin
from granflow.cli import simulate as simulate_cli
from granflow.config.sweep import ConfigError, expand, write_case_yaml
from granflow.io import parse
from granflow.lammps import collision as integration
from granflow.lammps.render import render
from granflow.lammps.simulate import SimulationError, run_case

from conftest import tiny_config

pytestmark = pytest.mark.lammps


def _run(case, folder):
    folder.mkdir()
    (folder / "in.lmp").write_text(render(case))
    return run_case(folder, case_name=case.name, ranks=1, n_particles=case.derived["n_particles"],
                    outputs=["particles.bin"])


# ----------------------------------------------------------------------- time step


def test_dt_above_t_c_over_10_is_refused_at_validation():
    with pytest.raises(ConfigError) as info:
        expand(tiny_config(steps_per_collision=5))
    msg = str(info.value)
    assert "case couette/seed~1: time step dt = " in msg
    assert "above t_c/10" in msg and "steps_per_collision" in msg
    # the escape hatch exists, and keeps dt = t_c/5
    case = expand(tiny_config(steps_per_collision=5, unsafe_allow_large_dt=True))[0]
    assert case.derived["dt"] == pytest.approx(case.derived["t_c"] / 5)


@pytest.mark.parametrize("study", ["couette", "gravity_shear"])
def test_unstable_time_step_is_caught_with_a_clear_error(tmp_path, lmp_available, study):
    # t_c/dt = 1.5 < pi/2: velocity Verlet is unstable on a single contact (see the module doc:
    # t_c/5 is stable, only inaccurate, no guard of the flow run catches it: the integration
    # check does, below)
    cfg = tiny_config(steps_per_collision=1.5, unsafe_allow_large_dt=True)
    case = [c for c in expand(cfg) if c.study == study][0]
    with pytest.raises(SimulationError) as info:
        _run(case, tmp_path / "run")
    first = str(info.value).splitlines()[0]
    assert first.startswith(f"case {case.name}: ")
    assert any(word in first for word in ("overlap", "unstable", "Lost atoms", "lost atoms"))
    assert (tmp_path / "run" / "log.lammps.failed").exists()
    assert not (tmp_path / "run" / "particles.bin").exists()


def _case(study, **overrides):
    return [c for c in expand(tiny_config(**overrides)) if c.study == study][0]


@pytest.fixture(scope="module")
def collision_checks(tmp_path_factory, lmp_available):
    """integration.collision_check of tiny cases: (study, t_c/dt) -> figures (one lmp run each)."""
    out = {}
    for study, spc in [("couette", 5), ("couette", 10), ("couette", 25), ("bidisperse", 10),
                       ("bidisperse", 25)]:
        case = _case(study, steps_per_collision=spc, unsafe_allow_large_dt=spc < 10)
        folder = tmp_path_factory.mktemp(f"check_{study}_{spc}")
        out[study, spc] = integration.collision_check(case, folder)
    return out


def test_forced_t_c_over_5_is_caught_at_run_time(tmp_path, capsys, lmp_available):
    # the workflow's entry point, granflow simulate CASE_YAML, on a dt forced past validation
    case = _case("couette", steps_per_collision=5, unsafe_allow_large_dt=True)
    folder = tmp_path / case.name
    write_case_yaml(case, folder / "case.yaml")
    (folder / "run.yaml").write_text("stale: true\n")  # an earlier result is not left behind
    assert simulate_cli.main([str(folder / "case.yaml")]) == 1
    msg = capsys.readouterr().err
    first = msg.splitlines()[0]
    assert first.startswith(f"granflow simulate: case {case.name}: integration check failed: "
                            "dt = t_c/5 ")
    assert "small-small" in first and "measured vs 0.9000 requested" in first
    assert "elastic energy error" in first and "limit 2.5 %" in first and "limit 1 %" in first
    assert "steps_per_collision >= 10" in first
    assert "small-small  e_n 0.9000" in msg  # the per-pair table follows
    # it failed before the flow run: nothing looks complete
    for name in ("particles.bin", "run.yaml", "thermo.parquet", "log.lammps"):
        assert not (folder / name).exists(), name
    assert (folder / "collision.lmp").exists() and (folder / "collision.log").exists()
    # the same, from the check alone
    with pytest.raises(SimulationError) as info:
        integration.check_time_step(case, tmp_path)
    assert str(info.value).splitlines()[0] == first.removeprefix("granflow simulate: ")


def test_collision_check_reproduces_the_restitution_of_every_pair(collision_checks):
    # t_c/25: e_eff of every pair of a bidisperse case within 0.5 % of sweep.derive's e_n, which
    # differs by size (e_n = exp(-gamma_n t_c(m_eff)/2)): an independent check of that formula
    check = collision_checks["bidisperse", 25]
    assert check["passed"] and check["failure"] is None
    pairs = check["pairs"]
    assert list(pairs) == ["small-small", "small-large", "large-large"]
    assert pairs["small-small"]["e_n"] == 0.9
    assert pairs["small-small"]["e_n"] > pairs["small-large"]["e_n"] > pairs["large-large"]["e_n"] + 0.03
    for kind, f in pairs.items():
        assert abs(f["e_eff_mean"] / f["e_n"] - 1) < 0.005, kind
        assert f["restitution_error"] < 0.005 and f["energy_error"] < 1e-3, kind


def test_collision_check_passes_at_the_validation_limit(collision_checks):
    for key in [("couette", 10), ("bidisperse", 10)]:
        check = collision_checks[key]
        assert check["passed"], check["failure"]
        assert check["steps_per_collision"] == pytest.approx(10)
    assert not collision_checks["couette", 5]["passed"]


def test_elastic_energy_error_falls_as_dt_is_refined(collision_checks):
    err = [collision_checks["couette", spc]["pairs"]["small-small"]["energy_error"]
           for spc in (5, 10, 25)]
    assert err[0] > integration.ENERGY_TOL > err[1] > err[2]
    assert err[0] > 3 * err[1] and err[1] > 3 * err[2]  # about (dt/t_c)^2


def test_collision_input_has_the_case_contact_law():
    case = _case("bidisperse")
    flow_input = render(case)
    check_input = integration.render(case)
    for command in ("pair_style", "timestep", "atom_style", "comm_modify"):
        line = re.search(rf"^{command}\s.*$", flow_input, re.M).group(0)
        assert line in check_input, command  # pair_style: the damped pass's is the flow's
    assert check_input.count("fix             integrate all nve/sphere") == 2
    assert "gravity" not in check_input


def test_run_yaml_holds_the_collision_check(tmp_path, lmp_available):
    case = _case("couette")
    folder = tmp_path / case.name
    write_case_yaml(case, folder / "case.yaml")
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    check = yaml.safe_load((folder / "run.yaml").read_text())["collision_check"]
    assert check["passed"] and check["failure"] is None
    assert check["energy_tol"] == integration.ENERGY_TOL
    assert set(check["pairs"]) == {"small-small"}
    assert check["pairs"]["small-small"]["energy_error"] < 1e-3
    assert (folder / "collision.lmp").exists() and (folder / "collision.log").exists()


# ------------------------------------------------------------- shear near jamming


def test_very_slow_shear_near_jamming_gives_finite_p_and_mu(tmp_path, lmp_available):
    """Couette at I = gamma_dot d / sqrt(P/rho_p) = 1e-4 (V = I H sqrt(P/rho_p)/d = 0.4 mm/s).

    The run reaches a strain of ~1e-3 only (a steady state at I = 1e-4 needs a strain of
    order one: ~3e5 t_c, hours): what is checked is that the pipeline gives finite,
    positive, physical fields in this quasi-static regime, not the value of mu(1e-4).
    """
    i_target, d = 1e-4, 1e-3
    cfg = tiny_config(t_prepare=0.03, t_steady=0.01, t_sample=0.02, n_snapshots=10)
    study = [s for s in cfg["studies"] if s["flow"] == "couette"][0]
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    p = case.parameters
    g = case.derived["geometry"]
    gap = g["z_plate"] - g["z_base"]
    study["base"]["V"] = float(f"{i_target * gap * math.sqrt(p['P'] / p['rho_p']) / d:.4g}")
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    p, dv = case.parameters, case.derived
    _run(case, tmp_path / "run")
    pq = tmp_path / "run" / "particles.parquet"
    parse.parse_particles(tmp_path / "run" / "particles.bin", pq,
                          metadata={"gravity": dv["gravity"], "rho_p": p["rho_p"]},
                          frozen_types=dv["frozen_types"], dt=dv["dt"])
    df, m = profiles.read_particles(pq)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = profiles.coarse_grain(df, m, kernel="gaussian", width_d=1.0, n_blocks=2)
    z = ds.z.values
    phi = ds.phi.values
    flow = df[~df["frozen"]]
    zlo, zhi = flow["z"].min(), flow["z"].max()
    bulk = (phi > 0.8 * np.nanmax(phi)) & (z > zlo + 1.5 * d) & (z < zhi - 1.5 * d)
    assert bulk.sum() >= 6
    pb, mub = ds.p.values[bulk], ds.mu.values[bulk]
    assert np.all(np.isfinite(pb)) and np.all(pb > 0)
    assert 0.3 * p["P"] < np.mean(pb) < 1.5 * p["P"]
    assert np.all(np.isfinite(mub)) and np.all((mub > 0) & (mub < 1))
    # I from the bulk: a line through vx(z) (local gradients are noise at 0.4 mm/s)
    gd = np.polyfit(z[bulk], ds.vx.values[bulk], 1)[0]
    i_bulk = abs(gd) * d / math.sqrt(np.mean(pb) / p["rho_p"])
    print(f"V = {p['V']:.3g} m/s, bulk: p = {np.mean(pb):.4g} Pa, mu = {np.mean(mub):.3g}, I = {i_bulk:.3g}")
    assert i_target / 10 < i_bulk < i_target * 10
    assert np.all(np.isfinite(ds.I.values[bulk]))


# ------------------------------------------------------------------ CG edge cases


def test_heaviside_particle_exactly_on_bin_edges_conserves_mass_all_or_nothing():
    # heaviside w = 1, dz = 1/2: window k is [z_k - 1/2, z_k + 1/2], so every grid point is
    # also the edge of its two neighbours' windows. Dyadic heights on the grid (the grid starts
    # at z_min - 2 dz) put every particle exactly on two window edges, at round-off zero.
    z = np.array([1.0, 1.5, 3.0, 4.25, 5.0])
    L = (2.0, 1.0)
    A = L[0] * L[1]
    P = particle_table(z, m=np.array([1.0, 2.0, 3.0, 4.0, 5.0]))
    ds = profiles.coarse_grain(P, meta(L=L), kernel="heaviside", width_d=1.0, n_blocks=1)
    dz, h = ds.attrs["dz"], ds.attrs["window"]
    assert (dz, h) == (0.5, 1.0)
    rho = ds.rho.values
    assert abs(rho.sum() * A * dz - 15.0) < 1e-12 * 15.0
    assert ds.attrs["mass_error"] < 1e-15
    # one particle alone on an edge: all-or-nothing, never split 1/2-1/2 over the edge:
    # the window centred on it and exactly one neighbour hold m/(A h) each
    for zi in (3.0, 1.0):
        one = profiles.coarse_grain(particle_table([zi], m=2.0), meta(L=L), kernel="heaviside", width_d=1.0,
                                    n_blocks=1)
        r = one.rho.values
        nz = np.nonzero(r)[0]
        assert len(nz) == 2 and nz[1] == nz[0] + 1
        assert np.allclose(r[nz], 2.0 / (A * h), rtol=0, atol=1e-15)
        assert zi in one.z.values[nz]
        assert abs(r.sum() * A * dz - 2.0) < 1e-12
    # volume weighting on an edge is continuous: the exact sphere split 1/4, 1/2, 1/4 of the mass
    vol = profiles.coarse_grain(particle_table([3.0], m=2.0), meta(L=L), kernel="heaviside", width_d=1.0,
                                weighting="volume", n_blocks=1)
    k = int(np.argmin(np.abs(vol.z.values - 3.0)))
    assert np.allclose(vol.rho.values[k - 1:k + 2] * A * dz, [0.5, 1.0, 0.5], rtol=0, atol=1e-14)
    assert abs(vol.rho.values.sum() * A * dz - 2.0) < 1e-12


def test_heaviside_edge_convention_matches_numpy_twin():
    kern, dz = cg.make_kernel("heaviside", 1.0)
    kp = kern.params(dz)
    grid = cg.Grid(z0=0.0, dz=dz, nz=13)
    z, radius, vals, off = np.array([3.0]), np.array([0.5]), np.ones((1, 1)), np.array([0, 1])
    qn, qw = np.zeros(1), np.ones(1)
    got = cg.particle_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, off, z, radius, vals, qn, qw, False)
    w, c = twin.kernel_wc("heaviside", 1.0, kern.cutoff)
    want = twin.particle_sums(grid.z, "heaviside", w, c, kern.window, off, z, radius, vals, qn, qw, False)
    assert np.max(np.abs(got - want)) < 1e-12


@pytest.mark.parametrize("kernel", ["gaussian", "lucy", "heaviside"])
def test_single_particle_in_the_box(kernel):
    L = (2.0, 1.5)
    P = particle_table([3.0], m=2.0, v=[[0.5, -0.2, 0.1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = profiles.coarse_grain(P, meta(L=L), kernel=kernel, width_d=1.0, n_blocks=5)
    dz = ds.attrs["dz"]
    rho = ds.rho.values
    assert abs(rho.sum() * L[0] * L[1] * dz - 2.0) < 1e-12 * 2.0
    assert ds.attrs["n_snapshots"] == 1 and ds.attrs["n_blocks"] == 1
    empty = rho == 0
    assert empty.any() and (~empty).any()
    for name in ["vx", "vy", "vz", "mu", "I", "T", "d_mean", "gamma_dot"]:
        assert np.all(np.isnan(ds[name].values[empty])), name
    for name in ds.data_vars:
        assert not np.isinf(ds[name].values).any(), name
    # where the grain is: its velocity, and no stress (one grain: no contact, no fluctuation)
    # up to round-off. p is then +-1e-18 (the kinetic k - rho V V), and mu = tau/p is NaN where
    # p <= 0 and 0 where p is a positive round-off: finite either way (no inf, no warning)
    core = rho > 1e-6 * rho.max()
    assert np.allclose(ds.vx.values[core], 0.5, rtol=0, atol=1e-12)
    assert np.all(np.abs(ds.p.values[core]) < 1e-12)
    assert np.all(np.abs(ds.tau.values[core]) < 1e-12)
    assert np.isnan(ds.vx_sem.values).all()  # one snapshot: no block SEM


def _dump_frame(step, z, frozen):
    cols = ("id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz c_sa[1] c_sa[2] c_sa[3] c_sa[4] "
            "c_sa[5] c_sa[6] i_frozen")
    out = [f"ITEM: TIME\n{step * 1e-5:.9g}\nITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(z)}\n"
           "ITEM: BOX BOUNDS pp pp fm\n0 0.004\n0 0.004\n0 0.01\n", f"ITEM: ATOMS {cols}\n"]
    for i, (zz, fr) in enumerate(zip(z, frozen)):
        vx = 0.0 if fr else 20.0 * zz
        out.append(f"{i + 1} {3 if fr else 1} {0.001 * (i % 4):.9g} 0.0005 {zz:.9g} {vx:.9g} 0 0 0 0 0 0.001 "
                   f"1.309e-06 0 0 0 -1e-09 -1e-09 -2e-09 0 1e-10 0 {int(fr)}\n")
    return "".join(out)


def test_snapshot_without_flowing_grains_in_the_middle_of_a_parquet(tmp_path):
    z = np.linspace(0.0005, 0.006, 12)
    frozen = z < 0.0015
    text = (_dump_frame(0, z, frozen) + _dump_frame(10, z[frozen], frozen[frozen]) + _dump_frame(20, z, frozen))
    (tmp_path / "p.dump").write_text(text)
    pq = tmp_path / "p.parquet"
    summary = parse.parse_particles(tmp_path / "p.dump", pq, metadata={"gravity": [0, 0, 0], "rho_p": 2500.0},
                                    frozen_types=[3])
    assert summary["n_frames"] == 3
    df, m = profiles.read_particles(pq)
    assert df.groupby("step").size().to_dict() == {0: 12, 10: 2, 20: 12}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = profiles.coarse_grain(df, m, kernel="gaussian", width_d=1.0, n_blocks=3)
    assert ds.attrs["n_snapshots"] == 3
    # the empty snapshot counts: the time-averaged mass is 2/3 of a full snapshot's
    area = 0.004 * 0.004
    m_full = 1.309e-6 * (~frozen).sum()
    assert abs(ds.rho.values.sum() * area * ds.attrs["dz"] - 2 * m_full / 3) < 1e-12 * m_full
    assert np.isfinite(ds.attrs["mass_error"]) and ds.attrs["mass_error"] < 1e-12
    ok = ds.rho.values > 0
    assert np.all(np.isfinite(ds.vx.values[ok]))
