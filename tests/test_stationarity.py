"""granflow.analysis.stationarity against series whose autocorrelation time and drift are known."""

import math

import numpy as np
import pandas as pd
import pytest

from granflow.analysis import stationarity as st
from granflow.errors import InputError


def ar1(phi, n, rng, sigma=1.0):
    """x_t = phi x_{t-1} + e_t, started in its stationary distribution."""
    e = rng.normal(0.0, sigma, n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - phi**2)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.8, 0.9])
def test_tau_int_of_ar1(phi):
    rng = np.random.default_rng(12)
    x = ar1(phi, 200_000, rng)
    tau = (1 + phi) / (1 - phi)  # 1, 3, 9, 19 samples
    est = st.integrated_autocorr_time(x)
    # estimator's relative error ~ sqrt(2 (2M+1)/N) with M ~ 5 tau: < 5 % here
    assert est == pytest.approx(tau, rel=0.10)
    assert st.statistical_inefficiency(x) == pytest.approx(tau, rel=0.10)
    assert st.effective_samples(x) == pytest.approx(len(x) / tau, rel=0.10)


def test_autocorrelation_of_ar1_is_geometric():
    rng = np.random.default_rng(3)
    rho = st.autocorrelation(ar1(0.7, 100_000, rng))
    assert rho[0] == 1.0
    np.testing.assert_allclose(rho[1:5], 0.7 ** np.arange(1, 5), atol=0.02)


def test_constant_series_counts_as_white():
    assert st.integrated_autocorr_time(np.full(50, 3.0)) == 1.0


def test_error_bars_match_the_spread_of_replicas():
    """SEM of the mean and of the drift, from tau_int, against 300 replicas (no drift)."""
    rng = np.random.default_rng(7)
    n, phi = 2000, 0.9
    t = np.arange(n) * 0.01
    res = [st.drift_test(t, ar1(phi, n, rng)) for _ in range(300)]
    means = np.array([r["mean"] for r in res])
    drifts = np.array([r["drift"] for r in res])
    sem = np.median([r["sem"] for r in res])
    sem_drift = np.median([r["drift_sem"] for r in res])
    # exact SEM of the mean of AR(1) for large n: sqrt(tau var(x)/n), var(x) = 1/(1-phi^2)
    exact = math.sqrt(19 / (1 - phi**2) / n)
    assert sem == pytest.approx(exact, rel=0.15)
    # replica spread (300 replicas: ~4 % sampling error of a std) against the estimate
    assert np.std(means) == pytest.approx(sem, rel=0.2)
    assert np.std(drifts) == pytest.approx(sem_drift, rel=0.2)
    passed = np.mean([r["passed"] for r in res])
    assert 0.88 <= passed <= 0.995  # a 2-sigma test passes ~95 % of stationary series


def test_short_windows_keep_their_false_alarm_rate():
    """65 rows, tau 3 (a thermo window): the AR(1) floor keeps the 2-SEM test near 95 %."""
    rng = np.random.default_rng(9)
    t = np.arange(65.0)
    res = [st.drift_test(t, ar1(0.5, 65, rng)) for _ in range(400)]
    passed = np.mean([r["passed"] for r in res])
    assert passed >= 0.91  # Sokal's window alone: ~0.83; a fixed 2 SEM: ~0.92
    assert np.median([r["statistical_inefficiency"] for r in res]) == pytest.approx(3, rel=0.35)


def test_critical_value_is_a_bonferroni_student_t():
    from scipy.stats import t as student_t
    assert st.critical_sigmas(10.0, 2) == pytest.approx(student_t.ppf(1 - 0.0125, 8))
    assert st.critical_sigmas(1e6, 2) == pytest.approx(2.2414, abs=1e-3)  # normal limit
    assert st.critical_sigmas(1e6, 1) == pytest.approx(1.9600, abs=1e-3)


def test_a_case_verdict_keeps_five_percent_false_alarms():
    """Two stationary series tested together (ke_flow, vx_flow: 65 rows, tau 3): the verdict
    says steady in ~95 % of replicas; a fixed 2 SEM per series said so in ~85 %."""
    rng = np.random.default_rng(21)
    verdicts, fixed = [], []
    for _ in range(400):
        ke, vx = 1.0 + 0.05 * ar1(0.5, 65, rng), 0.1 + 0.005 * ar1(0.5, 65, rng)
        verdicts.append(st.assess_phase(thermo(ke, vx), "chute")["verdict"] == "steady")
        fixed.append(st.assess_phase(thermo(ke, vx), "chute", n_sigma=2.0)["verdict"] == "steady")
    assert np.mean(verdicts) >= 0.90  # nominal 0.95; sampling sd 0.011
    assert np.mean(fixed) < np.mean(verdicts) - 0.03


