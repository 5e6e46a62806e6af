"""LAMMPS text dump frames: splitting a dump into frames, their headers, their number
blocks, truncation and the diagnosis of a bad line (granflow.io.parse is the stage).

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

``dump local`` has the same frame layout with ``NUMBER OF ENTRIES`` / ``ENTRIES``.

Frames are located in large byte chunks (``bytes.find`` on ``ITEM:``, one chunk read
ahead on a thread) and a frame's number block is parsed by ``pyarrow.csv.read_csv`` with
given column names and types. Anything wrong raises :class:`DumpFormatError`, whose
message names the file, the frame index and its timestep, and what was wrong.
"""

from __future__ import annotations

import gzip
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pyarrow as pa
import pyarrow.csv as pacsv

from granflow.errors import InputError

log = logging.getLogger("granflow.parse")  # the stage's logger: warnings read "granflow.io.parse"

CHUNK = 1 << 24  # 16 MiB read size
BLOCK = 1 << 20  # read_csv block of a joined read: the unit of its multi-threaded parsing


class DumpFormatError(InputError):
    """A LAMMPS dump that cannot be read: the message names the file, frame and problem."""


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



def open_dump(path: Path):
    """The dump as a binary file: gunzipped when it starts with the gzip magic."""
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



def where_frame(path, frame: Frame | int, step=None) -> str:
    if isinstance(frame, Frame):
        frame, step = frame.index, frame.step
    s = f"{path}: frame {frame}"
    return s + (f" (timestep {step})" if step is not None else "")



def iter_frames(path: Path, kind: str, chunk: int = CHUNK) -> Iterator[Frame]:
    """Yield the frames of a `dump custom` (kind 'ATOMS') or `dump local` ('ENTRIES').

    The file is read in `chunk`-byte pieces; a frame's number block runs from the end of
    its `ITEM: <kind>` line to the next `ITEM:` (number lines never contain it).
    """
    count_item = b"ITEM: NUMBER OF " + kind.encode()
    data_item = b"ITEM: " + kind.encode()
    with open_dump(path) as fh, ThreadPoolExecutor(1, thread_name_prefix="granflow-read") as pool:
        sc = _Chunks(fh, pool, chunk)
        sc.more()
        index = 0
        while sc.next_frame():
            hdr_end = _header_end(sc, data_item)
            if hdr_end < 0:
                step, t, n = _header_partial(sc.buf[sc.pos:], count_item)
                yield Frame(index, step, t, n, [], [], [], memoryview(b""), complete=False,
                            problem="the frame header is cut off (the file ends inside it)")
                return
            fr = _parse_header(path, index, sc.buf[sc.pos:hdr_end + 1].decode("ascii", "replace"),
                               kind)
            ds, de = _data_end(sc, hdr_end + 1)
            _fill_data(fr, sc, ds, de, fh)
            yield fr
            if not fr.complete:
                return
            sc.pos = de
            index += 1


class _Chunks:
    """The bytes of a dump read `chunk` bytes at a time, one chunk read (and gunzipped)
    ahead on a thread: `buf` from `pos` is the unconsumed part, `base` the file offset of
    ``buf[0]``."""

    def __init__(self, fh, pool: ThreadPoolExecutor, chunk: int):
        self.fh, self.pool, self.chunk = fh, pool, chunk
        self.buf = b""
        self.base = 0  # file offset of buf[0]
        self.pos = 0  # start of the unconsumed part of buf
        self.eof = False
        self.ahead = pool.submit(fh.read, chunk)

    def more(self) -> int:
        """Append a chunk, dropping buf[:pos]; return the shift applied to offsets (-1 at
        the end of the file)."""
        if self.eof:
            return -1
        piece = self.ahead.result()
        self.ahead = self.pool.submit(self.fh.read, self.chunk) if piece else None
        if not piece:
            self.eof = True
            return -1
        shift = self.pos
        self.buf = self.buf[self.pos:] + piece
        self.base += shift
        self.pos = 0
        return shift

    def next_frame(self) -> bool:
        """Move `pos` past blank space to the next frame's first byte, reading more as
        needed; False at the end of the file."""
        while True:
            buf, pos = self.buf, self.pos
            while pos < len(buf) and buf[pos] in b" \t\r\n":
                pos += 1
            self.pos = pos
            if pos < len(buf):
                return True
            if self.more() < 0:
                return False


def _header_end(sc: _Chunks, data_item: bytes) -> int:
    """Index in ``sc.buf`` of the newline that ends the `ITEM: <kind>` line of the frame
    at ``sc.pos`` (reading more as needed); -1 when the file ends first."""
    search = sc.pos
    while True:
        k = sc.buf.find(data_item, search)
        hdr_end = sc.buf.find(b"\n", k) if k >= 0 else -1
        if hdr_end >= 0:
            return hdr_end
        search = max(sc.pos, len(sc.buf) - len(data_item) - 1) if k < 0 else k
        shift = sc.more()
        if shift < 0:
            return -1
        search -= shift


def _data_end(sc: _Chunks, ds: int) -> tuple[int, int]:
    """(start, end) in ``sc.buf`` of the number block starting at `ds`: it ends at the
    next `ITEM:` or at the end of the file (reading more as needed shifts `ds`)."""
    search = ds
    while True:
        de = _find_item(sc.buf, search)
        if de >= 0:
            return ds, de
        search = max(ds, len(sc.buf) - 5)
        shift = sc.more()
        if shift < 0:
            return ds, len(sc.buf)
        ds -= shift
        search -= shift


