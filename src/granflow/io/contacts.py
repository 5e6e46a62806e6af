"""LAMMPS pair-force ``dump local`` -> contacts.parquet (granflow.io.parse is the stage).

Columns after ``index``, positionally: atom i, atom j, normal force on i (x, y, z),
tangential force on i (x, y, z). ``fx fy fz`` = normal + tangential force on i from j;
``dx dy dz`` = r_i - r_j with the minimum image in the periodic directions (periodicity
and box lengths from the contact frame's ``BOX BOUNDS``), positions from
particles.parquet at the same step. Each pair is stored once per step with i < j: an
entry (j, i) is flipped (i <-> j, f -> -f, d -> -d); duplicates of a pair in one step are
dropped (first kept); entries with a total force of exactly zero (pairs inside the
neighbour cutoff but not touching) are dropped.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from granflow.io.framecheck import check_columns
from granflow.io.parquet import CONTACT_SCHEMA, AtomicParquet, base_meta
from granflow.io.textdump import (
    DumpFormatError,
    Frame,
    Peekable,
    file_line,
    iter_frames,
    log,
    read_block,
    truncated_last,
    where_frame,
)

_CONTACT_NAMES = ["index", "i", "j", "fnx", "fny", "fnz", "ftx", "fty", "ftz"]


class _Positions:
    """Particle positions per step from particles.parquet, read row group by row group."""

    def __init__(self, path):
        self.path = Path(path)
        self.pf = pq.ParquetFile(self.path, page_checksum_verification=True)
        self.ranges = []
        for g in range(self.pf.num_row_groups):
            col = self.pf.metadata.row_group(g).column(0)  # 'step' is column 0
            st = col.statistics
            if st is None or not st.has_min_max:
                self.ranges = None
                break
            self.ranges.append((st.min, st.max))
        self.cache_groups: tuple = ()
        self.cache: pa.Table | None = None

    def at(self, step: int):
        """Return (ids sorted, xyz[n,3]) at `step`, or None when no frame has that step."""
        if self.ranges is None:
            groups = tuple(range(self.pf.num_row_groups))
        else:
            groups = tuple(g for g, (lo, hi) in enumerate(self.ranges) if lo <= step <= hi)
        if not groups:
            return None
        if groups != self.cache_groups:
            self.cache = self.pf.read_row_groups(list(groups), columns=["step", "id", "x", "y", "z"])
            self.cache_groups = groups
        steps = self.cache.column("step").to_numpy()
        sel = np.flatnonzero(steps == step)
        if sel.size == 0:
            return None
        ids = self.cache.column("id").to_numpy()[sel]
        xyz = np.column_stack([self.cache.column(c).to_numpy()[sel] for c in "xyz"])
        order = np.argsort(ids, kind="stable")
        return ids[order], xyz[order]


def _contact_table(path, fr: Frame, tab: pa.Table, pos: _Positions, stats: dict) -> pa.Table:
    i_f = tab.column("i").to_numpy()
    j_f = tab.column("j").to_numpy()
    i = i_f.astype(np.int64)
    j = j_f.astype(np.int64)
    if np.any(i != i_f) or np.any(j != j_f):
        raise DumpFormatError(f"{where_frame(path, fr)}: atom ids (columns 2, 3 after 'index') are "
                              "not integers; is the dump's column order index i j fn ft?")
    f = np.column_stack([tab.column(a).to_numpy() + tab.column(b).to_numpy()
                         for a, b in (("fnx", "ftx"), ("fny", "fty"), ("fnz", "ftz"))])
    finite = np.isfinite(f).all(axis=1)
    if not finite.all():
        row = int(np.argmin(finite))
        line = file_line(path, fr.offset) + row + 1
        raise DumpFormatError(f"{where_frame(path, fr)}, line {line} of the file (entry line "
                              f"{row + 1}): contact force {f[row].tolist()} is not finite")
    keep = np.any(f != 0.0, axis=1)
    stats["zero_force"] += int(np.count_nonzero(~keep))
    self_pair = i == j
    if np.any(self_pair & keep):
        log.warning("%s: %d self-image contacts (i == j) dropped", where_frame(path, fr),
                    int(np.count_nonzero(self_pair & keep)))
        keep &= ~self_pair
    i, j, f = i[keep], j[keep], f[keep]
    flip = i > j
    i, j = np.where(flip, j, i), np.where(flip, i, j)
    f = np.where(flip[:, None], -f, f)
    if i.size:
        key = i * (int(j.max()) + 1) + j
        _, first = np.unique(key, return_index=True)  # sorted by (i, j), first kept
        stats["duplicates"] += int(i.size - first.size)
        i, j, f = i[first], j[first], f[first]
    xyz_at = pos.at(fr.step)
    if xyz_at is None:
        raise DumpFormatError(
            f"{where_frame(path, fr)}: no particle frame at timestep {fr.step} in {pos.path}; "
            "write the particle and contact dumps at the same steps")
    ids, xyz = xyz_at
    d = np.empty((i.size, 3))
    if i.size:
        ki = np.minimum(np.searchsorted(ids, i), ids.size - 1)
        kj = np.minimum(np.searchsorted(ids, j), ids.size - 1)
        bad = np.concatenate([i[ids[ki] != i], j[ids[kj] != j]])
        if bad.size:
            raise DumpFormatError(
                f"{where_frame(path, fr)}: atom id(s) {sorted(set(bad.tolist()))[:10]} of the "
                f"contact dump are not in the particle frame at timestep {fr.step} of "
                f"{pos.path}")
        d = xyz[ki] - xyz[kj]
        for a in range(3):
            if fr.boundary and fr.boundary[a] == "pp":
                length = fr.box[a][1] - fr.box[a][0]
                d[:, a] -= length * np.rint(d[:, a] / length)
    n = i.size
    return pa.Table.from_pydict({
        "step": pa.array(np.full(n, fr.step, dtype=np.int64)), "i": i, "j": j,
        "fx": f[:, 0], "fy": f[:, 1], "fz": f[:, 2],
        "dx": d[:, 0], "dy": d[:, 1], "dz": d[:, 2]}, schema=CONTACT_SCHEMA)


def parse_contacts(dump_path, out_path, *, particles_path, metadata: dict | None = None,
                   allow_truncated: bool = False) -> dict:
    """Convert a LAMMPS `dump local` of pair forces (docs/outputs.md) to contacts.parquet.

    Columns after ``index``: i, j, normal force on i (xyz), tangential force on i (xyz).
    Branch vectors come from ``particles_path`` (particles.parquet) at the same step.
    Returns ``{"n_frames", "n_rows", "bytes", "seconds", "dropped_frames", "duplicates",
    "zero_force"}`` (duplicates: pair entries removed as repeats; zero_force: entries with
    an exactly zero total force removed).
    """
    path = Path(dump_path)
    t0 = _time.perf_counter()
    pos = _Positions(particles_path)
    frames = Peekable(iter_frames(path, "ENTRIES"))
    out = AtomicParquet(out_path, CONTACT_SCHEMA)
    stats = {"duplicates": 0, "zero_force": 0}
    try:
        n_frames = n_rows = dropped = 0
        first = None
        boxes = []
        for fr in frames:
            if not fr.complete:
                truncated_last(path, fr, None, frames, allow_truncated)
                dropped += 1
                break
            check_columns(path, fr)  # the columns are read by position: no name twice
            if len(fr.columns) < len(_CONTACT_NAMES):
                raise DumpFormatError(
                    f"{where_frame(path, fr)}: 'ITEM: ENTRIES {' '.join(fr.columns)}' has "
                    f"{len(fr.columns)} columns; need index, i, j, normal force xyz, "
                    "tangential force xyz (docs/outputs.md)")
            names = _CONTACT_NAMES + [f"extra{k}" for k in range(len(fr.columns) - 9)]
            types = {c: pa.float64() for c in names}
            types["index"] = pa.int64()
            tab = read_block(path, fr, names, types)
            if tab.num_rows < fr.n:
                truncated_last(path, fr, tab.num_rows, frames, allow_truncated)
                dropped += 1
                break
            ctab = _contact_table(path, fr, tab, pos, stats)
            out.write(ctab)
            first = first or fr
            boxes.append(fr.box)
            n_frames += 1
            n_rows += ctab.num_rows
        if first is None:
            raise DumpFormatError(f"{path}: no complete frame in the dump")
        meta = base_meta(first, metadata)
        if any(b != boxes[0] for b in boxes):
            meta["boxes"] = boxes
        meta.update(n_frames=n_frames, source=str(path), particles=str(particles_path),
                    **stats)
        out.commit(meta)
    except BaseException:
        out.abort()
        raise
    finally:
        frames.close()  # stop the read-ahead thread and close the file now
    return {"n_frames": n_frames, "n_rows": n_rows, "bytes": path.stat().st_size,
            "seconds": _time.perf_counter() - t0, "dropped_frames": dropped, **stats}


# ---------------------------------------------------------------------------------------
# command line
