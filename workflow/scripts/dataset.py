"""Aggregate profiles into the training dataset (granflow.dataset.build.run, the rule's params
passed straight to it)."""
from granflow.cli import run_logged
from granflow.dataset import build as dataset

run_logged(snakemake.log[0], dataset.run, list(snakemake.input.profiles), list(snakemake.input.cases),
           snakemake.output[0], dict(snakemake.params.settings), runs=list(snakemake.input.runs),
           ensembles=list(snakemake.input.ensembles), n_xi=int(snakemake.params.n_xi))
