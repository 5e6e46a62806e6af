"""The binary particle dump (granflow.io.bindump) against the text dump of the same real run.

One rendered case input (the tiny couette case, virial stress) gets a second particle dump
beside its own `particles.bin`: the same columns at the same steps as text with `%.17g`,
which a double survives exactly. The binary frames must hold the same values bit for bit,
on 1 and 2 MPI ranks (2 ranks: two chunks per frame), and `granflow parse` must give the
same particles.parquet from either. Bad binary input gets the one-line errors of
docs/bad_input.md (rows 61-71).
"""
from __future__ import annotations

import json
import re
import struct
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from granflow import cli
from granflow.config.sweep import expand, write_case_yaml
from granflow.io import bindump
from granflow.lammps import runner as lammps
from granflow.lammps.render import render

from conftest import tiny_config

pytestmark = pytest.mark.lammps


def _twin_run(folder: Path, ranks: int):
    """The tiny couette case's input with a %.17g text twin of its binary particle dump."""
    case = [c for c in expand(tiny_config(ranks=ranks)) if c.study == "couette"][0]
    folder.mkdir(parents=True)
    write_case_yaml(case, folder / "case.yaml")
    text = render(case)
    dump = re.search(r"^dump\s+particles all custom (\d+) particles\.bin (.*)$", text, re.M)
    assert dump, "the rendered input has no binary particle dump"
    twin = (f"dump            twin all custom {dump.group(1)} particles.txt {dump.group(2)}\n"
            "dump_modify     twin sort id format float %.17g time yes\n")
    text = re.sub(r"^(dump_modify\s+particles .*\n)", lambda m: m.group(1) + twin, text, flags=re.M)
    (folder / "in.lmp").write_text(text)
    res = subprocess.run(lammps.command(ranks), cwd=folder, env=lammps.environment(),
                         capture_output=True, text=True, timeout=300)
    log = (folder / "log.lammps").read_text()
    assert res.returncode == 0 and "GRANFLOW-DONE" in log, log[-2000:]
    return case, folder


@pytest.fixture(scope="module")
def run1(tmp_path_factory, lmp_available):
    return _twin_run(tmp_path_factory.mktemp("bindump") / "np1", 1)


@pytest.fixture(scope="module")
def run2(tmp_path_factory, lmp_available):
    return _twin_run(tmp_path_factory.mktemp("bindump") / "np2", 2)


def read_text_dump(path: Path) -> list[dict]:
    """Independent reader: plain Python, line by line, float() on every token."""
    lines, frames, k = path.read_text().splitlines(), [], 0
    while k < len(lines):
        assert lines[k] == "ITEM: TIME" and lines[k + 2] == "ITEM: TIMESTEP", lines[k:k + 3]
        n = int(lines[k + 5])
        frames.append({"time": float(lines[k + 1]), "step": int(lines[k + 3]), "n": n,
                       "boundary": lines[k + 6].split()[3:],
                       "box": [[float(v) for v in lines[k + 7 + d].split()] for d in range(3)],
                       "columns": lines[k + 10].split()[2:],
                       "rows": np.array([[float(v) for v in ln.split()]
                                         for ln in lines[k + 11:k + 11 + n]])})
        k += 11 + n
    return frames


@pytest.mark.parametrize("which", ["run1", "run2"])
def test_binary_frames_equal_the_text_twin_bit_for_bit(which, request):
    case, folder = request.getfixturevalue(which)
    ranks = case.parameters["ranks"]
    text = read_text_dump(folder / "particles.txt")
    binary = bindump.load_frames(folder / "particles.bin")
    assert len(binary) == len(text) >= case.parameters["n_snapshots"]
    for b, t in zip(binary, text):
        assert (b.step, b.n, b.columns, b.boundary, b.box) == \
            (t["step"], t["n"], t["columns"], t["boundary"], t["box"])
        # the text header prints the time with 16 significant digits, the binary the double
        assert float(f"{b.time:.16g}") == t["time"]
        assert b.time == pytest.approx(b.step * case.derived["dt"], rel=1e-12)
        assert len(b.chunks) == ranks  # one chunk per writing rank
        v = b.values()
        assert v.shape == t["rows"].shape == (case.derived["n_particles"], 17)
        assert np.array_equal(v.view(np.int64), t["rows"].view(np.int64))  # bit for bit, -0 too
        assert (np.diff(v[:, 0]) > 0).all()  # sort id across the chunks


