# Chutes with a steady range. The study's h_d 20 chute at four angles, 3 seeds each,
# started on the measured-speed Bagnold profile (granflow.rheology.CHUTE_START) after a prepare
# long enough to settle the bed (0.15 s). A case is steady when the steady test
# (granflow.stationarity) passes on its sampling window; no steady phase is grown.
#   chute_20x16: a 20 x 16 d box, 2 s windows; 58 min on 2 cores.
#   chute_10x8: the 10 x 8 d box, 10 s windows. The bed's mean speed relaxes on
#     T = 0.5-1.0 s (rheology.chute_relaxation_time), so a 2 s window holds about one
#     independent sample of it whatever the box; T does not depend on the box's width.
# Results: docs/results/chute_steady.md. Run one study (here chute_10x8; each target is a case's
# profiles.nc, as --until alone would also ask for rule all's inputs), then the page:
#   snakemake --cores 2 --configfile config/chute_steady.yaml --scheduler greedy \
#     --set-threads coarse_grain=1 --keep-going \
#     results/chute_steady/runs/chute_10x8/theta~{22,23,24,25}_seed~{1,2,3}/profiles.nc
#   PYTHONPATH=$PWD/src .venv/bin/python studies/study_report.py results/chute_steady \
#     --md docs/results/chute_steady.md --figures docs/results/chute_steady \
#     --title "Chutes with a steady range"
results: results/chute_steady

studies:
  - name: chute_20x16
    flow: chute
    # t_sample 2 s: tau_int of vx_flow, as estimated in the window, reaches 0.3-0.45 s, and a 1 s
    # window held 2.2-2.9 effective samples at 22-23 deg, too few for the test to tell. The
    # steady phase is 1.5 s, not grown: a 1 s phase let the start's last 1-4 % show as drift
    # and every growth step costs 2 s of the bigger box (second try); the verdict is on the window
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.5, t_steady_max: null, t_sample: 2.0,
           h_d: 20, lx_d: 20, ly_d: 16}
    vary: {theta: [22, 23, 24, 25]}
    seeds: [1, 2, 3]
  - name: chute_10x8        # the same beds in the 4x cheaper 10 x 8 d box, with 10 s windows
    flow: chute
    # t_sample 10 s: the bed's mean speed relaxes on T = U / (g cos theta I dmu/dI), 0.53-0.98 s
    # at 22-25 deg on CHUTE_START, so its tau_int = 2T is 1-2 s, as long as chute_20x16's 2 s
    # window. On a stationary OU series with T 0.75 s the test flags 19 % of 2 s windows per
    # series as drifting (11 % too short to tell) and 7 % (3 %) of 10 s ones, against 2.5 %
    # nominal (studies/steady_false_alarms.py). T does not depend on the box's width, so
    # the narrower box pays for the longer window
    base: {polydispersity: 0.2, t_prepare: 0.15, t_steady: 1.5, t_steady_max: null, t_sample: 10.0,
           h_d: 20, lx_d: 10, ly_d: 8}
    vary: {theta: [22, 23, 24, 25]}
    seeds: [1, 2, 3]
