"""Train one fold's learned solver closures (granflow.solver.pipeline.train_fold)."""
from granflow.cli import run_logged
from granflow.solver import pipeline

run_logged(snakemake.log[0], pipeline.train_fold, snakemake.input.dataset,
           snakemake.input.closures, snakemake.params.fold, dict(snakemake.params.settings),
           list(snakemake.output.models), snakemake.output.record)
