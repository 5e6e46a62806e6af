"""Physics checks of every case (granflow checks) into one CSV."""
from pathlib import Path

from granflow import checks
from granflow.cli import run_logged

runs = Path(snakemake.input.cases[0]).parents[2]  # results/runs
# only the config's cases: a folder left over from an earlier sweep is not reported
run_logged(checks.main, [str(runs), "-o", snakemake.output[0], "--cases", *snakemake.input.cases],
           snakemake.log[0])
