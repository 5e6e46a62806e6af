"""LAMMPS text dumps -> parquet (`particles.parquet`, `contacts.parquet`).

One concept: read the text dumps a granflow case writes (docs/interfaces.md) and write the
parquet files of the data contract (shared/DESIGN.md, "Data contract").

Inputs
------
``dump custom`` (plain text or ``.gz``), frames of the form::

    ITEM: TIME                  (optional; written with ``dump_modify time yes``)
    <t in s>
    ITEM: TIMESTEP
    <step>
    ITEM: NUMBER OF ATOMS
    <n>
    ITEM: BOX BOUNDS pp pp fm
    xlo xhi
    ylo yhi
    zlo zhi
    ITEM: ATOMS id type x y z vx vy vz ... c_sa[1] ... c_sa[6] i_frozen
    <n lines>

``dump local`` of ``compute property/local patom1 patom2`` and ``compute pair/local fx fy
fz p1 p2 p3``: the same frame layout with ``NUMBER OF ENTRIES`` / ``ENTRIES``; positionally
after ``index``: atom i, atom j, normal force on i (x, y, z), tangential force on i (x, y, z).

Column mapping (particles)
--------------------------
The column order is read from each frame's ``ITEM: ATOMS`` header. LAMMPS names map to
contract names as: ``id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz``
unchanged; ``c_<any>[1..6]`` -> ``sxx syy szz sxy sxz syz`` (LAMMPS order xx yy zz xy xz
yz); ``i_frozen`` -> ``frozen`` (bool, nonzero is frozen); without ``i_frozen``, ``frozen``
is ``type in frozen_types``; ``radius`` gives ``diameter = 2 radius`` when no diameter
column is present. ``id type x y z vx vy vz diameter mass`` are required; the other
contract columns, when absent, are written as NaN and listed under ``missing_columns`` in
the metadata. Columns outside the contract are dropped (listed under ``dropped_columns``).

Conventions
-----------
- Units: SI as written by LAMMPS ``units si``; nothing is rescaled.
- ``sxx .. syz`` are the raw ``compute stress/atom NULL virial`` values: pressure*volume
  (Pa m^3), S_ab = -W_ab, i.e. *tension positive* as LAMMPS writes it. The parser does not
  change signs, divide by a volume, or transpose: the Cauchy stress of a region of volume V
  is sigma_ab = sum_i S_ab,i / V (plus the kinetic part, which ``NULL virial`` excludes).
- ``fx fy fz`` are the total per-atom forces of the dump (gravity included).
- ``time`` is ``ITEM: TIME`` when present, else ``step * dt``.
- Contacts: ``fx fy fz`` = normal + tangential force on i from j; ``dx dy dz`` = r_i - r_j
  with the minimum image in the periodic directions (periodicity and box lengths from the
  contact frame's ``BOX BOUNDS``), positions from particles.parquet at the same step. Each
  pair is stored once per step with i < j: an entry (j, i) is flipped (i <-> j, f -> -f,
  d -> -d); duplicates of a pair in one step are dropped (first kept); entries with a total
  force of exactly zero (pairs inside the neighbour cutoff but not touching) are dropped.

Metadata: the parquet key-value key ``granflow`` holds JSON with ``box`` (first frame),
``boxes`` (per frame, only when the box changes), ``periodic``, ``boundary``, ``n_frames``,
``units``, ``gravity``, ``rho_p``, ``lammps_version`` and whatever ``metadata`` adds.

Speed: frames are located in large byte chunks (``bytes.find`` on ``ITEM:``) and the
number block of each frame is parsed by ``pyarrow.csv.read_csv`` with given column names
and types; output goes through one ``pyarrow.parquet.ParquetWriter`` (row groups of a few
frames), so memory stays within a few frames and a chunk.

Errors: anything wrong with a dump raises :class:`DumpFormatError` (a ``ValueError``) that
names the file, the frame index and its timestep, and what was wrong. Output is written
to a temporary name next to ``out_path`` and renamed only on success.
"""

from __future__ import annotations

import argparse
import gzip
import json
import logging
import os
import re
import sys
import tempfile
import time as _time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from granflow.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["DumpFormatError", "parse_particles", "parse_contacts", "main"]


class DumpFormatError(InputError):
    """A LAMMPS dump that cannot be read: the message names the file, frame and problem."""


# ---------------------------------------------------------------------------------------
# contract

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
REQUIRED = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "diameter", "mass")
_DIRECT = {"id", "type"} | set(FLOAT_COLUMNS) - {"sxx", "syy", "szz", "sxy", "sxz", "syz"}
_STRESS = ("sxx", "syy", "szz", "sxy", "sxz", "syz")
_COMPUTE_RE = re.compile(r"^c_(\w+)\[([1-6])\]$")

ROWS_PER_GROUP = 1 << 17  # ~128k rows (~25 MB of arrow data) per parquet row group
CHUNK = 1 << 24  # 16 MiB read size
BATCH = 1 << 22  # ~4 MiB of number lines (several frames) per read_csv call
BLOCK = 1 << 20  # read_csv block: the unit of its multi-threaded parsing


# ---------------------------------------------------------------------------------------
# frame splitting


