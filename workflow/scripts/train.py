"""Train the FNO and evaluate the baselines (granflow train)."""
import json
import sys
import tempfile

from granflow import train

sys.stderr = sys.stdout = open(snakemake.log[0], "w")
with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
    json.dump(dict(snakemake.params.settings), fh)
argv = [snakemake.input.dataset, "-o", snakemake.params.outdir, "--config", fh.name]
if "fine" in snakemake.input.keys():
    argv += ["--fine-dataset", snakemake.input.fine]
if train.main(argv) != 0:
    sys.stderr.flush()
    raise SystemExit(open(snakemake.log[0]).read().strip())
