"""LAMMPS binary dumps: the frames of a `dump custom` written to a file whose name ends in
``.bin`` (raw doubles, no text formatting), read frame by frame; joining the dumps of a
run's segments (granflow.io.parse reads them, granflow.lammps.runner joins them).

Layout (LAMMPS 29Sep2021, binary format revision 2, as Debian's ``lmp`` writes it; read
off its bytes and checked against its text dump in tests/test_bindump.py). Every frame is
self-contained, native byte order (little-endian here; the endian flag says so)::

    int64     -10                       minus the length of the magic string
    char[10]  "DUMPCUSTOM"
    int32     1                         endian flag
    int32     2                         format revision
    int64     timestep
    int64     natoms                    rows of the frame
    int32     triclinic                 0 (granflow refuses 1)
    int32[6]  boundary                  x lo, x hi, y lo, ...: 0 p, 1 f, 2 s, 3 m
    float64[6] xlo xhi ylo yhi zlo zhi
    int32     size_one                  columns per row
    int32     len, char[len]            unit style (`dump_modify units yes`; else len 0)
    int8      time flag                 1 with `dump_modify time yes`, then:
    float64   time                      (only when the flag is 1)
    int32     len, char[len]            the column names, separated by blanks
    int32     nchunks                   one per writing MPI rank
    nchunks x (int32 m, float64[m])     m = rows of the chunk * size_one, row-major

Ids, types and ``i_*`` columns are doubles in the file (exact below 2^53) and become
integers here, as the text parser reads them. With ``dump_modify sort id`` the chunks
follow each other in id order (measured on 1 and 2 ranks).

Memory: one frame at a time (its header and chunk bytes), whatever the number of frames.
Errors: :class:`granflow.io.textdump.DumpFormatError` naming the file, the frame (index,
timestep) and the byte offset; a file that ends inside a frame gives an incomplete frame
(``complete`` False, ``problem`` says where), as the text reader does.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import pyarrow as pa

from granflow.io.parquet import to_arrow
from granflow.io.textdump import DumpFormatError, Frame, open_dump, where_frame

MAGIC = b"DUMPCUSTOM"
REVISION = 2
_START = struct.pack("<q", -len(MAGIC)) + MAGIC
_FIXED = struct.Struct("<ii qq i 6i")  # endian, revision, step, natoms, triclinic, boundary
_BOX = struct.Struct("<6d")
_INT = struct.Struct("<i")
_DOUBLE = struct.Struct("<d")
_BOUNDARY = "pfsm"
_MAX_TEXT = 1 << 16  # longest unit / column string accepted (a corrupt length otherwise)


@dataclass
class BinFrame(Frame):
    """One frame of a binary dump: its header and its values as written."""

    size_one: int = 0
    units: str = ""
    header: bytes = b""  # the header as written (granflow.lammps.runner copies it)
    time_at: int = -1  # byte offset of the time double in `header` (-1: no time)
    payload: list = field(default_factory=list)  # the chunks: (bytes of m doubles, rows)
    chunks: list = field(default_factory=list)  # (file offset of the chunk's doubles, rows)

    @property
    def nbytes(self) -> int:
        """Bytes of the frame's values."""
        return 8 * self.n * self.size_one

    def values(self) -> np.ndarray:
        """The frame's values, shape (rows, size_one), float64 (read-only when one chunk)."""
        parts = [np.frombuffer(b, dtype="<f8") for b, _ in self.payload]
        flat = parts[0] if len(parts) == 1 else np.concatenate(parts) if parts else \
            np.empty(0)
        return flat.reshape(-1, max(self.size_one, 1))

    def raw(self, time_offset: float = 0.0) -> bytes:
        """The frame's bytes as written, `time_offset` (s) added to its time."""
        head = self.header
        if time_offset and self.time_at >= 0:
            t = _DOUBLE.unpack_from(head, self.time_at)[0] + time_offset
            head = head[:self.time_at] + _DOUBLE.pack(t) + head[self.time_at + 8:]
        return head + b"".join(_INT.pack(len(b) // 8) + b for b, _ in self.payload)


def is_binary(path) -> bool:
    """Whether `path` is a LAMMPS binary dump: its first bytes are the revision-2 magic
    (also through gzip), or its name ends in .bin or .bin.gz (then a file without the
    magic is refused by the reader with a message saying so)."""
    name = Path(path).name
    if name.endswith(".bin") or name.endswith(".bin.gz"):
        return True
    try:
        with open_dump(Path(path)) as fh:
            return fh.read(len(_START)) == _START
    except OSError:
        return False


def where_row(path, fr: BinFrame, row: int, column: str | None) -> str:
    """'<file>: frame k (timestep s), atom row r (byte B of the file), column c (name)'
    for 0-based `row` of the frame."""
    left, start = row, fr.chunks[0][0] if fr.chunks else fr.offset
    for off, rows in fr.chunks:
        if left < rows:
            start = off + 8 * left * fr.size_one
            break
        left -= rows
    text = f"{where_frame(path, fr)}, atom row {row + 1}"
    if column is not None and column in fr.columns:
        j = fr.columns.index(column)
        text += f" (byte {start + 8 * j} of the file), column {j + 1} ({column})"
    else:
        text += f" (byte {start} of the file)"
    return text


class _Reader:
    """Exact reads from a (possibly gzipped) file, counting the bytes consumed."""

    def __init__(self, fh):
        self.fh, self.pos = fh, 0

    def take(self, n: int) -> bytes:
        b = self.fh.read(n) if n else b""
        self.pos += len(b)
        return b


class _Cut(Exception):
    """The file ended inside a frame."""


def iter_frames(path) -> Iterator[BinFrame]:
    """Yield the frames of a binary dump, one at a time; a last frame cut by the end of the
    file comes with ``complete`` False and stops the iteration."""
    path = Path(path)
    with open_dump(path) as fh:
        rd = _Reader(fh)
        index = 0
        while True:
            fr = _read_frame(path, rd, index)
            if fr is None:
                return
            yield fr
            if not fr.complete:
                return
            index += 1


def _read_frame(path: Path, rd: _Reader, index: int) -> BinFrame | None:
    """The next frame of `rd` (None at the end of the file): its magic, its header, then
    its chunks of values; a frame the file ends inside comes back incomplete."""
    start = rd.pos
    head = bytearray()
    fr = BinFrame(index, None, None, 0, [], [], [], memoryview(b""), offset=start)

    def take(n: int) -> bytes:
        b = rd.take(n)
        head.extend(b)
        if len(b) < n:
            raise _Cut
        return b

    def bad(what: str):
        return DumpFormatError(f"{where_frame(path, fr.index, fr.step)} at byte {start}: {what}")

    try:
        first = rd.take(len(_START))
        if not first:
            return None
        head.extend(first)
        _check_magic(first, bad)
        nchunks = _read_header(fr, head, take, bad)
        _read_chunks(fr, rd, nchunks, bad)
    except _Cut:
        _mark_cut(fr, rd)
    return fr


def _check_magic(first: bytes, bad) -> None:
    """Refuse a frame whose first bytes are not the revision-2 magic (raise _Cut where the
    file ends inside it)."""
    if len(first) < len(_START):
        if _START.startswith(first):
            raise _Cut
        raise bad(_not_binary(first))
    if first != _START:
        raise bad(_not_binary(first))


def _read_header(fr: BinFrame, head: bytearray, take, bad) -> int:
    """Read and check the frame header after the magic into `fr` (``fr.header``: its
    bytes as written); return the number of chunks that follow."""
    endian, rev, fr.step, fr.n, triclinic, *bnd = _FIXED.unpack(take(_FIXED.size))
    if endian != 1:
        raise bad(f"endian flag {endian:#x}: written on a machine of the other byte "
                  "order; convert it with LAMMPS tools/binary2txt there")
    if rev != REVISION:
        raise bad(f"binary dump format revision {rev}; granflow reads revision "
                  f"{REVISION} (LAMMPS 29Sep2021)")
    if triclinic:
        raise bad("triclinic box: not supported by granflow.parse")
    if fr.n < 0 or not all(0 <= b < 4 for b in bnd):
        raise bad(f"corrupt header (natoms {fr.n}, boundary {bnd})")
    fr.boundary = [_BOUNDARY[bnd[2 * d]] + _BOUNDARY[bnd[2 * d + 1]] for d in range(3)]
    box = _BOX.unpack(take(_BOX.size))
    fr.box = [[box[0], box[1]], [box[2], box[3]], [box[4], box[5]]]
    (fr.size_one,) = _INT.unpack(take(4))
    fr.units = _text(take, bad, "unit style")
    (flag,) = take(1)
    if flag:
        time_at = len(head)
        (fr.time,) = _DOUBLE.unpack(take(8))
        fr.time_at = time_at
    cols = _text(take, bad, "column names")
    fr.columns = cols.split()
    if fr.size_one < 1 or len(fr.columns) != fr.size_one:
        raise bad(f"{fr.size_one} values per row but {len(fr.columns)} column names "
                  f"({cols!r})")
    (nchunks,) = _INT.unpack(take(4))
    if not 0 <= nchunks <= max(fr.n, 1 << 16):
        raise bad(f"corrupt header ({nchunks} chunks)")
    fr.header = bytes(head)
    return nchunks


def _read_chunks(fr: BinFrame, rd: _Reader, nchunks: int, bad) -> None:
    """Read the frame's `nchunks` chunks of values into ``fr.payload`` and ``fr.chunks``;
    their rows must add up to natoms."""
    rows = 0
    for _ in range(nchunks):
        b = rd.take(4)
        if len(b) < 4:
            raise _Cut
        (m,) = _INT.unpack(b)
        if m < 0 or m % fr.size_one or rows + m // fr.size_one > fr.n:
            raise bad(f"a chunk of {m} values at byte {rd.pos - 4} does not fit "
                      f"{fr.n - rows} more rows of {fr.size_one} values")
        at = rd.pos
        data = rd.take(8 * m)
        if len(data) < 8 * m:
            fr.nlines = rows + len(data) // (8 * fr.size_one)  # whole rows read
            raise _Cut
        fr.payload.append((data, m // fr.size_one))
        fr.chunks.append((at, m // fr.size_one))
        rows += m // fr.size_one
    if rows != fr.n:
        raise bad(f"{rows} rows in its {nchunks} chunk(s) but natoms is {fr.n}")


def _mark_cut(fr: BinFrame, rd: _Reader) -> None:
    """Mark a frame the file ends inside incomplete, saying where it ends."""
    fr.complete = False
    got = max(fr.nlines, sum(r for _, r in fr.payload))
    fr.problem = (f"the file ends inside the atom values ({got} of {fr.n} rows complete)"
                  if fr.header else "the frame header is cut off (the file ends inside it)")
    if getattr(rd.fh, "truncated", False):
        fr.problem += "; the compressed stream ends early (truncated .gz)"


def _text(take, bad, what: str) -> str:
    (k,) = _INT.unpack(take(4))
    if not 0 <= k <= _MAX_TEXT:
        raise bad(f"corrupt header (length {k} of the {what})")
    return take(k).decode("ascii", "replace")


def _not_binary(first: bytes) -> str:
    return ("no DUMPCUSTOM magic string: not a LAMMPS binary dump of format revision 2 (a "
            "text dump, or a binary one of a LAMMPS before 2021: convert it with LAMMPS "
            "tools/binary2txt)")


def table(path, fr: BinFrame, types: dict) -> pa.Table:
    """The frame's values as a table of `types` (pyarrow types by column name): integer
    columns from their doubles, refused (naming the row) where not finite and integral."""
    tab, bad = _table_of(fr.values(), fr.columns, types)
    if bad is not None:
        row, name, value = bad
        raise DumpFormatError(f"{where_row(path, fr, row, name)}: value {value!r} is not an "
                              "integer")
    return tab


def joined_table(frames: list[BinFrame], columns: list[str], types: dict) -> pa.Table | None:
    """`table` of several frames' rows at once (the same columns); None where a value is
    refused: the caller then goes frame by frame, which names the row."""
    vals = np.concatenate([fr.values() for fr in frames]) if len(frames) > 1 \
        else frames[0].values()
    tab, bad = _table_of(vals, columns, types)
    return tab if bad is None else None


def _table_of(vals: np.ndarray, columns: list[str], types: dict):
    """(table, None), or (None, (row, column, value)) at the first non-integer value of
    an integer column."""
    arrays = []
    for j, name in enumerate(columns):
        col = vals[:, j]
        t = types.get(name, pa.float64())
        if pa.types.is_integer(t):
            with np.errstate(invalid="ignore"):
                ints = col.astype(f"int{t.bit_width}")
                bad = ints != col
            if bad.any():
                row = int(np.argmax(bad))
                return None, (row, name, float(col[row]))
            arrays.append(to_arrow(ints))
        else:
            arrays.append(to_arrow(col))
    return pa.Table.from_arrays(arrays, names=list(columns)), None


def copy_frames(src, out, before: int | None, time_offset: float = 0.0) -> int:
    """Write the frames of binary dump `src` whose timestep is below `before` (all: None)
    to the open binary file `out`, `time_offset` (s) added to their times; return how
    many. A frame cut by a kill (always at or after `before`) ends the copy."""
    n = 0
    for fr in iter_frames(src):
        if not fr.complete:
            break
        if before is None or fr.step < before:
            out.write(fr.raw(time_offset))
            n += 1
    return n


def load_frames(path) -> list[BinFrame]:
    """Every complete frame of a (small) binary dump, in memory: for tests and tools."""
    return [fr for fr in iter_frames(path) if fr.complete]