@dataclass
class Frame:
    """One frame of a text dump: its header and its (unparsed) block of number lines."""

    index: int
    step: int
    time: float | None
    n: int
    boundary: list[str]
    box: list[list[float]]
    columns: list[str]
    data: memoryview
    complete: bool = True  # False: the file ended inside this frame
    problem: str = ""
    offset: int = 0  # byte offset of the data block in the (decompressed) file
    nlines: int = -1  # number of b"\n" in data


def _open(path: Path):
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        return _Gunzip(path)
    return open(path, "rb")


class _Gunzip:
    """A gzip file whose `read` returns what was decompressed before a truncated end
    (gzip raises EOFError there, losing the data of that read): `truncated` tells."""

    def __init__(self, path):
        self.fh = gzip.open(path, "rb")
        self.truncated = False

    def read(self, size: int = -1) -> bytes:
        if self.truncated:
            return b""
        parts, n = [], 0
        while size < 0 or n < size:
            try:
                chunk = self.fh.read1(size - n if size >= 0 else CHUNK)
            except EOFError:
                self.truncated = True
                break
            if not chunk:
                break
            parts.append(chunk)
            n += len(chunk)
        return b"".join(parts)

    def close(self):
        self.fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _where(path, frame: Frame | int, step=None) -> str:
    if isinstance(frame, Frame):
        frame, step = frame.index, frame.step
    s = f"{path}: frame {frame}"
    return s + (f" (timestep {step})" if step is not None else "")


def _iter_frames(path: Path, kind: str) -> Iterator[Frame]:
    """Yield the frames of a `dump custom` (kind 'ATOMS') or `dump local` ('ENTRIES').

    The file is read in CHUNK-sized pieces; a frame's number block runs from the end of
    its `ITEM: <kind>` line to the next `ITEM:` (number lines never contain it).
    """
    count_item = b"ITEM: NUMBER OF " + kind.encode()
    data_item = b"ITEM: " + kind.encode()
    with _open(path) as fh, ThreadPoolExecutor(1, thread_name_prefix="granflow-read") as pool:
        buf = b""
        base = 0  # file offset of buf[0]
        pos = 0  # start of the unconsumed part of buf
        eof = False
        ahead = pool.submit(fh.read, CHUNK)  # read (and gunzip) one chunk ahead

        def more() -> int:
            """Append a chunk, dropping buf[:pos]; return the shift applied to offsets."""
            nonlocal buf, base, pos, eof, ahead
            if eof:
                return -1
            chunk = ahead.result()
            ahead = pool.submit(fh.read, CHUNK) if chunk else None
            if not chunk:
                eof = True
                return -1
            shift = pos
            buf = buf[pos:] + chunk
            base += shift
            pos = 0
            return shift

        more()
        index = 0
        while True:
            while pos < len(buf) and buf[pos] in b" \t\r\n":
                pos += 1
            if pos >= len(buf):
                if more() < 0:
                    return
                continue
            # header: from pos to the end of the `ITEM: <kind> ...` line
            search = pos
            while True:
                k = buf.find(data_item, search)
                hdr_end = buf.find(b"\n", k) if k >= 0 else -1
                if hdr_end >= 0:
                    break
                search = max(pos, len(buf) - len(data_item) - 1) if k < 0 else k
                shift = more()
                if shift < 0:
                    break
                search -= shift
            if hdr_end < 0:
                step, t, n = _header_partial(buf[pos:], count_item)
                yield Frame(index, step, t, n, [], [], [], memoryview(b""), complete=False,
                            problem="the frame header is cut off (the file ends inside it)")
                return
            fr = _parse_header(path, index, buf[pos:hdr_end + 1].decode("ascii", "replace"),
                               kind)
            ds = hdr_end + 1
            search = ds
            while True:
                de = _find_item(buf, search)
                if de >= 0:
                    break
                search = max(ds, len(buf) - 5)
                shift = more()
                if shift < 0:
                    de = len(buf)
                    break
                ds -= shift
                search -= shift
            fr.data = memoryview(buf)[ds:de]
            fr.offset = base + ds
            fr.nlines = buf.count(b"\n", ds, de)
            if de == len(buf) and de > ds and buf[de - 1] != 0x0A:
                fr.complete = False
                fr.problem = "the last data line is cut off (the file ends inside it)"
            elif de == len(buf) and getattr(fh, "truncated", False):
                fr.complete = False
                fr.problem = "the compressed stream ends early (truncated .gz)"
            yield fr
            if not fr.complete:
                return
            pos = de
            index += 1


def _find_item(buf: bytes, start: int) -> int:
    """``buf.find(b"ITEM:", start)``, several times faster on number blocks: a one-byte
    find is a memchr, and number lines have no ``I`` (LAMMPS writes ``inf``, ``nan``)."""
    while True:
        k = buf.find(b"I", start)
        if k < 0 or buf.startswith(b"ITEM:", k):
            return k
        start = k + 1


def _header_partial(text: bytes, count_item: bytes):
    """Best-effort header fields of a cut-off frame header (for the error message)."""
    lines = text.decode("ascii", "replace").splitlines()
    step = t = None
    n = 0
    for k, line in enumerate(lines[:-1]):
        try:
            if line.startswith("ITEM: TIMESTEP"):
                step = int(lines[k + 1])
            elif line.startswith("ITEM: TIME"):
                t = float(lines[k + 1])
            elif line.startswith(count_item.decode()):
                n = int(lines[k + 1])
        except ValueError:
            pass
    return step, t, n


