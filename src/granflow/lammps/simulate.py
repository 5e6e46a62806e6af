"""Run LAMMPS for one case, turn its thermo output into thermo.parquet, judge the run.

    lmp -in in.lmp -log log.lammps                  (ranks == 1)
    mpirun -np N lmp -in in.lmp -log log.lammps     (ranks > 1)

(granflow.lammps.runner finds lmp and mpirun: --lmp, $GRANFLOW_LMP / $GRANFLOW_MPIRUN, PATH.)

Checkpoints: the run goes in segments inside checkpoint/ of the case folder (segment k:
in.<k>.lmp, log.<k>.lammps, particles.<k>.bin, trajectory.<k>.dump.gz, contacts.<k>.dump,
restart.<step> every restart_every_s of simulated time, state.yaml with the input's hash
and the segments' first steps). Segment 0 is in.lmp with those names; when `granflow
simulate` finds an unfinished attempt at the same input, segment k + 1 starts from the
newest restart file (`read_restart`: atoms, velocities, shear history), skips the phases
already done (`run N upto`: each phase ends at a fixed step) and the drive that starts
the steady phase if it was applied, and redefines the sample dumps when it resumes while
sampling. At the end the segments' dumps are joined (each segment's frames before the
next one's first step; a lone segment is hard-linked), their logs concatenated into
log.lammps and their thermo rows merged the same way; checkpoint/ is removed. A
restart file cut by a kill is dropped and the one before it used.

Steady control (case parameter t_steady_max above t_steady): segments pause at the end
of the steady phase; `assess_case` (granflow.analysis.stationarity) on its last t_sample decides
whether the next segment lengthens it by one chunk (t_sample of steps) or samples (also
when the window is shorter than the test needs by physics' floor on tau_int, which no
growth mends: `short_by_floor`); the decisions go into run.yaml under `steady_control`
(docs/outputs.md).

`granflow simulate` first runs the integration check of granflow.lammps.collision (binary
collisions of the case's contact law at its dt, collision.lmp / collision.log): a dt that
integrates them inaccurately (t_c/5, forced past validation) fails before the run with
`case <name>: integration check failed: ...`; the check's figures go into run.yaml
under `collision_check`.

A run fails, with one line naming the case and the cause followed by the last lines of
log.lammps, when LAMMPS prints an ERROR (lost atoms, neighbour overflow, the rendered
`fix halt` guards on overlap and kinetic energy, ...), when it quits on the initial
overlap check, when it exits non-zero, or when thermo shows a maximum overlap above 5 %
of a diameter. On failure the outputs are removed, so nothing half-written looks
complete (log.lammps is kept as `log.lammps.failed` for inspection).

thermo.parquet columns: step, time (s), atoms, ke_flow (J), overlap_max_d (largest overlap
1 - r_ij/(R_i + R_j) of same-size pairs, from pair distances: exact; evaluated every
render.OVERLAP_EVERY_ROWS thermo rows, from the log's `GRANFLOW-OVERLAP` lines, NaN on
the rows between),
vx_flow (m/s, centre-of-mass velocity of the flowing grains), z_plate, vx_plate (plate
flows), phase (initial / prepare / steady / sample, from the `GRANFLOW-PHASE` lines the
input prints before each run).
"""

from __future__ import annotations

import hashlib
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from granflow.atomic import write_text
from granflow.io import bindump
from granflow.lammps import runner as lammps
from granflow.lammps.render import MAX_OVERLAP_D, PHASE_ORDER, phase_ends, render, restart_every
from granflow.lammps.runner import LammpsError

PHASES = PHASE_ORDER
THERMO_NAMES = {
    "Step": "step", "Time": "time", "Atoms": "atoms", "c_ke_flow": "ke_flow",
    "v_overlap_max": "overlap_max_d", "v_vx_flow": "vx_flow", "v_z_plate": "z_plate",
    "v_vx_plate": "vx_plate", "v_overlap_large": "overlap_large_d",
}
HALTS = {  # fix halt ids of templates/base.lmp.j2 -> what their ERROR line means
    "halt_overlap": f"overlap above {MAX_OVERLAP_D:g} d",
    "halt_energy": "unstable run (kinetic-energy guard)",
}
CHECKPOINT_DIR = "checkpoint"  # per case: segment inputs, logs, dumps and restart files
STATE_NAME = "state.yaml"
KEEP_RESTARTS = 2  # newest restart files kept while lmp runs (one is whole if it was killed)

