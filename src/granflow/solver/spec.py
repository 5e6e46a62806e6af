"""What a continuum user knows about a case, read from its record (granflow.config.case.Case).

`FlowSpec.from_case` takes only the case's parameters and its geometry (how much material
there is), never a DEM profile:

- flow and the driving: the plate speed V and normal stress P (plate flows), the
  inclination theta (chute), the wall stress P (vertical chute), gravity g;
- the grains: d, rho_p and the composition (polydispersity, or size_ratio and
  fraction_large). The length of the inertial number is the mixture's mass-weighted mean
  diameter, the `d_mean` profiles.nc uses for I: d <(1 + w u)^4> / <(1 + w u)^3> for
  diameters d (1 + w u), u uniform in [-1, 1]; (sum n_i d_i^4) / (sum n_i d_i^3) for a
  number fraction f of grains of diameter r d;
- the amount of material: the solid height h_s = (solid volume) / (box area) =
  n_flowing v_mean / (lx ly), from the case's derived geometry (granflow.config.sweep.geometry,
  the grains the run holds); a record without geometry gives h_s = 0.6 h_d d. The bed
  height H follows from h_s = integral of phi dz over the bed, with the solver's phi.

Walls: plate flows are sheared between two square layers of frozen grains (`lattice`);
the chute's base and the vertical chute's two walls are amorphous layers (`amorphous`,
granflow.config.basepack). A wall law (granflow.solver.closures.WallLaw) is fitted per kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from granflow.errors import InputError

FLOWS = ("couette", "gravity_shear", "chute", "bidisperse_shear", "vertical_chute")
PLATE_FLOWS = ("couette", "gravity_shear", "bidisperse_shear")
PHI_FALLBACK = 0.6  # granflow.config.sweep.PHI_0: the packing the sweep sizes a bed with


@dataclass(frozen=True)
class FlowSpec:
    """One case as the continuum solver sees it (SI units)."""

    name: str
    flow: str
    d: float            # length unit: the grains' diameter parameter d
    d_mean: float       # mass-weighted mean diameter: the length of I
    rho_p: float
    g: float            # gravity magnitude (0 for couette)
    h_s: float          # solid height: solid volume per unit area, m
    V: float = math.nan       # plate speed (plate flows)
    P: float = math.nan       # plate / wall normal stress
    theta: float = math.nan   # chute inclination, degrees

    @property
    def plate(self) -> bool:
        return self.flow in PLATE_FLOWS

    @property
    def walls(self) -> tuple[str, str | None]:
        """Wall kind at the base and at the top (None: a free surface)."""
        if self.flow in PLATE_FLOWS:
            return "lattice", "lattice"
        if self.flow == "chute":
            return "amorphous", None
        return "amorphous", "amorphous"

    @classmethod
    def from_case(cls, case) -> FlowSpec:
        """From a granflow.config.case.Case (case.yaml or granflow.config.sweep.expand)."""
        p, dv = dict(case.parameters), dict(case.derived or {})
        where = f"case {case.name}"
        if case.flow not in FLOWS:
            raise InputError(f"{where}: flow {case.flow!r} is not one the solver knows "
                             f"({', '.join(FLOWS)})")

        def need(key):
            v = p.get(key)
            if v is None or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise InputError(f"{where}: parameters.{key} = {v!r}: the solver needs a "
                                 "positive number")
            return float(v)

        d, rho_p = need("d"), need("rho_p")
        w = float(p.get("polydispersity") or 0.0)
        if case.flow == "bidisperse_shear":
            r, f = need("size_ratio"), float(p.get("fraction_large", 0.0))
            n3, n4 = (1 - f) + f * r ** 3, (1 - f) + f * r ** 4
            v_mean = math.pi * d ** 3 / 6 * n3
            d_mean = d * n4 / n3
        else:
            # <(1 + w u)^k> for u uniform in [-1, 1]
            m3 = 1 + w * w
            m4 = 1 + 2 * w * w + w ** 4 / 5
            v_mean = math.pi * d ** 3 / 6 * m3
            d_mean = d * m4 / m3
        geo = dv.get("geometry") or {}
        if all(k in geo for k in ("n_flow", "lx", "ly")):
            h_s = float(geo["n_flow"]) * v_mean / (float(geo["lx"]) * float(geo["ly"]))
        else:
            h_s = PHI_FALLBACK * need("h_d") * d
        kw = {"name": case.name, "flow": case.flow, "d": d, "d_mean": d_mean, "rho_p": rho_p, "h_s": h_s}
        if case.flow == "couette":
            return cls(**kw, g=0.0, V=need("V"), P=need("P"))
        if case.flow in PLATE_FLOWS:
            return cls(**kw, g=need("g"), V=need("V"), P=need("P"))
        if case.flow == "chute":
            th = need("theta")
            if th >= 90:
                raise InputError(f"{where}: parameters.theta = {th:g} deg: an incline needs "
                                 "theta < 90")
            return cls(**kw, g=need("g"), theta=th)
        return cls(**kw, g=need("g"), P=need("P"))
