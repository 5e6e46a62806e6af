# Convergence study: what each DEM choice costs and what it changes.
#   snakemake --cores 2 --configfile config/convergence.yaml
# -> results/reports/speed_vs_error.csv, pareto.png, recommendations.{csv,md},
#    convergence_<flow>.png (docs/results/convergence.md explains every column).
#
# Per flow: one reference scene `<flow>_ref` (the middle point of the default sweep, at
# the default settings kappa = 2000, t_c/dt = 25; three replicate seeds give the noise
# floor) and one study per choice that changes only that choice (granflow.convergence
# refuses a study that changes anything else). The CG width needs no new run: the
# reference's particles are coarse-grained again at each width (rule convergence_cg).
# Each choice is compared with its own most refined run (more steps per collision,
# stiffer, wider, longer, denser sampling, narrower kernel).
#
# Cost: about 20 LAMMPS runs per flow, 1 to 7 times a reference run each
# (`granflow cases` lists the atom-steps); hours on 2 cores, minutes on a cluster
# (snakemake --profile profiles/slurm). Every key of `defaults` is set here because
# Snakemake merges this file over config/config.yaml's.
results: results

defaults:
  kappa: 2000
  steps_per_collision: 25
  restitution: 0.9
  mu: 0.5
  lx_d: 10
  ly_d: 8
  n_snapshots: 20

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}
resolution_study: false

studies:
  # ------------------------------------------------------------------ couette
  - name: couette_ref
    flow: couette
    # t_steady 0.5 s as in the default sweep: the first run of this study at 0.25 s had a vx
    # noise floor of 32 % between seeds (the shear profile had not settled)
    base: &couette {P: 200, V: 0.2, h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 0.25}
    seeds: [1, 2, 3]
  - {name: couette_spc, flow: couette, base: *couette, vary: {steps_per_collision: [10, 20, 50, 100]}}
  - {name: couette_kappa, flow: couette, base: *couette, vary: {kappa: [1000, 10000, 100000]}}
  - {name: couette_lateral_6, flow: couette, base: {<<: *couette, lx_d: 6, ly_d: 5}}
  - {name: couette_lateral_20, flow: couette, base: {<<: *couette, lx_d: 20, ly_d: 16}}
  - {name: couette_t_steady, flow: couette, base: *couette, vary: {t_steady: [0.1, 0.25, 1.0]}}
  - {name: couette_t_sample, flow: couette, base: *couette, vary: {t_sample: [0.1, 0.5]}}
  - {name: couette_n_snapshots, flow: couette, base: *couette, vary: {n_snapshots: [5, 10, 40]}}

  # ------------------------------------------------------------ gravity_shear
  - name: gravity_shear_ref
    flow: gravity_shear
    base: &gravity_shear {P: 100, V: 0.2, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 0.25}
    seeds: [1, 2, 3]
  - {name: gravity_shear_spc, flow: gravity_shear, base: *gravity_shear, vary: {steps_per_collision: [10, 20, 50, 100]}}
  # kappa 1e3 stops on the overlap guard while the heavy bed settles (5.05 % d, step 3575)
  - {name: gravity_shear_kappa, flow: gravity_shear, base: *gravity_shear, vary: {kappa: [3000, 10000, 100000]}}
  - {name: gravity_shear_lateral_6, flow: gravity_shear, base: {<<: *gravity_shear, lx_d: 6, ly_d: 5}}
  - {name: gravity_shear_lateral_20, flow: gravity_shear, base: {<<: *gravity_shear, lx_d: 20, ly_d: 16}}
  - {name: gravity_shear_t_steady, flow: gravity_shear, base: *gravity_shear, vary: {t_steady: [0.05, 0.1, 0.5]}}
  - {name: gravity_shear_t_sample, flow: gravity_shear, base: *gravity_shear, vary: {t_sample: [0.1, 0.5]}}
  - {name: gravity_shear_n_snapshots, flow: gravity_shear, base: *gravity_shear, vary: {n_snapshots: [5, 10, 40]}}

  # -------------------------------------------------------------------- chute
  - name: chute_ref
    flow: chute
    base: &chute {theta: 21.25, h_d: 14, t_prepare: 0.05, t_steady: 0.8, t_sample: 0.3}
    seeds: [1, 2, 3]
  - {name: chute_spc, flow: chute, base: *chute, vary: {steps_per_collision: [10, 20, 50, 100]}}
  - {name: chute_kappa, flow: chute, base: *chute, vary: {kappa: [1000, 10000, 100000]}}
  - {name: chute_lateral_6, flow: chute, base: {<<: *chute, lx_d: 6, ly_d: 5}}
  - {name: chute_lateral_20, flow: chute, base: {<<: *chute, lx_d: 20, ly_d: 16}}
  - {name: chute_t_steady, flow: chute, base: *chute, vary: {t_steady: [0.2, 0.4, 1.6]}}
  - {name: chute_t_sample, flow: chute, base: *chute, vary: {t_sample: [0.15, 0.6]}}
  - {name: chute_n_snapshots, flow: chute, base: *chute, vary: {n_snapshots: [5, 10, 40]}}

  # --------------------------------------------------------------- bidisperse
  # reference kappa is 1e4 here (the default sweep's: heavy grains settle hard), so the
  # kappa study adds 3e3 and 1e5 (kappa 1e3 stops on the overlap guard while the bed settles:
  # 5.5 % d at step 4125 of the prepare phase)
  - name: bidisperse_ref
    flow: bidisperse_shear
    base: &bidisperse {P: 100, V: 0.2, size_ratio: 1.5, fraction_large: 0.5, h_d: 14, lx_d: 14, ly_d: 12,
                       kappa: 10000, t_prepare: 0.06, t_steady: 0.25, t_sample: 0.25}
    seeds: [1, 2, 3]
  - {name: bidisperse_spc, flow: bidisperse_shear, base: *bidisperse, vary: {steps_per_collision: [10, 20, 50, 100]}}
  - {name: bidisperse_kappa, flow: bidisperse_shear, base: *bidisperse, vary: {kappa: [3000, 100000]}}
  - {name: bidisperse_lateral_8, flow: bidisperse_shear, base: {<<: *bidisperse, lx_d: 8, ly_d: 7}}
  - {name: bidisperse_lateral_24, flow: bidisperse_shear, base: {<<: *bidisperse, lx_d: 24, ly_d: 20}}
  - {name: bidisperse_t_steady, flow: bidisperse_shear, base: *bidisperse, vary: {t_steady: [0.05, 0.1, 0.5]}}
  - {name: bidisperse_t_sample, flow: bidisperse_shear, base: *bidisperse, vary: {t_sample: [0.1, 0.5]}}
  - {name: bidisperse_n_snapshots, flow: bidisperse_shear, base: *bidisperse, vary: {n_snapshots: [5, 10, 40]}}

