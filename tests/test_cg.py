"""Coarse-graining: numba kernels against numpy twins, exact identities, tiny physical cases."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from granflow import cg
from granflow.cg import profiles
from granflow.cg.reference import numpy_twin as twin
from granflow.cg.reference.pairwise import contact_sums_pairwise
from granflow.cli import coarse_grain as profiles_cli
from granflow.errors import InputError

KERNELS = ["gaussian", "lucy", "heaviside"]


# ----------------------------------------------------------------------------- helpers


def particle_table(z, *, step=0, x=None, v=None, d=1.0, m=1.0, frozen=None, S=None, time=None):
    n = len(z)
    z = np.asarray(z, float)
    v = np.zeros((n, 3)) if v is None else np.asarray(v, float)
    S = np.zeros((n, 6)) if S is None else np.asarray(S, float)
    x = np.zeros(n) if x is None else np.asarray(x, float)
    return pd.DataFrame(dict(
        step=np.int64(step), time=float(step if time is None else time), id=np.arange(1, n + 1, dtype=np.int64),
        type=np.int32(1), x=x, y=np.zeros(n), z=z, vx=v[:, 0], vy=v[:, 1], vz=v[:, 2], omegax=0.0, omegay=0.0,
        omegaz=0.0, diameter=np.broadcast_to(d, n).astype(float), mass=np.broadcast_to(m, n).astype(float),
        fx=0.0, fy=0.0, fz=0.0, sxx=S[:, 0], syy=S[:, 1], szz=S[:, 2], sxy=S[:, 3], sxz=S[:, 4], syz=S[:, 5],
        frozen=np.zeros(n, bool) if frozen is None else np.asarray(frozen, bool)))


def meta(L=(1.0, 1.0), H=10.0, g=(0.0, 0.0, 0.0), rho_p=1.0):
    return {"box": [[0, L[0]], [0, L[1]], [0, H]], "periodic": [True, True, False], "gravity": list(g),
            "rho_p": rho_p, "units": "si"}


def virial_from_contacts(n, i, j, f, r):
    """LAMMPS stress/atom (NULL virial): S_ab = -(1/2) sum_j r_a f_b, order xx yy zz xy xz yz."""
    S = np.zeros((n, 6))
    for col, (a, b) in enumerate(cg._COMP_AB):
        val = -0.5 * r[:, a] * f[:, b]
        np.add.at(S[:, col], i, val)
        np.add.at(S[:, col], j, val)
    return S


def dense_bed(rng, n=300, L=4.0, H=8.0, small=5):
    """Random bed in a periodic L x L box with ~3 contacts per particle (pairs once)."""
    d = 1.0
    pos = np.column_stack([rng.uniform(0, L, n), rng.uniform(0, L, n), rng.uniform(0, H, n)])
    pairs = []
    for a in range(n):
        dr = pos[a] - pos
        dr[:, :2] -= L * np.round(dr[:, :2] / L)
        dist = np.linalg.norm(dr, axis=1)
        for b in np.nonzero((dist < 1.3 * d) & (np.arange(n) > a))[0]:
            pairs.append((a, b, *dr[b]))
    pairs = np.array(pairs)
    i, j = pairs[:, 0].astype(int), pairs[:, 1].astype(int)
    r = pairs[:, 2:5].copy()
    # a few nearly horizontal branches (small r_z branch of the line integral)
    moved, fixed, targets = set(), set(), [0.0, 1e-9, -3e-7, 2e-5, 1e-4]
    for q in range(len(i)):
        if len(moved) == small:
            break
        if j[q] in moved or j[q] in fixed or i[q] in moved:
            continue
        pos[j[q], 2] = pos[i[q], 2] - targets[len(moved) % 5]
        moved.add(j[q])
        fixed.add(i[q])
    r[:, 2] = pos[i, 2] - pos[j, 2]  # branch vectors consistent with the centres
    assert np.sum(np.abs(r[:, 2]) < 2e-4) >= small
    f = rng.normal(size=(len(i), 3))
    return pos, i, j, f, r


def contacts_table(i, j, f, r, ids, step=0):
    return pd.DataFrame(dict(step=np.int64(step), i=ids[i], j=ids[j], fx=f[:, 0], fy=f[:, 1], fz=f[:, 2],
                             dx=r[:, 0], dy=r[:, 1], dz=r[:, 2]))


def relmax(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


# ----------------------------------------------------------------- kernels vs twins


@pytest.mark.parametrize("name", KERNELS)
def test_kernel_functions_match_numpy_twin(name):
    width = 0.7
    kern, dz = cg.make_kernel(name, width)
    kp = kern.params(dz)
    w, c = twin.kernel_wc(name, width, kern.cutoff)
    u = np.linspace(-1.2 * max(c, 0.5), 1.2 * max(c, 0.5), 2001)
    for fn, tw in [(cg.kernel_cdf, twin.cdf), (cg.kernel_cdf2, twin.cdf2), (cg.kernel_dpdf, twin.dpdf)]:
        got = np.array([fn(kern.kind, x, kp) for x in u])
        want = tw(name, u, w, c)
        assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.max(np.abs(want)))
    # Phi2' = Phi (independent check of the antiderivative)
    if name != "heaviside":
        du = 1e-6 * width
        num = (twin.cdf2(name, u + du, w, c) - twin.cdf2(name, u - du, w, c)) / (2 * du)
        assert np.max(np.abs(num - twin.cdf(name, u, w, c))) < 1e-7


def test_default_grid_spacing_and_refine():
    # the registry's spacing (lucy w/4, gaussian and heaviside w/2), `refine` times finer:
    # the resolution study's grid (the coarse_grain rule passes only the factor)
    for name, per_width in [("lucy", 0.25), ("gaussian", 0.5), ("heaviside", 0.5)]:
        assert cg.make_kernel(name, 0.8)[1] == pytest.approx(0.8 * per_width, rel=1e-15)
        assert cg.make_kernel(name, 0.8, refine=2)[1] == pytest.approx(0.4 * per_width, rel=1e-15)
    with pytest.raises(ValueError, match="not both"):
        cg.make_kernel("lucy", 0.8, dz=0.1, refine=2)
    with pytest.raises(ValueError, match="positive integer"):
        cg.make_kernel("lucy", 0.8, refine=0)


def test_gaussian_and_lucy_normalisation_and_std():
    # Lucy std = 0.309 c (cg.md B); Gaussian density at 0 = 1/(sqrt(2 pi) w erf(3/sqrt2))
    for name, std in [("lucy", 0.309), ("gaussian", None)]:
        k, _ = cg.make_kernel(name, 1.0)
        u = np.linspace(-k.support, k.support, 200001)
        pdf = np.gradient(twin.cdf(name, u, 1.0, k.support), u)
        var = np.trapezoid(pdf * u * u, u)
        if std:
            assert abs(np.sqrt(var) - std) < 1e-3
        else:
            assert abs(pdf[len(u) // 2] - 1 / (np.sqrt(2 * np.pi) * __import__("math").erf(3 / np.sqrt(2)))) < 1e-9


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("weighting", ["point", "volume"])
def test_particle_sums_match_numpy_twin(name, weighting):
    rng = np.random.default_rng(1)
    n, width = 200, 0.8
    kern, dz = cg.make_kernel(name, width)
    z = rng.uniform(0, 6, n)
    radius = rng.uniform(0.3, 0.6, n)
    vals = rng.normal(size=(n, 5))
    offsets = np.array([0, 80, 80, 200])  # includes an empty snapshot
    grid = cg.make_grid(z.min(), z.max(), kern, dz, extra=radius.max())
    qn, qw = cg.volume_quadrature() if weighting == "volume" else (np.zeros(1), np.ones(1))
    exact = weighting == "volume" and name == "heaviside"
    got = cg.particle_sums(grid.z0, grid.dz, grid.nz, kern.kind, kern.params(dz), offsets, z, radius, vals, qn, qw,
                           exact)
    w, c = twin.kernel_wc(name, width, kern.cutoff)
    want = twin.particle_sums(grid.z, name, w, c, kern.window, offsets, z, radius, vals, qn, qw, exact)
    assert relmax(got, want) < 1e-12
    # each unit source integrates to one on the grid, exactly
    ones = cg.particle_sums(grid.z0, grid.dz, grid.nz, kern.kind, kern.params(dz), np.array([0, n]), z, radius,
                            np.ones((n, 1)), qn, qw, exact)
    assert abs(ones.sum() * dz - n) < 1e-11 * n


@pytest.mark.parametrize("name", KERNELS)
def test_contact_sums_match_numpy_twin(name):
    rng = np.random.default_rng(2)
    pos, i, j, f, r = dense_bed(rng, n=120)
    kern, dz = cg.make_kernel(name, 0.6)
    # two snapshots: the same particles twice, contacts split between them
    n = len(pos)
    zp = np.concatenate([pos[:, 2], pos[:, 2]])
    poff = np.array([0, n, 2 * n])
    half = len(i) // 2
    ci, cj = i.copy(), j.copy()
    ci[half:] += n
    cj[half:] += n
    coff = np.array([0, half, len(i)])
    grid = cg.make_grid(pos[:, 2].min(), pos[:, 2].max(), kern, dz)
    got = cg.contact_sums(grid.z0, grid.dz, grid.nz, kern.kind, kern.params(dz), poff, zp, coff, ci, cj, f, r)
    w, c = twin.kernel_wc(name, 0.6, kern.cutoff)
    want = twin.contact_sums(grid.z, name, w, c, kern.window, cg.SMALL_RZ * kern.scale, coff, zp, ci, cj, f, r)
    assert relmax(got, want) < 1e-12


@pytest.mark.parametrize("name,tol", [("lucy", 1e-10), ("gaussian", 5e-6)])
def test_small_rz_expansion_continuous_with_closed_form(name, tol):
    """Just below / above the switch the two branches agree: to O(r_z^4) for the smooth
    Lucy kernel; the cut Gaussian's jump (e^-4.5 of the peak) smears over r_z, which the
    midpoint expansion cannot see: O(r_z/w * 0.011 / 2) relative = 5.5e-6 at r_z = 1e-3 w."""
    kern, dz = cg.make_kernel(name, 1.0)
    kp = kern.params(dz)
    grid = cg.make_grid(-1, 1, kern, dz)
    eps = cg.SMALL_RZ * kern.scale
    res = []
    for rz in (eps * (1 - 1e-9), eps * (1 + 1e-9)):
        r = np.array([[0.7, 0.2, rz]])
        zp = np.array([rz / 2 + 0.013, -rz / 2 + 0.013])
        res.append(cg.contact_sums(grid.z0, grid.dz, grid.nz, kern.kind, kp, np.array([0, 2]), zp, np.array([0, 1]),
                                   np.array([0]), np.array([1]), np.array([[1.0, 0.5, 0.3]]), r)[0])
    assert relmax(res[0], res[1]) < tol


# ------------------------------------------------------------------- exact identities


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("weighting", ["point", "volume"])
def test_mass_integral_equals_flowing_mass(name, weighting):
    rng = np.random.default_rng(3)
    snaps = []
    for s in range(4):
        n = 150
        z = rng.uniform(0, 10, n)
        snaps.append(particle_table(z, step=s, d=rng.uniform(0.8, 1.2, n), m=rng.uniform(0.5, 2, n),
                                    v=rng.normal(size=(n, 3)), frozen=z < 1.0))
    P = pd.concat(snaps)
    ds = profiles.coarse_grain(P, meta(L=(3.0, 2.0)), kernel=name, width_d=0.9, weighting=weighting)
    A = 6.0
    per_snap_mass = P[~P.frozen].groupby("step").mass.sum().mean()
    assert ds.attrs["mass_error"] < 1e-12
    assert abs(float(ds.rho.sum()) * A * ds.attrs["dz"] - per_snap_mass) < 1e-10 * per_snap_mass
    # phi integrates to the flowing volume
    vol = (np.pi * P[~P.frozen].diameter ** 3 / 6).groupby(P[~P.frozen].step).sum().mean()
    assert abs(float(ds.phi.sum()) * A * ds.attrs["dz"] - vol) < 1e-10 * vol
    # the grid covers every particle's support: the edges are empty
    assert ds.rho.values[0] == 0 and ds.rho.values[-1] == 0


@pytest.mark.parametrize("name", KERNELS)
def test_contact_stress_integral_equals_minus_sum_f_r(name):
    rng = np.random.default_rng(4)
    pos, i, j, f, r = dense_bed(rng)
    kern, dz = cg.make_kernel(name, 0.5)
    grid = cg.make_grid(pos[:, 2].min(), pos[:, 2].max(), kern, dz)
    sig = cg.contact_sums(grid.z0, grid.dz, grid.nz, kern.kind, kern.params(dz), np.array([0, len(pos)]), pos[:, 2],
                          np.array([0, len(i)]), i, j, f, r)[0]
    integral = sig.sum(axis=0) * dz
    want = np.array([-(f[:, a] * r[:, b]).sum() for a, b in cg._COMP_AB])
    scale = np.abs(f).sum() * np.abs(r).max()
    assert np.max(np.abs(integral - want)) < 1e-13 * scale


@pytest.mark.parametrize("name,cutoff", [("gaussian", 5.0), ("lucy", None)])
def test_identity1_divergence_of_contact_stress_equals_force_density(name, cutoff):
    """d sigma_az/dz = (1/A) sum_i F_i,a phi(z - z_i) per snapshot (cg.md identity 1)."""
    rng = np.random.default_rng(5)
    L = 4.0
    pos, i, j, f, r = dense_bed(rng, L=L)
    n = len(pos)
    F = np.zeros((n, 3))
    np.add.at(F, i, f)
    np.add.at(F, j, -f)
    w = 0.6
    kern, dz = cg.make_kernel(name, w, cutoff=cutoff, dz=w / 80)  # residual is O(dz^2)
    kp = kern.params(dz)
    grid = cg.make_grid(pos[:, 2].min(), pos[:, 2].max(), kern, dz)
    A = L * L
    sig = cg.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, np.array([0, n]), pos[:, 2], np.array([0, len(i)]),
                          i, j, f, r)[0] / A
    fd = cg.particle_sums(grid.z0, dz, grid.nz, kern.kind, kp, np.array([0, n]), pos[:, 2], np.zeros(n), F,
                          np.zeros(1), np.ones(1), False)[0] / A
    div = np.gradient(sig[:, [4, 5, 2]], dz, axis=0)  # d sigma_xz, d sigma_yz, d sigma_zz
    stress_scale = np.abs(sig).max()
    assert np.max(np.abs(div - fd)) * w < 1e-3 * stress_scale
    assert np.max(np.abs(div - fd)) < 1e-3 * np.abs(fd).max()


# ------------------------------------------------------------------------ tiny cases


def stacked_column(stress="contact", kernel="lucy", width_d=0.4, dz_d=0.01):
    """Three unit spheres stacked in a 1x1 box, g = -1 along z, bottom one frozen (cg.md C5)."""
    z = np.array([0.5, 1.5, 2.5])
    # contact forces on the upper particle from the lower: weight above each contact
    i, j = np.array([1, 2]), np.array([0, 1])
    f = np.array([[0, 0, 2.0], [0, 0, 1.0]])
    r = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    S = virial_from_contacts(3, i, j, f, r)
    P = particle_table(z, frozen=[True, False, False], S=S)
    C = contacts_table(i, j, f, r, P.id.to_numpy())
    return profiles.coarse_grain(P, meta(g=(0, 0, -1.0)), C, kernel=kernel, width_d=width_d, stress=stress, dz_d=dz_d)


def test_three_stacked_particles_staircase_and_balance():
    ds = stacked_column()
    z = ds.z.values
    szz = ds.sigma_zz.values
    reach = ds.attrs["width"] + ds.attrs["window"] / 2
    far = lambda zc: np.abs(z - zc) > reach + 1e-9
    upper = (z > 1.5) & (z < 2.5) & far(1.5) & far(2.5)
    lower = (z > 0.5) & (z < 1.5) & far(0.5) & far(1.5)
    # sigma_zz = -(weight above z)/A exactly between particle supports
    assert np.allclose(szz[upper], -1.0, atol=1e-12) and upper.sum() > 5
    assert np.allclose(szz[lower], -2.0, atol=1e-12) and lower.sum() > 5
    assert np.allclose(szz[z > 2.5 + reach + 1e-9], 0.0, atol=1e-12)
    # static balance d sigma_zz/dz + rho g_z = 0 above the frozen particle's support
    bal = np.gradient(szz, z) - ds.rho.values
    sel = z > 0.5 + reach + ds.attrs["dz"]
    assert np.max(np.abs(bal[sel])) < 2e-3 * ds.rho.max().item()
    # mass: the two flowing particles only
    assert abs(float(ds.rho.sum()) * ds.attrs["dz"] - 2.0) < 1e-12
    assert ds.attrs["mass_error"] < 1e-13


def test_three_stacked_particles_virial_method_global_integral():
    dsv = stacked_column(stress="virial")
    dsc = stacked_column(stress="contact")
    dz = dsv.attrs["dz"]
    for comp in ["sigma_zz", "sigma_xx", "sigma_xz"]:
        assert abs(float(dsv[comp].sum() - dsc[comp].sum()) * dz) < 1e-12
    assert abs(float(dsv.sigma_zz.sum()) * dz + 3.0) < 1e-12  # -(1*2 + 1*1)


def test_single_contact_compact_kernel():
    """sigma_ab at the contact point = -f_a r_b / (r_z A) (cg.md C6), all six components."""
    zi, zj = 3.0, 2.2
    r = np.array([[0.6, -0.3, zi - zj]])
    f = np.array([[0.4, 0.7, 2.0]])
    P = particle_table([zj, zi], x=[0.0, 0.6])
    C = contacts_table(np.array([1]), np.array([0]), f, r, P.id.to_numpy())
    L = (2.0, 1.5)
    ds = profiles.coarse_grain(P, meta(L=L), C, kernel="lucy", width_d=0.2, stress="contact", dz_d=0.01)
    k = int(np.argmin(np.abs(ds.z.values - 0.5 * (zi + zj))))
    A = L[0] * L[1]
    for comp, (a, b) in zip(cg.STRESS_COMPONENTS, cg._COMP_AB):
        want = -f[0, a] * r[0, b] / (r[0, 2] * A)
        assert abs(ds[f"sigma_{comp}"].values[k] - want) < 1e-12, comp
    # density at a particle centre: m W(0)/A with W the windowed Lucy kernel
    kc = int(np.argmin(np.abs(ds.z.values - zi)))
    u = ds.z.values[kc] - zi
    w, c = twin.kernel_wc("lucy", 0.2, 1.0)
    assert abs(ds.rho.values[kc] - twin.window_weight("lucy", u, w, c, ds.attrs["window"]) / A) < 1e-12


def _periodic_case(shift):
    rng = np.random.default_rng(6)
    L = 3.0
    pos, i, j, f, r = dense_bed(rng, n=150, L=L, H=5.0)
    pos[0, 0] = 0.0  # a particle exactly on the periodic boundary
    pos[:, 0] = np.mod(pos[:, 0] + shift, L)
    S = virial_from_contacts(len(pos), i, j, f, r)
    v = np.column_stack([pos[:, 2], rng.normal(size=len(pos)), 0.1 * rng.normal(size=len(pos))])
    P = particle_table(pos[:, 2], x=pos[:, 0], v=v, S=S, frozen=pos[:, 2] < 0.7)
    C = contacts_table(i, j, f, r, P.id.to_numpy())
    return P, C, meta(L=(L, L))


@pytest.mark.parametrize("stress", ["contact", "virial"])
def test_shift_by_half_box_and_rewrap_changes_nothing(stress):
    out = []
    for shift in (0.0, 1.5):
        P, C, M = _periodic_case(shift)
        # two lateral cells along the shift: half a box swaps them
        out.append(profiles.coarse_grain(P, M, C, kernel="gaussian", width_d=0.8, stress=stress, lateral_cell_d=1.5))
    for name in profiles.VARIABLES:
        a, b = out[0][name].values, out[1][name].values
        ok = np.isfinite(b)
        assert np.array_equal(np.isfinite(a), ok)
        assert np.max(np.abs(a[ok] - b[ok]), initial=0) <= 1e-12 * max(np.abs(b[ok]).max(initial=0), 1e-300), name


def test_virial_and_contact_methods_global_identity_and_wide_kernel():
    P, C, M = _periodic_case(0.0)
    f = C[["fx", "fy", "fz"]].to_numpy()
    r = C[["dx", "dy", "dz"]].to_numpy()
    res = {}
    for stress in ("contact", "virial"):
        res[stress] = profiles.coarse_grain(P.assign(vx=0.0, vy=0.0, vz=0.0), M, C, kernel="gaussian", width_d=4.0,
                                            stress=stress)
    A, dz = 9.0, res["contact"].attrs["dz"]
    # diagonal and xy: equal integrals; xz, yz of the virial method are the transposes f_z r_x, f_z r_y
    for comp, (a, b) in zip(cg.STRESS_COMPONENTS, cg._COMP_AB):
        iv = float(res["virial"][f"sigma_{comp}"].sum()) * A * dz
        ic = float(res["contact"][f"sigma_{comp}"].sum()) * A * dz
        assert abs(ic + (f[:, a] * r[:, b]).sum()) < 1e-10 * np.abs(f * r).sum()
        assert abs(iv + (r[:, a] * f[:, b]).sum()) < 1e-10 * np.abs(f * r).sum()


# --------------------------------------------------------------- fields and averaging


def test_kinetic_stress_uses_fluctuation_about_local_mean_velocity():
    rng = np.random.default_rng(7)
    n = 400
    z = rng.uniform(0, 10, n)
    # uniform shear flow, no fluctuations: sigma_k and T vanish only if v' is relative to V(z)
    v = np.column_stack([np.full(n, 2.0), np.full(n, -1.0), np.full(n, 0.5)])
    ds = profiles.coarse_grain(particle_table(z, v=v), meta(), kernel="gaussian", width_d=1.0)
    inside = ds.rho.values > 1e-6 * ds.rho.max().item()
    for comp in cg.STRESS_COMPONENTS:
        assert np.max(np.abs(ds[f"sigma_{comp}"].values)) < 1e-12 * ds.rho.max().item() * 4
    assert np.allclose(ds.vx.values[inside], 2.0, rtol=0, atol=1e-12)
    assert np.nanmax(np.abs(ds["T"].values)) < 1e-12
    # two velocities at the same height: sigma_k,xx = -(rho/2)(dv/2)^2*2, T = (dv/2)^2/3
    P = particle_table([5.0, 5.0], v=[[1.0, 0, 0], [3.0, 0, 0]])
    ds = profiles.coarse_grain(P, meta(), kernel="gaussian", width_d=1.0)
    k = int(np.argmax(ds.rho.values))
    assert abs(ds.sigma_xx.values[k] + ds.rho.values[k] * 1.0) < 1e-12
    assert abs(ds["T"].values[k] - 1.0 / 3.0) < 1e-12
    assert abs(ds.p.values[k] - ds.rho.values[k] / 3.0) < 1e-12


def test_time_average_of_linear_fields_first_and_block_sem():
    # particles at fixed heights, snapshot s with mass-weighted velocity u_s and varying mass
    z = np.linspace(2, 8, 30)
    us = np.array([1.0, 2.0, 3.0, 5.0, 4.0, 6.0])
    ms = np.array([1.0, 2.0, 1.0, 3.0, 1.0, 2.0])
    snaps = [particle_table(z, step=s, v=np.column_stack([np.full(30, us[s]), np.zeros(30), np.zeros(30)]), m=ms[s])
             for s in range(6)]
    ds = profiles.coarse_grain(pd.concat(snaps), meta(), kernel="lucy", width_d=1.0, n_blocks=3)
    k = int(np.argmax(ds.rho.values))
    assert abs(ds.vx.values[k] - (ms * us).sum() / ms.sum()) < 1e-12  # j averaged first, not V
    blocks = [((ms * us)[b].sum() / ms[b].sum()) for b in ([0, 1], [2, 3], [4, 5])]
    assert abs(ds.vx_sem.values[k] - np.std(blocks, ddof=1) / np.sqrt(3)) < 1e-12
    assert ds.attrs["n_snapshots"] == 6 and ds.attrs["t_start"] == 0.0 and ds.attrs["t_end"] == 5.0


def test_t_local_leaves_out_the_mean_flow_swings_that_t_keeps():
    """Every snapshot moves as one body at u_s (mass m_s): about each snapshot's own mean
    velocity there is no agitation (T_local = 0), while T about the window's mean velocity
    V = sum m u / sum m is the mass-weighted variance of u_s over 3."""
    z = np.linspace(2, 8, 30)
    us = np.array([1.0, -2.0, 3.0, 0.5, 4.0, -1.0])
    ms = np.array([1.0, 2.0, 1.0, 3.0, 1.0, 2.0])
    snaps = [particle_table(z, step=s, v=np.column_stack([np.full(30, us[s]), np.zeros(30), np.zeros(30)]), m=ms[s])
             for s in range(6)]
    ds = profiles.coarse_grain(pd.concat(snaps), meta(), kernel="lucy", width_d=1.0, n_blocks=3)
    inside = ds.rho.values > 1e-6 * ds.rho.max().item()
    V = (ms * us).sum() / ms.sum()
    T = ((ms * us ** 2).sum() / ms.sum() - V ** 2) / 3
    np.testing.assert_allclose(ds["T"].values[inside], T, rtol=1e-9)
    assert np.nanmax(np.abs(ds["T_local"].values)) < 1e-12 * T
    assert np.nanmax(np.abs(ds["T_local_sem"].values)) < 1e-12 * T
    # agitation within each snapshot: half the grains at u_s + w, half at u_s - w, at the
    # same heights: T_local = w^2 / 3, and T adds the swings of u_s
    w = 0.7
    zz = np.repeat(z, 2)
    snaps = [particle_table(zz, step=s, v=np.column_stack([us[s] + w * np.tile([1.0, -1.0], 30),
                                                          np.zeros(60), np.zeros(60)]), m=ms[s])
             for s in range(6)]
    ds = profiles.coarse_grain(pd.concat(snaps), meta(), kernel="lucy", width_d=1.0, n_blocks=3)
    np.testing.assert_allclose(ds["T_local"].values[inside], w ** 2 / 3, rtol=1e-9)
    np.testing.assert_allclose(ds["T"].values[inside], T + w ** 2 / 3, rtol=1e-9)


def _wave_bed(rng, L, n, U, snaps=2):
    """n grains a snapshot, uniform in an L x L x 8 slab, moving at vx = U cos(2 pi x / L)."""
    out = []
    for s in range(snaps):
        x, y, z = rng.uniform(0, L, n), rng.uniform(0, L, n), rng.uniform(1, 9, n)
        v = np.column_stack([U * np.cos(2 * np.pi * x / L), np.zeros(n), np.zeros(n)])
        t = particle_table(z, step=s, x=x, v=v)
        t["y"] = y
        out.append(t)
    return pd.concat(out)


def test_t_cell_about_lateral_cells_of_a_wave():
    """A standing wave vx = U cos(2 pi x / L) without noise: about each cell of side w the
    mean of cos is sinc(w / L) cos(x_c), so T_cell = U^2/6 (1 - sinc^2(w / L)) for n >= 3
    cells along the wave (the mean of cos^2 over n >= 3 equally spaced centres is 1/2), less
    the sampling bias of a cell's variance, about 1 / (grains in a cell's kernel) (0.4 % at
    8 x 8 cells). One cell is T_local, to rounding; the cells follow the periodic images."""
    L, U = 16.0, 0.3
    P = _wave_bed(np.random.default_rng(1), L, 30000, U)
    M = meta(L=(L, L), H=10.0)
    got = {}
    for n in (1, 3, 4, 8):
        ds = profiles.coarse_grain(P, M, kernel="gaussian", width_d=1.0, n_blocks=2, lateral_cell_d=L / n)
        assert (ds.attrs["cell_nx"], ds.attrs["cell_ny"]) == (n, n)
        assert ds.attrs["cell_dx"] == pytest.approx(L / n) and ds.attrs["lateral_cell_d"] == pytest.approx(L / n)
        bulk = (ds.z.values > 3) & (ds.z.values < 7)
        got[n] = ds.T_cell.values[bulk].mean()
        assert got[n] == pytest.approx(U ** 2 / 6 * (1 - np.sinc(1 / n) ** 2), rel=0.015), n
        assert np.nanmin(ds.T_cell.values) >= -1e-15 and "T_cell_sem" in ds
        if n == 1:
            ok = np.isfinite(ds.T_local.values)
            np.testing.assert_allclose(ds.T_cell.values[ok], ds.T_local.values[ok], rtol=1e-10, atol=0)
    # cells with two sides: the wave runs along x, so 4 x 1 cells see it as 4 x 4 do, and
    # 1 x 4 cells (each as long as the box along x) hold the whole wave: T_local's value
    for sides, n_x, n_y in (((L / 4, L), 4, 1), ((L, L / 4), 1, 4)):
        ds = profiles.coarse_grain(P, M, kernel="gaussian", width_d=1.0, n_blocks=2, lateral_cell_d=sides)
        assert (ds.attrs["cell_nx"], ds.attrs["cell_ny"]) == (n_x, n_y)
        assert list(ds.attrs["lateral_cell_d"]) == pytest.approx(list(sides))
        bulk = (ds.z.values > 3) & (ds.z.values < 7)
        assert ds.T_cell.values[bulk].mean() == pytest.approx(U ** 2 / 6 * (1 - np.sinc(1 / n_x) ** 2), rel=0.015)
    assert got[1] == pytest.approx(U ** 2 / 6, rel=0.015)
    for bad in ((1.0, 2.0, 3.0), (1.0, -1.0), "wide"):
        with pytest.raises(InputError, match=r"lateral_cell_d .*pair"):
            profiles.coarse_grain(P, M, kernel="gaussian", width_d=1.0, n_blocks=2, lateral_cell_d=bad)
    # the same grains, each moved by whole box lengths (-1 to 2): counted in its image's cell
    images = np.random.default_rng(3).integers(-1, 3, size=(len(P), 2))
    Q = P.assign(x=P["x"] + L * images[:, 0], y=P["y"] + L * images[:, 1])
    a = profiles.coarse_grain(P, M, kernel="gaussian", width_d=1.0, n_blocks=2, lateral_cell_d=L / 4)
    b = profiles.coarse_grain(Q, M, kernel="gaussian", width_d=1.0, n_blocks=2, lateral_cell_d=L / 4)
    np.testing.assert_allclose(b.T_cell.values, a.T_cell.values, rtol=1e-12, equal_nan=True)


@pytest.mark.parametrize("kw", [dict(kernel="lucy", width_d=1.5), dict(kernel="heaviside", width_d=1.5,
                                                                    weighting="volume"),
                                dict(kernel="gaussian", width_d=1.0, weighting="volume", dz_d=0.37)])
def test_t_cell_is_zero_for_rigid_cells_and_off_by_default(kw):
    """Every lateral cell moves as one body (its own velocity, changing with the snapshot):
    there is no agitation about the cells' means (T_cell = 0), while T_local keeps the
    spread of the cells' velocities; one cell is T_local. Each weight path of the kernels
    (table, exact sphere, direct). Without lateral_cell_d there is no T_cell."""
    rng = np.random.default_rng(2)
    L, n, nc = 6.0, 3000, 3
    snaps = []
    for s in range(4):
        x, y, z = rng.uniform(-L, 2 * L, n), rng.uniform(0, L, n), rng.uniform(1, 9, n)
        cell = (np.floor(np.mod(x, L) / (L / nc)) * nc + np.floor(y / (L / nc))).astype(int)
        u = rng.normal(size=(nc * nc, 3))
        t = particle_table(z, step=s, x=x, v=u[cell], m=rng.uniform(0.5, 2.0, n), d=rng.uniform(0.8, 1.2, n))
        t["y"] = y
        snaps.append(t)
    P = pd.concat(snaps)
    M = meta(L=(L, L))
    ds = profiles.coarse_grain(P, M, n_blocks=2, lateral_cell_d=2.0, **kw)
    assert (ds.attrs["cell_nx"], ds.attrs["cell_ny"]) == (nc, nc)
    bulk = (ds.z.values > 3) & (ds.z.values < 7)
    T_local = ds.T_local.values[bulk]
    assert T_local.min() > 0.1
    assert np.nanmax(np.abs(ds.T_cell.values)) < 1e-12 * T_local.max()
    one = profiles.coarse_grain(P, M, n_blocks=2, lateral_cell_d=10.0, **kw)
    ok = np.isfinite(one.T_local.values)
    np.testing.assert_allclose(one.T_cell.values[ok], one.T_local.values[ok], rtol=1e-9, atol=1e-12 * T_local.max())
    off = profiles.coarse_grain(P, M, n_blocks=2, **kw)
    assert "T_cell" not in off and "T_cell_sem" not in off and "cell_nx" not in off.attrs
    np.testing.assert_array_equal(off.T_local.values, ds.T_local.values)
    with pytest.raises(InputError, match="lateral_cell_d"):
        profiles.coarse_grain(P, M, lateral_cell_d=0.0)


def test_no_material_gives_nan_not_inf_and_no_warnings():
    P, C, M = _periodic_case(0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = profiles.coarse_grain(P, M, C, kernel="gaussian", width_d=0.5, stress="contact", n_blocks=1)
        ds2 = profiles.coarse_grain(pd.concat([P, P.assign(step=1, time=1.0)]), M, C, kernel="heaviside",
                                    stress="virial", n_blocks=2)
    for d in (ds, ds2):
        empty = d.rho.values == 0
        assert empty.any()
        for name in ["vx", "vy", "vz", "mu", "I", "T", "d_mean", "gamma_dot"]:
            assert np.all(np.isnan(d[name].values[empty])), name
        for name in d.data_vars:
            assert not np.isinf(d[name].values).any(), name
    # the frozen base: no density but contact stress
    assert np.isnan(ds.vx_sem.values).all()  # one block: SEM undefined


def test_inertial_number_and_mu_definitions():
    rng = np.random.default_rng(8)
    n = 2000
    z = rng.uniform(0, 20, n)
    v = np.column_stack([0.3 * z + 0.05 * rng.normal(size=n), 0.05 * rng.normal(size=n), 0.05 * rng.normal(size=n)])
    S = np.column_stack([np.full(n, -2.0), np.full(n, -2.0), np.full(n, -2.0), np.zeros(n), np.full(n, 0.6),
                         np.zeros(n)])
    P = particle_table(z, v=v, S=S, d=0.9, m=0.4)
    ds = profiles.coarse_grain(P, meta(L=(5.0, 5.0), rho_p=2.0), kernel="gaussian", width_d=1.5, weighting="volume")
    k = int(np.argmin(np.abs(ds.z.values - 10.0)))
    p = ds.p.values[k]
    assert abs(ds.mu.values[k] - abs(ds.sigma_xz.values[k]) / p) < 1e-12
    assert abs(ds.I.values[k] - abs(ds.gamma_dot.values[k]) * 0.9 / np.sqrt(p / 2.0)) < 1e-12
    assert abs(ds.gamma_dot.values[k] - 0.3) < 0.05
    assert abs(ds.d_mean.values[k] - 0.9) < 1e-12


# ------------------------------------------------------------------------- output


def test_profiles_netcdf_roundtrip_plot_and_cli(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    import xarray as xr
    import yaml

    P, C, M = _periodic_case(0.0)
    ppath, cpath = tmp_path / "particles.parquet", tmp_path / "contacts.parquet"
    t = pa.Table.from_pandas(pd.concat([P, P.assign(step=10, time=1.0)]), preserve_index=False)
    pq.write_table(t.replace_schema_metadata({b"granflow": json.dumps(M).encode()}), ppath)
    pq.write_table(pa.Table.from_pandas(pd.concat([C, C.assign(step=10)]), preserve_index=False), cpath)
    case = tmp_path / "case.yaml"
    case.write_text(yaml.safe_dump({"case": "couette/V~1", "study": "couette", "flow": "couette", "seed": 1,
                                    "parameters": {"d": 1.0, "mu": 0.5},
                                    "derived": {"gravity": [0, 0, 0], "frozen_types": [3, 4], "note": None}}))
    out, png = tmp_path / "profiles.nc", tmp_path / "profiles.png"
    rc = profiles_cli.main([str(ppath), "-o", str(out), "--contacts", str(cpath), "--case", str(case),
                            "--kernel", "lucy",
                        "--width-d", "1.2", "--stress", "contact", "--weighting", "volume", "--n-blocks", "2",
                        "--lateral-cell-d", "1.0", "--plot", str(png)])
    assert rc == 0
    ds = xr.open_dataset(out)
    ref = profiles.coarse_grain(pd.concat([P, P.assign(step=10, time=1.0)]), M, pd.concat([C, C.assign(step=10)]),
                                kernel="lucy", width_d=1.2, stress="contact", weighting="volume", n_blocks=2,
                                lateral_cell_d=1.0)
    for name in profiles.VARIABLES:
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"]
        np.testing.assert_array_equal(ds[name].values, ref[name].values)
        assert f"{name}_sem" in ds
    a = ds.attrs
    assert a["kernel"] == "lucy" and a["stress_method"] == "contact" and a["weighting"] == "volume"
    assert a["cutoff"] == 1.0 and abs(a["width"] - 1.2) < 1e-12 and a["n_snapshots"] == 2
    assert a["case"] == "couette/V~1" and a["parameters_mu"] == 0.5 and list(a["derived_frozen_types"]) == [3, 4]
    assert a["mass_error"] < 1e-12 and "momentum_residual" in a
    assert (a["cell_nx"], a["cell_ny"], a["lateral_cell_d"]) == (3, 3, 1.0)
    # two sides, x then y; three are refused in one line
    rc = profiles_cli.main([str(ppath), "-o", str(out), "--n-blocks", "2", "--lateral-cell-d", "1.0", "3.0"])
    assert rc == 0
    a = xr.open_dataset(out).attrs
    assert (a["cell_nx"], a["cell_ny"], list(a["lateral_cell_d"])) == (3, 1, [1.0, 3.0])
    assert profiles_cli.main([str(ppath), "-o", str(out), "--lateral-cell-d", "1", "2", "3"]) == 2
    assert png.stat().st_size > 10_000
    # bad input speaks: contact stress without contacts
    assert profiles_cli.main([str(ppath), "-o", str(out), "--stress", "contact"]) == 2


def test_momentum_residual_small_for_static_hydrostatic_bed():
    """A layered static bed under gravity, forces from exact equilibrium: residual ~ 0."""
    L, nl, per = 2.0, 30, 8
    g = -1.0
    zs = np.arange(nl) * 1.0 + 0.5
    rng = np.random.default_rng(9)
    z = np.repeat(zs, per)
    n = len(z)
    frozen = z < 1.0
    # each particle in layer l rests on one particle of layer l-1 with force = weight above
    i = np.arange(per, n)
    j = i - per
    above = (nl - 1 - (i // per)) + 1.0  # particles resting on this contact, per column
    f = np.column_stack([np.zeros(len(i)), np.zeros(len(i)), -g * above])
    r = np.column_stack([np.zeros(len(i)), np.zeros(len(i)), np.ones(len(i))])
    P = particle_table(z, x=rng.uniform(0, L, n), frozen=frozen, S=virial_from_contacts(n, i, j, f, r))
    C = contacts_table(i, j, f, r, P.id.to_numpy())
    res = {}
    for stress in ("contact", "virial"):
        res[stress] = ds = profiles.coarse_grain(P, meta(L=(L, L), g=(0, 0, g)), C, kernel="gaussian", width_d=1.0,
                                                 stress=stress)
        assert ds.attrs["momentum_residual"] < 1e-3, stress
        # bulk sigma_zz = -(weight above z)/A (linear hydrostatic profile)
        z = ds.z.values
        bulk = (z > 4) & (z < nl - 4)
        want = g * per * (nl - z) / L**2
        # the ripple of the cut Gaussian (its e^-4.5 jump)
        assert np.max(np.abs(ds.sigma_zz.values[bulk] - want[bulk])) < 5e-4 * per * nl / L**2
    # the virial and contact fields agree in the bulk when w = d on a layered bed
    # (the centre spreading is a two-point rule whose error is the lattice ripple)
    z = res["contact"].z.values
    bulk = (z > 4) & (z < nl - 4)
    a, b = res["virial"].sigma_zz.values[bulk], res["contact"].sigma_zz.values[bulk]
    assert np.max(np.abs(a - b)) <= 5e-4 * np.abs(b).max()
    # and a narrow kernel (w = d/4) shows the centre-spreading error of cg.md D
    narrow = {s: profiles.coarse_grain(P, meta(L=(L, L), g=(0, 0, g)), C, kernel="gaussian", width_d=0.25, stress=s)
              for s in ("contact", "virial")}
    assert narrow["virial"].attrs["momentum_residual"] > 10 * narrow["contact"].attrs["momentum_residual"]


# ------------------------------------------------- per-particle form of the contact sums


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("dz_frac", [None, 1 / 2.7])
def test_contact_sums_per_particle_form_equals_pairwise_and_twin(name, dz_frac):
    """The per-particle form (contacts scattered into C_p, Chebyshev moments per cell) equals
    the pairwise loop and the twin to 1e-12, on the table path (default dz) and the direct
    path (dz not on the kernel's breakpoints), with a grid that cuts some particles' windows
    (clipped path); rows above every window are exactly zero, as in the pairwise sum."""
    rng = np.random.default_rng(12)
    pos, i, j, f, r = dense_bed(rng, n=120)
    width = 0.6
    dz = None if dz_frac is None else width * (1 / 3 if name == "heaviside" else dz_frac)
    kern, dz = cg.make_kernel(name, width, dz=dz)
    kp = kern.params(dz)
    n = len(pos)
    zp = np.concatenate([pos[:, 2], pos[:, 2]])
    poff = np.array([0, n, 2 * n])
    half = len(i) // 2
    ci, cj = i.copy(), j.copy()
    ci[half:] += n
    cj[half:] += n
    coff = np.array([0, half, len(i)])
    w, c = twin.kernel_wc(name, width, kern.cutoff)
    eps = cg.SMALL_RZ * kern.scale
    full = cg.make_grid(pos[:, 2].min(), pos[:, 2].max(), kern, dz)
    cut = cg.Grid(z0=full.z0 + 5 * dz, dz=dz, nz=full.nz - 9)  # windows of the lowest/highest particles cut
    res = []
    for grid in (full, cut):
        got = cg.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, poff, zp, coff, ci, cj, f, r)
        ref = contact_sums_pairwise(grid.z0, dz, grid.nz, kern.kind, kp, poff, zp, coff, ci, cj, f, r)
        want = twin.contact_sums(grid.z, name, w, c, kern.window, eps, coff, zp, ci, cj, f, r)
        assert relmax(got, ref) < 1e-12
        assert relmax(got, want) < 1e-12
        res.append(got)
    above = full.z > pos[:, 2].max() + kern.reach + dz
    assert above.any() and np.all(res[0][:, above] == 0.0)


def test_contact_sums_beta_z_components_are_total_force_sums():
    """sigma_az (xz yz zz) = sum_p F_p,a G(z - z_p), F_p the total contact force on p (frozen
    partners included): the pairwise form -sum_pairs f_a (G_j - G_i) regrouped (no small r_z)."""
    rng = np.random.default_rng(13)
    pos, i, j, f, r = dense_bed(rng, n=150, small=0)
    kern, dz = cg.make_kernel("gaussian", 0.7)
    kp = kern.params(dz)
    n = len(pos)
    grid = cg.make_grid(pos[:, 2].min(), pos[:, 2].max(), kern, dz)
    eps = cg.SMALL_RZ * kern.scale
    assert np.all(np.abs(r[:, 2]) >= eps)
    sig = cg.contact_sums(grid.z0, dz, grid.nz, kern.kind, kp, np.array([0, n]), pos[:, 2], np.array([0, len(i)]),
                          i, j, f, r)[0]
    F = np.zeros((n, 3))
    np.add.at(F, i, f)
    np.add.at(F, j, -f)
    w, c = twin.kernel_wc("gaussian", 0.7, kern.cutoff)
    U = grid.z[:, None] - pos[None, :, 2]
    G = (twin.cdf2("gaussian", U + dz / 2, w, c) - twin.cdf2("gaussian", U - dz / 2, w, c)) / dz
    want = G @ F  # (nz, 3): x, y, z force components
    assert relmax(sig[:, [4, 5, 2]], want) < 1e-12


# ---------------------------------------------------------------- streaming


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """The 252-sphere LAMMPS bed of tests/test_parse.py, parsed, then rewritten with row
    groups of 100 particle rows (frames of 252 rows straddle groups) and 40 contact rows."""
    import shutil
    import subprocess

    import pyarrow.parquet as pq
    from test_parse import LMP_INPUT

    from granflow.io.parse import parse_contacts, parse_particles

    if shutil.which("lmp") is None:
        pytest.fail("lmp not found: `make test` installs Debian's lammps package")
    d = tmp_path_factory.mktemp("stream")
    (d / "in.test").write_text(LMP_INPUT)
    subprocess.run(["lmp", "-in", "in.test", "-log", "log.test", "-screen", "none"], cwd=d, check=True, timeout=60)
    parse_particles(d / "p.dump", d / "p.parquet", metadata={"gravity": [0, 0, -9.81], "rho_p": 2500.0})
    parse_contacts(d / "c.dump", d / "c.parquet", particles_path=d / "p.parquet")
    for name, rows in (("p", 100), ("c", 40)):
        tab = pq.read_table(d / f"{name}.parquet")
        pq.write_table(tab, d / f"{name}_small_groups.parquet", row_group_size=rows)
    return d


def _assert_same_profiles(a, b, rtol=1e-12):
    assert set(a.data_vars) == set(b.data_vars)
    np.testing.assert_allclose(a["z"].values, b["z"].values, rtol=0, atol=1e-12 * np.abs(b["z"].values).max())
    for v in a.data_vars:
        x, y = a[v].values, b[v].values
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=v)
        # round-off is relative to the field's scale: a SEM's to its field's (the blocks cancel),
        # a stress component's to the largest component's (small xy sums cancel)
        name = v.removesuffix("_sem")
        base = np.stack([b[c].values for c in b.data_vars if c.startswith("sigma_") and not c.endswith("_sem")]) \
            if name.startswith("sigma_") else b[name].values
        scale = np.nanmax(np.abs(base)) if np.isfinite(base).any() else 1.0
        np.testing.assert_allclose(x, y, rtol=0, atol=rtol * max(scale, 1e-300), equal_nan=True, err_msg=v)
    for k, v in b.attrs.items():
        if isinstance(v, float):
            assert a.attrs[k] == pytest.approx(v, rel=1e-12, abs=1e-15, nan_ok=True), k
        else:
            assert a.attrs[k] == v, k


@pytest.mark.parametrize("stress,weighting,window", [("virial", "point", False), ("contact", "point", True),
                                                      ("virial", "volume", True)])
def test_streaming_equals_in_memory_twin_on_a_real_run(real_run, stress, weighting, window):
    import pyarrow.parquet as pq

    from granflow.cg.reference.inmemory import coarse_grain_in_memory

    meta = json.loads(pq.read_schema(real_run / "p.parquet").metadata[b"granflow"])
    P = pq.read_table(real_run / "p.parquet").to_pandas()
    C = pq.read_table(real_run / "c.parquet").to_pandas()
    assert P.step.nunique() == 7 and len(P) == 7 * 252 and len(C) > 0
    times = np.unique(P.time)
    kw = dict(kernel="gaussian", width_d=1.0, stress=stress, weighting=weighting, n_blocks=3,
              t_start=times[1] if window else None, t_end=times[5] if window else None)
    ref = coarse_grain_in_memory(P, meta, C if stress == "contact" else None, **kw)
    contacts = real_run / "c_small_groups.parquet" if stress == "contact" else None
    for chunk_rows in (300, 10**6):  # 2 frames a chunk (frames carried across row groups) / all at once
        got = profiles.coarse_grain(real_run / "p_small_groups.parquet", None, contacts, chunk_rows=chunk_rows, **kw)
        _assert_same_profiles(got, ref)
    assert got.attrs["n_snapshots"] == (5 if window else 7)
    # an unsorted table (rows shuffled) takes the sorting fallback and gives the same profiles
    shuffled = P.sample(frac=1.0, random_state=1)
    got = profiles.coarse_grain(shuffled, meta, C.sample(frac=1.0, random_state=2) if stress == "contact" else None,
                                chunk_rows=300, **kw)
    _assert_same_profiles(got, ref)


@pytest.mark.parametrize("weighting", ["point", "volume"])
def test_t_cell_streams_frame_by_frame_on_a_real_run(real_run, weighting):
    """T_cell of a LAMMPS bed does not depend on how its frames are chunked; it lies between
    0 and T_local (a cell's variance is at most the plane's), and one cell is T_local."""
    kw = dict(kernel="gaussian", width_d=1.0, weighting=weighting, n_blocks=3)
    path = real_run / "p_small_groups.parquet"
    ref = profiles.coarse_grain(path, chunk_rows=10**6, lateral_cell_d=2.0, **kw)
    _assert_same_profiles(profiles.coarse_grain(path, chunk_rows=300, lateral_cell_d=2.0, **kw), ref)
    ok = np.isfinite(ref.T_local.values)
    assert ref.attrs["cell_nx"] * ref.attrs["cell_ny"] > 1
    assert np.all(ref.T_cell.values[ok] >= 0) and np.all(ref.T_cell.values[ok] <= ref.T_local.values[ok] * (1 + 1e-12))
    assert np.mean(ref.T_cell.values[ok]) < np.mean(ref.T_local.values[ok])
    box = max(ref.attrs["area"] ** 0.5 / ref.attrs["d_ref"], 1.0) * 2  # wider than the box: one cell
    one = profiles.coarse_grain(path, chunk_rows=300, lateral_cell_d=box, **kw)
    np.testing.assert_allclose(one.T_cell.values[ok], one.T_local.values[ok], rtol=1e-10)


def test_streaming_reads_sorted_dumps_without_sorting(real_run, monkeypatch):
    """A `sort id` dump goes through the stream as it is: no fallback, no per-chunk sort."""
    from granflow.io import snapshots

    def no_sort(self):
        raise AssertionError("sorted particles.parquet was re-sorted")

    monkeypatch.setattr(snapshots.ParticleSource, "sorted_in_memory", no_sort)
    monkeypatch.setattr(snapshots.np, "lexsort", lambda *a, **k: no_sort(None))
    ds = profiles.coarse_grain(real_run / "p_small_groups.parquet", chunk_rows=300)
    assert ds.attrs["n_snapshots"] == 7
    assert ds.attrs["mass_error"] < 1e-12


@pytest.mark.parametrize("group_rows,chunk_rows,min_snap", [(64, 50, 2), (64, 50, 1), (64, 200, 3), (7, 20, 2),
                                                         (1000, 50, 2)])
def test_chunks_are_whole_frames_and_copy_only_the_carried_frame(tmp_path, group_rows, chunk_rows, min_snap):
    """ParticleSource.chunks on row groups that cut frames: every frame once, whole, in order,
    its rows as in the file; at least min_snapshots frames a chunk (bar the last); only
    the frames joined across a row-group boundary are copied, the rest are views."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from granflow.io import snapshots

    nframe, per = 40, 10
    step = np.repeat(np.arange(nframe) * 5, per)
    z = np.random.default_rng(0).uniform(size=step.size)
    ids = np.tile(np.arange(1, per + 1), nframe)
    pq.write_table(pa.table({"step": step, "id": ids, "z": z}), tmp_path / "p.parquet", row_group_size=group_rows)
    chunks = list(snapshots.ParticleSource(tmp_path / "p.parquet").chunks(
        ["z"], chunk_rows=chunk_rows, min_snapshots=min_snap, ahead=False))
    assert np.array_equal(np.concatenate([c.steps for c in chunks]), np.arange(nframe) * 5)
    assert np.array_equal(np.concatenate([c.cols["z"] for c in chunks]), z)
    for c in chunks:
        assert np.array_equal(np.diff(c.offsets), np.full(len(c.steps), per))
        assert np.array_equal(c.cols["step"][c.offsets[:-1]], c.steps)
    assert all(len(c.steps) >= min_snap for c in chunks[:-1])
    copied = sum(c.rows for c in chunks[:-1] if c.cols["z"].base is None)
    n_groups = -(-step.size // group_rows)
    if chunk_rows <= group_rows and group_rows >= (min_snap + 2) * per:  # a head and a body in each group
        assert copied <= (n_groups - 1) * min_snap * per
        assert any(c.cols["z"].base is not None for c in chunks[1:])


def test_chunks_sort_ids_within_a_frame_and_refuse_a_twin(tmp_path):
    """Frames in step order with ids out of order inside them (not a `sort id` dump): each
    chunk comes out sorted by id, its rows moved with their ids; an id twice in a frame is an
    InputError naming the id and the step."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from granflow.errors import InputError
    from granflow.io import snapshots

    nframe, per = 6, 10
    step = np.repeat(np.arange(nframe) * 5, per)
    ids = np.concatenate([np.random.default_rng(k).permutation(per) + 1 for k in range(nframe)])
    z = step * 1e-3 + ids * 0.1
    pq.write_table(pa.table({"step": step, "id": ids, "z": z}), tmp_path / "p.parquet", row_group_size=25)
    chunks = list(snapshots.ParticleSource(tmp_path / "p.parquet").chunks(["z"], chunk_rows=20, min_snapshots=2,
                                                                          ahead=False))
    got_ids = np.concatenate([c.cols["id"] for c in chunks])
    assert np.array_equal(got_ids, np.tile(np.arange(1, per + 1), nframe))
    assert np.array_equal(np.concatenate([c.cols["z"] for c in chunks]),
                          np.repeat(np.arange(nframe) * 5e-3, per) + got_ids * 0.1)
    ids[23] = ids[22]  # frame 2 (step 10) holds one id twice
    pq.write_table(pa.table({"step": step, "id": ids, "z": z}), tmp_path / "twin.parquet", row_group_size=25)
    with pytest.raises(InputError, match=rf"atom id {ids[22]} appears twice at step 10"):
        list(snapshots.ParticleSource(tmp_path / "twin.parquet").chunks(["z"], chunk_rows=20, ahead=False))


def test_netcdf_write_gives_the_file_that_to_netcdf_gives(real_run, tmp_path):
    """granflow.io.netcdf.write (definitions first, then the data) against xarray's to_netcdf on a
    real profiles.nc: the same dimensions, variables in order, dtypes, attributes (fill values
    and `coordinates` included), storage and data."""
    import netCDF4

    from granflow.io import cf, netcdf

    ds = profiles.coarse_grain(real_run / "p.parquet", attrs={"parameters": {"V": 0.1, "L": [6, 5]}, "seed": 3},
                               lateral_cell_d=2.0)
    out = cf.profiles(ds.copy())
    out.to_netcdf(tmp_path / "xarray.nc", engine="netcdf4", encoding=cf.encoding(out))
    netcdf.write(out, tmp_path / "fast.nc", encoding=cf.encoding(out))

    def contents(path):
        with netCDF4.Dataset(path) as f:
            return (f.data_model, {k: len(d) for k, d in f.dimensions.items()},
                    [(k, repr(f.getncattr(k))) for k in f.ncattrs()],
                    [(n, v.dtype, v.dimensions, [(k, repr(v.getncattr(k))) for k in v.ncattrs()], v.chunking(),
                      v.filters(), np.ma.filled(v[...], np.nan).tobytes()) for n, v in f.variables.items()])

    want = contents(tmp_path / "xarray.nc")
    # every field and its SEM, and z, time, time_bnds
    assert len(want[3]) == 2 * len(cf.FIELDS) + 3 and any(k == "_FillValue" for k, _ in want[3][0][3])
    assert contents(tmp_path / "fast.nc") == want


def test_read_ahead_produces_the_next_chunk_while_the_caller_holds_this_one():
    """snapshots.read_ahead: same items in order, the next one built on the reader thread
    before it is asked for, and a producer's error raised at the item where it occurred."""
    import threading

    from granflow.io.snapshots import read_ahead

    assert list(read_ahead(iter(range(7)))) == list(range(7))
    started = [threading.Event() for _ in range(3)]
    where = []

    def producer():
        for k in range(3):
            started[k].set()
            where.append(threading.current_thread().name)
            yield k
        raise ValueError("frame 3 is broken")

    got = []
    with pytest.raises(ValueError, match="frame 3 is broken"):
        for k in read_ahead(producer()):
            got.append(k)
            if k < 2:  # the producer is already at item k + 1, before the caller asks for it
                assert started[k + 1].wait(timeout=10)
    assert got == [0, 1, 2]
    assert all(name.startswith("granflow-read") for name in where)


def test_streamed_contact_naming_a_particle_not_in_the_snapshot_is_refused(real_run, tmp_path):
    """A contact end whose id is not among its step's particle rows: InputError naming the
    end, the id and the step (the first such contact in file order; end i before end j)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from granflow.errors import InputError

    tab = pq.read_table(real_run / "c.parquet")
    steps = tab.column("step").to_numpy()
    j = tab.column("j").to_numpy().copy()
    q = int(np.flatnonzero(steps == np.unique(steps)[3])[2])  # a contact of the 4th snapshot
    j[q] = 10**6
    bad = tab.set_column(tab.schema.get_field_index("j"), "j", pa.array(j))
    pq.write_table(bad, tmp_path / "c.parquet", row_group_size=40)
    with pytest.raises(InputError, match=rf"contacts: particle j=1000000 at step {int(steps[q])} is not in "
                                         "particles.parquet"):
        profiles.coarse_grain(real_run / "p_small_groups.parquet", None, tmp_path / "c.parquet", stress="contact",
                              chunk_rows=300)


def test_streamed_contact_whose_dz_disagrees_with_the_heights_is_refused(real_run, tmp_path):
    """A contact whose branch dz is not z_i - z_j (here off by 1 % of a diameter, ten times
    the tolerance): InputError naming its step and pair, whichever chunk it falls in."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from granflow.errors import InputError

    tab = pq.read_table(real_run / "c.parquet")
    steps, dz = tab.column("step").to_numpy(), tab.column("dz").to_numpy().copy()
    d = float(pq.read_table(real_run / "p.parquet", columns=["diameter"]).column(0).to_numpy().mean())
    q = int(np.flatnonzero(steps == np.unique(steps)[4])[5])  # a contact of the 5th snapshot
    dz[q] += 0.01 * d
    bad = tab.set_column(tab.schema.get_field_index("dz"), "dz", pa.array(dz))
    pq.write_table(bad, tmp_path / "c.parquet", row_group_size=40)
    i, j = int(tab.column("i")[q].as_py()), int(tab.column("j")[q].as_py())
    for chunk_rows in (300, 10**6):
        with pytest.raises(InputError, match=rf"contacts: step {int(steps[q])} pair i={i} j={j}: dz="):
            profiles.coarse_grain(real_run / "p_small_groups.parquet", None, tmp_path / "c.parquet",
                                  stress="contact", chunk_rows=chunk_rows)
    # the file as written (dz = z_i - z_j to round-off) passes the same check
    pq.write_table(tab, tmp_path / "c.parquet", row_group_size=40)
    profiles.coarse_grain(real_run / "p_small_groups.parquet", None, tmp_path / "c.parquet", stress="contact",
                          chunk_rows=300)
