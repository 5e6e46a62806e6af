"""Aggregate profiles into the training dataset (granflow dataset)."""
import json
from pathlib import Path

from granflow import dataset
from granflow.cli import run_logged

settings = Path(snakemake.output[0] + ".settings.json")
settings.write_text(json.dumps(dict(snakemake.params.settings)))
argv = list(snakemake.input.profiles) + ["--cases", *snakemake.input.cases,
                                         "--runs", *snakemake.input.runs,
                                         "--ensembles", *snakemake.input.ensembles,
                                         "-o", snakemake.output[0], "--config", str(settings),
                                         "--n-xi", str(snakemake.params.n_xi)]
try:
    run_logged(dataset.main, argv, snakemake.log[0])
finally:
    settings.unlink(missing_ok=True)
