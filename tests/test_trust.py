"""Files from elsewhere are data: model files, case records, configs, dumps, parquet and
NetCDF files are refused on one line (exit code and message asserted), never run, never
silently wrong (docs/trust.md)."""

from __future__ import annotations

import copy
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from granflow import yamlsafe
from granflow.closure import modelfile
from granflow.config import sweep, trust
from granflow.config.case import Case
from granflow.errors import InputError
from granflow.io import bindump
from granflow.lammps import collision as integration
from granflow.lammps import render

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
TINY = {"kappa": 2000, "steps_per_collision": 25, "lx_d": 6, "ly_d": 5, "h_d": 8,
        "t_prepare": 0.02, "t_steady": 0.01, "t_sample": 0.01, "n_snapshots": 3}


def granflow(*args, cwd=None, timeout=120):
    """`granflow ARGS` in a subprocess: (exit code, stderr)."""
    proc = subprocess.run([sys.executable, "-m", "granflow.cli", *map(str, args)], cwd=cwd,
                          env=ENV, capture_output=True, text=True, timeout=timeout)
    return proc.returncode, proc.stderr


def one_line(err: str) -> str:
    """The one line a refusal prints (warnings aside); no traceback."""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("WARNING")]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    return lines[0]


def config_of(studies, **defaults) -> dict:
    return {"defaults": {**TINY, **defaults}, "studies": studies}


COUETTE = {"name": "couette", "flow": "couette", "base": {"P": 200, "V": 0.2}}


# ------------------------------------------------------------------- a tiny real run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One tiny couette case simulated, parsed and coarse-grained by the real stages."""
    tmp = tmp_path_factory.mktemp("trustrun")
    cfg = tmp / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(config_of([COUETTE])))
    case = sweep.expand(sweep.resolve(cfg, default_config=False))[0]
    folder = tmp / "run"
    sweep.write_case_yaml(case, folder / "case.yaml")
    assert granflow("simulate", folder / "case.yaml")[0] == 0
    assert granflow("parse", folder / "particles.bin", "-o", folder / "particles.parquet",
                    "--case", folder / "case.yaml", "--run", folder / "run.yaml")[0] == 0
    assert granflow("coarse-grain", folder / "particles.parquet", "-o", folder / "profiles.nc",
                    "--case", folder / "case.yaml")[0] == 0
    return folder


# ------------------------------------------------------------------- 1. model files


