"""Writing the parquet files of the data contract (particles.parquet, contacts.parquet):
their schemas, the atomic writer (temp file beside the target, renamed on success; row
groups encoded on a background thread) and the ``granflow`` key-value metadata.

The schemas and the metadata keys are documented in docs/outputs.md.
"""

from __future__ import annotations

import json
import os
import tempfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from granflow.atomic import disk_full, publish

FLOAT_COLUMNS = (
    "x", "y", "z", "vx", "vy", "vz", "omegax", "omegay", "omegaz",
    "diameter", "mass", "fx", "fy", "fz", "sxx", "syy", "szz", "sxy", "sxz", "syz",
)
PARTICLE_SCHEMA = pa.schema(
    [("step", pa.int64()), ("time", pa.float64()), ("id", pa.int64()), ("type", pa.int32())]
    + [(c, pa.float64()) for c in FLOAT_COLUMNS]
    + [("frozen", pa.bool_())]
)
CONTACT_SCHEMA = pa.schema(
    [("step", pa.int64()), ("i", pa.int64()), ("j", pa.int64())]
    + [(c, pa.float64()) for c in ("fx", "fy", "fz", "dx", "dy", "dz")]
)

ROWS_PER_GROUP = 1 << 17  # ~128k rows (~25 MB of arrow data) per parquet row group

# How both files are encoded (docs/outputs.md). LZ4 (pyarrow's
# `lz4`): the coarse-graining's columns decode 1.5-2x faster than with snappy in files
# 6-9 % smaller (real runs; its reads are bound by the decode). Dictionary
# encoding where a row group holds few distinct values: step, time, type, frozen; id (a
# frame's ids recur in every frame of the group), diameter and mass (mono- and
# bidisperse beds; a polydisperse bed's recur from frame to frame); contact ends i, j.
# A dictionary that outgrows its page limit (1 MB: the ids or polydisperse diameters of
# frames of more than ~1.3e5 grains) falls back to plain encoding by itself. Statistics
# on step only (ContactSource picks row groups by them).
# Every data page carries a CRC-32 of its bytes (write_page_checksum); every reader
# (granflow.io.snapshots, granflow.io.contacts, granflow.cg.profiles) verifies it, so one flipped
# bit in a page is refused by name instead of changing the profiles (docs/trust.md).
WRITER_OPTIONS = dict(compression="lz4",
                      use_dictionary=["step", "time", "id", "type", "diameter", "mass", "frozen", "i", "j"],
                      write_statistics=["step"], store_schema=False, write_page_checksum=True)


_ARROW_TYPES = {np.dtype(np.int64): pa.int64(), np.dtype(np.int32): pa.int32(),
                np.dtype(np.float64): pa.float64()}


def to_arrow(a: np.ndarray) -> pa.Array:
    """numpy -> arrow (zero-copy for numbers) without ``pa.array``, whose first call in a
    process imports pandas (0.5-1 s, longer than parsing 100 MB)."""
    a = np.ascontiguousarray(a)
    if a.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), a.size,
                                     [None, pa.py_buffer(np.packbits(a, bitorder="little"))])
    return pa.Array.from_buffers(_ARROW_TYPES[a.dtype], a.size, [None, pa.py_buffer(a)])


_NUMPY_TYPES = {t: d for d, t in _ARROW_TYPES.items()}


def to_numpy(col: pa.ChunkedArray) -> np.ndarray:
    """``col.to_numpy()`` (read-only) without its pandas import, for numbers without nulls."""
    dtype = _NUMPY_TYPES.get(col.type)
    if dtype is None or col.null_count:
        return col.to_numpy()
    parts = [np.frombuffer(ch.buffers()[1], dtype, count=len(ch),
                           offset=ch.offset * dtype.itemsize) for ch in col.chunks]
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.empty(0, dtype)



class AtomicParquet:
    """ParquetWriter on a temp file in the target folder; renamed to out_path on success."""

    def __init__(self, out_path, schema, rows_per_group: int = ROWS_PER_GROUP):
        self.out = Path(out_path)
        self.rows_per_group = rows_per_group
        self.out.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd, tmp = tempfile.mkstemp(prefix=self.out.name + ".", suffix=".tmp", dir=self.out.parent)
        except OSError as exc:
            full = disk_full(exc, self.out)
            if full is None:
                raise
            raise full from None
        os.close(fd)
        self.tmp = Path(tmp)
        self.writer = pq.ParquetWriter(self.tmp, schema, **WRITER_OPTIONS)
        self.pending: list[pa.Table] = []
        self.rows = 0
        # row groups are encoded and written on a background thread (pyarrow releases the
        # GIL), overlapping the parsing of the next frames; at most one write in flight
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="granflow-write")
        self.inflight: Future | None = None

    def write(self, table: pa.Table):
        self.pending.append(table)
        self.rows += table.num_rows
        if self.rows >= self.rows_per_group:
            self.flush()

    def flush(self):
        if self.pending:
            tab = pa.concat_tables(self.pending)  # zero-copy: chunked columns
            self._wait()
            self.inflight = self.pool.submit(self.writer.write_table, tab,
                                             row_group_size=max(tab.num_rows, 1))
            self.pending, self.rows = [], 0

    def _wait(self):
        if self.inflight is not None:
            fut, self.inflight = self.inflight, None
            try:
                fut.result()
            except OSError as exc:
                self._full(exc)
                raise

    def _full(self, exc: BaseException) -> None:
        """Raise DiskFullError (one line, naming the file) when `exc` is a full disk."""
        full = disk_full(exc, self.out, self.tmp)
        if full is not None:
            self.abort()
            raise full from None

    def commit(self, meta: dict):
        self.flush()
        self._wait()
        self.pool.shutdown()
        text = json.dumps(meta)
        # the metadata lies in the footer, which page checksums do not cover: its own digest
        try:
            self.writer.add_key_value_metadata({"granflow": text,
                                                "granflow_sha256": meta_digest(text)})
            self.writer.close()
        except OSError as exc:
            self._full(exc)
            raise
        publish(self.tmp, self.out)

    def abort(self):
        try:
            self._wait()
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass
        self.pool.shutdown()
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - best effort on the failure path
            pass
        self.tmp.unlink(missing_ok=True)


def meta_digest(text: str | bytes) -> str:
    """SHA-256 (hex) of the `granflow` metadata's JSON text, stored beside it."""
    import hashlib

    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


def base_meta(first, metadata: dict | None) -> dict:
    """The metadata every granflow parquet carries, from the first frame (a dump.Frame)."""
    meta = {
        "box": first.box,
        "periodic": [f == "pp" for f in first.boundary],
        "boundary": first.boundary,
        "gravity": None,
        "units": "si",
        "rho_p": None,
        "lammps_version": None,
    }
    meta.update(metadata or {})
    return meta
