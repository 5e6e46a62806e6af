"""The closures the steady solver runs, and the small interface they share.

A closure turns the state the solver holds (mu(z), p(z), phi(z) on the solver's nodes z)
into the fluidity g(z) = gamma_dot / mu >= 0 (s-1). The solver
(granflow.solver.core) owns the stress, the phi iteration, the velocity and the root find
on the plate stress; a closure owns only the constitutive law and its wall conditions:

    class Closure(Protocol):
        name: str
        phi_law: PhiLaw          # phi(I), iterated with p to convergence by the solver
        normal_ratio: float      # p / (-sigma_zz): the mean pressure over the balance's stress
        wall: WallLaw            # slip at rough walls (and the fluidity condition there)
        mu_s: float              # yield stress ratio (the friction wall law's too)
        mu_max: float            # the stress ratio above which it has no steady state
        def fluidity(self, z, mu, p, phi, spec, walls) -> np.ndarray: ...
        def params(self) -> dict: ...

- `LocalClosure`: a local mu(I) law, g = I(mu) sqrt(p / rho_p) / (d mu) point by point
  (granflow.rheology: the linear law mu = mu_s + b I, or Jop et al. 2006 with mu_2, I_0);
  no flow where mu <= mu_s.
- `NGFClosure`: nonlocal granular fluidity (Kamrin & Koval 2012; Henann & Kamrin 2013),
  -A^2 d^2 g'' + k g = k g_loc, k = |mu - mu_s|, g_loc of the linear law, solved by
  second-order finite differences on the nodes (uniform spacing) as one tridiagonal
  system (scipy solve_banded). Wall conditions (`WallLaw.fluidity`): ``flux`` (g' = 0 at
  a rough wall) or ``local`` (g = g_loc(mu, p) of the wall's own stress); a free surface
  has zero flux. `a2_factor` and `gloc_factor` (positive fields, default 1) multiply A^2
  and g_loc node by node: the hooks a learned correction uses (granflow.solver.learned).

d in every law is the grains' mass-weighted mean diameter (FlowSpec.d_mean), the length of
the DEM's I. p in every law is the mean pressure -tr(sigma)/3, the DEM's p; the momentum
balance gives sigma_zz, and `normal_ratio` = p / (-sigma_zz) (a constant fitted on training
cases, granflow.solver.fit: the normal-stress differences of the DEM) turns one into the other.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.linalg import solve_banded

from granflow import rheology as rh
from granflow.errors import InputError

PHI_MIN = 0.2  # floor of phi(I): a dilute surface layer is outside a dense-flow law


@dataclass(frozen=True)
class PhiLaw:
    """phi(I) = phi_c - a I, clipped to [PHI_MIN, phi_c] (da Cruz et al. 2005)."""

    phi_c: float
    a: float

    def __call__(self, I):
        I = np.nan_to_num(np.asarray(I, float), nan=0.0, posinf=1e6)
        return np.clip(self.phi_c - self.a * np.maximum(I, 0.0), PHI_MIN, self.phi_c)


@dataclass(frozen=True)
class WallLaw:
    """Rough-wall law: the slip speed of the material at a wall, |v_material - v_wall|, per
    wall kind (``lattice``: the plate flows' square layers of frozen grains; ``amorphous``:
    the chute's base, the vertical chute's walls), with one coefficient per kind
    (``slip_coef``, dimensionless), and the fluidity condition a nonlocal closure takes there (``flux`` or
    ``local``). ``slip_law``:

    - ``navier``: v_slip = l d |gamma_dot_w|, slip length l (diameters);
    - ``friction``: v_slip = k sqrt(p_w / rho_p) max(mu_w - mu_s, 0), the wall layer as a
      local law of its own, mu_w = mu_s + I_w / k with the wall's inertial number
      I_w = v_slip / sqrt(p_w / rho_p) (a velocity jump across one grain): no slip where the
      wall's stress ratio is below yield."""

    slip_coef: dict = field(default_factory=lambda: {"lattice": 0.0, "amorphous": 0.0})
    fluidity: str = "flux"
    slip_law: str = "navier"

    def slip(self, kind: str | None) -> float:
        return 0.0 if kind is None else float(self.slip_coef.get(kind, 0.0))

    def slip_speed(self, kind, gd_w: float, mu_w: float, p_w: float, spec, mu_s: float) -> float:
        c = self.slip(kind)
        if c == 0.0:
            return 0.0
        if self.slip_law == "navier":
            return c * spec.d_mean * abs(gd_w)
        if self.slip_law == "friction":
            return c * math.sqrt(max(p_w, 0.0) / spec.rho_p) * max(mu_w - mu_s, 0.0)
        raise InputError(f"wall law: slip_law {self.slip_law!r} is not navier | friction")


@runtime_checkable
class Closure(Protocol):
    """What the solver asks of a closure (module docstring)."""

    name: str
    phi_law: PhiLaw
    wall: WallLaw
    mu_s: float
    mu_max: float
    normal_ratio: float

    def fluidity(self, z: np.ndarray, mu: np.ndarray, p: np.ndarray, phi: np.ndarray, spec,
                 walls: tuple) -> np.ndarray: ...

    def params(self) -> dict: ...


