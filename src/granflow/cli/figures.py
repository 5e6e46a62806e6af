"""`python -m granflow.cli.figures`: the command line of `granflow.report.figures`."""

from __future__ import annotations

import argparse
import sys

from granflow.report.figures import plot_thermo


def main(argv: list[str] | None = None) -> int:
    import pandas as pd
    import yaml

    ap = argparse.ArgumentParser(prog="python -m granflow.cli.figures",
                                 description="thermo.parquet (+ run.yaml) -> KE and velocity against time")
    ap.add_argument("thermo", help="thermo.parquet")
    ap.add_argument("-o", "--output", required=True, help="thermo.png to draw")
    ap.add_argument("--run", help="run.yaml (its steady verdict goes in the title)")
    ap.add_argument("--case", default="", help="case name for the title")
    a = ap.parse_args(argv)
    try:
        thermo = pd.read_parquet(a.thermo, page_checksum_verification=True)
        run = None
        if a.run:
            with open(a.run) as fh:
                run = yaml.safe_load(fh) or {}
        plot_thermo(thermo, run, a.output, case=a.case)
    except (OSError, ValueError) as exc:
        print(f"granflow.figures: {a.thermo}: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.output}")
    return 0



if __name__ == "__main__":
    import sys

    sys.exit(main())
