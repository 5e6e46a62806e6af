"""Coarse-graining throughput: numba kernels vs the plain numpy twin, in one process.

Synthetic dense bed (periodic 25d x 25d, ~10^4 particles, 40 d deep, 3 contact pairs per
particle), 100 snapshots = 10^6 particle-snapshots, all fields, each stress method,
gaussian w = d (dz = d/2), point weighting. Reports medians (of 5 interleaved repeats for
the kernels, wall and process CPU time, with the load average), in particle-snapshots
per second, for
  * kernels: granflow.cg.particle_sums (+ contact_sums) on all snapshots, now and
    "before" (src/granflow/cg.py at git BENCH_CG_BEFORE, default fc51550, imported from
    a temp file in the same process, timed interleaved); for the contact method also
    with the pairwise reference (tests/cg_pairwise_reference.py) and contact_sums
    alone, and
  * end to end: the synthetic set written as particles.parquet / contacts.parquet with
    `granflow parse`'s writer options (row groups of 128k rows,
    granflow.io.parquet.WRITER_OPTIONS: LZ4, dictionaries, statistics on step only), then
    granflow.cg.profiles.coarse_grain on
    the paths (streamed: reading, sums, averaging, blocks) and write_profiles (NetCDF),
    beside the same at git `--baseline` (default main: that revision's src/granflow,
    imported in this process under its own name and set aside, timed interleaved, its
    profiles compared) and the pre-streaming in-memory twin
    (tests/profiles_inmemory_twin.py) on the pandas tables read from the same files,
  * with `--fresh`, the same end to end in fresh child processes (now and `--baseline`,
    3 rounds of 3 runs, interleaved): as `granflow coarse-grain` runs, its own first
    kernel starting numba's threads (in this process they are started once, as
    coarse_grain starts them, so the in-process "before" runs with sleeping idle
    workers too; the fresh processes show what the workflow gets),
  * where the end-to-end time goes (`--stages`): each stage timed inside one run of the
    current code (scan, waiting for the reader thread, particle_field_sums (the sums with
    the per-particle quantities formed in the kernel), contact_stress, derivation +
    blocks + checks, NetCDF), and the reading alone (the chunks without the sums; the
    parquet decode of the same columns; the file's bytes),
  * with `--lateral-cell-d D`, the streamed end to end with T_cell about lateral cells of
    side D d, interleaved with the rest (its "speed-up now over" line is T_cell's cost),
    and at `--baseline` too where that revision has T_cell (its profiles compared),
and the numpy twin (tests/cg_numpy_twin.py) on a few snapshots, scaled.
Prints figures, no pass/fail. Run: NUMBA_NUM_THREADS=2 .venv/bin/python -m benchmarks.bench_cg
[--baseline REV] [--fresh] [--stages] [--snapshots 100] [--stress virial,contact] [--e2e-only] [--repeats 5]
[--lateral-cell-d D]
"""

from __future__ import annotations

import inspect
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "2")  # before numba is imported

import numba  # noqa: E402  (after NUMBA_NUM_THREADS is set)
import numpy as np  # noqa: E402  (after NUMBA_NUM_THREADS is set)
import pandas as pd  # noqa: E402  (after NUMBA_NUM_THREADS is set)

from granflow import cg  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.cg import profiles  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.cg import stream as cgstream  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.cg.reference import numpy_twin as twin  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.cg.reference.inmemory import coarse_grain_in_memory  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.cg.reference.pairwise import contact_sums_pairwise  # noqa: E402  (after NUMBA_NUM_THREADS is set)

# how `granflow parse` wrote the parquet files before granflow.io.parquet.WRITER_OPTIONS
# (snappy, fewer dictionaries): a --baseline without them reads files written so
LEGACY_WRITER_OPTIONS = dict(compression="snappy", use_dictionary=["type", "step", "frozen", "i", "j"],
                             write_statistics=["step"], store_schema=False)


