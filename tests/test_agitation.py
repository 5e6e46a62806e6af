"""granflow.analysis.agitation: the granular temperature about cell means at a lateral scale."""

import numpy as np
import pandas as pd
import pytest

from granflow.analysis.agitation import LateralAgitation

L = (4.0, 2.0)
ORIGIN = (-1.0, 0.5)
EDGES = np.array([0.0, 1.0, 2.0])


def _grains(rng, n=4000):
    x = ORIGIN[0] + rng.uniform(0, L[0], n)
    y = ORIGIN[1] + rng.uniform(0, L[1], n)
    z = rng.uniform(-0.2, 2.2, n)  # some outside the slabs
    m = rng.uniform(0.5, 1.5, n)
    return x, y, z, m


def test_matches_a_groupby_of_the_same_frames():
    """Independent computation: per frame, slab and cell, sum m |v - V_cell|^2 with pandas."""
    rng = np.random.default_rng(3)
    acc = LateralAgitation([1, 3], L, ORIGIN, EDGES)
    num = {1: np.zeros(2), 3: np.zeros(2)}
    mass = np.zeros(2)
    for _ in range(3):
        x, y, z, m = _grains(rng)
        v = rng.normal(size=(3, len(x))) + np.array([[0.5], [0.0], [-0.2]]) * np.sin(x)
        acc.add(x, y, z, *v, m)
        inside = (z >= 0) & (z < 2)
        for n in (1, 3):
            df = pd.DataFrame({"k": np.floor(z).astype(int), "cx": np.floor((x - ORIGIN[0]) / L[0] * n).astype(int),
                               "cy": np.floor((y - ORIGIN[1]) / L[1] * n).astype(int), "m": m,
                               "vx": v[0], "vy": v[1], "vz": v[2]})[inside]
            for c in ("vx", "vy", "vz"):
                df["m" + c] = df["m"] * df[c]
            g = df.groupby(["k", "cx", "cy"])
            mean = (g[["mvx", "mvy", "mvz"]].transform("sum").to_numpy() / g["m"].transform("sum").to_numpy()[:, None])
            dev = df[["vx", "vy", "vz"]].to_numpy() - mean
            num[n] += np.bincount(df["k"], weights=df["m"] * (dev**2).sum(axis=1), minlength=2)
        mass += np.bincount(np.floor(z[inside]).astype(int), weights=m[inside], minlength=2)
    got = acc.temperature()
    for n in (1, 3):
        np.testing.assert_allclose(got[n], num[n] / (3 * mass), rtol=1e-12)
    assert acc.frames == 3


def test_rectangular_cells_match_a_groupby():
    """(nx, ny) = (3, 2) cells: the same independent computation, keyed by the pair."""
    rng = np.random.default_rng(4)
    x, y, z, m = _grains(rng)
    v = rng.normal(size=(3, len(x)))
    acc = LateralAgitation([(3, 2), 1], L, ORIGIN, EDGES)
    acc.add(x, y, z, *v, m)
    inside = (z >= 0) & (z < 2)
    df = pd.DataFrame({"k": np.floor(z).astype(int), "c": np.floor((x - ORIGIN[0]) / L[0] * 3).astype(int) * 2
                       + np.floor((y - ORIGIN[1]) / L[1] * 2).astype(int), "m": m,
                       "e": m * (v**2).sum(axis=0), "jx": m * v[0], "jy": m * v[1], "jz": m * v[2]})[inside]
    g = df.groupby(["k", "c"]).sum()
    kth = (g["e"] - (g["jx"] ** 2 + g["jy"] ** 2 + g["jz"] ** 2) / g["m"]).groupby(level="k").sum()
    mass = df.groupby("k")["m"].sum()
    np.testing.assert_allclose(acc.temperature()[(3, 2)], (kth / (3 * mass)).to_numpy(), rtol=1e-12)
    assert set(acc.temperature()) == {(3, 2), 1}


def test_rigid_cells_have_no_temperature_at_their_scale():
    """Each of 2 x 2 cells moves rigidly: T_2 = 0, and T_1 is the mass-weighted variance of
    the cells' velocities over 3."""
    rng = np.random.default_rng(5)
    x, y, z, m = _grains(rng)
    u = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 0.0], [-1.0, 0.0, 2.0], [4.0, 1.0, -1.0]])
    cell = (np.floor((x - ORIGIN[0]) / L[0] * 2) * 2 + np.floor((y - ORIGIN[1]) / L[1] * 2)).astype(int)
    v = u[cell].T
    acc = LateralAgitation([1, 2], L, ORIGIN, EDGES)
    acc.add(x, y, z, *v, m)
    t = acc.temperature()
    np.testing.assert_allclose(t[2], 0.0, atol=1e-12)
    for k in range(2):
        s = (z >= k) & (z < k + 1)
        mean = np.average(v[:, s], weights=m[s], axis=1)
        var = np.average(((v[:, s] - mean[:, None]) ** 2).sum(axis=0), weights=m[s])
        assert t[1][k] == pytest.approx(var / 3, rel=1e-12)


