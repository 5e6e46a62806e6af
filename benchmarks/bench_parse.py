"""Throughput of granflow.io.parse.parse_particles on a >=100 MB LAMMPS text dump and on the
binary dump of the same frames.

Data: one real `lmp` run (SI units, gran/hooke/history, ~4300 particles settling on a
frozen base under gravity) dumping a frame every 10 steps twice: as text with the format
foreign dumps use (`%.9g`, `time yes`, `sort id`) and as LAMMPS binary (`bench.bin`, what
the workflow writes since its dump is particles.bin: granflow.io.bindump). Nothing is
replicated: every frame is a genuine LAMMPS frame.

Prints: median MB/s and rows/s of parse_particles over RUNS runs for each dump, the
binary / text ratio of rows/s (same process, interleaved), peak RSS of the process for
each, and the text bytes parsed frame by frame by pyarrow.csv.read_csv alone (the
baseline: no frame splitting, no parquet write), and the load average next to each
figure (the machine is shared). Files go to benchmarks/out/ (or --out) and the big ones
are deleted at the end. Run:  .venv/bin/python -m benchmarks.bench_parse
[--target-mb MB] [--runs N] [--out DIR] (the smallest input, as its test runs it:
--target-mb 1 --runs 1).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv

from granflow.io.parse import parse_particles

OUT = Path(__file__).resolve().parent / "out"
TARGET_MB = 110
RUNS = 5

LMP_INPUT = """
units si
atom_style sphere
boundary p p fm
newton off
comm_modify vel yes
region box block 0 0.016 0 0.016 0 0.04 units box
create_box 4 box
fix fr all property/atom i_frozen ghost yes
pair_style gran/hooke/history 2568 NULL 4952 NULL 0.5 1
pair_coeff * *
neighbor 0.0002 bin
neigh_modify delay 0 every 1 check yes
timestep 1e-6
lattice sc 0.001 origin 0.5 0.5 0.5
region basereg block 0 0.016 0 0.016 0.0004 0.0006 units box
create_atoms 3 region basereg
lattice sc 0.00125 origin 0.5 0.5 0.5
region fill block 0 0.016 0 0.016 0.001 0.03 units box
create_atoms 1 region fill
group base type 3
group flow type 1
set group all diameter 0.001
set group all density 2500
set group base i_frozen 1
velocity flow create 1e-12 4711 loop geom
neigh_modify exclude group base base
fix g all gravity 9.81 vector 0 0 -1
fix nve flow nve/sphere
compute sa all stress/atom NULL virial
thermo 1000
dump d all custom 10 bench.dump id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz c_sa[1] c_sa[2] c_sa[3] c_sa[4] c_sa[5] c_sa[6] i_frozen
dump_modify d sort id format float %.9g time yes
dump b all custom 10 bench.bin id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz c_sa[1] c_sa[2] c_sa[3] c_sa[4] c_sa[5] c_sa[6] i_frozen
dump_modify b sort id time yes
run {nsteps}
"""


def make_dump(out_dir: Path = OUT, target_mb: float = TARGET_MB) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    dump = out_dir / "bench.dump"
    # one probe frame to size the run
    (out_dir / "in.bench").write_text(LMP_INPUT.format(nsteps=0))
    subprocess.run(["lmp", "-in", "in.bench", "-log", "log.bench", "-screen", "none"],
                   cwd=out_dir, check=True)
    frame_bytes = dump.stat().st_size
    n_frames = int(target_mb * 1e6 / frame_bytes) + 1
    (out_dir / "in.bench").write_text(LMP_INPUT.format(nsteps=10 * (n_frames - 1)))
    t0 = time.perf_counter()
    subprocess.run(["lmp", "-in", "in.bench", "-log", "log.bench", "-screen", "none"],
                   cwd=out_dir, check=True)
    print(f"lmp wrote {dump.stat().st_size / 1e6:.1f} MB ({n_frames} frames, "
          f"{frame_bytes / 1e6:.2f} MB each) and {(out_dir / 'bench.bin').stat().st_size / 1e6:.1f} MB "
          f"binary in {time.perf_counter() - t0:.1f} s")
    return dump, out_dir / "bench.bin"


def baseline_pyarrow(dump: Path) -> tuple[float, int]:
    """pyarrow.csv.read_csv on each frame's atom block (frames split beforehand, untimed)."""
    data = dump.read_bytes()
    blocks, names = [], None
    pos = 0
    while True:
        k = data.find(b"ITEM: ATOMS", pos)
        if k < 0:
            break
        e = data.find(b"\n", k)
        names = data[k:e].decode().split()[2:]
        nxt = data.find(b"ITEM:", e)
        nxt = len(data) if nxt < 0 else nxt
        blocks.append(memoryview(data)[e + 1:nxt])
        pos = nxt
    opts = dict(read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 24),
                parse_options=pacsv.ParseOptions(delimiter=" "))
    t0 = time.perf_counter()
    rows = 0
    for b in blocks:
        rows += pacsv.read_csv(pa.BufferReader(pa.py_buffer(b)), **opts).num_rows
    dt = time.perf_counter() - t0
    del blocks, data
    return dt, rows