@dataclass(frozen=True)
class LocalClosure:
    """Local mu(I): ``law`` "linear" (mu_s, b) or "jop" (mu_s, mu_2, I_0)."""

    law: str
    mu_s: float
    phi_law: PhiLaw
    wall: WallLaw = field(default_factory=WallLaw)
    b: float = math.nan
    mu_2: float = math.nan
    I_0: float = math.nan
    normal_ratio: float = 1.0
    name: str = "local"

    def __post_init__(self):
        if self.law not in ("linear", "jop"):
            raise InputError(f"closure {self.name}: local law {self.law!r} is not linear | jop")

    @property
    def mu_max(self) -> float:
        return self.mu_2 if self.law == "jop" else math.inf

    def inertial(self, mu):
        if self.law == "linear":
            return rh.I_linear(mu, self.mu_s, self.b)
        return rh.I_of_mu(mu, self.mu_s, self.mu_2, self.I_0)

    def fluidity(self, z, mu, p, phi, spec, walls):
        mu = np.asarray(mu, float)
        I = self.inertial(mu)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(mu > self.mu_s, rh.fluidity_of_I(I, mu, p, spec.d_mean, spec.rho_p), 0.0)
        return np.nan_to_num(g, nan=0.0)

    def params(self) -> dict:
        out = {"kind": "local", "law": self.law, "mu_s": self.mu_s, "normal_ratio": self.normal_ratio}
        out.update({"b": self.b} if self.law == "linear" else {"mu_2": self.mu_2, "I_0": self.I_0})
        return {**out, "phi_law": asdict(self.phi_law), "wall": asdict(self.wall)}


def fluidity_matrix(h: float, c2, k) -> np.ndarray:
    """Banded (1, 1) matrix of -c2 g'' + k g on uniform nodes of spacing h (rows 1..n-2;
    the end rows are the boundary conditions' and are overwritten by the caller).
    c2 may be a field (node by node)."""
    n = k.size
    c = np.broadcast_to(np.asarray(c2, float), (n,)) / (h * h)
    ab = np.zeros((3, n))
    ab[1] = 2 * c + k
    ab[0, 2:] = -c[1:-1]   # upper: coefficient of g[i+1] in row i
    ab[2, :-2] = -c[1:-1]  # lower: coefficient of g[i-1] in row i
    return ab


def solve_fluidity(h: float, c2, k, rhs, lo: tuple, hi: tuple) -> np.ndarray:
    """-c2 g'' + k g = rhs with ("flux", None) (mirror ghost node: g'' = 2 (g_1 - g_0)/h^2)
    or ("value", g_w) at each end."""
    n = k.size
    ab = fluidity_matrix(h, c2, k)
    b = np.array(rhs, float)
    c = np.broadcast_to(np.asarray(c2, float), (n,)) / (h * h)
    for end, (kind, val) in ((0, lo), (n - 1, hi)):
        nb_band = (0, 1) if end == 0 else (2, n - 2)
        if kind == "value":
            ab[1, end] = 1.0
            ab[nb_band] = 0.0
            b[end] = val
        else:
            ab[1, end] = 2 * c[end] + k[end]
            ab[nb_band] = -2 * c[end]
    return solve_banded((1, 1), ab, b, check_finite=False)


@dataclass(frozen=True)
class NGFClosure:
    """Nonlocal granular fluidity with the linear local law (mu_s, b) and amplitude A."""

    mu_s: float
    b: float
    A: float
    phi_law: PhiLaw
    wall: WallLaw = field(default_factory=WallLaw)
    normal_ratio: float = 1.0
    name: str = "ngf"
    mu_max: float = math.inf

    def g_loc(self, mu, p, spec):
        return rh.g_loc(mu, p, self.mu_s, self.b, spec.d_mean, spec.rho_p)

    def fluidity(self, z, mu, p, phi, spec, walls, *, a2_factor=1.0, gloc_factor=1.0):
        mu, p = np.asarray(mu, float), np.asarray(p, float)
        h = float(z[1] - z[0])
        k = np.abs(mu - self.mu_s)
        gl = self.g_loc(mu, p, spec) * gloc_factor
        c2 = (self.A * spec.d_mean) ** 2 * np.asarray(a2_factor, float)
        bcs = []
        for end, kind in ((0, walls[0]), (-1, walls[1])):
            if kind is None or self.wall.fluidity == "flux":
                bcs.append(("flux", None))
            else:
                bcs.append(("value", float(gl[end])))
        g = solve_fluidity(h, c2, k, k * gl, bcs[0], bcs[1])
        return np.maximum(g, 0.0)

    def params(self) -> dict:
        return {"kind": "ngf", "mu_s": self.mu_s, "b": self.b, "A": self.A,
                "normal_ratio": self.normal_ratio,
                "phi_law": asdict(self.phi_law), "wall": asdict(self.wall)}


def from_params(doc: dict, name: str | None = None):
    """A closure from its `params()` record (closures.json)."""
    try:
        phi = PhiLaw(**doc["phi_law"])
        wall = WallLaw(slip_coef=dict(doc["wall"]["slip_coef"]), fluidity=doc["wall"]["fluidity"],
                       slip_law=doc["wall"].get("slip_law", "navier"))
        if doc["kind"] == "local":
            extra = ({"b": doc["b"]} if doc["law"] == "linear"
                     else {"mu_2": doc["mu_2"], "I_0": doc["I_0"]})
            return LocalClosure(law=doc["law"], mu_s=doc["mu_s"], phi_law=phi, wall=wall,
                                normal_ratio=doc.get("normal_ratio", 1.0), name=name or "local",
                                **extra)
        if doc["kind"] == "ngf":
            return NGFClosure(mu_s=doc["mu_s"], b=doc["b"], A=doc["A"], phi_law=phi, wall=wall,
                              normal_ratio=doc.get("normal_ratio", 1.0), name=name or "ngf")
    except (KeyError, TypeError) as exc:
        raise InputError(f"closure {name or '?'}: record lacks or mistypes {exc}") from None
    raise InputError(f"closure {name or '?'}: kind {doc.get('kind')!r} is not local | ngf")
