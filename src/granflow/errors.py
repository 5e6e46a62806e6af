"""The error types every stage raises, and the exit-code convention of `granflow`.

Ground floor: imports nothing from granflow. A stage raises `InputError` (or a subclass)
for bad input it refuses (a config key, a dump line, a missing file: exit code 2, like a
usage error) and `RunError` (or a subclass) when a run it started fails (lmp stopped, a
check failed: exit code 1). The message names what was wrong and where; `granflow`
prints it on one line, without a traceback.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_BAD_INPUT = 2  # also argparse's exit code for a usage error


class GranflowError(Exception):
    """Base of granflow's own errors; `exit_code` is what `granflow` exits with."""

    exit_code = EXIT_RUN_FAILED


class InputError(GranflowError, ValueError):
    """Bad input: a config value, a dump, a file the stage was given. Exit code 2."""

    exit_code = EXIT_BAD_INPUT


class RunError(GranflowError, RuntimeError):
    """A run that was started and failed (lmp, a check of its result). Exit code 1."""

    exit_code = EXIT_RUN_FAILED


def exit_code_of(exc: BaseException) -> int:
    """The exit code for an exception a stage let through (2 for input, 1 otherwise)."""
    if isinstance(exc, GranflowError):
        return exc.exit_code
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, NotADirectoryError)):
        return EXIT_BAD_INPUT
    return EXIT_RUN_FAILED


def report(prog: str, exc: BaseException) -> int:
    """Print `prog: message` on one line of stderr (no traceback); return the exit code.

    For a stage's main(): bad input (InputError, a ValueError or KeyError of the input,
    a missing or unreadable file) gives 2, a failed run (RunError) 1."""
    import sys

    if isinstance(exc, OSError) and getattr(exc, "filename", None):
        text = f"{exc.filename}: {exc.strerror or exc}"
    elif isinstance(exc, KeyError):
        text = f"missing key {exc}"
    else:
        text = str(exc)
    text = " ".join(text.split("\n")[:1]) if "\n" in text and not isinstance(exc, GranflowError) \
        else text
    print(f"{prog}: {text}", file=sys.stderr)
    if isinstance(exc, GranflowError):
        return exc.exit_code
    if isinstance(exc, (OSError, ValueError, KeyError, TypeError)):
        return EXIT_BAD_INPUT
    return EXIT_RUN_FAILED
