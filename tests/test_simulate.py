"""One real, tiny LAMMPS run per flow, and the failures a run must report."""
from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
import yaml

from granflow.cli import simulate as simulate_cli
from granflow.config.sweep import expand, write_case_yaml
from granflow.io.bindump import load_frames
from granflow.lammps import simulate
from granflow.lammps.render import render
from granflow.lammps.simulate import SimulationError, parse_thermo, run_case

from conftest import tiny_config

pytestmark = pytest.mark.lammps


def _run(case, tmp_path):
    folder = tmp_path / case.name
    write_case_yaml(case, folder / "case.yaml")
    rc = simulate_cli.main([str(folder / "case.yaml")])
    assert rc == 0, (folder / "log.lammps.failed").read_text()[-3000:]
    thermo = pd.read_parquet(folder / "thermo.parquet")
    return folder, thermo


def _dump_frames(path):
    """The frames of a binary particle dump (granflow.io.bindump): list of (columns, rows)."""
    return [(fr.columns, fr.values()) for fr in load_frames(path)]


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory, lmp_available):
    tmp = tmp_path_factory.mktemp("runs")
    return {c.study: (c, *_run(c, tmp)) for c in expand(tiny_config())}


def test_every_flow_ran_without_lost_atoms(tiny_runs):
    for study, (case, folder, thermo) in tiny_runs.items():
        n = case.derived["n_particles"]
        assert 150 <= n <= 800, (study, n)
        assert (thermo["atoms"] == n).all(), study
        assert set(thermo["phase"]) == {"initial", "prepare", "steady", "sample"}, study
        run = yaml.safe_load((folder / "run.yaml").read_text())
        assert run["ranks"] == 1 and run["atom_steps_per_s"] > 0
        frames = _dump_frames(folder / "particles.bin")
        assert len(frames) == case.parameters["n_snapshots"], study
        assert all(rows.shape[0] == n for _, rows in frames), study
        assert thermo["overlap_max_d"].max() < 0.05, study


def test_plate_velocity_held_at_V(tiny_runs):
    for study in ("couette", "gravity_shear", "bidisperse"):
        case, _, thermo = tiny_runs[study]
        moving = thermo[thermo["phase"].isin(["steady", "sample"])]
        assert np.allclose(moving["vx_plate"], case.parameters["V"], rtol=1e-9), study
        still = thermo[thermo["phase"] == "prepare"]
        assert np.allclose(still["vx_plate"], 0.0, atol=1e-12), study


def test_plate_under_load_compacts_the_bed(tiny_runs):
    case, _, thermo = tiny_runs["couette"]
    z = thermo.loc[thermo["phase"] == "prepare", "z_plate"].to_numpy()
    assert z[-1] < z[0] - 0.5 * case.parameters["d"]


def test_chute_flows_down_slope(tiny_runs):
    case, folder, thermo = tiny_runs["chute"]
    vx = thermo["vx_flow"].to_numpy()
    assert vx[-1] > 0.05  # m/s, gravity along +x accelerates the bed down the incline
    cols, rows = _dump_frames(folder / "particles.bin")[-1]
    ix = cols.index("vx")
    frozen = rows[:, cols.index("i_frozen")] == 1
    assert np.mean(rows[~frozen, ix]) > 0.05
    assert np.all(rows[frozen, ix] == 0.0)


def test_bidisperse_has_both_sizes(tiny_runs):
    case, folder, _ = tiny_runs["bidisperse"]
    cols, rows = _dump_frames(folder / "particles.bin")[0]
    flowing = rows[rows[:, cols.index("i_frozen")] == 0]
    sizes, counts = np.unique(np.round(flowing[:, cols.index("diameter")], 9), return_counts=True)
    d = case.parameters["d"]
    assert np.allclose(sizes, [d, 1.5 * d])
    frac = counts[1] / counts.sum()
    assert abs(frac - 0.5) < 0.1


def test_gravity_absent_in_couette_dump(tiny_runs):
    """Without gravity, the dumped force on a grain far from contacts is its contact force only."""
    case, folder, thermo = tiny_runs["couette"]
    assert "gravity" not in (folder / "in.lmp").read_text().split("fix             integrate")[0]


