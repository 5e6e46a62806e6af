"""Atomic outputs: write under a temporary name in the target folder, then rename.

A stage killed mid-write (SIGKILL, a SLURM time limit) leaves at most a `.<name>.*.tmp`
file, never a truncated file under the final name: rename within one filesystem is
atomic. Every writer of a workflow output goes through `atomic_path` or `write_text`.

A full disk (ENOSPC, EDQUOT, or a library's error with less than FULL_BYTES free) ends
in a `DiskFullError`: one line naming the file, the free space and, where known, the
size the file needed; the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from granflow.errors import RunError

_UMASK = os.umask(0)   # read once, at import (os.umask is the only portable reader)
os.umask(_UMASK)


def publish(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Give the finished temporary file `tmp` an ordinary file's mode and rename it to `final`."""
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, final)


# below this many free bytes a failed write is put down to a full disk, whatever the
# library's own words (netCDF4 says only "NetCDF: HDF error")
FULL_BYTES = 1 << 20


class DiskFullError(RunError):
    """A write that failed because its filesystem is full (ENOSPC, EDQUOT, or a library
    error with less than FULL_BYTES left): exit code 1, the message names the file."""


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} TB"


def disk_full(exc: BaseException, final: str | os.PathLike, tmp: str | os.PathLike | None = None,
              needed: int | None = None) -> DiskFullError | None:
    """The one-line DiskFullError for `exc`, raised while writing `final` (through the
    temporary `tmp`), when the disk is full; None for any other failure. `needed`: the
    bytes the write needed, when known."""
    errno_ = getattr(exc, "errno", None)
    folder = Path(final).parent
    try:
        st = os.statvfs(folder)
        free = st.f_bavail * st.f_frsize
    except OSError:
        free = None
    full = errno_ in (errno.ENOSPC, errno.EDQUOT) or (
        isinstance(exc, (OSError, RuntimeError)) and free is not None and free < FULL_BYTES)
    if not full:
        return None
    written = None
    if tmp is not None:
        with contextlib.suppress(OSError):
            written = Path(tmp).stat().st_size
    parts = [f"{final}: no space left on device"
             + (f" ({_size(free)} free in {folder})" if free is not None else "")]
    if needed is not None:
        parts.append(f"the file needs {_size(needed)}")
    elif written:
        parts.append(f"{_size(written)} were written when the disk filled: it needs more "
                     "than that")
    parts.append("nothing was left under its name; free space and run it again")
    return DiskFullError("; ".join(parts))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it to `path`.

    The temporary file keeps the final suffix (``.profiles.abc123.tmp.nc``) so that
    writers that choose a format from the suffix (xarray, matplotlib) still work. On an
    exception the temporary file is removed and `path` is left as it was.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=f".tmp{final.suffix}",
                                   dir=final.parent)
    except OSError as exc:
        full = disk_full(exc, final)
        if full is None:
            raise
        raise full from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        publish(tmp_path, final)
    except BaseException as exc:
        full = disk_full(exc, final, tmp_path, getattr(exc, "granflow_needed", None)) \
            if isinstance(exc, Exception) else None
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if full is not None:
            raise full from None
        raise


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` atomically; returns the final path."""
    data = text.encode()
    with atomic_path(path) as tmp:
        _write_all(tmp, data)
    return Path(path)


def _write_all(tmp: Path, data: bytes) -> None:
    try:
        tmp.write_bytes(data)
    except OSError as exc:
        exc.granflow_needed = len(data)  # the size a full disk message can name
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the final path."""
    with atomic_path(path) as tmp:
        _write_all(tmp, data)
    return Path(path)
