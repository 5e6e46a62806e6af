"""Convergence study (granflow.convergence): error metrics, noise floor, refined run,
recommendation rule and speed-up arithmetic, on synthetic profiles with known differences."""
from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from granflow import convergence as cv
from granflow.config import sweep

ROOT = Path(__file__).resolve().parents[1]
D = 1e-3  # grain diameter, m
V = 0.2   # plate speed, m/s


def profile(z_mm=None, *, vx_scale=1.0, phi_shift=0.0, mu_scale=1.0, I=None, mu=None, wall_junk=False,
            lo_mm=1.0, hi_mm=11.0) -> xr.Dataset:
    """A couette-like profiles.nc: material in [lo, hi] mm, linear vx, uniform phi and mu.

    The bulk (2 d from each end of the material) is [lo + 2, hi - 2] mm. `wall_junk`
    puts large errors in the wall layers only, which the metrics must ignore.
    """
    z_mm = np.arange(0.0, 12.001, 0.5) if z_mm is None else np.asarray(z_mm, float)
    z = z_mm * 1e-3
    inside = (z_mm >= lo_mm) & (z_mm <= hi_mm)
    phi = np.where(inside, 0.6, 0.0)
    vx = np.where(inside, V * (z_mm - lo_mm) / (hi_mm - lo_mm), np.nan)
    mu_p = np.where(inside, 0.35, np.nan) if mu is None else np.where(inside, mu, np.nan)
    I_p = np.where(inside, 0.01, np.nan) if I is None else np.where(inside, I, np.nan)
    bulk = (z_mm >= lo_mm + 2) & (z_mm <= hi_mm - 2)
    vx = np.where(bulk, vx * vx_scale, vx)
    phi = np.where(bulk, phi + phi_shift, phi)
    mu_p = np.where(bulk, mu_p * mu_scale, mu_p)
    if wall_junk:
        wall = inside & ~bulk
        vx = np.where(wall, vx * 3.0, vx)
        phi = np.where(wall, phi * 0.7 + 0.2 * (phi > 0), phi)
    data = {"phi": phi, "vx": vx, "mu": mu_p, "I": I_p, "p": np.where(inside, 200.0, 0.0)}
    ds = xr.Dataset({k: ("z", v, {"units": "1"}) for k, v in data.items()},
                    coords={"z": ("z", z, {"units": "m"})})
    for k in list(data):
        ds[f"{k}_sem"] = ("z", np.zeros_like(z))
    ds.attrs.update(d_ref=D, kernel="gaussian", width=D, width_d=1.0)
    return ds


# ------------------------------------------------------------------------------ metrics


def test_bulk_is_the_material_extent_less_two_diameters():
    ds = profile()
    z_mm = ds["z"].values * 1e3
    mask = cv.trimmed_bulk_mask(ds, wall_d=2.0)
    np.testing.assert_allclose(z_mm[mask], np.arange(3.0, 9.001, 0.5), rtol=1e-12)


def test_relative_l2_of_known_differences():
    ref = profile()
    var = profile(vx_scale=1.03, phi_shift=0.006, mu_scale=0.9, wall_junk=True)
    e = cv.profile_errors(var, ref, wall_d=2.0)
    assert e["n_bulk"] == 13
    assert e["rel_l2_vx"] == pytest.approx(0.03, rel=1e-12)
    assert e["rel_l2_phi"] == pytest.approx(0.006 / 0.6, rel=1e-12)
    assert e["rel_l2_mu"] == pytest.approx(0.1, rel=1e-12)
    assert e["rel_l2_I"] == 0.0
    # the same metric by hand: ||a - b|| / ||b|| on z in [3, 9] mm
    z = ref["z"].values * 1e3
    b = (z >= 3) & (z <= 9)
    by_hand = np.linalg.norm(var["vx"].values[b] - ref["vx"].values[b]) / np.linalg.norm(ref["vx"].values[b])
    assert e["rel_l2_vx"] == pytest.approx(by_hand, rel=1e-12)


def test_variant_on_another_grid_is_interpolated_onto_the_refined_grid():
    ref = profile()
    var = profile(np.arange(0.0, 12.001, 0.25), vx_scale=1.02)  # linear vx: interpolation is exact
    e = cv.profile_errors(var, ref)
    assert e["rel_l2_vx"] == pytest.approx(0.02, rel=1e-10)
    assert e["rel_l2_phi"] == pytest.approx(0.0, abs=1e-14)


