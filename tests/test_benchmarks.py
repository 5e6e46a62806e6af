"""The benchmarks still run on today's templates and dumps.

benchmarks/ are run by hand and print figures; nothing else runs them, so a template or
dump change can break one silently. Each test runs a benchmark's real path on the
smallest input it takes and checks what the input fixes: bench_scale's rewritten LAMMPS
input runs exactly the steps and frames it asks for; bench_stream's text dump of a
workflow frame (no omega columns) parses back to the frame's values; bench_cg's kernels
agree with their older code; bench_insitu's full and stripped inputs run the case's steps;
bench_parse reads every row lmp wrote, from the text and the binary dump.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import ROOT

pytestmark = pytest.mark.workflow


def test_bench_scale_runs_the_steps_and_frames_it_asks_for(tmp_path, lmp_available):
    out = tmp_path / "scale.json"
    settle, sample, frames = 20, 40, 2
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_scale", "--sizes", "1e3", "--repeats", "1",
                           "--settle", str(settle), "--sample", str(sample), "--frames", str(frames),
                           "--dry-run-cases", "0", "--json", str(out), "--workdir", str(tmp_path / "work")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (rec,) = json.loads(out.read_text())["sizes"]
    assert 800 <= rec["n"] <= 1250
    assert rec["steps"] == 2 * settle + sample
    assert rec["frames"] == frames + 1 and rec["rows"] == rec["n"] * (frames + 1)
    log = (tmp_path / "work" / "n1e+03" / "log.lammps").read_text()
    loops = [int(s) for s in re.findall(r"^Loop time of \S+ on \d+ procs for (\d+) steps", log, re.M)]
    assert loops == [0, settle, settle, sample]


def test_bench_stream_text_dump_of_a_workflow_frame_parses_back(smoke_run, tmp_path):
    """The workflow's particles.parquet has NaN omega (its dump writes none): the text dump
    bench_stream makes of it leaves those columns out, and parse reads back the frame."""
    from benchmarks import bench_stream
    from granflow.io.parse import parse_particles

    frame = next((smoke_run / "results" / "runs").glob("couette/*/particles.parquet"))
    assert np.isnan(pq.read_table(frame, columns=["omegax"]).column(0).to_numpy()).all()
    cols, meta = bench_stream.tiled_frame(frame, 1)
    dump, parsed = tmp_path / "p.dump", tmp_path / "p.parquet"
    bench_stream.write_dump(dump, cols, meta, 2)
    parse_particles(dump, parsed, metadata={"gravity": [0, 0, 0], "rho_p": 2500.0})
    got = pq.read_table(parsed).to_pandas()
    assert got.step.nunique() == 2 and len(got) == 2 * len(cols["id"])
    first = got[got.step == got.step.min()].sort_values("id")
    for c in ("x", "z", "vx", "diameter", "mass", "sxz"):
        np.testing.assert_allclose(first[c].to_numpy(), cols[c], rtol=1e-8, atol=0, err_msg=c)
    assert np.isnan(first["omegax"].to_numpy()).all()
    np.testing.assert_array_equal(first["frozen"].to_numpy(), cols["frozen"].astype(bool))


def _bench(args, tmp_path, timeout=600):
    proc = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT / "src"), NUMBA_NUM_THREADS="2"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc.stdout


def test_bench_cg_runs_on_two_snapshots(tmp_path):
    """The kernel and end-to-end timings on the smallest synthetic set; where the git history
    holds the old cg.py, today's particle sums agree with it to round-off."""
    out = _bench(["benchmarks.bench_cg", "--snapshots", "2", "--repeats", "1", "--stress", "virial",
                  "--baseline", "none"], tmp_path)
    rate = re.search(r"^  kernels\s+([0-9.e+]+) /s wall", out, re.M)
    assert rate and float(rate.group(1)) > 0, out[-2000:]
    assert "streamed (now)" in out and "in memory (pre-streaming twin)" in out
    diff = re.search(r"particle_sums now vs before: max \|diff\| / max \|before\| = (\S+)", out)
    if diff:  # the same definitions, other code: round-off only
        assert float(diff.group(1)) < 1e-12, diff.group(0)
    else:
        assert "unavailable, pairwise reference only" in out, out[-2000:]


def test_bench_insitu_runs_the_case_steps_in_both_inputs(tmp_path, lmp_available):
    """One flow, one repeat: the full and the stripped input each run exactly the steps of
    the case the benchmark renders (its own short_case, derived by granflow.config.sweep)."""
    from benchmarks.bench_insitu import short_case

    out = _bench(["benchmarks.bench_insitu", "--flows", "couette", "--repeats", "1", "--baseline", "none",
                  "--out", str(tmp_path / "insitu")], tmp_path)
    steps = sum(short_case("couette", "virial").derived["steps"].values())
    assert re.search(rf"^couette\s+N=\s*\d+ steps=\s*{steps} ", out, re.M), out[-2000:]
    for variant in ("full", "stripped"):
        log = (tmp_path / "insitu" / "short" / "couette" / variant / "log.lammps").read_text()
        ran = sum(int(s) for s in re.findall(r"^Loop time of \S+ on \d+ procs for (\d+) steps", log, re.M))
        assert ran == steps, (variant, ran, steps)
    assert re.search(r"summary \(full / stripped\): couette CPU [0-9.]+", out)


def test_bench_parse_reads_every_row_lmp_wrote_from_both_dumps(tmp_path, lmp_available):
    """The smallest dump (about 1 MB, one timed run): the text and the binary dump parse to
    the same rows, and those are every atom lmp created times the frames it dumped."""
    out = _bench(["benchmarks.bench_parse", "--target-mb", "1", "--runs", "1", "--out", str(tmp_path)],
                 tmp_path)
    m = re.search(r"^dump: [0-9.]+ MB, (\d+) frames, (\d+) rows", out, re.M)
    assert m, out[-2000:]
    created = sum(int(n) for n in re.findall(r"^\s*Created (\d+) atoms", (tmp_path / "log.bench").read_text(), re.M))
    assert created > 0 and int(m.group(2)) == int(m.group(1)) * created
    assert re.search(r"^ratio binary / text rows/s: [0-9.]+", out, re.M), out[-2000:]
