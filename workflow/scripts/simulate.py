"""Run lmp for one case (granflow.simulate) from its case.yaml."""
import sys

from granflow import simulate

sys.stderr = sys.stdout = open(snakemake.log[0], "w")
rc = simulate.main([snakemake.input.case])
if rc != 0:
    sys.stderr.flush()
    msg = open(snakemake.log[0]).read().strip().splitlines()
    raise SystemExit("\n".join(msg[-40:]))
