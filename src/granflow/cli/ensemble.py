"""`granflow ensemble`: the command line of `granflow.dataset.ensemble`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from granflow.atomic import atomic_path
from granflow.config.case import Case
from granflow.dataset import ensemble
from granflow.dataset.ensemble import build, point_of
from granflow.errors import InputError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow ensemble", description=ensemble.__doc__.split("\n")[0])
    ap.add_argument("profiles", nargs="+", help="profiles.nc of every seed of the point "
                                                "(case.yaml beside each)")
    ap.add_argument("-o", "--output", required=True, help="ensemble profiles.nc to write")
    ap.add_argument("--case-out", help="ensemble case.yaml (default: beside --output)")
    ap.add_argument("--point", help="point name (default: from the first member's case)")
    a = ap.parse_args(argv)
    first = Path(a.profiles[0]).parent / "case.yaml"
    if not first.exists():
        raise InputError(f"ensemble: no case.yaml beside {a.profiles[0]}")
    point = a.point or point_of(Case.from_yaml(first).name)
    ds, rec, warnings = build(a.profiles, point=point)
    for line in warnings:
        print(line, file=sys.stderr)
    with atomic_path(a.output) as tmp:
        ds.to_netcdf(tmp)
    rec.to_yaml(a.case_out or Path(a.output).parent / "case.yaml")
    print(f"granflow ensemble: {point}: {rec.extra['n_seeds']} seeds pooled -> {a.output}; "
          f"steady: {rec.extra['steady']['verdict']}")
    return 0

