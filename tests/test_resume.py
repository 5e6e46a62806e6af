"""A Snakemake killed mid-run (SIGKILL of Snakemake itself, not of lmp) resumes with the
same `make run` command: profiles/default sets rerun-incomplete, and granflow.cli.locks
clears the lock the dead Snakemake left (docs/trust.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import xarray as xr
import yaml

from granflow.cli import locks

ROOT = Path(__file__).resolve().parents[1]
CASES = ["couette/V~0.1_seed~1", "couette/V~0.2_seed~1", "couette/V~0.3_seed~1"]
TINY = {"kappa": 2000, "steps_per_collision": 25, "lx_d": 6, "ly_d": 5, "h_d": 8,
        "t_prepare": 0.02, "t_steady": 0.02, "t_sample": 0.02, "n_snapshots": 4,
        "restart_every_s": 0.005}

pytestmark = pytest.mark.workflow


def _make_run(work: Path, cfg: Path) -> list[str]:
    """`make run` on a tiny sweep in `work` (the Makefile's own recipe; -o: its set-up of
    lammps and the .venv is taken as done)."""
    targets = " ".join(f"results/runs/{c}/profiles.nc" for c in CASES)
    return ["make", "-s", "-C", str(ROOT), "-o", "setup", "-o", "lammps", "-o", "venv", "run",
            f"CONFIG={cfg}", f"WORKDIR={work}", f"TARGET={targets}"]


def _wait(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        got = pred()
        if got:
            return got
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_killed_snakemake_resumes_with_the_same_command(tmp_path, lmp_available):
    work = tmp_path / "work"
    work.mkdir()
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({"defaults": TINY, "studies": [
        {"name": "couette", "flow": "couette", "base": {"P": 200},
         "vary": {"V": [0.1, 0.2, 0.3]}}]}))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "CORES": "2"}
    t0 = time.monotonic()
    first = subprocess.Popen(_make_run(work, cfg), env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        # Snakemake is running a simulate job of a case (its lmp has written a restart file)
        pid = _wait(lambda: locks.live_snakemakes(work), 60, "snakemake to start")[0]
        _wait(lambda: list(work.glob("results/runs/couette/*/checkpoint/restart.*")), 120,
              "a simulate job mid-run")
        assert locks.lock_files(work)
        # while it lives, its lock is not stale: left alone, and its pid named
        rc, msg = locks.clear_stale(work)
        assert rc == 1 and f"(pid {pid})" in msg and locks.lock_files(work)
        os.kill(pid, signal.SIGKILL)
        first.wait(timeout=60)
        killed_at = time.monotonic() - t0
        # the jobs it started outlive it; until they end, the lock check names them
        orphans = locks.live_snakemakes(work, jobs=True)
        if orphans:
            rc, msg = locks.clear_stale(work)
            assert rc == 1 and "job(s) it started are still alive" in msg
        _wait(lambda: not locks.live_snakemakes(work, jobs=True), 120, "the orphaned jobs to end")
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    assert locks.lock_files(work), "a SIGKILLed Snakemake leaves its lock"
    assert not all((work / "results" / "runs" / c / "profiles.nc").exists() for c in CASES)
    # the same command again: the stale lock is cleared, incomplete outputs are redone
    t1 = time.monotonic()
    again = subprocess.run(_make_run(work, cfg), env=env, capture_output=True, text=True,
                           timeout=600)
    resumed_s = time.monotonic() - t1
    out = again.stdout + again.stderr
    assert again.returncode == 0, out[-4000:]
    assert "removed" in out and "stale lock(s)" in out
    assert not locks.lock_files(work)
    for c in CASES:
        with xr.open_dataset(work / "results" / "runs" / c / "profiles.nc") as ds:
            # the mass identity of the coarse-graining holds on the resumed outputs
            assert abs(float(ds.attrs["mass_error"])) < 1e-10
    print(f"\nkill test: killed after {killed_at:.1f} s, resumed in {resumed_s:.1f} s, "
          f"total {time.monotonic() - t0:.1f} s", file=sys.stderr)
