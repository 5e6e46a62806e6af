"""results/index.html, the page to open first (granflow.report.page)."""
from granflow.cli import page, run_logged

run_logged(snakemake.log[0], page.main,
           [snakemake.params.results, "-o", snakemake.output[0], "--cases", *snakemake.params.cases])
