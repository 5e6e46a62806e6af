"""Granular temperature at a lateral scale: how much of the velocity fluctuation lives at
wavelengths longer than a cell.

A temperature is a variance about a mean velocity, and which mean is a choice of scale.
profiles.nc's T is taken about the time-mean flow of each height, averaged over the whole
periodic plane; T_local about each snapshot's plane mean. Both keep every fluctuation
shorter than the box, so a larger box, which holds longer modes, is agitated more at
the same local physics, and no small box can reproduce a big one's T unless the
fluctuations are correlated over much less than the small box.

Here the plane is cut into n x n cells of side (lx / n, ly / n) (or nx x ny) and the
height into slabs; per snapshot s and cell c of slab k (mass m, momentum j, kinetic trace
e = sum m |v|^2):

    kth_n(k, s) = sum_c [ e_c - |j_c|^2 / m_c ]        (cells with m_c > 0)
    T_n(k)      = < kth_n(k, s) >_s / (3 < m(k, s) >_s)

the mass-weighted variance of the velocity about each cell's own mean in that snapshot,
per component (T_1 is T_local's slab analogue). T_n falls as n grows: the difference
T_n - T_2n is the agitation between the scales lx / 2n and lx / n. The time-mean form,
about each cell's mean over all snapshots,

    T_time_n(k) = sum_c [ <e_c> - |<j_c>|^2 / <m_c> ] / (3 <m(k)>)

adds the swings of the cells' mean velocities over the window; with n = 1 it is the
profiles' T.

The correlation of the fluctuations themselves (`LateralCorrelation`): with dv the
velocity about the slab's plane mean in each frame, and the plane cut into a fine grid of
cells (side h) carrying each cell's mass M and fluctuation momentum P = sum m dv,

    C(r) = sum_(pairs i != j, same slab, lateral separation r) m_i m_j dv_i . dv_j
           / sum_(same pairs) m_i m_j

(periodic separations, from the grid's FFT autocorrelations of P and M less each grain's
own term at zero lag), normalised by the mass-weighted <|dv|^2>. C(r) on the grid's lags
carries the cell's blur of h; its decay says over how far the grains move together.

Both accumulate over the frames of a run, one frame at a time (memory: their cells, not
the frames).
"""

from __future__ import annotations

import numpy as np

__all__ = ["LateralAgitation", "LateralCorrelation"]


class _Plane:
    """The periodic plane (lengths, lower corner) and the slabs [z_edges[k], z_edges[k+1])
    that both accumulators cut a frame into."""

    def __init__(self, lengths: tuple[float, float], origin: tuple[float, float], z_edges: np.ndarray):
        self.lengths = (float(lengths[0]), float(lengths[1]))
        self.origin = (float(origin[0]), float(origin[1]))
        self.z_edges = np.asarray(z_edges, dtype=float)
        if self.z_edges.ndim != 1 or len(self.z_edges) < 2 or np.any(np.diff(self.z_edges) <= 0):
            raise ValueError("z_edges must be increasing, at least two of them")
        self.nslab = len(self.z_edges) - 1

    def _grains(self, x, y, z, vx, vy, vz, m):
        """The grains inside the slabs: slab index k, fractional lateral position (fx, fy)
        in [0, 1), velocity (3, n) and mass."""
        x, y, z, vx, vy, vz, m = (np.asarray(a, dtype=float) for a in (x, y, z, vx, vy, vz, m))
        k = np.searchsorted(self.z_edges, z, side="right") - 1
        keep = (k >= 0) & (k < self.nslab)
        fx = np.mod((x[keep] - self.origin[0]) / self.lengths[0], 1.0)
        fy = np.mod((y[keep] - self.origin[1]) / self.lengths[1], 1.0)
        return k[keep], fx, fy, np.stack([vx[keep], vy[keep], vz[keep]]), m[keep]

    @staticmethod
    def _cell(k, fx, fy, nx: int, ny: int) -> np.ndarray:
        """Flat index (slab, cell x, cell y) of each grain on nx x ny cells."""
        cx = np.minimum((fx * nx).astype(np.intp), nx - 1)
        cy = np.minimum((fy * ny).astype(np.intp), ny - 1)
        return (k * nx + cx) * ny + cy


