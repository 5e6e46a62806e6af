"""LAMMPS dumps -> parquet (`particles.parquet`, `contacts.parquet`): the parse stage.

One concept: read the dumps a granflow case writes (docs/interfaces.md) and write the
parquet files of the data contract (shared/DESIGN.md, "Data contract"). The pieces live
beside it: `granflow.dump` (frames of a text dump: splitting, headers, number blocks,
truncation, diagnosis), `granflow.bindump` (frames of a binary dump, the workflow's
particles.bin), `granflow.dumpcheck` (the value checks), `granflow.parquetout`
(schemas, the atomic writer, metadata) and `granflow.contacts` (the pair-force dump).
This module maps particle columns to the contract, drives the particle parse and holds
the command line; `parse_particles`, `parse_contacts` and `main` are imported from here.

Column mapping (particles)
--------------------------
The column order is read from each frame's ``ITEM: ATOMS`` header. LAMMPS names map to
contract names as: ``id type x y z vx vy vz omegax omegay omegaz diameter mass fx fy fz``
unchanged; ``c_<any>[1..6]`` -> ``sxx syy szz sxy sxz syz`` (LAMMPS order xx yy zz xy xz
yz); ``i_frozen`` -> ``frozen`` (bool, nonzero is frozen); without ``i_frozen``, ``frozen``
is ``type in frozen_types``; ``radius`` gives ``diameter = 2 radius`` when no diameter
column is present. ``id type x y z vx vy vz diameter mass`` are required; the other
contract columns, when absent, are written as NaN and listed under ``missing_columns`` in
the metadata. Columns outside the contract are dropped (listed under ``dropped_columns``).

Conventions
-----------
- Units: SI as written by LAMMPS ``units si``; nothing is rescaled.
- ``sxx .. syz`` are the raw ``compute stress/atom NULL virial`` values: pressure*volume
  (Pa m^3), S_ab = -W_ab, i.e. *tension positive* as LAMMPS writes it. The parser does not
  change signs, divide by a volume, or transpose: the Cauchy stress of a region of volume V
  is sigma_ab = sum_i S_ab,i / V (plus the kinetic part, which ``NULL virial`` excludes).
- ``fx fy fz`` are the total per-atom forces of the dump (gravity included).
- ``time`` is ``ITEM: TIME`` when present, else ``step * dt``.
- Contacts: see `granflow.contacts`.

Metadata: the parquet key-value key ``granflow`` holds JSON with ``box`` (first frame),
``boxes`` (per frame, only when the box changes), ``periodic``, ``boundary``, ``n_frames``,
``units``, ``gravity``, ``rho_p``, ``lammps_version`` and whatever ``metadata`` adds. On the
command line, ``--case`` (the record, granflow.caserecord) gives ``case``, ``flow``, ``dt``,
``gravity`` and ``rho_p``; ``--run`` (run.yaml) gives ``lammps_version``, the version of the
lmp that ran as its log header printed it (null without a run.yaml that records it).

Particle dumps are text (plain or .gz: dumps from any LAMMPS input) or LAMMPS binary (a
`dump custom` to a name ending in .bin, what the workflow writes): `granflow.bindump.is_binary`
chooses by the file's magic string and name. Both give the same parquet from the same
frames (tests/test_bindump.py: bit for bit against a `%.17g` text dump of the same run).

Speed (text): several frames' number blocks are joined into one ``read_csv`` call (``BATCH``
bytes) on a parse thread while this thread splits the next frames; output goes through
one ``pyarrow.parquet.ParquetWriter`` (row groups of a few frames), so memory stays within
a few batches and a chunk. ``CHUNK`` (read size), ``BATCH`` and ``ROWS_PER_GROUP`` are
read here at each call, so they can be changed on this module.

Errors: anything wrong with a dump raises :class:`DumpFormatError` (an ``InputError``) that
names the file, the frame index and its timestep, and what was wrong. Output is written
to a temporary name next to ``out_path`` and renamed only on success.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import time as _time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa

from granflow.io import bindump
from granflow.config.case import Case
from granflow.io.contacts import parse_contacts
from granflow.io.textdump import (CHUNK, DumpFormatError, Frame, Peekable, Then, batchable, iter_frames,
                           log, read_block, read_joined, truncated_last, where_frame)
from granflow.errors import GranflowError, InputError
from granflow.io.dumpcheck import check_particles, step_problem
from granflow.io.framecheck import FrameChecker, check_columns
from granflow.io.parquet import (FLOAT_COLUMNS, PARTICLE_SCHEMA, ROWS_PER_GROUP, AtomicParquet,
                                 base_meta, to_arrow, to_numpy)

__all__ = ["DumpFormatError", "parse_particles", "parse_contacts", "main", "expected_frames_of"]

REQUIRED = ("id", "type", "x", "y", "z", "vx", "vy", "vz", "diameter", "mass")
_DIRECT = {"id", "type"} | set(FLOAT_COLUMNS) - {"sxx", "syy", "szz", "sxy", "sxz", "syz"}
_STRESS = ("sxx", "syy", "szz", "sxy", "sxz", "syz")
_COMPUTE_RE = re.compile(r"^c_(\w+)\[([1-6])\]$")

BATCH = 1 << 22  # ~4 MiB of number lines (several frames) per read_csv call


# ---------------------------------------------------------------------------------------
# column plan and contract table


def _particle_plan(path, fr: Frame):
    """Map the frame's LAMMPS columns to contract columns; return (types, mapping)."""
    check_columns(path, fr)  # a name twice: refused by name, not a KeyError later
    mapping: dict[str, str] = {}  # contract name -> LAMMPS column
    stress_compute = None
    dropped = []
    for col in fr.columns:
        m = _COMPUTE_RE.match(col)
        if col in _DIRECT:
            mapping[col] = col
        elif m and (stress_compute is None or stress_compute == m.group(1)):
            stress_compute = m.group(1)
            mapping[_STRESS[int(m.group(2)) - 1]] = col
        elif col == "i_frozen":
            mapping["frozen"] = col
        elif col == "radius":
            mapping["__radius__"] = col
        else:
            dropped.append(col)
    if "diameter" not in mapping and "__radius__" in mapping:
        mapping["diameter"] = mapping["__radius__"]
    missing = [c for c in REQUIRED if c not in mapping]
    if missing:
        raise DumpFormatError(
            f"{where_frame(path, fr)}: required column(s) {', '.join(missing)} missing from "
            f"'ITEM: ATOMS {' '.join(fr.columns)}'")
    types = {}
    for col in fr.columns:
        if col == "id":
            types[col] = pa.int64()
        elif col == "type":
            types[col] = pa.int32()
        elif col == "i_frozen" or col.startswith("i_"):
            types[col] = pa.int64()
        else:
            types[col] = pa.float64()
    return types, mapping, dropped



