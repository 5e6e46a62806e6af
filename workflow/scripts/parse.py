"""Parse one case's dumps to parquet (granflow parse)."""
import sys

from granflow import parse

sys.stderr = sys.stdout = open(snakemake.log[0], "w")
argv = [snakemake.input.dump, "-o", snakemake.output.particles, "--case", snakemake.input.case]
if "contacts" in snakemake.output.keys():
    argv += ["--contacts", snakemake.input.contacts, "--contacts-out", snakemake.output.contacts]
if parse.main(argv) != 0:
    sys.stderr.flush()
    raise SystemExit(open(snakemake.log[0]).read().strip())
