"""Ground floor for LAMMPS: which `lmp` and `mpirun`, their command line and environment,
launching and watching a run, and why a run failed.

Imports nothing from granflow but `errors` and `atomic`; flow runs (granflow.lammps.simulate), the integration
check (granflow.lammps.collision) and the tests use it.

Binaries: `lmp` and `mpirun` are found, in this order, from an explicit argument (the
`--lmp` option of `granflow simulate`), the environment variables GRANFLOW_LMP and
GRANFLOW_MPIRUN (a site module's binaries, e.g.
`module load lammps; export GRANFLOW_LMP=$(command -v lmp)`), then PATH. A named binary
that does not exist, or an `lmp` whose `lmp -h` lists no `gran/hooke/history` pair style
(LAMMPS without the GRANULAR package), is refused with one line naming it.

    lmp -in in.lmp -log log.lammps -screen none                    (ranks == 1)
    mpirun -np N [--allow-run-as-root] [--oversubscribe] lmp ...   (ranks > 1)
"""

from __future__ import annotations

import functools
import gzip
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from granflow.atomic import atomic_path
from granflow.errors import RunError

LMP_VAR = "GRANFLOW_LMP"
MPIRUN_VAR = "GRANFLOW_MPIRUN"
REQUIRED_PAIR_STYLES = ("gran/hooke/history",)
POLL_S = 0.5  # how often a running lmp's log is read


class LammpsError(RunError):
    """lmp could not be found or started, or a run of it failed; str() is the one-line
    cause (followed, for a failed run, by the tail of its log)."""


def _find(name: str, explicit: str | None, var: str) -> str:
    """Absolute path of a binary: `explicit`, else $var, else `name` on PATH."""
    given, source = explicit, "argument"
    if not given and os.environ.get(var):
        given, source = os.environ[var], var
    if given:
        path = shutil.which(given)
        if path is None:
            where = f"{var}={given}" if source == var else given
            raise LammpsError(f"{name} not found: {where} is not an executable")
        return path
    path = shutil.which(name)
    if path is None:
        raise LammpsError(f"{name} not found on PATH: install it (`make` installs Debian's "
                          f"lammps and openmpi-bin as root) or name one with {var}")
    return path


def find_lmp(lmp: str | None = None) -> str:
    """The `lmp` to run: `lmp`, else $GRANFLOW_LMP, else `lmp` on PATH."""
    return _find("lmp", lmp, LMP_VAR)


def find_mpirun(mpirun: str | None = None) -> str:
    """The `mpirun` to launch several ranks: `mpirun`, else $GRANFLOW_MPIRUN, else PATH."""
    return _find("mpirun", mpirun, MPIRUN_VAR)


def command(ranks: int, input_name: str = "in.lmp", log_name: str = "log.lammps",
            lmp: str | None = None, mpirun: str | None = None) -> list[str]:
    """The command line that runs `input_name` on `ranks` MPI ranks."""
    cmd = [find_lmp(lmp), "-in", input_name, "-log", log_name, "-screen", "none"]
    if ranks > 1:
        launcher = [find_mpirun(mpirun), "-np", str(ranks)]
        if os.geteuid() == 0:
            launcher.append("--allow-run-as-root")
        if os.environ.get("GRANFLOW_MPI_OVERSUBSCRIBE", "1") == "1":
            launcher.append("--oversubscribe")
        if os.environ.get("SLURM_JOB_ID") and not os.environ.get("SLURM_NODELIST"):
            # inside a job of snakemake's SLURM executor, which strips SLURM_* but the job id:
            # Open MPI's slurm components would look for a node list and abort
            launcher += ["--mca", "ras", "^slurm", "--mca", "plm", "^slurm"]
        cmd = launcher + cmd
    return cmd


