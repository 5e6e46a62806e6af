"""granflow.stationarity against series whose autocorrelation time and drift are known."""

import math

import numpy as np
import pandas as pd
import pytest

from granflow import stationarity as st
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
    case = {"case": "chute/theta~22_seed~1", "flow": "chute",
            "parameters": {"g": 9.81, "d": 1e-3, "theta": 22}}
    rec = st.steady_record(relaxing_thermo(), case)
    assert rec["verdict"] == "steady", rec["reason"]
    # transient 2 exp(-t/0.1) falls below the noise (3 %) after ~0.4-0.6 s; the grid is
    # half the 0.5 s window: the first start that passes is 0.25-1.0 s
    assert 0.25 <= rec["time_to_steady_s"] <= 1.0
    assert rec["v_ref"] == pytest.approx(math.sqrt(9.81e-3))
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
