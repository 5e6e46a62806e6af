"""A case's run history, KE and plate / mean flow velocity against time (granflow.report.figures)."""
from granflow.cli import figures, run_logged

run_logged(snakemake.log[0], figures.main,
           [snakemake.input.thermo, "-o", snakemake.output[0], "--run", snakemake.input.run,
            "--case", snakemake.wildcards.case])
