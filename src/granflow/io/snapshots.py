"""Particle and contact snapshots read a few frames at a time (the coarse-graining's input).

`ParticleSource` wraps particles.parquet (or an in-memory table) and yields `Chunk`s: a
run of *whole* snapshots, sorted by (step, id), holding only the columns asked for. A
parquet file is read row group by row group; a frame that straddles two row groups (the
parser closes a group after ~128k rows, not on a frame boundary) is carried over to the
next chunk, so memory holds about `chunk_rows` rows (and at least `min_snapshots` frames)
whatever the number of snapshots. Only that carried frame is copied (joined to the first
frames of the next group, `_split`); the rest of a group goes out as views of its columns.

Sorting: `dump_modify sort id` writes each frame sorted by id and the parser keeps the
frames in step order, so nothing is re-sorted. Each chunk is checked (one numba pass over
step and id, `_frames`, which also finds the frames): ids out of order inside a frame are
sorted within that chunk; steps out of order across the file (a hand-made table,
concatenated files) raise `Unsorted`, and `ParticleSource.sorted_in_memory` is the
fallback, which holds the whole table.

`ContactSource` gives the contacts of a set of steps (contacts.parquet row groups chosen
by their step statistics), in file order within a step.

Reading ahead: `ParticleSource.chunks` builds the next chunk (row-group reads, numpy
columns, the carry-over and the order check) on a reader thread while the caller works on
the current one. pyarrow, numpy's copies and the coarse-graining kernels (numba, nogil)
release the GIL, so reading overlaps the sums; memory holds one chunk more.
"""

from __future__ import annotations

import json
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from numba import njit

from granflow.errors import InputError

__all__ = ["CHUNK_ROWS", "Chunk", "ParticleSource", "ContactSource", "Unsorted", "read_meta", "read_ahead"]

CHUNK_ROWS = 1 << 17  # ~131k particle rows per chunk (a parse row group): ~20 MB of columns


class Unsorted(Exception):
    """The table's steps are not in order: stream it only after sorting (in memory)."""


@dataclass
class Chunk:
    """Whole snapshots: steps (n,), offsets (n+1,) row ranges, cols name -> (rows,) array."""

    steps: np.ndarray
    offsets: np.ndarray
    cols: dict

    @property
    def rows(self) -> int:
        return int(self.offsets[-1])


def checked_read(read, what: str, group: int):
    """`read()` of one row group; a page whose CRC-32 fails (or any other read error of
    pyarrow) is an InputError naming the file and the row group."""
    try:
        return read()
    except OSError as exc:
        why = " ".join(str(exc).split())[:200]
        if "checksum" in why.lower():
            raise InputError(f"{what}: corrupt row group {group}: {why} (the file changed after "
                             "it was written; re-run its parse)") from None
        raise InputError(f"{what}: cannot read row group {group} ({why})") from None


def read_meta(path: str | Path) -> dict:
    """The `granflow` metadata (box, periodic, gravity, rho_p, ...) of a parquet file."""
    import pyarrow.parquet as pq

    try:
        kv = pq.read_schema(path).metadata or {}
    except OSError as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise InputError(f"{path}: not a readable parquet file "
                         f"({' '.join(str(exc).split())[:200]})") from None
    raw = kv.get(b"granflow")
    if raw is None:
        raise InputError(f"{path}: parquet metadata key 'granflow' (box, periodic, gravity, rho_p) is missing; "
                         "write the file with `granflow parse`")
    digest = kv.get(b"granflow_sha256")
    if digest is not None:  # files written before the digest existed carry none
        import hashlib

        if hashlib.sha256(raw).hexdigest().encode() != digest:
            raise InputError(f"{path}: corrupt: its 'granflow' metadata (box, gravity, rho_p, ...) "
                             "does not match its SHA-256 (the file changed after it was written; "
                             "re-run its parse)")
    try:
        return json.loads(raw)
    except ValueError as exc:
        raise InputError(f"{path}: corrupt: its 'granflow' metadata is not JSON ({exc})") from None


def _concat(parts: list[dict]) -> dict:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _concat_into(parts: list[dict], bufs: dict) -> dict:
    """`_concat` into the arrays of `bufs` (name -> 1-d array, grown as needed and kept
    there): the result is views, valid until the next call with the same `bufs`. A chunk's
    join then writes into memory that earlier chunks already touched (a fresh array of
    hundreds of MB costs more in page faults than the copy itself)."""
    if len(parts) == 1:
        return parts[0]
    n = sum(len(next(iter(p.values()))) for p in parts)
    out = {}
    for k in parts[0]:
        dtype = np.result_type(*[p[k].dtype for p in parts])
        buf = bufs.get(k)
        if buf is None or buf.shape[0] < n or buf.dtype != dtype:
            buf = bufs[k] = np.empty(max(n, int(1.25 * n)), dtype)
        out[k] = np.concatenate([p[k] for p in parts], out=buf[:n])
    return out


