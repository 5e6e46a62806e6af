"""Run LAMMPS for one case, turn its thermo output into thermo.parquet, judge the run.

    lmp -in in.lmp -log log.lammps                  (ranks == 1)
    mpirun -np N lmp -in in.lmp -log log.lammps     (ranks > 1)

`granflow simulate` first runs the integration check of granflow.integration (binary
collisions of the case's contact law at its dt, collision.lmp / collision.log): a dt that
integrates them inaccurately (t_c/5, forced past validation) fails before the run with
`case <name>: integration check failed: ...`; the check's figures go into run.yaml
under `collision_check`.

A run fails, with one line naming the case and the cause followed by the last lines of
log.lammps, when LAMMPS prints an ERROR (lost atoms, neighbour overflow, the rendered
`fix halt` guards on overlap and kinetic energy, ...), when it quits on the initial
overlap check, when it exits non-zero, or when thermo shows a maximum overlap above 5 %
of a diameter. On failure the outputs are removed, so nothing half-written looks
complete (log.lammps is kept as `log.lammps.failed` for inspection).

thermo.parquet columns: step, time (s), atoms, ke_flow (J), overlap_max_d (largest overlap
1 - r_ij/(R_i + R_j) of same-size pairs, from pair distances: exact),
vx_flow (m/s, centre-of-mass velocity of the flowing grains), z_plate, vx_plate (plate
flows), phase (initial / prepare / steady / sample).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_path, write_text
from .errors import InputError, RunError, report
from .render import MAX_OVERLAP_D

PHASES = ("initial", "prepare", "steady", "sample")
THERMO_NAMES = {
    "Step": "step", "Time": "time", "Atoms": "atoms", "c_ke_flow": "ke_flow",
    "v_overlap_max": "overlap_max_d", "v_vx_flow": "vx_flow", "v_z_plate": "z_plate",
    "v_vx_plate": "vx_plate", "v_overlap_large": "overlap_large_d",
}


class SimulationError(RunError):
    """A LAMMPS run that failed; str() is the one-line cause plus the log tail."""


def lmp_command(ranks: int, input_name: str = "in.lmp", log_name: str = "log.lammps",
                lmp: str = "lmp") -> list[str]:
    cmd = [lmp, "-in", input_name, "-log", log_name, "-screen", "none"]
    if ranks > 1:
        mpirun = ["mpirun", "-np", str(ranks)]
        if os.geteuid() == 0:
            mpirun.append("--allow-run-as-root")
        if os.environ.get("GRANFLOW_MPI_OVERSUBSCRIBE", "1") == "1":
            mpirun.append("--oversubscribe")
        if os.environ.get("SLURM_JOB_ID") and not os.environ.get("SLURM_NODELIST"):
            # inside a job of snakemake's SLURM executor, which strips SLURM_* but the job id:
            # Open MPI's slurm components would look for a node list and abort
            mpirun += ["--mca", "ras", "^slurm", "--mca", "plm", "^slurm"]
        cmd = mpirun + cmd
    return cmd


def lmp_env() -> dict[str, str]:
    """Environment of an lmp process: one thread per MPI rank (no OPENMP package), and
    PMIx's native security unless the caller chose one: Debian's Open MPI otherwise tries
    munge first, which costs 2.3 s per lmp start wherever a munge socket exists without a
    daemon (measured: 2.66 s -> 0.39 s for an empty input)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.setdefault("PMIX_MCA_psec", "native")
    return env


