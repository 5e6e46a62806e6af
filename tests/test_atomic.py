"""Atomic outputs get an ordinary file's mode (0666 less the umask), not mkstemp's 0600."""
from __future__ import annotations

import os
import stat
import subprocess
import textwrap

import pyarrow as pa

from conftest import ROOT

PY = str(ROOT / ".venv" / "bin" / "python")
ENV = {**os.environ, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_have_the_umasks_mode(tmp_path):
    from granflow.atomic import atomic_path, write_text
    from granflow.io.parquet import AtomicParquet

    umask = os.umask(0)
    os.umask(umask)
    want = 0o666 & ~umask
    write_text(tmp_path / "a.yaml", "a: 1\n")
    with atomic_path(tmp_path / "b.nc") as tmp:
        tmp.write_bytes(b"x")
    w = AtomicParquet(tmp_path / "c.parquet", pa.schema([("x", pa.float64())]))
    w.write(pa.table({"x": [1.0]}))
    w.commit({})
    for name in ("a.yaml", "b.nc", "c.parquet"):
        assert _mode(tmp_path / name) == want, (name, oct(_mode(tmp_path / name)), oct(want))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.yaml", "b.nc", "c.parquet"]


def test_a_group_umask_gives_group_readable_outputs(tmp_path):
    # a cluster group's umask 027: rw for the owner, r for the group, nothing for others
    code = textwrap.dedent(f"""
        import os
        os.umask(0o027)
        from granflow.atomic import write_text
        write_text({str(tmp_path / 'case.yaml')!r}, "a: 1\\n")
    """)
    subprocess.run([PY, "-c", code], env=ENV, check=True)
    assert _mode(tmp_path / "case.yaml") == 0o640
