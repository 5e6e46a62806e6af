"""`granflow render`: the command line of `granflow.lammps.render`."""

from __future__ import annotations

from granflow.lammps import render as render_lib


def main(argv: list[str]) -> int:
    import argparse
    import sys

    from granflow.config.sweep import expand, resolve
    from granflow.errors import InputError

    ap = argparse.ArgumentParser(prog="granflow render", description=render_lib.__doc__.split("\n")[0])
    ap.add_argument("config")
    ap.add_argument("case", help="case name, e.g. chute/theta~24_seed~1")
    ap.add_argument("-o", "--output", help="write here instead of stdout")
    ap.add_argument("--no-default-config", action="store_true",
                    help="resolve the config alone, not merged over config/config.yaml")
    args = ap.parse_args(argv)
    try:
        cases = {c.name: c for c in expand(resolve(args.config,
                                                   default_config=not args.no_default_config))}
        if args.case not in cases:
            raise InputError(f"no case {args.case!r} in {args.config}")
    except InputError as exc:
        print(f"granflow render: {exc}", file=sys.stderr)
        return exc.exit_code
    text = render_lib.render(cases[args.case])
    if args.output:
        from granflow.atomic import write_text

        write_text(args.output, text)
    else:
        sys.stdout.write(text)
    return 0

