"""LAMMPS dumps -> parquet (`particles.parquet`, `contacts.parquet`): the parse stage.

One concept: read the dumps a granflow case writes (docs/outputs.md) and write the
parquet files of the data contract (docs/outputs.md). The pieces live
beside it: `granflow.io.textdump` (frames of a text dump: splitting, headers, number blocks,
truncation, diagnosis), `granflow.io.bindump` (frames of a binary dump, the workflow's
particles.bin), `granflow.io.dumpcheck` (the value checks), `granflow.io.parquet`
(schemas, the atomic writer, metadata) and `granflow.io.contacts` (the pair-force dump).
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
- Contacts: see `granflow.io.contacts`.

Metadata: the parquet key-value key ``granflow`` holds JSON with ``box`` (first frame),
``boxes`` (per frame, only when the box changes), ``periodic``, ``boundary``, ``n_frames``,
``units``, ``gravity``, ``rho_p``, ``lammps_version`` and whatever ``metadata`` adds. On the
command line, ``--case`` (the record, granflow.config.case) gives ``case``, ``flow``, ``dt``,
``gravity`` and ``rho_p``; ``--run`` (run.yaml) gives ``lammps_version``, the version of the
lmp that ran as its log header printed it (null without a run.yaml that records it).

Particle dumps are text (plain or .gz: dumps from any LAMMPS input) or LAMMPS binary (a
`dump custom` to a name ending in .bin, what the workflow writes): `granflow.io.bindump.is_binary`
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

import re
import time as _time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa

from granflow.config.case import Case
from granflow.errors import InputError
from granflow.io import bindump
from granflow.io.contacts import parse_contacts
from granflow.io.dumpcheck import check_particles, step_problem
from granflow.io.framecheck import FrameChecker, check_columns
from granflow.io.parquet import (
    FLOAT_COLUMNS,
    PARTICLE_SCHEMA,
    ROWS_PER_GROUP,
    AtomicParquet,
    base_meta,
    to_arrow,
    to_numpy,
)
from granflow.io.textdump import (
    CHUNK,
    DumpFormatError,
    Frame,
    Peekable,
    Then,
    batchable,
    iter_frames,
    log,
    read_block,
    read_joined,
    truncated_last,
    where_frame,
)

__all__ = ["DumpFormatError", "parse_particles", "parse_contacts", "expected_frames_of"]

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
    st = _ParticleStream(path, out, binary, frozen_types=frozen_types, dt=dt, allow_truncated=allow_truncated)
    try:
        if not _read_frames(st, frames, dt=dt, allow_truncated=allow_truncated, required=required,
                            why_required=why_required):
            st.drain(frames)
        _commit(st, metadata, expected_frames=expected_frames, expected_why=expected_why,
                allow_truncated=allow_truncated)
    except BaseException:
        out.abort()
        raise
    finally:
        st.parser.shutdown(cancel_futures=True)
        frames.close()  # stop the read-ahead thread and close the file now
    secs = _time.perf_counter() - t0
    return {"n_frames": st.n_frames, "n_rows": st.n_rows, "bytes": path.stat().st_size,
            "seconds": secs, "dropped_frames": st.dropped}


# The stages of parse_particles: the scan over the frames (_read_frames: the checks of each
# frame's header, the column plan, batching), the per-batch work (_ParticleStream: parse on
# the parse thread, check, write), the finish (_commit: the frame count and the metadata).


class _ParticleStream:
    """The frames of one dump on their way to particles.parquet: the column plan, the batch
    being collected (frames for one read_csv call, same plan), the batches handed to the
    parse thread (oldest first: the next batch is parsed there while this thread splits
    frames and writes; at most two in flight), and what has been written."""

    def __init__(self, path: Path, out, binary: bool, *, frozen_types, dt, allow_truncated: bool):
        self.path, self.out, self.binary = path, out, binary
        self.frozen_types, self.dt, self.allow_truncated = frozen_types, dt, allow_truncated
        self.n_frames = self.n_rows = self.dropped = 0
        self.first: Frame | None = None
        self.boxes: list = []
        self.types = self.mapping = None
        self.missing: set[str] = set()  # contract columns no plan had
        self.dropped_cols: set[str] = set()  # dump columns outside the contract
        self.batch: list[Frame] = []
        self.batch_bytes = 0
        self.inflight: list[tuple[list[Frame], Future | None]] = []
        self.parser = ThreadPoolExecutor(1, thread_name_prefix="granflow-parse")
        self.consistent = FrameChecker(path)  # box against positions, atom count, fixed bounds

    def written(self, fr: Frame, rows: int):
        if self.first is None:
            self.first = fr
        self.boxes.append(fr.box)
        self.n_frames += 1
        self.n_rows += rows

    def one(self, fr: Frame, nxt) -> bool:
        """Parse, check and write one frame on its own; False: stop (frame dropped)."""
        path = self.path
        tab = bindump.table(path, fr, self.types) if self.binary \
            else read_block(path, fr, fr.columns, self.types)
        if tab.num_rows < fr.n:
            truncated_last(path, fr, tab.num_rows, nxt, self.allow_truncated)
            self.dropped += 1
            return False
        ptab = _particle_table(tab, fr, self.mapping, self.frozen_types, self.dt)
        check_particles(path, ptab, [fr], [tab.num_rows], self.mapping)
        _check_frames(self.consistent, ptab, [fr], [tab.num_rows])
        self.out.write(ptab)
        self.written(fr, tab.num_rows)
        return True

    def finish(self, todo: list[Frame], fut: Future | None, nxt) -> bool:
        """Write a parsed batch; `nxt` tells what follows it. False: stop."""
        tab = fut.result() if fut is not None else None
        if tab is None:  # frame by frame, exactly as strict (and worded) as ever
            for k, fr in enumerate(todo):
                if not self.one(fr, Then(todo[k + 1]) if k + 1 < len(todo) else nxt):
                    return False
            return True
        counts = [fr.n for fr in todo]
        ptab = _particles_of(tab, todo, counts, self.mapping, self.frozen_types, self.dt)
        check_particles(self.path, ptab, todo, counts, self.mapping)
        _check_frames(self.consistent, ptab, todo, counts)
        off = 0
        for fr, n in zip(todo, counts):
            self.out.write(ptab.slice(off, n))  # zero-copy; row groups stay frame-aligned
            self.written(fr, n)
            off += n
        return True

    def add(self, fr: Frame):
        """Collect a batchable frame; a full batch goes to the parse thread."""
        self.batch.append(fr)
        self.batch_bytes += fr.nbytes if self.binary else len(fr.data)
        if self.batch_bytes >= BATCH:
            self.submit()

    def submit(self):
        """Hand the collected batch to the parse thread; finish the one before it."""
        todo, self.batch, self.batch_bytes = self.batch, [], 0
        fut = self.parser.submit(bindump.joined_table if self.binary else read_joined, todo,
                                 todo[0].columns, self.types) if len(todo) > 1 else None
        self.inflight.append((todo, fut))
        if len(self.inflight) > 1:
            prev, pfut = self.inflight.pop(0)
            self.finish(prev, pfut, Then(todo[0]))  # a frame follows: raises, never stops

    def drain(self, nxt) -> bool:
        """Finish all collected and in-flight frames in order; `nxt`: what follows."""
        if self.batch:
            self.submit()
        while self.inflight:
            todo, fut = self.inflight.pop(0)
            if not self.finish(todo, fut, Then(self.inflight[0][0][0]) if self.inflight else nxt):
                return False
        return True


def _read_frames(st: _ParticleStream, frames, *, dt, allow_truncated: bool, required, why_required: str) -> bool:
    """Every frame in file order: its step, time and columns checked, its column plan made
    (whenever the columns change), then batched or parsed on its own. True: stopped at a
    dropped frame (truncated), so there is nothing left to drain."""
    path = st.path
    plan_key = None
    last_step = None
    for fr in frames:
        # anything but a batchable frame first finishes the frames before it, so that
        # errors come in file order, as frame-by-frame parsing gives them
        if not fr.complete:
            st.drain(Then(fr))
            truncated_last(path, fr, None, frames, allow_truncated)
            st.dropped += 1
            return True
        bad_step = step_problem(path, fr, last_step)
        if bad_step:
            st.drain(Then(fr))
            raise DumpFormatError(bad_step)
        last_step = fr.step
        if fr.time is None and dt is None:
            st.drain(Then(fr))
            raise DumpFormatError(
                f"{where_frame(path, fr)}: no 'ITEM: TIME' in the frame and no dt given: "
                "write the dump with 'dump_modify ... time yes' or pass dt (--dt)")
        if tuple(fr.columns) != plan_key:
            st.drain(Then(fr))
            st.types, st.mapping, dcols = _particle_plan(path, fr)
            need = [c for c in required if c not in st.mapping]
            if need:
                raise DumpFormatError(
                    f"{where_frame(path, fr)}: column(s) {', '.join(need)} missing from "
                    f"'ITEM: ATOMS {' '.join(fr.columns)}'"
                    + (f": {why_required}" if why_required else ""))
            plan_key = tuple(fr.columns)
            st.dropped_cols.update(dcols)
            st.missing.update(c for c in FLOAT_COLUMNS if c not in st.mapping)
        if st.binary or batchable(fr):  # a binary frame here is whole (rows = natoms)
            st.add(fr)
            continue
        st.drain(Then(fr))
        if not st.one(fr, frames):
            return True
    return False


def _commit(st: _ParticleStream, metadata: dict | None, *, expected_frames: int | None, expected_why: str,
            allow_truncated: bool) -> None:
    """The frame count against the case's, the file's metadata, the atomic commit."""
    path = st.path
    if st.first is None:
        raise DumpFormatError(f"{path}: no complete frame in the dump")
    if expected_frames is not None and st.n_frames != expected_frames:
        msg = f"{path}: {st.n_frames} complete frames, the case expects {expected_frames}" \
              + (f" ({expected_why})" if expected_why else "")
        if not (st.dropped and allow_truncated and st.n_frames < expected_frames):
            raise DumpFormatError(msg)
        log.warning("%s (truncated dump accepted with allow_truncated)", msg)
    meta = base_meta(st.first, metadata)
    if any(b != st.boxes[0] for b in st.boxes):
        meta["boxes"] = st.boxes
    meta["n_frames"] = st.n_frames
    meta["missing_columns"] = sorted(st.missing)
    meta["dropped_columns"] = sorted(st.dropped_cols)
    meta["source"] = str(path)
    st.out.commit(meta)


# ---------------------------------------------------------------------------------------
# command line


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
