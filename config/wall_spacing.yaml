# Is the lateral "box effect" of the polydisperse couette bed (docs/results/scaling.md) the box, or
# the walls? The base and plate are square layers whose spacing is L / floor(L / d) along each
# periodic length L, so it moves with the box: (1.056, 1.131) d in the default 10 x 8 d
# polydisperse box, 1.0065 d in 80 x 80 d. Here:
# - dense and sparse: one box, 9.24 x 9.24 d (7 x 7 lattice columns), with walls of spacing
#   1.0267 d (wall_spacing_d 1.02) and 1.155 d (1.1), 6 seeds each;
# - big_dense: 83.16 x 83.16 d (63 x 63 columns, 121,000 grains, 2 MPI ranks), whose walls
#   with wall_spacing_d 1.02 are dense's exactly (81 x 81 wall grains): the big box against
#   the small one with nothing but the box changed.
# The big_steady protocol (config/big_steady.yaml):
#
#   snakemake --cores 2 --configfile config/wall_spacing.yaml -- \
#       results/wall_spacing/runs/{dense,sparse}/seed~{1,2,3,4,5,6}/profiles.nc \
#       results/wall_spacing/runs/big_dense/seed~1/profiles.nc
#   (big_mono/seed~1, small_mono/seed~{1..6} and mid_dense/seed~{1,2} the same way; each
#   run's T_cell from its study's coarse_grain; then every run's particles.parquet
#   coarse-grained again with
#   `granflow coarse-grain --lateral-cell-d 9.24` (8.92 for big_mono, 9.9 for small_mono)
#   for T_cell at the small box's side, and studies/column_shear.py)
#   .venv/bin/python studies/big_steady_compare.py results/wall_spacing --between wall_spacing_d
#   .venv/bin/python studies/big_steady_compare.py results/wall_spacing
#   .venv/bin/python studies/big_steady_compare.py results/wall_spacing --lateral \
#       --lateral-figure docs/results/img/lateral_temperature.png   # T at lateral scales
results: results/wall_spacing

defaults:
  kappa: 2000
  steps_per_collision: 10
  h_d: 14
  t_prepare: 0.04
  t_steady: 1.0
  t_sample: 1.0
  n_snapshots: 100

studies:
  - name: dense
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 9.24, ly_d: 9.24, polydispersity: 0.2, wall_spacing_d: 1.02}
    coarse_grain: {lateral_cell_d: 2.31}
    seeds: [1, 2, 3, 4, 5, 6]
  - name: sparse
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 9.24, ly_d: 9.24, polydispersity: 0.2, wall_spacing_d: 1.1}
    coarse_grain: {lateral_cell_d: 2.31}
    seeds: [1, 2, 3, 4, 5, 6]
  - name: big_dense
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 83.16, ly_d: 83.16, polydispersity: 0.2, wall_spacing_d: 1.02,
           ranks: 2}
    coarse_grain: {lateral_cell_d: 2.31}
  # 3 x dense's sides (21 x 21 lattice columns, 13,365 grains), dense's walls and
  # cells (12 x 12 of 2.31 d): T_cell of a box between dense and big_dense (9 min a seed)
  - name: mid_dense
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 27.72, ly_d: 27.72, polydispersity: 0.2, wall_spacing_d: 1.02,
           ranks: 2}
    coarse_grain: {lateral_cell_d: 2.31}
    seeds: [1, 2]
  # the monodisperse 80 x 80 d bed (config/big_steady.yaml `big`: walls at 1.004 d,
  # mu 12 % below the 10 x 8 d box's, crystallising over its window) with the small box's
  # 1.1 d walls. Does a nearly touching square base template the crystal?
  - name: big_mono
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 80, ly_d: 80, wall_spacing_d: 1.1, ranks: 2}   # 1.9e10 atom-steps
    coarse_grain: {lateral_cell_d: 2.5}
  - name: small_mono
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8, wall_spacing_d: 1.1}
    coarse_grain: {lateral_cell_d: 2.5}
    seeds: [1, 2, 3, 4, 5, 6]

# each study's coarse_grain sets lateral_cell_d, profiles.nc's T_cell about
# lateral cells of 2.31 d in the polydisperse boxes (4 x 4 cells of 9.24 d, 36 x 36 of
# 83.16 d) and 2.5 d in the monodisperse ones (4 x 3 of 9.9 x 7.7 d, 32 x 32 of 80.3 d)
coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}

resolution_study: false
max_atom_steps: 3.0e+10          # big_dense: 2.7e10 atom-steps (about 56 min on 2 ranks)