def test_comparison_uses_the_bulk_of_both_runs():
    ref = profile()
    var = profile(hi_mm=10.0)  # a denser (lower) bed: its bulk ends at 8 mm
    mask = cv.comparison_mask(var, ref)
    assert ref["z"].values[mask].max() == pytest.approx(8e-3)


def test_noise_floor_is_the_mean_over_ordered_replicate_pairs():
    scales = [1.0, 1.02, 0.97]
    reps = [profile(vx_scale=s, mu_scale=1 + 0.5 * (s - 1)) for s in scales]
    nf = cv.noise_floor(reps)
    # independently: each bulk vx is s * v, so rel L2 (a vs b) = |s_a - s_b| / s_b
    vx = [abs(a - b) / b for a, b in itertools.permutations(scales, 2)]
    mu = [abs(0.5 * (a - b)) / (1 + 0.5 * (b - 1)) for a, b in itertools.permutations(scales, 2)]
    assert nf["rel_l2_vx"] == pytest.approx(sum(vx) / 6, rel=1e-12)
    assert nf["rel_l2_mu"] == pytest.approx(sum(mu) / 6, rel=1e-12)
    assert nf["rel_l2_phi"] == 0.0
    assert math.isnan(nf["rel_err_mu_s"])  # uniform flow: no mu(I) fit
    assert all(math.isnan(v) for v in cv.noise_floor(reps[:1]).values())


def test_mu_I_fit_recovers_the_law_and_refuses_a_uniform_flow():
    z_mm = np.arange(0.0, 12.001, 0.25)
    I = 10 ** np.interp(z_mm, [1, 11], [-3.0, -0.3])
    law = {"mu_s": 0.38, "mu_2": 0.64, "I_0": 0.279}
    mu = law["mu_s"] + (law["mu_2"] - law["mu_s"]) * I / (I + law["I_0"])
    fit = cv.fit_bulk(profile(z_mm, I=I, mu=mu))
    assert fit["fit_status"] == "ok"
    for k, v in law.items():
        assert fit[k] == pytest.approx(v, rel=1e-4)
    uniform = cv.fit_bulk(profile())
    assert uniform["fit_status"].startswith("ill-posed: I spans")
    assert all(math.isnan(uniform[k]) for k in law)
    few = cv.fit_bulk(profile(np.arange(0.0, 12.001, 2.0)))
    assert few["fit_status"].startswith("ill-posed") and math.isnan(few["mu_s"])
    # a fit-parameter error against a refined fit, and NaN where either side is ill-posed
    e = cv.fit_errors({**fit, "mu_s": fit["mu_s"] * 1.1}, fit)
    assert e["rel_err_mu_s"] == pytest.approx(0.1) and e["rel_err_I_0"] == 0.0
    assert math.isnan(cv.fit_errors(uniform, fit)["rel_err_mu_2"])


# -------------------------------------------------------------- refined and recommendation


def test_refined_run_is_the_extreme_of_its_direction():
    assert cv.pick_refined([25, 10, 20, 50, 100], "max") == 4
    assert cv.pick_refined([1.0, 0.5, 1.5, 3.0], "min") == 1
    assert cv.REFINED["width_d"] == "min" and cv.REFINED["kappa"] == "max"
    with pytest.raises(cv.ConvergenceError, match="unique"):
        cv.pick_refined([10, 100, 100], "max")


def test_tolerance_is_the_noise_floor_or_five_percent():
    noisy = {"rel_l2_vx": 0.10, "rel_l2_phi": 0.001}
    quiet = {"rel_l2_vx": 0.01, "rel_l2_phi": 0.001}
    err = {"rel_l2_vx": 0.08, "rel_l2_phi": 0.02, "rel_err_mu_s": float("nan")}
    metrics = ["vx", "phi", "mu_s"]
    ok, worst = cv.within_tolerance(err, noisy, 0.05, metrics)
    assert ok and worst == pytest.approx(0.8)           # 0.08 <= noise floor 0.10
    ok, worst = cv.within_tolerance(err, quiet, 0.05, metrics)
    assert not ok and worst == pytest.approx(0.08 / 0.05)  # quiet floor: 5 % applies
    assert cv.within_tolerance({"rel_l2_vx": 0.04}, {}, 0.05, ["vx"])[0]  # no floor -> 5 %
    assert cv.within_tolerance({}, noisy, 0.05, metrics) == (False, pytest.approx(float("nan"), nan_ok=True))
    # twice the noise floor: 0.08 <= 2 * 0.05 passes where 1 x 0.05 fails
    mid = {"rel_l2_vx": 0.05, "rel_l2_phi": 0.001}
    assert not cv.within_tolerance({"rel_l2_vx": 0.08}, mid, 0.01, ["vx"], noise_factor=1.0)[0]
    ok, worst = cv.within_tolerance({"rel_l2_vx": 0.08}, mid, 0.01, ["vx"], noise_factor=2.0)
    assert ok and worst == pytest.approx(0.8)
    s = cv.settings_of({})
    assert s["noise_factor"] == 2.0 and s["tolerance"] == 0.05
    rows = [{"flow": "f", "noise_rel_l2_vx": 0.04, "noise_rel_l2_phi": 0.001}]
    assert "vx 0.04" in cv.underpowered(rows, "f", {**s, "metrics": ["vx", "phi"]})
    assert cv.underpowered(rows, "f", {**s, "metrics": ["phi"]}) == ""