def _frame_time(fr: Frame, dt) -> float:
    return fr.time if fr.time is not None else fr.step * dt


def _particle_table(tab: pa.Table, fr: Frame, mapping, frozen_types, dt) -> pa.Table:
    return _particles_of(tab, [fr], [tab.num_rows], mapping, frozen_types, dt)


def _particles_of(tab: pa.Table, frames: list[Frame], counts: list[int], mapping,
                  frozen_types, dt) -> pa.Table:
    """Contract table of the rows of `tab`: counts[k] rows of frames[k], in order."""
    n = tab.num_rows
    if len(frames) == 1:
        step = np.full(n, frames[0].step, dtype=np.int64)
        time = np.full(n, _frame_time(frames[0], dt), dtype=np.float64)
    else:
        step = np.repeat(np.array([fr.step for fr in frames], dtype=np.int64), counts)
        time = np.repeat(np.array([_frame_time(fr, dt) for fr in frames], dtype=np.float64),
                         counts)
    cols = [to_arrow(step), to_arrow(time)]
    nan = None
    for c in ("id", "type") + FLOAT_COLUMNS:
        src = mapping.get(c)
        if src is None:
            if nan is None:
                nan = to_arrow(np.full(n, np.nan))
            cols.append(nan)
        elif c == "diameter" and src == mapping.get("__radius__"):
            cols.append(to_arrow(to_numpy(tab.column(src)) * 2.0))
        else:
            cols.append(tab.column(src))
    if "frozen" in mapping:
        cols.append(to_arrow(to_numpy(tab.column(mapping["frozen"])) != 0))
    else:
        types = to_numpy(tab.column(mapping["type"]))
        cols.append(to_arrow(np.isin(types, np.asarray(frozen_types, dtype=np.int64))))
    return pa.Table.from_arrays(cols, schema=PARTICLE_SCHEMA)


