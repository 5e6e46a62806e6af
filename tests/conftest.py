"""Shared fixtures: tiny real cases for every flow."""
from __future__ import annotations

import copy
import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = ROOT / ".venv" / "bin"
# workflow tests and subprocesses find the venv's tools (snakemake, granflow)
os.environ["PATH"] = f"{VENV_BIN}{os.pathsep}{Path(sys.executable).parent}{os.pathsep}" \
    + os.environ.get("PATH", "")

# a few hundred particles, a few thousand steps: seconds per run
TINY = {
    "kappa": 2000, "steps_per_collision": 25, "lx_d": 6, "ly_d": 5, "h_d": 8,
    "t_prepare": 0.02, "t_steady": 0.01, "t_sample": 0.01, "n_snapshots": 3,
}
TINY_STUDIES = [
    {"name": "couette", "flow": "couette", "base": {"P": 200, "V": 0.2}},
    {"name": "gravity_shear", "flow": "gravity_shear", "base": {"P": 100, "V": 0.2}},
    {"name": "chute", "flow": "chute", "base": {"theta": 25}},
    {"name": "bidisperse", "flow": "bidisperse_shear",
     "base": {"P": 100, "V": 0.2, "size_ratio": 1.5, "fraction_large": 0.5}},
    {"name": "vertical_chute", "flow": "vertical_chute", "base": {"P": 150}},
]


def tiny_config(**overrides) -> dict:
    cfg = {"defaults": dict(TINY), "studies": copy.deepcopy(TINY_STUDIES)}
    cfg["defaults"].update(overrides)
    return cfg


@pytest.fixture(scope="session")
def lmp_available():
    if shutil.which("lmp") is None:
        pytest.fail("lmp not found: `make test` installs Debian's lammps package")
    return True


def snakemake(workdir: Path, configfile: Path, *extra: str, check: bool = True):
    """Run the workflow in `workdir`; on failure (with check) the tail of its output."""
    import subprocess
    cmd = [str(VENV_BIN / "snakemake"), "--snakefile", str(ROOT / "Snakefile"),
           "--directory", str(workdir), "--configfile", str(configfile), "--cores", "2", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-6000:]}")
    return proc


SMOKE = ROOT / "config" / "smoke.yaml"


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, lmp_available) -> Path:
    """The work folder of ONE real smoke-sweep run (config/smoke.yaml), shared by every test
    that reads a finished run (test_workflow, test_cf, test_page, test_contract): the
    outputs are under `<work>/results`, Snakemake's output in `<work>/snakemake.log`
    (test_slurm compares its run through SLURM with this one). Tests must not change them
    (copy first)."""
    workdir = tmp_path_factory.mktemp("smoke")
    proc = snakemake(workdir, SMOKE)
    (workdir / "snakemake.log").write_text(proc.stdout + proc.stderr)
    return workdir