SimulationError = LammpsError  # the one error type of a failed run (granflow.lammps.runner)

_PHASE_RE = re.compile(r"^GRANFLOW-PHASE (\w+)", re.M)
# the overlap monitor's rows (templates/base.lmp.j2: every render.OVERLAP_EVERY_ROWS thermo rows)
_OVERLAP_RE = re.compile(r"^GRANFLOW-OVERLAP (\d+)((?: \S+)+)\s*$", re.M)


def overlap_rows(log_text: str) -> dict[int, float]:
    """step -> largest overlap (d) from the log's `GRANFLOW-OVERLAP <step> <value>...` lines
    (bidisperse: one value per size, the larger kept; a step printed twice, e.g. step 0 by
    `run 0` and by the next run: the last)."""
    out: dict[int, float] = {}
    for step, values in _OVERLAP_RE.findall(log_text):
        try:
            out[int(step)] = max(float(v) for v in values.split())
        except ValueError:
            pass
    return out


def parse_thermo(log_text: str) -> pd.DataFrame:
    """Thermo blocks of a LAMMPS log (one per `run`) as one table with a `phase` column:
    the phase printed last before the block (`GRANFLOW-PHASE <name>`), else by block
    count (initial, prepare, steady, sample) for an input that prints none."""
    frames = []
    lines = log_text.splitlines()
    i, block, phase = 0, 0, None
    while i < len(lines):
        line = lines[i]
        m = _PHASE_RE.match(line)
        if m:
            phase = m.group(1)
        elif line.strip().startswith("Step ") and "Atoms" in line:
            names = line.split()
            rows = []
            i += 1
            while i < len(lines) and not lines[i].startswith("Loop time"):
                parts = lines[i].split()
                if len(parts) == len(names):
                    try:
                        rows.append([float(x) for x in parts])
                    except ValueError:
                        pass  # a WARNING line inside the block
                i += 1
            df = pd.DataFrame(rows, columns=[THERMO_NAMES.get(n, n) for n in names])
            df["phase"] = phase or PHASES[min(block, len(PHASES) - 1)]
            frames.append(df)
            block += 1
        i += 1
    if not frames:
        return pd.DataFrame(columns=list(THERMO_NAMES.values()) + ["phase"])
    out = pd.concat(frames, ignore_index=True)
    out["step"] = out["step"].astype("int64")
    out["atoms"] = out["atoms"].astype("int64")
    if "overlap_large_d" in out:  # bidisperse: the larger of the two same-size overlaps
        out["overlap_max_d"] = out[["overlap_max_d", "overlap_large_d"]].max(axis=1)
        out = out.drop(columns="overlap_large_d")
    rows = overlap_rows(log_text)
    if rows or "overlap_max_d" not in out:  # the monitor's own rows; NaN where not evaluated
        monitored = out["step"].map(rows).astype("float64")
        if "overlap_max_d" in out:
            out["overlap_max_d"] = monitored.fillna(out["overlap_max_d"])
        else:
            out.insert(min(4, out.shape[1]), "overlap_max_d", monitored)
    return out


def _cause(log_text: str, returncode: int) -> str | None:
    """The first reason a flow run failed (None: no failure)."""
    return lammps.failure_cause(log_text, returncode, HALTS)


def check_thermo(thermo: pd.DataFrame, n_expected: int) -> str | None:
    if thermo.empty:
        return "no thermo output in log.lammps"
    if (thermo["atoms"] != n_expected).any():
        bad = thermo.loc[thermo["atoms"] != n_expected].iloc[0]
        return f"lost atoms: {int(bad['atoms'])} of {n_expected} at step {int(bad['step'])}"
    ke = thermo["ke_flow"].to_numpy()
    if not np.all(np.isfinite(ke)):
        return "kinetic energy is not finite"
    ov = thermo["overlap_max_d"].to_numpy(dtype=float)  # NaN on rows the monitor skipped
    if np.isfinite(ov).any() and np.nanmax(ov) > MAX_OVERLAP_D:
        row = thermo.iloc[int(np.nanargmax(ov))]
        return (f"maximum overlap {row['overlap_max_d']:.3g} d above {MAX_OVERLAP_D:g} d "
                f"at step {int(row['step'])}")
    return None