def environment() -> dict[str, str]:
    """Environment of an lmp process: one thread per MPI rank (no OPENMP package), and
    PMIx's native security unless the caller chose one: Debian's Open MPI otherwise tries
    munge first, which costs 2.3 s per lmp start wherever a munge socket exists without a
    daemon (measured: 2.66 s -> 0.39 s for an empty input)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env.setdefault("PMIX_MCA_psec", "native")
    return env


def parse_styles(help_text: str) -> dict[str, set[str]]:
    """Style lists of `lmp -h` ("* Pair styles:" ...) as {"pair": {...}, "fix": {...}, ...}."""
    out: dict[str, set[str]] = {}
    current = None
    for line in help_text.splitlines():
        m = re.match(r"^\* (\w[\w ]*?) styles:?\s*$", line)
        if m:
            current = m.group(1).lower().split()[0]
            out[current] = set()
        elif line.startswith("*") or line.startswith("---"):
            current = None
        elif current is not None:
            out[current].update(line.split())
    return out


@functools.lru_cache(maxsize=None)
def _styles(path: str, mtime: float) -> dict[str, set[str]]:
    try:
        proc = subprocess.run([path, "-h"], capture_output=True, text=True, env=environment(),
                              timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise LammpsError(f"lmp {path} could not be started with -h: {exc}") from None
    styles = parse_styles(proc.stdout)
    if not styles.get("pair"):
        said = " ".join((proc.stderr.strip() or proc.stdout.strip()).splitlines()[-3:])[:300]
        raise LammpsError(f"`{path} -h` lists no pair styles (exit status {proc.returncode}"
                          + (f": {said}" if said else "") + "): is it LAMMPS?")
    return styles


def require_styles(lmp: str | None = None, pair: tuple[str, ...] = REQUIRED_PAIR_STYLES) -> str:
    """Path of the `lmp` to run, refused unless its `lmp -h` lists every pair style needed."""
    path = find_lmp(lmp)
    styles = _styles(path, os.stat(path).st_mtime)
    missing = [s for s in pair if s not in styles.get("pair", set())]
    if missing:
        env = os.environ.get(LMP_VAR)
        named = f" ({LMP_VAR})" if env and shutil.which(env) == path else ""
        raise LammpsError(f"lmp {path}{named} lacks pair style {', '.join(missing)} "
                          f"(not listed by `{path} -h`): use a LAMMPS built with the "
                          f"GRANULAR package")
    return path


def failure_cause(log_text: str, returncode: int, halts: dict[str, str] | None = None,
                  done_marker: str = "GRANFLOW-DONE") -> str | None:
    """The first reason a run failed, from its log and exit status (None: no failure).

    In order: a `GRANFLOW-ERROR ...` line the input printed; the first `ERROR` line, where
    a `fix halt` whose id is a key of `halts` is described by its value; a non-zero exit;
    a log without `done_marker` (the input stopped early).
    """
    m = re.search(r"^GRANFLOW-ERROR (.*)$", log_text, re.M)
    if m:
        return m.group(1).strip()
    m = re.search(r"^ERROR.*$", log_text, re.M)
    if m:
        text = m.group(0).strip()
        for fix_id, meaning in (halts or {}).items():
            if re.search(rf"\bhalt\b.*\b{re.escape(fix_id)}\b", text, re.I):
                return f"{meaning}: {text}"
        return text
    if returncode != 0:
        return f"lmp exited with status {returncode} without an ERROR line"
    if done_marker not in log_text:
        return f"lmp stopped before the end of the input (no {done_marker})"
    return None


_VERSION_RE = re.compile(r"^LAMMPS \((.+)\)\s*$", re.M)


def version(log_text: str) -> str | None:
    """The version the log's lmp printed first, `LAMMPS (29 Sep 2021 - Update 2)` ->
    "29 Sep 2021 - Update 2"; None when the log has no such header line."""
    m = _VERSION_RE.search(log_text)
    return m.group(1).strip() if m else None


def log_tail(log_text: str, n: int = 25) -> str:
    return "\n".join(log_text.strip().splitlines()[-n:])


def launch(cmd: list[str], cwd: str | Path, log: str | Path,
           watch: Callable[[str], None] | None = None) -> tuple[int, str, str, float]:
    """Run `cmd` in `cwd`; while it runs, call `watch(log text so far)` every POLL_S.

    Returns (exit status, final log text, stderr, wall seconds). The log text is that of
    `log` (relative to `cwd`), or stdout + stderr when lmp wrote none. An exception in the
    caller (Ctrl-C) kills the child before it propagates.
    """
    cwd = Path(cwd)
    log_path = cwd / log
    t0 = time.perf_counter()
    with open(cwd / ".lmp.stdout", "w+") as out, open(cwd / ".lmp.stderr", "w+") as err:
        try:
            proc = subprocess.Popen(cmd, cwd=cwd, stdout=out, stderr=err, env=environment())
        except OSError as exc:
            raise LammpsError(f"could not start {cmd[0]}: {exc}") from None
        try:
            while True:
                try:
                    rc = proc.wait(timeout=POLL_S if watch else None)
                    break
                except subprocess.TimeoutExpired:
                    if watch and log_path.exists():
                        watch(log_path.read_text(errors="replace"))
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    for name in (".lmp.stdout", ".lmp.stderr"):
        (cwd / name).unlink(missing_ok=True)
    log_text = log_path.read_text(errors="replace") if log_path.exists() else stdout + stderr
    return rc, log_text, stderr, wall


# ---- restart files and dump frames of a run in segments (granflow.lammps.simulate resumes)
_RESTART_RE = re.compile(r"^restart\.(\d+)$")


def restart_files(folder: str | Path) -> list[tuple[int, Path]]:
    """(timestep, path) of the `restart.<step>` files in `folder`, oldest first."""
    out = []
    for path in Path(folder).glob("restart.*"):
        m = _RESTART_RE.match(path.name)
        if m:
            out.append((int(m.group(1)), path))
    return sorted(out)


def prune_restarts(folder: str | Path, keep: int = 2) -> None:
    """Remove all but the `keep` newest restart files (the newest may be half-written)."""
    for _, path in restart_files(folder)[:-keep]:
        path.unlink(missing_ok=True)


def _open_text(path: Path, mode: str):
    if path.suffix == ".gz":
        return gzip.open(path, mode + "t")
    return open(path, mode)


def _lines(fh):
    """Lines of a text or gzip file; a gzip cut by a kill ends where its data ends."""
    try:
        yield from fh
    except EOFError:
        return


def copy_frames(src: str | Path, out, before: int | None, time_offset: float = 0.0) -> int:
    """Write the frames of dump `src` whose timestep is below `before` (all: None) to the
    open text file `out`; return how many. A frame is everything from one `ITEM: TIMESTEP`
    (or the `ITEM: TIME` line before it) to the next; a half-written last frame of a
    killed run always lies at or after `before`, since restart files follow the dumps.
    `time_offset` (s) is added to each `ITEM: TIME` value: LAMMPS counts a run continued
    by `read_restart` from time 0 at the restart's step (29Sep2021 does not restore it)."""
    n, keep, pending = 0, True, []
    with _open_text(Path(src), "r") as fh:
        lines = _lines(fh)
        for line in lines:
            if line.startswith("ITEM: TIME") and not line.startswith("ITEM: TIMESTEP"):
                value = next(lines, "")
                if time_offset:
                    try:
                        value = repr(float(value) + time_offset) + "\n"
                    except ValueError:
                        break  # cut inside the header
                pending = [line, value]
                continue
            if line.startswith("ITEM: TIMESTEP"):
                step_line = next(lines, "")
                try:
                    step = int(step_line.split()[0])
                except (ValueError, IndexError):
                    break  # cut inside the header: the killed end of the file
                keep = before is None or step < before
                if keep:
                    out.writelines(pending + [line, step_line])
                    n += 1
                pending = []
                continue
            if keep:
                out.write(line)
    return n


