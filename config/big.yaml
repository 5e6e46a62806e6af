# A big case through the chain: plane Couette shear of 1.04e5 grains (a 50 x 50 d
# box, 35 d deep) on 1 and 2 MPI ranks, beside the same protocol in the default 10 x 8 d box.
# Short: 1,260 steps (0.016 s: the bed compacts and starts to shear, not steady), 5 snapshots.
# It measures cost, memory and rank scaling, and compares the boxes' profiles with the
# spread of the small box's 10 seeds as the noise (studies/big_steady_compare.py). With
# the same walls (wall_spacing_d 1.1) vx, phi, sigma_zz and I are within noise;
# tau and mu are not: after 0.016 s the bed is still a loose fill (phi 0.41) that has only
# begun to shear (docs/results/scaling.md). The physics comparison at steady state, with the same
# walls, is config/wall_spacing.yaml. big and big_1rank share seed 1's packing, so
# they differ only by MPI's order of sums. Run it:
#
#   snakemake --cores 2 --configfile config/big.yaml --config results=/tmp/big/results -- \
#       /tmp/big/results/runs/{big/seed~{1,2,3},big_1rank/seed~1,small/seed~{1..10}}/profiles.nc
#   .venv/bin/python studies/big_steady_compare.py /tmp/big/results
#
# On a cluster: snakemake --profile profiles/slurm --configfile config/big.yaml ... (the
# simulate rule asks SLURM for `ranks` tasks). A 1e5-grain case needs about 0.5 GB per
# process for lmp and about 0.6 GB for the streamed coarse-graining (docs/results/scaling.md).
results: results

defaults:
  kappa: 2000
  steps_per_collision: 10
  lx_d: 50
  ly_d: 50
  h_d: 35
  t_prepare: 0.008
  t_steady: 0.004
  t_sample: 0.004
  n_snapshots: 5
  wall_spacing_d: 1.1       # 1.1 d walls in both boxes (1.0 gave 1.010 d in 50 x 50 d)

studies:
  - name: big               # 3 seeds on 2 ranks: the big box's own spread
    flow: couette
    base: {P: 200, V: 0.1, ranks: 2}
    seeds: [1, 2, 3]
  - name: big_1rank         # seed 1 on one rank: rank scaling, and MPI changes nothing
    flow: couette
    base: {P: 200, V: 0.1, ranks: 1}
  - name: small             # the same protocol in the default box
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]

# lateral_cell_d: profiles.nc's T_cell about cells of about 2.5 d in both boxes
# (20 x 20 cells of 49.5 d, 4 x 3 of 9.9 x 7.7 d), a temperature that does not depend on the box
coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5,
               lateral_cell_d: 2.5}

resolution_study: false
