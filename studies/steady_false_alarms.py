"""False alarms of the steady test (granflow.analysis.stationarity) against the window's length.

Two sources of stationary windows:

  * synthetic (default): an Ornstein-Uhlenbeck series of relaxation time T (seconds) sampled
    every `--dt` seconds (the chute's thermo spacing, 0.018 s), plus white noise of `--white`
    times its standard deviation (the collisional jitter of ke_flow and vx_flow), for each
    window length in `--windows`. `drift_test` runs on each replica with the case verdict's
    critical value for two tested series (Bonferroni m = 2), so the nominal rate per series
    is ALPHA / 2 = 2.5 %. Printed per window: rows, the true statistical inefficiency g of
    the series, the median estimate, the fraction flagged as drifting (false alarms), and
    the fraction "too short to tell" (n_eff < MIN_N_EFF). `--drift D` adds a linear drift of
    D OU standard deviations over each window, and the flagged fraction becomes the power.
    `--estimator` picks where the drift test's g comes from: `window` (the workflow's: Geyer's
    sequence on the window's own residuals), `parametric` (a candidate, not in the workflow:
    rho(t) = A exp(-t / tau) fitted over the first e-fold of the bias-corrected
    autocorrelation, then summed), or `floor` (the window's g, but at least `--floor` x 2T /
    dt rows: the relaxation time known from physics, off by that factor).
    The chute's T is its mean speed's linear relaxation (granflow.rheology.chute_relaxation_time);
    `--theta` prints it on CHUTE_START for the schema's grains.
  * `--thermo FILE...`: the sampling windows of real runs (thermo.parquet beside its case.yaml,
    which gives the flow), each cut into
    consecutive pieces of `--piece` seconds; `assess_phase` gives each piece and the whole
    window a verdict, as the workflow would (no arrest scale). A run that is steady over its
    whole window and whose pieces fail far above ALPHA shows that the short window, not the
    flow, fails the test.

Prints figures, no pass/fail. Run:
  .venv/bin/python -m studies.steady_false_alarms [--T 0.75] [--windows 2,4,10]
  .venv/bin/python -m studies.steady_false_alarms --thermo results/.../thermo.parquet --piece 2
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from granflow import rheology
from granflow.analysis import stationarity as st
from granflow.config import schema as settings
from granflow.config import sweep
from granflow.config.case import Case


def ou_series(rng: np.random.Generator, n: int, dt: float, T: float, white: float) -> np.ndarray:
    phi = math.exp(-dt / T)
    e = rng.normal(size=n) * math.sqrt(1 - phi**2)
    x = np.empty(n)
    x[0] = rng.normal()
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x + white * rng.normal(size=n)


def true_inefficiency(dt: float, T: float, white: float) -> float:
    """g of OU + white noise: (var_ou g_ou + var_w) / (var_ou + var_w), g_ou = (1+phi)/(1-phi)."""
    phi = math.exp(-dt / T)
    return ((1 + phi) / (1 - phi) + white**2) / (1 + white**2)


def parametric_inefficiency(resid: np.ndarray, iterations: int = 3) -> float:
    """g from rho(t) = A q^t fitted (log-linear least squares) to the residuals'
    autocorrelation over lags 1..L, L its first e-fold (2 <= L <= N/4), after the trend
    correction of stationarity.statistical_inefficiency (rho_c = (rho + a)/(1 + a), a = 2g/N,
    iterated); g = 1 + 2 A q / (1 - q). Near-white residuals (rho_c(1) <= 0.05) keep Geyer's."""
    n = len(resid)
    rho = st.autocorrelation(resid)
    g = st.initial_sequence_time(rho, n)
    for _ in range(iterations):
        a = 2.0 * g / n
        rc = (rho + a) / (1 + a)
        if rc[1] <= 0.05:
            g = st.initial_sequence_time(rc, n)
            continue
        below = np.nonzero(rc[1:] < rc[1] / math.e)[0]
        lag_max = min(max(int(below[0]) + 1 if below.size else n // 4, 2), max(n // 4, 2))
        lags = np.arange(1, lag_max + 1)
        slope, icpt = np.polyfit(lags, np.log(np.clip(rc[1:lag_max + 1], 1e-6, None)), 1)
        if slope >= 0:
            g = float(n)
            continue
        amp, q = min(math.exp(icpt), 1.0), math.exp(slope)
        g = float(min(max(1 + 2 * amp * q / (1 - q), 1.0), n))
    return g


def window_g(args, t: np.ndarray, x: np.ndarray) -> float | None:
    """The g the drift test gets under `--estimator` (None: the test's own estimate)."""
    if args.estimator == "window":
        return None
    tc = t - t.mean()
    resid = x - x.mean() - tc * float(np.sum(tc * (x - x.mean())) / np.sum(tc**2))
    if args.estimator == "parametric":
        return parametric_inefficiency(resid)
    return max(st.statistical_inefficiency(resid, trend=True), args.floor * 2 * args.T / args.dt)


def relaxation_time(theta_deg: float, h_d: float) -> tuple[float, float]:
    """(U, T) of a chute bed of the schema's default grains: U its start's mean speed (the
    steady one within 1-4 %: granflow.rheology), T = rheology.chute_relaxation_time on
    CHUTE_START."""
    p = dict(settings.defaults("parameters"), theta=theta_deg, h_d=h_d)
    u = rheology.CHUTE_MEAN_OVER_SURFACE * sweep.bagnold_guess(p)["v_surface"]
    return u, rheology.chute_relaxation_time(theta_deg, u, **rheology.CHUTE_START, g=p["g"])


def synthetic(args) -> None:
    rng = np.random.default_rng(args.seed)
    g_true = true_inefficiency(args.dt, args.T, args.white)
    print(f"OU relaxation T {args.T:g} s + white noise {args.white:g} sd, dt {args.dt:g} s: true g "
          f"{g_true:.1f} rows (tau_int {g_true * args.dt:.2f} s); {args.replicas} replicas per "
          f"window; nominal false alarms per series {st.ALPHA / 2:.1%}; g: {args.estimator}"
          + (f" (floor {args.floor:g} x 2T)" if args.estimator == "floor" else "")
          + (f"; a drift of {args.drift:g} sd added (flagged = power)" if args.drift else ""))
    print("| window s | rows | n_eff true | g median estimate | false alarms | too short to tell |")
    print("|---|---|---|---|---|---|")
    for w in args.windows:
        n = int(round(w / args.dt)) + 1
        t = np.arange(n) * args.dt
        fails = short = 0
        gs = []
        for _ in range(args.replicas):
            x = ou_series(rng, n, args.dt, args.T, args.white) + 10.0 + args.drift * t / t[-1]
            r = st.drift_test(t, x, g=window_g(args, t, x), n_tests=2)
            gs.append(r["statistical_inefficiency"])
            if not r["passed"]:  # in assess_phase's order: a drift, else too short to tell
                fails += 1
            elif r["n_eff"] < st.MIN_N_EFF:
                short += 1
        print(f"| {w:g} | {n} | {n / g_true:.1f} | {np.median(gs):.1f} | "
              f"{fails / args.replicas:.1%} | {short / args.replicas:.1%} |")


def pieces(args) -> None:
    print(f"Sampling windows cut into {args.piece:g} s pieces (verdicts of assess_phase)")
    print("| run | window s | whole window | pieces | steady | drifting | too short |")
    print("|---|---|---|---|---|---|---|")
    tot = {"n": 0, "steady": 0, "drift": 0, "short": 0}
    for path in args.thermo:
        th = pd.read_parquet(path)
        rec = Case.from_yaml(Path(path).parent / "case.yaml")
        case = {"case": rec.name, "flow": rec.flow, "parameters": rec.parameters}
        th = th.sort_values("step", kind="stable").drop_duplicates("step", keep="last")
        s = th[th["phase"] == "sample"]
        whole = st.assess_case(s, case)
        t = s["time"].to_numpy(dtype=float)
        k = int(math.floor((t[-1] - t[0]) / args.piece + 0.01))  # thermo rows miss the nominal end by a step
        counts = {"steady": 0, "drift": 0, "short": 0}
        for i in range(k):
            lo = t[0] + i * args.piece
            part = s[(s["time"] >= lo) & (s["time"] <= lo + args.piece + 1e-9)]
            v = st.assess_case(part, case)
            drifts = any(r["tested"] and not r["passed"] for r in v["series"].values())
            key = "steady" if v["verdict"] == "steady" else "drift" if drifts else "short"
            counts[key] += 1
        tot["n"] += k
        for key in counts:
            tot[key] += counts[key]
        name = "/".join(str(path).split("/")[-3:-1])
        print(f"| {name} | {t[-1] - t[0]:.2f} | {whole['verdict']} | {k} | {counts['steady']} | "
              f"{counts['drift']} | {counts['short']} |")
    if tot["n"]:
        print(f"| all | | | {tot['n']} | {tot['steady'] / tot['n']:.0%} | "
              f"{tot['drift'] / tot['n']:.0%} | {tot['short'] / tot['n']:.0%} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=0.75, help="OU relaxation time, s")
    ap.add_argument("--dt", type=float, default=0.018, help="sample spacing, s")
    ap.add_argument("--white", type=float, default=0.5, help="white noise, in OU sd")
    ap.add_argument("--windows", type=lambda s: [float(v) for v in s.split(",")],
                    default=[1, 2, 4, 8, 10, 15])
    ap.add_argument("--replicas", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--drift", type=float, default=0.0,
                    help="add a linear drift of this many OU sd over each window: the "
                         "flagged column is then the test's power, not false alarms")
    ap.add_argument("--estimator", choices=["window", "parametric", "floor"], default="window",
                    help="where the drift test's g comes from (synthetic series)")
    ap.add_argument("--floor", type=float, default=1.0,
                    help="--estimator floor: g >= FLOOR x 2T / dt")
    ap.add_argument("--theta", type=float, nargs="*", default=[],
                    help="print the chute relaxation time T at these angles (deg)")
    ap.add_argument("--h_d", type=float, default=20.0, help="chute bed depth in d (--theta)")
    ap.add_argument("--thermo", nargs="*", default=[], help="thermo.parquet files to cut")
    ap.add_argument("--piece", type=float, default=2.0, help="piece length, s (--thermo)")
    args = ap.parse_args(argv)
    for th in args.theta:
        u, tr = relaxation_time(th, args.h_d)
        print(f"chute h_d {args.h_d:g}, theta {th:g} deg: U {u:.3f} m/s, T {tr:.2f} s, "
              f"tau_int = 2T {2 * tr:.2f} s")
    if args.thermo:
        pieces(args)
    else:
        synthetic(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
