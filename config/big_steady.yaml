# A 119,380-grain couette (80 x 80 d, 14 d deep) on 2 MPI ranks to a steady
# state, against the default 10 x 8 d box (6 seeds), 20 x 16 d and 40 x 32 d (3 seeds each), all with
# the same protocol (0.04 + 1.0 + 1.0 s, 100 snapshots): the big box's profiles against the
# smaller boxes' mean within their between-seed noise (docs/results/scaling.md, "A big case to a
# steady state"). With 0.5 + 0.5 s the big case was "too short to tell" and its
# mu 10 % below the small box's; the 20 x 16 d box tells a lateral finite-size effect from
# a bed still compacting. 48 min wall on 2 cores (the big case: 1.9e10 atom-steps, 42 min of
# lmp), and about 35 min more for the 40 x 32 d box. big_settled: 62 min (3,696 s
# of lmp); medium_settled and small_settled: ~7 min together on one core. big_poly,
# medium_poly and small_poly are the big, medium and small boxes with d +- 20 % (hard spheres
# this polydisperse do not crystallise): medium_poly and small_poly agree in mu within
# 1.4 noise units (docs/results/scaling.md "Order"). big_poly (52 min of lmp on 2
# ranks, 8.1e6 atom-steps/s) does not order, and its mu is 0.5 % below 40 x 32 d's
# (large_poly, within noise), 1.5 % below 20 x 16 d's and 2.2 % below 10 x 8 d's
# (monodisperse: 15.7 %); docs/results/scaling.md "The polydisperse 80 x 80 d bed".
# That monodisperse effect was the walls (80 x 80 grains at 1.004 d, a template
# for the crystal). With wall_spacing_d 1.1 the 80 x 80 d bed stays amorphous and its mu is
# the 10 x 8 d box's within 0.7 % (config/wall_spacing.yaml big_mono; docs/results/scaling.md).
#   snakemake --cores 2 --configfile config/big_steady.yaml --until coarse_grain
#   snakemake --profile profiles/slurm --configfile config/big_steady.yaml --until coarse_grain
results: results/big_steady

defaults:
  kappa: 2000
  steps_per_collision: 10
  h_d: 14
  t_prepare: 0.04
  t_steady: 1.0
  t_sample: 1.0
  n_snapshots: 100

studies:
  - name: big
    flow: couette
    base: {P: 200, V: 0.1, ranks: 2, lx_d: 80, ly_d: 80}
  - name: big_settled       # a second seed, settled twice as long (2.0 s): is the
    flow: couette           # big box's mu 4.4 % below 40 x 32 d's its size or a bed still settling?
    base: {P: 200, V: 0.1, ranks: 2, lx_d: 80, ly_d: 80, t_steady: 2.0}
    seeds: [2]
  - name: medium_settled    # the same 2.0 s settle in 20 x 16 d and 10 x 8 d:
    flow: couette           # does a smaller box's mu move with the settling time too?
    base: {P: 200, V: 0.1, lx_d: 20, ly_d: 16, t_steady: 2.0}
  - name: small_settled
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8, t_steady: 2.0}
    seeds: [1, 2, 3]
  - name: big_poly          # the big beds order (docs/results/scaling.md, "Order"): the same
    flow: couette           # point with d +- 20 % (as the chutes), which does not crystallise;
    base: {P: 200, V: 0.1, ranks: 2, lx_d: 80, ly_d: 80, polydispersity: 0.2}  # 2.54e10 atom-steps
  - name: medium_poly
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 20, ly_d: 16, polydispersity: 0.2}
    seeds: [1, 2, 3]
  - name: small_poly        # 12 seeds, so that the default box's spread is
    flow: couette           # known to within x0.71-1.70 (95 %)
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8, polydispersity: 0.2}
    seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
  - name: large_poly        # big_poly's mu is 1.5 % below medium_poly's: does
    flow: couette           # 40 x 32 d sit between them? (yes: 0.3769; 30 min on 2 cores)
    base: {P: 200, V: 0.1, lx_d: 40, ly_d: 32, polydispersity: 0.2}
    seeds: [1, 2, 3]
  - name: large             # is 40 x 32 d converged to the 80 x 80 d bed?
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 40, ly_d: 32}
    seeds: [1, 2, 3]
  - name: large_2ranks      # the same box on 2 MPI ranks, as the big case runs: do ranks matter?
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 40, ly_d: 32, ranks: 2}
  - name: medium
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 20, ly_d: 16}
    seeds: [1, 2, 3]
  - name: small
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3, 4, 5, 6]

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}

resolution_study: false
max_atom_steps: 3.0e+10          # the big case: 1.9e10 atom-steps; big_settled 2.9e10
