# Lateral box size per flow: config/big_steady.yaml found the default 10 x 8 d
# couette box's bulk mu 12 % above an 80 x 80 d bed's at I ~ 0.02. This asks the same of
# the other flows and of a faster couette point: each point in its default box and in a
# box twice as long and wide, 3 seeds each, with the default (chute: the study's) protocol.
# Compare with studies/big_steady_compare.py results/lateral (it pairs the studies that
# differ only in lx_d, ly_d). 40 min wall on 2 cores through the SLURM profile (1.88e10
# atom-steps with the chutes' steady control).
#   snakemake --cores 2 --configfile config/lateral.yaml --until coarse_grain
#   snakemake --profile profiles/slurm --configfile config/lateral.yaml --until coarse_grain
results: results/lateral

studies:
  - name: couette_10x8      # the default sweep's couette V = 0.4 (the fast end, I ~ 0.06)
    flow: couette
    base: {P: 200, V: 0.4, h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 0.5, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3]
  - name: couette_20x16
    flow: couette
    base: {P: 200, V: 0.4, h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 0.5, lx_d: 20, ly_d: 16}
    seeds: [1, 2, 3]
  - name: gravity_shear_10x8   # the deep creeping zone (default sweep's V = 0.2)
    flow: gravity_shear
    base: {P: 100, V: 0.2, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 1.0, n_snapshots: 400, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3]
  - name: gravity_shear_20x16
    flow: gravity_shear
    base: {P: 100, V: 0.2, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 1.0, n_snapshots: 400, lx_d: 20, ly_d: 16}
    seeds: [1, 2, 3]
  - name: bidisperse_14x12     # the default sweep's bidisperse, fraction of large 0.5
    flow: bidisperse_shear
    base: {P: 100, V: 0.2, size_ratio: 1.5, fraction_large: 0.5, h_d: 14, kappa: 10000,
           t_prepare: 0.06, t_steady: 0.5, t_sample: 0.25, lx_d: 14, ly_d: 12}
    seeds: [1, 2, 3]
  - name: bidisperse_28x24
    flow: bidisperse_shear
    base: {P: 100, V: 0.2, size_ratio: 1.5, fraction_large: 0.5, h_d: 14, kappa: 10000,
           t_prepare: 0.06, t_steady: 0.5, t_sample: 0.25, lx_d: 28, ly_d: 24}
    seeds: [1, 2, 3]
  - name: chute_10x8           # the study's h_d 20 chute at 24 degrees (2 of 3 seeds steady there)
    flow: chute
    base: {polydispersity: 0.2, t_prepare: 0.05, t_steady: 1.5, t_steady_max: 3.0, t_sample: 1.0,
           h_d: 20, theta: 24, lx_d: 10, ly_d: 8}
    seeds: [1, 2, 3]
  - name: chute_20x16
    flow: chute
    base: {polydispersity: 0.2, t_prepare: 0.05, t_steady: 1.5, t_steady_max: 3.0, t_sample: 1.0,
           h_d: 20, theta: 24, lx_d: 20, ly_d: 16}
    seeds: [1, 2, 3]

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}
resolution_study: false