def _parse_header(path, index: int, header: str, kind: str) -> Frame:
    lines = header.splitlines()
    step = t = n = None
    boundary: list[str] = []
    box: list[list[float]] = []
    columns: list[str] = []
    k = 0
    try:
        while k < len(lines):
            line = lines[k].strip()
            if line == "ITEM: TIMESTEP":
                step = int(lines[k + 1]); k += 2
            elif line == "ITEM: TIME":
                t = float(lines[k + 1]); k += 2
            elif line == f"ITEM: NUMBER OF {kind}":
                n = int(lines[k + 1]); k += 2
            elif line.startswith("ITEM: BOX BOUNDS"):
                flags = line.split()[3:]
                if flags[:3] == ["xy", "xz", "yz"] or len(flags) > 3:
                    raise DumpFormatError(
                        f"{_where(path, index, step)}: triclinic box ({line!r}) is not "
                        "supported by granflow.parse")
                boundary = flags
                box = [[float(v) for v in lines[k + 1 + d].split()[:2]] for d in range(3)]
                k += 4
            elif line.startswith(f"ITEM: {kind}"):
                columns = line.split()[2:]
                k += 1
            elif line.startswith("ITEM:") or line == "":
                k += 1  # ITEM: UNITS or others: ignore
            else:
                raise DumpFormatError(
                    f"{_where(path, index, step)}: unexpected header line {line!r}")
    except (IndexError, ValueError) as exc:
        if isinstance(exc, DumpFormatError):
            raise
        raise DumpFormatError(
            f"{_where(path, index, step)}: malformed frame header ({exc}):\n{header}") from None
    if step is None or n is None or not columns:
        missing = [name for name, v in (("TIMESTEP", step), (f"NUMBER OF {kind}", n),
                                         (kind, columns or None)) if v is None]
        raise DumpFormatError(
            f"{_where(path, index, step)}: frame header lacks ITEM: {', '.join(missing)}")
    return Frame(index, step, t, n, boundary, box, columns, memoryview(b""))


# ---------------------------------------------------------------------------------------
# number blocks


def _read_block(path, fr: Frame, names: list[str], types: dict) -> pa.Table:
    """Parse the number block of a frame with pyarrow.csv; check the row count."""
    if len(fr.data) == 0:
        return pa.table({c: pa.array([], type=types.get(c, pa.float64())) for c in names})
    data = fr.data
    # LAMMPS writes a trailing blank in dump local lines: add a dummy column for it
    nl = bytes(data[:4096]).find(b"\n")
    first = bytes(data[:nl if nl >= 0 else 4096])
    trailing = first.endswith(b" ")
    col_names = names + (["__trailing__"] if trailing else [])
    ctypes = dict(types)
    if trailing:
        ctypes["__trailing__"] = pa.string()
    try:
        tab = pacsv.read_csv(
            pa.BufferReader(pa.py_buffer(data)),
            # a few blocks per frame, so that pyarrow parses them on several threads
            read_options=pacsv.ReadOptions(
                column_names=col_names, block_size=min(max(len(data) // 4, 1 << 17), 1 << 22)),
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False,
                                             double_quote=False, escape_char=False),
            convert_options=pacsv.ConvertOptions(column_types=ctypes, strings_can_be_null=False,
                                                 quoted_strings_can_be_null=False),
        )
    except pa.ArrowInvalid as exc:
        raise DumpFormatError(
            f"{_where(path, fr)}: {_diagnose(path, fr, names, str(exc))}") from None
    if trailing:
        tab = tab.drop_columns(["__trailing__"])
    if tab.num_rows > fr.n:
        raise DumpFormatError(
            f"{_where(path, fr)}: {tab.num_rows} data lines but NUMBER OF "
            f"{'ATOMS' if 'id' in names else 'ENTRIES'} is {fr.n}")
    return tab


def _diagnose(path, fr: Frame, names: list[str], arrow_msg: str) -> str:
    """Find the first bad line of a block (slow path, only on error)."""
    ncol = len(names)
    block = "atom" if "id" in names else "entry"
    for lineno, raw in enumerate(bytes(fr.data).split(b"\n"), start=1):
        if not raw.strip():
            continue
        where = f"line {lineno} of the {block} block (line {_file_line(path, fr.offset) + lineno} " \
                "of the file)"
        fields = raw.split()
        if len(fields) != ncol:
            return (f"{where} has {len(fields)} fields, the header names {ncol} "
                    f"({' '.join(names)}): {raw[:120].decode(errors='replace')!r}")
        for name, tok in zip(names, fields):
            try:
                float(tok)
            except ValueError:
                return (f"{where}: field {name!r} = {tok.decode(errors='replace')!r} "
                        "is not a number")
    return f"cannot parse the number block ({arrow_msg})"


def _file_line(path, offset: int) -> int:
    """Number of lines before byte `offset` of the (decompressed) file."""
    count = 0
    with _open(Path(path)) as fh:
        while offset > 0:
            chunk = fh.read(min(CHUNK, offset))
            if not chunk:
                break
            count += chunk.count(b"\n")
            offset -= len(chunk)
    return count


def _particle_plan(path, fr: Frame):
    """Map the frame's LAMMPS columns to contract columns; return (types, mapping)."""
    mapping: dict[str, str] = {}  # contract name -> LAMMPS column
    stress_compute = None
    dropped = []
    for col in fr.columns:
        m = _COMPUTE_RE.match(col)
        if col in _DIRECT:
            mapping[col] = col
        elif m and (stress_compute is None or stress_compute == m.group(1)):
            stress_compute = m.group(1)
            mapping[_STRESS[int(m.group(2)) - 1]] = col
        elif col == "i_frozen":
            mapping["frozen"] = col
        elif col == "radius":
            mapping["__radius__"] = col
        else:
            dropped.append(col)
    if "diameter" not in mapping and "__radius__" in mapping:
        mapping["diameter"] = mapping["__radius__"]
    missing = [c for c in REQUIRED if c not in mapping]
    if missing:
        raise DumpFormatError(
            f"{_where(path, fr)}: required column(s) {', '.join(missing)} missing from "
            f"'ITEM: ATOMS {' '.join(fr.columns)}'")
    types = {}
    for col in fr.columns:
        if col == "id":
            types[col] = pa.int64()
        elif col == "type":
            types[col] = pa.int32()
        elif col == "i_frozen" or col.startswith("i_"):
            types[col] = pa.int64()
        else:
            types[col] = pa.float64()
    return types, mapping, dropped


_ARROW_TYPES = {np.dtype(np.int64): pa.int64(), np.dtype(np.int32): pa.int32(),
                np.dtype(np.float64): pa.float64()}


def _arrow(a: np.ndarray) -> pa.Array:
    """numpy -> arrow (zero-copy for numbers) without ``pa.array``, whose first call in a
    process imports pandas (0.5-1 s, longer than parsing 100 MB)."""
    a = np.ascontiguousarray(a)
    if a.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), a.size,
                                     [None, pa.py_buffer(np.packbits(a, bitorder="little"))])
    return pa.Array.from_buffers(_ARROW_TYPES[a.dtype], a.size, [None, pa.py_buffer(a)])


