"""Is a run steady? Integrated autocorrelation time, statistical inefficiency, drift test.

Autocorrelation (one scalar series x_0 .. x_{N-1}, equally spaced samples)
--------------------------------------------------------------------------
rho(t) is the normalised autocorrelation of x - mean(x) (FFT, biased estimator, rho(0) = 1).
The integrated autocorrelation time, in samples, is

    tau_int = 1 + 2 sum_{t=1}^{M} rho(t)

with Sokal's automatic window: M is the smallest lag with M >= c tau_int(M) (c = 5).
With this convention tau_int *is* the statistical inefficiency g: the variance of the mean
of N correlated samples is g var(x) / N, so the series holds n_eff = N / g independent
samples (for AR(1), x_t = phi x_{t-1} + e_t: rho(t) = phi^t, tau_int = (1 + phi)/(1 - phi)).
g is never below 1 (an anticorrelated or white series counts as white) and never above N.
On short series (tens of samples) the windowed sum falls short of the true tau_int, so
`statistical_inefficiency` (what the drift test and n_eff use) is Geyer's initial
monotone sequence on a bias-corrected autocorrelation (see there); both agree on long
series.

Drift test (one window)
-----------------------
A least-squares line a + b (t - t_mean) through the window; drift = b (t_last - t_first),
the change of the series over the window. Its standard error comes from the residuals:
SEM(drift) = (t_last - t_first) sqrt(g_r s_r^2 / sum (t - t_mean)^2), with s_r^2 the
residual variance and g_r the statistical inefficiency of the residuals (detrended, so that
a trend does not masquerade as a long correlation and widen its own error bar). The
series passes when |drift| <= c SEM(drift). The critical value c holds the false-alarm
rate of the whole verdict at ALPHA = 5 %: a Student t quantile for the n_eff - 2 degrees
of freedom the error bar is estimated from, Bonferroni over the m tested series,

    c = t_{1 - ALPHA / (2 m)}(max(n_eff - 2, 1))     (m = 2, n_eff = 10: 2.75; n_eff -> inf: 2.24)

A fixed 2 SEM fails a stationary AR(1) window of 65 rows 7 % of the time per
series, 13 % per case with two series; measured on the study sweep, 1 in 5 plate-flow
seeds were flagged at 2.0-3.0 SEM while their replicas passed. `n_sigma` overrides c.
The mean's SEM is std(x) sqrt(g_r / N).

Verdict of a window (`assess_phase`)
------------------------------------
Series tested: ke_flow (flowing kinetic energy) and vx_flow (centre-of-mass velocity of the
flowing grains: the surface velocity's proxy on a chute, the shear profile's on a plate
flow), and vx_plate when it is not imposed (a constant series is skipped as imposed). On
plate flows z_plate (the bed height under the imposed pressure) is *monitored*: its drift
and SEM are reported under `series` with `tested: false` and do not enter the verdict (the
default runs compact slowly, 0.4-0.9 % of the height over the window, at 3-17 SEM, while
their ke and velocity are steady). Verdicts:

    arrested   the flow stopped: the mean ke_flow of the window's last tenth is below
               arrest_ratio (1e-3) of `ke_ref` (default: the largest ke_flow of the
               window's first tenth), or |mean vx_flow| there is below arrest_ratio_v
               (1e-2) of `v_ref` (when given: the plate speed V, or sqrt(g d) on a chute)
    unsteady   a tested series drifts by more than c SEM over the window, or the
               window has fewer than `min_samples` (20) rows or fewer than `min_n_eff`
               (4) effective samples (too short to tell)
    steady     otherwise

tau_int_s (seconds) = g times the mean sample spacing, the largest over the tested series;
`statistical_inefficiency` and `n_eff` are those of that series.

Physics' floor on g (chutes, `tau_floor`, applied by `assess_case`)
--------------------------------------------------------------------
A chute bed's mean speed relaxes on T = rheology.chute_relaxation_time, so its tau_int is
2T (0.6-2 s on the study's beds). A window of a few T underestimates its own g (1-2 s
windows: a median 0.1-0.2 of 2T), its error bar shrinks, and stationary beds fail the test
(19 % false alarms per series at 2 s; docs/results/steady_test.md). On a chute g is therefore
never below 2T / dt, T at the window's mean vx_flow: OU series then give 0-3 % false
alarms even with T off by 2x, and a window shorter than min_n_eff x 2T is "too short to
tell" (not "drifting"), which lengthening the steady phase does not mend. The price is
power, which is the truth about short windows: each verdict records `drift_resolution`,
the smallest relative drift it would have flagged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from granflow.config.sweep import PLATE_FLOWS, SERVO_FLOWS
from granflow.errors import InputError

SOKAL_C = 5.0
ALPHA = 0.05  # false-alarm rate of a case's verdict (all tested series together)
ARREST_RATIO = 1e-3
ARREST_RATIO_V = 1e-2
MIN_SAMPLES = 20
MIN_N_EFF = 4.0


def autocorrelation(x: np.ndarray) -> np.ndarray:
    """Normalised autocorrelation rho(0..N-1) of x - mean(x) (biased estimator, via FFT)."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    y = x - x.mean()
    nfft = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(y, nfft)
    acov = np.fft.irfft(f * np.conj(f), nfft)[:n]
    if acov[0] <= 0:
        return np.r_[1.0, np.zeros(n - 1)]
    return acov / acov[0]