class _Payload:
    """Pickles to a call of os.system: what a hostile model file would run."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import torch
    from test_dataset import RULES, write_sweep

    from granflow.closure import train as gt
    from granflow.dataset import build as gd

    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("trustmodel")
    profs, yamls = write_sweep(tmp / "runs")
    ds = gd.build_dataset(profs, yamls, {"n_xi": 32, "wall_layer_d": 2.0, "split": RULES, "seed": 0})
    ds.to_netcdf(tmp / "dataset.nc")
    small = {"modes": 4, "width": 8, "n_layers": 1, "epochs": 5, "batch_size": 4, "mlp_epochs": 5,
             "mlp_hidden": [8], "inference_repeats": 1, "extra_tasks": []}
    model, metrics, history = gt.train(ds, small)
    gt.save(model, metrics, history, tmp / "model")
    return tmp


def _evil_copy(src: Path, dst: Path, marker: Path) -> None:
    import torch

    ck = torch.load(src, weights_only=True)
    ck["note"] = _Payload(marker)
    torch.save(ck, dst)


def test_model_file_holds_plain_data_with_its_format_version(trained):
    import torch

    path = trained / "model" / "model.pt"
    ck = torch.load(path, weights_only=True)  # no allowance: tensors and plain types only
    assert ck["format"] == "granflow-model" and ck["format_version"] == modelfile.FORMAT_VERSION
    assert ck["siblings"] == []  # trained with no extra task
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []


def test_model_with_a_payload_is_refused_and_nothing_runs(trained, tmp_path):
    marker = tmp_path / "MARKER"
    evil = tmp_path / "model.pt"
    _evil_copy(trained / "model" / "model.pt", evil, marker)
    rc, err = granflow("predict", evil, trained / "dataset.nc", "-o", tmp_path / "out")
    line = one_line(err)
    assert rc == 2 and not marker.exists()
    assert f"model {evil}: refused" in line and "posix.system" in line and "re-train" in line
    with pytest.raises(InputError, match="refused"):  # the library's reader too
        from granflow.closure.io import load_model
        load_model(evil)
    assert not marker.exists()


def test_sibling_models_open_only_when_listed_or_named(trained, tmp_path):
    import torch

    marker = tmp_path / "MARKER"
    folder = tmp_path / "m"
    folder.mkdir()
    honest = torch.load(trained / "model" / "model.pt", weights_only=True)
    torch.save(honest, folder / "model.pt")
    _evil_copy(trained / "model" / "model.pt", folder / "model_stress_ngf.pt", marker)
    # beside model.pt but neither listed in it nor named: not opened
    rc, err = granflow("predict", folder / "model.pt", trained / "dataset.nc", "-o", tmp_path / "a",
                       "--splits", "test_interp")
    assert rc == 0, err
    assert not marker.exists()
    # named with --hybrid: opened, and refused as the data reader sees the payload
    rc, err = granflow("predict", folder / "model.pt", trained / "dataset.nc", "-o", tmp_path / "b",
                       "--hybrid", folder / "model_stress_ngf.pt")
    assert rc == 2 and f"model {folder / 'model_stress_ngf.pt'}: refused" in one_line(err)
    # listed inside model.pt (as granflow train lists its extra tasks): opened, refused
    torch.save({**honest, "siblings": ["model_stress_ngf.pt"]}, folder / "model.pt")
    rc, err = granflow("predict", folder / "model.pt", trained / "dataset.nc", "-o", tmp_path / "c")
    assert rc == 2 and "model_stress_ngf.pt: refused" in one_line(err)
    assert not marker.exists()
    torch.save({**honest, "siblings": ["../evil.pt"]}, folder / "model.pt")
    rc, err = granflow("predict", folder / "model.pt", trained / "dataset.nc", "-o", tmp_path / "d")
    assert rc == 2 and "'siblings' must list file names model_<task>.pt" in one_line(err)


def test_truncated_and_foreign_model_files_are_one_line(trained, tmp_path):
    data = (trained / "model" / "model.pt").read_bytes()
    for name, body, words in (("trunc.pt", data[: len(data) // 2], "truncated or corrupt"),
                              ("empty.pt", b"", "truncated or corrupt"),
                              ("text.pt", b"not a model\n", "truncated or corrupt")):
        (tmp_path / name).write_bytes(body)
        rc, err = granflow("predict", tmp_path / name, trained / "dataset.nc", "-o", tmp_path / "o")
        line = one_line(err)
        assert rc == 2 and f"model {tmp_path / name}: not a readable model file ({words}" in line


def test_model_of_before_the_format_version_still_loads(trained, tmp_path):
    """A model.pt written before format_version held numpy scalars (a fit's float64): it
    loads, its values made plain, and predicts as the new file does."""
    import torch

    ck = torch.load(trained / "model" / "model.pt", weights_only=True)
    old = {k: v for k, v in ck.items() if k not in ("format", "format_version", "siblings")}
    old["dataset"] = {k: (np.float64(v) if isinstance(v, float) else v)
                      for k, v in old["dataset"].items()}
    torch.save(old, tmp_path / "model.pt")
    assert torch.serialization.get_unsafe_globals_in_checkpoint(tmp_path / "model.pt")
    back = modelfile.load(tmp_path / "model.pt")
    assert back["dataset"] == ck["dataset"]
    assert all(type(v) in (int, float, str, bool, type(None), list, dict)
               for v in back["dataset"].values())


# ------------------------------------------------------------------- 2. case records


PAYLOADS = ["x\nshell touch PWNED #", "x # comment", "x $(touch PWNED)", "x & y", "${HOME}",
            "x\\nshell touch PWNED", "x\u2028shell touch PWNED", "x\u2029y", "x\u0085shell y",
            "x\rshell touch PWNED", "x'quote", 'x"quote', "x;y", "x y", "x\ty", "x\x00y",
            "x\u200by", "print v_x"]


def _honest_cases() -> list[Case]:
    studies = [COUETTE, {"name": "gravity_shear", "flow": "gravity_shear", "base": {"P": 100}},
               {"name": "chute", "flow": "chute", "base": {"theta": 25}},
               {"name": "bidisperse", "flow": "bidisperse_shear", "base": {"P": 100}}]
    return sweep.expand(config_of(studies))


def _set(doc: dict, key: str, value):
    node = doc
    *path, last = key.split(".")
    for k in path:
        node = node[k]
    node[last] = value


STRING_FIELDS = ["case", "study", "flow", "coarse_grain.stress", "derived.bagnold_guess.source",
                 "parameters.d", "parameters.contacts", "parameters.polydispersity",
                 "derived.dt", "derived.geometry.lx", "derived.steps.prepare", "derived.kn",
                 "varied.theta", "seed", "parameters.seed", "derived.e_n.small-small"]


def test_every_string_field_with_each_payload_is_refused():
    chute = next(c for c in _honest_cases() if c.flow == "chute")
    base = chute.simulation().to_yaml_dict()
    base["varied"] = {"theta": 25.0}
    Case.from_dict(copy.deepcopy(base), "honest")  # the honest record passes
    for key in STRING_FIELDS:
        for payload in PAYLOADS + ["chute/theta~25_seed~1\n"]:
            doc = copy.deepcopy(base)
            value = payload if key != "case" else f"chute/{payload}"
            _set(doc, key, value)
            with pytest.raises(InputError) as err:
                Case.from_dict(doc, "case.yaml")
            text = str(err.value)
            assert text.startswith("case.yaml: ") and "\n" not in text, (key, payload, text)
            # the message names the key it refused (the case name when the study's prefix fails)
            assert key.split(".")[-1] in text or key in text, (key, text)


def test_templates_render_only_checked_values():
    """Every template, from every flow's honest case: each line starts with a word the
    template itself starts a line with (no value can start a command of its own); a
    record that bypasses the check (constructed, not read) is refused by the context
    check with each payload in each string field."""
    tdir = render.templates_dir()
    starts = set()
    for t in tdir.glob("*.lmp.j2"):
        for line in t.read_text().splitlines():
            word = line.strip().split(" ")[0] if line.strip() else ""
            if word and not word.startswith("{"):
                starts.add(word)
    cases = _honest_cases()
    for case in cases:
        for text in (render.render(case), integration.render(case),
                     render.render(case, resume={"file": "restart.1000", "step": 1000},
                                   pause_after_steady=True, extra_steady=10)):
            for line in text.splitlines():
                s = line.strip()
                if not s:
                    continue
                word = s.split()[0]
                assert word in starts or word.startswith("#"), (case.name, line)
                assert all(32 <= ord(ch) < 127 for ch in line), (case.name, line)
    for case in cases:
        for field_ in ("name", "flow"):
            for payload in PAYLOADS:
                bad = copy.copy(case)
                object.__setattr__(bad, field_, f"{case.name}{payload}" if field_ == "name"
                                   else payload)
                with pytest.raises(InputError):
                    render.render(bad)
        for key in ("d", "mu", "V", "seed"):
            if key in case.parameters:
                bad = copy.copy(case)
                object.__setattr__(bad, "parameters", {**case.parameters, key: "1\nshell touch X"})
                with pytest.raises(InputError, match=rf"parameters\.{key}"):
                    render.render(bad)
        bad = copy.copy(case)
        object.__setattr__(bad, "derived", {**case.derived, "dt": float("nan")})
        with pytest.raises(InputError, match="dt"):
            render.render(bad)


def test_simulate_refuses_a_payload_in_case_yaml_before_lmp(tmp_path):
    case = _honest_cases()[0]
    doc = case.simulation().to_yaml_dict()
    doc["case"] = "couette/x\nshell touch PWNED #"
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(doc))
    rc, err = granflow("simulate", tmp_path / "case.yaml", cwd=tmp_path)
    assert rc == 2 and "case.yaml key case" in one_line(err)
    assert not (tmp_path / "PWNED").exists() and not (tmp_path / "in.lmp").exists()


# six kinds of hand edits with the wrong type, each refused by `granflow simulate` by key
HAND_EDITS = [
    ("seed", "one", "case.yaml key 'seed' must be an integer, not 'one'"),
    ("parameters.d", "1mm", "key parameters.d = '1mm': must be of type number"),
    ("parameters.n_snapshots", 2.5, "key parameters.n_snapshots = 2.5: must be of type integer"),
    ("derived.dt", [1e-6], "case.yaml key derived.dt = [1e-06]: must be a finite number"),
    ("derived.steps.prepare", -5, "case.yaml key derived.steps.prepare = -5: must be an integer >= 0"),
    ("parameters", [1, 2], "case.yaml key 'parameters' must be a mapping, not list"),
    ("flow", "couette2", "case.yaml key flow = 'couette2': must be one of"),
    ("derived.geometry", None, "case.yaml key derived.geometry"),
]


@pytest.mark.parametrize("key,value,words", HAND_EDITS)
def test_hand_edited_case_yaml_is_one_line(tmp_path, key, value, words):
    doc = _honest_cases()[0].simulation().to_yaml_dict()
    _set(doc, key, value)
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(doc))
    rc, err = granflow("simulate", path, cwd=tmp_path)
    line = one_line(err)
    assert rc == 2 and f"{path}" in line and words in line, line
    assert not (tmp_path / "in.lmp").exists()


def test_study_name_with_a_trailing_newline_is_refused(tmp_path):
    for name in ("c\n", "c\r", "c d", "c/d", "c\u2028"):
        cfg = tmp_path / "c.yaml"
        cfg.write_text(yaml.safe_dump(config_of([{"name": name, "flow": "couette"}])))
        rc, err = granflow("cases", cfg, "--no-default-config")
        assert rc == 2 and f"(study {name!r}).name" in one_line(err)


# ------------------------------------------------------------------- 3. seeds


def test_seed_offsets_are_those_the_templates_add():
    text = "\n".join(t.read_text() for t in render.templates_dir().glob("*.lmp.j2"))
    offsets = [int(m) for m in re.findall(r"\{\{\s*(\d+)\s*\+\s*p\.seed\s*\}\}", text)]
    assert sorted(set(offsets)) == sorted(trust.SEED_OFFSETS)
    assert text.count("p.seed") == len(offsets)  # no other use of the seed in a template
    assert trust.SEED_MAX + max(trust.SEED_OFFSETS) == 900_000_000


@pytest.mark.parametrize("seeds,words", [
    ([1.0], "seeds[0] = 1.0: a seed must be an integer from 1 to 899995000"),
    ([True], "seeds[0] = True: must be of type integer"),
    ([2147483000], "seeds[0] = 2147483000: a seed must be an integer from 1 to 899995000"),
    ([899995001], "seeds[0] = 899995001: a seed must be an integer from 1 to 899995000"),
    ([4294967297], "seeds[0] = 4294967297: a seed must be an integer"),
    ([0], "seeds[0] = 0: must be >= 1"),
    ([-3], "seeds[0] = -3: must be >= 1"),
    (["1"], "seeds[0] = '1': must be of type integer"),
    ([1, 2, 2], "seeds[2] = 2: gives the same LAMMPS seeds as seed 2"),
])
def test_bad_seeds_are_refused_at_granflow_cases(tmp_path, seeds, words):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(config_of([{**COUETTE, "seeds": seeds}])))
    rc, err = granflow("cases", cfg, "--no-default-config")
    line = one_line(err)
    assert rc == 2 and "(study 'couette')" in line and words in line, line


def test_largest_seed_runs_in_lammps(tmp_path):
    """SEED_MAX + 5000 = 900000000, the largest seed of LAMMPS' random() (its Marsaglia
    generator; displace_atoms would take up to 2**31 - 1): LAMMPS takes every offset seed
    of the largest seed, the polydisperse diameters' included. One more is refused above."""
    cfg = config_of([{**COUETTE, "seeds": [trust.SEED_MAX]}], t_prepare=0.005, t_steady=0.002,
                    t_sample=0.004, n_snapshots=2, polydispersity=0.1)  # offset 5000 in use
    case = sweep.expand(cfg)[0]
    assert f"{5000 + trust.SEED_MAX}" in render.render(case)
    sweep.write_case_yaml(case, tmp_path / "case.yaml")
    rc, err = granflow("simulate", tmp_path / "case.yaml")
    assert rc == 0, err