_NUMPY_TYPES = {t: d for d, t in _ARROW_TYPES.items()}


def _numpy(col: pa.ChunkedArray) -> np.ndarray:
    """``col.to_numpy()`` (read-only) without its pandas import, for numbers without nulls."""
    dtype = _NUMPY_TYPES.get(col.type)
    if dtype is None or col.null_count:
        return col.to_numpy()
    parts = [np.frombuffer(ch.buffers()[1], dtype, count=len(ch),
                           offset=ch.offset * dtype.itemsize) for ch in col.chunks]
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts) if parts else np.empty(0, dtype)


def _frame_time(fr: Frame, dt) -> float:
    return fr.time if fr.time is not None else fr.step * dt


def _particle_table(tab: pa.Table, fr: Frame, mapping, frozen_types, dt) -> pa.Table:
    return _particles_of(tab, [fr], [tab.num_rows], mapping, frozen_types, dt)


def _particles_of(tab: pa.Table, frames: list[Frame], counts: list[int], mapping,
                  frozen_types, dt) -> pa.Table:
    """Contract table of the rows of `tab`: counts[k] rows of frames[k], in order."""
    n = tab.num_rows
    if len(frames) == 1:
        step = np.full(n, frames[0].step, dtype=np.int64)
        time = np.full(n, _frame_time(frames[0], dt), dtype=np.float64)
    else:
        step = np.repeat(np.array([fr.step for fr in frames], dtype=np.int64), counts)
        time = np.repeat(np.array([_frame_time(fr, dt) for fr in frames], dtype=np.float64),
                         counts)
    cols = [_arrow(step), _arrow(time)]
    nan = None
    for c in ("id", "type") + FLOAT_COLUMNS:
        src = mapping.get(c)
        if src is None:
            if nan is None:
                nan = _arrow(np.full(n, np.nan))
            cols.append(nan)
        elif c == "diameter" and src == mapping.get("__radius__"):
            cols.append(_arrow(_numpy(tab.column(src)) * 2.0))
        else:
            cols.append(tab.column(src))
    if "frozen" in mapping:
        cols.append(_arrow(_numpy(tab.column(mapping["frozen"])) != 0))
    else:
        types = _numpy(tab.column(mapping["type"]))
        cols.append(_arrow(np.isin(types, np.asarray(frozen_types, dtype=np.int64))))
    return pa.Table.from_arrays(cols, schema=PARTICLE_SCHEMA)


def _batchable(fr: Frame) -> bool:
    """A frame whose number block can be parsed joined with its neighbours': exactly
    NUMBER OF ATOMS newline-terminated lines and no trailing blank (dump local style)."""
    data = fr.data
    if fr.n <= 0 or fr.nlines != fr.n or len(data) == 0 or data[-1] != 0x0A:
        return False
    nl = bytes(data[:4096]).find(b"\n")
    return nl > 0 and data[nl - 1] != 0x20


def _read_joined(frames: list[Frame], names: list[str], types: dict) -> pa.Table | None:
    """Parse the number blocks of several frames in one ``read_csv`` call.

    Returns None when that cannot be trusted to split back into the frames exactly (a
    ``\r``, a parse error, a row count other than the sum of NUMBER OF ATOMS): the caller
    then parses frame by frame, which also finds and words the error.
    """
    data = b"".join([fr.data for fr in frames])
    if b"\r" in data:
        return None
    try:
        tab = pacsv.read_csv(
            pa.BufferReader(data),
            read_options=pacsv.ReadOptions(column_names=names, block_size=BLOCK,
                                           use_threads=True),
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False,
                                             double_quote=False, escape_char=False),
            convert_options=pacsv.ConvertOptions(column_types=types, strings_can_be_null=False,
                                                 quoted_strings_can_be_null=False),
        )
    except pa.ArrowInvalid:
        return None
    if tab.num_rows != sum(fr.n for fr in frames):
        return None
    return tab


