"""The bad-input battery: configs, dumps and runs that must be refused, each with a
one-line message that names what is wrong and where, the exit-code convention (2 bad
input, 1 failed run) of every command, and nothing left under a final name.

The table of docs/bad_input.md lists every case here with its message.
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import xarray as xr
import yaml
from test_parse import LMP_INPUT, N_FRAMES, frame_starts

from granflow import cli
from granflow.config import schema as settings
from granflow.config import sweep

from conftest import ROOT

PY = str(ROOT / ".venv" / "bin" / "python")
ENV = {**os.environ, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def run_cli(capsys, *argv) -> tuple[int, str]:
    """`granflow ARGV` in this process: (exit code, stderr)."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return rc, err


def nothing_complete(folder: Path, name: str):
    """Neither the final file nor a temporary one is left."""
    left = [p.name for p in folder.iterdir() if name in p.name]
    assert left == [], f"left behind: {left}"


# ------------------------------------------------------------------------------- configs

MINIMAL = {"studies": [{"name": "c", "flow": "couette"}]}


def _config(tmp_path, mutate=None, text=None) -> Path:
    cfg = json.loads(json.dumps(MINIMAL))
    if mutate:
        mutate(cfg)
    path = tmp_path / "user.yaml"
    path.write_text(text if text is not None else yaml.safe_dump(cfg))
    return path


def study(**kw):
    def mutate(cfg):
        for key, value in kw.items():
            cfg["studies"][0][key] = value
    return mutate


def top(**kw):
    return lambda cfg: cfg.update(kw)


