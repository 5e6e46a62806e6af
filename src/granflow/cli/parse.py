"""`granflow parse`: the command line of `granflow.io.parse`."""

from __future__ import annotations

import argparse
import logging
import sys

from granflow.config.case import Case
from granflow.errors import GranflowError, InputError
from granflow.io.contacts import parse_contacts
from granflow.io.parse import _STRESS, expected_frames_of, lammps_version_of, parse_particles


def _case_metadata(case_path, run_path=None) -> tuple[dict, Case]:
    """The parquet metadata a case repeats (from its record, granflow.config.case) and the
    record; `lammps_version` from run.yaml (granflow simulate: the lmp that ran), null
    without one or when the run.yaml predates the key."""
    case = Case.from_yaml(case_path)
    meta = {
        "gravity": case.derived.get("gravity"),
        "rho_p": case.parameters.get("rho_p"),
        "lammps_version": lammps_version_of(run_path) if run_path else None,
        "case": case.name,
        "flow": case.flow,
        "dt": case.derived.get("dt"),
    }
    return meta, case


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="granflow parse",
        description="LAMMPS dump(s) -> particles.parquet (and contacts.parquet)")
    ap.add_argument("dump", help="particle dump (dump custom: text, plain or .gz, or "
                                 "binary, a name ending in .bin)")
    ap.add_argument("-o", "--out", required=True, help="particles.parquet to write")
    ap.add_argument("--contacts", help="contact dump (dump local)")
    ap.add_argument("--contacts-out", help="contacts.parquet to write (with --contacts)")
    ap.add_argument("--case", help="case.yaml: gravity, rho_p, dt, frozen_types; its frames "
                                   "are counted against n_snapshots, and its stress method's "
                                   "columns are required")
    ap.add_argument("--run", help="run.yaml of the run (granflow simulate): its "
                                  "lammps_version goes into the metadata")
    ap.add_argument("--frozen-types", help="comma-separated atom types that are frozen "
                                           "(used when the dump has no i_frozen column)")
    ap.add_argument("--dt", type=float, help="time step (s), when the dump has no ITEM: TIME")
    ap.add_argument("--stress", choices=["virial", "contact"],
                    help="the stress method the parquet is for: virial requires the six "
                         "stress/atom columns (default: the case's, else no requirement)")
    ap.add_argument("--allow-truncated", action="store_true",
                    help="drop a truncated last frame (with a warning) instead of failing")
    args = ap.parse_args(argv)
    if args.contacts and not args.contacts_out:
        ap.error("--contacts needs --contacts-out")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        meta, dt, frozen, case = {}, None, [], None
        if args.case:
            meta, case = _case_metadata(args.case, args.run)
            dt, frozen = case.derived.get("dt"), list(case.derived.get("frozen_types") or [])
        elif args.run:
            meta["lammps_version"] = lammps_version_of(args.run)
        if args.dt is not None:
            dt = args.dt
        if args.frozen_types:
            try:
                frozen = [int(t) for t in args.frozen_types.split(",") if t.strip()]
            except ValueError:
                raise InputError(f"--frozen-types {args.frozen_types!r}: expected integers "
                                 "like 3,4") from None
        stress = args.stress or (case.coarse_grain.get("stress") if case else None)
        required = _STRESS if stress == "virial" else ()
        expected, why = expected_frames_of(case) if case else (None, "")
        s = parse_particles(args.dump, args.out, metadata=meta, frozen_types=frozen, dt=dt,
                            allow_truncated=args.allow_truncated, required=required,
                            expected_frames=expected, expected_why=why,
                            why_required="the virial stress method needs the six "
                                         "stress/atom columns (c_ID[1] .. c_ID[6])")
        print(f"{args.dump}: {s['n_frames']} frames, {s['n_rows']} rows, "
              f"{s['bytes'] / 1e6 / max(s['seconds'], 1e-9):.0f} MB/s -> {args.out}")
        if args.contacts:
            c = parse_contacts(args.contacts, args.contacts_out, particles_path=args.out,
                               metadata=meta, allow_truncated=args.allow_truncated)
            print(f"{args.contacts}: {c['n_frames']} frames, {c['n_rows']} contacts "
                  f"({c['duplicates']} duplicates, {c['zero_force']} zero-force dropped), "
                  f"{c['bytes'] / 1e6 / max(c['seconds'], 1e-9):.0f} MB/s -> "
                  f"{args.contacts_out}")
    except GranflowError as exc:  # bad input (2); a full disk (1, granflow.atomic)
        print(f"granflow parse: {exc}", file=sys.stderr)
        return exc.exit_code
    except FileNotFoundError as exc:
        print(f"granflow parse: {exc.filename}: no such file", file=sys.stderr)
        return 2
    return 0