class _Then:
    """Stands in for the frame iterator: the frame that follows is already known."""

    def __init__(self, fr: Frame):
        self.fr = fr

    def peek_next(self):
        return self.fr


# ---------------------------------------------------------------------------------------
# output


class _AtomicParquet:
    """ParquetWriter on a temp file in the target folder; renamed to out_path on success."""

    def __init__(self, out_path, schema):
        self.out = Path(out_path)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=self.out.name + ".", suffix=".tmp", dir=self.out.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.writer = pq.ParquetWriter(self.tmp, schema, compression="snappy",
                                       use_dictionary=["type", "step", "frozen", "i", "j"],
                                       write_statistics=["step"], store_schema=False)
        self.pending: list[pa.Table] = []
        self.rows = 0
        # row groups are encoded and written on a background thread (pyarrow releases the
        # GIL), overlapping the parsing of the next frames; at most one write in flight
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="granflow-write")
        self.inflight: Future | None = None

    def write(self, table: pa.Table, *, flush_rows=ROWS_PER_GROUP):
        self.pending.append(table)
        self.rows += table.num_rows
        if self.rows >= flush_rows:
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
            fut.result()

    def commit(self, meta: dict):
        self.flush()
        self._wait()
        self.pool.shutdown()
        self.writer.add_key_value_metadata({"granflow": json.dumps(meta)})
        self.writer.close()
        os.replace(self.tmp, self.out)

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


def _base_meta(first: Frame, metadata: dict | None) -> dict:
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


def _truncated_last(path, fr: Frame, nrows: int | None, frames, allow_truncated: bool) -> bool:
    """Decide about a short frame: True = drop it (truncated last frame, allowed).

    Raises DumpFormatError when it is not the last frame or truncation is not allowed.
    """
    kind = "ENTRIES" if fr.columns and fr.columns[0] == "index" else "ATOMS"
    problem = fr.problem or f"{nrows} data lines but NUMBER OF {kind} is {fr.n}"
    if fr.complete and frames.peek_next() is not None:
        raise DumpFormatError(f"{_where(path, fr)}: {problem}")
    msg = f"{_where(path, fr)}: truncated last frame: {problem}"
    if not allow_truncated:
        raise DumpFormatError(msg + "; pass allow_truncated=True (--allow-truncated) to "
                                    "drop it")
    log.warning("%s; frame dropped", msg)
    return True


# ---------------------------------------------------------------------------------------
# checks of the values (vectorised: one pass per column on the good path)


def _row_where(path, frames: list[Frame], counts: list[int], row: int, column: str | None):
    """'<file>: frame k (timestep s), line L of the file (atom line l), column c (name)'."""
    ends = np.cumsum(counts)
    k = int(np.searchsorted(ends, row, side="right"))
    fr = frames[k]
    line = row - (int(ends[k - 1]) if k else 0) + 1
    text = f"{_where(path, fr)}, line {_file_line(path, fr.offset) + line} of the file " \
           f"(atom line {line})"
    if column is not None and column in fr.columns:
        text += f", column {fr.columns.index(column) + 1} ({column})"
    return text


def _check_particles(path, tab: pa.Table, frames: list[Frame], counts: list[int],
                     mapping: dict) -> None:
    """Refuse non-finite values, non-positive diameters or masses and an atom id twice
    in one frame; the message names the frame, the line and the column."""
    arrays = {c: _numpy(tab.column(c)) for c in FLOAT_COLUMNS if c in mapping}
    with np.errstate(over="ignore", invalid="ignore"):
        total = sum(float(np.add.reduce(a)) for a in arrays.values())
    if not np.isfinite(total):  # NaN and inf propagate through a sum (or it overflowed)
        for c, a in arrays.items():
            bad = ~np.isfinite(a)
            if bad.any():
                row = int(np.argmax(bad))
                raise DumpFormatError(
                    f"{_row_where(path, frames, counts, row, mapping[c])}: value {float(a[row])!r} "
                    "is not finite")
    for c in ("diameter", "mass"):
        a = arrays[c]
        if a.size and not a.min() > 0:
            row = int(np.argmax(~(a > 0)))
            raise DumpFormatError(
                f"{_row_where(path, frames, counts, row, mapping[c])}: {c} {float(a[row])!r} is not "
                "positive")
    ids = _numpy(tab.column("id"))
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
                    f"{_row_where(path, frames, counts, row, mapping['id'])}: atom id "
                    f"{int(srt[twin[0]])} appears twice in the frame")
        off += n


# ---------------------------------------------------------------------------------------
# particles