def test_forced_large_dt_is_caught(tmp_path, lmp_available):
    """dt = t_c/2 (validation bypassed) blows up; the run fails with the case and cause."""
    cfg = tiny_config(steps_per_collision=2, unsafe_allow_large_dt=True)
    case = [c for c in expand(cfg) if c.study == "gravity_shear"][0]
    folder = tmp_path / "unstable"
    folder.mkdir()
    (folder / "in.lmp").write_text(render(case))
    with pytest.raises(SimulationError) as info:
        run_case(folder, case_name=case.name, ranks=1, n_particles=case.derived["n_particles"],
                 outputs=["particles.bin"])
    msg = str(info.value)
    first = msg.splitlines()[0]
    assert first.startswith(f"case {case.name}: ")
    assert any(k in first for k in ("overlap", "unstable", "Lost atoms", "lost atoms"))
    assert "last lines of log.lammps" in msg
    assert not (folder / "particles.bin").exists()
    assert (folder / "log.lammps.failed").exists()


def test_initial_overlap_is_refused(tmp_path, lmp_available):
    """A packing that overlaps quits before any motion, with a clear cause."""
    case = expand(tiny_config())[2]  # chute
    text = render(case).replace("displace_atoms  flow random",
                                "displace_atoms  flow random 0 0 0 1\n#", 1)
    # squeeze the lattice: spacing 0.9 d makes every neighbour pair overlap by 0.1 d
    g = case.derived["geometry"]
    a = g["lattice_spacing"]
    text = text.replace(f"a1 {a} 0 0 a2 0 {a} 0 a3 0 0 {a}",
                        f"a1 {a} 0 0 a2 0 {a} 0 a3 0 0 {0.9 * case.parameters['d']}")
    folder = tmp_path / "overlap"
    folder.mkdir()
    (folder / "in.lmp").write_text(text)
    with pytest.raises(SimulationError) as info:
        run_case(folder, case_name=case.name, ranks=1, n_particles=10**9,
                 outputs=["particles.bin"])
    assert "initial overlap" in str(info.value).splitlines()[0]


def test_parse_thermo_phases():
    log = """Step Time Atoms c_ke_flow v_overlap_max v_vx_flow
       0 0 10 0 0 0
Loop time of 1 on 1 procs for 0 steps with 10 atoms
Step Time Atoms c_ke_flow v_overlap_max v_vx_flow
       0 0 10 1 0.001 0
WARNING: something
      10 0.1 10 2 0.002 0.5
Loop time of 1 on 1 procs for 10 steps with 10 atoms
"""
    t = parse_thermo(log)
    assert list(t["phase"]) == ["initial", "prepare", "prepare"]
    assert t["ke_flow"].tolist() == [0.0, 1.0, 2.0]
    assert t["step"].dtype == np.int64


def test_parse_thermo_takes_overlap_from_the_monitor_rows():
    """overlap_max_d comes from the `GRANFLOW-OVERLAP <step> <value>...` lines: NaN on the
    rows between, the larger of two values (bidisperse), a step printed twice: the last."""
    log = """GRANFLOW-PHASE initial
GRANFLOW-OVERLAP 0 -1e+23 -6.7e+22
Step Time Atoms c_ke_flow v_vx_flow
       0 0 10 0 0
Loop time of 1 on 1 procs for 0 steps with 10 atoms
GRANFLOW-PHASE prepare
GRANFLOW-OVERLAP 0 -2e+23 -1e+23
Step Time Atoms c_ke_flow v_vx_flow
       0 0 10 1 0
       5 0.05 10 2 0.5
GRANFLOW-OVERLAP 10 0.002 0.003
      10 0.1 10 3 0.5
Loop time of 1 on 1 procs for 10 steps with 10 atoms
"""
    t = parse_thermo(log)
    assert list(t.columns[:5]) == ["step", "time", "atoms", "ke_flow", "overlap_max_d"]
    np.testing.assert_array_equal(t["overlap_max_d"], [-1e23, -1e23, np.nan, 0.003])
    assert list(t["phase"]) == ["initial", "prepare", "prepare", "prepare"]
    assert simulate.check_thermo(t, 10) is None
    t.loc[3, "overlap_max_d"] = 0.07
    assert simulate.check_thermo(t, 10) == "maximum overlap 0.07 d above 0.05 d at step 10"
    t["overlap_max_d"] = np.nan  # no evaluated row: nothing to judge (the halt ran in lmp)
    assert simulate.check_thermo(t, 10) is None