def _check_frames(checker: FrameChecker, ptab: pa.Table, frames: list[Frame],
                  counts: list[int]) -> None:
    checker.check(frames, counts, *(to_numpy(ptab.column(c)) for c in ("x", "y", "z", "diameter")))


# ---------------------------------------------------------------------------------------
# particles

def parse_particles(dump_path, out_path, *, metadata: dict | None = None, frozen_types=(),
                    dt: float | None = None, allow_truncated: bool = False,
                    required: tuple[str, ...] = (), expected_frames: int | None = None,
                    expected_why: str = "", why_required: str = "") -> dict:
    """Convert a LAMMPS `dump custom` file (text, plain or .gz, or binary) to particles.parquet.

    Refuses (DumpFormatError naming file, frame, line and column) non-finite values,
    non-positive diameters or masses, an atom id twice in a frame, timesteps that repeat
    or decrease, a missing contract column named in `required` (e.g. the stress columns
    the virial method needs; `why_required` says why), and, when `expected_frames` is
    given (the case's, see `expected_frames_of`), a frame count other than it.

    Returns a summary ``{"n_frames", "n_rows", "bytes", "seconds", "dropped_frames"}``
    (``bytes``: size of the dump file as stored).
    """
    path = Path(dump_path)
    t0 = _time.perf_counter()
    binary = bindump.is_binary(path)
    frames = Peekable(bindump.iter_frames(path) if binary
                      else iter_frames(path, "ATOMS", chunk=CHUNK))
    out = AtomicParquet(out_path, PARTICLE_SCHEMA, rows_per_group=ROWS_PER_GROUP)
    consistent = FrameChecker(path)  # box against positions, atom count, fixed bounds
    n_frames = n_rows = dropped = 0
    first: Frame | None = None
    boxes = []
    types = mapping = None
    batch: list[Frame] = []  # frames collected for one read_csv call (same plan)
    batch_bytes = 0
    # batches handed to the parse thread, oldest first: the next batch is parsed there
    # while this thread splits frames and writes; at most two in flight
    inflight: list[tuple[list[Frame], Future | None]] = []
    parser = ThreadPoolExecutor(1, thread_name_prefix="granflow-parse")

    def written(fr: Frame, rows: int):
        nonlocal n_frames, n_rows, first
        if first is None:
            first = fr
        boxes.append(fr.box)
        n_frames += 1
        n_rows += rows

    def one(fr: Frame, nxt) -> bool:
        """Parse, check and write one frame on its own; False: stop (frame dropped)."""
        nonlocal dropped
        tab = bindump.table(path, fr, types) if binary \
            else read_block(path, fr, fr.columns, types)
        if tab.num_rows < fr.n:
            truncated_last(path, fr, tab.num_rows, nxt, allow_truncated)
            dropped += 1
            return False
        ptab = _particle_table(tab, fr, mapping, frozen_types, dt)
        check_particles(path, ptab, [fr], [tab.num_rows], mapping)
        _check_frames(consistent, ptab, [fr], [tab.num_rows])
        out.write(ptab)
        written(fr, tab.num_rows)
        return True

    def finish(todo: list[Frame], fut: Future | None, nxt) -> bool:
        """Write a parsed batch; `nxt` tells what follows it. False: stop."""
        tab = fut.result() if fut is not None else None
        if tab is None:  # frame by frame, exactly as strict (and worded) as ever
            for k, fr in enumerate(todo):
                if not one(fr, Then(todo[k + 1]) if k + 1 < len(todo) else nxt):
                    return False
            return True
        counts = [fr.n for fr in todo]
        ptab = _particles_of(tab, todo, counts, mapping, frozen_types, dt)
        check_particles(path, ptab, todo, counts, mapping)
        _check_frames(consistent, ptab, todo, counts)
        off = 0
        for fr, n in zip(todo, counts):
            out.write(ptab.slice(off, n))  # zero-copy; row groups stay frame-aligned
            written(fr, n)
            off += n
        return True

    def submit():
        """Hand the collected batch to the parse thread; finish the one before it."""
        nonlocal batch, batch_bytes
        todo, batch, batch_bytes = batch, [], 0
        fut = parser.submit(bindump.joined_table if binary else read_joined, todo,
                            todo[0].columns, types) if len(todo) > 1 else None
        inflight.append((todo, fut))
        if len(inflight) > 1:
            prev, pfut = inflight.pop(0)
            finish(prev, pfut, Then(todo[0]))  # a frame follows: raises, never stops

    def drain(nxt) -> bool:
        """Finish all collected and in-flight frames in order; `nxt`: what follows."""
        if batch:
            submit()
        while inflight:
            todo, fut = inflight.pop(0)
            if not finish(todo, fut, Then(inflight[0][0][0]) if inflight else nxt):
                return False
        return True

    try:
        missing: set[str] = set()
        dropped_cols: set[str] = set()
        plan_key = None
        stop = False
        last_step = None
        for fr in frames:
            # anything but a batchable frame first finishes the frames before it, so that
            # errors come in file order, as frame-by-frame parsing gives them
            if not fr.complete:
                drain(Then(fr))
                truncated_last(path, fr, None, frames, allow_truncated)
                dropped += 1
                stop = True
                break
            bad_step = step_problem(path, fr, last_step)
            if bad_step:
                drain(Then(fr))
                raise DumpFormatError(bad_step)
            last_step = fr.step
            if fr.time is None and dt is None:
                drain(Then(fr))
                raise DumpFormatError(
                    f"{where_frame(path, fr)}: no 'ITEM: TIME' in the frame and no dt given: "
                    "write the dump with 'dump_modify ... time yes' or pass dt (--dt)")
            if tuple(fr.columns) != plan_key:
                drain(Then(fr))
                types, mapping, dcols = _particle_plan(path, fr)
                need = [c for c in required if c not in mapping]
                if need:
                    raise DumpFormatError(
                        f"{where_frame(path, fr)}: column(s) {', '.join(need)} missing from "
                        f"'ITEM: ATOMS {' '.join(fr.columns)}'"
                        + (f": {why_required}" if why_required else ""))
                plan_key = tuple(fr.columns)
                dropped_cols.update(dcols)
                missing.update(c for c in FLOAT_COLUMNS if c not in mapping)
            if binary or batchable(fr):  # a binary frame here is whole (rows = natoms)
                batch.append(fr)
                batch_bytes += fr.nbytes if binary else len(fr.data)
                if batch_bytes >= BATCH:
                    submit()
                continue
            drain(Then(fr))
            if not one(fr, frames):
                stop = True
                break
        if not stop:
            drain(frames)
        if first is None:
            raise DumpFormatError(f"{path}: no complete frame in the dump")
        if expected_frames is not None and n_frames != expected_frames:
            msg = f"{path}: {n_frames} complete frames, the case expects {expected_frames}" \
                  + (f" ({expected_why})" if expected_why else "")
            if not (dropped and allow_truncated and n_frames < expected_frames):
                raise DumpFormatError(msg)
            log.warning("%s (truncated dump accepted with allow_truncated)", msg)
        meta = base_meta(first, metadata)
        if any(b != boxes[0] for b in boxes):
            meta["boxes"] = boxes
        meta["n_frames"] = n_frames
        meta["missing_columns"] = sorted(missing)
        meta["dropped_columns"] = sorted(dropped_cols)
        meta["source"] = str(path)
        out.commit(meta)
    except BaseException:
        out.abort()
        raise
    finally:
        parser.shutdown(cancel_futures=True)
        frames.close()  # stop the read-ahead thread and close the file now
    secs = _time.perf_counter() - t0
    return {"n_frames": n_frames, "n_rows": n_rows, "bytes": path.stat().st_size,
            "seconds": secs, "dropped_frames": dropped}


