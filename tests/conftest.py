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
