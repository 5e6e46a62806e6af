"""Checks of the values of parsed particle frames: non-finite numbers, non-positive
diameters or masses, an atom id twice in one frame, timesteps that repeat or decrease.

Vectorised: one pass per column on the good path; the slow search for the offending row
runs only on failure, and the message names the file, frame, timestep, file line and
column (docs/bad_input.md lists them).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from granflow.io.bindump import BinFrame, where_row
from granflow.io.parquet import FLOAT_COLUMNS, to_numpy
from granflow.io.textdump import DumpFormatError, Frame, file_line, where_frame


def row_where(path, frames: list[Frame], counts: list[int], row: int, column: str | None):
    """'<file>: frame k (timestep s), line L of the file (atom line l), column c (name)'
    (a binary dump's frame: atom row and byte offset, granflow.io.bindump.where_row)."""
    ends = np.cumsum(counts)
    k = int(np.searchsorted(ends, row, side="right"))
    fr = frames[k]
    line = row - (int(ends[k - 1]) if k else 0) + 1
    if isinstance(fr, BinFrame):
        return where_row(path, fr, line - 1, column)
    text = f"{where_frame(path, fr)}, line {file_line(path, fr.offset) + line} of the file " \
           f"(atom line {line})"
    if column is not None and column in fr.columns:
        text += f", column {fr.columns.index(column) + 1} ({column})"
    return text


def check_particles(path, tab: pa.Table, frames: list[Frame], counts: list[int],
                     mapping: dict) -> None:
    """Refuse non-finite values, non-positive diameters or masses and an atom id twice
    in one frame; the message names the frame, the line and the column."""
    arrays = {c: to_numpy(tab.column(c)) for c in FLOAT_COLUMNS if c in mapping}
    with np.errstate(over="ignore", invalid="ignore"):
        total = sum(float(np.add.reduce(a)) for a in arrays.values())
    if not np.isfinite(total):  # NaN and inf propagate through a sum (or it overflowed)
        for c, a in arrays.items():
            bad = ~np.isfinite(a)
            if bad.any():
                row = int(np.argmax(bad))
                raise DumpFormatError(
                    f"{row_where(path, frames, counts, row, mapping[c])}: value {float(a[row])!r} "
                    "is not finite")
    for c in ("diameter", "mass"):
        a = arrays[c]
        if a.size and not a.min() > 0:
            row = int(np.argmax(~(a > 0)))
            raise DumpFormatError(
                f"{row_where(path, frames, counts, row, mapping[c])}: {c} {float(a[row])!r} is not "
                "positive")
    ids = to_numpy(tab.column("id"))
    off = 0
    for n in counts:
        seg = ids[off:off + n]
        if n > 1 and not (seg[1:] > seg[:-1]).all():  # sorted (dump_modify sort id): no twins
            order = np.argsort(seg, kind="stable")
            srt = seg[order]
            twin = np.flatnonzero(srt[1:] == srt[:-1])
            if twin.size:
                row = off + int(order[twin[0] + 1])
                raise DumpFormatError(
                    f"{row_where(path, frames, counts, row, mapping['id'])}: atom id "
                    f"{int(srt[twin[0]])} appears twice in the frame")
        off += n


# ---------------------------------------------------------------------------------------
# particles


def step_problem(path, fr: Frame, last_step: int | None) -> str:
    """'' or why the frame's timestep cannot follow the previous frame's (`last_step`)."""
    if last_step is None or fr.step > last_step:
        return ""
    return (f"{where_frame(path, fr)}: timestep {fr.step} "
            f"{'repeats' if fr.step == last_step else 'is below'} the previous "
            f"frame's ({last_step}): timesteps must increase (two runs in one dump?)")