def steadiness(thermo: pd.DataFrame) -> dict[str, float]:
    """Relative drift of the flowing kinetic energy over the sampling window.

    drift = slope * window / mean of a least-squares line through ke_flow(t); the run is
    steady when |drift| is small against the relative fluctuation (std/mean).
    """
    s = thermo[thermo["phase"] == "sample"]
    if len(s) < 3:
        return {"ke_drift": float("nan"), "ke_fluctuation": float("nan")}
    t = s["time"].to_numpy()
    ke = s["ke_flow"].to_numpy()
    slope = np.polyfit(t - t[0], ke, 1)[0]
    mean = float(np.mean(ke))
    return {"ke_drift": float(slope * (t[-1] - t[0]) / mean) if mean else float("nan"),
            "ke_fluctuation": float(np.std(ke) / mean) if mean else float("nan")}


def _failed(workdir: Path, log_name: str, case_name: str, cause: str, log_text: str,
            stderr: str, outputs: list[str], tail: int) -> LammpsError:
    """Remove the outputs, keep the log as log.lammps.failed; the error to raise."""
    for name in outputs:
        (workdir / name).unlink(missing_ok=True)
    (workdir / "log.lammps.failed").write_text(log_text)
    if (workdir / log_name).exists() and log_name != "log.lammps.failed":
        (workdir / log_name).unlink()
    extra = stderr.strip()
    return LammpsError(f"case {case_name}: {cause}\n--- last lines of log.lammps ---\n"
                       f"{lammps.log_tail(log_text, tail)}"
                       + (f"\n--- stderr ---\n{extra}" if extra else ""))


def _summary(case_name: str, thermo: pd.DataFrame, log_text: str, ranks: int,
             n_particles: int, wall: float, steps_run: int, cmd: list[str]) -> dict:
    m = re.findall(r"Loop time of .* on (\d+) procs", log_text)
    steps = int(thermo["step"].iloc[-1]) if not thermo.empty else 0
    summary = {
        "case": case_name,
        "ranks": int(m[-1]) if m else ranks,
        "wall_s": wall,
        "steps": steps,
        "atom_steps": steps * n_particles,
        "atom_steps_per_s": steps_run * n_particles / wall if wall > 0 else float("nan"),
        "command": " ".join(cmd),
        "lammps_version": lammps.version(log_text),  # of the lmp that ran (its log header)
    }
    summary.update(steadiness(thermo))
    return summary


def run_case(workdir: str | Path, *, case_name: str, ranks: int, n_particles: int,
             outputs: list[str], lmp: str | None = None, tail: int = 25,
             input_name: str = "in.lmp") -> tuple[dict, pd.DataFrame]:
    """Run `input_name` in `workdir` once (no resume); return (summary, thermo) or raise
    LammpsError. Used for inputs written by hand (tests); `simulate_case` runs a case."""
    workdir = Path(workdir)
    for name in outputs:
        (workdir / name).unlink(missing_ok=True)
    cmd = lammps.command(ranks, input_name, "log.lammps", lmp=lmp)
    rc, log_text, stderr, wall = lammps.launch(cmd, workdir, "log.lammps")
    thermo = parse_thermo(log_text)
    cause = _cause(log_text, rc) or check_thermo(thermo, n_particles)
    if cause is not None:
        raise _failed(workdir, "log.lammps", case_name, cause, log_text, stderr, outputs, tail)
    steps = int(thermo["step"].iloc[-1]) if not thermo.empty else 0
    return _summary(case_name, thermo, log_text, ranks, n_particles, wall, steps, cmd), thermo


# ---- a case run in segments: checkpoint/ holds each segment's input, log and dumps and
# the restart files; a run started again after a kill resumes from the newest restart file
def _phase_at(ends: dict[str, int], step: int) -> str:
    """The phase a run resumed at `step` continues (the first whose last step is beyond)."""
    return next((ph for ph in PHASES[1:] if step < ends[ph]), PHASES[-1])