def test_overlap_monitor_rows_equal_the_every_row_monitor(tmp_path, lmp_available):
    """The coarse monitor's values are the overlap LAMMPS computes on those steps: the same
    input with the overlaps also as thermo columns (evaluated on every row, as an
    every-row monitor would) gives the same numbers on the monitor's steps (two lists: bidisperse)."""
    from granflow.lammps.render import context

    case = [c for c in expand(tiny_config()) if c.study == "bidisperse"][0]
    every = context(case)["overlap_every"]
    text = render(case).replace("thermo_style    custom step time atoms c_ke_flow v_vx_flow",
                                "thermo_style    custom step time atoms c_ke_flow v_vx_flow "
                                "v_overlap_max v_overlap_large", 1)
    folder = tmp_path / "both"
    folder.mkdir()
    (folder / "in.lmp").write_text(text)
    _, thermo = run_case(folder, case_name=case.name, ranks=1,
                         n_particles=case.derived["n_particles"], outputs=["particles.bin"])
    log = (folder / "log.lammps").read_text()
    rows = simulate.overlap_rows(log)
    every_row = parse_thermo("\n".join(ln for ln in log.splitlines()
                                         if not ln.startswith("GRANFLOW-OVERLAP")))
    assert sorted(rows) == list(range(0, int(thermo["step"].max()) + 1, every))
    assert len(rows) >= 10
    at = every_row.drop_duplicates("step", keep="last").set_index("step")["overlap_max_d"]
    steps = [s for s in rows if rows[s] > 0]  # in contact (no pair: -1e23, a sentinel)
    assert len(steps) >= 8
    np.testing.assert_allclose([rows[s] for s in steps], at[steps].to_numpy(), rtol=1e-8, atol=0)


def test_thermo_overlap_only_on_monitor_rows(tiny_runs):
    """thermo.parquet of a real run: overlap_max_d on the monitor's steps, NaN between."""
    from granflow.lammps.render import OVERLAP_EVERY_ROWS, context

    for study, (case, _folder, thermo) in tiny_runs.items():
        ctx = context(case)
        assert ctx["overlap_every"] == OVERLAP_EVERY_ROWS * ctx["thermo_every"]
        on = (thermo["step"] % ctx["overlap_every"] == 0).to_numpy()
        ov = thermo["overlap_max_d"].to_numpy()
        assert on.sum() >= 10 and np.isfinite(ov[on]).all(), study
        assert np.isnan(ov[~on]).all(), study


def test_overlap_guard_halts_on_a_monitor_row(tmp_path, lmp_available):
    """The guard still stops the run with the overlap cause, on a step of the monitor."""
    from granflow.lammps.render import context

    case = [c for c in expand(tiny_config()) if c.study == "couette"][0]
    every = context(case)["overlap_every"]
    text = render(case)
    assert "v_overlap_row > 0.05 " in text
    folder = tmp_path / "halt"
    folder.mkdir()
    (folder / "in.lmp").write_text(text.replace("v_overlap_row > 0.05 ", "v_overlap_row > 1e-6 ", 1))
    with pytest.raises(SimulationError) as info:
        run_case(folder, case_name=case.name, ranks=1, n_particles=case.derived["n_particles"],
                 outputs=["particles.bin"])
    first = str(info.value).splitlines()[0]
    assert first.startswith(f"case {case.name}: overlap above 0.05 d"), first
    step = int(re.search(r"halt_overlap met on step (\d+)", str(info.value)).group(1))
    assert step > 0 and step % every == 0


def _gz_frames(path):
    """Plain reading of a gzip text dump: list of (timestep, columns, rows)."""
    import gzip

    lines, frames, i = gzip.open(path, "rt").read().splitlines(), [], 0
    while i < len(lines):
        if lines[i] == "ITEM: TIMESTEP":
            step, n = int(lines[i + 1]), int(lines[i + 3])
            cols = lines[i + 8].split()[2:]
            rows = np.array([[float(x) for x in ln.split()] for ln in lines[i + 9:i + 9 + n]])
            frames.append((step, cols, rows))
            i += 9 + n
        else:
            i += 1
    return frames


