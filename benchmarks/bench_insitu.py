"""In-situ overhead: a case's own rendered LAMMPS input against the same input without monitors and dumps.

For each flow a case is rendered by granflow.lammps.render, at one of two cadences:

* `--cadence short` (dumps 2.5-3.5x denser): the default config's contact law, kappa and
  t_c/dt in a 10 x 8 x 12 d box, 0.02 + 0.02 + 0.1 s with 100 snapshots: a dump every
  55-78 steps and thermo every 39-54 steps, 2.5-3.5x denser than a default run;
* `--cadence default`: the flow's case of config/config.yaml itself (its box, kappa,
  phases; couette and gravity_shear V = 0.1, chute theta 22, bidisperse fraction_large
  0.5), every phase cut to `--fraction` of its length (default 0.1) with the snapshots,
  thermo rows and trajectory frames cut in proportion, so the dump interval (a snapshot
  every 393 steps for couette at t_c/10, 139 for gravity_shear's 400 snapshots), the
  thermo, trajectory and restart intervals and the share of each phase are a default
  run's; the steady control (t_steady_max) is off (a plain lmp run cannot judge).

The stripped twin removes every dump (particles, contacts, trajectory), `compute
stress/atom`, the overlap and energy monitors (`compute pair/local dist`, the reductions,
`fix ave/time`, `fix print`, `fix halt`, the initial-overlap check) and reduces
`thermo_style` to step/time/atoms at the same interval; everything else (the scene, the
contact law, the phases, restart files) is the same text. `--baseline REV` (default
main) also renders the case with the templates of git revision REV (the same context, the
particle dump named `--baseline-dump`, default particles.dump: a text dump, as main wrote it
before particles.bin): the code before a change, timed in the same process. Every input runs as `lmp -in` in its
own folder, interleaved, `--repeats` times; the figures are medians of the lmp process's
CPU time (user + sys, from rusage: the least load-sensitive figure on a shared machine),
its wall time and the LAMMPS "Loop time" summed over the phases, and their ratios to the
stripped input (CPU also as the ratio of the smallest of the repeats: contention only adds).

Run: .venv/bin/python -m benchmarks.bench_insitu [--flows couette,gravity_shear,chute,bidisperse_shear]
     [--cadence short|default] [--fraction 0.1] [--repeats 3] [--baseline main|none]
     [--variants] [--stress virial] [--out DIR]
Prints figures; no pass/fail. Goal: full / stripped <= 1.05 over the whole run.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import jinja2

from granflow.config import sweep
from granflow.lammps import render
from granflow.lammps import runner as lammps

ROOT = Path(__file__).resolve().parents[1]

SHORT = {"kappa": 2000, "steps_per_collision": 10, "lx_d": 10, "ly_d": 8, "h_d": 12, "n_snapshots": 100,
         "t_prepare": 0.02, "t_steady": 0.02, "t_sample": 0.1}
STUDIES = {
    "couette": {"base": {"P": 200, "V": 0.1}},
    "gravity_shear": {"base": {"P": 100, "V": 0.1}},
    "chute": {"base": {"theta": 22}},
    "bidisperse_shear": {"base": {"P": 100, "V": 0.2, "size_ratio": 1.5, "fraction_large": 0.5}},
}
# --cadence default: the varied value of each flow's study in config/config.yaml
DEFAULT_POINT = {"couette": {"V": 0.1}, "gravity_shear": {"V": 0.1}, "chute": {"theta": 22.0},
                 "bidisperse_shear": {"fraction_large": 0.5}}
TIMES = ("t_prepare", "t_steady", "t_sample")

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


def short_case(flow: str, stress: str) -> sweep.Case:
    cfg = {"defaults": dict(SHORT), "studies": [{"name": flow, "flow": flow, **STUDIES[flow]}],
           "coarse_grain": {"stress": stress}}
    (case,) = sweep.expand(cfg)
    return case


def default_case(flow: str, stress: str, fraction: float) -> sweep.Case:
    """The flow's case of config/config.yaml with every phase (and its snapshots) cut to `fraction`."""
    cfg = sweep.load(ROOT / "config" / "config.yaml")
    (study,) = [s for s in cfg["studies"] if s["flow"] == flow]
    defaults = dict(cfg.get("defaults") or {})
    base = {**defaults, **study.get("base", {}), **DEFAULT_POINT[flow]}
    for key in TIMES:
        base[key] = base[key] * fraction
    base["n_snapshots"] = max(2, round(base["n_snapshots"] * fraction))
    base.pop("t_steady_max", None)
    one = {"name": study["name"], "flow": flow, "base": base}
    (case,) = sweep.expand({"defaults": {}, "studies": [one], "coarse_grain": {"stress": stress}})
    return case


def render_at(case: sweep.Case, templates: Path | None, **names) -> str:
    """The case's input from `templates` (a folder of templates/*.lmp.j2), else the tree's;
    `names`: render.context's file names (the baseline's particle dump: its own name)."""
    if templates is None:
        return render.render(case, **names)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates)), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True)
    return env.get_template(f"{case.flow}.lmp.j2").render(**render.context(case, **names))