@pytest.mark.parametrize("which", ["run1", "run2"])
def test_parse_gives_the_same_parquet_from_either_dump(which, request, tmp_path, capsys):
    _, folder = request.getfixturevalue(which)
    tabs, metas = {}, {}
    for name in ("particles.txt", "particles.bin"):
        out = tmp_path / f"{name}.parquet"
        rc = cli.main(["parse", str(folder / name), "-o", str(out), "--case",
                       str(folder / "case.yaml")])
        assert rc == 0, capsys.readouterr().err
        tabs[name] = pq.read_table(out)
        metas[name] = json.loads(pq.read_schema(out).metadata[b"granflow"])
    t, b = tabs["particles.txt"], tabs["particles.bin"]
    assert t.schema == b.schema
    for col in t.column_names:
        x, y = t[col].to_numpy(), b[col].to_numpy()
        if col == "time":  # the text header's 16 digits, the binary's double
            assert np.array_equal([float(f"{v:.16g}") for v in y], x)
        elif x.dtype.kind == "f":
            assert np.array_equal(x.view(np.int64), y.view(np.int64)), col
        else:
            assert np.array_equal(x, y), col
    assert metas["particles.bin"].pop("source").endswith("particles.bin")
    metas["particles.txt"].pop("source")
    assert metas["particles.txt"] == metas["particles.bin"]
    assert metas["particles.bin"]["missing_columns"] == sorted("fx fy fz omegax omegay omegaz".split())


