# A big case through the chain (issue 14): plane Couette shear of 1.04e5 grains (a 50 x 50 d
# box, 35 d deep) on 1 and 2 MPI ranks, beside the same protocol in the default 10 x 8 d box.
# Short: 1,260 steps (0.016 s: the bed compacts and starts to shear, not steady), 5 snapshots.
# It measures cost, memory and rank scaling, and checks that the big box's profiles agree
# with the small box's within noise (docs/scaling.md). Run only the cases' profiles:
#
#   snakemake --cores 2 --configfile config/big.yaml --config results=/tmp/big/results -- \
#       /tmp/big/results/runs/big/ranks~1_seed~1/profiles.nc \
#       /tmp/big/results/runs/big/ranks~2_seed~1/profiles.nc \
#       /tmp/big/results/runs/small/seed~1/profiles.nc
#
# On a cluster: snakemake --profile profiles/slurm --configfile config/big.yaml ... (the
# simulate rule asks SLURM for `ranks` tasks). A 1e5-grain case needs about 0.5 GB per
# process for lmp and about 0.6 GB for the streamed coarse-graining (docs/scaling.md).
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

studies:
  - name: big
    flow: couette
    base: {P: 200, V: 0.1}
    vary: {ranks: [1, 2]}
  - name: small             # the same protocol in the default box: profiles within noise
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8}

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}

resolution_study: false
