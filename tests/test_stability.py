"""Hard cases: energy conservation without dissipation, stiff and polydisperse stability, lost atoms."""
from __future__ import annotations

import math

import numpy as np
import pytest

from granflow.config.sweep import collision_time, expand
from granflow.lammps.render import render
from granflow.lammps.simulate import SimulationError, run_case

from conftest import tiny_config

pytestmark = pytest.mark.lammps

ELASTIC_GAS = """
units           si
atom_style      sphere
atom_modify     map array
boundary        p p p
newton          off
comm_modify     vel yes
region          box block 0 {L} 0 {L} 0 {L} units box
create_box      1 box
lattice         sc {a}
create_atoms    1 box
set             group all diameter {d}
set             group all density {rho}
velocity        all create 1.0 {seed} dist gaussian mom yes rot no
velocity        all scale 1.0
pair_style      gran/hooke/history {kn} 0.0 0.0 0.0 0.0 0
pair_coeff      * *
neighbor        {skin} bin
neigh_modify    delay 0 every 1 check yes
timestep        {dt}
fix             integrate all nve/sphere
compute         ke all ke
compute         dist all pair/local dist
thermo_style    custom step time c_ke
thermo_modify   format float %.15g
thermo          {every}
dump            pairs all local {every} pairs.dump c_dist
dump_modify     pairs format float %.17g
run             {steps}
"""


def _energy_drift(tmp_path, steps_per_collision: float, n_tc: float = 1000.0) -> float:
    """max |E(t) - E(0)| / E(0) for an elastic frictionless gas; E = KE + sum kn delta^2 / 2."""
    d, rho, kn = 1e-3, 2500.0, 200.0
    m = rho * math.pi * d**3 / 6
    t_c = collision_time(kn, m / 2, 0.0)
    dt = t_c / steps_per_collision
    steps = int(n_tc * t_c / dt)
    every = max(1, steps // 40)
    a = 1.25 * d  # phi ~ 0.27: many collisions, no initial overlap
    L = 6 * a
    folder = tmp_path / f"spc{steps_per_collision:g}"
    folder.mkdir()
    text = ELASTIC_GAS.format(L=L, a=a, d=d, rho=rho, seed=4321, kn=kn, skin=0.2 * d, dt=dt,
                              every=every, steps=steps)
    # 'velocity ... create 1.0' sets a temperature of 1 K for 1e-6 kg grains: ~1e-9 m/s.
    # scale to a speed that gives collisions every few t_c: v ~ 0.1 m/s
    text = text.replace("velocity        all scale 1.0",
                        f"velocity        all scale {m * 0.1**2 / 1.380649e-23 / 3:.6g}")
    (folder / "in.lmp").write_text(text)
    from granflow.lammps import runner as lammps
    rc, log, _, _ = lammps.launch(lammps.command(1), folder, "log.lammps")
    assert lammps.failure_cause(log, rc, done_marker="Total wall time") is None, log[-2000:]
    ke = _thermo_ke(log)
    pe = _pair_energy(folder / "pairs.dump", d, kn)
    n = min(len(ke), len(pe))
    energy = ke[:n] + pe[:n]
    return float(np.max(np.abs(energy - energy[0])) / energy[0])


def _thermo_ke(log: str) -> np.ndarray:
    rows, on = [], False
    for line in log.splitlines():
        if line.strip().startswith("Step Time c_ke"):
            on = True
            continue
        if line.startswith("Loop time"):
            on = False
        if on:
            rows.append(float(line.split()[2]))
    return np.array(rows)


def _pair_energy(path, d: float, kn: float) -> np.ndarray:
    out, lines, i = [], open(path).read().splitlines(), 0
    while i < len(lines):
        if lines[i].startswith("ITEM: NUMBER OF ENTRIES"):
            n = int(lines[i + 1])
            dist = np.array([float(x) for x in lines[i + 7:i + 7 + n]]) if n else np.zeros(0)
            delta = np.clip(d - dist, 0.0, None)
            out.append(0.5 * kn * np.sum(delta**2))
            i += 7 + n
        else:
            i += 1
    return np.array(out)


def test_elastic_gas_conserves_energy_and_error_scales_as_dt2(tmp_path, lmp_available):
    drift = {spc: _energy_drift(tmp_path, spc) for spc in (25, 50, 100)}
    print("energy drift over 1000 t_c:", drift)
    assert drift[50] < 1e-3
    order = math.log(drift[25] / drift[100]) / math.log(4.0)
    print(f"observed order in dt: {order:.2f}")
    assert 1.5 < order < 2.6


def _run_tiny(case, tmp_path):
    folder = tmp_path / case.name.replace("/", "_")
    folder.mkdir()
    (folder / "in.lmp").write_text(render(case))
    summary, thermo = run_case(folder, case_name=case.name, ranks=1,
                               n_particles=case.derived["n_particles"], outputs=["particles.bin"])
    return summary, thermo


def test_stiff_kappa_1e6_runs_stable(tmp_path, lmp_available):
    cfg = tiny_config(kappa=1e6, t_prepare=0.002, t_steady=0.0005, t_sample=0.0005)
    case = [c for c in expand(cfg) if c.study == "gravity_shear"][0]
    assert case.derived["kappa"] == pytest.approx(1e6)
    summary, thermo = _run_tiny(case, tmp_path)
    assert thermo["overlap_max_d"].max() < 1e-3  # ~ 1/kappa times the force-chain factor
    assert np.isfinite(thermo["ke_flow"]).all()


def test_size_ratio_3_runs_stable_lightest_pair_sets_dt(tmp_path, lmp_available):
    cfg = tiny_config(lx_d=9, ly_d=9, h_d=9, kappa=2e4, t_prepare=0.01)
    study = [s for s in cfg["studies"] if s["flow"] == "bidisperse_shear"][0]
    study["base"].update(size_ratio=3.0, fraction_large=0.2)
    case = [c for c in expand(cfg) if c.study == "bidisperse"][0]
    dv = case.derived
    m = case.parameters["rho_p"] * math.pi * case.parameters["d"] ** 3 / 6
    assert dv["m_eff"] == pytest.approx(m / 2)  # the small-small pair
    assert dv["dt"] == pytest.approx(dv["t_c"] / 25)
    summary, thermo = _run_tiny(case, tmp_path)
    assert thermo["overlap_max_d"].max() < 0.05
    assert (thermo["atoms"] == dv["n_particles"]).all()


def test_lost_atoms_give_a_clear_error(tmp_path, lmp_available):
    case = [c for c in expand(tiny_config()) if c.study == "chute"][0]
    text = render(case).replace(
        "# ---- phase 1: prepare",
        "velocity        flow set NULL NULL -50.0 units box\n# ---- phase 1: prepare")
    folder = tmp_path / "lost"
    folder.mkdir()
    (folder / "in.lmp").write_text(text)
    with pytest.raises(SimulationError) as info:
        run_case(folder, case_name=case.name, ranks=1,
                 n_particles=case.derived["n_particles"], outputs=["particles.bin"])
    first = str(info.value).splitlines()[0]
    assert first.startswith(f"case {case.name}: ")
    assert "Lost atoms" in first or "unstable" in first or "overlap" in first
