"""Train the FNO and evaluate the baselines (granflow train)."""
import json
from pathlib import Path

from granflow import train
from granflow.cli import run_logged

settings = Path(snakemake.params.outdir) / "train_settings.json"
settings.parent.mkdir(parents=True, exist_ok=True)
settings.write_text(json.dumps(dict(snakemake.params.settings)))
argv = [snakemake.input.dataset, "-o", snakemake.params.outdir, "--config", str(settings)]
if "fine" in snakemake.input.keys():
    argv += ["--fine-dataset", snakemake.input.fine]
run_logged(train.main, argv, snakemake.log[0])