def test_known_linear_drift_is_found():
    rng = np.random.default_rng(5)
    n, phi = 2000, 0.9
    t = np.linspace(0.0, 2.0, n)
    noise = ar1(phi, n, rng)
    std = 1 / math.sqrt(1 - phi**2)
    r = st.drift_test(t, 10.0 + noise + 1.5 * std * t / 2.0)  # +1.5 std over the window
    assert not r["passed"]
    assert r["drift"] == pytest.approx(1.5 * std, abs=3 * r["drift_sem"])
    # detrended: tau of the residuals is the noise's, not inflated by the trend
    assert r["statistical_inefficiency"] == pytest.approx(19, rel=0.35)
    assert st.drift_test(t, 10.0 + noise)["drift_sigmas"] < r["drift_sigmas"] / 3


def test_drift_test_needs_samples():
    with pytest.raises(InputError, match="at least 3 samples"):
        st.drift_test(np.arange(2.0), np.arange(2.0))


def thermo(ke, vx, dt=1e-3, plate=None):
    n = len(ke)
    df = pd.DataFrame({"step": np.arange(n) * 100, "time": np.arange(n) * dt,
                       "ke_flow": ke, "vx_flow": vx, "phase": "sample"})
    if plate is not None:
        df["vx_plate"] = plate
        df["z_plate"] = 0.02 + 1e-5 * np.random.default_rng(0).normal(size=n)
    return df


def test_assess_phase_verdicts():
    rng = np.random.default_rng(11)
    n = 400
    ke = 1e-3 * (1 + 0.1 * ar1(0.8, n, rng))
    vx = 0.1 * (1 + 0.05 * ar1(0.8, n, rng))
    s = st.assess_phase(thermo(ke, vx, plate=np.full(n, 0.2)), "couette", v_ref=0.2)
    assert s["verdict"] == "steady", s["reason"]
    assert set(s["series"]) == {"ke_flow", "vx_flow", "z_plate"}  # vx_plate imposed: skipped
    assert not s["series"]["z_plate"]["tested"] and s["series"]["ke_flow"]["tested"]
    assert 3 < s["statistical_inefficiency"] < 20  # tau 9 samples for ke and vx
    assert s["n_eff"] == pytest.approx(n / s["statistical_inefficiency"])
    assert s["tau_int_s"] == pytest.approx(s["statistical_inefficiency"] * 1e-3)

    ramp = ke * (1 + np.linspace(0, 1, n))  # accelerating chute: ke doubles
    u = st.assess_phase(thermo(ramp, vx), "chute")
    assert u["verdict"] == "unsteady"
    assert "ke_flow drifts +" in u["reason"]

    decay = 1e-3 * np.exp(-np.arange(n) / 30.0)  # 13 e-foldings: stops
    a = st.assess_phase(thermo(decay, 0.1 * np.exp(-np.arange(n) / 30.0)), "chute")
    assert a["verdict"] == "arrested" and "ke_flow fell" in a["reason"]

    still = st.assess_phase(thermo(1e-12 * (1 + 0.1 * ar1(0.5, n, rng)), 1e-7 * ar1(0.5, n, rng)),
                            "chute", v_ref=0.1)  # at rest over the whole window
    assert still["verdict"] == "arrested" and "vx_flow" in still["reason"]

    short = st.assess_phase(thermo(ke[:10], vx[:10]), "chute")
    assert short["verdict"] == "unsteady" and "only 10 thermo rows" in short["reason"]


def test_assess_phase_names_a_missing_column():
    with pytest.raises(InputError, match="no column 'vx_flow'"):
        st.assess_phase(pd.DataFrame({"step": [0], "time": [0.0], "ke_flow": [1.0]}), "chute")


def test_block_correlation_of_snapshot_series():
    rng = np.random.default_rng(4)
    n = 4000
    times = 0.5 + 1e-3 * np.arange(n)
    out = st.block_correlation({"white": rng.normal(size=n), "slow": ar1(0.9, n, rng)}, times, 5)
    assert out["tau_series"] == "slow"
    assert out["statistical_inefficiency"] == pytest.approx(19, rel=0.25)
    assert out["tau_int_s"] == pytest.approx(out["statistical_inefficiency"] * 1e-3)
    assert out["n_eff"] == pytest.approx(n / out["statistical_inefficiency"])
    assert out["block_tau"] == pytest.approx(n / 5 / out["statistical_inefficiency"])
    # 40 blocks of 100 snapshots are ~5 tau long; 400 blocks of 10 are not 2
    assert st.block_correlation({"slow": ar1(0.9, n, rng)}, times, 400)["block_tau"] < 2


