"""Local structure of a packing: Steinhardt bond order q6 and the crystalline fraction.

A monodisperse bed sheared for long enough orders: grains form crystal nuclei whose number
grows with the bed's volume, the bed compacts (z_plate falls under a fixed P) and its stress
ratio drops. These functions tell an ordering bed from an amorphous one, frame by frame.

Per grain i with neighbours j within `rc` (periodic where the box is):

    q_lm(i) = (1 / N_i) sum_j Y_lm(r_ij)                      l = 6, m = -6..6
    q6(i)   = sqrt(4 pi / 13 sum_m |q_lm(i)|^2)                (Steinhardt et al. 1983)
    d6(i,j) = Re sum_m q_lm(i) q_lm(j)* / (|q_l(i)| |q_l(j)|)   bond coherence in [-1, 1]

A bond is solid when d6 > 0.7 and a grain crystalline when it has at least 7 solid bonds
(ten Wolde, Ruiz-Montero and Frenkel 1996). Perfect lattices with their first shell:
q6 = 0.5745 (fcc, 12 neighbours), 0.3536 (simple cubic, 6), every grain crystalline; a
random gas or a jammed amorphous packing has few or no crystalline grains. `rc` should fall
in g(r)'s first minimum: 1.35 d for a dense monodisperse packing.
"""

from __future__ import annotations

import numpy as np
import scipy.special as sp
from scipy.spatial import cKDTree

__all__ = ["L", "D6_SOLID", "N_SOLID_BONDS", "RC_D", "bond_order", "crystalline", "bulk_mask",
           "bulk_order"]

L = 6
D6_SOLID = 0.7
N_SOLID_BONDS = 7
RC_D = 1.35


def _ylm(m: int, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    if hasattr(sp, "sph_harm_y"):           # scipy >= 1.15
        return sp.sph_harm_y(L, m, theta, phi)
    return sp.sph_harm(m, L, phi, theta)    # pragma: no cover (older scipy)


def _pairs(pos: np.ndarray, lengths: tuple, rc: float) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour pairs (i < j) within rc and their separation vectors, minimum image on the
    axes whose length is given (None: not periodic)."""
    p = np.array(pos, dtype=float, copy=True)
    size = []
    for k, length in enumerate(lengths):
        if length is None:
            lo = p[:, k].min()
            p[:, k] -= lo
            size.append(p[:, k].max() + 4.0 * rc)  # wider than the points: no wrap
        else:
            p[:, k] %= length
            size.append(float(length))
    tree = cKDTree(p, boxsize=size)
    pairs = tree.query_pairs(rc, output_type="ndarray")
    dv = p[pairs[:, 1]] - p[pairs[:, 0]]
    for k, length in enumerate(lengths):
        if length is not None:
            dv[:, k] -= length * np.round(dv[:, k] / length)
    return pairs, dv


def bond_order(pos: np.ndarray, lengths: tuple, rc: float) -> dict[str, np.ndarray]:
    """q6 per grain, its unit q_6m vector, the neighbour count and the pairs (module doc).

    pos: (n, 3) centres; lengths: the box length along x, y, z, or None for an open axis.
    """
    pos = np.asarray(pos, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must be (n, 3), got {pos.shape}")
    n = len(pos)
    pairs, dv = _pairs(pos, tuple(lengths), float(rc))
    r = np.linalg.norm(dv, axis=1)
    theta = np.arccos(np.clip(dv[:, 2] / np.where(r > 0, r, 1.0), -1.0, 1.0))
    phi = np.arctan2(dv[:, 1], dv[:, 0])
    q = np.zeros((n, 2 * L + 1), dtype=complex)
    for k, m in enumerate(range(-L, L + 1)):
        y = _ylm(m, theta, phi)             # Y_lm(-r) = Y_lm(r) for even l: both ends alike
        np.add.at(q[:, k], pairs[:, 0], y)
        np.add.at(q[:, k], pairs[:, 1], y)
    nb = np.bincount(pairs.ravel(), minlength=n).astype(float)
    q /= np.maximum(nb, 1.0)[:, None]
    norm = np.linalg.norm(q, axis=1)
    q6 = np.sqrt(4.0 * np.pi / (2 * L + 1)) * norm
    unit = q / np.where(norm > 0, norm, 1.0)[:, None]
    return {"q6": q6, "unit": unit, "neighbours": nb, "pairs": pairs}


def crystalline(order: dict[str, np.ndarray]) -> np.ndarray:
    """Grains with at least N_SOLID_BONDS bonds of coherence d6 > D6_SOLID (bool per grain)."""
    pairs, unit = order["pairs"], order["unit"]
    d6 = np.real(np.sum(unit[pairs[:, 0]] * np.conj(unit[pairs[:, 1]]), axis=1))
    solid = pairs[d6 > D6_SOLID]
    count = np.bincount(solid.ravel(), minlength=len(unit))
    return count >= N_SOLID_BONDS


def bulk_mask(z: np.ndarray, flowing: np.ndarray, d: float, edge_d: float = 3.0) -> np.ndarray:
    """The flowing grains more than edge_d diameters d from the lowest and highest flowing
    centre (bool per grain)."""
    z = np.asarray(z, dtype=float)
    flowing = np.asarray(flowing, dtype=bool)
    lo, hi = z[flowing].min(), z[flowing].max()
    return flowing & (z > lo + edge_d * d) & (z < hi - edge_d * d)


def bulk_order(pos: np.ndarray, lengths: tuple, d: float, flowing: np.ndarray,
               edge_d: float = 3.0) -> dict[str, float]:
    """Mean q6, crystalline fraction and mean neighbour count of the flowing grains more than
    edge_d grain diameters from the lowest and highest flowing centre (the walls order the
    grains beside them; every grain, walls included, counts as a neighbour)."""
    order = bond_order(pos, lengths, RC_D * d)
    xtal = crystalline(order)
    bulk = bulk_mask(np.asarray(pos, dtype=float)[:, 2], flowing, d, edge_d)
    if not bulk.any():
        raise ValueError(f"no flowing grain more than {edge_d:g} d from both edges")
    return {"q6": float(order["q6"][bulk].mean()),
            "crystalline_fraction": float(xtal[bulk].mean()),
            "neighbours": float(order["neighbours"][bulk].mean()), "n_bulk": int(bulk.sum())}