def peak_rss_of_parse(dump: Path, out: Path) -> tuple[float, float]:
    """Peak RSS (MiB) of a fresh process that imports granflow.io.parse, and after parsing."""
    code = ("import resource, sys; from granflow.io.parse import parse_particles; "
            "r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
            "parse_particles(sys.argv[1], sys.argv[2]); "
            "print(r0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
    res = subprocess.run([sys.executable, "-c", code, str(dump), str(out)], check=True,
                         capture_output=True, text=True)
    r0, r1 = (int(v) / 1024 for v in res.stdout.split())  # Linux: KiB
    return r0, r1


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (/proc/loadavg): the machine is shared."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_parse", description=__doc__.split("\n")[0])
    ap.add_argument("--target-mb", type=float, default=TARGET_MB, help="size of the text dump, MB")
    ap.add_argument("--runs", type=int, default=RUNS, help="interleaved timed runs")
    ap.add_argument("--out", type=Path, default=OUT, help="folder for the dumps and parquet files")
    args = ap.parse_args(argv)
    runs, out_dir = args.runs, args.out
    dump, bdump = make_dump(out_dir, args.target_mb)
    size = dump.stat().st_size
    mb, bmb = size / 1e6, bdump.stat().st_size / 1e6
    out, bout = out_dir / "bench.parquet", out_dir / "bench_bin.parquet"
    r0, r1 = peak_rss_of_parse(dump, out)  # also warms the page cache and pyarrow
    b0, b1 = peak_rss_of_parse(bdump, bout)
    rss_load = loadavg()
    times, cpu, base, bcpu, loads, summary = [], [], [], [], [], None
    btimes, bincpu = [], []
    print(f"{runs} interleaved runs on {os.cpu_count()} cores (load average 1/5/15 min):")
    for k in range(runs):  # interleaved, so that load from other users hits all alike
        c0 = time.process_time()
        summary = parse_particles(dump, out)
        cpu.append(time.process_time() - c0)
        times.append(summary["seconds"])
        c0 = time.process_time()
        bsummary = parse_particles(bdump, bout)
        bincpu.append(time.process_time() - c0)
        btimes.append(bsummary["seconds"])
        c0 = time.process_time()
        base.append(baseline_pyarrow(dump)[0])
        bcpu.append(time.process_time() - c0)  # includes the (untimed-wall) frame split
        loads.append(loadavg())
        print(f"  run {k + 1}: parse_particles text {mb / times[-1]:6.0f} MB/s "
              f"({summary['n_rows'] / times[-1] / 1e6:.2f} M rows/s), binary "
              f"{bmb / btimes[-1]:6.0f} MB/s ({bsummary['n_rows'] / btimes[-1] / 1e6:.2f} M rows/s), "
              f"pyarrow.csv alone {mb / base[-1]:6.0f} MB/s, ratio "
              f"{base[-1] / times[-1]:.2f}   [load {loads[-1]}]")
    assert bsummary["n_rows"] == summary["n_rows"] and bsummary["n_frames"] == summary["n_frames"]
    med, bmed = statistics.median(times), statistics.median(base)
    binmed = statistics.median(btimes)
    print(f"dump: {mb:.1f} MB, {summary['n_frames']} frames, {summary['n_rows']} rows; "
          f"parquet {out.stat().st_size / 1e6:.1f} MB")
    print(f"parse_particles       median {mb / med:6.0f} MB/s "
          f"({summary['n_rows'] / med / 1e6:.2f} M rows/s; runs "
          f"{', '.join(f'{t:.2f}' for t in times)} s)   [load {loads[len(loads) // 2]}]")
    print(f"pyarrow.csv alone     median {mb / bmed:6.0f} MB/s "
          f"(read_csv per frame on the same bytes in memory: no split, no write)")
    print(f"parse_particles, binary median {bmb / binmed:6.0f} MB/s "
          f"({summary['n_rows'] / binmed / 1e6:.2f} M rows/s; runs "
          f"{', '.join(f'{t:.2f}' for t in btimes)} s; {bmb:.1f} MB, parquet "
          f"{bout.stat().st_size / 1e6:.1f} MB)")
    print(f"ratio binary / text rows/s: {med / binmed:.2f} (medians, wall); CPU "
          f"{statistics.median(cpu) / statistics.median(bincpu):.2f}")
    print(f"ratio parse_particles / pyarrow.csv throughput: {bmed / med:.2f} (medians, wall)")
    print(f"peak RSS: {r1:.0f} MiB in a fresh process ({r0:.0f} MiB after imports, "
          f"+{r1 - r0:.0f} MiB for parsing {mb:.0f} MB); binary {b1:.0f} MiB "
          f"(+{b1 - b0:.0f} MiB for {bmb:.0f} MB)   [load {rss_load}]")
    print(f"CPU seconds per 100 MB: parse_particles {100e6 * statistics.median(cpu) / size:.2f}, "
          f"pyarrow.csv alone incl. its frame split {100e6 * statistics.median(bcpu) / size:.2f}")
    print(f"load average now {loadavg()} on {os.cpu_count()} cores")
    for p in (dump, out, bdump, bout):
        p.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
