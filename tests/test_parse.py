"""granflow.io.parse: LAMMPS text dumps -> parquet, checked against real `lmp` output.

The LAMMPS case: 216 spheres (d = 1 mm, SI) on a simple-cubic lattice of spacing 0.99 d,
so every neighbour pair overlaps by 0.01 d, resting on a frozen base layer (type 3,
i_frozen = 1), periodic in x and y, under gravity; gran/hooke/history with kt = 2/7 kn,
mu = 0.5 and no damping (gamma_n = 0, dampflag 0), so the forces that `compute pair/local`
recomputes at dump time equal those of the time step exactly (with damping they use the
end-of-step velocities and differ by O(gamma_n dt)). The values are compared with an
independent plain-Python reading of the same text.
"""

from __future__ import annotations

import gzip
import json
import logging
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from granflow.cli.parse import main
from granflow.io.parse import DumpFormatError, parse_contacts, parse_particles

G = 9.81
A = 0.00099  # lattice spacing (m)
L = 6 * A  # periodic box length in x and y

LMP_INPUT = f"""
units si
atom_style sphere
boundary p p fm
newton off
comm_modify vel yes
region box block 0 {L!r} 0 {L!r} 0 0.02 units box
create_box 4 box
fix fr all property/atom i_frozen ghost yes
pair_style gran/hooke/history 2568 NULL 0 NULL 0.5 0
pair_coeff * *
neighbor 0.0002 bin
neigh_modify delay 0 every 1 check yes
timestep 1e-6
lattice sc {A!r} origin 0.5 0.5 0.5
region basereg block 0 {L!r} 0 {L!r} 0.0004 0.0006 units box
create_atoms 3 region basereg
region fill block 0 {L!r} 0 {L!r} 0.001 0.0065 units box
create_atoms 1 region fill
group base type 3
group flow type 1
set group all diameter 0.001
set group all density 2500
set group base i_frozen 1
displace_atoms flow random 2e-6 2e-6 2e-6 4711 units box
neigh_modify exclude group base base
fix g all gravity {G} vector 0 0 -1
fix nve flow nve/sphere
compute sa all stress/atom NULL virial
compute prl all property/local patom1 patom2
compute pl all pair/local fx fy fz p1 p2 p3
thermo 100
dump d all custom 50 p.dump id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz c_sa[1] c_sa[2] c_sa[3] c_sa[4] c_sa[5] c_sa[6] i_frozen
dump_modify d sort id format float %.9g time yes
dump d2 all custom 50 p2.dump id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz c_sa[*]
dump_modify d2 sort id format float %.9g
dump c all local 50 c.dump index c_prl[1] c_prl[2] c_pl[1] c_pl[2] c_pl[3] c_pl[4] c_pl[5] c_pl[6]
dump_modify c format float %.9g
run 300
"""
N_FRAMES = 7
N_ATOMS = 252