# ---------------------------------------------------------------------------------------
# command line

def _case_metadata(case_path, run_path=None) -> tuple[dict, Case]:
    """The parquet metadata a case repeats (from its record, granflow.caserecord) and the
    record; `lammps_version` from run.yaml (granflow simulate: the lmp that ran), null
    without one or when the run.yaml predates the key."""
    case = Case.from_yaml(case_path)
    meta = {
        "gravity": case.derived.get("gravity"),
        "rho_p": case.parameters.get("rho_p"),
        "lammps_version": lammps_version_of(run_path) if run_path else None,
        "case": case.name,
        "flow": case.flow,
        "dt": case.derived.get("dt"),
    }
    return meta, case


def lammps_version_of(run_path) -> str | None:
    """run.yaml's `lammps_version` (None when it has none)."""
    import yaml

    try:
        doc = yaml.safe_load(Path(run_path).read_text())
    except OSError as exc:
        raise InputError(f"--run {run_path}: cannot read it ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"--run {run_path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"--run {run_path}: not a run.yaml (a mapping)")
    v = doc.get("lammps_version")
    return None if v is None else str(v)


def expected_frames_of(case: Case) -> tuple[int | None, str]:
    """Frames a case's particle dump holds: n_snapshots, plus one when the sampling run
    starts on a multiple of sample_every (LAMMPS then also dumps its first step)."""
    n = case.parameters.get("n_snapshots")
    if n is None:
        return None, ""
    steps, every = case.derived.get("steps") or {}, case.derived.get("sample_every")
    if every and "prepare" in steps and "steady" in steps:
        start = int(steps["prepare"]) + int(steps["steady"])
        if start % int(every) == 0:
            return int(n) + 1, f"n_snapshots {n} + the frame at the sampling start, step {start}"
        return int(n), f"n_snapshots {n}"
    return int(n), f"n_snapshots {n}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="granflow parse",
        description="LAMMPS dump(s) -> particles.parquet (and contacts.parquet)")
    ap.add_argument("dump", help="particle dump (dump custom: text, plain or .gz, or "
                                 "binary, a name ending in .bin)")
    ap.add_argument("-o", "--out", required=True, help="particles.parquet to write")
    ap.add_argument("--contacts", help="contact dump (dump local)")
    ap.add_argument("--contacts-out", help="contacts.parquet to write (with --contacts)")
    ap.add_argument("--case", help="case.yaml: gravity, rho_p, dt, frozen_types; its frames "
                                   "are counted against n_snapshots, and its stress method's "
                                   "columns are required")
    ap.add_argument("--run", help="run.yaml of the run (granflow simulate): its "
                                  "lammps_version goes into the metadata")
    ap.add_argument("--frozen-types", help="comma-separated atom types that are frozen "
                                           "(used when the dump has no i_frozen column)")
    ap.add_argument("--dt", type=float, help="time step (s), when the dump has no ITEM: TIME")
    ap.add_argument("--stress", choices=["virial", "contact"],
                    help="the stress method the parquet is for: virial requires the six "
                         "stress/atom columns (default: the case's, else no requirement)")
    ap.add_argument("--allow-truncated", action="store_true",
                    help="drop a truncated last frame (with a warning) instead of failing")
    args = ap.parse_args(argv)
    if args.contacts and not args.contacts_out:
        ap.error("--contacts needs --contacts-out")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        meta, dt, frozen, case = {}, None, [], None
        if args.case:
            meta, case = _case_metadata(args.case, args.run)
            dt, frozen = case.derived.get("dt"), list(case.derived.get("frozen_types") or [])
        elif args.run:
            meta["lammps_version"] = lammps_version_of(args.run)
        if args.dt is not None:
            dt = args.dt
        if args.frozen_types:
            try:
                frozen = [int(t) for t in args.frozen_types.split(",") if t.strip()]
            except ValueError:
                raise InputError(f"--frozen-types {args.frozen_types!r}: expected integers "
                                 "like 3,4") from None
        stress = args.stress or (case.coarse_grain.get("stress") if case else None)
        required = _STRESS if stress == "virial" else ()
        expected, why = expected_frames_of(case) if case else (None, "")
        s = parse_particles(args.dump, args.out, metadata=meta, frozen_types=frozen, dt=dt,
                            allow_truncated=args.allow_truncated, required=required,
                            expected_frames=expected, expected_why=why,
                            why_required="the virial stress method needs the six "
                                         "stress/atom columns (c_ID[1] .. c_ID[6])")
        print(f"{args.dump}: {s['n_frames']} frames, {s['n_rows']} rows, "
              f"{s['bytes'] / 1e6 / max(s['seconds'], 1e-9):.0f} MB/s -> {args.out}")
        if args.contacts:
            c = parse_contacts(args.contacts, args.contacts_out, particles_path=args.out,
                               metadata=meta, allow_truncated=args.allow_truncated)
            print(f"{args.contacts}: {c['n_frames']} frames, {c['n_rows']} contacts "
                  f"({c['duplicates']} duplicates, {c['zero_force']} zero-force dropped), "
                  f"{c['bytes'] / 1e6 / max(c['seconds'], 1e-9):.0f} MB/s -> "
                  f"{args.contacts_out}")
    except GranflowError as exc:  # bad input (2); a full disk (1, granflow.atomic)
        print(f"granflow parse: {exc}", file=sys.stderr)
        return exc.exit_code
    except FileNotFoundError as exc:
        print(f"granflow parse: {exc.filename}: no such file", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