def parse_particles(dump_path, out_path, *, metadata: dict | None = None, frozen_types=(),
                    dt: float | None = None, allow_truncated: bool = False,
                    required: tuple[str, ...] = (), expected_frames: int | None = None,
                    expected_why: str = "", why_required: str = "") -> dict:
    """Convert a LAMMPS `dump custom` text file (plain or .gz) to particles.parquet.

    Refuses (DumpFormatError naming file, frame, line and column) non-finite values,
    non-positive diameters or masses, an atom id twice in a frame, timesteps that repeat
    or decrease, a missing contract column named in `required` (e.g. the stress columns
    the virial method needs; `why_required` says why), and, when `expected_frames` is
    given (the case's, see `expected_frames_of`), a frame count other than it.

    Returns a summary ``{"n_frames", "n_rows", "bytes", "seconds", "dropped_frames"}``
    (``bytes``: size of the dump file as stored).
    """
    path = Path(dump_path)
    t0 = _time.perf_counter()
    frames = _peekable(_iter_frames(path, "ATOMS"))
    out = _AtomicParquet(out_path, PARTICLE_SCHEMA)
    n_frames = n_rows = dropped = 0
    first: Frame | None = None
    boxes = []
    types = mapping = None
    batch: list[Frame] = []  # frames collected for one read_csv call (same plan)
    batch_bytes = 0
    # batches handed to the parse thread, oldest first: the next batch is parsed there
    # while this thread splits frames and writes; at most two in flight
    inflight: list[tuple[list[Frame], Future | None]] = []
    parser = ThreadPoolExecutor(1, thread_name_prefix="granflow-parse")

    def written(fr: Frame, rows: int):
        nonlocal n_frames, n_rows, first
        if first is None:
            first = fr
        boxes.append(fr.box)
        n_frames += 1
        n_rows += rows

    def one(fr: Frame, nxt) -> bool:
        """Parse, check and write one frame on its own; False: stop (frame dropped)."""
        nonlocal dropped
        tab = _read_block(path, fr, fr.columns, types)
        if tab.num_rows < fr.n:
            _truncated_last(path, fr, tab.num_rows, nxt, allow_truncated)
            dropped += 1
            return False
        ptab = _particle_table(tab, fr, mapping, frozen_types, dt)
        _check_particles(path, ptab, [fr], [tab.num_rows], mapping)
        out.write(ptab)
        written(fr, tab.num_rows)
        return True

    def finish(todo: list[Frame], fut: Future | None, nxt) -> bool:
        """Write a parsed batch; `nxt` tells what follows it. False: stop."""
        tab = fut.result() if fut is not None else None
        if tab is None:  # frame by frame, exactly as strict (and worded) as ever
            for k, fr in enumerate(todo):
                if not one(fr, _Then(todo[k + 1]) if k + 1 < len(todo) else nxt):
                    return False
            return True
        counts = [fr.n for fr in todo]
        ptab = _particles_of(tab, todo, counts, mapping, frozen_types, dt)
        _check_particles(path, ptab, todo, counts, mapping)
        off = 0
        for fr, n in zip(todo, counts):
            out.write(ptab.slice(off, n))  # zero-copy; row groups stay frame-aligned
            written(fr, n)
            off += n
        return True

    def submit():
        """Hand the collected batch to the parse thread; finish the one before it."""
        nonlocal batch, batch_bytes
        todo, batch, batch_bytes = batch, [], 0
        fut = parser.submit(_read_joined, todo, todo[0].columns, types) if len(todo) > 1 \
            else None
        inflight.append((todo, fut))
        if len(inflight) > 1:
            prev, pfut = inflight.pop(0)
            finish(prev, pfut, _Then(todo[0]))  # a frame follows: raises, never stops

    def drain(nxt) -> bool:
        """Finish all collected and in-flight frames in order; `nxt`: what follows."""
        if batch:
            submit()
        while inflight:
            todo, fut = inflight.pop(0)
            if not finish(todo, fut, _Then(inflight[0][0][0]) if inflight else nxt):
                return False
        return True

    try:
        missing: set[str] = set()
        dropped_cols: set[str] = set()
        plan_key = None
        stop = False
        last_step = None
        for fr in frames:
            # anything but a batchable frame first finishes the frames before it, so that
            # errors come in file order, as frame-by-frame parsing gives them
            if not fr.complete:
                drain(_Then(fr))
                _truncated_last(path, fr, None, frames, allow_truncated)
                dropped += 1
                stop = True
                break
            if last_step is not None and fr.step <= last_step:
                drain(_Then(fr))
                raise DumpFormatError(
                    f"{_where(path, fr)}: timestep {fr.step} "
                    f"{'repeats' if fr.step == last_step else 'is below'} the previous "
                    f"frame's ({last_step}): timesteps must increase (two runs in one dump?)")
            last_step = fr.step
            if fr.time is None and dt is None:
                drain(_Then(fr))
                raise DumpFormatError(
                    f"{_where(path, fr)}: no 'ITEM: TIME' in the frame and no dt given: "
                    "write the dump with 'dump_modify ... time yes' or pass dt (--dt)")
            if tuple(fr.columns) != plan_key:
                drain(_Then(fr))
                types, mapping, dcols = _particle_plan(path, fr)
                need = [c for c in required if c not in mapping]
                if need:
                    raise DumpFormatError(
                        f"{_where(path, fr)}: column(s) {', '.join(need)} missing from "
                        f"'ITEM: ATOMS {' '.join(fr.columns)}'"
                        + (f": {why_required}" if why_required else ""))
                plan_key = tuple(fr.columns)
                dropped_cols.update(dcols)
                missing.update(c for c in FLOAT_COLUMNS if c not in mapping)
            if _batchable(fr):
                batch.append(fr)
                batch_bytes += len(fr.data)
                if batch_bytes >= BATCH:
                    submit()
                continue
            drain(_Then(fr))
            if not one(fr, frames):
                stop = True
                break
        if not stop:
            drain(frames)
        if first is None:
            raise DumpFormatError(f"{path}: no complete frame in the dump")
        if expected_frames is not None and n_frames != expected_frames:
            msg = f"{path}: {n_frames} complete frames, the case expects {expected_frames}" \
                  + (f" ({expected_why})" if expected_why else "")
            if not (dropped and allow_truncated and n_frames < expected_frames):
                raise DumpFormatError(msg)
            log.warning("%s (truncated dump accepted with allow_truncated)", msg)
        meta = _base_meta(first, metadata)
        if any(b != boxes[0] for b in boxes):
            meta["boxes"] = boxes
        meta["n_frames"] = n_frames
        meta["missing_columns"] = sorted(missing)
        meta["dropped_columns"] = sorted(dropped_cols)
        meta["source"] = str(path)
        out.commit(meta)
    except BaseException:
        out.abort()
        raise
    finally:
        parser.shutdown(cancel_futures=True)
        frames.close()  # stop the read-ahead thread and close the file now
    secs = _time.perf_counter() - t0
    return {"n_frames": n_frames, "n_rows": n_rows, "bytes": path.stat().st_size,
            "seconds": secs, "dropped_frames": dropped}


