"""Atomic outputs: write under a temporary name in the target folder, then rename.

A stage killed mid-write (SIGKILL, a SLURM time limit) leaves at most a `.<name>.*.tmp`
file, never a truncated file under the final name: rename within one filesystem is
atomic. Every writer of a workflow output goes through `atomic_path` or `write_text`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

_UMASK = os.umask(0)   # read once, at import (os.umask is the only portable reader)
os.umask(_UMASK)


def publish(tmp: str | os.PathLike, final: str | os.PathLike) -> None:
    """Give the finished temporary file `tmp` an ordinary file's mode and rename it to `final`."""
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, final)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it to `path`.

    The temporary file keeps the final suffix (``.profiles.abc123.tmp.nc``) so that
    writers that choose a format from the suffix (xarray, matplotlib) still work. On an
    exception the temporary file is removed and `path` is left as it was.
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{final.stem}.", suffix=f".tmp{final.suffix}",
                               dir=final.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        publish(tmp_path, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` atomically; returns the final path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the final path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
