"""The steady continuum solver against physics and independent computations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import xarray as xr

from granflow import rheology as rh
from granflow.errors import InputError
from granflow.solver import (
    FlowSpec,
    LocalClosure,
    NGFClosure,
    NoSteadySolution,
    PhiLaw,
    WallLaw,
    solve,
    solve_profile,
)
from granflow.solver.closures import solve_fluidity

D, RHO, G = 1.0e-3, 2500.0, 9.81
C = 0.95  # normal-stress ratio p / (-sigma_zz)


def spec(flow, **kw):
    base = {"name": f"{flow}/test", "flow": flow, "d": D, "d_mean": D, "rho_p": RHO, "g": G, "h_s": 10 * D}
    base.update(kw)
    return FlowSpec(**base)


PHI = PhiLaw(0.6, 0.3)
NO_SLIP = WallLaw()


def linear(phi=PHI, wall=NO_SLIP, **kw):
    return LocalClosure(law="linear", mu_s=0.36, b=0.8, phi_law=phi, wall=wall, normal_ratio=C, **kw)


def test_couette_local_linear_law_is_uniform_shear_with_navier_slip():
    """Uniform stress: uniform I, vx linear; V = gamma_dot (H + 2 l d); tau from V."""
    ell = 0.7
    sp = spec("couette", g=0.0, V=0.2, P=150.0, h_s=8 * D)
    cl = linear(wall=WallLaw(slip_coef={"lattice": ell, "amorphous": 0.0}))
    out = solve_profile(sp, cl, tol=1e-13)
    # the scalar problem by hand: I = gamma_dot d / sqrt(p/rho), phi(I), H = h_s/phi
    p = C * 150.0
    H = 8 * D / 0.6
    for _ in range(200):
        gd = 0.2 / (H + 2 * ell * D)
        I = gd * D / math.sqrt(p / RHO)
        H = 8 * D / (0.6 - 0.3 * I)
    assert out["H"] == pytest.approx(H, rel=1e-10)
    assert np.allclose(out["gamma_dot"], gd, rtol=1e-8)
    assert np.allclose(out["vx"], ell * D * gd + gd * out["z"], rtol=1e-8, atol=1e-12)
    assert np.allclose(out["tau"], p * (0.36 + 0.8 * I), rtol=1e-8)
    assert out["vx"][-1] + ell * D * gd == pytest.approx(0.2, rel=1e-9)


@pytest.mark.parametrize("law", ["linear", "jop"])
def test_chute_local_law_gives_bagnold_profile(law):
    """mu = tan(theta) everywhere: I uniform, p = c rho g cos(theta) phi (H - z), so with a
    constant phi vx = (2/3)(I/d) sqrt(c g cos(theta) phi) (H^1.5 - (H - z)^1.5)."""
    theta = 24.0
    phi = PhiLaw(0.58, 0.0)  # constant phi: the analytic profile
    if law == "linear":
        cl = linear(phi=phi)
    else:
        cl = LocalClosure(law="jop", mu_s=0.36, mu_2=0.62, I_0=0.3, phi_law=phi, normal_ratio=C)
    sp = spec("chute", theta=theta, h_s=12 * D)
    out = solve_profile(sp, cl, dz_d=0.05)
    mu = math.tan(math.radians(theta)) / C
    I = float(cl.inertial(mu))
    H = 12 * D / 0.58
    z = out["z"]
    u = 2 / 3 * I / D * math.sqrt(C * G * math.cos(math.radians(theta)) * 0.58) * (H ** 1.5 - (H - z) ** 1.5)
    assert out["H"] == pytest.approx(H, rel=1e-12)
    assert np.allclose(out["I"], I, rtol=1e-9)
    # trapezoid error of the sqrt singularity at the surface, O(h^1.5): 2e-4 of the surface speed
    assert np.max(np.abs(out["vx"] - u)) < 2e-4 * u[-1]


def test_ngf_constant_mu_decays_with_length_xi():
    """-A^2 d^2 g'' + k g = 0 (mu < mu_s constant, g_loc = 0), g(0) = 1, zero flux at H:
    g = cosh((H - z)/xi) / cosh(H/xi), xi = A d / sqrt(mu_s - mu)."""
    A, mu_s, mu = 0.5, 0.38, 0.30
    xi = A * D / math.sqrt(mu_s - mu)
    H = 20 * D
    z = np.linspace(0, H, 801)
    cl = NGFClosure(mu_s=mu_s, b=0.8, A=A, phi_law=PhiLaw(0.6, 0.0))
    k = np.full(z.size, mu_s - mu)
    g = solve_fluidity(z[1] - z[0], (A * D) ** 2, k, np.zeros_like(z), ("value", 1.0), ("flux", None))
    exact = np.cosh((H - z) / xi) / np.cosh(H / xi)
    assert np.max(np.abs(g - exact)) < 1e-4
    # decay length of ln g over the first 5 xi: xi to 0.5 %
    sel = z < 5 * xi
    slope = np.polyfit(z[sel], np.log(g[sel]), 1)[0]
    assert -1 / slope == pytest.approx(xi, rel=5e-3)
    # the closure's own solve: mu > mu_s uniform with zero-flux walls is the local law
    p = np.full(z.size, 100.0)
    gl = cl.fluidity(z, np.full(z.size, 0.45), p, np.full(z.size, 0.6), spec("couette"),
                     ("lattice", "lattice"))
    assert np.allclose(gl, rh.g_loc(0.45, 100.0, mu_s, 0.8, D, RHO), rtol=1e-10)


@pytest.mark.parametrize("closure", ["local", "ngf"])
def test_gravity_shear_pressure_integrates_the_weight(closure):
    """-sigma_zz(z) = P + rho_p g int_z^H phi: at the base P + rho_p g h_s (all the
    grains' weight), and d sigma_zz/dz = rho_p g phi."""
    sp = spec("gravity_shear", V=0.15, P=100.0, h_s=11 * D)
    cl = linear() if closure == "local" else NGFClosure(mu_s=0.36, b=0.8, A=0.45,
                                                        phi_law=PhiLaw(0.6, 0.3), normal_ratio=C)
    ds = solve(sp, cl)
    szz = -ds["sigma_zz"].values
    assert szz[-1] == pytest.approx(100.0, rel=1e-12)
    assert szz[0] == pytest.approx(100.0 + RHO * G * 11 * D, rel=1e-9)
    dz = np.gradient(ds["sigma_zz"].values, ds["z"].values)
    inner = slice(2, -2)
    assert np.allclose(dz[inner], RHO * G * ds["phi"].values[inner], rtol=2e-3)
    assert np.allclose(ds["p"].values, C * szz, rtol=1e-12)
    assert np.ptp(ds["tau"].values) == 0.0  # tau uniform
    assert ds.attrs["V_residual"] == pytest.approx(0.0, abs=1e-9)
    assert ds["phi"].attrs["units"] == "1" and ds["z"].attrs["standard_name"] == "height"


@pytest.mark.parametrize("closure", ["local", "ngf"])
def test_vertical_chute_is_symmetric_with_zero_stress_mid_channel(closure):
    """p = P, sigma_xz = rho_p g int_z^{W/2} phi: zero at mid-channel, antisymmetric; each
    wall carries half the weight, rho_p g h_s / 2; vx symmetric, fastest in the middle."""
    sp = spec("vertical_chute", P=400.0, h_s=14 * D)
    wall = WallLaw(slip_coef={"lattice": 0.0, "amorphous": 0.5})
    cl = (linear(wall=wall) if closure == "local" else
          NGFClosure(mu_s=0.36, b=0.8, A=0.45, phi_law=PhiLaw(0.6, 0.3), wall=wall, normal_ratio=C))
    out = solve_profile(sp, cl)
    n = out["z"].size
    sxz = out["sigma_xz"]
    assert abs(sxz[n // 2]) <= 1e-12 * abs(sxz[0])
    assert np.allclose(sxz, -sxz[::-1], rtol=1e-9, atol=1e-12 * abs(sxz[0]))
    assert sxz[0] == pytest.approx(RHO * G * 14 * D / 2, rel=1e-9)
    assert np.allclose(out["vx"], out["vx"][::-1], rtol=1e-9, atol=1e-12)
    assert out["vx"][n // 2] >= out["vx"].max() * (1 - 1e-12) and 0 < out["vx"][0] < out["vx"][n // 2]
    assert np.allclose(out["p"], C * 400.0)


def test_no_steady_solution_names_the_case_and_the_residual():
    sp = spec("gravity_shear", V=0.2, P=100.0)
    with pytest.raises(NoSteadySolution, match=r"case gravity_shear/test: .*residual"):
        solve_profile(sp, linear(), max_iter=1)
    steep = spec("chute", theta=40.0)
    jop = LocalClosure(law="jop", mu_s=0.36, mu_2=0.62, I_0=0.3, phi_law=PhiLaw(0.6, 0.3))
    with pytest.raises(InputError, match=r"case chute/test: tan\(theta\) .* above mu_max.*residual"):
        solve_profile(steep, jop)


def test_solve_cli_writes_profiles_and_refuses_bad_input(tmp_path, capsys):
    """granflow solve on a case.yaml of the default config with a closures.json."""
    from granflow.cli.solve import main
    from granflow.config import sweep
    case = next(c for c in sweep.expand(sweep.resolve(sweep.settings.default_config_path()))
                if c.flow == "gravity_shear")
    path = tmp_path / "case.yaml"
    case.simulation().to_yaml(path)
    cl = NGFClosure(mu_s=0.36, b=0.8, A=0.45, phi_law=PhiLaw(0.6, 0.3), normal_ratio=C,
                    wall=WallLaw(slip_coef={"lattice": 1.0, "amorphous": 1.0}))
    (tmp_path / "closures.json").write_text(json.dumps({"closures": {"ngf": cl.params()}}))
    out = tmp_path / "out"
    assert main([str(path), "--closures", str(tmp_path / "closures.json"), "-o", str(out)]) == 0
    ds = xr.open_dataset(out / (case.name.replace("/", "__") + ".nc"))
    spec_ = FlowSpec.from_case(case)
    assert -float(ds["sigma_zz"].values[0]) == pytest.approx(
        case.parameters["P"] + RHO * case.parameters["g"] * spec_.h_s, rel=1e-9)
    assert ds.attrs["Conventions"] == "CF-1.11" and ds.attrs["case"] == case.name
    assert main([str(path), "--closures", str(tmp_path / "closures.json"), "--closure", "nope",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("granflow solve: closure 'nope'")


# ----------------------------------------------------------------------------- learned closure
def _synthetic_case(flow="gravity_shear"):
    """A case whose 'DEM' profile is the solver's own with NGF at another A (40 points)."""
    from types import SimpleNamespace
    sp = (spec("gravity_shear", V=0.15, P=100.0, h_s=11 * D) if flow == "gravity_shear"
          else spec("chute", theta=24.0, h_s=10 * D))
    wall = WallLaw(slip_coef={"lattice": 1.0, "amorphous": 1.0})
    truth = solve_profile(sp, NGFClosure(mu_s=0.36, b=0.8, A=0.7, phi_law=PhiLaw(0.6, 0.3),
                                         wall=wall, normal_ratio=C))
    s = np.linspace(0.01, 0.99, 40)
    zs = truth["z"] / truth["z"][-1]
    dem = {"s": s, "vx": np.interp(s, zs, truth["vx"]), "I": np.interp(s, zs, truth["I"]),
           "I_sem": np.full(40, 1e-5), "vx_sem": np.full(40, 1e-4), "phi": np.interp(s, zs, truth["phi"]),
           "z": s * truth["z"][-1], "H": truth["z"][-1],
           "U": sp.V if flow == "gravity_shear" else float(truth["vx"][-1])}
    base = NGFClosure(mu_s=0.36, b=0.8, A=0.45, phi_law=PhiLaw(0.6, 0.3), wall=wall, normal_ratio=C)
    return SimpleNamespace(name=sp.name, spec=sp, dem=dem), base


def _randomise(model, scale=0.1, seed=1):
    """Perturb every weight (seeded; the model's own initialisation is seeded as well)."""
    import torch
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))


def test_learned_closure_starts_as_ngf_and_its_torch_solve_matches_the_solver():
    import torch

    from granflow.solver import evaluate, learned
    for flow in ("gravity_shear", "chute"):
        c, base = _synthetic_case(flow)
        torch.manual_seed(0)
        lc = learned.LearnedClosure(base, learned.CorrectionFNO())
        a, b = solve_profile(c.spec, lc), solve_profile(c.spec, base)
        assert np.array_equal(a["vx"], b["vx"])  # zero last layer: exactly NGF
        _randomise(lc.model)
        lc._np = None
        with torch.no_grad():
            ta = lc.model(*(torch.as_tensor(v) for v in (a["mu"], a["phi"], a["z"] / D)))
        na = learned.numpy_forward(learned.numpy_weights(lc.model), a["mu"], a["phi"], a["z"] / D)
        assert np.allclose(ta[0].numpy(), na[0], atol=1e-12) and np.allclose(ta[1].numpy(), na[1], atol=1e-12)
        prof = solve_profile(c.spec, lc)
        ref = evaluate.loss(evaluate.compare(prof, c.dem, D))
        # torch: dense solve and an interpolation matrix, against scipy's banded solve and np.interp
        assert float(learned.case_loss(c, lc, prof).detach()) == pytest.approx(ref, rel=1e-7)
        assert np.all(prof["g"] >= 0)
        fa, fg = lc.factors(prof["z"], prof["mu"], prof["phi"], c.spec)
        lim = math.exp(learned.FACTOR_LOG_MAX)
        assert fa.min() >= 1 / lim - 1e-12 and fa.max() <= lim + 1e-12 and fg.min() >= 1 / lim - 1e-12


def test_learned_gradient_through_the_plate_stress_matches_finite_differences():
    """The implicit step on tau: d loss / d theta of the torch graph equals the derivative of
    the fully re-solved loss (tau found again by the root find)."""
    import torch

    from granflow.solver import evaluate, learned
    c, base = _synthetic_case("gravity_shear")
    torch.manual_seed(0)
    lc = learned.LearnedClosure(base, learned.CorrectionFNO())
    _randomise(lc.model, 0.2)
    lc.model.out.bias.data[:] = torch.tensor([0.2, -0.1], dtype=torch.float64)
    lc._np = None
    lc.model.zero_grad()
    learned.case_loss(c, lc).backward()
    grad = lc.model.out.bias.grad.clone()

    def full(eps, j):
        with torch.no_grad():
            lc.model.out.bias.data[j] += eps
        lc._np = None
        v = evaluate.loss(evaluate.compare(solve_profile(c.spec, lc, tol=1e-13), c.dem, D))
        with torch.no_grad():
            lc.model.out.bias.data[j] -= eps
        lc._np = None
        return v

    for j in range(2):
        fd = (full(1e-5, j) - full(-1e-5, j)) / 2e-5
        # phi and p are held within a step: their share of the derivative is the tolerance
        assert float(grad[j]) == pytest.approx(fd, rel=0.03)


def test_learned_closure_round_trips_through_its_file(tmp_path):
    import torch

    from granflow.solver import learned
    c, base = _synthetic_case("chute")
    torch.manual_seed(0)
    lc = learned.LearnedClosure(base, learned.CorrectionFNO())
    _randomise(lc.model)
    learned.save(lc, tmp_path / "m.pt")
    back = learned.load(tmp_path / "m.pt")
    assert np.array_equal(solve_profile(c.spec, back)["vx"], solve_profile(c.spec, lc)["vx"])
    (tmp_path / "bad.pt").write_bytes(b"not a model")
    with pytest.raises(InputError, match="bad.pt: not a learned solver closure"):
        learned.load(tmp_path / "bad.pt")


def test_local_law_fit_flags_an_unconstrained_jop_law_and_recovers_a_constrained_one():
    """Synthetic mu(I) points of a known Jop law (noise 0.002): over couette's narrow range of
    I the three-parameter fit is flagged unconstrained and mu_2 - mu_s is fixed; over a wide
    range all three are recovered."""
    from granflow.solver.fit import JOP_DMU, fit_local_laws
    rng = np.random.default_rng(0)
    law = {"mu_s": 0.36, "mu_2": 0.36 + JOP_DMU, "I_0": 0.2}
    for lo, hi, constrained in ((0.005, 0.03, False), (0.005, 1.5, True)):
        I = np.exp(rng.uniform(np.log(lo), np.log(hi), (4, 40)))
        mu = rh.mu_of_I(I, **law) + rng.normal(0, 0.002, I.shape)
        out = fit_local_laws(np.ones(4, bool), np.array(["couette"] * 4),
                             {"mu": mu, "I": I})
        assert out["jop_free"]["unconstrained"] is (not constrained)
        assert out["jop"]["mu_s"] == pytest.approx(0.36, abs=0.005)
        assert out["jop"]["I_0"] == pytest.approx(0.2, rel=0.15)
        if not constrained:
            assert out["jop"]["mu_2"] - out["jop"]["mu_s"] == pytest.approx(JOP_DMU, abs=1e-12)


def test_flow_spec_mean_diameter_and_solid_height_from_the_record():
    """d_mean is the mass-weighted mean diameter (sum d^4 / sum d^3, as profiles.nc's d_mean):
    against a direct average over sampled grains; h_s = n v_mean / (lx ly)."""
    from types import SimpleNamespace
    geo = {"n_flow": 1000, "lx": 0.01, "ly": 0.008}
    poly = SimpleNamespace(name="chute/x", flow="chute", derived={"geometry": geo},
                           parameters={"d": D, "rho_p": RHO, "g": G, "theta": 24.0, "polydispersity": 0.2})
    sp = FlowSpec.from_case(poly)
    d = D * (1 + 0.2 * np.linspace(-1, 1, 200001))
    assert sp.d_mean == pytest.approx(np.sum(d ** 4) / np.sum(d ** 3), rel=1e-6)
    assert sp.h_s == pytest.approx(1000 * np.mean(np.pi * d ** 3 / 6) / (0.01 * 0.008), rel=1e-6)
    bi = SimpleNamespace(name="bidisperse/x", flow="bidisperse_shear", derived={"geometry": geo},
                         parameters={"d": D, "rho_p": RHO, "g": G, "V": 0.2, "P": 100.0, "size_ratio": 1.5,
                                         "fraction_large": 0.25})
    sp = FlowSpec.from_case(bi)
    dd = np.r_[np.full(750, D), np.full(250, 1.5 * D)]
    assert sp.d_mean == pytest.approx(np.sum(dd ** 4) / np.sum(dd ** 3), rel=1e-12)
    bad = SimpleNamespace(name="couette/x", flow="couette", derived={},
                          parameters={"d": D, "rho_p": RHO, "P": 100.0, "h_d": 10})
    with pytest.raises(InputError, match=r"case couette/x: parameters.V = None"):
        FlowSpec.from_case(bad)


def test_ensemble_interval_covers_its_nominal_share_of_points_drawn_from_its_own_law():
    """Members f - a, f, f + a (spread a, ddof 1) and DEM points drawn from
    N(f, a^2 + sem^2): the 90 % interval must cover 90 % of them (binomial sd 0.002 for
    20000 points); without the members' spread it covers 2 Phi(1.645 sem / sigma) - 1."""
    from scipy.stats import norm

    from granflow.solver import evaluate

    rng = np.random.default_rng(3)
    z = np.linspace(0.0, 1.0, 201)
    f = 0.2 + 0.8 * z ** 2
    a, sem, n = 0.03, 0.04, 20000
    members = [{"z": z, "vx": f + k * a, "I": np.full(z.size, 0.01), "phi": np.full(z.size, 0.58)}
               for k in (-1, 0, 1)]
    s = rng.uniform(0, 1, n)
    dem = {"s": s, "vx": np.interp(s, z, f) + rng.normal(0, math.hypot(a, sem), n),
           "vx_sem": np.full(n, sem), "I": np.full(n, 0.01), "I_sem": np.full(n, 1e-4)}
    pts = evaluate.ensemble_points(members, dem, interval=0.9)
    assert pts["vx"]["spread"] == pytest.approx(np.full(n, a), rel=1e-9)
    cov = evaluate.coverage([pts])
    assert cov["vx"]["coverage"] == pytest.approx(0.90, abs=0.01)
    assert cov["log10_I"]["coverage"] == 1.0   # the DEM's I is the members' own
    alone = evaluate.coverage([evaluate.ensemble_points(members[1:2], dem, interval=0.9)])
    expect = 2 * norm.cdf(1.6449 * sem / math.hypot(a, sem)) - 1
    assert alone["vx"]["coverage"] == pytest.approx(expect, abs=0.01)


def test_bootstrap_over_cases_matches_scipy_percentile_bootstrap():
    """Cases of equal size: the pooled vx RMSE is sqrt(mean rmse_i^2), whose percentile
    interval scipy.stats.bootstrap computes independently (Monte Carlo: 0.01 of a spread
    of 0.3)."""
    from scipy.stats import bootstrap

    from granflow.solver import evaluate

    rmse = np.random.default_rng(5).uniform(0.01, 0.3, 12)
    rows = [{"case": f"c{i}", "vx_rmse_U": r, "vx_max_U": 2 * r, "n_points": 20, "noise_vx_U": 0.01,
             "n_creeping": 0, "n_flowing": 20, "rmse_log10_I_creeping": None, "noise_log10_I_creeping": None,
             "rmse_log10_I_flowing": r, "noise_log10_I_flowing": 0.01, "phi_rmse": 0.01, "H_err_d": 0.0}
            for i, r in enumerate(rmse)]
    ci = evaluate.bootstrap_pooled(rows, n=4000, seed=1)
    ref = bootstrap((rmse,), lambda x, axis=-1: np.sqrt(np.mean(x ** 2, axis=axis)), n_resamples=4000,
                    method="percentile", confidence_level=0.95, random_state=2).confidence_interval
    assert ci["vx_rmse_U"] == pytest.approx([ref.low, ref.high], abs=0.01)
    assert ci["rmse_log10_I_creeping"] is None
    assert evaluate.bootstrap_pooled(rows[:1], n=200)["vx_rmse_U"] == pytest.approx([rmse[0]] * 2)
