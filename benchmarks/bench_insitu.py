"""In-situ overhead: a case's own rendered LAMMPS input against the same input without monitors and dumps.

For each flow a short case (the default config's contact law, kappa and t_c/dt, a small
box, the default run's snapshot and thermo cadence: `n_snapshots` frames in the sample
phase, about 200 thermo rows) is rendered by granflow.render. The stripped twin removes
every dump (particles, contacts), `compute stress/atom`, the overlap and energy monitors
(`compute pair/local dist`, the reductions, `fix halt`, the initial-overlap check) and
reduces `thermo_style` to step/time/atoms at the same interval; everything else (the
scene, the contact law, the phases) is the same text. Both run as `lmp -in` in their own
folders, interleaved, `--repeats` times; the figures are medians of the lmp process's CPU
time (user + sys, from rusage: the least load-sensitive figure on a shared machine), its
wall time and the LAMMPS "Loop time" summed over the phases, and their ratios (full /
stripped).

Run: .venv/bin/python benchmarks/bench_insitu.py [--flows couette,gravity_shear,chute,bidisperse_shear]
     [--repeats 3] [--stress virial] [--out DIR]
Prints figures; no pass/fail. Goal (issue 14): full / stripped <= 1.05 over the whole run.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from granflow import render, sweep  # noqa: E402
from granflow.simulate import lmp_command, lmp_env  # noqa: E402

SHORT = {"kappa": 2000, "steps_per_collision": 10, "lx_d": 10, "ly_d": 8, "h_d": 12, "n_snapshots": 100,
         "t_prepare": 0.02, "t_steady": 0.02, "t_sample": 0.1}
STUDIES = {
    "couette": {"base": {"P": 200, "V": 0.1}},
    "gravity_shear": {"base": {"P": 100, "V": 0.1}},
    "chute": {"base": {"theta": 22}},
    "bidisperse_shear": {"base": {"P": 100, "V": 0.2, "size_ratio": 1.5, "fraction_large": 0.5}},
}

# lines of the rendered input that are dumps, or monitors (first word, then the name)
_DUMPS = re.compile(r"^(dump|dump_modify)\s|^compute\s+(sa|contact_atoms|contact_force)\s")
_MONITORS = re.compile(r"^if\s|^(compute|variable|fix)\s+(dist_\w+|dmin_\w+|ke_flow|overlap_\w+|ke_per_grain|"
                       r"vx_flow|halt_\w+)\s")


def strip(text: str, dumps: bool = True, monitors: bool = True) -> str:
    """The input without dumps and/or monitors and guards (thermo then step, time, atoms)."""
    out = []
    for line in text.splitlines():
        if (dumps and _DUMPS.match(line)) or (monitors and _MONITORS.match(line)):
            continue
        if monitors and line.startswith("thermo_style"):
            line = "thermo_style    custom step time atoms"
        out.append(line)
    return "\n".join(out) + "\n"


def case_of(flow: str, stress: str) -> sweep.Case:
    cfg = {"defaults": dict(SHORT), "studies": [{"name": flow, "flow": flow, **STUDIES[flow]}],
           "coarse_grain": {"stress": stress}}
    (case,) = sweep.expand(cfg)
    return case


def loop_time(log: str) -> float:
    return sum(float(m) for m in re.findall(r"^Loop time of ([0-9.eE+-]+)", log, re.M))


def run(folder: Path, ranks: int) -> tuple[float, float, float]:
    """(wall s, Loop time s, CPU s of lmp and its children: user + sys, rusage)."""
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(lmp_command(ranks), cwd=folder, env=lmp_env(), capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    log = (folder / "log.lammps").read_text()
    if res.returncode != 0 or re.search(r"^ERROR", log, re.M):
        raise RuntimeError(f"{folder}: lmp failed ({res.returncode}): {log[-500:]}")
    return wall, loop_time(log), cpu


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flows", default="couette,gravity_shear,chute,bidisperse_shear")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stress", default="virial", choices=["virial", "contact"])
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--out", default="/tmp/granflow_bench_insitu")
    ap.add_argument("--variants", action="store_true", help="also time without dumps only / without monitors only")
    args = ap.parse_args()
    out = Path(args.out)
    print(f"load {load()}; stress {args.stress}; {args.repeats} interleaved repeats; ranks {args.ranks}")
    ratios = []
    for flow in args.flows.split(","):
        case = case_of(flow, args.stress)
        text = render.render(case)
        dirs = {}
        variants = [("full", text), ("stripped", strip(text))]
        if args.variants:
            old = re.sub(r"(^dump\s+particles all custom \d+ \S+ id type x y z vx vy vz) diameter",
                         r"\1 omegax omegay omegaz diameter", text, flags=re.M)  # the 23-column dump before issue 14
            variants += [("no dumps", strip(text, monitors=False)), ("no monitors", strip(text, dumps=False)),
                         ("full, 23-column dump", old)]
        for name, body in variants:
            d = out / flow / name.replace(" ", "_")
            shutil.rmtree(d, ignore_errors=True)
            d.mkdir(parents=True)
            (d / "in.lmp").write_text(body)
            dirs[name] = d
        la0 = load()
        res = {k: [] for k in dirs}
        for _ in range(args.repeats):
            for k, d in dirs.items():
                res[k].append(run(d, args.ranks))
        med = {k: tuple(statistics.median(x[i] for x in v) for i in range(3)) for k, v in res.items()}
        (wf, lf, cf), (ws, ls, cs) = med["full"], med["stripped"]
        dv = case.derived
        steps = sum(dv["steps"].values())
        dump_mb = sum(p.stat().st_size for p in dirs["full"].glob("*.dump")) / 2**20
        print(f"{flow:17s} N={dv['n_particles']:5d} steps={steps:6d} dump every {dv['sample_every']} "
              f"({dump_mb:.1f} MB): full / stripped: CPU {cf:6.2f} / {cs:6.2f} s = {cf / cs:5.3f}; "
              f"wall {wf:6.2f} / {ws:6.2f} s = {wf / ws:5.3f}; loop time {lf:6.2f} / {ls:6.2f} s = {lf / ls:5.3f}; "
              f"load {la0} -> {load()}", flush=True)
        for k in med:
            if k not in ("full", "stripped"):
                print(f"{'':17s} {k}: CPU {med[k][2]:6.2f} s (x{med[k][2] / cs:5.3f} of stripped), "
                      f"wall x{med[k][0] / ws:5.3f}, loop x{med[k][1] / ls:5.3f}", flush=True)
        ratios.append((flow, cf / cs, wf / ws))
    print("summary (full / stripped): " + ", ".join(f"{f} CPU {a:.3f} wall {b:.3f}" for f, a, b in ratios))


if __name__ == "__main__":
    main()