def _new_control() -> dict:
    return {"extra_steady": 0, "decided": False, "chunks": []}


def _load_state(ck: Path, key: str) -> tuple[list[dict], dict]:
    """Segments and steady control of an earlier, unfinished attempt at the same input
    (else start afresh)."""
    path = ck / STATE_NAME
    if path.exists():
        try:
            state = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError:
            state = {}
        if state.get("input_sha256") == key and state.get("segments"):
            return list(state["segments"]), dict(state.get("control") or _new_control())
    shutil.rmtree(ck, ignore_errors=True)
    ck.mkdir(parents=True)
    return [], _new_control()


def _save_state(ck: Path, key: str, segments: list[dict], control: dict) -> None:
    write_text(ck / STATE_NAME, yaml.safe_dump({"input_sha256": key, "segments": segments,
                                                "control": control}, sort_keys=False))


def steady_control(case) -> dict | None:
    """Steady control of a case with t_steady_max above t_steady: chunk (steps, one
    t_sample) and max_extra (steps the steady phase may grow by); None: off."""
    p, dv = case.parameters, case.derived
    t_max = p.get("t_steady_max")
    if not t_max or t_max <= p["t_steady"]:
        return None
    chunk = int(dv["steps"]["sample"])
    chunks = int((t_max - p["t_steady"]) / (chunk * dv["dt"]) + 1e-9)
    return {"chunk": chunk, "max_extra": chunks * chunk, "t_steady_max": float(t_max)} \
        if chunks >= 1 else None


def _judge_steady(case, thermo: pd.DataFrame) -> dict:
    """assess_case on the last t_sample of the steady phase so far (granflow.analysis.stationarity).
    short_by_floor: the window is too short for the test however long the phase grows."""
    from granflow.analysis.stationarity import assess_case

    steady = thermo[thermo["phase"] == "steady"]
    t_end = float(steady["time"].max())
    window = steady[steady["time"] >= t_end - case.parameters["t_sample"] * (1 + 1e-9)]
    res = assess_case(window, {"case": case.name, "flow": case.flow,
                               "parameters": case.parameters},
                      ke_ref=float(steady["ke_flow"].max()))
    return {"t_end_s": t_end, "verdict": res["verdict"], "reason": res["reason"],
            "n_eff": float(res["n_eff"]), "tau_int_s": float(res["tau_int_s"]),
            "short_by_floor": bool(res["short_by_floor"])}


def _merge_thermo(ends: dict[str, int], logs: list[str], starts: list[int],
                  dt: float) -> pd.DataFrame:
    """One thermo table from the segment logs: each segment's rows before the next one's
    first step (a phase's closing row at that step is kept when the next resumes later).
    A resumed segment's times count from its first step (LAMMPS does not restore the
    time from a restart file): its first step times dt is added."""
    order = {ph: i for i, ph in enumerate(PHASES)}
    parts = []
    for k, text in enumerate(logs):
        t = parse_thermo(text)
        if starts[k] and not t.empty:
            t["time"] = t["time"] + starts[k] * dt
        if k + 1 < len(logs) and not t.empty:
            nxt = starts[k + 1]
            later = order[_phase_at(ends, nxt)]
            keep = (t["step"] < nxt) | ((t["step"] == nxt) & (t["phase"].map(order) < later))
            t = t[keep]
        parts.append(t)
    parts = [p for p in parts if not p.empty]
    return pd.concat(parts, ignore_index=True) if parts else parse_thermo("")


def simulate_case(case, workdir: str | Path, *, outputs: list[str], lmp: str | None = None,
                  watcher: lammps.Watcher | None = None, tail: int = 25) -> tuple[dict, pd.DataFrame]:
    """Run the case's flow in `workdir`, resuming an attempt that was killed.

    Writes the `outputs` (particles.bin, trajectory.dump.gz, contacts.dump as asked) and
    log.lammps (the segments' logs one after the other); returns (summary, thermo) or
    raises LammpsError (outputs removed, log kept as log.lammps.failed, checkpoints
    dropped). A kill at any point loses at most restart_every steps.
    """
    workdir = Path(workdir)
    ck = workdir / CHECKPOINT_DIR
    ranks = int(case.parameters.get("ranks", 1))
    n = case.derived["n_particles"]
    run = _run_segments(case, workdir, ck, ranks, outputs=outputs, lmp=lmp, watcher=watcher, tail=tail)
    thermo, logs = _join_segments(case, workdir, ck, run, n, outputs=outputs, tail=tail)
    summary = _run_summary(case, run, thermo, logs, ranks, n)
    # checkpoint/ stays until run.yaml is written (main): a kill before that resumes
    return summary, thermo