def test_swings_over_time_count_in_t_time_only():
    """Frames where every grain moves with +U, then -U: no spread inside a frame (T_n = 0),
    a swing about a zero time mean (T_time_n = |U|^2 / 3 at every n)."""
    rng = np.random.default_rng(7)
    x, y, z, m = _grains(rng)
    acc = LateralAgitation([1, 4], L, ORIGIN, EDGES)
    U = np.array([0.3, -0.4, 1.2])
    for sign in (1, -1, 1, -1):
        acc.add(x, y, z, *(sign * U[:, None] * np.ones((3, len(x)))), m)
    for n in (1, 4):
        np.testing.assert_allclose(acc.temperature()[n], 0.0, atol=1e-12)
        np.testing.assert_allclose(acc.temperature_time()[n], U @ U / 3, rtol=1e-12)
        assert acc.bulk_time()[n] == pytest.approx(U @ U / 3, rel=1e-12)


def test_periodic_images_and_block_errors():
    """A grain at x + lx lands in the cell of x; blocks of frames give a standard error."""
    rng = np.random.default_rng(9)
    x, y, z, m = _grains(rng, 500)
    v = rng.normal(size=(3, len(x)))
    a = LateralAgitation([2], L, ORIGIN, EDGES)
    b = LateralAgitation([2], L, ORIGIN, EDGES)
    a.add(x, y, z, *v, m)
    b.add(x + L[0], y - 3 * L[1], z, *v, m)
    np.testing.assert_allclose(a.temperature()[2], b.temperature()[2], rtol=1e-12)
    assert np.isnan(a.bulk_sem()[2])
    for _ in range(9):
        a.add(x, y, z, *rng.normal(size=(3, len(x))), m)
    sem = a.bulk_sem()[2]
    assert 0 < sem < 0.1 * a.bulk()[2]


def test_bad_cells_and_edges_are_refused():
    with pytest.raises(ValueError, match="at least 1"):
        LateralAgitation([0], L, ORIGIN, EDGES)
    with pytest.raises(ValueError, match="at least 1"):
        LateralAgitation([(2, 0)], L, ORIGIN, EDGES)
    with pytest.raises(ValueError, match="increasing"):
        LateralAgitation([1], L, ORIGIN, np.array([1.0, 0.0]))


def test_correlation_sums_match_a_pair_loop():
    """Independent computation: every pair's m_i m_j dv_i . dv_j by its grid-cell lag."""
    from granflow.analysis.agitation import LateralCorrelation

    rng = np.random.default_rng(11)
    x, y, z, m = _grains(rng, 300)
    v = rng.normal(size=(3, len(x)))
    acc = LateralCorrelation(L, ORIGIN, EDGES, grid_side=0.5)
    acc.add(x, y, z, *v, m)
    nx, ny = acc.shape
    assert (nx, ny) == (8, 4)
    inside = (z >= 0) & (z < 2)
    k = np.floor(z[inside]).astype(int)
    mm, vv = m[inside], v[:, inside]
    dv = vv.copy()
    for s in range(2):
        w = k == s
        dv[:, w] -= (vv[:, w] * mm[w]).sum(axis=1, keepdims=True) / mm[w].sum()
    gx = np.floor((x[inside] - ORIGIN[0]) / L[0] * nx).astype(int)
    gy = np.floor((y[inside] - ORIGIN[1]) / L[1] * ny).astype(int)
    num = np.zeros((nx, ny))
    den = np.zeros((nx, ny))
    for i in range(len(mm)):
        same = k == k[i]
        lx_, ly_ = (gx[same] - gx[i]) % nx, (gy[same] - gy[i]) % ny
        np.add.at(num, (lx_, ly_), mm[i] * mm[same] * (dv[:, [i]] * dv[:, same]).sum(axis=0))
        np.add.at(den, (lx_, ly_), mm[i] * mm[same])
    np.testing.assert_allclose(acc.num, num, rtol=1e-9, atol=1e-9 * np.abs(num).max())
    np.testing.assert_allclose(acc.den, den, rtol=1e-9)
    assert acc.self_den == pytest.approx(np.sum(mm**2), rel=1e-12)


def test_correlation_of_a_wave_and_of_noise():
    """vx = cos(2 pi x / lx) in a strip one cell wide: C(r) = cos(2 pi r / lx) times the
    cells' blur sinc^2(pi h / lx); independent grains: C(r > 0) = 0 within their noise."""
    from granflow.analysis.agitation import LateralCorrelation

    rng = np.random.default_rng(13)
    n, lx, h = 40000, 20.0, 0.5
    x, y, z = rng.uniform(0, lx, n), rng.uniform(0, h, n), rng.uniform(0, 1, n)
    m = np.ones(n)
    wave = LateralCorrelation((lx, h), (0.0, 0.0), np.array([0.0, 1.0]), grid_side=h)
    wave.add(x, y, z, np.cos(2 * np.pi * x / lx), 0 * x, 0 * x, m)
    edges = np.arange(0.5, lx / 2, h) + 0.25  # one lag per bin: r = 1, 1.5, ..., 9.5
    r, c = wave.correlation(edges)
    blur = np.sinc(h / lx) ** 2  # numpy's sinc(u) = sin(pi u) / (pi u)
    np.testing.assert_allclose(r, np.arange(1.0, lx / 2, h)[:len(r)])
    np.testing.assert_allclose(c, np.cos(2 * np.pi * r / lx) * blur, atol=0.02)
    noise = LateralCorrelation((lx, lx), (0.0, 0.0), np.array([0.0, 1.0]), grid_side=h)
    noise.add(rng.uniform(0, lx, n), rng.uniform(0, lx, n), z, *rng.normal(size=(3, n)), m)
    r, c = noise.correlation(np.array([0.2, 1.0, 2.0, 5.0, 10.0]))
    assert np.all(np.abs(c) < 0.01), c
