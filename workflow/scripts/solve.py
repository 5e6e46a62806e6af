"""Solve and score every case with every fold's closures (granflow.solver.pipeline.solve_cases)."""
from granflow.cli import run_logged
from granflow.solver import pipeline

run_logged(snakemake.log[0], pipeline.solve_cases, snakemake.input.dataset,
           list(snakemake.params.cases), dict(snakemake.params.folds),
           dict(snakemake.params.settings), snakemake.params.outdir, snakemake.output.metrics,
           benchmarks=snakemake.params.benchmarks)
