"""`granflow predict`: the command line of `granflow.closure.predict`."""

from __future__ import annotations

import argparse

from granflow.closure import predict
from granflow.closure.predict import run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow predict", description=predict.__doc__.split("\n")[0])
    ap.add_argument("model", help="model.pt of granflow train")
    ap.add_argument("profiles", nargs="+", help="profiles.nc files (case.yaml beside each) or one dataset.nc")
    ap.add_argument("-o", "--output", required=True, help="output folder")
    ap.add_argument("--splits", nargs="*", default=None,
                    help="with a dataset.nc: only the cases of these splits (e.g. test_interp test_extrap)")
    ap.add_argument("--hybrid", action="append", default=[], metavar="MODEL",
                    help="also predict with this hybrid model.pt (e.g. model_stress_ngf.pt); "
                         "the siblings MODEL lists are added without it")
    a = ap.parse_args(argv)
    res = run(a.model, a.profiles, a.output, a.splits, a.hybrid)
    s = res["summary"]
    print("granflow predict: %d profiles -> %s; vx_err_max median %s" % (
        len(res["cases"]), a.output,
        ", ".join(f"{k} {v['vx_err_max_median']:.3f}" for k, v in s.items() if v["vx_err_max_median"] is not None)))
    return 0