def integrated_autocorr_time(x: np.ndarray, c: float = SOKAL_C) -> float:
    """tau_int = 1 + 2 sum_{t<=M} rho(t) in samples, Sokal's window M >= c tau_int(M).

    Equals the statistical inefficiency g; clipped to [1, N]. A constant series gives 1.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 2:
        return 1.0
    rho = autocorrelation(x)
    taus = 1.0 + 2.0 * np.cumsum(rho[1:])
    lags = np.arange(1, n)
    ok = lags >= c * taus
    tau = taus[np.argmax(ok)] if ok.any() else taus[-1]
    return float(min(max(tau, 1.0), n))


def initial_sequence_time(rho: np.ndarray, n: int) -> float:
    """Geyer's initial monotone sequence estimate 1 + 2 sum rho(t) = -1 + 2 sum Gamma_k,
    Gamma_k = rho(2k) + rho(2k+1), summed while positive and made non-increasing."""
    m = (len(rho) - 1) // 2
    pairs = rho[0:2 * m:2] + rho[1:2 * m:2]
    total, prev = 0.0, np.inf
    for gam in pairs:
        if gam <= 0:
            break
        prev = min(gam, prev)
        total += prev
    return float(min(max(2.0 * total - 1.0, 1.0), n))


def statistical_inefficiency(x: np.ndarray, trend: bool = False, iterations: int = 2) -> float:
    """g, var(mean) = g var(x) / N, for short series: Geyer's initial monotone sequence on
    an autocorrelation corrected for the mean (and, with `trend`, the fitted line) removed
    from x, which biases every rho(t) down by about k g / N (k = 1, or 2 with a trend):
    rho_c = (rho + a)/(1 + a), a = k g / N, iterated twice from g of the raw rho (more
    iterations feed a high g back into itself: a heavy upper tail).

    On long series it equals tau_int; on the 30-150 rows of a thermo window Sokal's window
    falls short (AR(1), phi = 0.5, 65 rows: median 1.4 against 3; a 2-SEM drift test then
    fails 17 % of stationary series, with this estimator 7 %; 600 replicas).
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 4:
        return 1.0
    rho = autocorrelation(x)
    g = initial_sequence_time(rho, n)
    k = 2.0 if trend else 1.0
    for _ in range(iterations):
        a = k * g / n
        g = initial_sequence_time((rho + a) / (1 + a), n)
    return g


def effective_samples(x: np.ndarray) -> float:
    """n_eff = N / g: the number of independent samples the series is worth."""
    return len(np.asarray(x)) / statistical_inefficiency(x)


def critical_sigmas(n_eff: float, n_tests: int = 1, alpha: float = ALPHA) -> float:
    """c of the drift test: t_{1 - alpha/(2 n_tests)}(max(n_eff - 2, 1)) (module doc)."""
    from scipy.stats import t as student_t

    return float(student_t.ppf(1.0 - alpha / (2.0 * max(int(n_tests), 1)),
                               max(float(n_eff) - 2.0, 1.0)))