# granflow.convergence (docs/results/convergence.md). Per flow label: the reference study and, per
# choice, the studies that vary it (parameter and refined direction have defaults:
# steps_per_collision, kappa, lateral = lx_d with ly_d, t_steady, t_sample, n_snapshots:
# refined = largest; cg_width: refined = narrowest).
convergence:
  tolerance: 0.05             # accepted relative error where the noise floor is smaller
  noise_factor: 2.0           # within tolerance: error <= max(noise_factor x noise floor, tolerance)
  wall_d: 2.0                 # diameters left out next to each wall / free surface
  metrics: [vx, phi, mu, mu_s, mu_2, I_0]   # errors that must stay within tolerance
  monotone: true              # a variant counts only if every more refined one passes too
  conventional: {kn_mgd: 200000, steps_per_collision: 50}   # kn = 2e5 m g/d, dt = t_c/50
  flows:
    couette:
      reference: couette_ref
      choices:
        steps_per_collision: [couette_spc]
        kappa: [couette_kappa]
        lateral: [couette_lateral_6, couette_lateral_20]
        t_steady: [couette_t_steady]
        t_sample: [couette_t_sample]
        n_snapshots: [couette_n_snapshots]
        cg_width: {widths: [0.5, 1.5, 2, 3]}
    gravity_shear:
      reference: gravity_shear_ref
      choices:
        steps_per_collision: [gravity_shear_spc]
        kappa: [gravity_shear_kappa]
        lateral: [gravity_shear_lateral_6, gravity_shear_lateral_20]
        t_steady: [gravity_shear_t_steady]
        t_sample: [gravity_shear_t_sample]
        n_snapshots: [gravity_shear_n_snapshots]
        cg_width: {widths: [0.5, 1.5, 2, 3]}
    chute:
      reference: chute_ref
      choices:
        steps_per_collision: [chute_spc]
        kappa: [chute_kappa]
        lateral: [chute_lateral_6, chute_lateral_20]
        t_steady: [chute_t_steady]
        t_sample: [chute_t_sample]
        n_snapshots: [chute_n_snapshots]
        cg_width: {widths: [0.5, 1.5, 2, 3]}
    bidisperse:
      reference: bidisperse_ref
      choices:
        steps_per_collision: [bidisperse_spc]
        kappa: [bidisperse_kappa]
        lateral: [bidisperse_lateral_8, bidisperse_lateral_24]
        t_steady: [bidisperse_t_steady]
        t_sample: [bidisperse_t_sample]
        n_snapshots: [bidisperse_n_snapshots]
        cg_width: {widths: [0.5, 1.5, 2, 3]}