CONTRACT = [
    ("step", pa.int64()), ("time", pa.float64()), ("id", pa.int64()), ("type", pa.int32()),
    *[(c, pa.float64()) for c in ("x y z vx vy vz omegax omegay omegaz diameter mass "
                                  "fx fy fz sxx syy szz sxy sxz syz").split()],
    ("frozen", pa.bool_()),
]
LMP_NAME = {"sxx": "c_sa[1]", "syy": "c_sa[2]", "szz": "c_sa[3]", "sxy": "c_sa[4]",
            "sxz": "c_sa[5]", "syz": "c_sa[6]"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    if shutil.which("lmp") is None:
        pytest.skip("LAMMPS `lmp` not on PATH")
    d = tmp_path_factory.mktemp("lmp")
    (d / "in.test").write_text(LMP_INPUT)
    subprocess.run(["lmp", "-in", "in.test", "-log", "log.test", "-screen", "none"],
                   cwd=d, check=True, timeout=60)
    return d


@pytest.fixture(scope="module")
def particles(run_dir) -> Path:
    out = run_dir / "particles.parquet"
    parse_particles(run_dir / "p.dump", out, metadata={"gravity": [0, 0, -G]})
    return out


def read_text_dump(path: Path, kind: str = "ATOMS") -> list[dict]:
    """Independent reader: plain Python, line by line, float()/int() on every token."""
    frames, lines, k = [], Path(path).read_text().splitlines(), 0
    while k < len(lines):
        fr = {"time": None}
        while not lines[k].startswith(f"ITEM: {kind}"):
            item = lines[k]
            if item == "ITEM: TIME":
                fr["time"] = float(lines[k + 1])
                k += 2
            elif item == "ITEM: TIMESTEP":
                fr["step"] = int(lines[k + 1])
                k += 2
            elif item.startswith("ITEM: NUMBER OF"):
                fr["n"] = int(lines[k + 1])
                k += 2
            elif item.startswith("ITEM: BOX BOUNDS"):
                fr["flags"] = item.split()[3:]
                fr["box"] = [[float(v) for v in lines[k + d].split()] for d in (1, 2, 3)]
                k += 4
        cols = lines[k].split()[2:]
        rows = [line.split() for line in lines[k + 1:k + 1 + fr["n"]]]
        fr["cols"] = {c: [r[m] for r in rows] for m, c in enumerate(cols)}
        frames.append(fr)
        k += 1 + fr["n"]
    return frames


def frame_starts(lines: list[str]) -> list[int]:
    return [k for k, line in enumerate(lines) if line.strip() == "ITEM: TIME"]


def assert_no_output(folder: Path, name: str):
    left = [p.name for p in folder.iterdir() if p.name.startswith(name)]
    assert left == [], f"left behind: {left}"


# ----------------------------------------------------------------------------- particles


def test_values_equal_text_to_the_last_digit(run_dir, particles):
    tab = pq.read_table(particles)
    text = read_text_dump(run_dir / "p.dump")
    assert len(text) == N_FRAMES and tab.num_rows == N_FRAMES * N_ATOMS
    steps = tab.column("step").to_numpy()
    for fr in text:
        sel = steps == fr["step"]
        assert sel.sum() == N_ATOMS
        got = {c: tab.column(c).to_numpy()[sel] for c in tab.column_names}
        np.testing.assert_array_equal(got["time"], fr["time"])
        np.testing.assert_array_equal(got["id"], [int(v) for v in fr["cols"]["id"]])
        np.testing.assert_array_equal(got["type"], [int(v) for v in fr["cols"]["type"]])
        for name, _typ in CONTRACT[4:-1]:
            want = np.array([float(v) for v in fr["cols"][LMP_NAME.get(name, name)]])
            np.testing.assert_array_equal(got[name], want, err_msg=name)
        np.testing.assert_array_equal(got["frozen"],
                                      [v == "1" for v in fr["cols"]["i_frozen"]])
    # the time column is ITEM: TIME = step * dt for this run
    np.testing.assert_allclose(tab.column("time").to_numpy(), steps * 1e-6, rtol=1e-12)


def test_columns_dtypes_and_metadata(particles):
    schema = pq.read_schema(particles)
    assert [(f.name, f.type) for f in schema] == CONTRACT
    meta = json.loads(schema.metadata[b"granflow"])
    assert meta["box"] == [[0.0, 0.00594], [0.0, 0.00594], [0.0, 0.02]]
    assert meta["periodic"] == [True, True, False]
    assert meta["boundary"] == ["pp", "pp", "fm"]
    assert meta["n_frames"] == N_FRAMES and meta["units"] == "si"
    assert meta["gravity"] == [0, 0, -G]
    assert "boxes" not in meta  # the box does not change in this run
    assert meta["missing_columns"] == []


def test_frozen_flags_from_types_and_time_from_dt(run_dir, particles, tmp_path):
    """p2.dump has neither i_frozen nor ITEM: TIME: frozen = type in frozen_types,
    time = step * dt; without dt it is an error."""
    ref = pq.read_table(particles)
    out = tmp_path / "p2.parquet"
    parse_particles(run_dir / "p2.dump", out, frozen_types=(3, 4), dt=1e-6)
    tab = pq.read_table(out)
    np.testing.assert_array_equal(tab.column("frozen").to_numpy(),
                                  tab.column("type").to_numpy() == 3)
    assert tab.column("frozen").to_numpy().sum() == N_FRAMES * 36  # 6 x 6 base layer
    assert tab.column("frozen").equals(ref.column("frozen"))
    np.testing.assert_array_equal(tab.column("time").to_numpy(),
                                  tab.column("step").to_numpy() * 1e-6)
    with pytest.raises(DumpFormatError, match=r"p2\.dump: frame 0 \(timestep 0\).*TIME"):
        parse_particles(run_dir / "p2.dump", tmp_path / "x.parquet")
    assert_no_output(tmp_path, "x.parquet")


def test_gz_gives_identical_output(run_dir, particles, tmp_path):
    gz = tmp_path / "p.dump.gz"
    gz.write_bytes(gzip.compress((run_dir / "p.dump").read_bytes()))
    parse_particles(gz, tmp_path / "gz.parquet", metadata={"gravity": [0, 0, -G]})
    assert pq.read_table(tmp_path / "gz.parquet").equals(pq.read_table(particles))


@pytest.mark.parametrize("chunk", [997, 4096])
def test_frames_across_read_chunks(run_dir, particles, tmp_path, monkeypatch, chunk):
    """Tiny read chunks: frame headers and atom lines split across chunk boundaries."""
    import granflow.io.parse as parse

    monkeypatch.setattr(parse, "CHUNK", chunk)
    monkeypatch.setattr(parse, "ROWS_PER_GROUP", 300)
    gz = tmp_path / "p.dump.gz"
    gz.write_bytes(gzip.compress((run_dir / "p.dump").read_bytes()))
    for src in (run_dir / "p.dump", gz):
        parse_particles(src, tmp_path / "c.parquet", metadata={"gravity": [0, 0, -G]})
        assert pq.read_table(tmp_path / "c.parquet").equals(pq.read_table(particles))


def _cut_last_frame(src: Path, dst: Path, *, keep_lines_of_last: int | None = None,
                    mid_line=False, header_lines: int | None = None):
    lines = src.read_text().splitlines(keepends=True)
    starts = frame_starts(lines)
    last = starts[-1]
    if header_lines is not None:
        text = "".join(lines[:last + header_lines])
    else:
        text = "".join(lines[:last + 11 + keep_lines_of_last])
        if mid_line:
            text += lines[last + 11 + keep_lines_of_last][:15]
    dst.write_text(text)


@pytest.mark.parametrize("how", ["missing_lines", "mid_line", "header"])
def test_truncated_last_frame(run_dir, tmp_path, how, caplog):
    bad = tmp_path / "cut.dump"
    kw = {"missing_lines": dict(keep_lines_of_last=100),
          "mid_line": dict(keep_lines_of_last=100, mid_line=True),
          "header": dict(header_lines=5)}[how]
    _cut_last_frame(run_dir / "p.dump", bad, **kw)
    with pytest.raises(DumpFormatError) as err:
        parse_particles(bad, tmp_path / "out.parquet")
    msg = str(err.value)
    assert "cut.dump" in msg and "frame 6" in msg and "timestep 300" in msg, msg
    assert "truncated" in msg
    assert_no_output(tmp_path, "out.parquet")
    with caplog.at_level(logging.WARNING, logger="granflow.parse"):
        s = parse_particles(bad, tmp_path / "out.parquet", allow_truncated=True)
    assert s["n_frames"] == N_FRAMES - 1 and s["dropped_frames"] == 1
    assert "frame 6" in caplog.text
    tab = pq.read_table(tmp_path / "out.parquet")
    assert tab.num_rows == (N_FRAMES - 1) * N_ATOMS
    assert tab.column("step").to_numpy().max() == 250


def test_short_frame_in_the_middle_is_always_an_error(run_dir, tmp_path):
    lines = (run_dir / "p.dump").read_text().splitlines(keepends=True)
    frame2 = frame_starts(lines)[2]
    del lines[frame2 + 11 + 20]  # one atom line of frame 2 (timestep 100)
    bad = tmp_path / "short.dump"
    bad.write_text("".join(lines))
    with pytest.raises(DumpFormatError, match=r"short\.dump: frame 2 \(timestep 100\): "
                                              r"251 data lines but NUMBER OF ATOMS is 252"):
        parse_particles(bad, tmp_path / "out.parquet", allow_truncated=True)
    assert_no_output(tmp_path, "out.parquet")


def test_missing_required_column(run_dir, tmp_path):
    text = (run_dir / "p2.dump").read_text().splitlines()
    header = next(k for k, line in enumerate(text) if line.startswith("ITEM: ATOMS"))
    cols = text[header].split()[2:]
    drop = cols.index("vy")
    out = []
    for line in text[:header + 1 + N_ATOMS]:  # first frame only
        if line.startswith("ITEM: ATOMS"):
            out.append(" ".join(["ITEM: ATOMS"] + cols[:drop] + cols[drop + 1:]))
        elif line.startswith("ITEM") or len(line.split()) != len(cols):
            out.append(line)
        else:
            f = line.split()
            out.append(" ".join(f[:drop] + f[drop + 1:]))
    bad = tmp_path / "novy.dump"
    bad.write_text("\n".join(out) + "\n")
    with pytest.raises(DumpFormatError,
                       match=r"novy\.dump: frame 0 \(timestep 0\): required column\(s\) vy"):
        parse_particles(bad, tmp_path / "out.parquet", dt=1e-6)
    assert_no_output(tmp_path, "out.parquet")


def test_non_numeric_field(run_dir, tmp_path):
    lines = (run_dir / "p.dump").read_text().splitlines(keepends=True)
    frame1 = frame_starts(lines)[1]
    f = lines[frame1 + 11 + 4].split()  # 5th atom line of frame 1
    f[5] = "0.1x3"  # vx
    lines[frame1 + 11 + 4] = " ".join(f) + "\n"
    bad = tmp_path / "nan.dump"
    bad.write_text("".join(lines))
    with pytest.raises(DumpFormatError,
                       match=r"nan\.dump: frame 1 \(timestep 50\): line 5 of the atom block "
                             rf"\(line {frame1 + 11 + 5} of the file\): field 'vx' = "
                             r"'0\.1x3' is not a number"):
        parse_particles(bad, tmp_path / "out.parquet")
    assert_no_output(tmp_path, "out.parquet")


# ----------------------------------------------------------------------------- contacts


@pytest.fixture(scope="module")
def contacts(run_dir, particles) -> Path:
    out = run_dir / "contacts.parquet"
    parse_contacts(run_dir / "c.dump", out, particles_path=particles)
    return out


def test_contacts_schema_canonical_pairs_and_total_force(run_dir, contacts):
    tab = pq.read_table(contacts)
    assert [(f.name, f.type) for f in tab.schema] == [
        ("step", pa.int64()), ("i", pa.int64()), ("j", pa.int64()),
        *[(c, pa.float64()) for c in ("fx", "fy", "fz", "dx", "dy", "dz")]]
    df = tab.to_pandas()
    assert (df.i < df.j).all()
    assert not df.duplicated(["step", "i", "j"]).any()
    # independent: every text entry, flipped to i < j, total = normal + tangential
    for fr in read_text_dump(run_dir / "c.dump", "ENTRIES"):
        c = fr["cols"]
        i, j = np.array(c["c_prl[1]"], float), np.array(c["c_prl[2]"], float)
        f = np.array([[float(c[f"c_pl[{a}]"][r]) + float(c[f"c_pl[{a + 3}]"][r])
                       for a in (1, 2, 3)] for r in range(fr["n"])]).reshape(-1, 3)
        sign = np.where(i < j, 1.0, -1.0)[:, None]
        want = {(min(a, b), max(a, b)): s * v for a, b, s, v in zip(i, j, sign, f)
                if np.any(v != 0)}
        got = df[df.step == fr["step"]]
        assert len(got) == len(want) > 400
        for row in got.itertuples():
            np.testing.assert_array_equal([row.fx, row.fy, row.fz], want[(row.i, row.j)])


def test_contacts_newton_third_law_and_branch_vectors(contacts, particles):
    """Sum of pair forces on each flowing particle = its dump force - m g: the contact
    dump is complete and consistently signed. Branch vectors: |d| < d_i (overlap) and
    equal to r_i - r_j in the minimum image."""
    p = pq.read_table(particles).to_pandas()
    c = pq.read_table(contacts).to_pandas()
    for step, ps in p.groupby("step"):
        cs = c[c.step == step]
        f = cs[["fx", "fy", "fz"]].to_numpy()
        total = np.zeros((ps.id.max() + 1, 3))
        np.add.at(total, cs.i.to_numpy(), f)
        np.add.at(total, cs.j.to_numpy(), -f)
        flow = ps[~ps.frozen]
        expect = flow[["fx", "fy", "fz"]].to_numpy() - flow[["mass"]].to_numpy() * [0, 0, -G]
        scale = np.abs(f).max()
        np.testing.assert_allclose(total[flow.id.to_numpy()], expect, rtol=0,
                                   atol=1e-6 * scale)
        # branch vectors against positions
        pos = ps.set_index("id")[["x", "y", "z"]]
        d = pos.loc[cs.i].to_numpy() - pos.loc[cs.j].to_numpy()
        d[:, :2] -= L * np.rint(d[:, :2] / L)
        np.testing.assert_allclose(cs[["dx", "dy", "dz"]].to_numpy(), d, rtol=0, atol=1e-15)
        dist = np.linalg.norm(cs[["dx", "dy", "dz"]].to_numpy(), axis=1)
        assert dist.max() <= 0.001 * (1 + 1e-9)  # all in contact: closer than d
        wrapped = np.abs(pos.loc[cs.i, "x"].to_numpy() - pos.loc[cs.j, "x"].to_numpy()) > L / 2
        assert wrapped.sum() >= 30  # contacts across the periodic x boundary exist
        # normal force is repulsive: f . d > 0 (force on i points from j to i)
        assert np.all(np.einsum("ij,ij->i", f, cs[["dx", "dy", "dz"]].to_numpy()) > 0)


HAND_PARTICLES = """ITEM: TIME
0.001
ITEM: TIMESTEP
1000
ITEM: NUMBER OF ATOMS
3
ITEM: BOX BOUNDS pp pp fm
0.0 0.01
0.0 0.01
0.0 0.02
ITEM: ATOMS id type x y z vx vy vz diameter mass
1 1 0.0001 0.005 0.001 0 0 0 0.001 1e-6
2 1 0.0097 0.005 0.0012 0 0 0 0.001 1e-6
3 1 0.0097 0.0055 0.0018 0 0 0 0.001 1e-6
"""
HAND_CONTACTS = """ITEM: TIMESTEP
1000
ITEM: NUMBER OF ENTRIES
4
ITEM: BOX BOUNDS pp pp fm
0.0 0.01
0.0 0.01
0.0 0.02
ITEM: ENTRIES index c_prl[1] c_prl[2] c_pl[1] c_pl[2] c_pl[3] c_pl[4] c_pl[5] c_pl[6] 
1 1 2 0.25 0 -0.125 0 0.5 0 
2 2 1 -0.25 0 0.125 0 -0.5 0 
3 1 3 0 0 0 0 0 0 
4 3 2 0 0.5 0.75 0.125 0 0 
"""


def test_contacts_dedup_flip_and_minimum_image(tmp_path):
    (tmp_path / "p.dump").write_text(HAND_PARTICLES)
    (tmp_path / "c.dump").write_text(HAND_CONTACTS)
    parse_particles(tmp_path / "p.dump", tmp_path / "p.parquet")
    s = parse_contacts(tmp_path / "c.dump", tmp_path / "c.parquet",
                       particles_path=tmp_path / "p.parquet")
    assert s["duplicates"] == 1 and s["zero_force"] == 1 and s["n_rows"] == 2
    df = pq.read_table(tmp_path / "c.parquet").to_pandas()
    assert df[["i", "j"]].values.tolist() == [[1, 2], [2, 3]]
    r12, r23 = df.iloc[0], df.iloc[1]
    assert [r12.fx, r12.fy, r12.fz] == [0.25, 0.5, -0.125]
    # across the periodic x boundary: 0.0001 - 0.0097 + 0.01 = 0.0004
    np.testing.assert_allclose([r12.dx, r12.dy, r12.dz], [0.0004, 0.0, -0.0002], atol=1e-18)
    # (3, 2) flipped to (2, 3): force and branch vector change sign
    assert [r23.fx, r23.fy, r23.fz] == [-0.125, -0.5, -0.75]
    np.testing.assert_allclose([r23.dx, r23.dy, r23.dz], [0.0, -0.0005, -0.0006], atol=1e-18)
    # the optional contract columns absent from the hand dump are NaN and listed
    meta = json.loads(pq.read_schema(tmp_path / "p.parquet").metadata[b"granflow"])
    assert "omegax" in meta["missing_columns"]


def test_contacts_missing_step_or_id(tmp_path):
    (tmp_path / "p.dump").write_text(HAND_PARTICLES)
    parse_particles(tmp_path / "p.dump", tmp_path / "p.parquet")
    (tmp_path / "c.dump").write_text(HAND_CONTACTS.replace("1000", "2000", 1))
    with pytest.raises(DumpFormatError, match=r"c\.dump: frame 0 \(timestep 2000\): no "
                                              r"particle frame at timestep 2000"):
        parse_contacts(tmp_path / "c.dump", tmp_path / "c.parquet",
                       particles_path=tmp_path / "p.parquet")
    (tmp_path / "c.dump").write_text(HAND_CONTACTS.replace("4 3 2 0", "4 7 2 0"))
    with pytest.raises(DumpFormatError, match=r"atom id\(s\) \[7\]"):
        parse_contacts(tmp_path / "c.dump", tmp_path / "c.parquet",
                       particles_path=tmp_path / "p.parquet")
    assert_no_output(tmp_path, "c.parquet")


# ----------------------------------------------------------------------------- command line


def test_cli_with_case_yaml(run_dir, tmp_path, capsys):
    case = tmp_path / "case.yaml"
    case.write_text("case: test/x\nstudy: test\nflow: gravity_shear\nseed: 1\n"
                    "parameters: {rho_p: 2500.0}\n"
                    "derived:\n  dt: 1.0e-6\n  gravity: [0.0, 0.0, -9.81]\n  frozen_types: [3]\n")
    run = tmp_path / "run.yaml"  # granflow simulate records the version of the lmp that ran
    run.write_text("case: test/x\nlammps_version: 29 Sep 2021 - Update 2\n")
    rc = main([str(run_dir / "p2.dump"), "-o", str(tmp_path / "p.parquet"), "--case", str(case),
               "--run", str(run),
               "--contacts", str(run_dir / "c.dump"), "--contacts-out",
               str(tmp_path / "c.parquet")])
    assert rc == 0
    outl = capsys.readouterr().out.splitlines()
    assert "7 frames, 1764 rows" in outl[0] and "MB/s" in outl[0]
    meta = json.loads(pq.read_schema(tmp_path / "p.parquet").metadata[b"granflow"])
    assert meta["rho_p"] == 2500.0 and meta["gravity"] == [0.0, 0.0, -9.81]
    assert meta["lammps_version"] == "29 Sep 2021 - Update 2"
    tab = pq.read_table(tmp_path / "p.parquet")
    assert tab.column("frozen").to_numpy().sum() == N_FRAMES * 36
    np.testing.assert_array_equal(tab.column("time").to_numpy(),
                                  tab.column("step").to_numpy() * 1e-6)


def test_cli_error_is_one_line_exit_2(run_dir, tmp_path, capsys):
    bad = tmp_path / "cut.dump"
    _cut_last_frame(run_dir / "p.dump", bad, keep_lines_of_last=10)
    assert main([str(bad), "-o", str(tmp_path / "p.parquet")]) == 2
    err = capsys.readouterr().err
    assert "cut.dump: frame 6 (timestep 300)" in err and "Traceback" not in err
    assert_no_output(tmp_path, "p.parquet")
    assert main([str(bad), "-o", str(tmp_path / "p.parquet"), "--allow-truncated"]) == 0


def test_line_counts_that_compensate_within_a_batch(run_dir, tmp_path):
    """Frame 2 has one atom line too many and frame 3 one too few: the sum is right, but
    frame 2 must still be named (the frames are parsed several at a time)."""
    lines = (run_dir / "p.dump").read_text().splitlines(keepends=True)
    starts = frame_starts(lines)
    del lines[starts[3] + 11 + 7]  # one atom line of frame 3 (timestep 150)
    lines.insert(starts[2] + 11 + 5, lines[starts[2] + 11 + 5])  # a repeated line in frame 2
    bad = tmp_path / "shifted.dump"
    bad.write_text("".join(lines))
    with pytest.raises(DumpFormatError, match=r"shifted\.dump: frame 2 \(timestep 100\): "
                                              r"253 data lines but NUMBER OF ATOMS is 252"):
        parse_particles(bad, tmp_path / "out.parquet", allow_truncated=True)
    assert_no_output(tmp_path, "out.parquet")


@pytest.mark.parametrize("batch", [1, 1 << 30])
def test_batch_size_does_not_change_output(run_dir, particles, tmp_path, monkeypatch, batch):
    import granflow.io.parse as parse

    monkeypatch.setattr(parse, "BATCH", batch)
    parse_particles(run_dir / "p.dump", tmp_path / "b.parquet", metadata={"gravity": [0, 0, -G]})
    assert pq.read_table(tmp_path / "b.parquet").equals(pq.read_table(particles))
