"""granflow.dataset.build: depth grid, wall-layer cut, split rules, on synthetic profiles.nc.

The synthetic profiles follow a known rheology written here independently of the package:
an exact mu(I) law where mu > mu_s + delta, and below that height a nonlocal creeping tail
I = I_c exp(-(z_c - z)/ell). Also used by test_closure.py.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml
from scipy.special import erf

from granflow.cli import dataset as gd_cli
from granflow.dataset import build as gd

TRUE = {"mu_s": 0.32, "mu_2": 0.60, "I_0": 0.30}
D = 1e-3         # m
RHO_P = 2500.0   # kg/m^3
G = 9.81
KN = 2e5         # N/m
PHI_0, PHI_B = 0.60, 0.2   # phi(I) = PHI_0 - PHI_B I
ELL_D = 3.0      # creeping tail decay length in diameters
DELTA = 0.01     # tail starts where mu = mu_s + DELTA


def mu_law(I):
    return TRUE["mu_s"] + (TRUE["mu_2"] - TRUE["mu_s"]) * I / (I + TRUE["I_0"])


def I_law(mu):
    return TRUE["I_0"] * (mu - TRUE["mu_s"]) / (TRUE["mu_2"] - mu)


def synthetic_profile(flow: str, *, H_d: float, P: float, mu_top: float, dz_d: float = 0.25,
                      edge_w_d: float = 0.5, noise: float = 0.0, rng=None) -> xr.Dataset:
    """profiles.nc-like dataset. Material in [0, H]; z covers [-3d, H + 3d].

    couette: no gravity, mu = mu_top everywhere. gravity_shear: p = P + rho_p phi g (H - z),
    tau = mu_top P constant, so mu falls with depth and a creeping tail forms below z_c.
    """
    H = H_d * D
    z = np.arange(-3 * D, H + 3 * D + 1e-12, dz_d * D)
    g = G if flow == "gravity_shear" else 0.0
    zc = np.clip(z, 0, H)
    phi_b = PHI_0 - 0.05  # only for the pressure integral; phi(I) set below
    p = P + RHO_P * phi_b * g * (H - zc)
    tau = mu_top * P * np.ones_like(z)
    mu = tau / p
    I = np.where(mu > TRUE["mu_s"] + DELTA, I_law(np.minimum(mu, TRUE["mu_2"] - 1e-6)), np.nan)
    if np.any(mu <= TRUE["mu_s"] + DELTA):
        # height z_c where mu = mu_s + DELTA; below it the nonlocal tail
        inside = (z > 0) & (z < H)  # mu increases upwards (p falls)
        zc_h = np.interp(TRUE["mu_s"] + DELTA, mu[inside], z[inside])
        Ic = I_law(TRUE["mu_s"] + DELTA)
        tail = Ic * np.exp(-(zc_h - z) / (ELL_D * D))
        I = np.where(z < zc_h, tail, I)
    phi_bulk = PHI_0 - PHI_B * I
    ramp = 0.5 * (erf(z / (np.sqrt(2) * edge_w_d * D)) - erf((z - H) / (np.sqrt(2) * edge_w_d * D)))
    phi = phi_bulk * ramp
    rng = rng or np.random.default_rng(0)
    if noise:
        mu = mu + noise * rng.standard_normal(mu.shape)
    gamma_dot = I * np.sqrt(p / RHO_P) / D
    out = xr.Dataset(coords={"z": ("z", z, {"units": "m"})})
    vals = {"phi": phi, "rho": RHO_P * phi, "p": p, "tau": tau, "mu": mu, "I": I,
            "gamma_dot": gamma_dot, "vx": np.cumsum(gamma_dot) * dz_d * D, "vy": 0 * z, "vz": 0 * z,
            "sigma_xx": -p, "sigma_yy": -p, "sigma_zz": -p, "sigma_xy": 0 * z, "sigma_xz": tau,
            "sigma_yz": 0 * z, "T": 1e-4 * I, "d_mean": D + 0 * z}
    empty = phi < 1e-6
    for k, v in vals.items():
        v = np.where(empty, np.nan, v)
        out[k] = ("z", v, {"units": "1", "long_name": k})
        out[f"{k}_sem"] = ("z", 0.01 * np.abs(v), {"units": "1"})
    out.attrs.update({"kernel": "gaussian", "width": 0.5 * D, "cutoff": 3.0, "H": H})
    return out


def sweep_cases() -> list[dict]:
    """A small sweep like the default: 2 flows x 4 points, plus a replica (seed 2)."""
    cases = []
    for P_d in (10.0, 15.0, 20.0, 30.0):
        cases.append(dict(flow="gravity_shear", study="gravity_shear", H_d=30.0,
                          P=P_d * RHO_P * G * D, mu_top=0.45, seed=1))
    cases.append(dict(flow="gravity_shear", study="gravity_shear", H_d=30.0,
                      P=15.0 * RHO_P * G * D, mu_top=0.45, seed=2))
    for mu_top in (0.36, 0.40, 0.44, 0.48):
        cases.append(dict(flow="couette", study="couette", H_d=20.0, P=500.0, mu_top=mu_top, seed=1))
    return cases


def write_sweep(tmp: Path, cases=None, **kw) -> tuple[list[str], list[str]]:
    profs, yamls = [], []
    for c in cases or sweep_cases():
        par = {"P": c["P"], "mu_top": c["mu_top"], "seed": c["seed"], "d": D, "kn": KN,
               "rho_p": RHO_P, "H_d": c["H_d"]}
        name = f"{c['study']}/P~{c['P']:.4g}_mu~{c['mu_top']}_seed~{c['seed']}"
        folder = tmp / name
        folder.mkdir(parents=True)
        ds = synthetic_profile(c["flow"], H_d=c["H_d"], P=c["P"], mu_top=c["mu_top"], **kw)
        ds.attrs["case"] = name
        ds.to_netcdf(folder / "profiles.nc")
        with open(folder / "case.yaml", "w") as fh:
            yaml.safe_dump({"case": name, "study": c["study"], "flow": c["flow"], "seed": c["seed"],
                            "parameters": par, "derived": {"kn": KN, "kappa": KN / (c["P"] * D),
                                                           "gravity": [0, 0, -G]}}, fh)
        (folder / "bench.tsv").write_text("s\th:m:s\tmax_rss\n12.5\t0:00:12\t100\n")
        profs.append(str(folder / "profiles.nc"))
        yamls.append(str(folder / "case.yaml"))
    return profs, yamls


RULES = {"test_extrap": "edges", "test_interp_fraction": 0.2, "val_fraction": 0.15}


def test_material_extent_and_xi_grid(tmp_path):
    """The phi half-height crossings sit at the material edges 0 and H (erf ramp)."""
    prof = synthetic_profile("couette", H_d=20.0, P=500.0, mu_top=0.45)
    z_bot, z_top = gd.material_extent(prof["z"].values, prof["phi"].values, 0.5)
    assert abs(z_bot - 0.0) < 0.02 * D
    assert abs(z_top - 20 * D) < 0.02 * D
    xi = gd.xi_grid(8)
    np.testing.assert_allclose(xi, (np.arange(8) + 0.5) / 8)


def test_build_dataset_wall_cut_and_fields(tmp_path):
    profs, yamls = write_sweep(tmp_path)
    bench = [str(Path(p).parent / "bench.tsv") for p in profs]
    ds = gd.build_dataset(profs, yamls, {"n_xi": 32, "wall_layer_d": 2.0, "split": RULES, "seed": 0},
                          benchmark_paths=bench)
    assert ds.sizes == {"case": 9, "xi": 32}
    # cut 2 d from each wall: z_lo = 2 d, z_hi = H - 2 d (to the accuracy of the extent)
    np.testing.assert_allclose(ds["z_lo"].values, 2 * D, atol=0.02 * D)
    H = np.array([c["H_d"] for c in sweep_cases()]) * D
    # at the top phi is below its bulk value (dilated shear band): the fixed threshold
    # 0.5 phi_bulk is crossed a little early there (0.06 d here)
    np.testing.assert_allclose(ds["z_hi"].values, H - 2 * D, atol=0.1 * D)
    np.testing.assert_allclose(ds["H_d"].values, H / D - 4, atol=0.1)
    z_xi = ds["z_lo"].values[:, None] + ds["xi"].values[None] * (ds["z_hi"] - ds["z_lo"]).values[:, None]
    np.testing.assert_allclose(ds["z_xi"].values, z_xi, rtol=1e-12)
    # resampled fields equal the law at the grid heights (linear interp of a fine profile)
    c = 0
    p_exact = ds["param_P"].values[c] + RHO_P * (PHI_0 - 0.05) * G * (H[c] - ds["z_xi"].values[c])
    np.testing.assert_allclose(ds["p"].values[c], p_exact, rtol=1e-9)
    np.testing.assert_allclose(ds["p_star"].values, ds["p"].values * D / KN, rtol=1e-12)
    np.testing.assert_allclose(ds["T_star"].values, RHO_P * ds["T"].values / ds["p"].values, rtol=1e-12)
    I = ds["I"].values
    np.testing.assert_allclose(ds["log10_I"].values, np.log10(np.maximum(I, 1e-6)), rtol=1e-12)
    assert np.all(np.isfinite(ds["mu"].values)) and np.all(np.isfinite(ds["phi"].values))
    assert set(ds["flow"].values) == {"couette", "gravity_shear"}
    np.testing.assert_allclose(ds["dem_wall_s"].values, 12.5)
    assert ds["param_mu_top"].dtype == float


def test_T_local_and_T_cell_reach_the_dataset_and_a_missing_one_is_refused(tmp_path, capsys):
    """T_local and T_cell (profiles.nc) reach dataset.nc with their rho_p T / p forms and
    T_cell's cells along case; a case coarse-grained without lateral_cell_d has NaN there,
    and a closure input that is NaN over a whole case is refused with its name."""
    from granflow.closure import train

    profs, yamls = write_sweep(tmp_path)
    with_cells = profs[:-1]  # the last couette point was coarse-grained without T_cell
    for i, path in enumerate(profs):
        ds = xr.load_dataset(path)
        ds["T_local"], ds["T_local_sem"] = 0.8 * ds["T"], 0.8 * ds["T_sem"]
        if path in with_cells:
            ds["T_cell"], ds["T_cell_sem"] = 0.5 * ds["T"], 0.5 * ds["T_sem"]
            ds.attrs.update(lateral_cell_d=2.5, cell_dx=2.5e-3 + 1e-4 * i, cell_dy=2.4e-3)
        ds.to_netcdf(path)
    ds = gd.build_dataset(profs, yamls, {"n_xi": 16, "wall_layer_d": 2.0, "split": RULES, "seed": 0})
    # linear interpolation keeps a constant ratio: T_local_star = 0.8 T_star, T_cell_star = 0.5 T_star
    np.testing.assert_allclose(ds["T_local_star"].values, 0.8 * ds["T_star"].values, rtol=1e-12)
    np.testing.assert_allclose(ds["T_cell_star"].values[:-1], 0.5 * ds["T_star"].values[:-1], rtol=1e-12)
    np.testing.assert_allclose(ds["T_cell_sem"].values[:-1], 0.5 * ds["T_sem"].values[:-1], rtol=1e-12)
    assert np.isnan(ds["T_cell"].values[-1]).all() and np.isnan(ds["T_cell_star"].values[-1]).all()
    np.testing.assert_allclose(ds["cell_dx"].values[:-1], 2.5e-3 + 1e-4 * np.arange(len(profs) - 1))
    np.testing.assert_allclose(ds["cell_dy"].values[:-1], 2.4e-3)
    assert np.isnan(ds["cell_dx"].values[-1]) and np.isnan(ds["cell_dy"].values[-1])
    assert ds["T_cell_star"].attrs["units"] == "1" and ds["cell_dx"].attrs["units"] == "m"
    out = tmp_path / "dataset.nc"
    ds.to_netcdf(out)
    last = str(ds["case_name"].values[-1])
    split = str(ds["split"].values[-1])
    assert split != "excluded"
    inputs = ["p_star", "T_cell_star"]
    rc = train.run(str(out), str(tmp_path / "model"), {"inputs": inputs, "outputs": ["log10_I"]})
    err = capsys.readouterr().err
    assert rc == 2 and "'T_cell_star'" in err and last in err and "lateral_cell_d" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "model" / "metrics.json").exists()


def test_wall_layer_too_thick_is_an_error(tmp_path):
    profs, yamls = write_sweep(tmp_path, cases=sweep_cases()[-1:])
    with pytest.raises(ValueError, match="too thin"):
        gd.build_dataset(profs, yamls, {"n_xi": 16, "wall_layer_d": 9.5, "split": RULES, "seed": 0})


def _cases_for_split(points_per_study):
    cases = []
    for study, vals in points_per_study.items():
        for v in vals:
            cases.append({"case": f"{study}/x~{v}", "study": study, "parameters": {"x": v, "seed": 1}})
    return cases


def test_split_rules_small_sweeps():
    cases = _cases_for_split({"a": [1, 2, 3], "b": [1, 2, 3, 4], "c": [5, 6, 7, 8, 9, 10, 11]})
    s = dict(zip((c["case"] for c in cases), gd.assign_splits(cases, RULES, seed=0)))
    # 3 points: the middle is the only interpolation point; min and max train
    assert s["a/x~2"] == "test_interp" and s["a/x~1"] == s["a/x~3"] == "train"
    # 4 points: one interior -> test_interp, one edge -> test_extrap, two train
    b = [s[f"b/x~{v}"] for v in (1, 2, 3, 4)]
    assert sorted(b) == ["test_extrap", "test_interp", "train", "train"]
    assert b[0] == "test_extrap" or b[3] == "test_extrap"
    assert b[1] == "test_interp" or b[2] == "test_interp"
    # 7 points: interp 1, extrap 1 edge, val 1
    c = [s[f"c/x~{v}"] for v in range(5, 12)]
    assert c.count("test_interp") == 1 and c.count("test_extrap") == 1 and c.count("val") == 1
    assert c.index("test_extrap") in (0, 6) and c.index("test_interp") not in (0, 6)
    # reproducible, and independent of the input order
    again = dict(zip((x["case"] for x in cases[::-1]), gd.assign_splits(cases[::-1], RULES, seed=0)))
    assert again == s


def test_split_keeps_replicas_together_and_every_flow_in_train(tmp_path):
    profs, yamls = write_sweep(tmp_path)
    ds = gd.build_dataset(profs, yamls, {"n_xi": 16, "wall_layer_d": 2.0, "split": RULES, "seed": 3})
    split = ds["split"].values.astype(str)
    names = ds["case_name"].values.astype(str)
    rep = [i for i, n in enumerate(names) if "P~367.9" in n]  # P = 15 rho g d, seeds 1 and 2
    assert len(rep) == 2 and split[rep[0]] == split[rep[1]]
    for flow in ("couette", "gravity_shear"):
        assert np.sum((ds["flow"].values == flow) & (split == "train")) >= 2
    # an edge of the couette sweep goes to test_extrap, an interior point to test_interp
    cou = {float(m): s for m, s, f in zip(ds["param_mu_top"].values, split, ds["flow"].values) if f == "couette"}
    assert "test_extrap" in (cou[0.36], cou[0.48])
    assert "test_interp" in (cou[0.40], cou[0.44])


def test_split_seed_changes_choice_but_not_counts():
    cases = _cases_for_split({"c": list(range(10))})
    outs = [gd.assign_splits(cases, RULES, seed=s) for s in range(6)]
    counts = {tuple(sorted(o)) for o in outs}
    assert len(counts) == 1
    assert len({tuple(o) for o in outs}) > 1


def test_cli_main_writes_netcdf(tmp_path):
    profs, yamls = write_sweep(tmp_path)
    cfg = tmp_path / "dataset.json"
    cfg.write_text(json.dumps({"n_xi": 24, "wall_layer_d": 1.5, "split": {"val_fraction": 0.0}}))
    out = tmp_path / "out" / "dataset.nc"
    runs = []
    for i, p in enumerate(profs):
        runs.append(str(Path(p).parent / "run.yaml"))
        Path(runs[-1]).write_text(yaml.safe_dump({"wall_s": 10.0 + i}))
    assert gd_cli.main([*profs, "--cases", *yamls, "--runs", *runs, "-o", str(out), "--config", str(cfg)]) == 0
    ds = xr.load_dataset(out)
    np.testing.assert_allclose(ds["dem_wall_s"].values, 10.0 + np.arange(len(profs)))
    assert ds.sizes["xi"] == 24 and ds.attrs["wall_layer_d"] == 1.5
    assert "val" not in set(ds["split"].values.astype(str))
    with pytest.raises(ValueError, match="unknown dataset config"):
        cfg.write_text(json.dumps({"nxi": 3}))
        gd.load_config(str(cfg))
    # the dataset rule's path: the same settings as a dict, straight to run(), no file
    # between them: the same dataset, value for value
    direct = tmp_path / "direct.nc"
    settings = {"n_xi": 24, "wall_layer_d": 1.5, "split": {"val_fraction": 0.0}}
    assert gd.run(profs, yamls, str(direct), settings, runs=runs) == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".json") == ["dataset.json"]
    same = xr.load_dataset(direct)
    assert same.attrs.pop("history") != ""  # a time stamp: the one attribute that differs
    xr.testing.assert_identical(same, ds.drop_attrs(deep=False).assign_attrs(
        {k: v for k, v in ds.attrs.items() if k != "history"}))
    assert gd.run(profs, yamls, str(tmp_path / "bad.nc"), {"nxi": 3}) == 2
    assert not (tmp_path / "bad.nc").exists()


def test_arrested_case_is_excluded_before_the_split(tmp_path, capsys):
    # a couette point whose grains stopped (I ~ 1e-9): a static mu with no flow, which a
    # steady-flow closure must not learn; it must also not take a test slot
    profs, yamls = write_sweep(tmp_path)
    stopped = [p for p in profs if "couette" in p and "mu~0.48" in p][0]
    with xr.open_dataset(stopped) as ds:
        ds = ds.load()
    ds["I"] = ds["I"] * 1e-8
    ds["gamma_dot"] = ds["gamma_dot"] * 1e-8
    ds.to_netcdf(stopped)
    out = tmp_path / "dataset.nc"
    assert gd_cli.main([*profs, "--cases", *yamls, "-o", str(out)]) == 0
    err = capsys.readouterr().err
    ds = xr.load_dataset(out)
    names = list(ds["case_name"].values.astype(str))
    split = dict(zip(names, ds["split"].values.astype(str)))
    name = [n for n in names if n.startswith("couette") and "mu~0.48" in n][0]
    assert split[name] == "excluded" and int(ds["arrested"].values[names.index(name)]) == 1
    assert f"WARNING: dataset: case {name} is arrested" in err
    assert err.count("WARNING") == 1
    assert ds["max_I"].values[names.index(name)] < 1e-8
    # the three flowing couette points split as a 3-point sweep: the middle one is test_interp
    cou = {float(m): s for m, s, f in zip(ds["param_mu_top"].values, ds["split"].values.astype(str),
                                          ds["flow"].values) if f == "couette"}
    assert cou == {0.36: "train", 0.40: "test_interp", 0.44: "train", 0.48: "excluded"}
    # arrested_I = 0 keeps every case
    keep = gd.build_dataset(profs, yamls, {"n_xi": 16, "wall_layer_d": 2.0, "split": RULES,
                                            "seed": 0, "arrested_I": 0.0})
    assert "excluded" not in set(keep["split"].values.astype(str))


def _thermo(n_prep: int, n_run: int, drift: float, seed: int):
    """thermo.parquet-like table: AR(1) noise (phi 0.5, g = 3) on ke and vx, `drift` x mean over
    the sampling window (the last 40 % of the steady + sample rows)."""
    import pandas as pd

    rng = np.random.default_rng(seed)
    n = n_prep + n_run
    e = rng.normal(size=(2, n))
    x = np.zeros((2, n))
    for i in range(1, n):
        x[:, i] = 0.5 * x[:, i - 1] + e[:, i]
    n_sample = int(0.4 * n_run)
    ramp = np.r_[np.zeros(n - n_sample), np.linspace(0, 1, n_sample)]
    phase = ["prepare"] * n_prep + ["steady"] * (n_run - n_sample) + ["sample"] * n_sample
    return pd.DataFrame({"step": np.arange(n) * 500, "time": np.arange(n) * 5e-3,
                         "ke_flow": 1e-4 * (1 + 0.05 * x[0]) * (1 + drift * ramp),
                         "vx_flow": 0.05 * (1 + 0.05 * x[1]), "vx_plate": 0.2,
                         "z_plate": 0.02, "phase": phase})


def test_unsteady_case_is_excluded_with_its_reason(tmp_path, capsys):
    # the steady verdict comes from each case folder's thermo.parquet: a couette point whose
    # ke grows by 30 % over its sampling window (~9 SEM) is excluded, the others are kept
    profs, yamls = write_sweep(tmp_path)
    for y in yamls:
        drifting = "couette" in y and "mu~0.4_" in y
        seed = zlib.crc32(str(Path(y).relative_to(tmp_path)).encode())
        _thermo(20, 375, 0.3 if drifting else 0.0, seed=seed).to_parquet(Path(y).parent / "thermo.parquet")
    out = tmp_path / "dataset.nc"
    assert gd_cli.main([*profs, "--cases", *yamls, "-o", str(out)]) == 0
    err = capsys.readouterr().err
    ds = xr.load_dataset(out)
    names = list(ds["case_name"].values.astype(str))
    verdict = dict(zip(names, ds["steady_verdict"].values.astype(str)))
    split = dict(zip(names, ds["split"].values.astype(str)))
    bad = [n for n in names if n.startswith("couette") and "mu~0.4_" in n][0]
    assert verdict[bad] == "unsteady" and split[bad] == "excluded"
    assert f"WARNING: dataset: case {bad} is unsteady (ke_flow drifts +" in err
    # a 2-sigma test on 2 series passes a stationary case ~90 % of the time: of the 8
    # stationary cases about 1 is a false alarm; what is excluded is exactly what is not steady
    false_alarms = [n for n, v in verdict.items() if n != bad and v != "steady"]
    assert len(false_alarms) <= 2, verdict
    assert all((split[n] == "excluded") == (verdict[n] != "steady") for n in names)
    assert err.count("is unsteady") == 1 + len(false_alarms)
    i = names.index(bad)
    # AR(1) phi = 0.5: g = 3 samples; 150 sampling rows -> n_eff ~ 50 (the estimate of one
    # 150-row window spreads over 1.9-6, 5-95 %; g is the larger of two series' estimates)
    g = ds["statistical_inefficiency"].values
    assert np.all((g > 1.5) & (g < 10)), g
    assert 2.5 < np.median(g) < 5, g
    np.testing.assert_allclose(ds["n_eff"].values, 150 / g)
    assert ds["tau_int_s"].values[i] == pytest.approx(g[i] * 5e-3)
    ok = ds["time_to_steady_s"].values[[verdict[n] == "steady" for n in names]]
    assert np.all((ok >= 0) & (ok <= 225 * 5e-3))
    keep = gd.build_dataset(profs, yamls, {"n_xi": 16, "wall_layer_d": 2.0, "split": RULES,
                                            "seed": 0, "exclude_unsteady": False})
    assert "excluded" not in set(keep["split"].values.astype(str))
