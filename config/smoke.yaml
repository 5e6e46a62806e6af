# Smoke sweep for the tests: every flow, two points each, a few hundred grains, short runs.
# The whole workflow (simulate -> parse -> coarse-grain -> dataset -> train) in about a minute.
results: results

defaults:
  kappa: 2000
  steps_per_collision: 25
  lx_d: 6
  ly_d: 5
  h_d: 8
  t_prepare: 0.02
  t_steady: 0.02
  t_sample: 0.02
  n_snapshots: 5

studies:
  - name: couette
    flow: couette
    base: {P: 200}
    vary: {V: [0.1, 0.2, 0.3]}
  - name: gravity_shear
    flow: gravity_shear
    base: {P: 100}
    vary: {V: [0.1, 0.2, 0.3]}
  - name: chute
    flow: chute
    vary: {theta: [22, 24, 26]}
  - name: bidisperse
    flow: bidisperse_shear
    base: {P: 100, V: 0.2}
    vary: {fraction_large: [0.3, 0.5, 0.7]}
  - name: vertical_chute    # mu at the walls rho_p phi g W / (2 P) = 0.47, 0.39, 0.30
    flow: vertical_chute
    vary: {P: [125, 150, 200]}

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 2}

dataset:
  n_xi: 16
  wall_layer_d: 1.5
  seed: 0
  exclude_unsteady: false  # smoke runs are too short to pass the steady test: kept, each warned

train:
  epochs: 30
  width: 12
  modes: 6
  n_layers: 2

resolution_study: true

solve:           # the solver's fits and learned closures kept to seconds
  maxfev: 20
  epochs: 15
  members: 3
  n_boot: 200
