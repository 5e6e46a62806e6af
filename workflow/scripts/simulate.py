"""Run lmp for one case (granflow simulate) from its case.yaml."""
from granflow.cli import run_logged, simulate

run_logged(snakemake.log[0], simulate.main, [snakemake.input.case])
