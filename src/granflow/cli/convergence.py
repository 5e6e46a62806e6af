"""`granflow convergence`: the command line of `granflow.convergence.report`."""

from __future__ import annotations

import json
from pathlib import Path

from granflow.convergence.plan import Files, plan, plan_inputs
from granflow.convergence.report import report_paths, write_reports
from granflow.convergence.settings import ConvergenceError
from granflow.errors import InputError


def main(argv: list[str] | None = None) -> int:
    """granflow convergence CONFIG: the reports from an existing results folder."""
    import argparse

    from granflow.config import sweep

    ap = argparse.ArgumentParser(prog="granflow convergence",
                                 description="speed against error of every DEM choice (reports from results/)")
    ap.add_argument("config", help="a config with a `convergence:` block (config/convergence.yaml)")
    ap.add_argument("--results", default=None, help="results folder (default: the config's `results`)")
    ap.add_argument("--outdir", default=None, help="where the reports go (default RESULTS/reports)")
    ap.add_argument("--plan", action="store_true", help="print the resolved plan (JSON) and stop")
    args = ap.parse_args(argv)
    try:
        config = sweep.resolve(args.config)  # merged over config/config.yaml, as Snakemake does
        conv = config.pop("convergence", None)
        if not conv:
            raise ConvergenceError(f"{args.config}: no `convergence:` block")
        results = args.results or config.get("results", "results")
        cases = sweep.expand(config)
        p = plan(conv, cases, Files.under(results))
        if args.plan:
            print(json.dumps(p, indent=1))
            return 0
        missing = [f for f in plan_inputs(p)["profiles"] if not Path(f).exists()]
        if missing:
            raise ConvergenceError(f"{len(missing)} profiles.nc missing, e.g. {missing[0]}: run the workflow first")
        write_reports(p, report_paths(args.outdir or f"{results}/reports", p["scenes"]))
    except (InputError, OSError) as exc:
        from granflow.errors import report

        return report("granflow convergence", exc)
    return 0

