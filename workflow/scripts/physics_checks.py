"""Physics checks of every case (granflow.analysis.checks) into one CSV.

The rule declares the files: each case's profiles.nc and case.yaml, in the same order,
and the CSV. Only those are checked (a folder left over from an earlier sweep is not a
case of this config); nothing here rebuilds a path from them.
"""
import sys
from pathlib import Path

from granflow.analysis import checks
from granflow.atomic import atomic_path
from granflow.cli import run_logged


def _physics_checks():
    import pandas as pd

    profiles, cases = list(snakemake.input.profiles), list(snakemake.input.cases)
    if len(profiles) != len(cases):
        raise SystemExit(f"physics_checks: {len(profiles)} profiles for {len(cases)} cases")
    # the order of `granflow checks RUNS` (sorted case.yaml paths), so the CSV is the same
    pairs = sorted(zip(profiles, cases), key=lambda pc: Path(pc[1]))
    rows = [checks.check_case(prof, case) for prof, case in pairs]
    for row in rows:
        if row["steady"] in ("unsteady", "arrested"):
            print(f"WARNING: checks: case {row['case']} is {row['steady']}: {row['steady_reason']}",
                  file=sys.stderr)
    table = pd.DataFrame(rows)
    print(table.drop(columns=["steady_reason"], errors="ignore").to_string(index=False))
    with atomic_path(snakemake.output[0]) as tmp:
        table.to_csv(tmp, index=False)
    return 0


run_logged(snakemake.log[0], _physics_checks)