def test_gzipped_binary_dump_parses_alike(run1, tmp_path, capsys):
    """A user's gzipped copy (p.bin.gz): the same parquet; cut short, a truncated last frame."""
    import gzip

    case, folder = run1
    data = (folder / "particles.bin").read_bytes()
    (tmp_path / "p.bin.gz").write_bytes(gzip.compress(data))
    for src, out in ((folder / "particles.bin", "a.parquet"), (tmp_path / "p.bin.gz", "b.parquet")):
        assert cli.main(["parse", str(src), "-o", str(tmp_path / out)]) == 0
    a, b = pq.read_table(tmp_path / "a.parquet"), pq.read_table(tmp_path / "b.parquet")
    assert a.schema == b.schema and a.num_rows == b.num_rows == \
        len(bindump.load_frames(folder / "particles.bin")) * case.derived["n_particles"]
    for col in a.column_names:  # bit for bit (the missing columns are NaN)
        x, y = a[col].to_numpy(), b[col].to_numpy()
        assert np.array_equal(x.view(np.int64) if x.dtype.kind == "f" else x,
                              y.view(np.int64) if y.dtype.kind == "f" else y), col
    cut = gzip.compress(data)
    rc, err = _parse(capsys, tmp_path, cut[:len(cut) * 9 // 10], name="cut.bin.gz")
    assert rc == 2 and "cut.bin.gz: frame 2 (timestep" in err and "truncated last frame" in err


def test_segments_of_a_binary_dump_join(run1, tmp_path):
    """merge_dumps on binary parts: a killed segment cut inside a frame after `before`, and
    the resumed one, whose times count from 0 (LAMMPS after read_restart): the frames once
    each, in order, the offset added to the resumed part's times."""
    _, folder = run1
    src = folder / "particles.bin"
    frames = bindump.load_frames(src)
    data = src.read_bytes()
    cut = frames[2]
    killed, resumed = tmp_path / "a.bin", tmp_path / "b.bin"
    killed.write_bytes(data[:cut.chunks[0][0] + 1000])  # frame 2 cut inside its values
    t0 = cut.time
    resumed.write_bytes(b"".join(fr.raw(-t0) for fr in frames[2:]))
    out = tmp_path / "joined.bin"
    assert lammps.merge_dumps([(killed, cut.step, 0.0), (resumed, None, t0)], out,
                              binary=bindump.copy_frames) == len(frames)
    joined = bindump.load_frames(out)
    assert [fr.step for fr in joined] == [fr.step for fr in frames]
    assert np.allclose([fr.time for fr in joined], [fr.time for fr in frames], rtol=1e-12, atol=0)
    assert all(np.array_equal(a.values(), b.values()) for a, b in zip(joined, frames))
    # no time offset: the joined file is the original, byte for byte
    resumed.write_bytes(data[cut.offset:])
    assert lammps.merge_dumps([(killed, cut.step, 0.0), (resumed, None, 0.0)], out,
                              binary=bindump.copy_frames) == len(frames)
    assert out.read_bytes() == data


# ------------------------------------------------------------------------- bad binary input

def _parse(capsys, tmp_path, data: bytes, *extra, name="bad.bin"):
    src = tmp_path / name
    src.write_bytes(data)
    rc = cli.main(["parse", str(src), "-o", str(tmp_path / "p.parquet"), *map(str, extra)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc:
        assert err.count("\n") == 1 and err.startswith("granflow parse: "), err
        assert not (tmp_path / "p.parquet").exists()
    return rc, err


def _set(data: bytes, at: int, fmt: str, value) -> bytes:
    return data[:at] + struct.pack(fmt, value) + data[at + struct.calcsize(fmt):]


def _value_at(fr, row: int, column: str) -> int:
    """Byte offset of (0-based row, column) in a one-chunk frame."""
    return fr.chunks[0][0] + 8 * (row * fr.size_one + fr.columns.index(column))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_value_named_by_frame_row_column(value, run1, tmp_path, capsys):
    _, folder = run1
    fr = bindump.load_frames(folder / "particles.bin")[1]
    at = _value_at(fr, 6, "vx")
    rc, err = _parse(capsys, tmp_path, _set((folder / "particles.bin").read_bytes(), at, "<d", value))
    assert rc == 2
    assert (f"bad.bin: frame 1 (timestep {fr.step}), atom row 7 (byte {at} of the file), "
            f"column 6 (vx): value {value!r} is not finite") in err


def test_duplicate_id_and_bad_diameter(run1, tmp_path, capsys):
    _, folder = run1
    data = (folder / "particles.bin").read_bytes()
    fr = bindump.load_frames(folder / "particles.bin")[2]
    twin = _set(data, _value_at(fr, 9, "id"), "<d", fr.values()[8, 0])
    rc, err = _parse(capsys, tmp_path, twin)
    assert rc == 2 and f"frame 2 (timestep {fr.step}), atom row 10" in err
    assert f"column 1 (id): atom id {int(fr.values()[8, 0])} appears twice in the frame" in err
    rc, err = _parse(capsys, tmp_path, _set(data, _value_at(fr, 2, "diameter"), "<d", -0.001))
    assert rc == 2 and "atom row 3" in err and "column 9 (diameter): diameter -0.001 is not positive" in err
    rc, err = _parse(capsys, tmp_path, _set(data, _value_at(fr, 2, "type"), "<d", 1.5))
    assert rc == 2 and "column 2 (type): value 1.5 is not an integer" in err


def test_truncated_binary_dump(run1, tmp_path, capsys):
    _, folder = run1
    data = (folder / "particles.bin").read_bytes()
    frames = bindump.load_frames(folder / "particles.bin")
    last = frames[-1]
    rc, err = _parse(capsys, tmp_path, data[:last.chunks[0][0] + 8 * 17 * 5 + 3])
    assert rc == 2
    assert (f"bad.bin: frame {last.index} (timestep {last.step}): truncated last frame: the file "
            f"ends inside the atom values (5 of {last.n} rows complete); pass "
            "allow_truncated=True (--allow-truncated) to drop it") in err
    rc, err = _parse(capsys, tmp_path, data[:last.offset + 30])
    assert rc == 2 and "truncated last frame: the frame header is cut off" in err
    rc, _ = _parse(capsys, tmp_path, data[:last.offset + 30], "--allow-truncated")
    assert rc == 0
    assert json.loads(pq.read_schema(tmp_path / "p.parquet").metadata[b"granflow"])["n_frames"] \
        == len(frames) - 1


def test_wrong_frame_count_against_the_case(run1, tmp_path, capsys):
    case, folder = run1
    n = len(bindump.load_frames(folder / "particles.bin"))
    doc = yaml.safe_load((folder / "case.yaml").read_text())
    doc["parameters"]["n_snapshots"] = 10
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    rc, err = _parse(capsys, tmp_path, (folder / "particles.bin").read_bytes(), "--case",
                     tmp_path / "case.yaml")
    assert rc == 2 and f"bad.bin: {n} complete frames, the case expects 10" in err


def test_corrupt_headers(run1, tmp_path, capsys):
    _, folder = run1
    data = (folder / "particles.bin").read_bytes()
    frames = bindump.load_frames(folder / "particles.bin")
    f1, f2 = frames[1], frames[2]
    step_at = f2.offset + 8 + 10 + 4 + 4  # after the magic, endian and revision
    rc, err = _parse(capsys, tmp_path, _set(data, step_at, "<q", f1.step))
    assert rc == 2 and (f"frame 2 (timestep {f1.step}): timestep {f1.step} repeats the "
                        f"previous frame's ({f1.step})") in err
    rc, err = _parse(capsys, tmp_path, _set(data, step_at + 8, "<q", f2.n + 1))
    assert rc == 2 and (f"frame 2 (timestep {f2.step}) at byte {f2.offset}: {f2.n} rows in its "
                        f"1 chunk(s) but natoms is {f2.n + 1}") in err
    rc, err = _parse(capsys, tmp_path, data[:f2.offset] + b"ITEM: TIMESTEP\n" + data[f2.offset:])
    assert rc == 2 and f"frame 2 at byte {f2.offset}: no DUMPCUSTOM magic string" in err
    rc, err = _parse(capsys, tmp_path, (folder / "particles.txt").read_bytes())
    assert rc == 2 and "bad.bin: frame 0 at byte 0: no DUMPCUSTOM magic string" in err
