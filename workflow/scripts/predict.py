"""Predicted against DEM kinematics of the test cases (granflow predict)."""
from granflow.cli import predict, run_logged

argv = [snakemake.input.model, snakemake.input.dataset, "-o", snakemake.params.outdir,
        "--splits", *snakemake.params.splits]
run_logged(snakemake.log[0], predict.main, argv)
