"""Nonlocal granular fluidity and the shared rheology vocabulary, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from granflow import rheology as rh
from granflow.closure import ngf

D, RHO, MU_S, B = 1e-3, 2500.0, 0.367, 0.543


def test_jop_constants_and_inverses():
    assert rh.JOP_2006["mu_s"] == pytest.approx(0.3819, abs=1e-4)
    assert rh.JOP_2006["mu_2"] == pytest.approx(0.6435, abs=1e-4)
    I = np.logspace(-4, 0, 30)
    np.testing.assert_allclose(rh.I_of_mu(rh.mu_of_I(I, **rh.JOP_2006), **rh.JOP_2006), I, rtol=1e-10)
    np.testing.assert_allclose(rh.I_linear(rh.mu_linear(I, MU_S, B), MU_S, B), I, rtol=1e-12)
    assert rh.I_linear(0.2, MU_S, B) == 0.0 and rh.I_of_mu(0.2, **rh.JOP_2006) == 0.0
    # g_loc is the linear law in fluidity form: back to I it is (mu - mu_s) / b
    mu, p = np.array([0.4, 0.45, 0.3]), np.array([50.0, 120.0, 80.0])
    I_loc = rh.I_of_fluidity(rh.g_loc(mu, p, MU_S, B, D, RHO), mu, p, D, RHO)
    np.testing.assert_allclose(I_loc, [(0.4 - MU_S) / B, (0.45 - MU_S) / B, 0.0], rtol=1e-12)
    # g = gamma_dot / mu with gamma_dot = I sqrt(p/rho)/d
    assert rh.fluidity_of_I(0.01, 0.4, 100.0, D, RHO) == pytest.approx(
        0.01 * math.sqrt(100.0 / RHO) / D / 0.4, rel=1e-12)


def test_chute_relaxation_time_is_that_of_the_momentum_balance():
    """A bed 0.1 % off its steady mean speed, integrated through dU/dt = g (sin theta -
    cos theta mu(I)) with I proportional to U (RK4, 4000 steps over 4 T), decays as
    exp(-t/T) with chute_relaxation_time's T to 0.2 %; angles outside the law refuse."""
    law, g = rh.CHUTE_START, 9.81
    for theta, U in ((22, 0.221), (25, 0.621)):
        T = rh.chute_relaxation_time(theta, U, **law, g=g)
        I_ss = float(rh.I_of_mu(math.tan(math.radians(theta)), **law))
        s, c = math.sin(math.radians(theta)), math.cos(math.radians(theta))

        def rate(u):
            return g * (s - c * float(rh.mu_of_I(I_ss * u / U, **law)))

        u, h, n = U * 1.001, 4 * T / 4000, 4000
        for _ in range(n):
            k1 = rate(u)
            k2 = rate(u + h * k1 / 2)
            k3 = rate(u + h * k2 / 2)
            k4 = rate(u + h * k3)
            u += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        T_ode = 4 * T / math.log(1e-3 * U / (u - U))
        assert T_ode == pytest.approx(T, rel=2e-3), theta
    assert 0.5 < rh.chute_relaxation_time(22, 0.221, **law) < 0.6  # ~0.53 s at 22 deg
    with pytest.raises(ValueError, match="outside"):
        rh.chute_relaxation_time(18, 0.1, **law)


def test_creep_is_the_analytic_exponential():
    """Constant mu < mu_s, g_loc = 0: g = g_w exp(-z/xi), xi = A d / sqrt(mu_s - mu)."""
    A, mu0 = 0.45, 0.30
    xi = A * D / math.sqrt(MU_S - mu0)
    z = np.linspace(0.0, 8 * xi, 801)
    g = ngf.solve_fluidity(z, np.full(z.size, mu0), np.full(z.size, 100.0), mu_s=MU_S, b=B, A=A,
                           d=D, rho_p=RHO, bc_lo=("value", 2.0), bc_hi=("value", 2.0 * math.exp(-8)))
    np.testing.assert_allclose(g, 2.0 * np.exp(-z / xi), rtol=2e-4, atol=1e-9)
    # fitted decay length of the log: xi to 1e-4
    slope = np.polyfit(z[:600], np.log(g[:600]), 1)[0]
    assert -1 / slope == pytest.approx(xi, rel=1e-4)


