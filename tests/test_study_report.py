"""benchmarks/study_report.py: the noise-floor estimators against ensembles of known spread,
and its one-line refusals of a results folder it cannot read."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from granflow.dataset.ensemble import pool
from studies import study_report as sr

ROOT = Path(__file__).resolve().parents[1]

NZ = 40
Z = np.linspace(0.0, 0.02, NZ)
VX = np.linspace(0.0, 0.2, NZ)            # known profiles
PHI = np.full(NZ, 0.58)
I_TRUE = np.geomspace(1e-4, 1e-1, NZ)


def member(rng, sigma_rel: float, sem_rel: float) -> xr.Dataset:
    """One seed: the known profile plus independent Gaussian noise of sd sigma_rel * scale
    at every z (vx: scale 0.1 m/s; phi: 0.58; I: relative), block SEM sem_rel * scale."""
    vx = VX + sigma_rel * 0.1 * rng.standard_normal(NZ)
    phi = PHI + sigma_rel * 0.58 * rng.standard_normal(NZ)
    I = I_TRUE * (1.0 + sigma_rel * rng.standard_normal(NZ))
    ds = xr.Dataset({"vx": ("z", vx), "vx_sem": ("z", np.full(NZ, sem_rel * 0.1)),
                     "phi": ("z", phi), "phi_sem": ("z", np.full(NZ, sem_rel * 0.58)),
                     "I": ("z", I), "I_sem": ("z", sem_rel * I_TRUE)},
                    coords={"z": ("z", Z)})
    return ds


def floors(sigma_rel: float, sem_rel: float, n_points: int = 200, s: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    per_point = []
    for k in range(n_points):
        members = [member(rng, sigma_rel, sem_rel) for _ in range(s)]
        ens = pool(members, point=f"synthetic/p~{k}", members=[f"synthetic/p~{k}_seed~{i}" for i in range(s)])
        per_point.append(sr.point_floors(members, ens))
    return per_point


def test_single_and_pooled_floor_match_the_known_spread():
    sigma = 0.05
    per_point = floors(sigma, sem_rel=0.005)       # block SEM 10x below the spread
    # absolute floors of vx: sigma_vx = 0.005 m/s; single within 10 % of it, pooled of it / sqrt(3)
    single = np.median([p["vx"]["single"] for p in per_point])
    pooled = np.median([p["vx"]["pooled"] for p in per_point])
    assert single == pytest.approx(sigma * 0.1, rel=0.10)
    assert pooled == pytest.approx(sigma * 0.1 / math.sqrt(3), rel=0.10)
    # relative to the RMS of the profile (the mean's RMS: sqrt(mean VX^2 + sigma^2/3))
    rms = math.sqrt(np.mean(VX**2))
    summ = sr.summarise_floors(per_point)
    assert summ["vx"]["n_points"] == 200
    assert summ["vx"]["single_rel"] == pytest.approx(sigma * 0.1 / rms, rel=0.10)
    assert summ["vx"]["pooled_rel"] == pytest.approx(sigma * 0.1 / rms / math.sqrt(3), rel=0.10)
    assert summ["phi"]["single_rel"] == pytest.approx(sigma, rel=0.10)
    assert summ["phi"]["pooled_rel"] == pytest.approx(sigma / math.sqrt(3), rel=0.10)
    # log10 I: relative noise sigma is sigma / ln 10 decades (to first order)
    assert summ["log10_I"]["single_rel"] == pytest.approx(sigma / math.log(10), rel=0.10)
    assert summ["log10_I"]["pooled_rel"] == pytest.approx(sigma / math.log(10) / math.sqrt(3), rel=0.10)
    # the spread is 10 block SEMs: calibration 10
    for name in ("vx", "phi", "log10_I"):
        assert summ[name]["calib"] == pytest.approx(10.0, rel=0.10)


def test_calibration_is_one_for_honest_block_errors():
    per_point = floors(0.05, sem_rel=0.05, n_points=100, seed=1)
    summ = sr.summarise_floors(per_point)
    for name in ("vx", "phi", "log10_I"):
        assert summ[name]["calib"] == pytest.approx(1.0, rel=0.10)
        # the ensemble SEM is floored by the members' own: never below sigma / sqrt(3) here
        assert summ[name]["pooled_rel"] >= 0.95 * summ[name]["single_rel"] / math.sqrt(3)


def test_material_mask_cuts_the_dilute_edges():
    phi = np.array([np.nan, 0.0, 0.1, 0.3, 0.55, 0.58, 0.58, 0.57, 0.2, 0.01])
    assert sr.material_mask(phi).tolist() == [False] * 3 + [True] * 5 + [False] * 2


def test_short_reason():
    r = {"reason": "ke_flow drifts +3.97e-06 (+0.52 of its mean, 7.5 SEM) over 1 s; vx_flow "
                   "drifts +0.0216 (+0.26 of its mean, 4.9 SEM) over 1 s"}
    assert sr.short_reason(r) == "ke_flow +52 % (7.5 SEM), vx_flow +26 % (4.9 SEM)"
    r = {"reason": "vx_flow drifts -0.0101 (-0.52 of its mean, 3.1 SEM > 2.6) over 0.5 s"}
    assert sr.short_reason(r) == "vx_flow -52 % (3.1 SEM > 2.6)"
    assert sr.short_reason({"reason": "only 3.1 effective samples in the window (ke_flow: g = "
                                      "21 of 65 rows; need 4): too short to tell"}) \
        == "too short to tell (n_eff < 4)"


def test_missing_folder_and_bad_benchmark_are_one_line(tmp_path, capsys):
    assert sr.main([str(tmp_path / "nope"), "--md", str(tmp_path / "a.md"),
                    "--figures", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err and "nope" in err
    (tmp_path / "r" / "runs").mkdir(parents=True)
    assert sr.main([str(tmp_path / "r"), "--md", str(tmp_path / "a.md")]) == 2
    assert "no case.yaml" in capsys.readouterr().err
    bad = tmp_path / "b.tsv"
    bad.write_text("s\th:m:s\tcpu_time\n")
    with pytest.raises(sr.InputError, match="b.tsv: benchmark file without a data row"):
        sr.read_tsv(bad)


def test_checks_section_summarises_steady_cases_only(tmp_path):
    """Median [min, max] of each flow's checks over the steady cases of a study; an
    unsteady case counts in 'steady / cases' but not in the figures."""
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "physics_checks.csv").write_text(
        "case,flow,steady,momentum_residual,stress_ratio_error,mu_error,bagnold_r2,sigma_zz_over_P\n"
        "ch/theta~22_seed~1,chute,steady,0.01,0.002,0.04,0.999,\n"
        "ch/theta~22_seed~2,chute,steady,0.03,0.001,0.06,0.997,\n"
        "ch/theta~22_seed~3,chute,steady,0.02,0.003,0.05,0.998,\n"
        "ch/theta~25_seed~1,chute,unsteady,0.9,,,,\n"
        "cou/V~0.1_seed~1,couette,steady,0.005,,,,0.99\n")
    rows = [line for line in sr.checks_section(tmp_path) if line.startswith("| ch") or
            line.startswith("| cou")]
    assert rows[0] == ("| ch (chute) | 3 / 4 | 0.02 [0.01, 0.03] | sigma_xz / sigma_zz vs tan theta "
                       "(rel., abs) 0.002 [0.001, 0.003]; mu_bulk vs tan theta (rel., abs) 0.05 "
                       "[0.04, 0.06]; Bagnold R^2 0.998 [0.997, 0.999] |")
    assert rows[1] == "| cou (couette) | 1 / 1 | 0.005 [0.005, 0.005] | sigma_zz / P 0.99 [0.99, 0.99] |"
    assert "No none/reports/physics_checks.csv yet" in "\n".join(sr.checks_section(tmp_path / "none"))


def test_chute_tau_ratio_against_the_linearised_momentum_balance():
    mu_s, mu_2, i0 = 0.3475, 0.6435, 0.3829                    # rheology.CHUTE_START
    theta, u, g = 24.0, 0.456, 9.81
    mu = math.tan(math.radians(theta))
    inertial = i0 * (mu - mu_s) / (mu_2 - mu)                  # mu(I) = tan theta, inverted by hand
    relax = u / (g * math.cos(math.radians(theta)) * inertial * (mu_2 - mu_s) * i0 / (inertial + i0) ** 2)
    case = {"flow": "chute", "parameters": {"theta": theta, "g": g},
            "steady": {"tau_int_s": 0.75 * 2 * relax, "series": {"vx_flow": {"mean": u}}}}
    assert sr.chute_tau_ratio(case) == pytest.approx(0.75, rel=1e-9)  # a run before the floor
    case["steady"].update(tau_int_s=2 * relax, tau_int_window_s=0.5 * 2 * relax)
    assert sr.chute_tau_ratio(case) == pytest.approx(0.5, rel=1e-9)  # the window's own estimate
    assert math.isnan(sr.chute_tau_ratio({"parameters": {}, "steady": {}}))


def test_compaction_section_counts_the_steady_plate_flows_only():
    """z_plate's drift per plate-flow study over its steady cases; chutes and unsteady cases
    are left out; 'beyond c SEM' counts |drift| / drift_sem > critical_sigmas (run.yaml's
    series record: no drift_sigmas in it)."""
    def case(study, flow, verdict, rel, sig, window=0.5, V=0.1):
        mean = 0.016
        z = {"mean": mean, "drift": rel * mean, "drift_sem": abs(rel * mean) / sig,
             "relative_drift": rel, "critical_sigmas": 2.5, "tested": False}
        return {"study": study, "flow": flow, "parameters": {"V": V},
                "steady": {"verdict": verdict, "window_s": window, "series": {"z_plate": z}}}
    cases = [case("cou", "couette", "steady", -0.004, 3.0), case("cou", "couette", "steady", -0.002, 1.0),
             case("cou", "couette", "steady", 0.001, 0.5), case("cou", "couette", "unsteady", -0.5, 40.0),
             case("ch", "chute", "steady", -0.1, 30.0)]
    rows = [line for line in sr.compaction_section(cases) if line.startswith("| cou")]
    # compaction speeds |rel| 0.016 / 0.5 s / 0.1 m/s: 1.28e-3, 6.4e-4, 3.2e-4 of V
    assert rows == ["| cou | 3 | -0.2 [-0.4, 0.1] | -0.4 | 1 | 1 / 3 | 0.00064 |"]
    assert sr.compaction_section([case("ch", "chute", "steady", -0.1, 30.0)]) == []