def parse_thermo(log_text: str) -> pd.DataFrame:
    """Thermo blocks of a LAMMPS log (one per `run`) as one table with a `phase` column."""
    frames = []
    lines = log_text.splitlines()
    i, block = 0, 0
    while i < len(lines):
        line = lines[i]
        if line.strip().startswith("Step ") and "Atoms" in line:
            names = line.split()
            rows = []
            i += 1
            while i < len(lines) and not lines[i].startswith("Loop time"):
                parts = lines[i].split()
                if len(parts) == len(names):
                    try:
                        rows.append([float(x) for x in parts])
                    except ValueError:
                        pass  # a WARNING line inside the block
                i += 1
            df = pd.DataFrame(rows, columns=[THERMO_NAMES.get(n, n) for n in names])
            df["phase"] = PHASES[min(block, len(PHASES) - 1)]
            frames.append(df)
            block += 1
        i += 1
    if not frames:
        return pd.DataFrame(columns=list(THERMO_NAMES.values()) + ["phase"])
    out = pd.concat(frames, ignore_index=True)
    out["step"] = out["step"].astype("int64")
    out["atoms"] = out["atoms"].astype("int64")
    if "overlap_large_d" in out:  # bidisperse: the larger of the two same-size overlaps
        out["overlap_max_d"] = out[["overlap_max_d", "overlap_large_d"]].max(axis=1)
        out = out.drop(columns="overlap_large_d")
    return out


def _cause(log_text: str, returncode: int) -> str | None:
    """The first reason a run failed, from its log and exit status (None: no failure)."""
    m = re.search(r"^GRANFLOW-ERROR (.*)$", log_text, re.M)
    if m:
        return m.group(1)
    m = re.search(r"^ERROR.*$", log_text, re.M)
    if m:
        text = m.group(0)
        if "Fix halt condition" in text or "fix halt" in text.lower():
            if "overlap" in log_text[max(0, m.start() - 400):m.end()] or "overlap_max" in text:
                return f"overlap above {MAX_OVERLAP_D:g} d: {text}"
            return f"unstable run (kinetic-energy or overlap guard): {text}"
        return text
    if returncode != 0:
        return f"lmp exited with status {returncode} without an ERROR line"
    if "GRANFLOW-DONE" not in log_text:
        return "lmp stopped before the end of the input (no GRANFLOW-DONE)"
    return None


def check_thermo(thermo: pd.DataFrame, n_expected: int) -> str | None:
    if thermo.empty:
        return "no thermo output in log.lammps"
    if (thermo["atoms"] != n_expected).any():
        bad = thermo.loc[thermo["atoms"] != n_expected].iloc[0]
        return f"lost atoms: {int(bad['atoms'])} of {n_expected} at step {int(bad['step'])}"
    ke = thermo["ke_flow"].to_numpy()
    if not np.all(np.isfinite(ke)):
        return "kinetic energy is not finite"
    ov = thermo["overlap_max_d"].to_numpy()
    if np.nanmax(ov) > MAX_OVERLAP_D:
        row = thermo.iloc[int(np.nanargmax(ov))]
        return (f"maximum overlap {row['overlap_max_d']:.3g} d above {MAX_OVERLAP_D:g} d "
                f"at step {int(row['step'])}")
    return None


def steadiness(thermo: pd.DataFrame) -> dict[str, float]:
    """Relative drift of the flowing kinetic energy over the sampling window.

    drift = slope * window / mean of a least-squares line through ke_flow(t); the run is
    steady when |drift| is small against the relative fluctuation (std/mean).
    """
    s = thermo[thermo["phase"] == "sample"]
    if len(s) < 3:
        return {"ke_drift": float("nan"), "ke_fluctuation": float("nan")}
    t = s["time"].to_numpy()
    ke = s["ke_flow"].to_numpy()
    slope = np.polyfit(t - t[0], ke, 1)[0]
    mean = float(np.mean(ke))
    return {"ke_drift": float(slope * (t[-1] - t[0]) / mean) if mean else float("nan"),
            "ke_fluctuation": float(np.std(ke) / mean) if mean else float("nan")}


