# Is the couette slow mode longer than 1 s? (NOTES, weakness 1.) Two study
# points that were not steady in any seed with 1 s windows (V 0.1 and 0.4 at P 200: drifts
# and "too short to tell"), with 3 s windows, 3 seeds each; everything else as the study's
# couette (config/study.yaml). ~10 min of one core. Result: tau_int 0.30-1.04 s (0.116 s
# with 1 s windows); V 0.1 steady 3/3, V 0.4 1/3; the steady verdicts rule out only drifts of 33-103 %.
#   snakemake --cores 2 --configfile config/couette_window.yaml --until coarse_grain
#   PYTHONPATH=$PWD/src .venv/bin/python studies/study_report.py results/couette_window \
#       --md /tmp/couette_window.md --figures /tmp/couette_window --title "Couette with 3 s windows"
results: results/couette_window

defaults:
  kappa: 2000
  steps_per_collision: 10
  restitution: 0.9
  mu: 0.5
  lx_d: 10
  ly_d: 8
  n_snapshots: 100

studies:
  - name: couette
    flow: couette
    base: {h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 3.0, t_steady_max: 1.5}
    vary: {V: [0.1, 0.4], P: [200]}
    seeds: [1, 2, 3]
  - name: couette_poly      # the same with d +- 20 % (a bed that does not order)
    flow: couette
    base: {h_d: 14, t_prepare: 0.04, t_steady: 0.5, t_sample: 3.0, t_steady_max: 1.5,
           polydispersity: 0.2}
    vary: {V: [0.1, 0.4], P: [200]}
    seeds: [1, 2, 3]

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}
resolution_study: false
