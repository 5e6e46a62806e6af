# granflow study sweep (issue 12): the closure's training set. 55 parameter points x 3 seeds
# = 165 cases; each point's seeds are pooled into one ensemble profile (rule ensemble), which
# the dataset uses. Sizes and windows are the default sweep's (docs/convergence.md), with the
# steady control (t_steady_max) on every flow. Run:
#   snakemake --cores 2 --keep-going --scheduler greedy --set-threads coarse_grain=1 \
#             --configfile config/study.yaml     (2 cores, ~2 h: docs/study.md)
#   snakemake --profile profiles/slurm --configfile config/study.yaml
# Results go to results/study (run folders are not committed; docs/study.md and
# docs/closure_study/ hold the dataset summary, metrics and figures).
results: results/study

defaults:
  kappa: 2000
  steps_per_collision: 10
  restitution: 0.9
  mu: 0.5
  lx_d: 10
  ly_d: 8
  n_snapshots: 100

studies:
  - name: couette           # homogeneous shear: I from 0.005 to 0.14 (V x P)
    flow: couette
    # 1 s windows (0.5 s until session 10 ruled out only drifts of 72 % or more)
    base: {h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 1.0, t_steady_max: 1.5}
    vary: {V: [0.05, 0.1, 0.2, 0.4], P: [100, 200, 400, 800]}
    seeds: [1, 2, 3]
  - name: gravity_shear     # the deep creeping zone: the densest grid; P sets the ratio of the
    flow: gravity_shear     # bed's weight to the plate load (rho g h / P = 0.7 - 2.6). P = 50 at
    # kappa 2000 (kn = 100 N/m) stops on the overlap guard while the bed settles (5.06 % d)
    base: {h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 1.0, n_snapshots: 400, t_steady_max: 0.75}
    vary: {V: [0.05, 0.1, 0.15, 0.2, 0.3, 0.4], P: [100, 200, 400]}
    seeds: [1, 2, 3]
  - name: chute             # polydisperse (d +- 20 %) on an amorphous base: a monodisperse bed
    flow: chute             # orders into layers and accelerates (docs/study.md); two depths.
    # Settled for 0.15 s, then started at the steady speed (rheology.CHUTE_START): Jop's law
    # started it at half and it crept for 3-4 s (session 6-7; docs/chute_steady.md).
    # Windows of 6 s: the steady test needs >= 4 x 2T (T = rheology.chute_relaxation_time,
    # 2T ~ h^1.5), 3.3-4.9 s at h_d 14 (session 10); h_d 20 would need ~10 s (+1 h of CPU):
    # config/chute_steady.yaml runs it (12 of 12 seeds steady, docs/chute_steady.md)
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.0, t_steady_max: 2.5, t_sample: 6.0}
    vary: {h_d: [10, 14], theta: [22, 23, 24, 25]}  # 21.5 at h_d 14: one seed arrested, one creeping up (first try)
    seeds: [1, 2, 3]
  - name: bidisperse        # gravity shear of a mixture: size ratio x number fraction of large
    flow: bidisperse_shear
    base: {P: 100, V: 0.2, h_d: 14, lx_d: 14, ly_d: 12, kappa: 10000, t_prepare: 0.06,
           t_steady: 0.5, t_sample: 0.25}
    vary: {size_ratio: [1.25, 1.5, 2.0], fraction_large: [0.25, 0.5, 0.75]}
    seeds: [1, 2, 3]
  - name: vertical_chute    # a creeping plug between two sheared layers (GDR MiDi 2004): gravity
    flow: vertical_chute    # along x between amorphous walls W = 16 d apart, P on a servo wall;
    # mu_wall = rho_p phi g W / (2 P) = 0.49, 0.46, 0.42, 0.40 (derived.mu_wall). The default
    # sweep's sizes and window (1.2 s: tau_int of the plug's speed ~0.12 s)
    base: {h_d: 16, lx_d: 8, ly_d: 6, polydispersity: 0.2, t_prepare: 0.04, t_steady: 0.3,
           t_sample: 1.2, n_snapshots: 300, t_steady_max: 1.5}
    vary: {P: [240, 260, 280, 300]}
    seeds: [1, 2, 3]

# lateral_cell_d 4: T_cell about cells of about 4 d (2 x 2 cells in the 10 x 8 d boxes, each
# cell-slab ~20 grains), the fluctuations without the whole plane's swings (session 18)
coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5,
               lateral_cell_d: 4.0}

dataset:
  n_xi: 32
  wall_layer_d: 2.0
  seed: 0
  arrested_I: 1.0e-4
  split: {val_fraction: 0.15}   # held out by parameter point (seeds pooled), never by seed

train:                          # width and modes chosen per task by 5-fold CV over the training
  width: 8                      # points only (granflow.closure_cv; test splits never seen);
  modes: 6                      # the rest as the default sweep's (CV there, session 2)
  n_layers: 2
  loss_min_snr: 1.0
  num_threads: 1
  cv_folds: 5
  cv_grid: {width: [8, 16], modes: [6, 12]}
  cv_metric: rel_l2
resolution_study: false
