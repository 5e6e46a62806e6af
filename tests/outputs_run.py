"""One real small workflow run shared by the output tests (test_cf.py, test_page.py).

Two flows of the smoke sweep (couette and chute, three cases each, a few hundred grains),
no resolution study: every file a user looks at (profiles.nc/png, thermo.png, dataset.nc,
predictions.nc, parity.png, index.html) from real LAMMPS runs, in about a minute. Run once
per pytest process, whichever test module asks first.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import yaml

from conftest import ROOT

_RUN: dict[str, Path] = {}


def small_config() -> dict:
    cfg = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    cfg["studies"] = [s for s in cfg["studies"] if s["name"] in ("couette", "chute")]
    cfg["resolution_study"] = False
    return cfg


def small_run(tmp_path_factory) -> Path:
    """The results folder of the shared run (made on first use)."""
    if "results" not in _RUN:
        workdir = tmp_path_factory.mktemp("outputs_run")
        configfile = workdir / "config.yaml"
        configfile.write_text(yaml.safe_dump(small_config()))
        cmd = [str(ROOT / ".venv" / "bin" / "snakemake"), "--snakefile", str(ROOT / "Snakefile"),
               "--directory", str(workdir), "--configfile", str(configfile), "--cores", "2"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise AssertionError(f"snakemake failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-6000:]}")
        _RUN["results"] = workdir / "results"
    return _RUN["results"]
