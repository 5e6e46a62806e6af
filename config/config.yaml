# granflow default sweep: all five flows, small enough to run in minutes on 2 cores.
# Units SI (glass-bead scale: d = 1 mm, rho_p = 2500 kg/m^3). Every key is documented in
# workflow/schemas/config.schema.yaml; unset keys take the defaults of granflow.config.schema.
results: results

defaults:
  kappa: 2000               # kn/(P d): soft but overlaps stay ~1/kappa = 5e-4 d
  steps_per_collision: 10   # dt = t_c/10: the convergence study resolves no difference from
                            # t_c/100 in any flow (docs/results/convergence.md); 2.5x cheaper than t_c/25
  restitution: 0.9
  mu: 0.5
  lx_d: 10
  ly_d: 8
  n_snapshots: 100          # 20 alias the bed's elastic breathing: d(szz)/dz off by 15 %

studies:
  - name: couette           # plane shear, no gravity: uniform stress, linear-ish velocity
    flow: couette
    # t_steady 0.25 s: V = 0.4 not steady; t_steady_max: the steady phase grows by t_sample
    # until the steady test passes (granflow.stationarity); t_sample 0.5 s: a 0.25 s window
    # held 2.5-3.8 effective samples (tau_int 0.06-0.11 s), too few for the test to tell
    # d +- 20 % between amorphous walls (walls: amorphous, granflow.basepack): a monodisperse bed
    # between square-lattice walls crystallised (V 0.4: 90 % within 3 s) and 2 of 4 were steady
    base: {P: 200, h_d: 14, polydispersity: 0.2, walls: amorphous, t_prepare: 0.04,
           t_steady: 0.5, t_sample: 0.5, t_steady_max: 1.0}
    vary: {V: [0.05, 0.1, 0.2, 0.4]}
  - name: gravity_shear     # plate shear on a heavy bed: shear band, creep below
    flow: gravity_shear     # the only flow with a deep creeping zone: densest sweep, and a 1 s
    # window (0.25 s left 14 of 32 points of the creeping zone below their own SEM; 1 s: the
    # closure's creeping error 0.72 -> 0.40 decades on the same test case)
    # 400 snapshots keep the 2.5 ms interval of 100 in 0.25 s: 100 in 1 s alias the bed's
    # breathing mode (d sigma_zz/dz off rho g by up to 8.7 %, as 20 in 0.25 s did)
    base: {P: 100, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 1.0, n_snapshots: 400}
    vary: {V: [0.05, 0.1, 0.15, 0.2, 0.3, 0.4]}
  - name: chute             # free-surface flow down a rough, amorphous incline (granflow.basepack)
    flow: chute             # grains d +- 20 %: a monodisperse bed orders into layers and
    # accelerates at every angle (docs/results/study.md). Settled for 0.15 s, then started
    # at the steady speed (rheology.CHUTE_START; docs/results/chute_steady.md). The steady test needs
    # a window of 4 x 2T, 2T the bed's relaxation (stationarity.tau_floor), which grows as
    # h^1.5: 3.3-4.9 s at h_d 14, too dear for make run (its 1 s windows were too short to
    # tell), 2.0-3.2 s at h_d 10, where a 4.65 s run costs what 2.2 s did at h_d 14 (3 s
    # windows: 23 and 24 deg steady, 25 deg 3.8 effective samples; 3.5 s: all three
    # steady, 4.5-7 effective samples, make run 8 min 22 s). The steady phase grows by one
    # window if it drifts
    base: {h_d: 10, polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.0, t_steady_max: 4.5,
           t_sample: 3.5, n_snapshots: 200}
    vary: {theta: [23.0, 24.0, 25.0]}
  - name: bidisperse        # gravity shear of a 1.5:1 mixture, at kappa 2000 as every flow (1e4
    flow: bidisperse_shear  # before: its largest overlap 0.8-1.5 % d; at 2000 2.1 %, under the 5 %
    # guard; size ratio 2 with 80 % large, the study's heaviest, 3.4 %); fraction 0.25 and 0.75
    # steady at 2000 (verdicts ruling out 25 % and 52 %), at 0.4-0.6 x the CPU
    base: {P: 100, V: 0.2, size_ratio: 1.5, h_d: 14, lx_d: 14, ly_d: 12,
           t_prepare: 0.06, t_steady: 0.5, t_sample: 0.25}  # t_steady 0.25 s: not steady (study)
    vary: {fraction_large: [0.25, 0.5, 0.75]}
  - name: vertical_chute    # gravity along x between two amorphous rough walls W = 16 d apart,
    flow: vertical_chute    # P on a servo wall: mu_wall = rho_p phi g W / (2 P) = 0.448, 0.424
    # (derived.mu_wall): sheared layers at the walls, a creeping plug between (creep length
    # 0.7-0.8 d). d +- 20 % as the chute. It flows only in a narrow range: P 300 (mu_wall
    # 0.396) arrests, P 250 (0.475) swings slowly (tau_int 0.37 s: 3.2 effective samples in
    # 1.2 s, too short to tell); P 265 and 280 are steady (tau_int 0.13 and 0.09 s). 1.2 s of
    # 300 snapshots (4 ms apart; 20 snapshots aliased the bed's breathing: momentum balance
    # off by 10 %)
    base: {h_d: 16, lx_d: 8, ly_d: 6, polydispersity: 0.2, t_prepare: 0.04, t_steady: 0.3,
           t_sample: 1.2, n_snapshots: 300}
    vary: {P: [265, 280]}

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}

dataset:
  n_xi: 32
  wall_layer_d: 2.0
  seed: 0
  arrested_I: 1.0e-4        # a case that flows nowhere (max I below this) is split 'excluded'
  split: {val_fraction: 0}  # few cases: every non-test case trains (settings chosen by CV)

train:                      # best leave-one-case-out CV score over the training cases, both
  width: 8                  # goal ratios at once (python -m studies.closure_study --configs
  modes: 6                  # second-grid --select goal); the default width 32 and 12 modes fit
  # the noise
  n_layers: 2
  loss_min_snr: 1.0         # creeping targets below their own SEM stay out of the loss
  num_threads: 1            # 2 threads on a shared 2-core machine were 80x slower
resolution_study: true
