"""`granflow dataset`: the command line of `granflow.dataset.build`."""

from __future__ import annotations

import argparse

from granflow.dataset import build
from granflow.dataset.build import DEFAULT_CONFIG, load_config, run
from granflow.errors import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow dataset", description=build.__doc__.split("\n")[0])
    ap.add_argument("profiles", nargs="+", help="profiles.nc files")
    ap.add_argument("--cases", nargs="+", required=True, help="case.yaml files, same order")
    ap.add_argument("--benchmarks", "--runs", nargs="*", default=None, dest="benchmarks",
                    help="run.yaml (wall_s) or Snakemake benchmark tsv of the simulate rule, "
                         "one per case, same order (optional): dem_wall_s")
    ap.add_argument("--ensembles", nargs="*", default=[],
                    help="ensemble profiles.nc (granflow.ensemble, case.yaml beside): each "
                         "replaces its member seeds")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--config", default=None, help="dataset.yaml|json (keys: %s)" % ", ".join(DEFAULT_CONFIG))
    ap.add_argument("--n-xi", type=int, default=None, help="override n_xi (resolution study)")
    a = ap.parse_args(argv)
    try:
        cfg = load_config(a.config)
    except (OSError, ValueError) as exc:
        return report("granflow dataset", exc)
    return run(a.profiles, a.cases, a.output, cfg, runs=a.benchmarks or None,
               ensembles=a.ensembles, n_xi=a.n_xi)