class LateralAgitation(_Plane):
    """Sums for T_n and T_time_n over frames, for the cell counts `cells` on slabs
    [z_edges[k], z_edges[k+1]).

    cells: each entry n (n x n cells) or (nx, ny) (nx along x, ny along y); the results
    are keyed by the entries as given. lengths: the periodic lengths (lx, ly); origin: the
    box's lower corner (x, y)."""

    def __init__(self, cells: list, lengths: tuple[float, float], origin: tuple[float, float],
                 z_edges: np.ndarray):
        self._shape = {n: (tuple(int(k) for k in n) if isinstance(n, tuple) else (int(n), int(n))) for n in cells}
        if any(min(sh) < 1 or len(sh) != 2 for sh in self._shape.values()):
            raise ValueError(f"cell counts must be at least 1, got {list(cells)}")
        super().__init__(lengths, origin, z_edges)
        self.cells = list(self._shape)
        self.kth: dict = {n: [] for n in self.cells}  # per entry of cells, per frame (nslab,)
        self.mass: list[np.ndarray] = []              # per frame (nslab,)
        # time sums per cell: (5, nslab * nx * ny): m, jx, jy, jz, e
        self.cell_sums = {n: np.zeros((5, self.nslab * nx * ny)) for n, (nx, ny) in self._shape.items()}

    def add(self, x, y, z, vx, vy, vz, m) -> None:
        """One frame's grains (those outside the slabs are ignored)."""
        k, fx, fy, v, m = self._grains(x, y, z, vx, vy, vz, m)
        weights = (m, m * v[0], m * v[1], m * v[2], m * (v * v).sum(axis=0))
        self.mass.append(np.bincount(k, weights=m, minlength=self.nslab))
        for n, (nx, ny) in self._shape.items():
            cell = self._cell(k, fx, fy, nx, ny)
            s = np.stack([np.bincount(cell, weights=w, minlength=self.nslab * nx * ny) for w in weights])
            self.cell_sums[n] += s
            self.kth[n].append(_about_mean(s).reshape(self.nslab, nx * ny).sum(axis=1))

    @property
    def frames(self) -> int:
        return len(self.mass)

    def _frame_ratio(self, frames, axis) -> dict:
        """<kth_n> / (3 <m>) over the frames selected, per slab (axis 0) or all together (None)."""
        sel = slice(None) if frames is None else frames
        mass = np.asarray(self.mass)[sel].sum(axis=axis)
        return {n: np.asarray(self.kth[n])[sel].sum(axis=axis) / (3.0 * mass) for n in self.cells}

    def _time_ratio(self, per_slab: bool) -> dict:
        """T_time_n per slab or all slabs together."""
        mass = np.asarray(self.mass).sum(axis=0)
        out = {}
        for n in self.cells:
            about = _about_mean(self.cell_sums[n]).reshape(self.nslab, -1).sum(axis=1)
            out[n] = about / (3.0 * mass) if per_slab else float(about.sum() / (3.0 * mass.sum()))
        return out

    def temperature(self, frames: slice | np.ndarray | None = None) -> dict:
        """T_n per slab (n -> (nslab,)) over all frames, or those `frames` select."""
        return self._frame_ratio(frames, axis=0)

    def temperature_time(self) -> dict:
        """T_time_n per slab (n -> (nslab,)): about each cell's mean over all frames."""
        return self._time_ratio(per_slab=True)

    def bulk(self, frames: slice | np.ndarray | None = None) -> dict:
        """T_n over all slabs together (mass-weighted)."""
        return {n: float(v) for n, v in self._frame_ratio(frames, axis=None).items()}

    def bulk_time(self) -> dict:
        """T_time_n over all slabs together (mass-weighted)."""
        return self._time_ratio(per_slab=False)

    def bulk_sem(self, blocks: int = 5) -> dict:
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