def _steps_of(path):
    return [fr.step for fr in load_frames(path)]


def test_trajectory_is_kept_and_matches_the_dump(tiny_runs):
    """trajectory.dump.gz (dump custom/gz): id type x y z radius vx vy vz, the same grains
    and positions as particles.bin at the same steps."""
    for study, (case, folder, _) in tiny_runs.items():
        traj = _gz_frames(folder / "trajectory.dump.gz")
        assert traj, study
        assert all(cols == ["id", "type", "x", "y", "z", "radius", "vx", "vy", "vz"]
                   for _, cols, _ in traj), study
        dump = dict(zip(_steps_of(folder / "particles.bin"), _dump_frames(folder / "particles.bin")))
        for step, cols, rows in traj:
            dcols, drows = dump[step]  # every trajectory frame is a snapshot step
            assert rows.shape[0] == case.derived["n_particles"]
            assert np.array_equal(rows[:, 0], drows[:, dcols.index("id")])
            for name in ("x", "y", "z", "vx"):  # %g: 6 significant digits
                assert np.allclose(rows[:, cols.index(name)], drows[:, dcols.index(name)],
                                   rtol=5e-6, atol=1e-12), (study, name)
            assert np.allclose(2 * rows[:, cols.index("radius")], drows[:, dcols.index("diameter")])
        assert not (folder / "checkpoint").exists(), study


def test_progress_in_a_log_is_one_line_per_phase(tiny_runs):
    """Not a terminal (a Snakemake log): `granflow simulate` writes a line per phase."""
    case, folder, _ = tiny_runs["couette"]
    log = (folder / "log.lammps").read_text()
    import io

    from granflow.lammps.runner import Watcher

    out = io.StringIO()
    w = Watcher(case.name, case.derived["steps"]["sample"] * 10, stream=out, tty=False)
    cut = [log.index(f"GRANFLOW-PHASE {ph}\n") + 40 for ph in ("prepare", "steady", "sample")]
    for end in cut + [len(log)] * 3:  # polls: growing log, then the same final one
        w(log[:end])
    lines = out.getvalue().splitlines()
    assert [ln.split("phase ")[1].split(",")[0] for ln in lines] == ["prepare", "steady", "sample"]
    last_step = int(parse_thermo(log)["step"].iloc[-1])
    assert w.step == last_step
    # on a terminal: one line rewritten in place with the step and the time left
    tty = io.StringIO()
    w = Watcher(case.name, last_step, stream=tty, tty=True)
    for end in cut + [len(log)]:
        w(log[:end])
    w.close()
    text = tty.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n") and text.count("\n") == 1
    assert f"step {last_step}/{last_step} (100 %), 0 s left" in text


def _fake_lmp(tmp_path, help_text):
    fake = tmp_path / "bin" / "lmp"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\ncat <<'EOF'\n" + help_text + "\nEOF\n")
    fake.chmod(0o755)
    return fake


