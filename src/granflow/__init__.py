"""granflow: grain-scale simulations (LAMMPS DEM) to continuum closure models.

Packages, one concept each, each layer importing only those below it:
  errors, atomic, rheology  the ground floor: exit codes, atomic writes, the mu(I) rheology
  config       the config schema and its defaults, the sweep of cases, the case record
  lammps       rendering the LAMMPS input, running lmp, the collision check, the chute base
  io           text and binary dumps, their checks, parquet, snapshots, NetCDF, CF metadata
  cg           coarse-graining kernels (numba), streamed sums, profiles.nc
  analysis     stationarity, physics checks, structure, agitation
  dataset      dataset.nc from every case's profiles, seed ensembles
  closure      FNO, baselines, nonlocal granular fluidity, fitting, training, prediction
  convergence  what every DEM choice costs and changes
  report       figures and results/index.html
  cli          the `granflow` command (each command's options in cli/<command>.py)
"""

__version__ = "0.1.0"
__all__ = ["errors", "atomic", "rheology", "config", "lammps", "io", "cg", "analysis", "dataset", "closure",
           "convergence", "report", "cli", "__version__"]
