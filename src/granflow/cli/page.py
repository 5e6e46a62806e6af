"""`python -m granflow.cli.page`: the command line of `granflow.report.page`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from granflow.report import page
from granflow.report.page import write


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m granflow.cli.page", description=page.__doc__.split("\n")[0])
    ap.add_argument("results", help="the results folder (holds runs/, model/, reports/)")
    ap.add_argument("--cases", nargs="*", default=None,
                    help="case names below runs/ (default: every runs/<study>/<case>/case.yaml found)")
    ap.add_argument("-o", "--output", default=None, help="default: RESULTS/index.html")
    a = ap.parse_args(argv)
    root = Path(a.results)
    if not root.is_dir():
        print(f"granflow.page: results folder {root} does not exist", file=sys.stderr)
        return 2
    cases = a.cases if a.cases is not None else sorted(
        str(p.parent.relative_to(root / "runs")) for p in (root / "runs").glob("*/*/case.yaml"))
    path = write(root, cases, a.output)
    print(f"wrote {path}: {len(cases)} cases")
    return 0



if __name__ == "__main__":
    import sys

    sys.exit(main())
