"""Coarse-grain one case into profiles.nc and its plot (granflow coarse-grain)."""
from granflow.cli import coarse_grain, run_logged

cg = snakemake.params.cg
argv = [snakemake.input.particles, "-o", snakemake.output.profiles,
        "--case", snakemake.input.case, "--kernel", cg["kernel"],
        "--width-d", str(cg["width_d"]), "--stress", cg["stress"],
        "--weighting", cg["weighting"], "--n-blocks", str(cg["n_blocks"]),
        "--plot", snakemake.output.plot]
side = cg.get("lateral_cell_d")
if side is not None:  # one side, or the x and y sides
    argv += ["--lateral-cell-d", *map(str, side if isinstance(side, (list, tuple)) else [side])]
refine = int(snakemake.params.grid_refine)
if refine != 1:  # the resolution study: same kernel width, a grid `refine` times finer
    argv += ["--grid-refine", str(refine)]
if "contacts" in snakemake.input.keys():
    argv += ["--contacts", snakemake.input.contacts]
run_logged(snakemake.log[0], coarse_grain.main, argv)
