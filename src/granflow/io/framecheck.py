"""Consistency of a dump's frames: box bounds, atom positions, atom count, columns.

A LAMMPS binary dump carries no checksum, so a flipped bit in a frame's header is found
only by what the header must agree with. `FrameChecker.check` refuses, naming the file,
the frame (index and timestep) and the bound:

- a box bound that is not finite, or lo >= hi;
- atoms outside the box by more than TOL_D largest diameters plus TOL_L of the box
  length (LAMMPS wraps periodic atoms only at reneighbouring, so they stray by up to
  half the neighbour skin, 0.1 d in granflow's inputs);
- in a binary dump (the workflow's particles.bin), a periodic (or fixed, ``f``) bound
  that differs from the first frame's: granflow's flows never change those bounds, and
  the coarse-graining uses the first frame's box (its lateral area sets phi); a
  shrink-wrapped bound (``s``, ``m``) may move;
- in a binary dump, an atom count other than the first frame's (granflow's flows
  neither add nor lose atoms: `thermo_modify lost error`). A text dump may come from
  any LAMMPS input (insertion, fix deform): only the per-frame checks apply to it;
- a column name twice in one frame (`check_columns`).

What it cannot see: a flip that keeps a bound within the tolerance (a low mantissa bit:
a relative change below about 1e-3 of the box), a flip in an atom's value that stays
finite and inside the box, and a flip in a shrink-wrapped bound that stays beyond the
atoms (docs/trust.md).
"""

from __future__ import annotations

import math

import numpy as np

from granflow.io.bindump import BinFrame
from granflow.io.textdump import DumpFormatError, Frame, where_frame

TOL_D = 1.0     # largest diameters an atom may lie outside its box
TOL_L = 0.01    # and this fraction of the box length
FIXED = ("p", "f")  # boundary letters whose bounds stay put


def check_columns(path, fr: Frame) -> None:
    """Refuse a frame whose column names repeat (a corrupt or hand-made header): of a
    particle dump (columns read by name) or a contact dump (read by position)."""
    seen = set()
    for j, c in enumerate(fr.columns):
        if c in seen:
            item = "ATOMS" if "id" in fr.columns else "ENTRIES"
            raise DumpFormatError(f"{where_frame(path, fr)}: column {c!r} appears twice in "
                                  f"'ITEM: {item} {' '.join(fr.columns)}' (column {j + 1})")
        seen.add(c)


class FrameChecker:
    """Checks each frame of one dump against itself and against the first frame."""

    def __init__(self, path):
        self.path = path
        self.first: Frame | None = None

    def check(self, frames: list[Frame], counts: list[int], x: np.ndarray, y: np.ndarray,
              z: np.ndarray, diameter: np.ndarray) -> None:
        """`x`, `y`, `z`, `diameter`: the rows of `frames`, counts[k] rows of frame k."""
        if not frames:
            return
        starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.int64)
        nonempty = np.asarray(counts) > 0
        lo_hi = []
        for a in (x, y, z):
            if a.size:
                s = starts[nonempty]
                mins = np.full(len(frames), np.nan)
                maxs = np.full(len(frames), np.nan)
                mins[nonempty] = np.minimum.reduceat(a, s)
                maxs[nonempty] = np.maximum.reduceat(a, s)
            else:
                mins = maxs = np.full(len(frames), np.nan)
            lo_hi.append((mins, maxs))
        dmax = np.full(len(frames), 0.0)
        if diameter.size:
            dmax[nonempty] = np.maximum.reduceat(diameter, starts[nonempty])
        for k, fr in enumerate(frames):
            self._one(fr, counts[k], [(lo_hi[d][0][k], lo_hi[d][1][k]) for d in range(3)],
                      float(dmax[k]))

    def _one(self, fr: Frame, n: int, span, dmax: float) -> None:
        at = where_frame(self.path, fr)
        box = fr.box
        for d, axis in enumerate("xyz"):
            lo, hi = box[d]
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise DumpFormatError(f"{at}: box {axis} bounds [{lo!r}, {hi!r}] are not finite "
                                      "(a corrupt header)")
            if not lo < hi:
                raise DumpFormatError(f"{at}: box {axis} bounds [{lo!r}, {hi!r}]: lo is not "
                                      "below hi (a corrupt header)")
            amin, amax = span[d]
            if n and math.isfinite(amin):
                tol = TOL_D * dmax + TOL_L * (hi - lo)
                if amin < lo - tol or amax > hi + tol:
                    raise DumpFormatError(
                        f"{at}: atoms at {axis} from {amin:.6g} to {amax:.6g}, outside the box "
                        f"{axis} bounds [{lo:.6g}, {hi:.6g}] by more than {tol:.3g} (a corrupt "
                        "box bound or position)")
        if not isinstance(fr, BinFrame):
            return  # a text dump may come from any LAMMPS input (insertion, fix deform)
        if self.first is None:
            self.first = fr
            return
        f0 = self.first
        where0 = where_frame(self.path, f0)
        if fr.n != f0.n:
            raise DumpFormatError(f"{at}: {fr.n} atoms, but {where0} has {f0.n} (granflow's "
                                  "flows keep every atom; one of the headers is corrupt)")
        for d, axis in enumerate("xyz"):
            letters = (fr.boundary[d] if fr.boundary else "pp")
            for side, name in ((0, "lo"), (1, "hi")):
                if letters[side] in FIXED and fr.box[d][side] != f0.box[d][side]:
                    raise DumpFormatError(
                        f"{at}: box {axis}{name} = {fr.box[d][side]!r}, but {where0} has "
                        f"{f0.box[d][side]!r}; a {'periodic' if letters[side] == 'p' else 'fixed'} "
                        "bound does not move in granflow's flows (the coarse-graining uses the "
                        "first frame's box): one of the two frames is corrupt")