def write_parquet(P, C, meta, folder, options):
    """The synthetic tables as particles.parquet / contacts.parquet, written as `granflow parse`
    writes them (granflow metadata, 128k-row groups, the writer options given)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from granflow.io.parquet import ROWS_PER_GROUP

    Path(folder).mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in (("particles", P), ("contacts", C)):
        tab = pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(None)
        path = Path(folder) / f"{name}.parquet"
        with pq.ParquetWriter(path, tab.schema, **options) as writer:
            writer.write_table(tab, row_group_size=ROWS_PER_GROUP)
            writer.add_key_value_metadata({"granflow": json.dumps(meta)})
        paths.append(path)
    return paths


def synthetic(n=10_000, nsnap=100, d=1e-3, seed=0):
    rng = np.random.default_rng(seed)
    L, H = 25 * d, 40 * d
    m = 2500 * np.pi * d**3 / 6
    parts, conts = [], []
    for s in range(nsnap):
        z = np.sort(rng.uniform(0, H, n))
        v = np.column_stack([z * 20 + 0.01 * rng.normal(size=n), 0.01 * rng.normal(size=n), 0.01 * rng.normal(size=n)])
        i = np.repeat(np.arange(n), 3)
        j = np.clip(i + rng.integers(1, 40, i.size), 0, n - 1)
        keep = i != j
        i, j = i[keep], j[keep]
        rz = z[i] - z[j]
        rz = np.clip(rz, -0.95 * d, 0.95 * d)
        ang = rng.uniform(0, 2 * np.pi, i.size)
        rh = np.sqrt(d * d - rz * rz)
        r = np.column_stack([rh * np.cos(ang), rh * np.sin(ang), rz])
        f = rng.normal(size=(i.size, 3)) * 1e-3
        S = np.zeros((n, 6))
        ids = np.arange(1, n + 1)
        parts.append(pd.DataFrame(dict(step=s, time=s * 1e-3, id=ids, type=1, x=rng.uniform(0, L, n),
                                       y=rng.uniform(0, L, n), z=z, vx=v[:, 0], vy=v[:, 1], vz=v[:, 2], omegax=0.0,
                                       omegay=0.0, omegaz=0.0, diameter=d, mass=m, fx=0.0, fy=0.0, fz=0.0,
                                       sxx=S[:, 0] - 1e-9, syy=S[:, 1] - 1e-9, szz=S[:, 2] - 2e-9, sxy=0.0,
                                       sxz=1e-10, syz=0.0, frozen=z < 2 * d)))
        conts.append(pd.DataFrame(dict(step=s, i=ids[i], j=ids[j], fx=f[:, 0], fy=f[:, 1], fz=f[:, 2],
                                       dx=r[:, 0], dy=r[:, 1], dz=r[:, 2])))
    meta = {"box": [[0, L], [0, L], [0, H]], "periodic": [True, True, False], "gravity": [0, 0, -9.81], "rho_p": 2500}
    return pd.concat(parts, ignore_index=True), pd.concat(conts, ignore_index=True), meta, d


def arrays(P, C, stress):
    P = P.sort_values(["step", "id"])
    steps, first = np.unique(P.step.to_numpy(), return_index=True)
    off = np.append(first, len(P)).astype(np.int64)
    m, dd = P.mass.to_numpy() * ~P.frozen.to_numpy(), P.diameter.to_numpy()
    vx, vy, vz = P.vx.to_numpy(), P.vy.to_numpy(), P.vz.to_numpy()
    cols = [m, np.pi * dd**3 / 6, m * vx, m * vy, m * vz, m * vx * vx, m * vy * vy, m * vz * vz, m * vx * vy,
            m * vx * vz, m * vy * vz, m * dd]
    if stress == "virial":
        cols += [P[c].to_numpy() for c in profiles.VIRIAL_COLUMNS]
    vals = np.ascontiguousarray(np.column_stack(cols))
    C = C.sort_values("step")
    n = P.groupby("step").size().iloc[0]  # same ids 1..n in every snapshot
    base = (C.step.to_numpy() - steps[0]) * n
    ci, cj = base + C.i.to_numpy() - 1, base + C.j.to_numpy() - 1
    coff = np.searchsorted(C.step.to_numpy(), np.append(steps, steps[-1] + 1)).astype(np.int64)
    return (off, P.z.to_numpy(), 0.5 * dd, vals, coff, ci, cj, np.ascontiguousarray(C[["fx", "fy", "fz"]].to_numpy()),
            np.ascontiguousarray(C[["dx", "dy", "dz"]].to_numpy()))


def median_time(fn, repeats=3, cpu=False):
    """Median wall time (or process CPU time, all threads summed, with cpu=True)."""
    clock = time.process_time if cpu else time.perf_counter
    ts = []
    for _ in range(repeats):
        t = clock()
        fn()
        ts.append(clock() - t)
    return float(np.median(ts))


def interleaved(fns, repeats=5):
    """Median (wall, CPU) seconds of each fn, the fns run alternately so that they see the same load."""
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return {k: (float(np.median(wall[k])), float(np.median(cpu[k]))) for k in fns}


def baseline_module(rev):
    """granflow.cg as of git revision `rev` (the "before" code), imported from a temp file; None if unavailable."""
    import importlib.util
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "show", f"{rev}:src/granflow/cg.py"], cwd=root, capture_output=True, text=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp(prefix="cg_before_")) / "cg_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("cg_before", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["cg_before"] = mod  # dataclasses look the module up
    spec.loader.exec_module(mod)
    return mod


CHILD = """
import json, sys, time
try:
    from granflow.cg import profiles