def test_flowing_layer_relaxes_to_g_loc_with_zero_flux_end():
    """Constant mu > mu_s and p: g = gl + (g0 - gl) cosh((L - z)/xi) / cosh(L/xi)."""
    A, mu0, p0 = 0.4, 0.42, 60.0
    xi = A * D / math.sqrt(mu0 - MU_S)
    L = 5 * xi
    z = np.linspace(0.0, L, 1001)
    gl = float(rh.g_loc(mu0, p0, MU_S, B, D, RHO))
    g = ngf.solve_fluidity(z, np.full(z.size, mu0), np.full(z.size, p0), mu_s=MU_S, b=B, A=A, d=D,
                           rho_p=RHO, bc_lo=("value", 3 * gl), bc_hi=("flux", 0.0))
    exact = gl + 2 * gl * np.cosh((L - z) / xi) / math.cosh(L / xi)
    np.testing.assert_allclose(g, exact, rtol=1e-4)


def _manufactured(n):
    """-c2 g'' + k g = rhs on a non-uniform grid, g* = exp(sin 2z), both kinds of end."""
    s = np.linspace(0, 1, n)
    z = 2.0 * s ** 1.5  # non-uniform
    c2 = 0.3
    g = np.exp(np.sin(2 * z))
    g2 = np.exp(np.sin(2 * z)) * (4 * np.cos(2 * z) ** 2 - 4 * np.sin(2 * z))
    k = 1 + z ** 2
    got = ngf.solve_linear(z, k, -c2 * g2 + k * g, c2, ("value", g[0]), ("value", g[-1]))
    return float(np.max(np.abs(got - g)))


def test_manufactured_solution_converges_at_second_order():
    e1, e2, e3 = _manufactured(101), _manufactured(201), _manufactured(401)
    assert e3 < 1e-4
    assert math.log2(e1 / e2) == pytest.approx(2.0, abs=0.25)
    assert math.log2(e2 / e3) == pytest.approx(2.0, abs=0.25)


@pytest.mark.parametrize("driven_at_base", [False, True])
def test_velocity_closure_recovers_the_wall_fluidity(driven_at_base):
    """Constant mu < mu_s, zero flux at the far end: g = s cosh(z'/xi)/cosh(L/xi) (z' from
    the far end), so int mu g dz = mu s xi tanh(L/xi); dv from a known s gives back s."""
    A, mu0, p0 = 0.5, 0.33, 80.0
    xi = A * D / math.sqrt(MU_S - mu0)
    L = 6 * xi
    z = np.linspace(0.0, L, 1201)
    s = 40.0  # 1/s
    dv = mu0 * s * xi * math.tanh(L / xi)
    I = ngf.predict_I(z, np.full(z.size, mu0), np.full(z.size, p0), mu_s=MU_S, b=B, A=A, d=D,
                      rho_p=RHO, closure="velocity", dv=dv, driven_at_base=driven_at_base)
    g = rh.fluidity_of_I(I, mu0, p0, D, RHO)
    zf = (L - z) if driven_at_base else z
    np.testing.assert_allclose(g, s * np.cosh(zf / xi) / math.cosh(L / xi), rtol=2e-4)
    # the given end values are reproduced by the bc closure
    Ib = ngf.predict_I(z, np.full(z.size, mu0), np.full(z.size, p0), mu_s=MU_S, b=B, A=A, d=D,
                       rho_p=RHO, closure="bc", I_ends=(I[0], I[-1]))
    assert Ib[0] == pytest.approx(I[0], rel=1e-10) and Ib[-1] == pytest.approx(I[-1], rel=1e-10)


def test_fit_A_recovers_the_generating_amplitude():
    """Profiles made by the bc closure with A = 0.4: fit_A on log10 I finds 0.4."""
    rng = np.random.default_rng(0)
    cases = []
    for _ in range(4):
        z = np.linspace(0, 20 * D, 32)
        mu = 0.25 + 0.2 * (z / z[-1]) ** 2 + 0.01 * rng.standard_normal(32)
        p = 100.0 * (1.3 - z / z[-1])
        cases.append({"z": z, "mu": mu, "p": p, "d": D, "rho_p": RHO, "dv": np.nan,
                      "I_ends": (1e-4, float(rng.uniform(0.05, 0.2))), "driven_at_base": False})
    I = ngf.predict_cases(cases, mu_s=MU_S, b=B, A=0.4, closure="bc")
    y = ngf.log10_clipped(I, 1e-9)
    fit = ngf.fit_A(cases, y, mu_s=MU_S, b=B, closure="bc", I_floor=1e-9)
    assert fit["A"] == pytest.approx(0.4, rel=1e-3) and fit["train_rel_l2"] < 1e-4