def test_recommendation_is_the_cheapest_within_tolerance():
    spc = [25, 10, 20, 50, 100]
    # cheap -> refined: 10 fails, 20 and up pass
    assert spc[cv.recommend(spc, [True, False, True, True, True], "max")] == 20
    # 10 passes by luck after 20 failed: monotone keeps 25, plain picks 10
    within = [True, True, False, True, True]
    assert spc[cv.recommend(spc, within, "max", monotone=True)] == 25
    assert spc[cv.recommend(spc, within, "max", monotone=False, costs=spc)] == 10
    # the CG width: refined = narrowest, cheap = widest
    w = [1.0, 0.5, 1.5, 2.0, 3.0]
    assert w[cv.recommend(w, [True, True, True, False, True], "min")] == 1.5
    assert w[cv.recommend(w, [True, True, True, False, True], "min", monotone=False)] == 3.0
    # nothing cheaper passes: the refined run (error zero by construction)
    assert spc[cv.recommend(spc, [False] * 5, "max")] == 100


# -------------------------------------------------------------------------------- cost


def _couette(**over) -> dict:
    p = dict(sweep.COMMON_DEFAULTS)
    p.update(sweep.FLOW_DEFAULTS["couette"])
    p.update(kappa=2000, steps_per_collision=25, lx_d=6, ly_d=5, h_d=8, t_prepare=0.02, t_steady=0.03,
             t_sample=0.03, n_snapshots=10, seed=1)
    p.update(over)
    return p