except ImportError:  # a source tree from before the packages
    from granflow import profiles
ppath, cpath, stress, nc, repeats = sys.argv[1], sys.argv[2] or None, sys.argv[3], sys.argv[4], int(sys.argv[5])
wall, cpu = [], []
for k in range(repeats + 1):  # the first run loads numba's cache
    t, c = time.perf_counter(), time.process_time()
    ds = profiles.coarse_grain(ppath, None, cpath if stress == "contact" else None, kernel="gaussian", width_d=1.0,
                               stress=stress)
    profiles.write_profiles(ds, nc)
    if k:
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
print(json.dumps({"file": profiles.__file__, "wall": wall, "cpu": cpu}))
"""


def fresh_processes(srcs, stress, nc, rounds=3, repeats=3):
    """End to end in fresh child processes (as `granflow coarse-grain` runs: its first parallel kernel
    starts numba's threads), one per source tree and round, interleaved; median (wall, CPU) each.

    srcs: name -> (source tree, particles.parquet, contacts.parquet or None)."""
    import json
    import subprocess

    out = {k: ([], []) for k in srcs}
    for _ in range(rounds):
        for name, (src, ppath, cpath) in srcs.items():
            env = dict(os.environ, PYTHONPATH=str(src))
            env.pop("OMP_WAIT_POLICY", None)
            res = subprocess.run([sys.executable, "-c", CHILD, str(ppath), str(cpath or ""), stress, str(nc),
                                  str(repeats)], env=env, capture_output=True, text=True, check=True)
            got = json.loads(res.stdout.strip().splitlines()[-1])
            assert got["file"].startswith(str(src)), (got["file"], src)
            out[name][0].extend(got["wall"])
            out[name][1].extend(got["cpu"])
    return {k: (float(np.median(w)), float(np.median(c))) for k, (w, c) in out.items()}


def source_tree(module) -> Path:
    """The folder that holds the `granflow` package a granflow module was imported from."""
    path = Path(module.__file__).resolve()
    while path.name != "granflow":
        path = path.parent
    return path.parent


def baseline_granflow(rev):
    """(granflow.cg.profiles, the parquet writer options of its parse) as of git `rev` (its
    src/granflow and config schema), or (None, None) if unavailable.

    The package is extracted to a temp folder and imported under its own name (found in
    that folder alone, sys.path untouched), then its modules are taken out of sys.modules
    again and the current ones put back: the old functions keep their own module globals,
    so both versions run in this process. Either layout of the package is read (the stage
    modules at the top, or in their packages)."""
    import importlib
    import importlib.machinery
    import importlib.util
    import io
    import subprocess
    import tarfile
    import tempfile

    root = Path(__file__).resolve().parents[1]
    try:
        data = subprocess.run(["git", "archive", rev, "src/granflow", "workflow/schemas"], cwd=root,
                              capture_output=True,
                              check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None, None
    tmp = Path(tempfile.mkdtemp(prefix="granflow_before_"))
    tarfile.open(fileobj=io.BytesIO(data)).extractall(tmp, filter="data")
    mine = lambda k: k == "granflow" or k.startswith("granflow.")
    current = {k: sys.modules.pop(k) for k in list(sys.modules) if mine(k)}

    def first(*names):
        for name in names:
            try:
                return importlib.import_module(name)
            except ModuleNotFoundError:
                continue
        raise ModuleNotFoundError(f"none of {names} at git {rev}")

    try:
        spec = importlib.machinery.PathFinder.find_spec("granflow", [str(tmp / "src")])
        package = importlib.util.module_from_spec(spec)
        sys.modules["granflow"] = package  # its submodules are then found below its own __path__
        spec.loader.exec_module(package)
        before = first("granflow.cg.profiles", "granflow.profiles")
        options = getattr(first("granflow.io.parquet", "granflow.parquetout"), "WRITER_OPTIONS", LEGACY_WRITER_OPTIONS)
    finally:
        for k in [k for k in sys.modules if mine(k)]:
            del sys.modules[k]
        sys.modules.update(current)
    return before, options


def max_rel_diff(a, b):
    """Largest |a - b| over its scale, over every variable of two profile Datasets (inf where their
    NaNs differ). The scale, as tests/test_cg.py's: a field's largest |b|; a SEM's, its field's (a
    constant field's SEM is round-off); a stress component's, the largest component's."""
    stress = [v for v in b.data_vars if v.startswith("sigma_") and not v.endswith("_sem")]
    worst = 0.0
    for v in b.data_vars:
        x, y = a[v].values, b[v].values
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            return float("inf")
        name = v.removesuffix("_sem")
        base = np.stack([b[c].values for c in stress]) if name.startswith("sigma_") else b[name].values
        scale = np.nanmax(np.abs(base)) if np.isfinite(base).any() else 0.0
        if scale > 0 and np.isfinite(x).any():
            worst = max(worst, float(np.nanmax(np.abs(x - y)) / scale))
    return worst


def stages(ppath, cpath, stress, nc, nps):
    """Where one end-to-end run of the current code spends its time (wall; the reader thread overlaps)."""
    import pyarrow.parquet as pq

    from granflow.io import snapshots

    spent = {}
    in_scan = [False]

    def timed(mod, name, label=None):
        fn = getattr(mod, name)

        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                key = label or name
                spent[key] = spent.get(key, 0.0) + time.perf_counter() - t
        return fn, wrapper

    def scan(*a, **k):
        in_scan[0] = True
        try:
            return scan_fn(*a, **k)
        finally:
            in_scan[0] = False

    def ahead(gen):
        it = ahead_fn(gen)
        while True:
            t = time.perf_counter()
            item = next(it, None)
            key = "  of which waiting for the reader" if in_scan[0] else "waiting for the reader thread"
            spent[key] = spent.get(key, 0.0) + time.perf_counter() - t
            if item is None:
                return
            yield item

    patches = [(cg, "particle_field_sums", None), (cgstream, "contact_stress", None),
               (profiles, "derive", "derive (mean and blocks)"), (cgstream, "scan", "scan (first pass)")]
    saved = []
    for mod, name, label in patches:
        fn, wrapper = timed(mod, name, label)
        saved.append((mod, name, fn))
        setattr(mod, name, wrapper)
    scan_fn, cgstream.scan = cgstream.scan, scan
    ahead_fn, snapshots.read_ahead = snapshots.read_ahead, ahead
    try:
        t0 = time.perf_counter()
        ds = profiles.coarse_grain(ppath, None, cpath if stress == "contact" else None, kernel="gaussian",
                                   width_d=1.0, stress=stress)
        t1 = time.perf_counter()
        profiles.write_profiles(ds, nc)
        t2 = time.perf_counter()
    finally:
        snapshots.read_ahead = ahead_fn
        cgstream.scan = scan_fn
        for mod, name, fn in saved:
            setattr(mod, name, fn)
    spent["write_profiles (NetCDF)"] = t2 - t1
    total = t2 - t0
    spent["rest (Python, copies, attributes)"] = total - sum(v for k, v in spent.items() if not k.startswith(" "))
    print(f"  stages of one end-to-end run ({stress}), {total:.3f} s wall = {nps / total:.3g} /s:")
    for k, v in spent.items():
        print(f"    {k:40s} {v:7.3f} s {100 * v / total:5.1f} %")
    # the reading alone: the chunks of the second pass without the sums, and the decode alone
    names = [c for c in cgstream.CG_COLUMNS if c != "step"] + (profiles.VIRIAL_COLUMNS if stress == "virial" else [])
    src = snapshots.ParticleSource(ppath)
    pf = pq.ParquetFile(ppath)
    cols = list(dict.fromkeys(["step", "id", *names]))
    alone = interleaved({
        "chunks alone (read, columns, carry-over, checks)": lambda: [None for _ in src.chunks(names, ahead=False)],
        "parquet decode alone (same columns)": lambda: [pf.read_row_group(g, columns=cols, use_threads=False)
                                                        for g in range(pf.num_row_groups)],
        "scan alone": lambda: cgstream.scan(src, None, None, snapshots.CHUNK_ROWS)},
        repeats=3)
    mb = sum(pf.metadata.row_group(g).column(pf.schema_arrow.names.index(c)).total_compressed_size
             for g in range(pf.num_row_groups) for c in cols) / 1e6
    for k, (w, c) in alone.items():
        print(f"    {k:48s} {w:7.3f} s wall, {c:7.3f} s CPU = {nps / w:9.3g} rows/s "
              f"({mb:.0f} MB compressed read)" if "decode" in k else
              f"    {k:48s} {w:7.3f} s wall, {c:7.3f} s CPU = {nps / w:9.3g} rows/s")


def loadavg():
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def end_to_end(stress, e2e, e2e_in_memory, before, nps, nth, kernels, args, paths, before_paths):
    """Interleaved end-to-end timings: now, git --baseline (on the files its parse writes), the
    in-memory twin; then --stages."""
    now = e2e()
    fns = {"streamed (now)": e2e}
    if before is not None:
        ref = e2e(before, paths=before_paths)
        fns[f"streamed (git {args.baseline})"] = lambda: e2e(before, paths=before_paths)
        print(f"  {stress}: profiles now vs git {args.baseline}: max |diff| / max |before| = "
              f"{max_rel_diff(now, ref):.2e}")
    fns["in memory (pre-streaming twin)"] = e2e_in_memory
    if args.lateral_cell_d:
        cell = args.lateral_cell_d
        fns[f"streamed (now), T_cell {cell:g} d"] = lambda: e2e(lateral_cell_d=cell)
        if before is not None and "lateral_cell_d" in inspect.signature(before.coarse_grain).parameters:
            tc_now, tc_ref = e2e(lateral_cell_d=cell), e2e(before, paths=before_paths, lateral_cell_d=cell)
            print(f"  {stress}: T_cell now vs git {args.baseline}: max |diff| / max |before| = "
                  f"{max_rel_diff(tc_now, tc_ref):.2e}")
            fns[f"streamed (git {args.baseline}), T_cell {cell:g} d"] = (
                lambda: e2e(before, paths=before_paths, lateral_cell_d=cell))
    la0 = loadavg()
    res = interleaved(fns, repeats=args.repeats)
    print(f"  end to end, parquet -> NetCDF ({stress}; median of {args.repeats}, interleaved; load average "
          f"{la0} before, {loadavg()} after):")
    for name, (t_e, t_ec) in res.items():
        line = (f"    {name:32s} {nps / t_e:9.3g} /s wall ({t_e:.3f} s), {nps / t_ec:9.3g} /CPU-s "
                f"(x{nth} = {nth * nps / t_ec:9.3g} /s uncontended)")
        if kernels is not None:
            line += f"; end to end / kernels: wall {t_e / kernels[0]:5.2f}x, CPU {t_ec / kernels[1]:5.2f}x"
        print(line)
    t_now = res["streamed (now)"]
    for name, (t_e, t_ec) in res.items():
        if name != "streamed (now)":
            print(f"    speed-up now over {name:26s} wall x{t_e / t_now[0]:5.2f}, CPU x{t_ec / t_now[1]:5.2f}")
    cells = [name for name in res if "T_cell" in name]
    if len(cells) == 2:  # T_cell now, T_cell at --baseline
        (a, ac), (b, bc) = res[cells[0]], res[cells[1]]
        print(f"    T_cell: speed-up now over git {args.baseline:12s} wall x{b / a:5.2f}, CPU x{bc / ac:5.2f}")
    ppath, cpath, tmp = paths
    if args.fresh and before is not None:
        contact = stress == "contact"
        srcs = {"fresh processes (now)": (source_tree(profiles), ppath, cpath if contact else None),
                f"fresh processes (git {args.baseline})": (source_tree(before), before_paths[0],
                                                           before_paths[1] if contact else None)}
        la0 = loadavg()
        fr = fresh_processes(srcs, stress, Path(tmp) / f"{stress}_fresh.nc")
        print(f"  end to end in fresh processes ({stress}; median of 3 x 3, interleaved; load average {la0} "
              f"before, {loadavg()} after):")
        for name, (t_e, t_ec) in fr.items():
            print(f"    {name:32s} {nps / t_e:9.3g} /s wall ({t_e:.3f} s), {nps / t_ec:9.3g} /CPU-s "
                  f"(x{nth} = {nth * nps / t_ec:9.3g} /s uncontended)")
        (a, ac), (b, bc) = fr.values()
        print(f"    speed-up now over git {args.baseline:19s} wall x{b / a:5.2f}, CPU x{bc / ac:5.2f}")
    if args.stages:
        stages(ppath, cpath, stress, Path(tmp) / f"{stress}_stages.nc", nps)


def main():
    import argparse
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="main", help="git revision of the end-to-end 'before' (default main)")
    ap.add_argument("--stages", action="store_true", help="print where the end-to-end time goes")
    ap.add_argument("--snapshots", type=int, default=100, help="snapshots of 10^4 grains (default 100)")
    ap.add_argument("--stress", default="virial,contact", help="stress methods (default virial,contact)")
    ap.add_argument("--e2e-only", action="store_true", help="skip the kernel-only and numpy-twin timings")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved end-to-end repeats (default 5)")
    ap.add_argument("--lateral-cell-d", type=float, default=None,
                    help="also end to end with T_cell about lateral cells of this side (in d), interleaved")
    ap.add_argument("--fresh", action="store_true",
                    help="also end to end in fresh processes, now and --baseline interleaved (3 x 3 runs each)")
    args = ap.parse_args()
    from granflow.io.parquet import WRITER_OPTIONS

    before, before_options = baseline_granflow(args.baseline) if args.baseline else (None, None)
    print(f"end to end before = src/granflow at git {args.baseline}" if before is not None
          else f"end to end before: git {args.baseline} unavailable")

    P, C, meta, d = synthetic(nsnap=args.snapshots)
    tmp = tempfile.mkdtemp(prefix="bench_cg_")
    ppath, cpath = write_parquet(P, C, meta, tmp, WRITER_OPTIONS)
    before_paths = (ppath, cpath)
    if before is not None and before_options != WRITER_OPTIONS:
        before_paths = write_parquet(P, C, meta, Path(tmp) / "before", before_options)
        mb = lambda p: p.stat().st_size / 1e6
        print(f"git {args.baseline} reads the files its parse writes ({before_options['compression']}): "
              f"particles {mb(before_paths[0]):.1f} MB, contacts {mb(before_paths[1]):.1f} MB; now "
              f"({WRITER_OPTIONS['compression']}) {mb(ppath):.1f} MB, {mb(cpath):.1f} MB")
    nps = len(P)
    print(f"numba threads: {numba.get_num_threads()}; {nps:.3g} particle-snapshots, {len(C):.3g} contact-snapshots, "
          f"{P.step.nunique()} snapshots")
    kern, dz = cg.make_kernel("gaussian", d)
    grid = cg.make_grid(P.z.min(), P.z.max(), kern, dz)
    kp = kern.params(dz)
    qn, qw = np.zeros(1), np.ones(1)
    w, c = twin.kernel_wc("gaussian", d, kern.cutoff)
    print(f"grid: {grid.nz} points, dz = {dz / d:.2f} d, kernel reach {kern.reach / d:.2f} d")
    nth = numba.get_num_threads()
    rev = os.environ.get("BENCH_CG_BEFORE", "fc51550")  # commit before the per-particle contact sums / moments
    old = baseline_module(rev)
    print(f"before = granflow/cg.py at git {rev}" if old else f"before: git {rev} unavailable, pairwise reference only")
    for stress in args.stress.split(","):
        nc = Path(tmp) / f"{stress}.nc"

        def e2e(mod=profiles, stress=stress, nc=nc, paths=(ppath, cpath), **extra):
            ds = mod.coarse_grain(paths[0], None, paths[1] if stress == "contact" else None, kernel="gaussian",
                                  width_d=1.0, stress=stress, **extra)
            mod.write_profiles(ds, nc)
            return ds

        def e2e_in_memory():
            Pm, mm = profiles.read_particles(ppath)
            Cm = profiles.read_contacts(cpath) if stress == "contact" else None
            ds = coarse_grain_in_memory(Pm, mm, Cm, kernel="gaussian", width_d=1.0, stress=stress)
            profiles.write_profiles(ds, nc)

        if args.e2e_only:
            end_to_end(stress, e2e, e2e_in_memory, before, nps, nth, None, args, (ppath, cpath, tmp), before_paths)
            continue
        off, z, rad, vals, coff, ci, cj, f, r = arrays(P, C, stress)

        def particles():
            cg.particle_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, rad, vals, qn, qw, False)

        def contacts(pairwise=False):
            fn = contact_sums_pairwise if pairwise else cg.contact_sums
            fn(grid.z0, dz, grid.nz, kern.kind, kp, off, z, coff, ci, cj, f, r)

        fns = {"kernels": particles} if stress == "virial" else {
            "kernels": lambda: (particles(), contacts()),
            "kernels, pairwise contact_sums": lambda: (particles(), contacts(True)),
            "contact_sums alone": contacts,
            "contact_sums alone, pairwise": lambda: contacts(True)}
        if old is not None:
            def particles_old():
                old.particle_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, rad, vals, qn, qw, False)

            def contacts_old():
                old.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, coff, ci, cj, f, r)

            if stress == "virial":
                fns["kernels (before)"] = particles_old
            else:
                fns["kernels (before)"] = lambda: (particles_old(), contacts_old())
                fns["contact_sums alone (before)"] = contacts_old
        for fn in fns.values():
            fn()  # compile / warm up
        la0 = loadavg()
        res = interleaved(fns)
        la1 = loadavg()
        nsub = 3  # twin on the first snapshots, scaled
        soff, scoff = off[: nsub + 1], coff[: nsub + 1]

        def run_twin():
            twin.particle_sums(grid.z, "gaussian", w, c, kern.window, soff, z, rad, vals, qn, qw)
            if stress == "contact":
                twin.contact_sums(grid.z, "gaussian", w, c, kern.window, cg.SMALL_RZ * kern.scale, scoff, z,
                                  ci, cj, f, r)

        tw = interleaved({"twin": run_twin}, repeats=1)["twin"]
        t_tw, t_tw_cpu = (t * (nps / soff[-1]) for t in tw)
        print(f"{stress}: load average {la0} before, {la1} after the numba timings (median of 5, interleaved)")
        for name, (t_nb, t_cpu) in res.items():
            line = (f"  {name:40s} {nps / t_nb:9.3g} /s wall, {nps / t_cpu:9.3g} /CPU-s "
                    f"(x{nth} threads = {nth * nps / t_cpu:9.3g} /s uncontended)")
            if name == "kernels":
                line += (f" | numpy twin {nps / t_tw:9.3g} /s wall, {nps / t_tw_cpu:9.3g} /CPU-s | "
                         f"ratio wall {t_tw / t_nb:6.1f}x, CPU {t_tw_cpu / t_cpu:6.1f}x")
            print(line)
        for name in res:
            if name.endswith("(before)"):
                (a, ac), (b, bc) = res[name.replace(" (before)", "")], res[name]
                print(f"  speed-up of {name.replace(' (before)', ''):30s} wall x{b / a:5.2f}, CPU x{bc / ac:5.2f}")
        if old is not None:
            fn = (lambda m: m.particle_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, rad, vals, qn, qw, False))
            a, b = fn(cg), fn(old)
            rel = np.abs(a - b).max() / np.abs(b).max()
            print(f"  particle_sums now vs before: max |diff| / max |before| = {rel:.2e}")
        if stress == "contact":
            got = cg.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, off, z, coff, ci, cj, f, r)
            ref = contact_sums_pairwise(grid.z0, dz, grid.nz, kern.kind, kp, off, z, coff, ci, cj, f, r)
            print(f"  per-particle vs pairwise contact_sums: max |diff| / max |pairwise| = "
                  f"{np.abs(got - ref).max() / np.abs(ref).max():.2e}")
        end_to_end(stress, e2e, e2e_in_memory, before, nps, nth, res["kernels"], args, (ppath, cpath, tmp),
                   before_paths)
    print(f"load average at the end: {loadavg()}")


if __name__ == "__main__":
    main()
