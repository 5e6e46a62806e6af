"""Run lmp for one case (granflow simulate) from its case.yaml."""
from granflow import simulate
from granflow.cli import run_logged

run_logged(simulate.main, [snakemake.input.case], snakemake.log[0])