def _take(cols: dict, sl) -> dict:
    return {k: v[sl] for k, v in cols.items()}


_END = object()


def read_ahead(items: Iterator) -> Iterator:
    """The items of `items`, each produced on a reader thread while the caller holds the previous one.

    Exceptions of the producer are raised here, at the item where they occurred."""
    items = iter(items)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="granflow-read") as pool:
        nxt = pool.submit(next, items, _END)
        while True:
            item = nxt.result()
            if item is _END:
                return
            nxt = pool.submit(next, items, _END)
            yield item


class ParticleSource:
    """particles.parquet (path) or a table (pandas DataFrame) as a stream of snapshot chunks."""

    def __init__(self, data, what: str = "particles"):
        self.what = what
        self._pf = None
        self._df = None
        if isinstance(data, (str, Path)):
            import pyarrow.parquet as pq

            self.what = str(data)
            self._path = data
            self._pf = pq.ParquetFile(data, page_checksum_verification=True)
            self.columns = list(self._pf.schema_arrow.names)
        else:
            self._df = data
            self.columns = list(data.columns)

    def sorted_in_memory(self) -> "ParticleSource":
        """The fallback for a table whose steps are out of order: all of it, sorted by (step, id)."""
        df = self._pf.read().to_pandas() if self._pf is not None else self._df
        src = ParticleSource(df.sort_values(["step", "id"], kind="stable"), self.what)
        return src

    def _n_groups(self, chunk_rows: int) -> int:
        """Row groups of the file, or `chunk_rows`-row slices of the table."""
        return self._pf.num_row_groups if self._pf is not None else max(1, -(-len(self._df) // chunk_rows))

    def _group(self, g: int, columns: list[str], chunk_rows: int, pf=None) -> dict:
        """Row group g's columns as numpy arrays, decoded on one thread (the reader runs
        beside the kernels' threads); pf: the ParquetFile to read it with (a thread's own)."""
        if self._pf is not None:
            tab = checked_read(lambda: (pf or self._pf).read_row_group(g, columns=columns, use_threads=False),
                                self.what, g)
            return {c: tab.column(c).to_numpy() for c in columns}
        part = self._df.iloc[g * chunk_rows:(g + 1) * chunk_rows]
        return {c: part[c].to_numpy() for c in columns}

    def _groups(self, columns: list[str], chunk_rows: int) -> Iterator[dict]:
        for g in range(self._n_groups(chunk_rows)):
            yield self._group(g, columns, chunk_rows)

    def map_groups(self, columns: list[str], fn, *, chunk_rows: int = CHUNK_ROWS, workers: int = 2) -> list:
        """[fn(part) for each row group], on `workers` threads, in file order.

        A part is a `Chunk` of one row group's rows (a table: `chunk_rows` rows) whose first
        and last frames may be cut by its edges: for reductions that combine (min, max,
        sums) across a frame's pieces. Decoding and numba kernels release the GIL, so the
        groups are read in parallel. Raises Unsorted when a step comes after a larger one."""
        cols = list(dict.fromkeys(["step", *columns]))
        local = threading.local()  # a ParquetFile per thread: one is not safe to share

        def read(g):
            if self._pf is not None and not hasattr(local, "pf"):
                import pyarrow.parquet as pq

                local.pf = pq.ParquetFile(self._path, page_checksum_verification=True)
            return self._group(g, cols, chunk_rows, getattr(local, "pf", None))

        def one(g):
            c = read(g)
            st = c["step"]
            if not len(st):
                return None, None
            starts, steps_sorted, _ = _frames(st, st, False)
            if not steps_sorted:
                raise Unsorted(f"{self.what}: steps out of order")
            offsets = np.concatenate(([0], starts, [len(st)])).astype(np.int64)
            return (int(st[0]), int(st[-1])), fn(Chunk(st[offsets[:-1]], offsets, c))

        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="granflow-read") as pool:
            done = [r for r in pool.map(one, range(self._n_groups(chunk_rows))) if r[0] is not None]
        bounds = [b for b, _ in done]
        for (_, last), (first, _) in zip(bounds, bounds[1:]):
            if first < last:
                raise Unsorted(f"{self.what}: step {first} after step {last}")
        return [r for _, r in done]

    def chunks(self, columns: list[str], *, steps: np.ndarray | None = None, chunk_rows: int = CHUNK_ROWS,
               min_snapshots: int = 1, by_id: bool = True, ahead: bool = True) -> Iterator[Chunk]:
        """Chunks of whole snapshots with `columns` (+ step, id), only those in `steps` if given.

        Raises Unsorted when a step comes after a larger one. by_id=False: the rows of a
        snapshot in file order, id not read (for order-free reductions). ahead: build the
        next chunk on a reader thread (`read_ahead`) while the caller works on this one.
        """
        gen = self._chunks(columns, steps, chunk_rows, min_snapshots, by_id)
        return read_ahead(gen) if ahead else gen

    def _chunks(self, columns, steps, chunk_rows, min_snapshots, by_id) -> Iterator[Chunk]:
        cols = list(dict.fromkeys(["step", *(["id"] if by_id else []), *columns]))
        keep = None if steps is None else np.asarray(steps, dtype=np.int64)
        buf: list[dict] = []
        nbuf = 0
        last = None  # last step of the previous chunk

        def emit(c: dict) -> Chunk:
            nonlocal last
            st = c["step"]
            new, steps_sorted, ids_sorted = _frames(st, c["id"] if by_id else st, by_id)
            if not steps_sorted:
                raise Unsorted(f"{self.what}: steps out of order")
            if last is not None and st[0] <= last:
                raise Unsorted(f"{self.what}: step {int(st[0])} after step {int(last)}")
            if not ids_sorted:  # ids out of order inside a frame (not a `sort id` dump): sort this chunk only
                order = np.lexsort((c["id"], st))
                c = _take(c, order)
                st = c["step"]
                if np.any(np.diff(c["id"])[np.diff(st) == 0] == 0):
                    k = int(np.flatnonzero((np.diff(c["id"]) == 0) & (np.diff(st) == 0))[0])
                    raise InputError(f"{self.what}: atom id {int(c['id'][k])} appears twice at step {int(st[k])}")
            offsets = np.append(np.insert(new, 0, 0), len(st)).astype(np.int64)
            last = st[-1]
            return Chunk(steps=st[offsets[:-1]].copy(), offsets=offsets, cols=c)

        for part in self._groups(cols, chunk_rows):
            if keep is not None:
                part = _take(part, np.isin(part["step"], keep))
            n = len(part["step"])
            if n == 0:
                continue
            buf.append(part)
            nbuf += n
            if nbuf < chunk_rows:
                continue
            st = np.concatenate([b["step"] for b in buf]) if len(buf) > 1 else buf[0]["step"]
            starts, steps_sorted, _ = _frames(st, st, False)
            # the last step may go on in the next row group: carry it over (out of order: emit
            # it all, for emit to raise Unsorted)
            cut = (int(starts[-1]) if starts.size else 0) if steps_sorted else len(st)
            new = starts[starts < cut]  # frame starts after the first
            if cut == 0 or new.size + 1 < min_snapshots:
                continue
            for a, b in _split(new, cut, nbuf - n, min_snapshots):
                yield emit(_rows(buf, a, b))
            rest = {k: v.copy() for k, v in _rows(buf, cut, nbuf).items()}  # a copy: the group can be freed
            buf, nbuf = [rest], len(rest["step"])
        if nbuf:
            yield emit(_rows(buf, 0, nbuf))


@njit(cache=True, nogil=True)
def _frames(st, ids, check_ids):
    """(rows where a new step starts after row 0, whether no step is followed by a smaller one,
    whether ids increase within each frame (check_ids; else True)): two passes, no temporaries."""
    n = st.shape[0]
    k = 0
    for p in range(1, n):
        if st[p] != st[p - 1]:
            k += 1
    starts = np.empty(k, np.int64)
    steps_sorted = True
    ids_sorted = True
    k = 0
    for p in range(1, n):
        if st[p] != st[p - 1]:
            starts[k] = p
            k += 1
            if st[p] < st[p - 1]:
                steps_sorted = False
        elif check_ids and ids[p] <= ids[p - 1]:
            ids_sorted = False
    return starts, steps_sorted, ids_sorted


def _rows(parts: list[dict], a: int, b: int) -> dict:
    """Rows a:b of the parts laid end to end: views where they lie in one part, else a copy."""
    pieces, start = [], 0
    for p in parts:
        n = len(p["step"])
        lo, hi = max(a - start, 0), min(b - start, n)
        if lo < hi:
            pieces.append(_take(p, slice(lo, hi)))
        start += n
    return _concat(pieces) if pieces else _take(parts[0], slice(0, 0))


def _split(new: np.ndarray, cut: int, last_start: int, min_snapshots: int) -> list[tuple[int, int]]:
    """Row ranges of the chunks for rows 0:cut of the buffered parts (whole frames).

    new: the row where each frame after the first starts; last_start: the first row of the
    last part (the row group just read). Rows before it (the frame carried over) are
    copied when joined to it: the chunk is split there, a head of the first frames that
    reach into the last part and a body inside it (views, no copy), when each holds
    at least min_snapshots frames; else one chunk."""
    if last_start == 0:
        return [(0, cut)]
    k = max(int(np.searchsorted(new, last_start)), min_snapshots - 1)  # the head: frames 0..k
    if k >= new.size or new.size - k < min_snapshots:  # no body of min_snapshots frames after it
        return [(0, cut)]
    return [(0, int(new[k])), (int(new[k]), cut)]


class ContactSource:
    """contacts.parquet (path) or a contact table (DataFrame): the contacts of given steps."""

    def __init__(self, data):
        self._pf = None
        if isinstance(data, (str, Path)):
            import pyarrow.parquet as pq

            self.what = str(data)
            self._pf = pq.ParquetFile(data, page_checksum_verification=True)
            self.columns = list(self._pf.schema_arrow.names)
            self._ranges = []
            for g in range(self._pf.num_row_groups):
                st = self._pf.metadata.row_group(g).column(self.columns.index("step")).statistics
                if st is not None and st.has_min_max:
                    self._ranges.append((st.min, st.max))
                else:
                    s = checked_read(lambda: self._pf.read_row_group(g, columns=["step"]),
                                     self.what, g).column(0).to_numpy()
                    self._ranges.append((s.min(), s.max()) if s.size else (1, 0))
            self._cache: dict[int, dict] = {}
            self._join: dict[str, np.ndarray] = {}  # the join's buffers, reused chunk to chunk
        else:
            self.what = "contacts"
            self.columns = list(data.columns)
            order = np.argsort(data["step"].to_numpy(), kind="stable")
            self._cols = None
            self._df = data
            self._order = order
            self._sorted_steps = data["step"].to_numpy()[order]

    def for_steps(self, steps: np.ndarray, columns: list[str]) -> dict:
        """Contacts at `steps` (sorted), as name -> array, sorted by step (stable). The arrays
        may be views of buffers that the next call reuses: use them before asking again."""
        cols = list(dict.fromkeys(["step", *columns]))
        lo, hi = int(steps[0]), int(steps[-1])
        if self._pf is not None:
            groups = [g for g, (a, b) in enumerate(self._ranges) if a <= hi and b >= lo]
            parts = []
            for g in groups:
                if g not in self._cache:
                    tab = checked_read(lambda: self._pf.read_row_group(g, columns=cols), self.what, g)
                    self._cache[g] = {c: tab.column(c).to_numpy() for c in cols}
                parts.append(self._cache[g])
            for g in list(self._cache):  # later chunks need only groups from the last one on
                if groups and g < groups[-1]:
                    del self._cache[g]
            if not parts:
                return {c: np.zeros(0, dtype=np.int64 if c in ("step", "i", "j") else float) for c in cols}
            # only the rows of [lo, hi] of each group in step order (views), then joined
            parts = [_take(p, slice(*np.searchsorted(p["step"], [lo, hi + 1])))
                     if p["step"].size and np.all(p["step"][1:] >= p["step"][:-1]) else p for p in parts]
            c = _concat_into(parts, self._join)
        else:
            a, b = np.searchsorted(self._sorted_steps, [lo, hi + 1])
            idx = self._order[a:b]
            c = {k: self._df[k].to_numpy()[idx] for k in cols}
        st = c["step"]
        if st.size and np.all(st[1:] >= st[:-1]):  # in step order (as parse writes): one run of rows
            a, b = np.searchsorted(st, [lo, hi + 1])
            run = st[a:b]
            present = run[np.append(0, np.flatnonzero(np.diff(run)) + 1)] if run.size else run
            if np.isin(present, steps).all():  # every step of the run is asked for: views, no copy
                return {k: v[a:b] for k, v in c.items()}
        c = _take(c, np.isin(st, steps))
        st = c["step"]
        if st.size and np.any(np.diff(st) < 0):
            c = _take(c, np.argsort(st, kind="stable"))
        return c
