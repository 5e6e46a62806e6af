# Issue 12.4 (session 7): chutes with a steady range. The study's h_d 20 chute at four angles in
# a 20 x 16 d box (10 x 8 d's noise hides a creep of a few per cent per second that 20 x 16 d
# resolves: config/lateral.yaml), 3 seeds each, started on the measured-speed Bagnold profile
# (granflow.rheology.CHUTE_START) after a prepare long enough to settle the bed (0.15 s).
# chute_10x8 is config/study.yaml's chute block (two depths, the study's 10 x 8 d box) with the
# same start. A case is steady when the steady test (granflow.stationarity) passes on its
# sampling window (chute_10x8: its steady phase grows by t_sample until the test passes on the
# last t_sample of it, to at most t_steady_max).
# chute_20x16: 58 min on 2 cores (session 7, docs/chute_steady.md); chute_10x8 (about 20 min)
# was not run in session 7. Both studies, then the page (of what has run):
#   snakemake --cores 2 --configfile config/chute_steady.yaml --until physics_checks
#   PYTHONPATH=$PWD/src .venv/bin/python benchmarks/study_report.py results/chute_steady \
#     --md docs/chute_steady.md --figures docs/chute_steady \
#     --title "Chutes with a steady range (issue 12.4)"
results: results/chute_steady

studies:
  - name: chute_20x16
    flow: chute
    # t_sample 2 s: tau_int of vx_flow reaches 0.3-0.45 s in this box, and a 1 s window held
    # 2.2-2.9 effective samples at 22-23 deg, too few for the test to tell (first try). The
    # steady phase is 1.5 s, not grown: a 1 s phase let the start's last 1-4 % show as drift
    # and every growth step costs 2 s of the bigger box (second try); the verdict is on the window
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.5, t_steady_max: null, t_sample: 2.0,
           h_d: 20, lx_d: 20, ly_d: 16}
    vary: {theta: [22, 23, 24, 25]}
    seeds: [1, 2, 3]
  - name: chute_10x8        # config/study.yaml's chute block, as the study runs it (10 x 8 d)
    flow: chute
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.0, t_steady_max: 3.0, t_sample: 1.0}
    vary: {h_d: [14, 20], theta: [22, 23, 24, 25]}
    seeds: [1, 2, 3]

coarse_grain: {kernel: gaussian, width_d: 1.0, stress: virial, weighting: point, n_blocks: 5}
resolution_study: false
