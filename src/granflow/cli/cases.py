"""`granflow cases`: the command line of `granflow.config.sweep`."""

from __future__ import annotations

import yaml

from granflow.config import sweep
from granflow.config.sweep import expand, resolve
from granflow.errors import InputError


def main(argv: list[str]) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="granflow cases", description=sweep.__doc__.split("\n")[0])
    ap.add_argument("config", help="config YAML")
    ap.add_argument("--case", help="print the case.yaml of this case")
    ap.add_argument("--no-default-config", action="store_true",
                    help="resolve the file alone; by default it is merged over "
                         "config/config.yaml, as `snakemake --configfile FILE` does")
    args = ap.parse_args(argv)
    try:
        cases = expand(resolve(args.config, default_config=not args.no_default_config))
        if args.case:
            match = [c for c in cases if c.name == args.case]
            if not match:
                raise InputError(f"no case {args.case!r} in {args.config} (cases: "
                                 f"{', '.join(c.name for c in cases[:5])}"
                                 f"{', ...' if len(cases) > 5 else ''})")
    except InputError as exc:
        print(f"granflow cases: {exc}", file=sys.stderr)
        return exc.exit_code
    if args.case:
        print(yaml.safe_dump(match[0].simulation().to_yaml_dict(), sort_keys=False))
        return 0
    for c in cases:
        dv = c.derived
        print(f"{c.name:50s} N={dv['n_particles']:6d} dt={dv['dt']:.3g}s "
              f"kappa={dv['kappa']:.3g} atom-steps={dv['atom_steps']:.3g}")
    return 0

