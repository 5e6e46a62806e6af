"""Coarse-grain one case into profiles.nc and its plot (granflow coarse-grain)."""
import sys

from granflow import profiles

sys.stderr = sys.stdout = open(snakemake.log[0], "w")
cg = snakemake.params.cg
argv = [snakemake.input.particles, "-o", snakemake.output.profiles,
        "--case", snakemake.input.case, "--kernel", cg["kernel"],
        "--width-d", str(cg["width_d"]), "--stress", cg["stress"],
        "--weighting", cg["weighting"], "--n-blocks", str(cg["n_blocks"]),
        "--plot", snakemake.output.plot]
if int(snakemake.params.grid_refine) != 1:
    argv += ["--grid-refine", str(snakemake.params.grid_refine)]
if "contacts" in snakemake.input.keys():
    argv += ["--contacts", snakemake.input.contacts]
if profiles.main(argv) != 0:
    sys.stderr.flush()
    raise SystemExit(open(snakemake.log[0]).read().strip())
