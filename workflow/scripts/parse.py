"""Parse one case's dumps to parquet (granflow parse)."""
from granflow.cli import parse, run_logged

argv = [snakemake.input.dump, "-o", snakemake.output.particles, "--case", snakemake.input.case,
        "--run", snakemake.input.run]
if "contacts" in snakemake.output.keys():
    argv += ["--contacts", snakemake.input.contacts, "--contacts-out", snakemake.output.contacts]
run_logged(snakemake.log[0], parse.main, argv)
