"""Fit the solver's closures on one fold's training cases (granflow.solver.pipeline.fit_fold)."""
from granflow.cli import run_logged
from granflow.solver import pipeline

run_logged(snakemake.log[0], pipeline.fit_fold, snakemake.input.dataset, snakemake.wildcards.fold,
           dict(snakemake.params.settings), snakemake.output[0])
