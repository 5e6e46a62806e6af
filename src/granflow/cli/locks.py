"""Stale Snakemake locks: found, and cleared when no Snakemake runs in the directory.

Snakemake locks a working directory (``.snakemake/locks/*.lock``) for the length of a
run and removes the locks when it ends. A Snakemake that is killed (SIGKILL, a closed
terminal, an out-of-memory kill) leaves them behind, and every later run of the
directory stops with "Directory cannot be locked" until ``snakemake --unlock``.

``python -m granflow.cli.locks [DIR]`` (what `make run` does before it starts Snakemake):
with locks in DIR/.snakemake/locks and no Snakemake process alive on this machine whose
working directory is DIR, the locks are stale: it removes them (what ``snakemake
--unlock`` does) and says so on one line. With a live Snakemake there it leaves them and
names its process id: that run holds the lock, and the new one would be refused; so it
does for a job script a killed Snakemake left running (it still writes outputs). It can
see processes of this machine only: a Snakemake started on another login node over a
shared filesystem is invisible to it, so on a cluster use ``snakemake --unlock`` by hand.
Exit code 0 (no lock, or stale locks removed), 1 (a live Snakemake holds the directory).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def lock_files(workdir: str | os.PathLike) -> list[Path]:
    folder = Path(workdir) / ".snakemake" / "locks"
    return sorted(folder.glob("*.lock")) if folder.is_dir() else []


def _is_snakemake(cmdline: list[str]) -> bool:
    """A Snakemake main process: its program or `-m` module is snakemake (not a job's
    script, which Snakemake runs as `python .../.snakemake/scripts/tmpXXXX.rule.py`)."""
    if not cmdline:
        return False
    prog = Path(cmdline[0]).name
    if prog == "snakemake" or prog.startswith("snakemake-"):
        return True
    if prog.startswith("python") and len(cmdline) > 1:
        nxt = cmdline[1:3]
        if nxt[:2] == ["-m", "snakemake"] or Path(nxt[0]).name == "snakemake":
            return True
    return False


def live_snakemakes(workdir: str | os.PathLike, jobs: bool = False) -> list[int]:
    """Process ids of Snakemake processes of this machine working in `workdir` (their
    current directory: Snakemake changes into its --directory); with `jobs`, instead the
    job scripts Snakemake started there (``.snakemake/scripts/...``), which outlive a
    killed Snakemake and still write its outputs."""
    target = Path(workdir).resolve()
    me = os.getpid()
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == me:
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            cwd = Path(os.readlink(entry / "cwd")).resolve()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue  # gone, or not ours to read
        if state == "Z":  # a zombie: dead, only not yet reaped
            continue
        args = [c.decode(errors="replace") for c in cmd if c]
        if jobs:
            if (cwd == target or target in cwd.parents) and any(
                    "/.snakemake/scripts/" in a or a.startswith(".snakemake/scripts/") for a in args):
                out.append(int(entry.name))
        elif cwd == target and _is_snakemake(args):
            out.append(int(entry.name))
    return sorted(out)


def clear_stale(workdir: str | os.PathLike = ".") -> tuple[int, str]:
    """(exit code, message) of the check; removes stale locks (see the module doc)."""
    locks = lock_files(workdir)
    if not locks:
        return 0, ""
    alive = live_snakemakes(workdir)
    if alive:
        return 1, (f"granflow locks: {workdir}: Snakemake (pid {', '.join(map(str, alive))}) is "
                   "running in this directory and holds its lock; wait for it or stop it "
                   "(kill PID), then run the same command again")
    orphans = live_snakemakes(workdir, jobs=True)
    if orphans:
        return 1, (f"granflow locks: {workdir}: no Snakemake runs here, but job(s) it started "
                   f"are still alive (pid {', '.join(map(str, orphans))}) and write its outputs; "
                   "wait for them to end (or kill PID), then run the same command again")
    for p in locks:
        p.unlink(missing_ok=True)
    return 0, (f"granflow locks: {workdir}: removed {len(locks)} stale lock(s) of a Snakemake "
               "that is no longer running (.snakemake/locks); the run resumes")


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if len(args) > 1:
        print("usage: python -m granflow.cli.locks [DIR]", file=sys.stderr)
        return 2
    rc, msg = clear_stale(args[0] if args else ".")
    if msg:
        print(msg, file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
