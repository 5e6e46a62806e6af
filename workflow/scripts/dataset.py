"""Aggregate profiles into the training dataset (granflow dataset)."""
import json
import sys
import tempfile

from granflow import dataset

sys.stderr = sys.stdout = open(snakemake.log[0], "w")
with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
    json.dump(dict(snakemake.params.settings), fh)
argv = list(snakemake.input.profiles) + ["--cases", *snakemake.input.cases,
                                         "--runs", *snakemake.input.runs,
                                         "-o", snakemake.output[0], "--config", fh.name]
if dataset.main(argv) != 0:
    sys.stderr.flush()
    raise SystemExit(open(snakemake.log[0]).read().strip())
