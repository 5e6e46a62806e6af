"""The `granflow` command: each stage of the workflow, runnable outside Snakemake.

Every subcommand's options live in its own module, granflow/cli/<command>.py, as
`main(argv: list[str]) -> int`, apart from the library code it calls.
"""

from __future__ import annotations

import importlib
import os
import sys

from granflow.errors import EXIT_BAD_INPUT, GranflowError

COMMANDS = {
    "cases": ("granflow.cli.cases", "list the cases of a config (validates it)"),
    "render": ("granflow.cli.render", "render the LAMMPS input of one case"),
    "simulate": ("granflow.cli.simulate", "run lmp for one case and check the run"),
    "parse": ("granflow.cli.parse", "LAMMPS text dump(s) -> particles.parquet / contacts.parquet"),
    "coarse-grain": ("granflow.cli.coarse_grain", "particles.parquet -> profiles.nc"),
    "ensemble": ("granflow.cli.ensemble", "the seeds of one point -> ensemble profiles.nc"),
    "dataset": ("granflow.cli.dataset", "profiles.nc files -> dataset.nc"),
    "train": ("granflow.cli.train", "fit the FNO and the baselines on dataset.nc"),
    "predict": ("granflow.cli.predict", "predicted I, gamma_dot, vx of profiles by a model.pt and its baselines"),
    "solve": ("granflow.cli.solve", "steady continuum profiles of cases from their parameters (a closure)"),
    "convergence": ("granflow.cli.convergence", "speed against error of every DEM choice (reports)"),
    "checks": ("granflow.cli.checks", "physics checks of every case's profiles (table, CSV)"),
}


def _usage() -> str:
    lines = ["usage: granflow COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<14}{help_}" for name, (_, help_) in COMMANDS.items()]
    lines.append("\n`granflow COMMAND -h` for the options of one command; `granflow --version`.")
    lines.append("Exit codes: 0 done, 1 a run failed, 2 usage or bad input.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] == "--version":
        print(f"granflow {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"granflow: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(rest) or 0)
    except GranflowError as exc:
        # a stage's own error that its main() let through: one line, no traceback
        print(f"granflow {name}: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        # the reader of stdout went away (`granflow cases ... | head`): stop quietly, and
        # point stdout at /dev/null so the interpreter's final flush cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


def version() -> str:
    """The installed package's version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _version
    try:
        return _version("granflow")
    except PackageNotFoundError:
        return "unknown"


def run_logged(log_path: str, stage, *args, **kwargs) -> None:
    """Call `stage(*args, **kwargs)` with its output in `log_path` (for the workflow's scripts).

    `stage` is a stage's main(argv) or one of its library entry points that return an
    exit code (0 done, 1 a run failed, 2 bad input): the rules pass their params straight
    to it, no files between them. On failure the stage's message (its one-line cause and
    what follows it) is repeated on the real stderr, so Snakemake shows it, and the job
    exits non-zero. Lines starting with "WARNING" are repeated there too.
    """
    with open(log_path, "w") as log:
        saved = sys.stdout, sys.stderr
        sys.stdout = sys.stderr = log
        try:
            rc = int(stage(*args, **kwargs) or 0)
        except GranflowError as exc:  # one the stage let through: one line, no traceback
            name = getattr(stage, "__module__", "granflow").rpartition(".")[2]
            print(f"granflow {name}: {exc}", file=log)
            rc = exc.exit_code
        finally:
            sys.stdout, sys.stderr = saved
    with open(log_path) as fh:
        text = fh.read().strip()
    if rc != 0:
        print(text, file=sys.stderr)
        raise SystemExit(rc)
    for line in text.splitlines():
        if line.startswith("WARNING"):
            print(line, file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