CONFIGS = {
    # id: (mutation, fragments the message must contain)
    "vary_restitution_above_1": (study(vary={"restitution": [1.5]}),
                                 ["study 'c'", "c/restitution~1.5_seed~1", "vary.restitution",
                                  "1.5", "<= 1"]),
    "vary_negative_diameter": (study(vary={"d": [-1e-3]}),
                               ["study 'c'", "vary.d", "-0.001", "> 0"]),
    "vary_negative_friction": (study(vary={"mu": [-0.5]}),
                               ["study 'c'", "vary.mu", "-0.5", ">= 0"]),
    "vary_string_speed": (study(vary={"V": ["fast"]}),
                          ["study 'c'", "vary.V", "'fast'", "type number"]),
    "vary_zero_snapshots": (study(vary={"n_snapshots": [0]}),
                            ["study 'c'", "vary.n_snapshots", "= 0", ">= 2"]),
    "vary_fractional_snapshots": (study(vary={"n_snapshots": [2.5]}),
                                  ["vary.n_snapshots", "2.5", "type integer"]),
    "vary_fractional_ranks": (study(vary={"ranks": [1.5]}),
                              ["vary.ranks", "1.5", "type integer"]),
    "vary_zero_ranks": (study(vary={"ranks": [0]}), ["vary.ranks", "= 0", ">= 1"]),
    "base_nan_speed": (study(base={"V": float("nan")}),
                       ["studies[0] (study 'c').base.V", "nan", "finite"]),
    "defaults_inf_kappa": (top(defaults={"kappa": float("inf")}),
                           ["defaults.kappa", "inf", "finite"]),
    "vary_nan_pressure": (study(vary={"P": [100.0, float("nan")]}),
                          ["studies[0] (study 'c').vary.P[1]", "nan", "finite"]),
    "chute_theta_90": (lambda c: c["studies"].append(
        {"name": "ch", "flow": "chute", "vary": {"theta": [90]}}),
        ["study 'ch'", "vary.theta", "90", "< 90"]),
    "chute_without_gravity": (lambda c: c["studies"].append(
        {"name": "ch", "flow": "chute", "base": {"g": 0}}),
        ["(study 'ch').base.g", "= 0", "> 0"]),
    "zero_sample_time": (study(base={"t_sample": 0}), ["base.t_sample", "= 0", "> 0"]),
    "zero_steps_per_collision": (study(base={"steps_per_collision": 0}),
                                 ["base.steps_per_collision", "= 0", "> 0"]),
    "dt_above_t_c_over_10": (study(base={"steps_per_collision": 5}),
                             ["case c/seed~1", "t_c/10", "steps_per_collision"]),
    "huge_box": (study(base={"lx_d": 2000, "ly_d": 2000, "h_d": 2000}),
                 ["case c/seed~1", "max_particles", "2000"]),
    "atom_step_cap": (study(base={"t_sample": 300.0}),
                      ["case c/seed~1", "max_atom_steps", "atom-steps"]),
    "parameter_of_another_flow": (study(base={"theta": 20}),
                                  ["'c'", "base.theta", "does not apply", "couette"]),
    "unknown_parameter_did_you_mean": (study(base={"restitutoin": 0.8}),
                                       ["restitutoin", "did you mean 'restitution'"]),
    "unknown_flow": (study(flow="hopper"), ["study 'c'", "'hopper'", "couette"]),
    "train_typo_did_you_mean": (top(train={"widht": 8}),
                                ["train", "'widht'", "did you mean 'width'"]),
    "train_negative_epochs": (top(train={"epochs": -5}), ["train.epochs", "-5", ">= 1"]),
    "train_nan_lr": (top(train={"lr": float("nan")}), ["train.lr", "nan", "finite"]),
    "train_zero_batch": (top(train={"batch_size": 0}), ["train.batch_size", "= 0", ">= 1"]),
    "train_bad_direction": (top(train={"direction": "sideways"}),
                            ["train.direction", "'sideways'", "inverse"]),
    "dataset_tiny_n_xi": (top(dataset={"n_xi": 2}), ["dataset.n_xi", "= 2", ">= 4"]),
    "dataset_typo": (top(dataset={"n_xl": 32}), ["dataset", "'n_xl'", "did you mean 'n_xi'"]),
    "coarse_grain_kernel": (top(coarse_grain={"kernel": "gauss"}),
                            ["coarse_grain.kernel", "'gauss'", "gaussian"]),
    "coarse_grain_zero_width": (top(coarse_grain={"width_d": 0}),
                                ["coarse_grain.width_d", "= 0", "> 0"]),
    "study_coarse_grain_blocks": (study(coarse_grain={"n_blocks": 1}),
                                  ["(study 'c').coarse_grain.n_blocks", "= 1", ">= 2"]),
    "cap_not_a_number": (top(max_particles="many"), ["max_particles", "'many'", "integer"]),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_bad_config_refused_by_granflow_cases(name, tmp_path, capsys):
    mutate, fragments = CONFIGS[name]
    rc, err = run_cli(capsys, "cases", _config(tmp_path, mutate))
    assert rc == 2, err
    assert err.startswith("granflow cases: ")
    for frag in fragments:
        assert frag in err, (frag, err)


def test_a_raised_cap_lets_the_case_through(tmp_path, capsys):
    path = _config(tmp_path, lambda c: (study(base={"t_sample": 300.0})(c),
                                        c.update(max_atom_steps=1e13)))
    rc, err = run_cli(capsys, "cases", path)
    assert rc == 0, err
    # the shipped configs pass the default caps
    for cfg in sorted((ROOT / "config").glob("*.yaml")):
        assert cli.main(["cases", str(cfg)]) == 0, cfg
    capsys.readouterr()


def test_yaml_syntax_error_names_file_and_line(tmp_path, capsys):
    path = _config(tmp_path, text="studies:\n  - name: c\n    flow: [couette\n")
    rc, err = run_cli(capsys, "cases", path)
    assert rc == 2 and "user.yaml" in err and "line " in err and "not valid YAML" in err


def test_missing_config_file(tmp_path, capsys):
    rc, err = run_cli(capsys, "cases", tmp_path / "nope.yaml")
    assert rc == 2 and "nope.yaml" in err and "cannot read" in err


def test_snakemake_dry_run_refuses_before_any_job(tmp_path):
    """The same refusal in `snakemake -n`: the key, the study, the value; no job listed."""
    path = _config(tmp_path, study(vary={"restitution": [1.5]}))
    res = subprocess.run([str(ROOT / ".venv" / "bin" / "snakemake"), "-n", "--configfile",
                          str(path), "--config", f"results={tmp_path / 'results'}"],
                         cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    out = res.stdout + res.stderr
    assert res.returncode != 0
    assert "vary.restitution = 1.5: must be <= 1" in out and "study 'c'" in out
    assert "Traceback" not in out and "Job stats" not in out
    assert not (tmp_path / "results").exists()


SNAKEFILE = """
import json, os
configfile: "config/config.yaml"
include: "{root}/workflow/rules/common.smk"
with open(os.environ["GRANFLOW_TEST_OUT"], "w") as fh:
    json.dump({"cases": {n: c.to_yaml_dict() for n, c in CASES.items()}, "config": config}, fh)
rule nothing:
    output: "never-made"
"""


def test_granflow_cases_resolves_like_snakemake(tmp_path):
    """`granflow cases FILE` and `snakemake --configfile FILE` resolve a minimal
    user config to the same cases (the Snakefile's configfile: config/config.yaml is merged
    under it in both) and the same filled settings."""
    assert 'configfile: "config/config.yaml"' in (ROOT / "Snakefile").read_text()
    path = _config(tmp_path, top(dataset={"n_xi": 24}))
    snakefile = tmp_path / "Snakefile"
    snakefile.write_text(SNAKEFILE.replace("{root}", str(ROOT)))
    out = tmp_path / "resolved.json"
    res = subprocess.run([str(ROOT / ".venv" / "bin" / "snakemake"), "-n", "-s", str(snakefile),
                          "-d", str(ROOT), "--configfile", str(path)], cwd=ROOT,
                         env={**ENV, "GRANFLOW_TEST_OUT": str(out)}, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    snake = json.loads(out.read_text())
    config = sweep.resolve(path)
    ours = {c.name: c.to_yaml_dict() for c in sweep.expand(config)}
    assert json.loads(json.dumps(ours)) == snake["cases"]
    assert json.loads(json.dumps(settings.fill(config))) == snake["config"]
    case = ours["c/seed~1"]
    # config/config.yaml's defaults reach the user's case in both: kappa 2000, t_c/10, 100
    assert case["parameters"]["kappa"] == 2000 and case["parameters"]["n_snapshots"] == 100
    assert case["derived"]["steps_per_collision"] == pytest.approx(10.0, rel=1e-12)
    assert snake["config"]["dataset"]["n_xi"] == 24
    # without the merge the schema's own defaults apply (kappa 1e4, t_c/50, 10 snapshots)
    alone = sweep.expand(sweep.resolve(path, default_config=False))[0]
    assert alone.parameters["kappa"] == 1e4 and alone.parameters["n_snapshots"] == 10


def test_every_default_has_one_owner():
    from granflow.cg import profiles
    from granflow.closure import train
    from granflow.dataset import build as dataset

    assert train.DEFAULT_CONFIG == settings.defaults("train")
    assert dataset.DEFAULT_CONFIG == settings.defaults("dataset")
    assert dataset.DEFAULT_CONFIG["n_xi"] == 32
    assert profiles._CG == settings.defaults("coarse_grain")
    p = settings.defaults("parameters")
    assert sweep.COMMON_DEFAULTS.items() <= p.items()
    for flow, d in sweep.FLOW_DEFAULTS.items():
        assert d.items() <= p.items(), flow


# --------------------------------------------------------------------------------- dumps


@pytest.fixture(scope="module")
def lmp_dir(tmp_path_factory) -> Path:
    if shutil.which("lmp") is None:
        pytest.fail("lmp not found: `make test` installs Debian's lammps package")
    d = tmp_path_factory.mktemp("lmp_bad")
    (d / "in.test").write_text(LMP_INPUT)
    subprocess.run(["lmp", "-in", "in.test", "-log", "log.test", "-screen", "none"],
                   cwd=d, check=True, timeout=120)
    return d


def _lines(lmp_dir) -> list[str]:
    return (lmp_dir / "p.dump").read_text().splitlines(keepends=True)


def _data_line(lines, frame, atom_line) -> int:
    """0-based index in `lines` of atom line `atom_line` (1-based) of frame `frame`."""
    return frame_starts(lines)[frame] + 11 + atom_line - 1


def _set_field(lines, frame, atom_line, column, value):
    k = _data_line(lines, frame, atom_line)
    fields = lines[k].split()
    fields[column - 1] = value
    lines[k] = " ".join(fields) + "\n"
    return k + 1  # 1-based file line


def _parse(capsys, tmp_path, lines, *extra, name="bad.dump"):
    src = tmp_path / name
    src.write_text("".join(lines))
    rc, err = run_cli(capsys, "parse", src, "-o", tmp_path / "p.parquet", *extra)
    return rc, err


# column numbers of `ITEM: ATOMS id type x y z vx vy vz ... diameter mass ...` (1-based)
COL = {"x": 3, "z": 5, "vx": 6, "diameter": 12, "mass": 13}


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_value_named_by_frame_line_column(value, lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    line = _set_field(lines, 3, 7, COL["vx"], value)
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 2
    assert f"frame 3 (timestep 150), line {line} of the file (atom line 7), column 6 (vx)" in err
    assert "not finite" in err
    nothing_complete(tmp_path, "p.parquet")


def test_nan_height_refused_at_parse(lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    line = _set_field(lines, 0, 100, COL["z"], "nan")
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 2 and f"frame 0 (timestep 0), line {line}" in err and "column 5 (z)" in err


def test_duplicate_atom_id_within_a_frame(lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    k = _data_line(lines, 2, 10)
    twin = lines[k].split()
    twin[0] = lines[k - 1].split()[0]  # atom line 10 takes the id of atom line 9
    lines[k] = " ".join(twin) + "\n"
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 2 and "frame 2 (timestep 100)" in err and f"line {k + 1} of the file" in err
    assert f"atom id {twin[0]} appears twice" in err
    nothing_complete(tmp_path, "p.parquet")


@pytest.mark.parametrize("column,value", [("diameter", "-0.001"), ("diameter", "0"),
                                          ("mass", "0"), ("mass", "-1e-6")])
def test_non_positive_diameter_or_mass(column, value, lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    line = _set_field(lines, 1, 3, COL[column], value)
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 2 and f"frame 1 (timestep 50), line {line}" in err
    assert f"column {COL[column]} ({column}): {column} {float(value)!r} is not positive" in err
    nothing_complete(tmp_path, "p.parquet")


@pytest.mark.parametrize("step,word", [("100", "repeats"), ("60", "is below")])
def test_repeated_or_decreasing_timestep(step, word, lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    lines[frame_starts(lines)[3] + 3] = step + "\n"  # frame 3's TIMESTEP (150) -> step
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 2 and f"frame 3 (timestep {step}): timestep {step} {word}" in err
    assert "(100)" in err  # the previous frame's
    nothing_complete(tmp_path, "p.parquet")


def test_missing_stress_columns_for_the_virial_method(lmp_dir, tmp_path, capsys):
    lines = [ln.replace(" c_sa[1] c_sa[2] c_sa[3] c_sa[4] c_sa[5] c_sa[6]", "")
             for ln in _lines(lmp_dir)]
    out = []
    for ln in lines:  # drop the six stress values from every atom line
        f = ln.split()
        out.append(" ".join(f[:16] + f[22:]) + "\n" if len(f) == 23 else ln)
    rc, err = _parse(capsys, tmp_path, out, "--stress", "virial", "--dt", "1e-6")
    assert rc == 2 and "frame 0 (timestep 0)" in err
    assert "sxx, syy, szz, sxy, sxz, syz missing" in err and "virial" in err
    nothing_complete(tmp_path, "p.parquet")
    # parsed without the requirement, coarse-graining with the virial method refuses it
    rc, err = _parse(capsys, tmp_path, out)
    assert rc == 0
    rc, err = run_cli(capsys, "coarse-grain", tmp_path / "p.parquet", "-o", tmp_path / "p.nc")
    assert rc == 2 and "sxx, syy, szz, sxy, sxz, syz" in err and "virial" in err
    nothing_complete(tmp_path, "p.nc")


def test_truncated_gzip_like_a_plain_file(lmp_dir, tmp_path, capsys):
    raw = gzip.compress((lmp_dir / "p.dump").read_bytes())
    cut = tmp_path / "cut.dump.gz"
    cut.write_bytes(raw[: int(len(raw) * 0.9)])
    rc, err = run_cli(capsys, "parse", cut, "-o", tmp_path / "p.parquet")
    assert rc == 2 and "cut.dump.gz: frame" in err and "truncated" in err
    assert "EOFError" not in err
    nothing_complete(tmp_path, "p.parquet")
    rc, err = run_cli(capsys, "parse", cut, "-o", tmp_path / "p.parquet", "--allow-truncated")
    assert rc == 0
    n = pq.read_metadata(tmp_path / "p.parquet").num_rows
    assert 0 < n < N_FRAMES * 252 and n % 252 == 0  # whole frames only


def _case_yaml(tmp_path, n_snapshots, stress="virial", steps=None) -> Path:
    case = tmp_path / "case.yaml"
    derived = {"dt": 1e-6, "gravity": [0.0, 0.0, -9.81], "frozen_types": [3]}
    if steps is not None:
        derived.update(steps=steps, sample_every=50)
    case.write_text(yaml.safe_dump({
        "case": "t/x", "study": "t", "flow": "gravity_shear", "seed": 1,
        "parameters": {"rho_p": 2500.0, "n_snapshots": n_snapshots},
        "derived": derived, "coarse_grain": {"stress": stress}}))
    return case


def test_frames_counted_against_n_snapshots(lmp_dir, tmp_path, capsys):
    rc, err = run_cli(capsys, "parse", lmp_dir / "p.dump", "-o", tmp_path / "p.parquet",
                      "--case", _case_yaml(tmp_path, N_FRAMES + 3))
    assert rc == 2 and f"{N_FRAMES} complete frames, the case expects {N_FRAMES + 3} " \
        f"(n_snapshots {N_FRAMES + 3})" in err
    nothing_complete(tmp_path, "p.parquet")
    rc, err = run_cli(capsys, "parse", lmp_dir / "p.dump", "-o", tmp_path / "p.parquet",
                      "--case", _case_yaml(tmp_path, N_FRAMES))
    assert rc == 0, err
    # a sampling run that starts on a multiple of sample_every also dumps its first step:
    # the dump (steps 0, 50, .., 300) is n_snapshots = 6 when sampling starts at step 0
    aligned = {"prepare": 0, "steady": 0, "sample": 300}
    rc, err = run_cli(capsys, "parse", lmp_dir / "p.dump", "-o", tmp_path / "p.parquet",
                      "--case", _case_yaml(tmp_path, N_FRAMES - 1, steps=aligned))
    assert rc == 0, err
    rc, err = run_cli(capsys, "parse", lmp_dir / "p.dump", "-o", tmp_path / "p.parquet",
                      "--case", _case_yaml(tmp_path, N_FRAMES - 1,
                                           steps={**aligned, "prepare": 10}))
    assert rc == 2 and f"the case expects {N_FRAMES - 1} (n_snapshots {N_FRAMES - 1})" in err


def test_foreign_dump_without_a_case(lmp_dir, tmp_path, capsys):
    """A dump of a plain LAMMPS input (test_parse.LMP_INPUT: `set density 2500`, i_frozen on
    the base): parse + coarse-grain without case.yaml; rho_p from mass and diameter."""
    rc, err = run_cli(capsys, "parse", lmp_dir / "p.dump", "-o", tmp_path / "p.parquet")
    assert rc == 0, err
    meta = json.loads(pq.read_schema(tmp_path / "p.parquet").metadata[b"granflow"])
    assert meta["rho_p"] is None and meta["gravity"] is None
    rc, err = run_cli(capsys, "coarse-grain", tmp_path / "p.parquet", "-o", tmp_path / "p.nc")
    assert rc == 0, err
    ds = xr.load_dataset(tmp_path / "p.nc")
    assert ds.attrs["rho_p"] == pytest.approx(2500.0, rel=1e-6)  # %.9g masses
    assert ds.attrs["mass_error"] < 1e-6
    ok = np.isfinite(ds["I"].values) & (ds["p"].values > 0)
    assert ok.sum() > 3
    expect = np.abs(ds["gamma_dot"].values) * ds["d_mean"].values / np.sqrt(ds["p"].values / 2500.0)
    np.testing.assert_allclose(ds["I"].values[ok], expect[ok], rtol=1e-6)
    # gravity: zero unless given; given, it enters the momentum balance
    rc, err = run_cli(capsys, "coarse-grain", tmp_path / "p.parquet", "-o", tmp_path / "g.nc",
                      "--gravity", "0,0,-9.81")
    assert rc == 0, err
    assert xr.load_dataset(tmp_path / "g.nc").attrs["momentum_residual"] != \
        ds.attrs["momentum_residual"]
    # frozen grains from --frozen-types where the dump has no i_frozen (p2.dump)
    rc, err = run_cli(capsys, "parse", lmp_dir / "p2.dump", "-o", tmp_path / "p2.parquet",
                      "--dt", "1e-6", "--frozen-types", "3")
    assert rc == 0, err
    frozen = pq.read_table(tmp_path / "p2.parquet").column("frozen").to_numpy()
    assert frozen.sum() == N_FRAMES * 36


def test_non_finite_contact_force(tmp_path, capsys):
    from test_parse import HAND_CONTACTS, HAND_PARTICLES

    (tmp_path / "p.dump").write_text(HAND_PARTICLES)
    (tmp_path / "c.dump").write_text(HAND_CONTACTS.replace("4 3 2 0 0.5", "4 3 2 0 nan"))
    rc, err = run_cli(capsys, "parse", tmp_path / "p.dump", "-o", tmp_path / "p.parquet",
                      "--contacts", tmp_path / "c.dump", "--contacts-out", tmp_path / "c.parquet")
    assert rc == 2 and "c.dump: frame 0 (timestep 1000), line" in err
    assert "(entry line 4): contact force" in err and "not finite" in err
    nothing_complete(tmp_path, "c.parquet")


def test_foreign_dump_density_spread_within_a_type(lmp_dir, tmp_path, capsys):
    lines = _lines(lmp_dir)
    k = _data_line(lines, 0, 50)
    assert lines[k].split()[1] == "1"
    m = float(lines[k].split()[COL["mass"] - 1])
    _set_field(lines, 0, 50, COL["mass"], repr(m * 1.01))
    rc, err = _parse(capsys, tmp_path, lines)
    assert rc == 0, err
    rc, err = run_cli(capsys, "coarse-grain", tmp_path / "p.parquet", "-o", tmp_path / "p.nc")
    assert rc == 2 and "type 1" in err and "no single rho_p" in err
    nothing_complete(tmp_path, "p.nc")


def test_bad_gravity_option(lmp_dir, tmp_path, capsys):
    rc, err = run_cli(capsys, "coarse-grain", tmp_path / "x.parquet", "-o", tmp_path / "p.nc",
                      "--gravity", "0,-9.81")
    assert rc == 2 and "--gravity '0,-9.81'" in err


# ---------------------------------------------------------------------- runs, exit codes


def test_exit_codes_of_every_command(tmp_path, capsys):
    """2 for bad input in every command; unknown command 2."""
    missing = tmp_path / "missing"
    cfg = _config(tmp_path)
    cases = [
        (["cases", missing / "c.yaml"], "c.yaml"),
        (["render", cfg, "c/nope"], "no case 'c/nope'"),
        (["simulate", missing / "case.yaml"], "case.yaml"),
        (["parse", missing / "d.dump", "-o", tmp_path / "p.parquet"], "d.dump"),
        (["coarse-grain", missing / "p.parquet", "-o", tmp_path / "p.nc"], "p.parquet"),
        (["dataset", missing / "profiles.nc", "--cases", missing / "case.yaml", "-o",
          tmp_path / "d.nc"], "missing"),
        (["train", missing / "dataset.nc", "-o", tmp_path / "model"], "dataset.nc"),
        (["convergence", cfg], "no `convergence:` block"),
        (["checks", missing], "no <study>/<case>/case.yaml"),
        (["frobnicate"], "unknown command"),
    ]
    for argv, frag in cases:
        rc, err = run_cli(capsys, *argv)
        assert rc == 2, (argv, err)
        assert frag in err and len(err.strip().splitlines()) == 1 or "unknown command" in err, \
            (argv, err)
    nothing_complete(tmp_path, "p.parquet")
    nothing_complete(tmp_path, "d.nc")


def test_bad_case_yaml_and_a_failed_run(tmp_path, capsys, lmp_available):
    bad = tmp_path / "bad" / "case.yaml"
    bad.parent.mkdir()
    bad.write_text("just a string\n")
    rc, err = run_cli(capsys, "simulate", bad)
    assert rc == 2 and "not a case.yaml" in err
    bad.write_text("case: x\nflow: couette\n")
    rc, err = run_cli(capsys, "simulate", bad)
    assert rc == 2 and "lacks key(s) study, seed, parameters" in err
    # a run that fails (lmp is `false`): exit 1, nothing left looking complete
    from conftest import tiny_config

    case = sweep.expand(tiny_config())[0]
    folder = tmp_path / "run"
    sweep.write_case_yaml(case, folder / "case.yaml")
    rc, err = run_cli(capsys, "simulate", folder / "case.yaml", "--lmp", shutil.which("false"))
    assert rc == 1 and f"case {case.name}" in err
    for name in ("run.yaml", "thermo.parquet", "particles.bin"):
        assert not (folder / name).exists(), name


def test_train_settings_refused_before_the_data(tmp_path, capsys):
    cfg = tmp_path / "train.json"
    cfg.write_text(json.dumps({"widht": 8}))
    rc, err = run_cli(capsys, "train", tmp_path / "dataset.nc", "-o", tmp_path / "m",
                      "--config", cfg)
    assert rc == 2 and "widht" in err
    assert not (tmp_path / "m").exists()


# ------------------------------------------------------------------ killed mid-write


def _kill_mid_write(argv, folder: Path, final: str, tries: int = 6) -> int:
    """Start `granflow ARGV`, SIGKILL it as soon as the temporary file of `final` appears
    in `folder`; assert that `final` does not exist then. Returns the kills made while the
    temporary file existed (the caller asserts at least one)."""
    stem = Path(final).stem
    caught = 0
    for _ in range(tries):
        for p in folder.glob(f"*{stem}*"):
            p.unlink()
        proc = subprocess.Popen([PY, "-m", "granflow.cli", *map(str, argv)], env=ENV,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 120
            while proc.poll() is None and time.monotonic() < deadline:
                names = os.listdir(folder)
                if any(n != final and stem in n and ".tmp" in n for n in names):
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    caught += 1
                    break
                time.sleep(0.0005)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if (folder / final).exists():
            # renamed between our look and the kill (or never caught): it must be whole
            _loads(folder / final)
            caught = 0
            continue
        if caught:
            break
    return caught


def _loads(path: Path):
    """Read a finished output completely (a truncated one raises)."""
    if path.suffix == ".parquet":
        pq.read_table(path)
    elif path.suffix == ".nc":
        xr.load_dataset(path)
    elif path.suffix == ".pt":
        import torch

        torch.load(path, weights_only=True)
    else:
        assert path.stat().st_size > 0


def test_each_stage_killed_mid_write_leaves_no_final_file(lmp_dir, tmp_path):
    from test_dataset import write_sweep

    big = tmp_path / "big.dump"
    with open(big, "w") as fh:  # 20 copies of the run, timesteps renumbered: ~12 MB
        lines = _lines(lmp_dir)
        starts = frame_starts(lines) + [len(lines)]
        step = 0
        for _ in range(20):
            for a, b in zip(starts[:-1], starts[1:]):
                block = lines[a:b]
                block[1] = f"{step * 1e-6!r}\n"
                block[3] = f"{step}\n"
                fh.writelines(block)
                step += 50
    out = tmp_path / "out"
    out.mkdir()
    assert _kill_mid_write(["parse", big, "-o", out / "particles.parquet"], out,
                           "particles.parquet") >= 1
    # a complete parquet for the next stages
    subprocess.run([PY, "-m", "granflow.cli", "parse", lmp_dir / "p.dump", "-o",
                    tmp_path / "p.parquet"], env=ENV, check=True, capture_output=True)
    assert _kill_mid_write(["coarse-grain", tmp_path / "p.parquet", "-o", out / "profiles.nc"],
                           out, "profiles.nc") >= 1
    profs, yamls = write_sweep(tmp_path / "sweep")
    assert _kill_mid_write(["dataset", *profs, "--cases", *yamls, "-o", out / "dataset.nc"],
                           out, "dataset.nc") >= 1
    subprocess.run([PY, "-m", "granflow.cli", "dataset", *profs, "--cases", *yamls, "-o",
                    tmp_path / "dataset.nc"], env=ENV, check=True, capture_output=True)
    cfg = tmp_path / "train.json"
    cfg.write_text(json.dumps({"modes": 4, "width": 8, "n_layers": 1, "epochs": 3,
                               "mlp_epochs": 3, "mlp_hidden": [8], "inference_repeats": 1}))
    model = tmp_path / "model"
    model.mkdir()
    assert _kill_mid_write(["train", tmp_path / "dataset.nc", "-o", model, "--config", cfg],
                           model, "model.pt") >= 1


def test_simulate_killed_mid_run_leaves_no_run_record(tmp_path, lmp_available):
    """SIGKILL to `granflow simulate` and its lmp (one process group) while lmp runs the
    flow: no run.yaml or thermo.parquet, the files that say a run is complete."""
    from conftest import tiny_config

    case = sweep.expand(tiny_config(t_steady=0.2))[0]  # long enough to be caught running
    folder = tmp_path / "run"
    sweep.write_case_yaml(case, folder / "case.yaml")
    proc = subprocess.Popen([PY, "-m", "granflow.cli", "simulate", str(folder / "case.yaml")],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        # the flow run logs to checkpoint/log.<k>.lammps (log.lammps is assembled at the
        # end): wait until lmp prints thermo rows of the flow there
        while proc.poll() is None and time.monotonic() < deadline:
            logs = list(folder.glob("checkpoint/log.*.lammps"))
            if any("Step" in p.read_text(errors="replace") for p in logs):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "simulate ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert not (folder / "run.yaml").exists() and not (folder / "thermo.parquet").exists()
    assert not [p.name for p in folder.iterdir() if ".tmp" in p.name]


def test_closed_pipe_is_not_a_traceback():
    """`granflow cases FILE | head -1` once head has gone: exit 1, no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)                      # the reader is gone before the first write
    try:
        res = subprocess.run([str(ROOT / ".venv" / "bin" / "granflow"), "cases",
                              str(ROOT / "config" / "study.yaml")], stdout=write_end,
                             stderr=subprocess.PIPE, cwd=ROOT, env=ENV, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr and "BrokenPipe" not in res.stderr, res.stderr