def relaxing_thermo(n=400, dt=5e-3, t_relax=0.1, seed=2):
    """Steady phase (300 rows) then sample (100 rows): ke relaxes from 3x its final value."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    noise = 0.03 * ar1(0.5, n, rng)
    ke = 1e-4 * (1 + 2 * np.exp(-t / t_relax) + noise)
    vx = 0.2 * (1 + np.exp(-t / t_relax) + 0.03 * ar1(0.5, n, rng))
    phase = ["steady"] * (n - 100) + ["sample"] * 100
    return pd.DataFrame({"step": np.arange(n) * 500, "time": t, "ke_flow": ke, "vx_flow": vx,
                         "phase": phase})


def test_steady_record_time_to_steady():
    case = {"case": "couette/V~0.2_seed~1", "flow": "couette", "parameters": {"V": 0.2}}
    rec = st.steady_record(relaxing_thermo(), case)
    assert rec["verdict"] == "steady", rec["reason"]
    # transient 2 exp(-t/0.1) falls below the noise (3 %) after ~0.4-0.6 s; the grid is
    # half the 0.5 s window: the first start that passes is 0.25-1.0 s
    assert 0.25 <= rec["time_to_steady_s"] <= 1.0
    assert rec["v_ref"] == pytest.approx(0.2)
    assert math.isnan(rec["tau_floor_s"])  # no physics floor on a plate flow
    assert rec["n_samples"] == 100 and rec["window_s"] == pytest.approx(99 * 5e-3)
    # the same run sampled from the start of the steady phase is not steady
    early = relaxing_thermo().assign(phase="sample")
    assert st.steady_record(early, case)["verdict"] == "unsteady"


def test_case_steady_prefers_run_yaml(tmp_path):
    import yaml

    case = {"case": "couette/V~0.1_seed~1", "study": "couette", "flow": "couette", "seed": 1,
            "parameters": {"V": 0.1}, "derived": {}}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(case))
    assert st.case_steady(tmp_path) is None  # nothing run yet
    relaxing_thermo().to_parquet(tmp_path / "thermo.parquet")
    assert st.case_steady(tmp_path)["verdict"] == "steady"
    (tmp_path / "run.yaml").write_text(yaml.safe_dump({"steady": {"verdict": "arrested",
                                                                   "reason": "written by simulate"}}))
    assert st.case_steady(tmp_path)["reason"] == "written by simulate"
    (tmp_path / "thermo.parquet").write_text("not parquet")
    (tmp_path / "run.yaml").unlink()
    with pytest.raises(InputError, match="thermo.parquet: cannot read"):
        st.case_steady(tmp_path)


def ou(rng, n, dt, t_relax):
    """Ornstein-Uhlenbeck series of relaxation time t_relax, unit sd (tau_int = 2 t_relax)."""
    a = math.exp(-dt / t_relax)
    return ar1(a, n, rng, math.sqrt(1 - a * a))


CHUTE = {"case": "chute/theta~24_seed~1", "flow": "chute",
         "parameters": {"g": 9.81, "d": 1e-3, "theta": 24.0}}


def chute_window(rng, window_s, u=0.3, dt=0.01, drift_sd=0.0, sd=0.02):
    """A chute's sampling window: vx_flow = u (1 + sd OU(T)) with T physics' relaxation time
    at u, ke_flow ~ vx^2, plus a linear drift of drift_sd OU sd over the window."""
    from granflow import rheology

    t_relax = rheology.chute_relaxation_time(24.0, u, **rheology.CHUTE_START, g=9.81)
    n = int(round(window_s / dt)) + 1
    x = ou(rng, n, dt, t_relax) + drift_sd * np.arange(n) / (n - 1)
    vx = u * (1 + sd * x)
    return thermo(1e-3 * vx**2, vx, dt=dt), t_relax


def test_tau_floor_is_twice_the_chute_relaxation_time():
    from granflow import rheology

    t_relax = rheology.chute_relaxation_time(24.0, 0.3, **rheology.CHUTE_START, g=9.81)
    assert st.tau_floor(CHUTE, 0.3) == pytest.approx(2 * t_relax)
    assert st.tau_floor(CHUTE, -0.3) == pytest.approx(2 * t_relax)  # a speed, either sign
    assert st.tau_floor(CHUTE, 0.6) == pytest.approx(4 * t_relax)  # T grows with U
    assert st.tau_floor({"flow": "couette", "parameters": {"V": 0.1}}, 0.05) is None
    steep = {**CHUTE, "parameters": {**CHUTE["parameters"], "theta": 40.0}}
    assert st.tau_floor(steep, 0.3) is None  # tan 40 deg beyond mu_2: no steady flow on the law


def test_chute_floor_turns_short_windows_into_too_short_to_tell():
    """A stationary chute bed's 2 s window (about two 2T here): its own g calls it drifting
    in 8 of these 100 cases (nominal 5); with the floor it is too short to tell, never
    drifting, and the reason names the window the test needs (min_n_eff x 2T)."""
    rng = np.random.default_rng(8)
    own = floor = 0
    for _ in range(100):
        th, t_relax = chute_window(rng, 2.0)
        a = st.assess_phase(th, "chute")
        own += any(not s["passed"] for s in a["series"].values())
        r = st.assess_case(th, CHUTE)
        assert r["verdict"] == "unsteady" and r["short_by_floor"], r["reason"]
        floor += any(not s["passed"] for s in r["series"].values())
        u = float(th["vx_flow"].mean())  # T at the window's mean speed (within ~5 % of 0.3)
        assert r["tau_floor_s"] == pytest.approx(2 * t_relax * u / 0.3, rel=1e-9)
        assert r["window_needed_s"] == pytest.approx(st.MIN_N_EFF * r["tau_floor_s"])
        assert r["statistical_inefficiency"] == pytest.approx(r["tau_floor_s"] / 0.01, rel=1e-6)
    assert own >= 4 and floor == 0, (own, floor)  # seeded: own is 8
    assert "too short to tell" in r["reason"] and f"{r['window_needed_s']:.3g} s" in r["reason"]


def test_chute_floor_keeps_power_on_long_windows():
    """Windows of 12 x 2T: stationary beds pass at about the nominal rate, a drift of 6 OU sd
    over the window is flagged, and drift_resolution is c SEM(drift) / |mean| of the worst
    series, which the flagged drift exceeds."""
    from granflow import rheology

    rng = np.random.default_rng(9)
    window = 24 * rheology.chute_relaxation_time(24.0, 0.3, **rheology.CHUTE_START, g=9.81)
    passed = 0
    for _ in range(60):
        th, _ = chute_window(rng, window)
        r = st.assess_case(th, CHUTE)
        passed += r["verdict"] == "steady"
        assert not r["short_by_floor"]
        res = max(s["critical_sigmas"] * s["drift_sem"] / abs(s["mean"])
                  for s in r["series"].values() if s["tested"])
        assert r["drift_resolution"] == pytest.approx(res)
    assert passed >= 53  # nominal 57 of 60; the floor only widens the error bar
    th, _ = chute_window(rng, window, drift_sd=6.0)
    r = st.assess_case(th, CHUTE)
    assert r["verdict"] == "unsteady" and "drifts" in r["reason"], r["reason"]
    vx = r["series"]["vx_flow"]
    assert abs(vx["relative_drift"]) > vx["detectable_drift"]


def test_drift_resolution_is_the_largest_flaggable_relative_drift():
    series = {"ke_flow": {"mean": 2.0, "drift_sem": 0.04, "critical_sigmas": 2.5, "tested": True},
              "vx_flow": {"mean": -0.5, "drift_sem": 0.01, "critical_sigmas": 3.0, "tested": True},
              "z_plate": {"mean": 0.01, "drift_sem": 0.01, "critical_sigmas": 2.0, "tested": False}}
    # ke: 2.5 * 0.04 / 2 = 5 %; vx: 3 * 0.01 / 0.5 = 6 %; the monitored z_plate (200 %) is not tested
    assert st.drift_resolution(series) == pytest.approx(0.06)
    assert math.isnan(st.drift_resolution({}))


def test_vertical_chute_is_arrested_below_1_percent_of_sqrt_gd_and_monitors_its_servo_wall():
    """No plate speed: the velocity scale is sqrt(g d), as a chute's; z_plate (the servo
    wall) is reported but not tested, vx_plate (always 0) is skipped."""
    import math

    import pandas as pd

    from granflow.analysis.stationarity import assess_case, velocity_scale

    case = {"case": "vc", "flow": "vertical_chute", "parameters": {"g": 9.81, "d": 1e-3, "P": 250}}
    assert velocity_scale(case) == pytest.approx(math.sqrt(9.81e-3))
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 200)
    thermo = pd.DataFrame({"step": np.arange(200), "time": t,
                           "ke_flow": 1e-5 * (1 + 0.05 * rng.standard_normal(200)),
                           "vx_flow": 0.2 * (1 + 0.05 * rng.standard_normal(200)),
                           "z_plate": 0.016 * (1 - 1e-3 * t), "vx_plate": np.zeros(200)})
    out = assess_case(thermo, case)
    assert out["verdict"] == "steady"
    assert out["series"]["z_plate"]["tested"] is False and "vx_plate" not in out["series"]
    slow = thermo.assign(vx_flow=0.005 * math.sqrt(9.81e-3) * (1 + 0.05 * rng.standard_normal(200)))
    assert assess_case(slow, case)["verdict"] == "arrested"
