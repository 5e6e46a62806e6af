"""granflow: grain-scale simulations (LAMMPS DEM) to continuum closure models.

Packages, one concept each, each importing only those listed above it (tests/test_imports.py):
  errors, atomic, rheology  the ground floor: exit codes, atomic writes, the mu(I) rheology
  config       the config schema and its defaults, the sweep of cases, the case record,
               the chute's base packing
  io           text and binary dumps, their checks, parquet, snapshots, NetCDF, CF metadata
  analysis     stationarity, physics checks, structure, agitation
  lammps       rendering the LAMMPS input, running lmp, the collision check
  cg           coarse-graining kernels (numba), streamed sums, profiles.nc
  dataset      dataset.nc from every case's profiles, seed ensembles
  report       figures and results/index.html
  closure      FNO, baselines, nonlocal granular fluidity, fitting, training, prediction
  convergence  what every DEM choice costs and changes
  cli          the `granflow` command (each command's options in cli/<command>.py)
"""

__version__ = "0.1.0"
__all__ = ["errors", "atomic", "rheology", "config", "io", "analysis", "lammps", "cg", "dataset", "report",
           "closure", "convergence", "cli", "__version__"]