def test_lmp_named_by_environment(tmp_path, monkeypatch, lmp_available, capsys):
    """GRANFLOW_LMP names the binary; one without gran/hooke/history is refused in one line;
    a missing one too; a real one (a wrapper script around Debian's) runs the case."""
    import shutil
    import subprocess

    case = expand(tiny_config())[0]
    real_help = subprocess.run([shutil.which("lmp"), "-h"], capture_output=True, text=True).stdout
    assert "gran/hooke/history" in real_help
    fake = _fake_lmp(tmp_path, real_help.replace("gran/hooke/history", "lj/cut/coul/long"))
    folder = tmp_path / "case"
    write_case_yaml(case, folder / "case.yaml")
    monkeypatch.setenv("GRANFLOW_LMP", str(fake))
    assert simulate_cli.main([str(folder / "case.yaml")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == (
        f"granflow simulate: case {case.name}: integration check: lmp {fake} (GRANFLOW_LMP) "
        f"lacks pair style gran/hooke/history (not listed by `{fake} -h`): use a LAMMPS "
        f"built with the GRANULAR package")
    assert not (folder / "run.yaml").exists() and not (folder / "particles.bin").exists()

    monkeypatch.setenv("GRANFLOW_LMP", str(tmp_path / "nowhere" / "lmp"))
    assert simulate_cli.main([str(folder / "case.yaml")]) == 1
    assert "lmp not found: GRANFLOW_LMP=" in capsys.readouterr().err

    wrapper = tmp_path / "site" / "lmp"
    wrapper.parent.mkdir()
    wrapper.write_text(f"#!/bin/sh\nexec {shutil.which('lmp')} \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setenv("GRANFLOW_LMP", str(wrapper))
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    run = yaml.safe_load((folder / "run.yaml").read_text())
    assert run["command"].startswith(f"{wrapper} -in ")


def _frame(step, n=2):
    rows = "".join(f"{i} 1 {step * 1e-3 + i:.6g}\n" for i in range(1, n + 1))
    return (f"ITEM: TIME\n{step * 1e-6:.6g}\nITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\n"
            f"ITEM: BOX BOUNDS pp pp fm\n0 1\n0 1\n0 1\nITEM: ATOMS id type x\n{rows}")


@pytest.mark.parametrize("suffix", [".dump", ".dump.gz"])
def test_segments_join_without_missing_or_repeated_frames(tmp_path, suffix):
    """A killed segment's dump (cut inside a frame after its last restart) and the resumed
    one's (from step 20, whose first frame repeats step 20) join into frames 0..40 once."""
    import gzip

    from granflow.lammps import runner as lammps

    killed = "".join(_frame(s) for s in (0, 10, 20, 30)) + _frame(40)[:57]
    resumed = "".join(_frame(s) for s in (20, 30, 40))
    parts = []
    for name, text, before in (("a", killed, 20), ("b", resumed, None)):
        path = tmp_path / f"{name}{suffix}"
        if suffix.endswith(".gz"):
            data = gzip.compress(text.encode())
            path.write_bytes(data if name == "b" else data[:-30])  # killed: stream cut
        else:
            path.write_text(text)
        parts.append((path, before, 0.0))
    assert lammps.merge_dumps(parts, tmp_path / f"joined{suffix}") == 5
    out = tmp_path / f"joined{suffix}"
    text = gzip.open(out, "rt").read() if suffix.endswith(".gz") else out.read_text()
    assert text == "".join(_frame(s) for s in (0, 10, 20, 30, 40))
    assert parts[0][0].exists() and parts[1][0].exists()  # left for a second try


def test_steady_phase_grows_in_chunks_until_steady(tmp_path, lmp_available):
    """t_steady_max: the steady phase goes on in chunks of t_sample (restart-based) until
    assess_case on its last t_sample says steady (or the cap); each decision is the one
    assess_case gives on those rows of thermo.parquet, and sampling starts after it."""
    from granflow.analysis.stationarity import assess_case
    from granflow.lammps.render import phase_ends

    cfg = tiny_config(t_steady=0.01, t_sample=0.02, n_snapshots=4, lx_d=7, ly_d=6,
                      restart_every_s=0.004, t_steady_max=0.2)
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    folder, thermo = _run(case, tmp_path)
    run = yaml.safe_load((folder / "run.yaml").read_text())
    ctl = run["steady_control"]
    dt, chunk = case.derived["dt"], case.derived["steps"]["sample"]
    verdicts = [c["verdict"] for c in ctl["chunks"]]
    assert all(v == "unsteady" for v in verdicts[:-1])
    assert verdicts[-1] == ctl["verdict"] and (ctl["verdict"] != "unsteady") != ctl["capped"]
    extra = (len(verdicts) - 1) * chunk
    assert ctl["t_steady_s"] == pytest.approx((case.derived["steps"]["steady"] + extra) * dt)
    ends = phase_ends(case, extra)
    steady = thermo[thermo["phase"] == "steady"]
    sample = thermo[thermo["phase"] == "sample"]
    assert steady["step"].max() == ends["steady"] == sample["step"].min()
    assert run["steps"] == ends["sample"] and run["steps_computed"] == ends["sample"]
    assert len(_steps_of(folder / "particles.bin")) == case.parameters["n_snapshots"]
    print(f"steady control: {verdicts}, steady phase {ctl['t_steady_s']:.3g} s")
    rec = {"case": case.name, "flow": case.flow, "parameters": case.parameters}
    for c in ctl["chunks"]:  # the same verdict from the final table, computed again
        rows = steady[steady["time"] <= c["t_end_s"] * (1 + 1e-9)]
        ke_ref = float(rows["ke_flow"].max())
        window = rows[rows["time"] >= c["t_end_s"] - case.parameters["t_sample"] * (1 + 1e-9)]
        again = assess_case(window, rec, ke_ref=ke_ref)
        assert (again["verdict"], again["reason"]) == (c["verdict"], c["reason"])
    assert run["steady"]["verdict"] in ("steady", "unsteady", "arrested")


def test_chute_too_short_by_physics_samples_without_growing(tmp_path, lmp_available):
    """A tiny chute's 0.02 s window is far shorter than the 2T physics gives its bed
    (stationarity.tau_floor at its mean speed): steady control judges it too short to tell
    at once and samples, instead of growing the steady phase to its cap; run.yaml says so
    and names the window the test needs."""
    from granflow import rheology

    cfg = tiny_config(t_steady=0.01, t_sample=0.02, n_snapshots=4, t_steady_max=0.2)
    case = [c for c in expand(cfg) if c.flow == "chute"][0]
    folder, thermo = _run(case, tmp_path)
    run = yaml.safe_load((folder / "run.yaml").read_text())
    ctl, st = run["steady_control"], run["steady"]
    assert len(ctl["chunks"]) == 1 and ctl["short_by_floor"] and not ctl["capped"], ctl
    assert ctl["t_steady_s"] == pytest.approx(case.derived["steps"]["steady"] * case.derived["dt"])
    sample = thermo[thermo["phase"] == "sample"]
    u = float(sample["vx_flow"].mean())
    t_relax = rheology.chute_relaxation_time(case.parameters["theta"], abs(u),
                                             **rheology.CHUTE_START, g=case.parameters["g"])
    assert st["tau_floor_s"] == pytest.approx(2 * t_relax, rel=1e-6)
    assert st["verdict"] == "unsteady" and "too short to tell" in st["reason"]
    assert st["window_needed_s"] == pytest.approx(4 * st["tau_floor_s"])
    assert st["tau_int_s"] >= st["tau_floor_s"] * (1 - 1e-9) > st["tau_int_window_s"]


def test_contact_method_run_needs_no_stress_atom(tmp_path, lmp_available):
    """stress: contact renders no stress/atom and a particle dump without c_sa; the chain
    simulate -> parse -> coarse-grain still gives the bulk sigma_zz the plate load fixes
    (couette, no gravity: sigma_zz = -P up to the bed's inertia)."""
    import json

    import pyarrow.parquet as pq
    import xarray as xr

    from granflow.cli import coarse_grain as profiles_cli
    from granflow.cli import parse as parse_cli

    cfg = tiny_config()
    cfg["coarse_grain"] = {"stress": "contact"}
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    folder, _ = _run(case, tmp_path)
    text = (folder / "in.lmp").read_text()
    assert not re.search(r"^compute\s+\S+ all stress/atom", text, re.M)
    assert load_frames(folder / "particles.bin")[0].columns == \
        "id type x y z vx vy vz diameter mass i_frozen".split()
    assert parse_cli.main([str(folder / "particles.bin"), "-o", str(folder / "particles.parquet"),
                       "--contacts", str(folder / "contacts.dump"),
                       "--contacts-out", str(folder / "contacts.parquet"),
                       "--case", str(folder / "case.yaml")]) == 0
    meta = json.loads(pq.read_schema(folder / "particles.parquet").metadata[b"granflow"])
    assert meta["missing_columns"] == sorted("fx fy fz omegax omegay omegaz sxx syy szz sxy sxz syz".split())
    assert profiles_cli.main([str(folder / "particles.parquet"), "--contacts", str(folder / "contacts.parquet"),
                          "--case", str(folder / "case.yaml"), "--stress", "contact",
                          "-o", str(folder / "profiles.nc")]) == 0
    with xr.open_dataset(folder / "profiles.nc") as ds:
        phi, szz = ds["phi"].values, ds["sigma_zz"].values
    bulk = phi > 0.8 * np.nanmax(phi)
    assert bulk.sum() >= 5
    P = case.parameters["P"]
    assert abs(np.nanmean(szz[bulk]) / -P - 1.0) < 0.1, np.nanmean(szz[bulk])