class _peekable:
    """Iterator wrapper whose `peek_next` tells whether another item follows."""

    def __init__(self, it):
        self.it = iter(it)
        self.buf = []

    def __iter__(self):
        return self

    def __next__(self):
        if self.buf:
            return self.buf.pop(0)
        return next(self.it)

    def close(self):
        close = getattr(self.it, "close", None)
        if close is not None:
            close()

    def peek_next(self):
        if not self.buf:
            try:
                self.buf.append(next(self.it))
            except StopIteration:
                return None
        return self.buf[0]


# ---------------------------------------------------------------------------------------
# contacts

_CONTACT_NAMES = ["index", "i", "j", "fnx", "fny", "fnz", "ftx", "fty", "ftz"]


class _Positions:
    """Particle positions per step from particles.parquet, read row group by row group."""

    def __init__(self, path):
        self.path = Path(path)
        self.pf = pq.ParquetFile(self.path)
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
        raise DumpFormatError(f"{_where(path, fr)}: atom ids (columns 2, 3 after 'index') are "
                              "not integers; is the dump's column order index i j fn ft?")
    f = np.column_stack([tab.column(a).to_numpy() + tab.column(b).to_numpy()
                         for a, b in (("fnx", "ftx"), ("fny", "fty"), ("fnz", "ftz"))])
    finite = np.isfinite(f).all(axis=1)
    if not finite.all():
        row = int(np.argmin(finite))
        line = _file_line(path, fr.offset) + row + 1
        raise DumpFormatError(f"{_where(path, fr)}, line {line} of the file (entry line "
                              f"{row + 1}): contact force {f[row].tolist()} is not finite")
    keep = np.any(f != 0.0, axis=1)
    stats["zero_force"] += int(np.count_nonzero(~keep))
    self_pair = i == j
    if np.any(self_pair & keep):
        log.warning("%s: %d self-image contacts (i == j) dropped", _where(path, fr),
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
            f"{_where(path, fr)}: no particle frame at timestep {fr.step} in {pos.path}; "
            "write the particle and contact dumps at the same steps")
    ids, xyz = xyz_at
    d = np.empty((i.size, 3))
    if i.size:
        ki = np.minimum(np.searchsorted(ids, i), ids.size - 1)
        kj = np.minimum(np.searchsorted(ids, j), ids.size - 1)
        bad = np.concatenate([i[ids[ki] != i], j[ids[kj] != j]])
        if bad.size:
            raise DumpFormatError(
                f"{_where(path, fr)}: atom id(s) {sorted(set(bad.tolist()))[:10]} of the "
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
    """Convert a LAMMPS `dump local` of pair forces (docs/interfaces.md) to contacts.parquet.

    Columns after ``index``: i, j, normal force on i (xyz), tangential force on i (xyz).
    Branch vectors come from ``particles_path`` (particles.parquet) at the same step.
    Returns ``{"n_frames", "n_rows", "bytes", "seconds", "dropped_frames", "duplicates",
    "zero_force"}`` (duplicates: pair entries removed as repeats; zero_force: entries with
    an exactly zero total force removed).
    """
    path = Path(dump_path)
    t0 = _time.perf_counter()
    pos = _Positions(particles_path)
    frames = _peekable(_iter_frames(path, "ENTRIES"))
    out = _AtomicParquet(out_path, CONTACT_SCHEMA)
    stats = {"duplicates": 0, "zero_force": 0}
    try:
        n_frames = n_rows = dropped = 0
        first = None
        boxes = []
        for fr in frames:
            if not fr.complete:
                _truncated_last(path, fr, None, frames, allow_truncated)
                dropped += 1
                break
            if len(fr.columns) < len(_CONTACT_NAMES):
                raise DumpFormatError(
                    f"{_where(path, fr)}: 'ITEM: ENTRIES {' '.join(fr.columns)}' has "
                    f"{len(fr.columns)} columns; need index, i, j, normal force xyz, "
                    "tangential force xyz (docs/interfaces.md)")
            names = _CONTACT_NAMES + [f"extra{k}" for k in range(len(fr.columns) - 9)]
            types = {c: pa.float64() for c in names}
            types["index"] = pa.int64()
            tab = _read_block(path, fr, names, types)
            if tab.num_rows < fr.n:
                _truncated_last(path, fr, tab.num_rows, frames, allow_truncated)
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
        meta = _base_meta(first, metadata)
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


def _case_metadata(case_path) -> tuple[dict, float | None, list[int], dict]:
    import yaml

    try:
        with open(case_path) as fh:
            case = yaml.safe_load(fh) or {}
    except OSError as exc:
        raise InputError(f"--case {case_path}: cannot read it ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"--case {case_path}: not valid YAML ({exc})") from None
    if not isinstance(case, dict):
        raise InputError(f"--case {case_path}: not a case.yaml (a mapping)")
    derived = case.get("derived", {}) or {}
    params = case.get("parameters", {}) or {}
    meta = {
        "gravity": derived.get("gravity"),
        "rho_p": params.get("rho_p"),
        "lammps_version": derived.get("lammps_version"),
        "case": case.get("case"),
        "flow": case.get("flow"),
        "dt": derived.get("dt"),
    }
    return meta, derived.get("dt"), list(derived.get("frozen_types") or []), case


def expected_frames_of(case: dict) -> tuple[int | None, str]:
    """Frames a case's particle dump holds: n_snapshots, plus one when the sampling run
    starts on a multiple of sample_every (LAMMPS then also dumps its first step)."""
    n = (case.get("parameters") or {}).get("n_snapshots")
    if n is None:
        return None, ""
    derived = case.get("derived") or {}
    steps, every = derived.get("steps") or {}, derived.get("sample_every")
    if every and "prepare" in steps and "steady" in steps:
        start = int(steps["prepare"]) + int(steps["steady"])
        if start % int(every) == 0:
            return int(n) + 1, f"n_snapshots {n} + the frame at the sampling start, step {start}"
        return int(n), f"n_snapshots {n}"
    return int(n), f"n_snapshots {n}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="granflow parse",
        description="LAMMPS text dump(s) -> particles.parquet (and contacts.parquet)")
    ap.add_argument("dump", help="particle dump (dump custom, plain or .gz)")
    ap.add_argument("-o", "--out", required=True, help="particles.parquet to write")
    ap.add_argument("--contacts", help="contact dump (dump local)")
    ap.add_argument("--contacts-out", help="contacts.parquet to write (with --contacts)")
    ap.add_argument("--case", help="case.yaml: gravity, rho_p, dt, frozen_types; its frames "
                                   "are counted against n_snapshots, and its stress method's "
                                   "columns are required")
    ap.add_argument("--frozen-types", help="comma-separated atom types that are frozen "
                                           "(used when the dump has no i_frozen column)")
    ap.add_argument("--dt", type=float, help="time step (s), when the dump has no ITEM: TIME")
    ap.add_argument("--stress", choices=["virial", "contact"],
                    help="the stress method the parquet is for: virial requires the six "
                         "stress/atom columns (default: the case's, else no requirement)")
    ap.add_argument("--allow-truncated", action="store_true",
                    help="drop a truncated last frame (with a warning) instead of failing")
    args = ap.parse_args(argv)
    if args.contacts and not args.contacts_out:
        ap.error("--contacts needs --contacts-out")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        meta, dt, frozen, case = {}, None, [], {}
        if args.case:
            meta, dt, frozen, case = _case_metadata(args.case)
        if args.dt is not None:
            dt = args.dt
        if args.frozen_types:
            try:
                frozen = [int(t) for t in args.frozen_types.split(",") if t.strip()]
            except ValueError:
                raise InputError(f"--frozen-types {args.frozen_types!r}: expected integers "
                                 "like 3,4") from None
        stress = args.stress or (case.get("coarse_grain") or {}).get("stress")
        required = _STRESS if stress == "virial" else ()
        expected, why = expected_frames_of(case) if case else (None, "")
        s = parse_particles(args.dump, args.out, metadata=meta, frozen_types=frozen, dt=dt,
                            allow_truncated=args.allow_truncated, required=required,
                            expected_frames=expected, expected_why=why,
                            why_required="the virial stress method needs the six "
                                         "stress/atom columns (c_ID[1] .. c_ID[6])")
        print(f"{args.dump}: {s['n_frames']} frames, {s['n_rows']} rows, "
              f"{s['bytes'] / 1e6 / max(s['seconds'], 1e-9):.0f} MB/s -> {args.out}")
        if args.contacts:
            c = parse_contacts(args.contacts, args.contacts_out, particles_path=args.out,
                               metadata=meta, allow_truncated=args.allow_truncated)
            print(f"{args.contacts}: {c['n_frames']} frames, {c['n_rows']} contacts "
                  f"({c['duplicates']} duplicates, {c['zero_force']} zero-force dropped), "
                  f"{c['bytes'] / 1e6 / max(c['seconds'], 1e-9):.0f} MB/s -> "
                  f"{args.contacts_out}")
    except InputError as exc:
        print(f"granflow parse: {exc}", file=sys.stderr)
        return exc.exit_code
    except FileNotFoundError as exc:
        print(f"granflow parse: {exc.filename}: no such file", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
