"""Train the FNO and evaluate the baselines (granflow.closure.train.run, the rule's params passed
straight to it)."""
from granflow.cli import run_logged
from granflow.closure import train

fine = snakemake.input.fine if "fine" in snakemake.input.keys() else None
run_logged(snakemake.log[0], train.run, snakemake.input.dataset, snakemake.params.outdir,
           dict(snakemake.params.settings), fine_dataset=fine)