def merge_dumps(parts: list[tuple[Path, int | None, float]], target: str | Path,
                binary: Callable | None = None) -> int:
    """Join the dumps of a run's segments into `target` (atomically): from each part
    [(path, first timestep of the next segment or None, time offset s)] its frames before
    that step, with the offset added to their times: text dumps (plain or .gz) frame by
    frame with `copy_frames`, binary ones with `binary` (granflow.io.bindump.copy_frames,
    same arguments, written to a file opened "wb").
    One whole part is hard-linked, not copied. The parts are left as they are (a kill
    while joining loses nothing). Returns the number of frames (-1 when linked)."""
    target = Path(target)
    if len(parts) == 1 and parts[0][1] is None and not parts[0][2]:
        with atomic_path(target) as tmp:
            tmp.unlink()
            try:
                os.link(parts[0][0], tmp)
            except OSError:  # a filesystem without hard links
                shutil.copyfile(parts[0][0], tmp)
        return -1
    n = 0
    with atomic_path(target) as tmp:
        with (open(tmp, "wb") if binary else _open_text(tmp, "w")) as out:
            for path, before, offset in parts:
                if path.exists():
                    n += (binary or copy_frames)(path, out, before, offset)
    return n


class Watcher:
    """Progress of a running lmp from its log (thermo rows are flushed): phase, step of
    the last thermo row and the time left at the rate of this run. On a terminal one
    line is rewritten in place; elsewhere (a Snakemake log) one line per phase."""

    def __init__(self, label: str, total_steps: int, stream=None, tty: bool | None = None):
        self.label, self.total = label, max(1, int(total_steps))
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.phase, self.step, self.first = None, None, None
        self.t0 = time.monotonic()
        self.lines = 0

    @staticmethod
    def read(log_text: str) -> tuple[str | None, int | None]:
        """(current phase, step of the last thermo row) from a partial log."""
        phases = re.findall(r"^GRANFLOW-PHASE (\w+)", log_text, re.M)
        rows = re.findall(r"^\s*(\d+)\s+[-+0-9.eE]+\s+\d+\s", log_text[-20000:], re.M)
        return (phases[-1] if phases else None), (int(rows[-1]) if rows else None)

    def __call__(self, log_text: str) -> None:
        phase, step = self.read(log_text)
        if step is None:
            return
        if self.first is None:
            self.first, self.t0 = step, time.monotonic()
        rate = (step - self.first) / max(time.monotonic() - self.t0, 1e-9)
        left = f"{(self.total - step) / rate:.0f} s left" if rate > 0 else "time left unknown"
        text = (f"{self.label}: phase {phase or '?'}, step {step}/{self.total} "
                f"({100.0 * step / self.total:.0f} %), {left}")
        if self.tty:
            self.stream.write("\r" + text.ljust(78))
            self.stream.flush()
        elif phase != self.phase:
            self.stream.write(text + "\n")
            self.stream.flush()
            self.lines += 1
        self.phase, self.step = phase, step

    def close(self) -> None:
        if self.tty and self.step is not None:
            self.stream.write("\n")
            self.stream.flush()
