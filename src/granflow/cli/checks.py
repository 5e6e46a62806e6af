"""`granflow checks`: the command line of `granflow.analysis.checks`."""

from __future__ import annotations

from pathlib import Path

from granflow.analysis import checks
from granflow.analysis.checks import check_case
from granflow.atomic import atomic_path


def main(argv: list[str]) -> int:
    import argparse
    import sys

    import pandas as pd

    ap = argparse.ArgumentParser(prog="granflow checks", description=checks.__doc__.split("\n")[0])
    ap.add_argument("runs", help="results/runs folder")
    ap.add_argument("-o", "--output", help="CSV to write (one row per case)")
    ap.add_argument("--profiles", default="profiles.nc", help="profile file name in each case")
    ap.add_argument("--margin-d", type=float, default=3.5)
    ap.add_argument("--cases", nargs="*", default=None,
                    help="check only these case.yaml files (default: every case below runs)")
    args = ap.parse_args(argv)
    rows = []
    listed = [Path(c) for c in args.cases] if args.cases else list(Path(args.runs).glob("*/*/case.yaml"))
    if not listed:
        print(f"granflow checks: {args.runs}: no <study>/<case>/case.yaml below it",
              file=sys.stderr)
        return 2
    for case_yaml in sorted(listed):
        prof = case_yaml.parent / args.profiles
        if prof.exists():
            rows.append(check_case(prof, case_yaml, args.margin_d))
    for row in rows:
        if row["steady"] in ("unsteady", "arrested"):
            print(f"WARNING: checks: case {row['case']} is {row['steady']}: {row['steady_reason']}",
                  file=sys.stderr)
    table = pd.DataFrame(rows)
    shown = table.drop(columns=["steady_reason"], errors="ignore")
    with pd.option_context("display.width", 200, "display.max_columns", 30,
                           "display.float_format", "{:.4g}".format):
        print(shown.to_string(index=False))
    if args.output:
        with atomic_path(args.output) as tmp:
            table.to_csv(tmp, index=False)
    return 0

