"""Render the LAMMPS input of one case from templates/<flow>.lmp.j2.

templates/base.lmp.j2 holds what every flow shares (box, contact law, rough base,
lattice packing, monitors, the prepare / steady / sample phases); each flow's child
fills only the blocks its scene needs: no gravity fix without gravity, no plate in a
chute, no contact dump unless the stress method uses contacts.

Run-time guards rendered into every input (LAMMPS stops with an ERROR line):
  - `thermo_modify lost error`: lost atoms;
  - `fix halt ... v_overlap_row > MAX_OVERLAP_D`: the largest overlap of same-size pairs
    (exact, from `compute pair/local dist`) above 5 % of their diameter, evaluated every
    OVERLAP_EVERY_ROWS thermo rows (`overlap_every` steps: the compute builds a neighbour
    list of its own each time, 14-46 % of a run when it was evaluated on every row); each
    evaluation also prints `GRANFLOW-OVERLAP <step> <value>` into log.lammps;
  - `fix halt ... v_ke_per_grain > ke_limit`: a kinetic-energy blow-up, ke_limit being
    KE_BLOWUP_FACTOR times m v_s^2/2 with v_s = max(V, sqrt(g H), sqrt(P_ref/rho_p));
  - before any motion, a packing whose largest overlap exceeds INITIAL_OVERLAP_D quits
    with status 3 and a GRANFLOW-ERROR line.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import jinja2

from granflow.config import trust
from granflow.config.sweep import SERVO_FLOWS, Case, amorphous_walls, chute_base_sites, wall_sites
from granflow.errors import InputError

MAX_OVERLAP_D = 0.05
INITIAL_OVERLAP_D = 0.01
KE_BLOWUP_FACTOR = 100.0
THERMO_LINES = 200  # thermo rows over the whole run (about)
OVERLAP_EVERY_ROWS = 10  # the overlap monitor (a neighbour list of its own) every this many thermo rows
TRAJECTORY_FRAMES = 10  # frames of the kept trajectory over the sampling window (about)
PHASE_ORDER = ("initial", "prepare", "steady", "sample")


def phase_ends(case: Case, extra_steady: int = 0) -> dict[str, int]:
    """Last timestep of each phase: prepare (0, P], steady (P, P + S + extra],
    sample (P + S + extra, end]; `extra_steady` steps extend the steady phase (chunks of
    granflow.lammps.simulate's steady control)."""
    n = case.derived["steps"]
    steady = n["prepare"] + n["steady"] + int(extra_steady)
    return {"initial": 0, "prepare": n["prepare"], "steady": steady,
            "sample": steady + n["sample"]}


def restart_every(case: Case) -> int:
    """Steps between restart files: restart_every_s of simulated time (0 or None: none)."""
    every_s = case.parameters.get("restart_every_s")
    if not every_s:
        return 0
    return max(1, round(every_s / case.derived["dt"]))


def trajectory_every(case: Case) -> int:
    """Steps between frames of the kept trajectory: every few snapshots of the sample."""
    snapshots = case.parameters["n_snapshots"]
    return case.derived["sample_every"] * max(1, snapshots // TRAJECTORY_FRAMES)


def templates_dir() -> Path:
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "templates" / "base.lmp.j2").exists():
            return parent / "templates"
    raise FileNotFoundError("templates/base.lmp.j2 not found above " + str(here))


def wants_contacts(case: Case) -> bool:
    """Whether the scene dumps contacts: asked for, or needed by the contact stress method."""
    return bool(case.parameters.get("contacts")) or case.coarse_grain.get("stress") == "contact"


def wants_virial(case: Case) -> bool:
    """Whether the particle dump carries the six stress/atom columns: the virial stress
    method reads them (the default); the contact method reads contacts.dump instead."""
    return case.coarse_grain.get("stress", "virial") != "contact"


def context(case: Case, *, particle_dump: str = "particles.bin",
            contact_dump: str = "contacts.dump", trajectory_dump: str = "trajectory.dump.gz",
            restart_file: str = "restart.*", resume: dict[str, Any] | None = None,
            extra_steady: int = 0, pause_after_steady: bool = False) -> dict[str, Any]:
    """Template context of a flow. `resume` ({"file": restart file, "step": its timestep})
    renders the input that continues a run from a restart file: what the file holds is
    not recreated and only the phases still to run (whole or from that step) are run.
    `extra_steady` steps lengthen the steady phase; `pause_after_steady` ends the input
    after it with a restart file and `GRANFLOW-PAUSE` (granflow.lammps.simulate then judges the
    last window and goes on)."""
    from granflow.config.sweep import applicable_parameters

    where = f"case {case.name}"
    if case.flow not in trust.flows():
        raise InputError(f"{where}: flow {case.flow!r} is not one of {list(trust.flows())}")
    trust.check_renderable(case.parameters, case.derived, applicable_parameters(case.flow), where)
    p = case.parameters
    dv = case.derived
    g = dv["geometry"]
    d_max = g["d_max"]
    height = g["z_fill_last"] - g["z_base"]
    v_scale = max(p.get("V", 0.0), math.sqrt(p.get("g", 0.0) * height),
                  math.sqrt(dv["p_ref"] / p["rho_p"]))
    m_max = dv["m_large"] or dv["m_small"]
    total_steps = sum(dv["steps"].values())
    thermo_every = max(1, total_steps // THERMO_LINES)
    overlap_every = thermo_every * OVERLAP_EVERY_ROWS
    contacts = wants_contacts(case)
    return {
        "case": case.name,
        "flow": case.flow,
        "p": p,
        "dv": dv,
        "g": g,
        "base_sites": (chute_base_sites(g["lx"], g["ly"], p, g["z_base"])
                       if amorphous_walls(case.flow, p) else ()),
        "wall_sites": (wall_sites(g["lx"], g["ly"], p, g["z_plate"])
                       if amorphous_walls(case.flow, p) and case.flow in SERVO_FLOWS else ()),
        "d_max": d_max,
        "thermo_every": thermo_every,
        "overlap_every": overlap_every,
        "ke_limit": KE_BLOWUP_FACTOR * 0.5 * m_max * v_scale**2,
        "max_overlap_d": MAX_OVERLAP_D,
        "initial_overlap_d": INITIAL_OVERLAP_D,
        "contacts": contacts,
        "virial_columns": wants_virial(case),
        "particle_dump": particle_dump,
        "contact_dump": contact_dump,
        "trajectory_dump": trajectory_dump,
        "trajectory_every": trajectory_every(case),
        "restart_every": restart_every(case),
        "restart_file": restart_file,
        "resume": resume,
        "start_step": int(resume["step"]) if resume else 0,
        "phase_end": phase_ends(case, extra_steady),
        "pause_after_steady": pause_after_steady,
    }


def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(templates_dir())),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
    )


@functools.lru_cache(maxsize=None)
def template_files(flow: str) -> tuple[Path, ...]:
    """The flow's template and every template it extends or includes (for rerun triggers)."""
    from jinja2 import meta

    env, tdir = _environment(), templates_dir()
    todo, seen = [f"{flow}.lmp.j2"], []
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.append(name)
        source = (tdir / name).read_text()
        todo += [n for n in meta.find_referenced_templates(env.parse(source)) if n]
    return tuple(tdir / n for n in sorted(seen))


def render_template(name: str, ctx: dict[str, Any]) -> str:
    """Render templates/<name> with the context `ctx` (for inputs other than a flow's).
    The context must hold only finite numbers, booleans and plain words
    (granflow.config.trust.check_context): nothing else can write a line into an lmp input."""
    trust.check_context(ctx, f"case {ctx.get('case', '?')!r} ({name})")
    return _environment().get_template(name).render(**ctx)


def render(case: Case, **kwargs: Any) -> str:
    """The in.lmp of `case` (only checked numbers and words reach it: granflow.config.trust)."""
    return render_template(f"{case.flow}.lmp.j2", context(case, **kwargs))