# The stages of simulate_case: the segments (lmp runs, each resuming the last restart file,
# the steady control's pauses judged between them), their join (thermo, checks, the
# outputs and log.lammps of all segments), the summary for run.yaml.


def _run_segments(case, workdir: Path, ck: Path, ranks: int, *, outputs: list[str], lmp, watcher, tail: int) -> dict:
    """Run lmp segment by segment until the case is done (resuming a killed attempt from
    its checkpoint); raises LammpsError on a failed run. Returns the segments, the steady
    control, the wall time per segment run here, the last phase ends and command line,
    and the steady control's limits."""
    key = hashlib.sha256(render(case).encode()).hexdigest()
    segments, control = _load_state(ck, key)
    limits = steady_control(case)
    lmp_path = lammps.find_lmp(lmp)  # its styles: granflow.lammps.collision checked them
    walls: dict[int, float] = {}
    while True:
        k = len(segments)
        resume = None
        if k:
            found = lammps.restart_files(ck)
            if not found:  # killed before the first restart file: start again
                shutil.rmtree(ck)
                ck.mkdir()
                segments, k, control = [], 0, _new_control()
            else:
                step, path = found[-1]
                resume = {"file": path.name, "step": step}
        names = {"particle_dump": f"particles.{k}.bin", "contact_dump": f"contacts.{k}.dump",
                 "trajectory_dump": f"trajectory.{k}.dump.gz"}
        segments.append({"start": resume["step"] if resume else 0,
                         "restart": resume["file"] if resume else None})
        _save_state(ck, key, segments, control)
        pause = limits is not None and not control["decided"]
        ends = phase_ends(case, control["extra_steady"])
        if watcher is not None:
            watcher.total = ends["sample"]
        (ck / f"in.{k}.lmp").write_text(render(case, **names, resume=resume, pause_after_steady=pause,
                                               extra_steady=control["extra_steady"]))
        cmd = lammps.command(ranks, f"in.{k}.lmp", f"log.{k}.lammps", lmp=lmp_path)
        def watch(text: str) -> None:
            lammps.prune_restarts(ck, KEEP_RESTARTS)
            if watcher is not None:
                watcher(text)

        rc, log_text, stderr, wall = lammps.launch(cmd, ck, f"log.{k}.lammps", watch=watch)
        walls[k] = wall
        cause = lammps.failure_cause(log_text, rc, HALTS,
                                     done_marker="GRANFLOW-PAUSE" if pause else "GRANFLOW-DONE")
        if cause is not None and resume and "Step" not in log_text:
            # the newest restart file is unreadable (killed while it was written): drop it
            (ck / resume["file"]).unlink()
            segments.pop()
            continue
        if cause is None and pause:  # the steady phase's end: judge its last window
            logs = [(ck / f"log.{i}.lammps").read_text(errors="replace") for i in range(k + 1)]
            judged = _judge_steady(case, _merge_thermo(ends, logs, [s["start"] for s in segments],
                                                       case.derived["dt"]))
            judged["extra_steady_s"] = control["extra_steady"] * case.derived["dt"]
            control["chunks"].append(judged)
            if (judged["verdict"] != "unsteady" or judged["short_by_floor"]
                    or control["extra_steady"] + limits["chunk"] > limits["max_extra"]):
                control["decided"] = True
            else:
                control["extra_steady"] += limits["chunk"]
            _save_state(ck, key, segments, control)
            continue
        if cause is None:
            break
        shutil.rmtree(ck, ignore_errors=True)
        raise _failed(workdir, "log.lammps.failed", case.name, cause, log_text, stderr,
                      outputs, tail)
    return {"segments": segments, "control": control, "walls": walls, "ends": ends, "cmd": cmd, "limits": limits}