def run_case(workdir: str | Path, *, case_name: str, ranks: int, n_particles: int,
             outputs: list[str], lmp: str = "lmp", tail: int = 25) -> dict:
    """Run in.lmp in `workdir`; return (summary dict, thermo table) or raise SimulationError."""
    workdir = Path(workdir)
    log = workdir / "log.lammps"
    for name in outputs:
        (workdir / name).unlink(missing_ok=True)
    cmd = lmp_command(ranks, lmp=lmp)
    t0 = time.perf_counter()
    env = lmp_env()
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    log_text = log.read_text() if log.exists() else proc.stdout + proc.stderr
    cause = _cause(log_text, proc.returncode)
    thermo = parse_thermo(log_text)
    if cause is None:
        cause = check_thermo(thermo, n_particles)
    if cause is not None:
        for name in outputs:
            (workdir / name).unlink(missing_ok=True)
        if log.exists():
            shutil.move(log, workdir / "log.lammps.failed")
        last = "\n".join(log_text.strip().splitlines()[-tail:])
        extra = proc.stderr.strip()
        raise SimulationError(f"case {case_name}: {cause}\n--- last lines of log.lammps ---\n"
                              f"{last}" + (f"\n--- stderr ---\n{extra}" if extra else ""))
    m = re.search(r"Loop time of .* on (\d+) procs", log_text)
    procs = int(m.group(1)) if m else ranks
    steps = int(thermo["step"].iloc[-1]) if not thermo.empty else 0
    summary = {
        "case": case_name,
        "ranks": procs,
        "wall_s": wall,
        "steps": steps,
        "atom_steps": steps * n_particles,
        "atom_steps_per_s": steps * n_particles / wall if wall > 0 else float("nan"),
        "command": " ".join(cmd),
    }
    summary.update(steadiness(thermo))
    return summary, thermo


def main(argv: list[str]) -> int:
    """granflow simulate CASE_YAML: render in.lmp next to it and run it there."""
    import argparse

    import yaml

    from .integration import check_time_step
    from .render import render, wants_contacts
    from .sweep import Case

    ap = argparse.ArgumentParser(prog="granflow simulate", description=__doc__.split("\n")[0])
    ap.add_argument("case_yaml")
    ap.add_argument("--lmp", default="lmp")
    args = ap.parse_args(argv)
    try:
        info = yaml.safe_load(Path(args.case_yaml).read_text())
        if not isinstance(info, dict):
            raise InputError(f"{args.case_yaml}: not a case.yaml (a mapping)")
        missing = [k for k in ("case", "study", "flow", "seed", "parameters") if k not in info]
        if missing:
            raise InputError(f"{args.case_yaml}: lacks key(s) {', '.join(missing)}")
        case = Case(info["case"], info["study"], info["flow"], info["seed"], info["parameters"],
                    info.get("varied", {}), info.get("coarse_grain", {}))
    except (OSError, yaml.YAMLError, InputError) as exc:
        return report("granflow simulate", exc if not isinstance(exc, yaml.YAMLError)
                      else InputError(f"{args.case_yaml}: not valid YAML ({exc})"))
    workdir = Path(args.case_yaml).parent
    (workdir / "in.lmp").write_text(render(case))
    outputs = ["particles.dump"] + (["contacts.dump"] if wants_contacts(case) else [])
    for name in outputs + ["log.lammps", "thermo.parquet", "run.yaml"]:
        (workdir / name).unlink(missing_ok=True)  # no earlier result survives a failure
    try:
        # before the run: does dt integrate one collision of the contact law accurately?
        check = check_time_step(case, workdir, lmp=args.lmp)
        summary, thermo = run_case(workdir, case_name=case.name,
                                   ranks=int(case.parameters.get("ranks", 1)),
                                   n_particles=case.derived["n_particles"],
                                   outputs=outputs, lmp=args.lmp)
    except SimulationError as exc:
        print(f"granflow simulate: {exc}", file=sys.stderr)
        return exc.exit_code
    summary["collision_check"] = check
    with atomic_path(workdir / "thermo.parquet") as tmp:
        thermo.to_parquet(tmp, index=False)
    write_text(workdir / "run.yaml", yaml.safe_dump(summary, sort_keys=False))
    worst = max(check["pairs"].values(), key=lambda f: f["energy_error"])
    print(f"{case.name}: {summary['steps']} steps in {summary['wall_s']:.1f} s, "
          f"{summary['atom_steps_per_s']:.3g} atom-steps/s, ke drift {summary['ke_drift']:.3g}; "
          f"collision check at t_c/{check['steps_per_collision']:.3g}: elastic energy error "
          f"{worst['energy_error']:.2g} ({check['wall_s']:.2f} s)")
    return 0
