"""granflow: grain-scale simulations (LAMMPS DEM) to continuum closure models.

Modules, one concept each:
  sweep     config validation, sweep expansion, case names, derived contact quantities
  render    Jinja rendering of the LAMMPS input for one case
  simulate  running lmp, thermo output, failure detection
  parse     LAMMPS text dumps -> parquet
  cg        coarse-graining kernels (numba) -> depth profiles
  profiles  time averaging, block SEM, checks, profiles.nc
  dataset   aggregation of profiles into the training dataset
  fno       the Fourier neural operator (torch)
  baselines local mu(I), pointwise MLP, mean profile
  train     fitting, evaluation, metrics
  cf        CF-1.11 attributes of every NetCDF output
  figures   run-history (thermo.png) and closure parity figures
  page      results/index.html, the page to open first
"""

__version__ = "0.1.0"
