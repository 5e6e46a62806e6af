"""Does the case's time step integrate one binary collision of its contact law accurately?

A too-large time step need not be unstable: at dt = t_c/5 velocity Verlet on a Hookean
contact is stable (omega dt < 2), the flow runs to the end and no overlap or energy guard
fires. This check measures the inaccuracy directly, with the real `lmp`, the case's own
pair_style line and timestep (templates/collision.lmp.j2: one serial run, two passes):

  - for every pair kind (small-small; small-large and large-large for bidisperse_shear)
    and K = PHASES contact phases, two grains approach head-on along x at relative speed
    v_rel = PEAK_OVERLAP_D d_small sqrt(kn/m_eff) (elastic peak overlap 1 % of the smaller
    diameter), centre-of-mass velocities v_i = v_rel m_j/(m_i+m_j), v_j = -v_rel m_i/(m_i+m_j),
    from a surface gap v_rel dt (2 + (k + 1/2)/K): contact starts a fraction (k + 1/2)/K of a
    step after step 2 (never exactly on a step, where round-off would decide). The pairs
    are 3 d_large apart and never meet; the run lasts 3 t_c(heaviest pair)/dt + 20 steps;
  - damped pass (the case's gamma_n, gamma_t): e_eff = -(v_j' - v_i')/(v_j - v_i) per phase,
        restitution error = |mean_k e_eff / e_n - 1|
    against e_n = exp(-gamma_n t_c(m_eff)/2) of granflow.config.sweep.derive (per pair);
  - elastic pass (gamma_n = gamma_t = 0): energy error = max_k |KE'/KE - 1|.

It fails when, for any pair, the restitution error exceeds RESTITUTION_TOL (1 %) or the
energy error exceeds ENERGY_TOL (2.5 %). Why the mean, and why 2.5 % (measured, LAMMPS
29Sep2021, and a velocity-Verlet replica that reproduces LAMMPS to 5 digits):

  - one collision's restitution depends on its phase at first order: the dashpot switches
    on and off with the contact, a kick of order gamma_n dt (e = 0.9: e_eff spans
    0.895-0.916 at t_c/10). A flow samples phases uniformly, so the phase mean is what it
    sees; the median of such a step-shaped distribution is biased at low e;
  - the elastic error is zero-mean over phases, and its size depends on whether exit and
    entry errors add or cancel: at integer t_c/dt they cancel (0.4 % at t_c/10), at
    t_c/dt = n + 1/2 they add, the envelope 0.24 (omega_0 dt)^2 (2.2 % at t_c/10.5,
    1.2 % for the small-large pair of a bidisperse case at t_c/10). ENERGY_TOL sits between
    that envelope for dt <= t_c/10 (<= 2.4 %) and the error at t_c/5 (3.0 %, a trough).

Measured with LAMMPS (e = 0.9, kappa 2000, K = 8; restitution / energy error):

    t_c/dt   small-small          small-large          large-large         verdict
    5        3.2e-4 / 3.0e-2      2.0e-3 / 2.8e-2      1.1e-3 / 1.2e-2     fails (energy)
    7        5.3e-4 / 1.1e-2      1.4e-3 / 2.50e-2     9.9e-4 / 8.7e-3     passes (just)
    10       5.1e-4 / 4.4e-3      1.4e-3 / 1.2e-2      2.0e-4 / 5.5e-3     passes
    25       3.0e-4 / 4.4e-4      3.6e-4 / 2.0e-4      3.0e-4 / 3.8e-4     passes

The restitution error does not grow with dt at e = 0.9 (its first-order part averages out)
but it does at low e (e = 0.5: 2.3 % at t_c/10, 0.8 % at t_c/25; the larger pairs of a
bidisperse case more, 1.1 % for large-large at t_c/50): such a case is refused with its figures. Overdamped
pairs (e_n = 0,
no rebound) are not judged on restitution.

The check costs one `lmp` start (the run itself is a fraction of a millisecond). Its files,
collision.lmp and collision.log, are always kept in the case folder, passed or failed; the
figures go into run.yaml under `collision_check`.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

from granflow.config.sweep import STEPS_PER_COLLISION_MIN, Case, collision_time
from granflow.lammps import runner as lammps
from granflow.lammps.render import render_template
from granflow.lammps.runner import LammpsError

RESTITUTION_TOL = 0.01  # |mean_k e_eff / e_n - 1| above this fails
ENERGY_TOL = 0.025  # max_k |KE'/KE - 1| of the elastic pass above this fails
PHASES = 8  # contact phases (k + 1/2)/K of a step per pair kind
PEAK_OVERLAP_D = 0.01  # elastic peak overlap / smaller diameter
APPROACH_STEPS = 2  # whole steps of free flight before contact
TAIL_STEPS = 20  # steps after three collision times
INPUT_NAME = "collision.lmp"
LOG_NAME = "collision.log"


def pair_kinds(case: Case) -> dict[str, tuple[int, int, float, float]]:
    """Pair kind -> (type_i, type_j, d_i, d_j) for the pair kinds of the case."""
    d = case.parameters["d"]
    out = {"small-small": (1, 1, d, d)}
    if case.flow == "bidisperse_shear":
        big = d * case.parameters["size_ratio"]
        out["small-large"] = (1, 2, d, big)
        out["large-large"] = (2, 2, big, big)
    return out


def context(case: Case, phases: int = PHASES) -> dict[str, Any]:
    """Template context of templates/collision.lmp.j2: the pairs, their phases and layout."""
    p, dv = case.parameters, case.derived
    kn, dt = dv["kn"], dv["dt"]
    kinds = pair_kinds(case)
    mass = {1: dv["m_small"], 2: dv["m_large"]}  # sweep.derive's grain masses, by atom type
    d_large = max(max(di, dj) for _, _, di, dj in kinds.values())
    spacing = 3.0 * d_large  # between pairs, in y: two grains touch only below d_large
    t_long = 0.0  # longest collision (elastic or damped; an overdamped one never ends)
    collisions = []
    for kind, (ti, tj, di, dj) in kinds.items():
        mi, mj = mass[ti], mass[tj]
        m_eff = mi * mj / (mi + mj)
        t_damped = collision_time(kn, m_eff, dv["gamma_n"])
        t_long = max(t_long, math.pi * math.sqrt(m_eff / kn),
                     t_damped if math.isfinite(t_damped) else 0.0)
        v_rel = PEAK_OVERLAP_D * min(di, dj) * math.sqrt(kn / m_eff)
        for k in range(phases):
            n = len(collisions)
            x_i = 2.0 * d_large
            collisions.append({
                "kind": kind, "phase": k, "type_i": ti, "type_j": tj, "d_i": di, "d_j": dj,
                "m_i": mi, "m_j": mj, "id_i": 2 * n + 1, "id_j": 2 * n + 2,
                "x_i": x_i,
                "x_j": x_i + 0.5 * (di + dj) + v_rel * dt * (APPROACH_STEPS + (k + 0.5) / phases),
                "y": (n + 0.5) * spacing, "z": 1.5 * d_large,
                "vx_i": v_rel * mj / (mi + mj), "vx_j": -v_rel * mi / (mi + mj),
            })
    return {
        "case": case.name, "p": p, "dv": dv, "d_large": d_large,
        "lx": 6.0 * d_large, "ly": len(collisions) * spacing, "lz": 3.0 * d_large,
        "collisions": collisions, "kinds": list(kinds), "phases": phases,
        "steps": math.ceil(3.0 * t_long / dt) + TAIL_STEPS, "approach_steps": APPROACH_STEPS,
        "passes": [{"name": "damped", "gamma_n": dv["gamma_n"], "gamma_t": dv["gamma_t"]},
                   {"name": "elastic", "gamma_n": 0.0, "gamma_t": 0.0}],
    }


def _render(ctx: dict[str, Any]) -> str:
    return render_template("collision.lmp.j2", ctx)


def render(case: Case, phases: int = PHASES) -> str:
    """The text of collision.lmp for `case`."""
    return _render(context(case, phases))


def _parse(log_text: str) -> dict[tuple[str, str, int], tuple[float, ...]]:
    """(pass, kind, phase) -> (x_i, x_j, vx_i, vx_j) from the COLLISION lines of the log."""
    out = {}
    for line in log_text.splitlines():
        parts = line.split()
        if len(parts) == 8 and parts[0] == "COLLISION":
            out[(parts[1], parts[2], int(parts[3]))] = tuple(float(v) for v in parts[4:])
    return out


def _run_failure(log_text: str, returncode: int, rows: dict, ctx: dict[str, Any],
                 e_n: dict[str, float]) -> str | None:
    """Why the LAMMPS run of the check gives no figures (None: it does)."""
    cause = lammps.failure_cause(log_text, returncode)
    if cause is not None:
        return cause
    expected = len(ctx["passes"]) * len(ctx["collisions"])
    if len(rows) != expected:
        return f"{len(rows)} COLLISION lines in {LOG_NAME}, expected {expected}"
    for (name, kind, k), (x_i, x_j, _, _) in rows.items():
        if name == "damped" and e_n[kind] == 0.0:
            continue  # overdamped: the grains need not part
        c = next(c for c in ctx["collisions"] if c["kind"] == kind and c["phase"] == k)
        if x_j - x_i <= 0.5 * (c["d_i"] + c["d_j"]):
            return f"pair {kind}, phase {k} ({name}) still in contact after {ctx['steps']} steps"
    return None


def collision_check(case: Case, workdir: str | Path, *, lmp: str | None = None,
                    phases: int = PHASES, tail: int = 25) -> dict[str, Any]:
    """Run templates/collision.lmp.j2 in `workdir` and measure it (see the module doc).

    Returns plain figures (for run.yaml): per pair kind the requested e_n, the mean, median
    and range of e_eff over the phases, the restitution error (None for an overdamped
    pair) and the elastic energy error; `failure` (None, or the cause in one line) and
    `passed`. Raises LammpsError, with the tail of collision.log, when the LAMMPS run
    itself fails, before it when `lmp` (argument, $GRANFLOW_LMP or PATH) is missing, and
    in one line (no log tail) when a failed run's `lmp -h` lists no gran/hooke/history.
    """
    workdir = Path(workdir)
    dv = case.derived
    e_n = {kind: float(dv["e_n"][kind]) for kind in pair_kinds(case)}
    ctx = context(case, phases)
    (workdir / INPUT_NAME).write_text(_render(ctx))
    log = workdir / LOG_NAME
    log.unlink(missing_ok=True)
    try:
        path = lammps.find_lmp(lmp)
        cmd = lammps.command(1, INPUT_NAME, LOG_NAME, lmp=path)
        returncode, log_text, stderr, wall = lammps.launch(cmd, workdir, LOG_NAME)
        rows = _parse(log_text)
        cause = _run_failure(log_text, returncode, rows, ctx, e_n)
        if cause is not None:  # a foreign lmp? `lmp -h` names what it lacks (one line)
            lammps.require_styles(path)
    except LammpsError as exc:
        raise LammpsError(f"case {case.name}: integration check: {exc}") from None
    if cause is not None:
        extra = stderr.strip()
        raise LammpsError(f"case {case.name}: integration check: {cause}\n"
                          f"--- last lines of {LOG_NAME} ---\n{lammps.log_tail(log_text, tail)}"
                          + (f"\n--- stderr ---\n{extra}" if extra else ""))

    pairs: dict[str, dict[str, Any]] = {}
    for kind in ctx["kinds"]:
        e_eff, energy = [], []
        for c in (c for c in ctx["collisions"] if c["kind"] == kind):
            mi, mj, vi, vj = c["m_i"], c["m_j"], c["vx_i"], c["vx_j"]
            _, _, vi1, vj1 = rows[("damped", kind, c["phase"])]
            e_eff.append(-(vj1 - vi1) / (vj - vi))
            _, _, vi0, vj0 = rows[("elastic", kind, c["phase"])]
            energy.append(abs((mi * vi0**2 + mj * vj0**2) / (mi * vi**2 + mj * vj**2) - 1.0))
        mean = statistics.fmean(e_eff)
        pairs[kind] = {
            "e_n": e_n[kind],
            "e_eff_mean": mean,
            "e_eff_median": float(statistics.median(e_eff)),
            "e_eff_min": min(e_eff),
            "e_eff_max": max(e_eff),
            "restitution_error": abs(mean / e_n[kind] - 1.0) if e_n[kind] > 0 else None,
            "energy_error": max(energy),
        }
    result: dict[str, Any] = {
        "steps_per_collision": float(dv["steps_per_collision"]),
        "dt": float(dv["dt"]),
        "t_c": float(dv["t_c"]),
        "phases": phases,
        "steps": ctx["steps"],
        "restitution_tol": RESTITUTION_TOL,
        "energy_tol": ENERGY_TOL,
        "pairs": pairs,
        "wall_s": wall,
    }
    result["failure"] = _failure(result)
    result["passed"] = result["failure"] is None
    return result


def _badness(fig: dict[str, Any]) -> float:
    """Largest figure/tolerance ratio of a pair (above 1: it fails)."""
    rest = fig["restitution_error"]
    return max(0.0 if rest is None else rest / RESTITUTION_TOL, fig["energy_error"] / ENERGY_TOL)


def _failure(result: dict[str, Any]) -> str | None:
    """One line naming dt, the worst pair and its figures, and the fix; None when it passes."""
    kind, fig = max(result["pairs"].items(), key=lambda item: _badness(item[1]))
    if _badness(fig) <= 1.0:
        return None
    spc = result["steps_per_collision"]
    rest = fig["restitution_error"]
    restitution = (f"restitution {fig['e_eff_mean']:.4f} measured vs {fig['e_n']:.4f} requested "
                   f"(error {100 * rest:.2g} %, limit {100 * RESTITUTION_TOL:g} %)"
                   if rest is not None else f"overdamped (e_n = 0, e_eff {fig['e_eff_mean']:.3g})")
    others = [k for k, f in result["pairs"].items() if k != kind and _badness(f) > 1.0]
    if spc < STEPS_PER_COLLISION_MIN:
        fix = f"use steps_per_collision >= {STEPS_PER_COLLISION_MIN:g}"
    else:
        fix = f"raise steps_per_collision above {spc:.3g} (the errors fall as dt or dt^2)"
    return (f"dt = t_c/{spc:.3g} ({result['dt']:.3g} s) does not integrate a {kind} "
            f"collision accurately: {restitution}, elastic energy error "
            f"{100 * fig['energy_error']:.3g} % (limit {100 * ENERGY_TOL:g} %)"
            + (f"; {', '.join(others)} fail too" if others else "") + f"; {fix}")


def report(result: dict[str, Any]) -> list[str]:
    """The per-pair figures as table lines (the check's failure message ends with them)."""
    lines = [f"--- binary collisions ({result['phases']} phases; {INPUT_NAME}, {LOG_NAME}) ---"]
    for kind, f in result["pairs"].items():
        rest = "-" if f["restitution_error"] is None else f"{f['restitution_error']:.2e}"
        lines.append(f"{kind:12s} e_n {f['e_n']:.4f}  e_eff {f['e_eff_mean']:.4f} "
                     f"[{f['e_eff_min']:.4f}, {f['e_eff_max']:.4f}]  restitution error {rest}  "
                     f"elastic energy error {f['energy_error']:.2e}")
    return lines


def check_time_step(case: Case, workdir: str | Path, *,
                    lmp: str | None = None) -> dict[str, Any]:
    """collision_check that raises LammpsError('case <name>: integration check failed: ...')."""
    result = collision_check(case, workdir, lmp=lmp)
    if not result["passed"]:
        raise LammpsError("\n".join([f"case {case.name}: integration check failed: "
                                         f"{result['failure']}"] + report(result)))
    return result