def drift_test(t: np.ndarray, x: np.ndarray, n_sigma: float | None = None,
               g: float | None = None, n_tests: int = 1, alpha: float = ALPHA,
               g_min: float = 1.0) -> dict:
    """Linear drift of x(t) over the window and its SEM from the residuals' tau_int
    (`g`: a statistical inefficiency known from elsewhere, instead of the residuals'),
    never below `g_min` (a floor physics gives, e.g. 2T / dt on a chute). Passes when
    |drift| <= c SEM(drift): c = `n_sigma`, or critical_sigmas(n_eff, n_tests, alpha) when
    it is None. `detectable_drift`: c SEM(drift) over |mean|, the smallest relative drift
    over the window the test flags; `g_window`: g before the floor."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 3:
        raise InputError(f"drift test: need at least 3 samples, got {n}")
    tc = t - t.mean()
    sxx = float(np.sum(tc**2))
    if sxx <= 0:
        raise InputError("drift test: the sample times are all equal")
    b = float(np.sum(tc * (x - x.mean())) / sxx)
    resid = x - x.mean() - b * tc
    g_window = statistical_inefficiency(resid, trend=True) if g is None else max(float(g), 1.0)
    g = max(g_window, float(g_min))
    s2 = float(np.sum(resid**2) / (n - 2))
    span = float(t[-1] - t[0])
    drift = b * span
    sem_drift = span * math.sqrt(g * s2 / sxx)
    mean = float(x.mean())
    sem_mean = float(np.std(x, ddof=1) * math.sqrt(g / n))
    c = critical_sigmas(n / g, n_tests, alpha) if n_sigma is None else float(n_sigma)
    passed = bool(abs(drift) <= c * sem_drift) if sem_drift > 0 else bool(drift == 0)
    return {"mean": mean, "sem": sem_mean, "drift": float(drift), "drift_sem": float(sem_drift),
            "drift_sigmas": float(abs(drift) / sem_drift) if sem_drift > 0 else
            (0.0 if drift == 0 else float("inf")),
            "relative_drift": float(drift / mean) if mean else float("nan"),
            "statistical_inefficiency": float(g), "g_window": float(g_window),
            "n_eff": float(n / g), "n": int(n), "critical_sigmas": c, "passed": passed,
            "detectable_drift": detectable_drift(c, sem_drift, mean)}


MONITORED = ("z_plate",)


def detectable_drift(c: float, drift_sem: float, mean: float) -> float:
    """The smallest drift over the window, relative to the series' mean, that the test
    flags: c SEM(drift) / |mean| (NaN for a zero mean)."""
    return float(c) * float(drift_sem) / abs(float(mean)) if mean else float("nan")


def drift_resolution(series: dict) -> float:
    """What a steady verdict rules out: `detectable_drift`, the largest over the tested
    series (NaN if none). series: assess_phase's or run.yaml's `series` block (older
    records lack detectable_drift: it is computed from their fields)."""
    vals = [detectable_drift(r["critical_sigmas"], r["drift_sem"], r["mean"])
            for r in series.values()
            if r.get("tested", True) and all(
                k in r for k in ("critical_sigmas", "drift_sem", "mean"))]
    vals = [v for v in vals if np.isfinite(v)]
    return max(vals) if vals else float("nan")


def tested_series(thermo: pd.DataFrame, flow: str) -> list[str]:
    """The thermo columns the steady test reports for this flow (constant ones skipped).

    Those in MONITORED are reported but do not enter the verdict.
    """
    names = ["ke_flow", "vx_flow"]
    if flow in SERVO_FLOWS:
        names += ["vx_plate", "z_plate"]
    out = []
    for name in names:
        if name in thermo.columns:
            v = thermo[name].to_numpy(dtype=float)
            if np.all(np.isfinite(v)) and np.ptp(v) > 1e-12 * max(np.abs(v).max(), 1e-300):
                out.append(name)
    return out


def assess_phase(thermo: pd.DataFrame, flow: str, *, v_ref: float | None = None,
                 ke_ref: float | None = None, n_sigma: float | None = None,
                 arrest_ratio: float = ARREST_RATIO, arrest_ratio_v: float = ARREST_RATIO_V,
                 min_samples: int = MIN_SAMPLES, min_n_eff: float = MIN_N_EFF,
                 g: dict[str, float] | None = None, tau_floor_s: float | None = None) -> dict:
    """Verdict steady / unsteady / arrested of the thermo rows of one window (module doc).

    g: {series: statistical inefficiency} to use instead of each window's own estimate
    (steady_record: the sampling window's, for longer windows that may hold a transient).
    tau_floor_s: a lower bound (s) on every tested series' integrated autocorrelation time
    (`tau_floor`); g is never below tau_floor_s / dt. A window that passes the drift test
    but holds fewer than min_n_eff samples by that floor is too short to tell however long
    the run goes on: `short_by_floor` is True and `window_needed_s` the window that would do.
    """
    for col in ("step", "time", "ke_flow", "vx_flow"):
        if col not in thermo.columns:
            raise InputError(f"steady test: thermo has no column {col!r}")
    th = thermo.sort_values("step", kind="stable").drop_duplicates("step", keep="last")
    n = len(th)
    out: dict = {"verdict": "unsteady", "reason": "", "n_samples": int(n), "series": {},
                 "tau_int_s": float("nan"), "statistical_inefficiency": float("nan"),
                 "n_eff": float("nan"), "window_s": float("nan"),
                 "tau_floor_s": float("nan") if tau_floor_s is None else float(tau_floor_s),
                 "short_by_floor": False, "window_needed_s": float("nan"),
                 "drift_resolution": float("nan")}
    if n < min_samples:
        out["reason"] = f"only {n} thermo rows in the window (need {min_samples})"
        return out
    t = th["time"].to_numpy(dtype=float)
    out["window_s"] = float(t[-1] - t[0])
    dt = out["window_s"] / (n - 1)
    _levels(out, th, n, ke_ref)
    g_min = 1.0 if tau_floor_s is None or not tau_floor_s > 0 else float(tau_floor_s) / dt
    tested = _test_series(out, th, flow, t, dt, n_sigma=n_sigma, g=g, g_min=g_min)
    return _verdict(out, tested, n, g_min, v_ref=v_ref, arrest_ratio=arrest_ratio,
                    arrest_ratio_v=arrest_ratio_v, min_n_eff=min_n_eff, tau_floor_s=tau_floor_s)


def _levels(out: dict, th: pd.DataFrame, n: int, ke_ref: float | None) -> None:
    """ke_start (ke_ref, else the largest ke_flow of the first tenth of the window), ke_end
    and vx_end (means over the last tenth) into `out`."""
    ke = th["ke_flow"].to_numpy(dtype=float)
    vx = th["vx_flow"].to_numpy(dtype=float)
    tenth = max(n // 10, 1)
    ke_start = float(ke_ref) if ke_ref is not None else float(np.max(ke[:tenth]))
    ke_end = float(np.mean(ke[-tenth:]))
    vx_end = float(np.mean(vx[-tenth:]))
    out.update(ke_start=ke_start, ke_end=ke_end, vx_end=vx_end)


def _test_series(out: dict, th: pd.DataFrame, flow: str, t: np.ndarray, dt: float, *,
                 n_sigma: float | None, g: dict[str, float] | None, g_min: float) -> list[str]:
    """The drift test of each reported series into ``out["series"]``, and the window's
    autocorrelation time (from the series of the largest statistical inefficiency) into
    `out`; return the series that enter the verdict."""
    n = len(th)
    names = tested_series(th, flow)
    n_tests = sum(name not in MONITORED for name in names)
    for name in names:
        tested_here = name not in MONITORED
        out["series"][name] = drift_test(t, th[name].to_numpy(dtype=float), n_sigma,
                                         None if g is None else g.get(name), n_tests=n_tests,
                                         g_min=g_min if tested_here else 1.0)
        out["series"][name]["tested"] = tested_here
    tested = [k for k, s in out["series"].items() if s["tested"]]
    if tested:
        worst = max(tested, key=lambda k: out["series"][k]["statistical_inefficiency"])
        g = out["series"][worst]["statistical_inefficiency"]
        out.update(statistical_inefficiency=g, n_eff=n / g, tau_int_s=g * dt, tau_series=worst,
                   tau_int_window_s=max(out["series"][k]["g_window"] for k in tested) * dt,
                   drift_resolution=drift_resolution(out["series"]))
    return tested


def _verdict(out: dict, tested: list[str], n: int, g_min: float, *, v_ref: float | None,
             arrest_ratio: float, arrest_ratio_v: float, min_n_eff: float,
             tau_floor_s: float | None) -> dict:
    """`out` with its verdict and reason: arrested (ke_flow fell, or vx_flow below the
    velocity scale), unsteady (a series drifts, or too few effective samples), or steady."""
    ke_start, ke_end, vx_end = out["ke_start"], out["ke_end"], out["vx_end"]
    if ke_start > 0 and ke_end < arrest_ratio * ke_start:
        out.update(verdict="arrested", reason=f"ke_flow fell to {ke_end / ke_start:.2g} of its "
                   f"start ({ke_end:.3g} J against {ke_start:.3g} J)")
        return out
    if v_ref is not None and v_ref > 0 and abs(vx_end) < arrest_ratio_v * v_ref:
        out.update(verdict="arrested", reason=f"vx_flow {vx_end:.3g} m/s is below "
                   f"{arrest_ratio_v:g} of the velocity scale {v_ref:.3g} m/s")
        return out
    failed = [k for k in tested if not out["series"][k]["passed"]]
    if failed:
        out["reason"] = "; ".join(
            f"{k} drifts {s['drift']:+.3g} ({s['relative_drift']:+.2g} of its mean, "
            f"{s['drift_sigmas']:.1f} SEM > {s['critical_sigmas']:.2g}) over "
            f"{out['window_s']:.3g} s" for k, s in
            ((k, out["series"][k]) for k in failed))
        return out
    if out["series"] and out["n_eff"] < min_n_eff:
        floored = g_min > 1.0 and out["series"][out["tau_series"]]["g_window"] < g_min
        out["reason"] = (f"only {out['n_eff']:.2g} effective samples in the window "
                         f"({out['tau_series']}: g = {out['statistical_inefficiency']:.3g} of "
                         f"{n} rows; need {min_n_eff:g}): too short to tell")
        if floored:
            need = min_n_eff * float(tau_floor_s)
            out.update(short_by_floor=True, window_needed_s=need)
            out["reason"] += (f": physics puts tau_int at >= {float(tau_floor_s):.3g} s "
                              f"(tau_floor), so a window of {need:.3g} s is "
                              f"needed (t_sample)")
        return out
    crit = ", ".join(f"{k} {out['series'][k]['critical_sigmas']:.2g}" for k in tested)
    out.update(verdict="steady", reason=f"no drift beyond its critical SEM multiple ({crit})"
               if tested else "no drift in any series")
    return out


# ----------------------------------------------------------------------------- per case
def velocity_scale(case: dict) -> float | None:
    """The speed below which a case's flow counts as stopped: the plate speed V on plate
    flows, sqrt(g d) on a chute and a vertical chute (None when the case lacks the
    parameters)."""
    p = case.get("parameters") or {}
    flow = case.get("flow")
    try:
        if flow in PLATE_FLOWS and p.get("V") is not None:
            return abs(float(p["V"]))
        if flow in ("chute", "vertical_chute") and p.get("g") is not None \
                and p.get("d") is not None:
            return math.sqrt(abs(float(p["g"])) * float(p["d"]))
    except (TypeError, ValueError):
        raise InputError(f"case {case.get('case')}: parameters V, g or d are not numbers") from None
    return None


def tau_floor(case: dict, u: float) -> float | None:
    """Physics' lower bound (s) on the integrated autocorrelation time of a case's tested
    series, at the window's mean flow speed u (m/s); None where physics gives none.

    On a chute the bed's mean speed relaxes on T = rheology.chute_relaxation_time at u on
    CHUTE_START (the law the chute starts from), an Ornstein-Uhlenbeck series whose tau_int
    is 2T; ke_flow follows it (linearised, d ke ~ 2 U dU). Measured on 10 s windows of real
    chutes the estimated tau_int is 0.75 of it (median; the estimator's own bias on OU
    series: 0.67), while 1-2 s windows estimate 0.1-0.2 of it: their own g hides the
    correlation and the test raises false alarms (docs/results/steady_test.md). None on plate
    flows, on an angle outside the law's range, or at rest."""
    if case.get("flow") != "chute":
        return None
    from granflow import rheology

    p = case.get("parameters") or {}
    try:
        theta, grav = float(p["theta"]), abs(float(p.get("g", 9.81)))
        t_relax = rheology.chute_relaxation_time(theta, abs(float(u)), **rheology.CHUTE_START,
                                                 g=grav)
    except (KeyError, TypeError, ValueError):
        return None
    return 2.0 * t_relax if np.isfinite(t_relax) and t_relax > 0 else None


def assess_case(window: pd.DataFrame, case: dict, *, ke_ref: float | None = None,
                g: dict[str, float] | None = None) -> dict:
    """`assess_phase` of a case's window with the case's velocity scale and, on a chute,
    the floor of `tau_floor` at the window's mean vx_flow: the verdict the workflow gives
    (simulate's steady control, run.yaml). case: {"case", "flow", "parameters"}."""
    u = float(window["vx_flow"].mean()) if "vx_flow" in window.columns and len(window) else 0.0
    return assess_phase(window, case.get("flow"), v_ref=velocity_scale(case), ke_ref=ke_ref,
                        g=g, tau_floor_s=tau_floor(case, u))


def _plain(v):
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def steady_record(thermo: pd.DataFrame, case: dict, *, sample_phase: str = "sample",
                  steady_phase: str = "steady") -> dict:
    """run.yaml's `steady:` block for one case, from its thermo table and case.yaml dict.

    verdict, reason: `assess_phase` of the sampling window (the rows of phase `sample`),
    with ke_ref the largest ke_flow after preparation (phases steady and sample) and the
    velocity scale of `velocity_scale`.
    statistical_inefficiency, n_eff, tau_int_s: of the sampling window (its most
    correlated tested series), as the test used them: on a chute never below physics'
    floor tau_floor_s (`tau_floor`); tau_int_window_s: the window's own estimate.
    drift_resolution: the smallest drift over the window, relative to the mean, that the
    test would have flagged (c SEM(drift) / |mean|, the worst tested series; per series
    `detectable_drift`): what a steady verdict rules out. window_needed_s: on a chute too
    short to tell by the floor, the sampling window the test needs.
    time_to_steady_s: on a steady case, the earliest start t0, on a grid of half the
    sampling window from the start of the steady phase, from which the whole rest of the
    run passes the same test, measured from the start of the steady phase (t_steady_s
    is t0 itself); NaN on a case that is not steady. These longer windows use the sampling
    window's g per series (a transient's curvature left in the residuals of a line would
    otherwise inflate g and hide itself).
    """
    name = case.get("case", "?")
    if "phase" not in thermo.columns:
        raise InputError(f"case {name}: thermo has no 'phase' column")
    th = thermo.sort_values("step", kind="stable").drop_duplicates("step", keep="last")
    sample = th[th["phase"] == sample_phase]
    after = th[th["phase"].isin([steady_phase, sample_phase])]
    if sample.empty:
        raise InputError(f"case {name}: thermo has no rows of phase {sample_phase!r}")
    ke_ref = float(after["ke_flow"].max())
    v_ref = velocity_scale(case)
    res = assess_case(sample, case, ke_ref=ke_ref)
    rec = {"verdict": res["verdict"], "reason": res["reason"],
           "test": "drift of ke_flow and vx_flow over the sampling window within c SEM (from "
                   f"tau_int, on a chute at least physics' 2T; c: Student t, {ALPHA:g} false "
                   "alarms per case, Bonferroni over the series); arrested below "
                   f"{ARREST_RATIO:g} ke_ref or {ARREST_RATIO_V:g} v_ref",
           "statistical_inefficiency": res["statistical_inefficiency"], "n_eff": res["n_eff"],
           "tau_int_s": res["tau_int_s"],
           "tau_int_window_s": res.get("tau_int_window_s", float("nan")),
           "tau_floor_s": res["tau_floor_s"], "drift_resolution": res["drift_resolution"],
           "window_needed_s": res["window_needed_s"], "n_samples": res["n_samples"],
           "window_s": res["window_s"], "ke_ref": ke_ref,
           "v_ref": float("nan") if v_ref is None else v_ref,
           "time_to_steady_s": float("nan"), "t_steady_s": float("nan"),
           "series": {k: {f: _plain(s[f]) for f in (
               "mean", "sem", "drift", "drift_sem", "relative_drift", "statistical_inefficiency",
               "g_window", "detectable_drift", "critical_sigmas", "tested", "passed")}
                      for k, s in res["series"].items()}}
    if res["verdict"] == "steady" and not after.empty:
        t = after["time"].to_numpy(dtype=float)
        t_first = float(t[0])
        step = max(res["window_s"] / 2, 1e-300)
        t0 = t_first
        g_sample = {k: v["statistical_inefficiency"] for k, v in res["series"].items()}
        while t0 <= float(sample["time"].iloc[0]) + 1e-12 * max(abs(t0), 1.0):
            win = after[after["time"] >= t0 - 1e-12 * max(abs(t0), 1.0)]
            if assess_case(win, case, ke_ref=ke_ref, g=g_sample)["verdict"] == "steady":
                rec.update(t_steady_s=t0, time_to_steady_s=t0 - t_first)
                break
            t0 += step
        else:  # only the sampling window itself passes
            t0 = float(sample["time"].iloc[0])
            rec.update(t_steady_s=t0, time_to_steady_s=t0 - t_first)
    return {k: _plain(v) for k, v in rec.items()}


def case_steady(case_dir: str | Path, case=None) -> dict | None:
    """The `steady:` record of a case folder: run.yaml's block when the run wrote one,
    else computed from its thermo.parquet (runs made before the block existed), else the
    `steady` block of case.yaml (an ensemble, granflow.dataset.ensemble); None when there is none.
    case: the folder's record (granflow.config.case.Case), read from its case.yaml if None."""
    import yaml

    from granflow.config.case import Case

    folder = Path(case_dir)
    if case is None:
        case = Case.from_yaml(folder / "case.yaml")
    run_yaml = folder / "run.yaml"
    if run_yaml.exists():
        doc = yaml.safe_load(run_yaml.read_text()) or {}
        if isinstance(doc.get("steady"), dict) and "verdict" in doc["steady"]:
            return doc["steady"]
    thermo = folder / "thermo.parquet"
    if not thermo.exists():  # an ensemble's case.yaml carries its own block
        block = case.extra.get("steady")
        return block if isinstance(block, dict) and "verdict" in block else None
    try:
        table = pd.read_parquet(thermo, page_checksum_verification=True)
    except Exception as exc:  # pyarrow raises its own types for a damaged file
        raise InputError(f"{thermo}: cannot read thermo table: {exc}") from None
    return steady_record(table, {"case": case.name, "flow": case.flow,
                                 "parameters": case.parameters})


# ----------------------------------------------------------------------------- SEM blocks
MIN_BLOCK_TAU = 2.0


def block_correlation(series: dict[str, np.ndarray], times: np.ndarray, n_blocks: int) -> dict:
    """Autocorrelation of the snapshot series behind profiles' SEM blocks.

    series: one scalar per snapshot each (e.g. depth-integrated momentum and shear stress);
    the most correlated sets g. Returns profiles.nc attributes: tau_int_s (g times the mean
    snapshot spacing), statistical_inefficiency (g, in snapshots), n_eff (snapshots / g),
    block_tau (block length in units of tau_int: the SEM of `n_blocks` blocks is honest
    when it is >= MIN_BLOCK_TAU = 2) and tau_series (the series that set g).
    """
    times = np.asarray(times, dtype=float)
    n = len(times)
    g, name = 1.0, ""
    for key, x in series.items():
        x = np.asarray(x, dtype=float)
        if len(x) != n:
            raise InputError(f"block correlation: series {key!r} has {len(x)} values for {n} snapshots")
        gk = statistical_inefficiency(x) if np.all(np.isfinite(x)) else float("nan")
        if not name or gk > g:
            g, name = gk, key
    spacing = float((times[-1] - times[0]) / (n - 1)) if n > 1 else float("nan")
    nb = max(int(n_blocks), 1)
    return {"tau_int_s": float(g * spacing), "statistical_inefficiency": float(g),
            "n_eff": float(n / g), "block_tau": float(n / nb / g), "tau_series": name}
