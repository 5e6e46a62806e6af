"""Physics checks of every case (granflow checks) into one CSV."""
from pathlib import Path

from granflow import checks
from granflow.cli import run_logged

runs = Path(snakemake.input.cases[0]).parents[2]  # results/runs
run_logged(checks.main, [str(runs), "-o", snakemake.output[0]], snakemake.log[0])
