"""Peak memory and throughput of the streamed parse and coarse-graining against the number of snapshots.

Data: one real frame of a default-config case (particles.parquet, e.g. gravity_shear
V = 0.1 from `make run`), tiled side by side in x to the wanted number of grains (the box
widened with it) and repeated as snapshots with jitter (z by 1e-3 d, velocities by 1 %),
written as particles.parquet (row groups of ~128k rows, as `granflow parse` writes them)
and, for parse, as a `dump custom` text file. Each measurement runs in a fresh child
process and reports its own peak RSS (ru_maxrss, printed with its value after the imports:
on Linux a spawned child's ru_maxrss starts at its parent's high-water mark, so a peak is
the child's own when it exceeds that after-imports figure, as every one here does), wall
and CPU time:

  * cg: `profiles.coarse_grain(path)` (gaussian w = d, virial, point) + write_profiles,
    numba compiled (and cached) before the clock starts;
  * cg, in memory: the pre-streaming twin (tests/profiles_inmemory_twin.py) on the
    pandas table, for the baseline;
  * parse: `parse.parse_particles(dump, parquet)`.

Run: NUMBA_NUM_THREADS=2 .venv/bin/python -m benchmarks.bench_stream --frame PARQUET [--out DIR]
     [--sizes 1e4:50,1e4:200,1e4:800,1e5:100] [--parse 1e4:50,1e4:200,1e4:800] [--twin 1e4:50,1e4:200]
Prints figures; no pass/fail.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "2")
ROOT = Path(__file__).resolve().parents[1]

CONTRACT_FLOATS = "x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz sxx syy szz sxy sxz syz".split()
# the dump's column name of each contract column (the per-atom stress is c_sa[1..6])
DUMP_NAMES = {**{c: c for c in ["id", "type", *CONTRACT_FLOATS[:14]]},
              **{c: f"c_sa[{k}]" for k, c in enumerate(CONTRACT_FLOATS[14:], 1)}, "frozen": "i_frozen"}


def load():
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def tiled_frame(frame_path, n_target):
    """First frame of `frame_path`, tiled k times along x (k = round(n_target / n)); (columns, meta)."""
    import numpy as np
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(frame_path)
    meta = json.loads(pf.schema_arrow.metadata[b"granflow"])
    tab = pf.read_row_group(0).to_pandas()
    first = tab[tab.step == tab.step.iloc[0]].sort_values("id")
    k = max(1, round(n_target / len(first)))
    lx = meta["box"][0][1] - meta["box"][0][0]
    cols = {c: np.tile(first[c].to_numpy(), k) for c in first.columns}
    cols["x"] = cols["x"] + np.repeat(np.arange(k) * lx, len(first))
    cols["id"] = np.arange(1, k * len(first) + 1)
    meta = dict(meta)
    meta["box"] = [[meta["box"][0][0], meta["box"][0][0] + k * lx], meta["box"][1], meta["box"][2]]
    return cols, meta


def snapshots(cols, nsnap, seed=0):
    """Yield (step, columns) for nsnap jittered copies of the frame."""
    import numpy as np

    rng = np.random.default_rng(seed)
    d = float(np.mean(cols["diameter"]))
    vscale = float(np.std(cols["vx"])) + 1e-12
    n = len(cols["id"])
    for s in range(nsnap):
        c = dict(cols)
        c["z"] = cols["z"] + 1e-3 * d * rng.standard_normal(n)
        for v in ("vx", "vy", "vz"):
            c[v] = cols[v] + 0.01 * vscale * rng.standard_normal(n)
        yield 1000 * (s + 1), c


def write_parquet(path, cols, meta, nsnap, dt=1e-6):
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pa.schema([("step", pa.int64()), ("time", pa.float64()), ("id", pa.int64()), ("type", pa.int32()),
                        *[(c, pa.float64()) for c in CONTRACT_FLOATS], ("frozen", pa.bool_())],
                       metadata={"granflow": json.dumps(meta)})
    n = len(cols["id"])
    per_group = max(1, (1 << 17) // n)
    from granflow.io.parquet import WRITER_OPTIONS

    with pq.ParquetWriter(path, schema, **{**WRITER_OPTIONS, "store_schema": True}) as w:
        batch = []
        for step, c in snapshots(cols, nsnap):
            arr = {"step": np.full(n, step, np.int64), "time": np.full(n, step * dt), "id": c["id"],
                   "type": c["type"].astype(np.int32), **{k: c[k] for k in CONTRACT_FLOATS}, "frozen": c["frozen"]}
            batch.append(pa.table(arr, schema=schema))
            if len(batch) == per_group:
                w.write_table(pa.concat_tables(batch), row_group_size=per_group * n)
                batch = []
        if batch:
            w.write_table(pa.concat_tables(batch), row_group_size=len(batch) * n)


def write_dump(path, cols, meta, nsnap, dt=1e-6):
    """A `dump custom ... sort id` text file: one frame formatted once, its numbers reused per step."""
    import io

    import numpy as np

    n = len(cols["id"])
    # a column the frame's own dump did not write (NaN in particles.parquet: the workflow's
    # dump has no omega) is left out here too, as LAMMPS would; the parser refuses NaN
    floats = [c for c in CONTRACT_FLOATS if np.isfinite(cols[c]).any()]
    names = ["id", "type", *floats, "frozen"]
    buf = io.StringIO()
    table = np.column_stack([cols[c].astype(float) for c in names])
    fmt = ["%d", "%d"] + ["%.9g"] * len(floats) + ["%d"]
    np.savetxt(buf, table, fmt=fmt)
    body = buf.getvalue().encode()
    header = " ".join(DUMP_NAMES[c] for c in names)
    b = meta["box"]
    with open(path, "wb") as fh:
        for s in range(nsnap):
            step = 1000 * (s + 1)
            fh.write((f"ITEM: TIME\n{step * dt!r}\nITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\n"
                      f"ITEM: BOX BOUNDS pp pp fm\n{b[0][0]!r} {b[0][1]!r}\n{b[1][0]!r} {b[1][1]!r}\n"
                      f"{b[2][0]!r} {b[2][1]!r}\nITEM: ATOMS {header}\n").encode())
            fh.write(body)


def child(args):
    """One measurement in this (fresh) process: prints a JSON line."""
    from granflow.cg import profiles

    out = {}
    if args.what in ("cg", "twin"):
        small = Path(args.child).with_name("warmup.parquet")
        profiles.write_profiles(profiles.coarse_grain(small), small.with_suffix(".nc"))  # numba compiled/cached
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t, c = time.perf_counter(), time.process_time()
        if args.what == "cg":
            ds = profiles.coarse_grain(args.child)
        else:
            from granflow.cg.reference.inmemory import coarse_grain_in_memory

            P, meta = profiles.read_particles(args.child)
            ds = coarse_grain_in_memory(P, meta)
        profiles.write_profiles(ds, Path(args.child).with_suffix(f".{args.what}.nc"))
        out["rows"] = int(ds.attrs["n_snapshots"]) * args.n
    else:
        from granflow.io import parse

        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t, c = time.perf_counter(), time.process_time()
        parse.parse_particles(args.child, Path(args.child).with_suffix(".parsed.parquet"),
                              metadata={"gravity": [0, 0, -9.81], "rho_p": 2500.0})
        out["rows"] = args.n * args.nsnap
    out.update(wall=time.perf_counter() - t, cpu=time.process_time() - c, rss0_mb=rss0 / 1024,
               rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    print(json.dumps(out))


def run_child(what, path, n, nsnap):
    cmd = [sys.executable, "-m", "benchmarks.bench_stream", "--child", str(path), "--what", what, "--n", str(n),
           "--nsnap", str(nsnap)]
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    la0 = load()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True, cwd=ROOT)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    r["load"] = f"{la0} -> {load()}"
    return r


def sizes(spec):
    return [(int(float(a)), int(b)) for a, b in (s.split(":") for s in spec.split(",") if s)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frame", help="a real particles.parquet whose first frame is tiled")
    ap.add_argument("--out", default="/tmp/granflow_bench_stream")
    ap.add_argument("--sizes", default="1e4:50,1e4:200,1e4:800,1e5:100")
    ap.add_argument("--twin", default="1e4:50,1e4:200")
    ap.add_argument("--parse", default="1e4:50,1e4:200,1e4:800")
    ap.add_argument("--keep", action="store_true", help="keep the generated files")
    ap.add_argument("--child")
    ap.add_argument("--what", default="cg")
    ap.add_argument("--n", type=int, default=0)
    ap.add_argument("--nsnap", type=int, default=0)
    args = ap.parse_args()
    if args.child:
        return child(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"uptime load {load()}; NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}; frame from {args.frame}")
    cols, meta = tiled_frame(args.frame, 2000)
    write_parquet(out / "warmup.parquet", cols, meta, 4)
    rows = []
    for kind, spec in (("cg", args.sizes), ("twin", args.twin), ("parse", args.parse)):
        for n_target, nsnap in sizes(spec):
            cols, meta = tiled_frame(args.frame, n_target)
            n = len(cols["id"])
            if kind == "parse":
                path = out / f"p_{n}_{nsnap}.dump"
                write_dump(path, cols, meta, nsnap)
            else:
                path = out / f"p_{n}_{nsnap}.parquet"
                if not path.exists():
                    write_parquet(path, cols, meta, nsnap)
            r = run_child(kind, path, n, nsnap)
            r.update(kind=kind, n=n, nsnap=nsnap, file_mb=path.stat().st_size / 2**20)
            rows.append(r)
            print(f"{kind:6s} N={n:>7d} snapshots={nsnap:>4d} file {r['file_mb']:7.0f} MB: "
                  f"peak RSS {r['rss_mb']:7.0f} MB "
                  f"(after imports {r['rss0_mb']:5.0f}), {r['wall']:6.2f} s wall, {r['cpu']:6.2f} s CPU, "
                  f"{r['rows'] / r['wall']:9.3g} particle-snapshots/s wall, {r['rows'] / r['cpu']:9.3g} /CPU-s; "
                  f"load {r['load']}", flush=True)
            if kind == "parse" and not args.keep:
                path.unlink()
    for kind in ("cg", "twin", "parse"):
        sel = [r for r in rows if r["kind"] == kind and r["n"] < 50_000]
        if len(sel) > 1:
            rss = [r["rss_mb"] for r in sel]
            print(f"{kind}: peak RSS at ~1e4 grains, {sel[0]['nsnap']} .. {sel[-1]['nsnap']} snapshots: "
                  f"{min(rss):.0f} .. {max(rss):.0f} MB, max/min = {max(rss) / min(rss):.3f}")
    print(f"load at the end {load()}")
    if not args.keep:
        for p in out.glob("p_*"):
            p.unlink()


if __name__ == "__main__":
    main()
