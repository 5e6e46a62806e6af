# Virial against contact stress on the same trajectories (same case parameters and seed:
# LAMMPS on one rank is deterministic, and dumping contacts adds no force), and the same
# trajectory sampled five times more often. Run after the default sweep:
#   snakemake --cores 2 --configfile config/methods.yaml
defaults:
  kappa: 2000
  steps_per_collision: 25
  lx_d: 10
  ly_d: 8
  n_snapshots: 20
studies:
  - name: couette_contact
    flow: couette
    base: {P: 200, h_d: 14, t_prepare: 0.04, t_steady: 0.25, t_sample: 0.25, V: 0.2}
    coarse_grain: {stress: contact}
  - name: gravity_shear_contact
    flow: gravity_shear
    base: {P: 100, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 0.25, V: 0.2}
    coarse_grain: {stress: contact}
  - name: gravity_shear_dense   # the same trajectory sampled 5x more often
    flow: gravity_shear
    base: {P: 100, h_d: 18, t_prepare: 0.06, t_steady: 0.25, t_sample: 0.25, V: 0.2, n_snapshots: 100}
coarse_grain: {kernel: gaussian, width_d: 1.0, weighting: point, n_blocks: 5}
resolution_study: false