def _fill_data(fr: Frame, sc: _Chunks, ds: int, de: int, fh) -> None:
    """Give `fr` its number block ``sc.buf[ds:de]``; a block cut by the end of the file
    (or of a truncated .gz) makes the frame incomplete."""
    buf = sc.buf
    fr.data = memoryview(buf)[ds:de]
    fr.offset = sc.base + ds
    fr.nlines = buf.count(b"\n", ds, de)
    if de == len(buf) and de > ds and buf[de - 1] != 0x0A:
        fr.complete = False
        fr.problem = "the last data line is cut off (the file ends inside it)"
    elif de == len(buf) and getattr(fh, "truncated", False):
        fr.complete = False
        fr.problem = "the compressed stream ends early (truncated .gz)"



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
                step = int(lines[k + 1])
                k += 2
            elif line == "ITEM: TIME":
                t = float(lines[k + 1])
                k += 2
            elif line == f"ITEM: NUMBER OF {kind}":
                n = int(lines[k + 1])
                k += 2
            elif line.startswith("ITEM: BOX BOUNDS"):
                flags = line.split()[3:]
                if flags[:3] == ["xy", "xz", "yz"] or len(flags) > 3:
                    raise DumpFormatError(
                        f"{where_frame(path, index, step)}: triclinic box ({line!r}) is not "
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
                    f"{where_frame(path, index, step)}: unexpected header line {line!r}")
    except (IndexError, ValueError) as exc:
        if isinstance(exc, DumpFormatError):
            raise
        raise DumpFormatError(
            f"{where_frame(path, index, step)}: malformed frame header ({exc}):\n{header}") from None
    if step is None or n is None or not columns:
        missing = [name for name, v in (("TIMESTEP", step), (f"NUMBER OF {kind}", n),
                                         (kind, columns or None)) if v is None]
        raise DumpFormatError(
            f"{where_frame(path, index, step)}: frame header lacks ITEM: {', '.join(missing)}")
    return Frame(index, step, t, n, boundary, box, columns, memoryview(b""))


# ---------------------------------------------------------------------------------------
# number blocks

def read_block(path, fr: Frame, names: list[str], types: dict) -> pa.Table:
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
            f"{where_frame(path, fr)}: {_diagnose(path, fr, names, str(exc))}") from None
    if trailing:
        tab = tab.drop_columns(["__trailing__"])
    if tab.num_rows > fr.n:
        raise DumpFormatError(
            f"{where_frame(path, fr)}: {tab.num_rows} data lines but NUMBER OF "
            f"{'ATOMS' if 'id' in names else 'ENTRIES'} is {fr.n}")
    return tab


def _diagnose(path, fr: Frame, names: list[str], arrow_msg: str) -> str:
    """Find the first bad line of a block (slow path, only on error)."""
    ncol = len(names)
    block = "atom" if "id" in names else "entry"
    for lineno, raw in enumerate(bytes(fr.data).split(b"\n"), start=1):
        if not raw.strip():
            continue
        at = f"line {lineno} of the {block} block (line {file_line(path, fr.offset) + lineno} " \
                "of the file)"
        fields = raw.split()
        if len(fields) != ncol:
            return (f"{at} has {len(fields)} fields, the header names {ncol} "
                    f"({' '.join(names)}): {raw[:120].decode(errors='replace')!r}")
        for name, tok in zip(names, fields):
            try:
                float(tok)
            except ValueError:
                return (f"{at}: field {name!r} = {tok.decode(errors='replace')!r} "
                        "is not a number")
    return f"cannot parse the number block ({arrow_msg})"


def file_line(path, offset: int) -> int:
    """Number of lines before byte `offset` of the (decompressed) file."""
    count = 0
    with open_dump(Path(path)) as fh:
        while offset > 0:
            chunk = fh.read(min(CHUNK, offset))
            if not chunk:
                break
            count += chunk.count(b"\n")
            offset -= len(chunk)
    return count



def batchable(fr: Frame) -> bool:
    """A frame whose number block can be parsed joined with its neighbours': exactly
    NUMBER OF ATOMS newline-terminated lines and no trailing blank (dump local style)."""
    data = fr.data
    if fr.n <= 0 or fr.nlines != fr.n or len(data) == 0 or data[-1] != 0x0A:
        return False
    nl = bytes(data[:4096]).find(b"\n")
    return nl > 0 and data[nl - 1] != 0x20


def read_joined(frames: list[Frame], names: list[str], types: dict,
                block: int = BLOCK) -> pa.Table | None:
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
            read_options=pacsv.ReadOptions(column_names=names, block_size=block,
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


# ---------------------------------------------------------------------------------------
# what follows a frame; truncation

class Then:
    """Stands in for the frame iterator: the frame that follows is already known."""

    def __init__(self, fr: Frame):
        self.fr = fr

    def peek_next(self):
        return self.fr


class Peekable:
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


def truncated_last(path, fr: Frame, nrows: int | None, frames, allow_truncated: bool) -> bool:
    """Decide about a short frame: True = drop it (truncated last frame, allowed).

    Raises DumpFormatError when it is not the last frame or truncation is not allowed.
    """
    kind = "ENTRIES" if fr.columns and fr.columns[0] == "index" else "ATOMS"
    problem = fr.problem or f"{nrows} data lines but NUMBER OF {kind} is {fr.n}"
    if fr.complete and frames.peek_next() is not None:
        raise DumpFormatError(f"{where_frame(path, fr)}: {problem}")
    msg = f"{where_frame(path, fr)}: truncated last frame: {problem}"
    if not allow_truncated:
        raise DumpFormatError(msg + "; pass allow_truncated=True (--allow-truncated) to "
                                    "drop it")
    log.warning("%s; frame dropped", msg)
    return True


# ---------------------------------------------------------------------------------------
# checks of the values (vectorised: one pass per column on the good path)
