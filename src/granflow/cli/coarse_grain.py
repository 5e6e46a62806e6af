"""`granflow coarse-grain`: the command line of `granflow.cg.profiles`."""

from __future__ import annotations

import argparse
import math
import sys

from granflow import cg
from granflow.analysis import stationarity
from granflow.cg.profiles import _CG, MOMENTUM_RESIDUAL_WARN, VIRIAL_COLUMNS, coarse_grain, write_profiles
from granflow.errors import GranflowError, InputError
from granflow.io import snapshots


def _one_or_pair(values):
    """--lateral-cell-d's values: None, one side, or the (x, y) pair (cgstream.cell_sides
    refuses any other count)."""
    if values is None or isinstance(values, (int, float)):
        return values
    return values[0] if len(values) == 1 else tuple(values)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        gravity = _gravity(args.gravity)
    except ValueError as exc:
        print(f"granflow coarse-grain: {exc}", file=sys.stderr)
        return 2
    try:
        ds, attrs = _coarse_grain(args, gravity)
    except OSError as exc:
        why = exc.strerror or ("no such file" if isinstance(exc, FileNotFoundError) else
                               " ".join(str(exc).split())[:200] or "cannot read it")
        if "checksum" in why.lower():  # a page whose CRC-32 does not match its bytes
            why = f"corrupt: {why} (the file changed after it was written; re-run its parse)"
        print(f"granflow coarse-grain: {exc.filename or args.particles}: {why}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        text = str(exc)  # named once: a message that starts with its file keeps its own name
        named = any(f and text.startswith(f"{f}:") for f in (args.particles, args.contacts, args.case))
        print(f"granflow coarse-grain: {'' if named else f'{args.particles}: '}{text}", file=sys.stderr)
        return 2
    try:
        write_profiles(ds, args.output)
    except GranflowError as exc:  # a full disk (granflow.atomic): one line
        print(f"granflow coarse-grain: {exc}", file=sys.stderr)
        return exc.exit_code
    if args.plot:
        from granflow.report.figures import plot_profiles

        plot_profiles(ds, args.plot)
    _warn(ds, attrs.get("case", args.particles))
    a = ds.attrs
    print(f"wrote {args.output}: {a['n_snapshots']} snapshots, {ds.sizes['z']} grid points, "
          f"mass_error={a['mass_error']:.2e}, momentum_residual={a['momentum_residual']:.3g}")
    return 0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="granflow coarse-grain", description="particles.parquet -> profiles.nc")
    ap.add_argument("particles", help="particles.parquet")
    ap.add_argument("-o", "--output", required=True, help="profiles.nc to write")
    ap.add_argument("--contacts", help="contacts.parquet (needed for --stress contact)")
    ap.add_argument("--case", help="case.yaml: its resolved parameters become attributes")
    ap.add_argument("--kernel", default=_CG["kernel"], choices=sorted(cg.KERNELS))
    ap.add_argument("--width-d", type=float, default=_CG["width_d"],
                    help=f"kernel width in mean diameters (default {_CG['width_d']:g})")
    ap.add_argument("--dz-d", type=float, default=None, help="grid spacing in mean diameters (default per kernel)")
    ap.add_argument("--grid-refine", type=int, default=1,
                    help="a grid this many times finer than the kernel's default spacing (not with --dz-d)")
    ap.add_argument("--stress", default=_CG["stress"], choices=["virial", "contact"])
    ap.add_argument("--weighting", default=_CG["weighting"], choices=["point", "volume"])
    ap.add_argument("--n-blocks", type=int, default=_CG["n_blocks"])
    ap.add_argument("--lateral-cell-d", type=float, nargs="+", default=_CG["lateral_cell_d"],
                    metavar="D", help="also T_cell: the temperature about the mean velocity of lateral cells "
                    "of about this side, in mean diameters; two values: the x and y sides (default: not computed)")
    ap.add_argument("--t-start", type=float, default=None, help="start of the steady window (s)")
    ap.add_argument("--t-end", type=float, default=None, help="end of the steady window (s)")
    ap.add_argument("--plot", help="profiles.png to draw")
    ap.add_argument("--gravity", help="gx,gy,gz in m/s^2 for a dump without a case "
                                      "(default: the parquet's, else zero)")
    return ap


def _gravity(text: str | None) -> list[float] | None:
    """--gravity's three finite numbers gx,gy,gz (None when not given); ValueError names
    the option otherwise."""
    if text is None:
        return None
    try:
        gravity = [float(v) for v in text.split(",")]
    except ValueError:
        gravity = []
    if len(gravity) != 3 or not all(math.isfinite(g) for g in gravity):
        raise ValueError(f"--gravity {text!r}: expected three finite numbers gx,gy,gz")
    return gravity


def _coarse_grain(args, gravity: list[float] | None):
    """(profiles, attributes) of the parsed command line: the parquet's metadata checked
    against --stress, the case record's facts as attributes."""
    particles, contacts = args.particles, args.contacts  # streamed from the files
    meta = snapshots.read_meta(particles)
    if gravity is not None:
        meta["gravity"] = gravity
    lacking = [c for c in VIRIAL_COLUMNS if c in set(meta.get("missing_columns") or [])]
    if args.stress == "virial" and lacking:
        raise InputError(f"column(s) {', '.join(lacking)} were not in the dump "
                         "(missing_columns): the virial stress method needs them; "
                         "dump compute stress/atom, or use --stress contact")
    attrs = {}
    if args.case:  # the record's facts become attributes (parameters_*, derived_*, ...)
        from granflow.config.case import Case

        attrs = Case.from_yaml(args.case).to_yaml_dict()
    if meta.get("lammps_version"):  # the lmp that ran (run.yaml, via the parquet)
        attrs["lammps_version"] = str(meta["lammps_version"])
    ds = coarse_grain(particles, meta, contacts, kernel=args.kernel, width_d=args.width_d, stress=args.stress,
                      weighting=args.weighting, n_blocks=args.n_blocks,
                      lateral_cell_d=_one_or_pair(args.lateral_cell_d), dz_d=args.dz_d,
                      grid_refine=args.grid_refine, t_start=args.t_start,
                      t_end=args.t_end, attrs=attrs)
    return ds, attrs


def _warn(ds, case) -> None:
    """Warn (stderr) where the profiles are out of steady balance or their SEM blocks are
    too short for honest error bars."""
    a = ds.attrs
    residual = a["momentum_residual"]
    if residual > MOMENTUM_RESIDUAL_WARN:
        print(f"WARNING: {case}: momentum_residual {residual:.3g} above {MOMENTUM_RESIDUAL_WARN:g}: "
              "the profiles are not in steady balance (too short a window, or not steady yet)",
              file=sys.stderr)
    if a["block_tau"] < stationarity.MIN_BLOCK_TAU:
        print(f"WARNING: {case}: SEM blocks are {a['block_tau']:.2g} "
              f"integrated autocorrelation times long (tau_int {a['tau_int_s']:.3g} s from "
              f"{a['tau_series']}; need {stationarity.MIN_BLOCK_TAU:g}): the error bars are too "
              "small; sample longer or use fewer blocks", file=sys.stderr)
