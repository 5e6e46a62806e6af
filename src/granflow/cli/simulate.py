"""`granflow simulate`: the command line of `granflow.lammps.simulate`."""

from __future__ import annotations

import shutil
import signal
import sys
from pathlib import Path

import yaml

from granflow.atomic import atomic_path, write_text
from granflow.errors import InputError, report
from granflow.lammps import runner as lammps
from granflow.lammps import simulate
from granflow.lammps.render import phase_ends, render
from granflow.lammps.runner import LammpsError
from granflow.lammps.simulate import CHECKPOINT_DIR, outputs_of, simulate_case


def main(argv: list[str]) -> int:
    """granflow simulate CASE_YAML: render in.lmp next to it and run it there."""
    import argparse

    from granflow.config.case import Case
    from granflow.lammps.collision import check_time_step

    ap = argparse.ArgumentParser(prog="granflow simulate", description=simulate.__doc__.split("\n")[0])
    ap.add_argument("case_yaml")
    ap.add_argument("--lmp", default=None,
                    help=f"the lmp binary (default: ${lammps.LMP_VAR}, else lmp on PATH)")
    args = ap.parse_args(argv)
    try:
        case = Case.from_yaml(args.case_yaml)
        text = render(case)  # only checked numbers and words reach it (granflow.config.trust)
    except InputError as exc:
        return report("granflow simulate", exc)
    workdir = Path(args.case_yaml).parent
    write_text(workdir / "in.lmp", text)
    outputs = outputs_of(case)
    for name in outputs + ["log.lammps", "thermo.parquet", "run.yaml"]:
        (workdir / name).unlink(missing_ok=True)  # no earlier result survives a failure
    watcher = lammps.Watcher(case.name, phase_ends(case)["sample"])
    try:  # SIGTERM (a SLURM time limit, Snakemake stopping) ends lmp too, then exits
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    except ValueError:
        pass  # not the main thread
    try:
        # before the run: does dt integrate one collision of the contact law accurately?
        check = check_time_step(case, workdir, lmp=args.lmp)
        summary, thermo = simulate_case(case, workdir, outputs=outputs, lmp=args.lmp,
                                        watcher=watcher)
    except LammpsError as exc:
        watcher.close()
        print(f"granflow simulate: {exc}", file=sys.stderr)
        return exc.exit_code
    watcher.close()
    summary["collision_check"] = check
    with atomic_path(workdir / "thermo.parquet") as tmp:
        thermo.to_parquet(tmp, index=False, write_page_checksum=True)
    write_text(workdir / "run.yaml", yaml.safe_dump(summary, sort_keys=False))
    # only now is the run recorded: a kill before this line resumes from checkpoint/
    shutil.rmtree(workdir / CHECKPOINT_DIR, ignore_errors=True)
    worst = max(check["pairs"].values(), key=lambda f: f["energy_error"])
    resumed = [s["start_step"] for s in summary["segments"] if s["restart"]]
    print(f"{case.name}: {summary['steps']} steps in {summary['wall_s']:.1f} s, "
          f"{summary['atom_steps_per_s']:.3g} atom-steps/s, ke drift {summary['ke_drift']:.3g}; "
          f"collision check at t_c/{check['steps_per_collision']:.3g}: elastic energy error "
          f"{worst['energy_error']:.2g} ({check['wall_s']:.2f} s)"
          + (f"; resumed at step {', '.join(map(str, resumed))}" if resumed else ""))
    return 0

