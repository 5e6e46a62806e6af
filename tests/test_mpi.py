"""LAMMPS on 2 MPI ranks gives the same profiles, within statistical error, as on 1 rank."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from granflow import parse, profiles, simulate
from granflow.sweep import expand, write_case_yaml
from conftest import tiny_config

pytestmark = pytest.mark.lammps


def _profiles(tmp_path, ranks: int):
    cfg = tiny_config(ranks=ranks, t_steady=0.04, t_sample=0.06, n_snapshots=12, lx_d=7, ly_d=6)
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    folder = tmp_path / f"np{ranks}"
    write_case_yaml(case, folder / "case.yaml")
    assert simulate.main([str(folder / "case.yaml")]) == 0
    assert parse.main([str(folder / "particles.dump"), "-o", str(folder / "particles.parquet"),
                       "--case", str(folder / "case.yaml")]) == 0
    particles, meta = profiles.read_particles(folder / "particles.parquet")
    ds = profiles.coarse_grain(particles, meta, kernel="gaussian", width_d=1.0, n_blocks=4)
    run = yaml.safe_load((folder / "run.yaml").read_text())
    return case, ds, run, (folder / "log.lammps").read_text()


def _bulk(ds, d):
    phi = ds["phi"].values
    dense = np.where(phi > 0.8 * np.nanmax(phi))[0]
    lo, hi = dense[0], dense[-1]
    margin = int(np.ceil(1.5 * d / float(ds.attrs["dz"]))) if "dz" in ds.attrs else 3
    return slice(lo + margin, hi - margin + 1)


def test_two_ranks_match_one_rank(tmp_path, lmp_available):
    case, one, run1, log1 = _profiles(tmp_path, 1)
    _, two, run2, log2 = _profiles(tmp_path, 2)
    assert run1["ranks"] == 1 and run2["ranks"] == 2
    assert "on 2 procs" in log2 and "2 MPI tasks" in log2
    assert "mpirun -np 2" in run2["command"]
    d, P = case.parameters["d"], case.parameters["P"]
    for name in ("sigma_zz", "vx", "phi"):
        a, b = (ds[name].values[_bulk(ds, d)] for ds in (one, two))
        sa, sb = (ds[f"{name}_sem"].values[_bulk(ds, d)] for ds in (one, two))
        n = min(len(a), len(b))
        diff = np.mean(a[:n]) - np.mean(b[:n])
        sem = np.sqrt(np.mean(sa[:n]) ** 2 + np.mean(sb[:n]) ** 2)
        print(f"{name}: 1 rank {np.mean(a[:n]):.4g}, 2 ranks {np.mean(b[:n]):.4g}, "
              f"difference {diff:.3g}, combined SEM {sem:.3g}")
        scale = {"sigma_zz": P, "vx": case.parameters["V"], "phi": 0.6}[name]
        assert abs(diff) < 4 * sem + 0.02 * scale, name
    # and both carry the imposed normal stress through the bulk (no gravity: uniform)
    for ds in (one, two):
        szz = ds["sigma_zz"].values[_bulk(ds, d)]
        assert np.mean(szz) == pytest.approx(-P, rel=0.15)
