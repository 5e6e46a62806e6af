# granflow study sweep v2: the closure's training set and the solver's test set. 92 parameter
# points x 3 seeds = 276 cases over the five flows; each point's seeds are pooled into one
# ensemble profile (rule ensemble), which the dataset uses. Split by parameter point (seeds
# pooled, never by seed): with every point usable, 65 train and 27 test points, >= 4 test
# points per flow (val_fraction 0: the widths are chosen by CV over the training points).
# One stiffness number, kappa = 2000, for every flow. Profiles kept to the walls
# (wall_layer_d 0: the material's edges, phi >= 0.5 of its bulk value). Run (resumable:
# snakemake reruns only what is missing):
#   snakemake --cores 2 --keep-going --scheduler greedy --set-threads coarse_grain=1 \
#             --configfile config/study.yaml     (2 cores, ~3.75 h of CPU, ~3.4 h: docs/results/study_v2.md)
#   snakemake --profile profiles/slurm --configfile config/study.yaml
# Results go to results/study (run folders are not committed; docs/results/study.md and
# docs/results/closure_study/ hold the dataset summary, metrics and figures).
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
  - name: couette           # homogeneous shear: I from ~0.003 to 0.14 (V x P); d +- 20 %
    flow: couette           # between amorphous walls (a monodisperse bed between square-lattice
    # walls crystallised, 29 of 48 steady in v1, verdicts ruling out 76 %)
    base: {h_d: 14, polydispersity: 0.2, walls: amorphous, t_prepare: 0.04, t_steady: 0.5,
           t_sample: 1.0, t_steady_max: 1.5}
    vary: {V: [0.025, 0.05, 0.1, 0.2, 0.4], P: [100, 200, 400, 800]}
    seeds: [1, 2, 3]
  - name: gravity_shear     # the deep creeping zone: the densest grid; P sets the ratio of the
    flow: gravity_shear     # bed's weight to the plate load (rho g h / P = 0.7 - 2.6). P = 50 at
    # kappa 2000 (kn = 100 N/m) stops on the overlap guard while the bed settles (5.06 % d)
    base: {h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 1.0, n_snapshots: 400, t_steady_max: 0.75}
    vary: {V: [0.05, 0.1, 0.15, 0.2, 0.3, 0.4], P: [100, 200, 300, 400]}
    seeds: [1, 2, 3]
  - name: chute             # polydisperse (d +- 20 %) on an amorphous base; four depths at five
    flow: chute             # angles: 21 and 22 deg are near the stopping angle of the thin beds
    # (h_stop: the thin-layer effect, Fr against h / h_stop), each steady or arrested by the
    # test. Settled for 0.15 s, then started at the steady speed (rheology.CHUTE_START).
    # Windows of 6 s: the steady test needs >= 4 x 2T (T = rheology.chute_relaxation_time,
    # 2T ~ h^1.5), 3.3-4.9 s at h_d 14
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.0, t_steady_max: 2.5, t_sample: 6.0}
    vary: {h_d: [6, 8, 10, 14], theta: [21, 22, 23, 24, 25]}
    seeds: [1, 2, 3]
  - name: bidisperse        # gravity shear of a mixture: size ratio x number fraction of large
    flow: bidisperse_shear  # grains; kappa 2000 as every flow (v1: 1e4)
    base: {P: 100, V: 0.2, h_d: 14, lx_d: 14, ly_d: 12, t_prepare: 0.06, t_steady: 0.5,
           t_sample: 0.25}
    vary: {size_ratio: [1.25, 1.5, 1.75, 2.0], fraction_large: [0.2, 0.4, 0.6, 0.8]}
    seeds: [1, 2, 3]
  - name: vertical_chute    # a creeping plug between two sheared layers (GDR MiDi 2004): gravity
    flow: vertical_chute    # along x between amorphous walls W = 16 d apart, P on a servo wall;
    # mu_wall = rho_p phi g W / (2 P) = 0.495 ... 0.41 (derived.mu_wall): in one seed at W 16,
    # mu_wall 0.396 arrested and 0.424-0.475 flowed. The default sweep's sizes; 2 s windows
    # (tau_int of the plug's speed 0.09-0.37 s: 1.2 s held 3.2 effective samples at 0.475)
    base: {h_d: 16, lx_d: 8, ly_d: 6, polydispersity: 0.2, t_prepare: 0.04, t_steady: 0.3,
           t_sample: 2.0, n_snapshots: 500, t_steady_max: 1.5}
    vary: {P: [240, 250, 260, 270, 280, 290]}
    seeds: [1, 2, 3]
  - name: vertical_chute_wide  # W = 24 d at the same mu_wall (0.495 ... 0.41): the plug's
    flow: vertical_chute       # width in d at a given stress, and a second study so that the
    # flow holds >= 4 test points (each study holds out one interior and one edge point)
    base: {h_d: 24, lx_d: 8, ly_d: 6, polydispersity: 0.2, t_prepare: 0.04, t_steady: 0.3,
           t_sample: 2.0, n_snapshots: 500, t_steady_max: 1.5}
    vary: {P: [360, 375, 390, 405, 420, 435]}
    seeds: [1, 2, 3]

# lateral_cell_d 4: T_cell about cells of about 4 d (2 x 2 cells in the 10 x 8 d boxes, each
# cell-slab ~20 grains), the fluctuations without the whole plane's swings
coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5,
               lateral_cell_d: 4.0}

dataset:
  n_xi: 32
  wall_layer_d: 0.0             # the profiles reach the material's edges at both walls
  seed: 0
  arrested_I: 1.0e-4
  # held out by parameter point (seeds pooled), never by seed; 15 % interior and 15 % edge
  # points per study (>= 1 each), the rest trains
  split: {val_fraction: 0, test_interp_fraction: 0.15, extrap_fraction: 0.15}

train:                          # width and modes chosen per task by 5-fold CV over the training
  width: 8                      # points only (granflow.closure_cv; test splits never seen);
  modes: 6                      # the rest as the default sweep's (chosen by CV there)
  n_layers: 2
  loss_min_snr: 1.0
  num_threads: 1
  cv_folds: 5
  cv_grid: {width: [8, 16], modes: [6, 12]}
  cv_metric: rel_l2
resolution_study: false
