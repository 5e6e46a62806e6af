"""How the cost of each stage grows with particle count: lmp, parse, coarse-grain.

For N of about 1e3 .. 1e6 particles, one couette scene of granflow.config.sweep (default config
contact law: kappa 2000, t_c/dt = 25, P = 200 Pa, V = 0.1 m/s) with lx_d, ly_d, h_d scaled
by the same factor s from the default 10 x 8 x 12 (1386 grains at s = 1). The rendered
input (granflow.lammps.render.render) is shortened to a FIXED number of steps per size:

    run 0                  (the initial-overlap check)
    run SETTLE             prepare (compaction under the plate)
    run SETTLE             steady (the plate moves at V)
    run SAMPLE             sample, a particle dump every SAMPLE/FRAMES steps (FRAMES+1 frames)

with thermo and the `fix halt` guards every 50 steps (production runs have ~200 thermo
rows per run, i.e. one every >= 50 steps; the rendered every-step thermo of a 200-step
run would time `compute pair/local` instead of the integrator). All steps start from the
jittered lattice, so the contact network is sparser than in steady dense flow: the
per-atom-step cost here is a lower bound on that of production runs, and its growth
with N is what is measured.

Stages and what is timed (wall, perf_counter; lmp on 1 rank, OMP_NUM_THREADS=1):
  lmp      "Loop time" of the prepare + steady + sample runs from log.lammps (per phase
           too), and the whole process (setup: create_atoms, neighbour lists, run 0)
  parse    granflow.io.parse.parse_particles(particles.bin -> particles.parquet)
  cg       granflow.cg.profiles.coarse_grain(particles.parquet) streamed + write_profiles
           (gaussian w = d, virial, point weighting; numba compiled beforehand)
parse and cg each run in a fresh child process (timed inside it, imports excluded); the
peak RSS of lmp and of each child is its own VmHWM (/proc, polled every 50 ms).
Each size is run REPEATS times (default 3 up to 1e5 particles, 1 above) and medians are
quoted; /proc/loadavg is recorded before and after every size. The exponent b of
cost ~ N^b is a least-squares line in log-log, over all sizes and over N >= 1e4 (the
small sizes carry fixed overheads). Finally `snakemake -n` on a 1000-case couette sweep
(vary V x P 10 x 10, seeds 1..10) is timed (--dry-run-cases 0 skips it).

Run: .venv/bin/python -m benchmarks.bench_scale [--sizes 1e3 1e4 1e5 1e6] [--json out.json]
Prints a table, no pass/fail. About 5-8 minutes on 2 shared cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

os.environ.setdefault("NUMBA_NUM_THREADS", "2")  # before granflow imports numba

from granflow.cg import profiles  # noqa: E402  (after NUMBA_NUM_THREADS is set)
from granflow.config.sweep import COMMON_DEFAULTS, FLOW_DEFAULTS, expand, geometry  # noqa: E402  (after NUMBA_NUM_THREADS)
from granflow.lammps.render import render  # noqa: E402  (after NUMBA_NUM_THREADS is set)

ROOT = Path(__file__).resolve().parents[1]
BASE = {"lx_d": 10.0, "ly_d": 8.0, "h_d": 12.0}
CONTACT = {"kappa": 2000, "steps_per_collision": 25, "P": 200.0, "V": 0.1}
MONITOR_EVERY = 50


def load3() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def n_of_scale(s: float) -> int:
    p = dict(COMMON_DEFAULTS)
    p.update(FLOW_DEFAULTS["couette"])
    p.update({k: v * s for k, v in BASE.items()})
    g = geometry("couette", p)
    return g["n_flow"] + g["n_base"] + g["n_plate"]


def scale_for(n_target: float) -> float:
    s = (n_target / n_of_scale(1.0)) ** (1 / 3)
    for _ in range(3):  # the lattice rounds: correct once or twice
        s *= (n_target / n_of_scale(s)) ** (1 / 3)
    return s


def make_case(s: float):
    base = dict(CONTACT)
    base.update({k: round(v * s, 3) for k, v in BASE.items()})
    base.update(t_prepare=1e-4, t_steady=1e-4, t_sample=1e-4, n_snapshots=2)
    # the sizes are the benchmark's to choose: the config's guard on the case size is lifted
    cfg = {"max_particles": 10**8, "studies": [{"name": "scale", "flow": "couette", "base": base}]}
    return expand(cfg)[0]


def shorten(text: str, settle: int, sample: int, frames: int) -> str:
    """Rewrite the run lengths, thermo/halt intervals and the dump interval."""
    runs = [0, settle, settle, sample]
    count = iter(runs)
    # the template's runs end at set steps (`run N upto`, for restarts); these are counts
    text, n = re.subn(r"^run\s+\d+(\s+upto)?\s*$", lambda m: f"run             {next(count)}", text,
                      flags=re.M)
    assert n == 4, f"expected 4 run lines, found {n}"
    text = re.sub(r"^thermo\s+\d+\s*$", f"thermo          {MONITOR_EVERY}", text, flags=re.M)
    text = re.sub(r"^(fix\s+halt_\w+\s+all\s+halt\s+)\d+", rf"\g<1>{MONITOR_EVERY}", text, flags=re.M)
    text = re.sub(r"^(dump\s+particles\s+all\s+custom\s+)\d+", rf"\g<1>{max(1, sample // frames)}", text,
                  flags=re.M)
    return text


def loop_times(log: str) -> list[tuple[float, int, int]]:
    return [(float(a), int(b), int(c)) for a, b, c in
            re.findall(r"^Loop time of ([0-9.eE+-]+) on \d+ procs for (\d+) steps with (\d+) atoms", log, re.M)]


def _child(code: str, warm: str = "") -> dict:
    """Run `code` in a fresh python (granflow on the path); its wall time (after `warm`) and peak RSS."""
    prog = (f"import json, os, resource, time\nos.environ.setdefault('NUMBA_NUM_THREADS', '2')\n{warm}\n"
            "out = {}\nt0 = time.perf_counter()\n" + code + "\nout['wall'] = time.perf_counter() - t0\n"
            "out['rss_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\nprint(json.dumps(out))")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc, peak = run_peak([sys.executable, "-c", prog], env=env)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["rss_mb"] = peak  # VmHWM of the child itself (ru_maxrss would include the parent's RSS at fork)
    return out


def run_peak(cmd, **kw):
    """Run cmd; (CompletedProcess, peak RSS in MB: the child's VmHWM, polled every 50 ms until it exits)."""
    import threading

    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    peak = [0.0]

    def poll():
        while p.poll() is None:
            try:
                for line in open(f"/proc/{p.pid}/status"):
                    if line.startswith("VmHWM:"):
                        peak[0] = max(peak[0], int(line.split()[1]) / 1024)
            except OSError:
                break
            time.sleep(0.05)

    th = threading.Thread(target=poll, daemon=True)
    th.start()
    out, err = p.communicate()
    th.join()
    return subprocess.CompletedProcess(cmd, p.returncode, out, err), peak[0]


tmp_warm = Path(tempfile.gettempdir()) / f"granflow_bench_scale_warm_{os.getpid()}.parquet"


def warm_numba(tmp: Path) -> None:
    """Compile the coarse-graining kernels once (cache=True: a no-op when cached)."""
    import pandas as pd
    n = 50
    z = np.linspace(0.001, 0.01, n)
    df = pd.DataFrame(dict(step=np.int64(0), time=0.0, id=np.arange(1, n + 1), type=np.int32(1), x=0.0, y=0.0, z=z,
                           vx=0.0, vy=0.0, vz=0.0, omegax=0.0, omegay=0.0, omegaz=0.0, diameter=1e-3, mass=1e-6,
                           fx=0.0, fy=0.0, fz=0.0, sxx=0.0, syy=0.0, szz=0.0, sxy=0.0, sxz=0.0, syz=0.0,
                           frozen=z < 0.002))
    meta = {"box": [[0, 0.01], [0, 0.01], [0, 0.012]], "periodic": [True, True, False],
            "gravity": [0, 0, 0], "rho_p": 2500.0}
    profiles.coarse_grain(df, meta, kernel="gaussian", width_d=1.0, stress="virial", n_blocks=1)
    import pyarrow as pa
    import pyarrow.parquet as pq

    tab = pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata({"granflow": json.dumps(meta)})
    pq.write_table(tab, tmp_warm)


def one_size(n_target: float, folder: Path, args) -> dict:
    s = scale_for(n_target)
    case = make_case(s)
    dv = case.derived
    n = dv["n_particles"]
    folder.mkdir(parents=True, exist_ok=True)
    text = shorten(render(case), args.settle, args.sample, args.frames)
    (folder / "in.lmp").write_text(text)
    steps = 2 * args.settle + args.sample
    repeats = args.repeats if n <= args.repeat_max_n else 1
    rec = {"n": n, "n_flowing": dv["n_flowing"], "scale": s, "steps": steps, "repeats": repeats,
           "lmp_wall": [], "lmp_loop": [], "lmp_phase": [], "parse": [], "cg": [], "cg_read": [],
           "load_before": load3()}
    meta = {"gravity": dv["gravity"], "rho_p": case.parameters["rho_p"], "case": case.name}
    for _ in range(repeats):
        for f in ("particles.bin", "particles.parquet", "log.lammps"):
            (folder / f).unlink(missing_ok=True)
        t0 = time.perf_counter()
        proc, peak = run_peak(["lmp", "-in", "in.lmp", "-log", "log.lammps", "-screen", "none"], cwd=folder,
                              env=dict(os.environ, OMP_NUM_THREADS="1"))
        wall = time.perf_counter() - t0
        rec["lmp_maxrss_mb"] = max(rec.get("lmp_maxrss_mb", 0.0), peak)
        log = (folder / "log.lammps").read_text()
        if proc.returncode != 0 or "GRANFLOW-DONE" not in log:
            raise RuntimeError(f"lmp failed at N={n}:\n" + "\n".join(log.splitlines()[-15:]) + proc.stderr)
        loops = loop_times(log)
        phases = [t for t, st, _ in loops if st > 0]
        assert len(phases) == 3, loops
        rec["lmp_wall"].append(wall)
        rec["lmp_loop"].append(sum(phases))
        rec["lmp_phase"].append(phases)
        pr = _child("from granflow.io import parse\n"
                    f"summ = parse.parse_particles({str(folder / 'particles.bin')!r}, "
                    f"{str(folder / 'particles.parquet')!r}, metadata={meta!r}, "
                    f"frozen_types={list(dv['frozen_types'])!r}, dt={dv['dt']!r})\n"
                    "out.update(frames=summ['n_frames'], rows=summ['n_rows'], bytes=summ['bytes'])")
        rec["parse"].append(pr["wall"])
        rec["parse_rss_mb"] = pr["rss_mb"]
        rec["frames"], rec["rows"], rec["dump_bytes"] = pr["frames"], pr["rows"], pr["bytes"]
        cr = _child("from granflow.cg import profiles\n"
                    f"ds = profiles.coarse_grain({str(folder / 'particles.parquet')!r}, kernel='gaussian', "
                    f"width_d=1.0, stress='virial', weighting='point', n_blocks={min(2, pr['frames'])})\n"
                    f"profiles.write_profiles(ds, {str(folder / 'profiles.nc')!r})",
                    warm=f"from granflow.cg import profiles; profiles.coarse_grain({str(tmp_warm)!r}, n_blocks=1)")
        rec["cg"].append(cr["wall"])
        rec["cg_read"].append(float("nan"))
        rec["cg_rss_mb"] = cr["rss_mb"]
        rec["py_maxrss_mb"] = max(rec["parse_rss_mb"], rec["cg_rss_mb"])
    rec["load_after"] = load3()
    med = statistics.median
    rec["median"] = {
        "lmp_wall": med(rec["lmp_wall"]), "lmp_loop": med(rec["lmp_loop"]),
        "lmp_setup": med([w - lp for w, lp in zip(rec["lmp_wall"], rec["lmp_loop"])]),
        "lmp_phase": [med(x) for x in zip(*rec["lmp_phase"])],
        "s_per_atom_step": med(rec["lmp_loop"]) / (n * steps),
        "parse": med(rec["parse"]), "cg": med(rec["cg"]), "cg_read": med(rec["cg_read"]),
    }
    if not args.keep:
        for f in ("particles.bin", "particles.parquet"):
            (folder / f).unlink(missing_ok=True)
    return rec


def fit(ns, ts) -> float:
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    if len(ns) < 2:
        return float("nan")
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def dry_run(n_values: int, n_seeds: int, tmp: Path) -> dict:
    """Time snakemake -n on a couette sweep of n_values^2 x n_seeds cases."""
    base = yaml.safe_load((ROOT / "config" / "smoke.yaml").read_text())
    base.pop("resolution_study", None)
    base["results"] = str(tmp / "results")
    base["studies"] = [{"name": "couette1k", "flow": "couette",
                        "vary": {"V": [round(0.05 * (i + 1), 4) for i in range(n_values)],
                                 "P": [100.0 + 50.0 * i for i in range(n_values)]},
                        "seeds": list(range(1, n_seeds + 1))}]
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = tmp / "config_dry.yaml"
    cfg.write_text(yaml.safe_dump(base))
    t0 = time.perf_counter()
    cases = expand(base)
    t_expand = time.perf_counter() - t0
    cmd = [str(ROOT / ".venv" / "bin" / "snakemake"), "-n", "-q", "--cores", "2", "-s", str(ROOT / "Snakefile"),
           "--directory", str(tmp), "--configfile", str(cfg)]
    before = load3()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError("snakemake -n failed:\n" + proc.stderr[-3000:])
    return {"cases": len(cases), "seconds": wall, "expand_seconds": t_expand, "load_before": before,
            "load_after": load3(), "command": " ".join(cmd)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[1e3, 1e4, 1e5, 1e6])
    ap.add_argument("--settle", type=int, default=50, help="steps of the prepare and of the steady run")
    ap.add_argument("--sample", type=int, default=300, help="steps of the sample run")
    ap.add_argument("--frames", type=int, default=3, help="dump intervals in the sample run (frames+1 frames)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeat-max-n", type=float, default=2e5, help="sizes above run once")
    ap.add_argument("--dry-run-cases", type=int, default=1000, help="0: skip; else 10 x 10 x seeds")
    ap.add_argument("--workdir", help="keep the runs here (default: a temp dir, removed)")
    ap.add_argument("--keep", action="store_true", help="keep dumps and parquet files")
    ap.add_argument("--json", help="write every figure here")
    args = ap.parse_args(argv)
    if shutil.which("lmp") is None:
        print("lmp not found", file=sys.stderr)
        return 1
    tmp = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="bench_scale_"))
    tmp.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    warm_numba(tmp)
    print(f"# load before: {load3()}  (2 cores; lmp on 1 rank; NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']})")
    recs = []
    for n_target in args.sizes:
        try:
            rec = one_size(n_target, tmp / f"n{n_target:.0e}", args)
        except (MemoryError, RuntimeError, OSError) as exc:
            print(f"# N ~ {n_target:.0e} did not fit/run: {str(exc)[:400]}")
            break
        recs.append(rec)
        m = rec["median"]
        print(f"# N={rec['n']:>8d}: lmp loop {m['lmp_loop']:.3g} s (wall {m['lmp_wall']:.3g} s), parse "
              f"{m['parse']:.3g} s, cg {m['cg']:.3g} s; {rec['frames']} frames, dump {rec['dump_bytes'] / 1e6:.0f} MB;"
              f" peak RSS lmp {rec['lmp_maxrss_mb']:.0f} MB, parse {rec['parse_rss_mb']:.0f} MB, "
              f"cg {rec['cg_rss_mb']:.0f} MB;"
              f" load {rec['load_before']} -> {rec['load_after']}", flush=True)
    ns = [r["n"] for r in recs]
    cols = [("lmp_loop", "lmp loop s"), ("lmp_setup", "lmp setup s"), ("s_per_atom_step", "s/atom-step"),
            ("parse", "parse s"), ("cg", "cg s")]
    rss = [("lmp_maxrss_mb", "lmp RSS"), ("parse_rss_mb", "parse RSS"), ("cg_rss_mb", "cg RSS")]
    print()
    print(f"steps per size: {2 * args.settle + args.sample} ({args.settle} prepare + {args.settle} steady + "
          f"{args.sample} sample), {args.frames + 1} dump frames; medians of the repeats")
    print("| N | repeats | " + " | ".join(c[1] for c in cols) + " | peak RSS lmp / parse / cg, MB | load (1-min) |")
    print("|---" * (len(cols) + 4) + "|")
    for r in recs:
        m = r["median"]
        print(f"| {r['n']} | {r['repeats']} | " + " | ".join(f"{m[k]:.3g}" for k, _ in cols)
              + f" | {r['lmp_maxrss_mb']:.0f} / {r['parse_rss_mb']:.0f} / {r['cg_rss_mb']:.0f}"
              + f" | {r['load_before'][0]:.2f} -> {r['load_after'][0]:.2f} |")
    exps = {}
    for k, _label in cols:
        ts = [r["median"][k] for r in recs]
        big = [(n, t) for n, t in zip(ns, ts) if n >= 1e4]
        exps[k] = {"all": fit(ns, ts), "n_ge_1e4": fit(*zip(*big)) if len(big) >= 2 else float("nan")}
    for k, _label in rss:
        vs = [r[k] for r in recs]
        big = [(n, v) for n, v in zip(ns, vs) if n >= 1e4]
        exps[k] = {"all": fit(ns, vs), "n_ge_1e4": fit(*zip(*big)) if len(big) >= 2 else float("nan")}
    print("peak RSS exponents (N >= 1e4): " + ", ".join(f"{lab} {exps[k]['n_ge_1e4']:.2f}" for k, lab in rss))
    print("| b (all sizes) | | " + " | ".join(f"{exps[k]['all']:.2f}" for k, _ in cols) + " | |")
    print("| b (N >= 1e4) | | " + " | ".join(f"{exps[k]['n_ge_1e4']:.2f}" for k, _ in cols) + " | |")
    phase = [[f"{x:.3g}" for x in r["median"]["lmp_phase"]] for r in recs]
    print("lmp loop per phase (prepare, steady, sample) s:", dict(zip(ns, phase)))
    dry = None
    if args.dry_run_cases:
        seeds = max(1, args.dry_run_cases // 100)
        dry = dry_run(10, seeds, tmp / "dry")
        print(f"snakemake -n on {dry['cases']} cases: {dry['seconds']:.1f} s (expand alone "
              f"{dry['expand_seconds']:.2f} s); load {dry['load_before']} -> {dry['load_after']}")
    print(f"# total {time.perf_counter() - t_start:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"sizes": recs, "exponents": exps, "dry_run": dry,
                                               "settle": args.settle, "sample": args.sample,
                                               "frames": args.frames}, indent=1))
    if not args.workdir:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