def _atom_steps_by_hand(p: dict, kn: float, spc: float, n_particles: int) -> float:
    """Atom-steps from first principles (not granflow.config.sweep.derive)."""
    m = p["rho_p"] * math.pi * p["d"] ** 3 / 6
    m_eff = m / 2
    ln_e = math.log(p["restitution"])
    gamma = 2 * math.sqrt(kn / m_eff) * abs(ln_e) / math.sqrt(math.pi ** 2 + ln_e ** 2)
    t_c = math.pi / math.sqrt(kn / m_eff - gamma ** 2 / 4)
    dt = t_c / spc
    n_prep, n_steady = math.ceil(p["t_prepare"] / dt), math.ceil(p["t_steady"] / dt)
    n_sample = (math.ceil(p["t_sample"] / dt) // p["n_snapshots"]) * p["n_snapshots"]
    return n_particles * (n_prep + n_steady + n_sample)


def test_speedup_against_the_conventional_setting():
    p = _couette()
    n = sweep.derive("couette", p)["n_particles"]
    m = p["rho_p"] * math.pi * p["d"] ** 3 / 6
    kn_conv = 2e5 * m * 9.81 / p["d"]            # kn = 2e5 m g / d
    conv = cv.conventional_atom_steps("couette", p)
    assert conv == pytest.approx(_atom_steps_by_hand(p, kn_conv, 50, n), rel=1e-12)
    # a variant: kappa = 2000 (kn = 2000 P d), t_c/dt = 25
    variant = sweep.derive("couette", p)["atom_steps"]
    assert variant == pytest.approx(_atom_steps_by_hand(p, 2000 * p["P"] * p["d"], 25, n), rel=1e-12)
    # t_c ~ sqrt(m_eff/kn) exactly (gamma_n ~ sqrt(kn/m_eff)): speed-up ~ (50/25) sqrt(kn_conv/kn)
    scaling = (50 / 25) * math.sqrt(kn_conv / (2000 * p["P"] * p["d"]))
    assert conv / variant == pytest.approx(scaling, rel=2e-3)
    assert cv.conventional_parameters("couette", p)["kn"] == pytest.approx(kn_conv)


def test_benchmark_files_give_wall_and_cpu(tmp_path):
    bench = tmp_path / "b.tsv"
    bench.write_text("s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
                     "12.5\t0:00:12\t100\t200\t90\t95\t0.0\t1.0\t80.0\t10.25\n")
    assert cv.read_benchmark(bench) == {"s": 12.5, "cpu_time": 10.25}
    assert all(math.isnan(v) for v in cv.read_benchmark(tmp_path / "missing.tsv").values())
    cost = cv.member_cost({"benchmarks": {"simulate": bench, "parse": bench}})
    assert cost["wall_s"] == 25.0 and cost["cpu_s"] == 20.5 and cost["wall_simulate_s"] == 12.5


# -------------------------------------------------------------------------------- plan


def _tiny_config() -> tuple[dict, dict]:
    base = {"P": 200, "V": 0.2, "h_d": 8, "lx_d": 6, "ly_d": 5, "t_prepare": 0.02, "t_steady": 0.03,
            "t_sample": 0.03, "n_snapshots": 10, "kappa": 2000, "steps_per_collision": 25}
    cfg = {"studies": [
        {"name": "c_ref", "flow": "couette", "base": base, "seeds": [1, 2, 3]},
        {"name": "c_spc", "flow": "couette", "base": base, "vary": {"steps_per_collision": [10, 50]}},
        {"name": "c_lat", "flow": "couette", "base": {**base, "lx_d": 9, "ly_d": 8}},
    ]}
    conv = {"tolerance": 0.05, "flows": {"couette": {"reference": "c_ref", "choices": {
        "steps_per_collision": ["c_spc"], "lateral": ["c_lat"], "cg_width": {"widths": [0.5, 1.0, 2.0]}}}}}
    return cfg, conv


def test_plan_resolves_members_refined_runs_and_cg_jobs():
    cfg, conv = _tiny_config()
    p = cv.plan(conv, sweep.expand(cfg), cv.Files.under("res"))
    scene = p["scenes"]["couette"]
    assert [r["case"] for r in scene["replicates"]] == [f"c_ref/seed~{s}" for s in (1, 2, 3)]
    spc = scene["choices"]["steps_per_collision"]
    assert [m["value"] for m in spc["members"]] == [25, 10, 50]
    assert spc["members"][spc["refined_index"]]["case"] == "c_spc/steps_per_collision~50_seed~1"
    cgw = scene["choices"]["cg_width"]
    assert [m["value"] for m in cgw["members"]] == [1.0, 0.5, 2.0]    # the reference width is its own run
    assert cgw["members"][cgw["refined_index"]]["value"] == 0.5
    assert [j["width"] for j in p["cg_jobs"]] == ["0.5", "2"]
    assert p["cg_jobs"][0]["profiles"] == "res/convergence/couette/cg_width~0.5/profiles.nc"
    assert scene["choices"]["lateral"]["members"][1]["setting"] == "lx_d=9, ly_d=8"
    inputs = cv.plan_inputs(p)
    assert "res/benchmarks/simulate/c_ref/seed~2.tsv" in inputs["benchmarks"]
    assert "res/benchmarks/convergence_cg/couette/cg_width~2.tsv" in inputs["benchmarks"]


def test_plan_reads_every_file_where_the_caller_says():
    # the plan owns no path: with other patterns every file it names follows them
    cfg, conv = _tiny_config()
    files = cv.Files(profiles="P/{case}.nc", cg_profiles="G/{scene}/{width}.nc",
                     cg_benchmark="GB/{scene}/{width}.tsv",
                     benchmarks={"simulate": "S/{case}.tsv", "parse": "Q/{case}.tsv"})
    p = cv.plan(conv, sweep.expand(cfg), files)
    inputs = cv.plan_inputs(p)
    n_runs = 3 + 2 + 1  # replicates, the spc variants, the lateral variant
    assert sorted(inputs["profiles"]) == sorted(
        [f"P/c_ref/seed~{s}.nc" for s in (1, 2, 3)] + ["P/c_spc/steps_per_collision~10_seed~1.nc",
         "P/c_spc/steps_per_collision~50_seed~1.nc", "P/c_lat/seed~1.nc", "G/couette/0.5.nc", "G/couette/2.nc"])
    assert len([b for b in inputs["benchmarks"] if b.startswith(("S/", "Q/"))]) == 2 * n_runs
    assert sorted(b for b in inputs["benchmarks"] if b.startswith("GB/")) == ["GB/couette/0.5.tsv",
                                                                               "GB/couette/2.tsv"]
    assert all(b.startswith(("S/", "Q/", "GB/")) for b in inputs["benchmarks"])
    assert [j["profiles"] for j in p["cg_jobs"]] == ["G/couette/0.5.nc", "G/couette/2.nc"]


def test_interp_finite_skips_gaps_and_never_extrapolates():
    from granflow.cg.profilemath import interp_finite

    z = np.array([0.0, 1.0, np.nan, 3.0, 4.0])
    f = np.array([np.nan, 2.0, 5.0, 6.0, 8.0])        # f = 2 z on its finite points
    out = interp_finite([0.5, 1.0, 2.5, 3.5, 4.5], z, f)
    np.testing.assert_allclose(out[1:4], [2.0, 5.0, 7.0], rtol=1e-12)
    assert np.isnan(out[0]) and np.isnan(out[4])       # outside the span of finite points
    assert np.isnan(interp_finite([1.0], [0.0, 1.0], [np.nan, 1.0])).all()


def test_plan_refuses_a_study_that_changes_two_things():
    cfg, conv = _tiny_config()
    cfg["studies"][1]["base"] = {**cfg["studies"][1]["base"], "V": 0.4}
    with pytest.raises(cv.ConvergenceError, match=r"differs from the reference .* \['V'\]"):
        cv.plan(conv, sweep.expand(cfg), cv.Files.under("results"))
    cfg, conv = _tiny_config()
    cfg["studies"][0]["vary"] = {"V": [0.1, 0.2]}
    with pytest.raises(cv.ConvergenceError, match="one parameter point"):
        cv.plan(conv, sweep.expand(cfg), cv.Files.under("results"))
    with pytest.raises(cv.ConvergenceError, match="unknown key"):
        cv.settings_of({"tolerence": 0.1})
    # PyYAML reads 2.0e5 (no exponent sign) as a string: it is still the number meant
    assert cv.settings_of({"conventional": {"kn_mgd": "2.0e5"}})["conventional"]["kn_mgd"] == 2e5
    with pytest.raises(cv.ConvergenceError, match="numbers expected"):
        cv.settings_of({"conventional": {"kn_mgd": "lots"}})


def test_the_shipped_convergence_config_resolves():
    from snakemake.common.configfile import _load_configfile  # Snakemake's own YAML reading

    cfg = _load_configfile(ROOT / "config" / "convergence.yaml")
    conv = cfg.pop("convergence")
    p = cv.plan(conv, sweep.expand(cfg), cv.Files.under("results"))
    assert set(p["scenes"]) == {"couette", "gravity_shear", "chute", "bidisperse"}
    for label, scene in p["scenes"].items():
        assert len(scene["replicates"]) == 3
        assert set(scene["choices"]) == {"steps_per_collision", "kappa", "lateral", "t_steady", "t_sample",
                                         "n_snapshots", "cg_width"}
        values = sorted(m["value"] for m in scene["choices"]["steps_per_collision"]["members"])
        assert values == [10, 20, 25, 50, 100]
        kappas = {m["value"] for m in scene["choices"]["kappa"]["members"]}
        # softer and stiffer than the reference (1e3 under gravity stops on the overlap guard: 3e3)
        expected = {1000, 10000, 100000} if label in ("couette", "chute") else {3000, 10000, 100000}
        assert expected <= kappas
        assert scene["conventional_atom_steps"] > scene["reference"]["atom_steps"]


# ----------------------------------------------------------------------- reports, end to end


def test_reports_from_synthetic_runs(tmp_path):
    cfg, conv = _tiny_config()
    results = str(tmp_path / "results")
    p = cv.plan(conv, sweep.expand(cfg), cv.Files.under(results))
    scene = p["scenes"]["couette"]
    # known errors: replicates differ by 1-2 % in vx; spc=10 by 10 %, the reference by 1 %
    scale = {"c_ref/seed~1": 1.01, "c_ref/seed~2": 1.02, "c_ref/seed~3": 1.00,
             "c_spc/steps_per_collision~10_seed~1": 1.10, "c_spc/steps_per_collision~50_seed~1": 1.0,
             "c_lat/seed~1": 1.0}
    bench_line = "s\tcpu_time\n{}\t{}\n"
    for case, s in scale.items():
        run = Path(results) / "runs" / case
        run.mkdir(parents=True)
        profile(vx_scale=s).to_netcdf(run / "profiles.nc")
        atom = next(m for ch in scene["choices"].values() for m in ch["members"] if m["case"] == case) \
            if case != "c_ref/seed~2" and case != "c_ref/seed~3" else scene["reference"]
        for stage, frac in (("simulate", 1.0), ("parse", 0.1), ("coarse_grain", 0.1)):
            b = Path(results) / "benchmarks" / stage / f"{case}.tsv"
            b.parent.mkdir(parents=True, exist_ok=True)
            b.write_text(bench_line.format(atom["atom_steps"] / 1e6 * frac, atom["atom_steps"] / 2e6 * frac))
    for job in p["cg_jobs"]:
        w = float(job["width"])
        Path(job["profiles"]).parent.mkdir(parents=True)
        profile(vx_scale=1.01 + 0.1 * (w - 0.5)).to_netcdf(job["profiles"])  # 0.5 -> refined
    outs = cv.report_paths(tmp_path / "reports", p["scenes"])
    rows, recs = cv.write_reports(p, outs)

    with open(outs["table"]) as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 3 + 2 + 3
    for col in ("flow", "choice", "parameter", "value", "rel_l2_vx", "rel_l2_phi", "rel_l2_mu", "rel_err_mu_s",
                "noise_rel_l2_vx", "wall_s", "cpu_s", "atom_steps", "speedup_vs_conventional",
                "within_tolerance"):
        assert col in table[0], col
    by = {(r["choice"], float(r["value"])): r for r in rows}
    noise_vx = np.mean([abs(a - b) / b for a, b in itertools.permutations([1.01, 1.02, 1.00], 2)])
    assert by[("steps_per_collision", 10.0)]["noise_rel_l2_vx"] == pytest.approx(noise_vx)
    assert by[("steps_per_collision", 10.0)]["rel_l2_vx"] == pytest.approx(0.10)
    assert by[("steps_per_collision", 25.0)]["rel_l2_vx"] == pytest.approx(0.01)
    assert not by[("steps_per_collision", 10.0)]["within_tolerance"]
    assert by[("steps_per_collision", 25.0)]["within_tolerance"]
    assert by[("steps_per_collision", 50.0)]["is_refined"]
    assert by[("steps_per_collision", 10.0)]["fit_status"].startswith("ill-posed")
    # cost: the three stages summed; speed-up = conventional atom-steps / own atom-steps
    r10 = by[("steps_per_collision", 10.0)]
    assert r10["wall_s"] == pytest.approx(1.2 * r10["atom_steps"] / 1e6, rel=1e-5)
    assert r10["speedup_vs_conventional"] == pytest.approx(scene["conventional_atom_steps"] / r10["atom_steps"])
    # CG width 1.5 is not run; 2 d has error 0.15 (> 5 %, > noise): the reference width 1 d is kept
    rec = {r["choice"]: r for r in recs}
    assert rec["steps_per_collision"]["recommended_value"] == 25
    assert rec["cg_width"]["recommended_value"] == 1.0
    assert rec["lateral"]["recommended_value"] == 6     # the narrow reference box is within 1 % of 9x8
    assert rec["combined"]["speedup_vs_conventional"] == pytest.approx(
        scene["conventional_atom_steps"] / scene["reference"]["atom_steps"])
    md = Path(outs["recommendations_md"]).read_text()
    assert "| couette | steps_per_collision | 25 | 25 |" in md
    assert "| couette | lateral (lx_d) | 6 | 6 |" in md
    assert Path(outs["pareto"]).stat().st_size > 10_000
    assert Path(outs["profiles"]["couette"]).exists()


def test_the_command_line_reads_what_the_workflow_declares(tmp_path):
    # `granflow convergence` (Files.under) and the workflow (its rules' declared patterns)
    # must name the same files: the inputs of the dry-run's convergence_report job
    import subprocess
    import sys

    results = tmp_path / "res"
    cmd = [str(Path(sys.executable).parent / "snakemake"), "-n", "--configfile", "config/convergence.yaml",
           "--config", f"results={results}", "--", f"{results}/reports/speed_vs_error.csv"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    k = lines.index("rule convergence_report:")
    declared = set(lines[k + 1].split("input:", 1)[1].strip().split(", "))
    cfg = sweep.resolve(str(ROOT / "config" / "convergence.yaml"))
    conv = cfg.pop("convergence")
    inputs = cv.plan_inputs(cv.plan(conv, sweep.expand(cfg), cv.Files.under(str(results))))
    assert declared == set(inputs["profiles"]) | set(inputs["benchmarks"])
    assert len(declared) > 300