class LateralCorrelation(_Plane):
    """C(r) of the velocity fluctuations about each slab's plane mean, over frames.

    lengths, origin: the periodic plane (lx, ly) and its lower corner; z_edges: the slabs;
    grid_side: the target side of the grid's cells (each length holds a whole number)."""

    def __init__(self, lengths: tuple[float, float], origin: tuple[float, float], z_edges: np.ndarray,
                 grid_side: float):
        super().__init__(lengths, origin, z_edges)
        if not grid_side > 0:
            raise ValueError(f"grid_side must be positive, got {grid_side}")
        self.shape = tuple(max(1, int(round(length / grid_side))) for length in self.lengths)
        self.num = np.zeros(self.shape)   # sum over lags of P . P autocorrelation
        self.den = np.zeros(self.shape)   # the same for M
        self.self_num = 0.0               # sum m^2 |dv|^2 (each grain with itself, zero lag)
        self.self_den = 0.0               # sum m^2
        self.var_num = 0.0                # sum m |dv|^2
        self.var_den = 0.0                # sum m
        self.frames = 0

    def add(self, x, y, z, vx, vy, vz, m) -> None:
        """One frame's grains (those outside the slabs are ignored)."""
        k, fx, fy, v, m = self._grains(x, y, z, vx, vy, vz, m)
        mass = np.bincount(k, weights=m, minlength=self.nslab)
        mean = np.stack([np.bincount(k, weights=m * c, minlength=self.nslab) for c in v]) / np.where(
            mass > 0, mass, 1.0)
        dv = v - mean[:, k]
        nx, ny = self.shape
        cell = self._cell(k, fx, fy, nx, ny)
        size = self.nslab * nx * ny
        grid_m = np.bincount(cell, weights=m, minlength=size).reshape(self.nslab, nx, ny)
        f = np.fft.rfft2(grid_m)
        den = np.abs(f) ** 2
        num = np.zeros_like(den)
        for c in dv:
            f = np.fft.rfft2(np.bincount(cell, weights=m * c, minlength=size).reshape(self.nslab, nx, ny))
            num += np.abs(f) ** 2
        self.num += np.fft.irfft2(num.sum(axis=0), s=self.shape)
        self.den += np.fft.irfft2(den.sum(axis=0), s=self.shape)
        e = (dv**2).sum(axis=0)
        self.self_num += float(np.sum(m * m * e))
        self.self_den += float(np.sum(m * m))
        self.var_num += float(np.sum(m * e))
        self.var_den += float(np.sum(m))
        self.frames += 1

    def correlation(self, r_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r, C(r) / C(0)) in the bins r_edges of the periodic lateral separation (the
        bins' pair-weighted mean separation; NaN where a bin holds no lag). C(0) is the
        mass-weighted <|dv|^2>; lags up to half of each length."""
        nx, ny = self.shape
        ix = np.minimum(np.arange(nx), nx - np.arange(nx)) * self.lengths[0] / nx
        iy = np.minimum(np.arange(ny), ny - np.arange(ny)) * self.lengths[1] / ny
        r = np.hypot(ix[:, None], iy[None, :])
        num, den = self.num.copy(), self.den.copy()
        num[0, 0] -= self.self_num
        den[0, 0] -= self.self_den
        b = np.digitize(r.ravel(), r_edges) - 1
        ok = (b >= 0) & (b < len(r_edges) - 1)
        nb = len(r_edges) - 1
        sn = np.bincount(b[ok], weights=num.ravel()[ok], minlength=nb)
        sd = np.bincount(b[ok], weights=den.ravel()[ok], minlength=nb)
        sr = np.bincount(b[ok], weights=(den * r).ravel()[ok], minlength=nb)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.where(sd > 0, sn / sd, np.nan) / (self.var_num / self.var_den)
            rm = np.where(sd > 0, sr / sd, np.nan)
        return rm, c
