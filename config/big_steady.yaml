# issue 14.3: a 119,380-grain couette (80 x 80 d, 14 d deep) on 2 MPI ranks to a steady
# state (the default couette's phases: 0.04 + 0.5 + 0.5 s, 50 snapshots), against the
# default 10 x 8 d box with 6 seeds: the big box's profiles must agree with the small
# boxes' mean within their between-seed noise (docs/scaling.md, "A big case to a steady
# state"). ~33 min wall on 2 cores for the big case (9.8e9 atom-steps), 1 min for the small.
#   snakemake --cores 2 --configfile config/big_steady.yaml --until coarse_grain
#   snakemake --profile profiles/slurm --configfile config/big_steady.yaml --until coarse_grain
results: results/big_steady

defaults:
  kappa: 2000
  steps_per_collision: 10
  h_d: 14
  t_prepare: 0.04
  t_steady: 0.5
  t_sample: 0.5
  n_snapshots: 50

studies:
  - name: big
    flow: couette
    base: {P: 200, V: 0.1, ranks: 2, lx_d: 80, ly_d: 80}
  - name: small
    flow: couette
    base: {P: 200, V: 0.1, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3, 4, 5, 6]

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}

resolution_study: false