def _join_segments(case, workdir: Path, ck: Path, run: dict, n: int, *, outputs: list[str], tail: int):
    """The thermo of all segments (checked), the outputs joined from the segments' files,
    log.lammps; returns (thermo, the segments' logs)."""
    segments, ends = run["segments"], run["ends"]
    starts = [s["start"] for s in segments] + [None]
    logs = [(ck / f"log.{i}.lammps").read_text(errors="replace") if (ck / f"log.{i}.lammps").exists()
            else "" for i in range(len(segments))]
    thermo = _merge_thermo(ends, logs, starts[:-1], case.derived["dt"])
    cause = check_thermo(thermo, n)
    if cause is not None:
        shutil.rmtree(ck, ignore_errors=True)
        raise _failed(workdir, "log.lammps.failed", case.name, cause, "\n".join(logs), "",
                      outputs, tail)
    for name in outputs:  # particles.bin <- checkpoint/particles.<k>.bin, ...
        stem, _, ext = name.partition(".")
        parts = [(ck / f"{stem}.{i}.{ext}", starts[i + 1], starts[i] * case.derived["dt"])
                 for i in range(len(segments))]
        lammps.merge_dumps([p for p in parts if p[0].exists()], workdir / name,
                           binary=bindump.copy_frames if name.endswith(".bin") else None)
    text = "".join(f"# ---- granflow: segment {i}"
                   + (f", resumed from {s['restart']} at step {s['start']}" if s["restart"] else "")
                   + "\n" + logs[i] for i, s in enumerate(segments))
    write_text(workdir / "log.lammps", text)
    return thermo, logs


def _run_summary(case, run: dict, thermo, logs: list[str], ranks: int, n: int) -> dict:
    """The run's summary (run.yaml): steps per segment, the steady record, the steady control."""
    segments, walls, control, limits, cmd = run["segments"], run["walls"], run["control"], run["limits"], run["cmd"]
    # steps computed per segment: from its start to its last thermo row (a killed segment's
    # steps past its last restart file are computed again by the next), or to the restart
    # file the next segment starts from, when the kill landed after that file was written and
    # before the next thermo row (the log then ends below the restart step)
    per = []
    for i, s in enumerate(segments):
        t = parse_thermo(logs[i])
        last = int(t["step"].max()) if not t.empty else s["start"]
        if i + 1 < len(segments):
            last = max(last, int(segments[i + 1]["start"]))
        per.append({"start_step": s["start"], "last_step": last,
                    "restart": s["restart"], "wall_s": walls.get(i)})
    steps_run = sum(p["last_step"] - p["start_step"] for i, p in enumerate(per) if i in walls)
    summary = _summary(case.name, thermo, logs[-1], ranks, n, sum(walls.values()), steps_run, cmd)
    summary["restart_every"] = restart_every(case)
    summary["steps_computed"] = sum(p["last_step"] - p["start_step"] for p in per)
    summary["segments"] = per
    from granflow.analysis.stationarity import steady_record

    summary["steady"] = steady_record(thermo, {"case": case.name, "flow": case.flow,
                                               "parameters": case.parameters})
    if limits is not None:
        last = control["chunks"][-1] if control["chunks"] else {}
        summary["steady_control"] = {
            "t_steady_max_s": limits["t_steady_max"],
            "chunk_s": limits["chunk"] * case.derived["dt"],
            "t_steady_s": (case.derived["steps"]["steady"] + control["extra_steady"])
                          * case.derived["dt"],
            "verdict": last.get("verdict"),
            "reason": last.get("reason"),
            "time_to_steady_s": ((case.derived["steps"]["steady"] + control["extra_steady"])
                                 * case.derived["dt"] if last.get("verdict") == "steady"
                                 else float("nan")),
            "capped": last.get("verdict") == "unsteady" and not last.get("short_by_floor"),
            "short_by_floor": bool(last.get("short_by_floor", False)),
            "chunks": control["chunks"]}
    return summary


def outputs_of(case) -> list[str]:
    """The dumps `granflow simulate` writes for the case (beside log.lammps, thermo.parquet,
    run.yaml)."""
    from granflow.lammps.render import wants_contacts

    return ["particles.bin", "trajectory.dump.gz"] + (["contacts.dump"] if wants_contacts(case)
                                                       else [])
