"""`granflow solve`: steady continuum profiles of cases from their parameters alone.

    granflow solve CASE.yaml... | --config CFG [--case NAME]
                   [--closure local|local_linear|ngf|MODEL.pt]
                   (--closures closures.json | --dataset dataset.nc [--runs DIR])
                   -o DIR [--against profiles.nc]

The closures are fitted on the training cases of a dataset.nc (granflow.solver.fit;
``--dataset``: fitted now and written to DIR/closures.json) or read from a closures.json
written so before (``--closures``). MODEL.pt is a learned closure
(granflow.solver.learned). For each case it writes DIR/<case, / as __>.nc (the solver's
profiles, CF-1.11, like profiles.nc). With ``--against profiles.nc`` (one case) it also
writes DIR/<case>.comparison.json (granflow.solver.evaluate.compare) and DIR/<case>.png
(vx, I, phi against z: DEM and solver). ``--fit-only`` writes closures.json and stops.
Exit codes: 0 done, 2 bad input or a case with no steady solution (the message names the
case and the residual).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from granflow.atomic import write_text
from granflow.config import case as caserecord
from granflow.errors import InputError, report


def _cases(args) -> list:
    if args.config:
        from granflow.config import sweep
        cases = sweep.expand(sweep.resolve(args.config))
        if args.case:
            cases = [c for c in cases if c.name in args.case]
            if not cases:
                raise InputError(f"{args.config}: no case named {', '.join(args.case)}")
        return cases
    return [caserecord.Case.from_yaml(p) for p in args.cases]


def _closure(args, out: Path):
    from granflow.solver import fit
    name = args.closure
    if name.endswith(".pt"):
        from granflow.solver import learned
        return learned.load(name)
    if args.closures:
        closures = fit.load_closures(args.closures)
    elif args.dataset:
        doc = fit.fit_all(args.dataset, args.runs, log=lambda m: print(m, file=sys.stderr))
        write_text(out / "closures.json", json.dumps(doc, indent=1))
        closures = fit.load_closures(out / "closures.json")
    else:
        raise InputError("give --closures closures.json or --dataset dataset.nc (to fit the "
                         "closures on its training cases)")
    if args.fit_only:
        return None
    if name not in closures:
        raise InputError(f"closure {name!r}: not one of {', '.join(closures)} and not a MODEL.pt")
    return closures[name]


def run(args) -> int:
    from granflow.solver import FlowSpec, evaluate, solve_profile, to_dataset, write
    out = Path(args.output)
    if args.fit_only and not args.dataset:
        raise InputError("--fit-only needs --dataset dataset.nc")
    cases = [] if args.fit_only else _cases(args)
    if not args.fit_only and not cases:
        raise InputError("no case: give CASE.yaml files or --config CFG")
    if args.against and len(cases) != 1:
        raise InputError(f"--against compares one case, got {len(cases)}")
    closure = _closure(args, out)
    if closure is None:
        print(f"granflow solve: wrote {out / 'closures.json'}")
        return 0
    for case in cases:
        spec = FlowSpec.from_case(case)
        prof = solve_profile(spec, closure)
        stem = case.name.replace("/", "__")
        write(to_dataset(spec, closure, prof), out / f"{stem}.nc")
        line = f"{case.name}: H = {prof['H'] / spec.d_mean:.2f} d, vx_max = {abs(prof['vx']).max():.4g} m/s"
        if args.against:
            dem = evaluate.dem_profile(args.against, spec)
            m = evaluate.compare(prof, dem, spec.d_mean)
            write_text(out / f"{stem}.comparison.json", json.dumps(
                {"case": case.name, "closure": closure.name, "against": str(args.against),
                 "creeping_I": evaluate.CREEP_I, "I_floor": evaluate.I_FLOOR, **m}, indent=1))
            evaluate.figure(dem, {closure.name: prof}, out / f"{stem}.png", d_mean=spec.d_mean,
                            title=f"{case.name}: DEM against the solver ({closure.name})")
            line += f"; vx RMSE {m['vx_rmse_U']:.3f} U, log10 I RMSE {m['rmse_log10_I']:.3f} decades"
        print(line)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow solve", description=__doc__.split("\n")[0])
    ap.add_argument("cases", nargs="*", help="case.yaml files")
    ap.add_argument("--config", help="a config: solve its cases")
    ap.add_argument("--case", action="append", help="with --config: only this case (repeatable)")
    ap.add_argument("--closure", default="ngf", help="local | local_linear | ngf | MODEL.pt (default ngf)")
    ap.add_argument("--closures", help="closures.json of an earlier fit")
    ap.add_argument("--dataset", help="dataset.nc: fit the closures on its training cases")
    ap.add_argument("--runs", help="with --dataset: the runs folder (default: beside the dataset folder)")
    ap.add_argument("--fit-only", action="store_true", help="write DIR/closures.json and stop")
    ap.add_argument("-o", "--output", required=True, help="output folder")
    ap.add_argument("--against", help="a DEM profiles.nc to compare the one case with")
    args = ap.parse_args(argv)
    try:
        return run(args)
    except (InputError, OSError, ValueError, KeyError) as exc:
        return report("granflow solve", exc)


if __name__ == "__main__":
    sys.exit(main())
