"""Granular temperature at a lateral scale: how much of the velocity fluctuation lives at
wavelengths longer than a cell.

A temperature is a variance about a mean velocity, and which mean is a choice of scale.
profiles.nc's T is taken about the time-mean flow of each height, averaged over the whole
periodic plane; T_local about each snapshot's plane mean. Both keep every fluctuation
shorter than the box, so a larger box, which holds longer modes, is agitated more at
the same local physics, and no small box can reproduce a big one's T unless the
fluctuations are correlated over much less than the small box (issue 14.3).

Here the plane is cut into n x n cells of side (lx / n, ly / n) and slabs of thickness h;
per snapshot s and cell c of slab k (mass m, momentum j, kinetic trace e = sum m |v|^2):

    kth_n(k, s) = sum_c [ e_c - |j_c|^2 / m_c ]        (cells with m_c > 0)
    T_n(k)      = < kth_n(k, s) >_s / (3 < m(k, s) >_s)

the mass-weighted variance of the velocity about each cell's own mean in that snapshot,
per component (T_1 is T_local's slab analogue). T_n falls as n grows: the difference
T_n - T_2n is the agitation between the scales lx / 2n and lx / n. The time-mean form,
about each cell's mean over all snapshots,

    T_time_n(k) = sum_c [ <e_c> - |<j_c>|^2 / <m_c> ] / (3 <m(k)>)

adds the swings of the cells' mean velocities over the window; with n = 1 it is the
profiles' T.

`LateralAgitation` accumulates these over the frames of a run, one frame at a time
(memory: its cells, not its frames).
"""

from __future__ import annotations

import numpy as np

__all__ = ["LateralAgitation"]


class LateralAgitation:
    """Sums for T_n and T_time_n over frames, for cell counts `cells` (n per periodic
    direction) on slabs [z_edges[k], z_edges[k+1]).

    lengths: the periodic lengths (lx, ly); origin: the box's lower corner (x, y)."""

    def __init__(self, cells: list[int], lengths: tuple[float, float], origin: tuple[float, float],
                 z_edges: np.ndarray):
        if any(int(n) < 1 for n in cells):
            raise ValueError(f"cell counts must be at least 1, got {list(cells)}")
        self.cells = [int(n) for n in cells]
        self.lengths = (float(lengths[0]), float(lengths[1]))
        self.origin = (float(origin[0]), float(origin[1]))
        self.z_edges = np.asarray(z_edges, dtype=float)
        if self.z_edges.ndim != 1 or len(self.z_edges) < 2 or np.any(np.diff(self.z_edges) <= 0):
            raise ValueError("z_edges must be increasing, at least two of them")
        self.nslab = len(self.z_edges) - 1
        self.kth: dict[int, list[np.ndarray]] = {n: [] for n in self.cells}  # per frame (nslab,)
        self.mass: list[np.ndarray] = []                                      # per frame (nslab,)
        # time sums per cell: (5, nslab * n * n): m, jx, jy, jz, e
        self.cell_sums = {n: np.zeros((5, self.nslab * n * n)) for n in self.cells}

    def add(self, x, y, z, vx, vy, vz, m) -> None:
        """One frame's grains (those outside the slabs are ignored)."""
        x, y, z, vx, vy, vz, m = (np.asarray(a, dtype=float) for a in (x, y, z, vx, vy, vz, m))
        k = np.searchsorted(self.z_edges, z, side="right") - 1
        keep = (k >= 0) & (k < self.nslab)
        k, x, y, vx, vy, vz, m = k[keep], x[keep], y[keep], vx[keep], vy[keep], vz[keep], m[keep]
        fx = np.mod((x - self.origin[0]) / self.lengths[0], 1.0)
        fy = np.mod((y - self.origin[1]) / self.lengths[1], 1.0)
        weights = (m, m * vx, m * vy, m * vz, m * (vx * vx + vy * vy + vz * vz))
        self.mass.append(np.bincount(k, weights=m, minlength=self.nslab))
        for n in self.cells:
            cx = np.minimum((fx * n).astype(np.intp), n - 1)
            cy = np.minimum((fy * n).astype(np.intp), n - 1)
            cell = (k * n + cx) * n + cy
            size = self.nslab * n * n
            s = np.stack([np.bincount(cell, weights=w, minlength=size) for w in weights])
            self.cell_sums[n] += s
            self.kth[n].append(_about_mean(s).reshape(self.nslab, n * n).sum(axis=1))

    @property
    def frames(self) -> int:
        return len(self.mass)

    def temperature(self, frames: slice | np.ndarray | None = None) -> dict[int, np.ndarray]:
        """T_n per slab (n -> (nslab,)) over all frames, or those `frames` select."""
        sel = slice(None) if frames is None else frames
        mass = np.asarray(self.mass)[sel].sum(axis=0)
        return {n: np.asarray(self.kth[n])[sel].sum(axis=0) / (3.0 * mass) for n in self.cells}

    def temperature_time(self) -> dict[int, np.ndarray]:
        """T_time_n per slab (n -> (nslab,)): about each cell's mean over all frames."""
        mass = np.asarray(self.mass).sum(axis=0)
        return {n: _about_mean(self.cell_sums[n]).reshape(self.nslab, n * n).sum(axis=1) / (3.0 * mass)
                for n in self.cells}

    def bulk(self, frames: slice | np.ndarray | None = None) -> dict[int, float]:
        """T_n over all slabs together (mass-weighted)."""
        sel = slice(None) if frames is None else frames
        mass = np.asarray(self.mass)[sel].sum()
        return {n: float(np.asarray(self.kth[n])[sel].sum() / (3.0 * mass)) for n in self.cells}

    def bulk_time(self) -> dict[int, float]:
        """T_time_n over all slabs together (mass-weighted)."""
        mass = np.asarray(self.mass).sum()
        return {n: float(_about_mean(self.cell_sums[n]).sum() / (3.0 * mass)) for n in self.cells}

    def bulk_sem(self, blocks: int = 5) -> dict[int, float]:
        """The standard error of `bulk` from `blocks` consecutive blocks of frames."""
        if self.frames < 2 * blocks:
            return {n: float("nan") for n in self.cells}
        parts = [self.bulk(b) for b in np.array_split(np.arange(self.frames), blocks)]
        return {n: float(np.std([p[n] for p in parts], ddof=1) / np.sqrt(blocks)) for n in self.cells}


def _about_mean(s: np.ndarray) -> np.ndarray:
    """e - |j|^2 / m per cell of sums s = (m, jx, jy, jz, e); 0 where a cell is empty."""
    m = s[0]
    has = m > 0
    jj = s[1] ** 2 + s[2] ** 2 + s[3] ** 2
    return np.where(has, s[4] - jj / np.where(has, m, 1.0), 0.0)