def templates_of(rev: str, into: Path) -> Path:
    """templates/ of git revision `rev`, written under `into`."""
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", f"{rev}:templates"],
                           capture_output=True, text=True, check=True).stdout.split()
    into.mkdir(parents=True, exist_ok=True)
    for name in names:
        body = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:templates/{name}"],
                              capture_output=True, text=True, check=True).stdout
        (into / name).write_text(body)
    return into


def loop_time(log: str) -> float:
    return sum(float(m) for m in re.findall(r"^Loop time of ([0-9.eE+-]+)", log, re.M))


def run(folder: Path, ranks: int) -> tuple[float, float, float]:
    """(wall s, Loop time s, CPU s of lmp and its children: user + sys, rusage)."""
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = subprocess.run(lammps.command(ranks), cwd=folder, env=lammps.environment(), capture_output=True, text=True)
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
    ap.add_argument("--cadence", default="short", choices=["short", "default"])
    ap.add_argument("--fraction", type=float, default=0.1, help="--cadence default: share of each phase run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stress", default="virial", choices=["virial", "contact"])
    ap.add_argument("--ranks", type=int, default=1)
    ap.add_argument("--baseline", default="main", help="git revision whose templates are timed too ('none': not)")
    ap.add_argument("--baseline-dump", default="particles.dump",
                    help="the particle dump's file name in the baseline's input (a name ending in "
                         ".bin makes LAMMPS write binary; main before the binary dump: particles.dump)")
    ap.add_argument("--out", default="/tmp/granflow_bench_insitu")
    ap.add_argument("--variants", action="store_true", help="also time without dumps only / without monitors only")
    args = ap.parse_args()
    out = Path(args.out)
    base_templates = None
    if args.baseline != "none":
        base_templates = templates_of(args.baseline, Path(tempfile.mkdtemp(prefix="bench_insitu_")) / "templates")
    old_lines, old_frames = render.THERMO_LINES, render.TRAJECTORY_FRAMES
    print(f"load {load()}; cadence {args.cadence}"
          + (f" (fraction {args.fraction:g} of each phase)" if args.cadence == "default" else "")
          + f"; stress {args.stress}; {args.repeats} interleaved repeats; ranks {args.ranks}; "
          f"baseline templates: {args.baseline}")
    summary = []
    for flow in args.flows.split(","):
        if args.cadence == "default":
            case = default_case(flow, args.stress, args.fraction)
            # a default run's thermo and trajectory intervals
            render.THERMO_LINES = max(1, round(old_lines * args.fraction))
            render.TRAJECTORY_FRAMES = max(1, round(old_frames * args.fraction))
        else:
            case = short_case(flow, args.stress)
        try:
            text = render_at(case, None)
            variants = [("full", text), ("stripped", strip(text))]
            if base_templates is not None:
                # the revision's own dump name: before the binary dump, particles.dump (text)
                variants.append((f"full ({args.baseline})",
                                 render_at(case, base_templates, particle_dump=args.baseline_dump)))
            if args.variants:
                variants += [("no dumps", strip(text, monitors=False)), ("no monitors", strip(text, dumps=False))]
            thermo_every = render.context(case)["thermo_every"]
        finally:
            render.THERMO_LINES, render.TRAJECTORY_FRAMES = old_lines, old_frames
        dirs = {}
        for name, body in variants:
            d = out / args.cadence / flow / re.sub(r"\W+", "_", name).strip("_")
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
        low = {k: min(x[2] for x in v) for k, v in res.items()}  # least-loaded CPU figure
        (wf, lf, cf), (ws, ls, cs) = med["full"], med["stripped"]
        dv = case.derived
        steps = sum(dv["steps"].values())

        def dumped(name):  # MB of particle (and contact) dumps in the variant's folder
            return sum(p.stat().st_size for p in dirs[name].iterdir()
                       if p.suffix in (".dump", ".bin")) / 2**20

        dump_mb = dumped("full")
        print(f"{flow:17s} N={dv['n_particles']:5d} steps={steps:6d} thermo every {thermo_every}, dump every "
              f"{dv['sample_every']} ({dump_mb:.1f} MB, sample {dv['steps']['sample'] / steps:.0%} of the steps): "
              f"full / stripped: CPU {cf:6.2f} / {cs:6.2f} s = {cf / cs:5.3f} "
              f"(min {low['full'] / low['stripped']:5.3f}); "
              f"wall {wf:6.2f} / {ws:6.2f} s = {wf / ws:5.3f}; loop time {lf:6.2f} / {ls:6.2f} s = {lf / ls:5.3f}; "
              f"load {la0} -> {load()}", flush=True)
        for k in med:
            if k not in ("full", "stripped"):
                print(f"{'':17s} {k} ({dumped(k):.1f} MB of dumps): CPU {med[k][2]:6.2f} s "
                      f"(x{med[k][2] / cs:5.3f} of stripped, "
                      f"min x{low[k] / low['stripped']:5.3f}), "
                      f"wall x{med[k][0] / ws:5.3f}, loop x{med[k][1] / ls:5.3f}", flush=True)
        base = med.get(f"full ({args.baseline})")
        summary.append(f"{flow} CPU {cf / cs:.3f}" + (f" (baseline {base[2] / cs:.3f})" if base else "")
                       + f" min {low['full'] / low['stripped']:.3f}"
                       + f" wall {wf / ws:.3f}")
    print("summary (full / stripped): " + ", ".join(summary))


if __name__ == "__main__":
    main()
