"""Pool the seeds of one point into its ensemble profile (granflow ensemble)."""
from granflow.cli import ensemble, run_logged

run_logged(snakemake.log[0], ensemble.main, list(snakemake.input.profiles)
           + ["-o", snakemake.output.profiles, "--case-out", snakemake.output.case,
              "--point", snakemake.wildcards.point])