# ------------------------------------------------------------------- 4. bounded YAML


def _bombs(tmp: Path) -> dict[str, Path]:
    lines = ['x0: &x0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        lines.append(f"x{i}: &x{i} [" + ", ".join([f"*x{i - 1}"] * 9) + "]")
    lines.append("studies: *x9")
    out = {"laughs": tmp / "laughs.yaml", "deep": tmp / "deep.yaml", "utf8": tmp / "utf8.yaml",
           "recursive": tmp / "recursive.yaml"}
    out["laughs"].write_text("\n".join(lines) + "\n")
    out["deep"].write_text("studies: " + "[" * 50000 + "]" * 50000 + "\n")
    out["utf8"].write_bytes(b"studies:\n  - name: caf\xe9\xff\n    flow: couette\n")
    out["recursive"].write_text("studies: &a [*a]\n")
    return out


BOMB_WORDS = {"laughs": "values once its YAML aliases are expanded (at most 500000)",
              "deep": "line 1: nested deeper than 64 levels",
              "utf8": "line 2: not valid UTF-8 (byte 0xe9 at offset 22)",
              "recursive": "a YAML alias inside its own anchor"}


def test_yaml_bombs_are_refused_by_granflow_cases(tmp_path):
    for name, path in _bombs(tmp_path).items():
        rc, err = granflow("cases", path, timeout=20)  # a hang would pass 20 s
        line = one_line(err)
        assert rc == 2 and line.startswith(f"granflow cases: {path}: ") and BOMB_WORDS[name] in line
        with pytest.raises(yamlsafe.YamlBoundError, match=re.escape(BOMB_WORDS[name])):
            Case.from_yaml(path)  # the case.yaml reader shares the bounds


def test_alias_bomb_is_refused_by_the_snakefile(tmp_path):
    """Snakemake parses --configfile itself (aliases kept shared, so that is quick); the
    Snakefile's validation counts each shared node once and refuses the expansion."""
    path = _bombs(tmp_path)["laughs"]
    proc = subprocess.run([str(ROOT / ".venv" / "bin" / "snakemake"), "-n", "--snakefile",
                           str(ROOT / "Snakefile"), "--directory", str(tmp_path), "--configfile",
                           str(path)], env=ENV, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "config: more than 500000 values once its YAML aliases are expanded" in \
        proc.stdout + proc.stderr


def test_shared_but_small_aliases_still_load(tmp_path):
    text = "base: &b {P: 200, V: 0.2}\nstudies:\n  - {name: a, flow: couette, base: *b}\n" \
           "  - {name: b, flow: couette, base: *b}\n"
    assert yamlsafe.load_text(text, "t")["studies"][1]["base"] == {"P": 200, "V": 0.2}


# ------------------------------------------------------------------- 5. integrity


def _page_of(path: Path, column: str) -> tuple[int, int]:
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata.row_group(0)
    col = next(meta.column(i) for i in range(meta.num_columns)
               if meta.column(i).path_in_schema == column)
    return col.data_page_offset, col.total_compressed_size


def test_parquet_bit_flip_is_refused_by_name(run, tmp_path):
    src = run / "particles.parquet"
    start, size = _page_of(src, "z")
    data = bytearray(src.read_bytes())
    data[start + size // 2] ^= 0x10  # one bit inside z's data page
    bad = tmp_path / "particles.parquet"
    bad.write_bytes(bytes(data))
    rc, err = granflow("coarse-grain", bad, "-o", tmp_path / "p.nc", "--case", run / "case.yaml")
    line = one_line(err)
    assert rc == 2 and line.startswith(f"granflow coarse-grain: {bad}: corrupt row group 0")
    assert "CRC checksum verification failed" in line and not (tmp_path / "p.nc").exists()
    # the footer's granflow metadata (box, gravity, rho_p) carries its own SHA-256
    data = bytearray(src.read_bytes())
    at = bytes(data).find(b'"rho_p": ')
    data[at + 10] ^= 0x01
    bad.write_bytes(bytes(data))
    rc, err = granflow("coarse-grain", bad, "-o", tmp_path / "p.nc", "--case", run / "case.yaml")
    assert rc == 2 and "does not match its SHA-256" in one_line(err)


def _box_offset() -> int:
    return len(bindump._START) + bindump._FIXED.size


@pytest.mark.parametrize("index,bit,words", [
    (1, 52, "frame 0 (timestep"),             # x hi halved: atoms outside the box
    (0, 62, "box x bounds [2.0, "),            # x lo 0 -> 2: lo above hi
    (1, 51, "but {p}: frame 0 (timestep"),     # x hi grown by a quarter: frame 1 disagrees
    (3, 62, "box yhi = 0.0055"),               # y hi huge exponent: frame 1 disagrees
    (1, 63, "box x bounds"),                   # sign bit: hi negative
])
def test_flipped_box_bound_in_the_first_frame_is_refused(run, tmp_path, index, bit, words):
    data = bytearray((run / "particles.bin").read_bytes())
    pos = _box_offset() + 8 * index + bit // 8
    data[pos] ^= 1 << (bit % 8)
    bad = tmp_path / "particles.bin"
    bad.write_bytes(bytes(data))
    rc, err = granflow("parse", bad, "-o", tmp_path / "p.parquet", "--case", run / "case.yaml")
    line = one_line(err)
    assert rc == 2 and line.startswith(f"granflow parse: {bad}: frame ") \
        and words.format(p=bad) in line, line
    assert not (tmp_path / "p.parquet").exists()


def test_atom_count_change_between_frames_is_refused(run, tmp_path):
    frames = bindump.load_frames(run / "particles.bin")
    # frame 1 without its last atom, the natoms header and chunk length rewritten to match
    fr = frames[1]
    vals = fr.values()[:-1]
    head = bytearray(fr.header)
    struct.pack_into("<q", head, len(bindump._START) + 16, fr.n - 1)
    body = struct.pack("<i", vals.size) + vals.astype("<f8").tobytes()
    with open(tmp_path / "p.bin", "wb") as fh:
        fh.write(frames[0].raw())
        fh.write(bytes(head[:-4]) + struct.pack("<i", 1) + body)
        for f in frames[2:]:
            fh.write(f.raw())
    rc, err = granflow("parse", tmp_path / "p.bin", "-o", tmp_path / "p.parquet")
    assert rc == 2 and f"frame 1 (timestep {fr.step}): {fr.n - 1} atoms, but" in one_line(err)


def test_duplicated_dump_column_is_one_line(run, tmp_path):
    fr = bindump.load_frames(run / "particles.bin")[0]
    cols = fr.columns
    v = fr.values()
    lines = ["ITEM: TIMESTEP", str(fr.step), "ITEM: NUMBER OF ATOMS", str(fr.n),
             "ITEM: BOX BOUNDS pp pp fm", *(f"{lo!r} {hi!r}" for lo, hi in fr.box),
             "ITEM: ATOMS " + " ".join(cols + ["x"])]
    j = cols.index("x")
    lines += [" ".join(f"{x!r}" for x in list(row) + [row[j]]) for row in v]
    (tmp_path / "p.dump").write_text("\n".join(lines) + "\n")
    rc, err = granflow("parse", tmp_path / "p.dump", "-o", tmp_path / "p.parquet", "--dt", "1e-6")
    line = one_line(err)
    assert rc == 2 and "frame 0 (timestep" in line and "column 'x' appears twice" in line


# ------------------------------------------------------------------- 6. one line


@pytest.fixture()
def full_disk(tmp_path):
    """A real 48 kB tmpfs (mounting one needs root)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {proc.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=True)


def test_full_disk_is_one_line_naming_the_file(run, full_disk):
    for args, out in (
            (("parse", run / "particles.bin", "-o", full_disk / "particles.parquet", "--case",
              run / "case.yaml"), full_disk / "particles.parquet"),
            (("coarse-grain", run / "particles.parquet", "-o", full_disk / "profiles.nc", "--case",
              run / "case.yaml"), full_disk / "profiles.nc"),
            (("dataset", run / "profiles.nc", "--cases", run / "case.yaml", "-o",
              full_disk / "dataset.nc"), full_disk / "dataset.nc")):
        rc, err = granflow(*args)
        line = one_line(err)
        assert rc == 1 and f"{out}: no space left on device (" in line and " free in " in line
        assert "nothing was left under its name" in line
        assert list(full_disk.iterdir()) == []  # no file, no temporary file
    from granflow.atomic import DiskFullError, write_text
    with pytest.raises(DiskFullError, match=r"the file needs 100 kB"):
        write_text(full_disk / "big.txt", "x" * 100_000)
    assert list(full_disk.iterdir()) == []


def test_bad_profiles_given_to_the_dataset_are_named(run, tmp_path):
    import xarray as xr

    (tmp_path / "empty.nc").write_bytes(b"")
    (tmp_path / "garbage.nc").write_bytes(bytes(range(256)) * 8)
    xr.Dataset({"a": ("t", np.arange(3.0))}).to_netcdf(tmp_path / "foreign.nc")
    for name, words in (("empty.nc", "empty file, not a profiles.nc"),
                        ("garbage.nc", "not a readable NetCDF profiles.nc"),
                        ("foreign.nc", "a NetCDF without the coordinate z"),
                        ("missing.nc", "no such file")):
        rc, err = granflow("dataset", tmp_path / name, "--cases", run / "case.yaml", "-o",
                           tmp_path / "d.nc")
        line = one_line(err)
        assert rc == 2 and line.startswith(f"granflow dataset: {tmp_path / name}: {words}"), line


def test_bit_flip_survey_of_particles_parquet(run, tmp_path):
    """One bit flipped at every STRIDE-th byte of particles.parquet (GRANFLOW_FLIP_STRIDE,
    default 101), each copy read as the coarse-graining reads it: every flip is refused
    or leaves the data and metadata unchanged; none changes a value silently."""
    import pyarrow.parquet as pq

    from granflow.io import snapshots

    stride = int(os.environ.get("GRANFLOW_FLIP_STRIDE", "101"))
    src = run / "particles.parquet"
    data = src.read_bytes()
    ref, ref_meta = pq.read_table(src).to_pandas(), snapshots.read_meta(src)
    counts = {"refused": 0, "unchanged": 0, "silent": 0}
    bad = tmp_path / "flip.parquet"
    for pos in range(0, len(data), stride):
        b = bytearray(data)
        b[pos] ^= 1 << (pos % 8)
        bad.write_bytes(bytes(b))
        try:
            meta = snapshots.read_meta(bad)
            tab = pq.read_table(bad, page_checksum_verification=True).to_pandas()
        except Exception:  # noqa: BLE001 - any refusal counts (InputError, OSError, ...)
            counts["refused"] += 1
            continue
        counts["unchanged" if tab.equals(ref) and meta == ref_meta else "silent"] += 1
    print(f"\nflip survey: {len(data)} bytes, stride {stride}: {counts}", file=sys.stderr)
    assert counts["silent"] == 0 and counts["refused"] > 0.9 * sum(counts.values())


def test_duplicated_contact_dump_column_is_one_line(tmp_path):
    """A contact dump's columns are read by position: a name twice (i read as j) is refused."""
    from test_parse import HAND_CONTACTS, HAND_PARTICLES

    (tmp_path / "p.dump").write_text(HAND_PARTICLES)
    (tmp_path / "c.dump").write_text(HAND_CONTACTS.replace("c_prl[1] c_prl[2]", "c_prl[1] c_prl[1]"))
    rc, err = granflow("parse", tmp_path / "p.dump", "-o", tmp_path / "p.parquet", "--dt", "1e-6",
                       "--contacts", tmp_path / "c.dump", "--contacts-out", tmp_path / "c.parquet")
    line = one_line(err)
    assert rc == 2 and f"{tmp_path / 'c.dump'}: frame 0 (timestep 1000): column 'c_prl[1]' " \
        "appears twice in 'ITEM: ENTRIES" in line
    assert not (tmp_path / "c.parquet").exists()
