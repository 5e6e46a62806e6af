"""LAMMPS on 2 MPI ranks, and a run killed mid-phase and resumed from its restart file,
give the same profiles, within statistical error, as one uninterrupted run on 1 rank."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from granflow.cg import profiles
from granflow.cli import parse as parse_cli
from granflow.cli import simulate as simulate_cli
from granflow.config.sweep import expand, write_case_yaml
from granflow.io.bindump import load_frames
from granflow.lammps import runner as lammps
from granflow.lammps import simulate
from granflow.lammps.render import phase_ends, restart_every

from conftest import tiny_config

pytestmark = pytest.mark.lammps

SRC = Path(__file__).resolve().parents[1] / "src"


def _case(ranks: int = 1, **overrides):
    cfg = tiny_config(**{"ranks": ranks, "t_steady": 0.04, "t_sample": 0.06, "n_snapshots": 12,
                         "lx_d": 7, "ly_d": 6, **overrides})
    return [c for c in expand(cfg) if c.study == "couette"][0]


def _profiles(folder: Path):
    assert parse_cli.main([str(folder / "particles.bin"), "-o", str(folder / "particles.parquet"),
                       "--case", str(folder / "case.yaml")]) == 0
    particles, meta = profiles.read_particles(folder / "particles.parquet")
    return profiles.coarse_grain(particles, meta, kernel="gaussian", width_d=1.0, n_blocks=4)


def _run(tmp_path, ranks: int, name: str | None = None, **overrides):
    case = _case(ranks, **overrides)
    folder = tmp_path / (name or f"np{ranks}")
    write_case_yaml(case, folder / "case.yaml")
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    run = yaml.safe_load((folder / "run.yaml").read_text())
    return case, _profiles(folder), run, (folder / "log.lammps").read_text()


def _bulk(ds, d):
    phi = ds["phi"].values
    dense = np.where(phi > 0.8 * np.nanmax(phi))[0]
    lo, hi = dense[0], dense[-1]
    margin = int(np.ceil(1.5 * d / float(ds.attrs["dz"]))) if "dz" in ds.attrs else 3
    return slice(lo + margin, hi - margin + 1)


def _assert_same_within_noise(case, one, two):
    d, P = case.parameters["d"], case.parameters["P"]
    for name in ("sigma_zz", "vx", "phi"):
        a, b = (ds[name].values[_bulk(ds, d)] for ds in (one, two))
        sa, sb = (ds[f"{name}_sem"].values[_bulk(ds, d)] for ds in (one, two))
        n = min(len(a), len(b))
        diff = np.mean(a[:n]) - np.mean(b[:n])
        sem = np.sqrt(np.mean(sa[:n]) ** 2 + np.mean(sb[:n]) ** 2)
        print(f"{name}: first {np.mean(a[:n]):.4g}, second {np.mean(b[:n]):.4g}, "
              f"difference {diff:.3g}, combined SEM {sem:.3g}")
        scale = {"sigma_zz": P, "vx": case.parameters["V"], "phi": 0.6}[name]
        assert abs(diff) < 4 * sem + 0.02 * scale, name
    # and both carry the imposed normal stress through the bulk (no gravity: uniform)
    for ds in (one, two):
        szz = ds["sigma_zz"].values[_bulk(ds, d)]
        assert np.mean(szz) == pytest.approx(-P, rel=0.15)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, lmp_available):
    tmp = tmp_path_factory.mktemp("mpi")
    case, ds, run, log = _run(tmp, 1, restart_every_s=0.004)
    return case, ds, run, log, tmp / "np1"


def test_two_ranks_match_one_rank(tmp_path, uninterrupted):
    case, one, run1, log1, _ = uninterrupted
    _, two, run2, log2 = _run(tmp_path, 2, restart_every_s=0.004)
    assert run1["ranks"] == 1 and run2["ranks"] == 2
    assert "on 2 procs" in log2 and "2 MPI tasks" in log2
    assert "mpirun -np 2" in run2["command"]
    _assert_same_within_noise(case, one, two)


def _kill_at(folder: Path, step: int, segment: int = 0) -> int:
    """Start `granflow simulate` on folder/case.yaml, SIGKILL it and its lmp (the whole
    process group, as a SLURM time limit does) once log.lammps shows `step`; return the
    last step the killed run's log shows."""
    env = dict(os.environ, PYTHONPATH=f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen([sys.executable, "-m", "granflow.cli", "simulate",
                             str(folder / "case.yaml")], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = folder / simulate.CHECKPOINT_DIR / f"log.{segment}.lammps"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            time.sleep(0.02)
            seen = lammps.Watcher.read(log.read_text())[1] if log.exists() else None
            if seen is not None and seen >= step:
                break
            assert proc.poll() is None, "simulate ended before it could be killed"
        else:
            pytest.fail("the run never reached the step to kill it at")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return lammps.Watcher.read(log.read_text())[1]


@pytest.mark.parametrize("phase", ["steady", "sample"])
def test_killed_run_resumes_from_its_last_restart(tmp_path, uninterrupted, phase):
    """Killed mid-phase, `granflow simulate` started again continues from the newest
    restart file: at most one restart interval is computed twice, the thermo steps and the
    snapshot steps are those of the uninterrupted run (no frame missing or repeated),
    the plate is driven as before, and (killed while sampling) the profiles agree within
    noise with the uninterrupted run's."""
    case, ref, ref_run, _, ref_folder = uninterrupted
    ends, every = phase_ends(case), restart_every(case)
    start = ends["prepare"] if phase == "steady" else ends["steady"]
    kill = start + (ends[phase] - start) // 2
    assert kill - every > start  # a restart file of this phase exists at the kill
    folder = tmp_path / phase
    write_case_yaml(case, folder / "case.yaml")
    killed_at = _kill_at(folder, kill)
    assert killed_at < ends["sample"] and not (folder / "run.yaml").exists()
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0

    run = yaml.safe_load((folder / "run.yaml").read_text())
    first, second = run["segments"]
    resumed = second["start_step"]
    assert first["start_step"] == 0 and second["restart"] == f"restart.{resumed}"
    assert start < resumed and resumed % every == 0
    # killed_at is the last thermo row the log shows; lmp may have written a restart file a
    # few steps past it before the kill landed (a fast machine): within one interval
    assert abs(killed_at - resumed) <= every
    assert run["steps"] == ends["sample"] == ref_run["steps"]
    assert run["steps"] <= run["steps_computed"] <= run["steps"] + every  # a lower bound: see simulate
    print(f"killed at step {killed_at} ({phase}), resumed at {resumed}, interval {every}, "
          f"steps computed {run['steps_computed']} for {run['steps']}")

    thermo = pd.read_parquet(folder / "thermo.parquet")
    ref_thermo = pd.read_parquet(ref_folder / "thermo.parquet")
    extra = set(thermo["step"]) - set(ref_thermo["step"])
    assert set(ref_thermo["step"]) <= set(thermo["step"]) and extra <= {resumed}
    for ph in ("prepare", "steady", "sample"):
        assert (set(thermo.loc[thermo["phase"] == ph, "step"]) - {resumed}
                == set(ref_thermo.loc[ref_thermo["phase"] == ph, "step"]) - {resumed}), ph
    assert (np.diff(thermo["step"]) >= 0).all()
    dt = case.derived["dt"]  # the resumed part's times continue the run's (not from 0)
    assert np.allclose(thermo["time"], thermo["step"] * dt, rtol=1e-8, atol=1e-15)
    moving = thermo[thermo["phase"].isin(["steady", "sample"])]
    assert np.allclose(moving["vx_plate"], case.parameters["V"], rtol=1e-9)
    assert (thermo["atoms"] == case.derived["n_particles"]).all()

    def steps(path):
        return [fr.step for fr in load_frames(path)]

    assert steps(folder / "particles.bin") == steps(ref_folder / "particles.bin")
    times = [fr.time for fr in load_frames(folder / "particles.bin")]
    assert np.allclose(times, np.array(steps(folder / "particles.bin")) * dt, rtol=1e-12)
    assert len(steps(folder / "particles.bin")) == case.parameters["n_snapshots"]
    assert not (folder / simulate.CHECKPOINT_DIR).exists()
    log = (folder / "log.lammps").read_text()
    assert f"resumed from restart.{resumed} at step {resumed}" in log
    assert "Resetting peratom fix info from restart file:\n  fix style: NEIGH_HISTORY" in log
    if phase == "sample":
        _assert_same_within_noise(case, ref, _profiles(folder))


def test_half_written_restart_file_is_dropped(tmp_path, uninterrupted):
    """Killed while writing a restart file: the next attempt cannot read it, drops it and
    resumes from the one before; the case still ends with every snapshot."""
    case, _, _, _, ref_folder = uninterrupted
    ends, every = phase_ends(case), restart_every(case)
    folder = tmp_path / "cut"
    write_case_yaml(case, folder / "case.yaml")
    _kill_at(folder, ends["steady"] + 3 * every)
    found = lammps.restart_files(folder / simulate.CHECKPOINT_DIR)
    assert len(found) >= 2  # older ones are pruned every poll (0.5 s) while lmp runs
    (older, _), (newest, path) = found[-2:]
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    run = yaml.safe_load((folder / "run.yaml").read_text())
    assert [(s["start_step"], s["restart"]) for s in run["segments"]] == [
        (0, None), (older, f"restart.{older}")]
    assert len(load_frames(folder / "particles.bin")) == case.parameters["n_snapshots"]


def test_killed_steady_control_resumes_with_its_decisions(tmp_path, lmp_available):
    """Steady control (t_steady_max) killed in an extra chunk: the next attempt keeps the
    decisions taken, goes on from the newest restart file inside that chunk, and at most
    one restart interval is computed twice."""
    cfg = dict(t_steady=0.01, t_sample=0.02, n_snapshots=4, restart_every_s=0.004,
               t_steady_max=0.2)
    ref_case, _, ref_run, _ = _run(tmp_path, 1, name="ref", **cfg)
    case = _case(1, **cfg)
    folder = tmp_path / "killed"
    write_case_yaml(case, folder / "case.yaml")
    chunk = case.derived["steps"]["sample"]
    start = phase_ends(case, 2 * chunk)["steady"] - chunk  # the third chunk judged
    killed_at = _kill_at(folder, start + chunk // 2, segment=2)
    assert simulate_cli.main([str(folder / "case.yaml")]) == 0
    run = yaml.safe_load((folder / "run.yaml").read_text())
    assert [s["start_step"] for s in run["segments"]][:3] == [
        0, phase_ends(case)["steady"], phase_ends(case, chunk)["steady"]]
    assert any(s["restart"] and start < s["start_step"] <= killed_at + restart_every(case)
               for s in run["segments"])  # the log's last row may lag the restart file
    ctl, ref = run["steady_control"], ref_run["steady_control"]
    # decisions taken before the kill are kept as taken (the same rows as uninterrupted);
    # later ones are judged on the resumed run (statistically, not bitwise, the same)
    assert ctl["chunks"][:2] == ref["chunks"][:2]
    verdicts = [c["verdict"] for c in ctl["chunks"]]
    assert all(v == "unsteady" for v in verdicts[:-1])
    extra = (len(verdicts) - 1) * chunk
    assert run["steps"] == phase_ends(case, extra)["sample"]
    assert run["steps"] <= run["steps_computed"] <= run["steps"] + restart_every(case)
    print(f"controlled run killed at {killed_at}: decisions {verdicts}, uninterrupted "
          f"{[c['verdict'] for c in ref['chunks']]}")
