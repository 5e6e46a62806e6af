"""Resolving a `convergence:` block against the expanded cases: per scene the reference,
its replicates and per choice the members, with the files each is read from (given by
the caller: in the workflow, the patterns its rules declare) and the CG-width jobs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from granflow.convergence.compare import pick_refined
from granflow.convergence.cost import conventional_atom_steps
from granflow.convergence.settings import CHOICES, REFINED, ConvergenceError, settings_of

STAGES = ("simulate", "parse", "coarse_grain")  # a run's costed jobs, in order


@dataclass(frozen=True)
class Files:
    """Where the report reads each member from: `str.format` patterns owned by the caller.

    profiles, benchmarks[stage]: with {case} (a case name, study/tag); cg_profiles,
    cg_benchmark: with {scene} and {width} (width_tag). The workflow passes its rules'
    declared outputs and benchmarks (workflow/rules/convergence.smk); `granflow
    convergence` reads a finished results folder with `Files.under(results)`.
    """

    profiles: str
    cg_profiles: str
    cg_benchmark: str
    benchmarks: dict[str, str] = field(default_factory=dict)

    @classmethod
    def under(cls, results: str) -> "Files":
        """The results layout of docs/outputs.md below `results`, for the command line."""
        return cls(profiles=f"{results}/runs/{{case}}/profiles.nc",
                   cg_profiles=f"{results}/convergence/{{scene}}/cg_width~{{width}}/profiles.nc",
                   cg_benchmark=f"{results}/benchmarks/convergence_cg/{{scene}}/cg_width~{{width}}.tsv",
                   benchmarks={s: f"{results}/benchmarks/{s}/{{case}}.tsv" for s in STAGES})


def fmt(v) -> str:
    """A table cell: floats to 6 significant digits, NaN as nan."""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)



def _norm_choice(scene: str, choice: str, spec) -> dict:
    if isinstance(spec, list):
        spec = {"studies": spec}
    spec = dict(spec or {})
    default_param, default_also = CHOICES.get(choice, (choice, ()))
    parameter = spec.get("parameter", default_param)
    out = {
        "parameter": parameter,
        "also": list(spec.get("also", default_also)),
        "refined": spec.get("refined", REFINED.get(parameter)),
        "studies": list(spec.get("studies", [])),
        "widths": [float(w) for w in spec.get("widths", [])],
    }
    if out["refined"] not in ("max", "min"):
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: say `refined: max` or "
                               f"`refined: min` for parameter {parameter!r}")
    if parameter == "width_d":
        if not out["widths"]:
            raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: list `widths` (CG widths in d)")
    elif not out["studies"]:
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: list the `studies` that vary "
                               f"{parameter!r}")
    unknown = set(spec) - {"parameter", "also", "refined", "studies", "widths"}
    if unknown:
        raise ConvergenceError(f"convergence.flows.{scene}.choices.{choice}: unknown key(s) {sorted(unknown)}")
    return out


def _value(case, parameter: str) -> float:
    # the configured number where it sets the choice; the derived one where kn or dt override it
    if parameter == "kappa" and case.parameters.get("kn"):
        return float(case.derived["kappa"])
    if parameter == "steps_per_collision" and case.parameters.get("dt"):
        return float(case.derived["steps_per_collision"])
    return float(case.parameters[parameter])


def _setting(case, parameter: str, also: list[str]) -> str:
    """'lx_d=9, ly_d=8': the choice's parameter and its companions that are set."""
    keys = [parameter, *also]
    return ", ".join(f"{k}={fmt(case.parameters[k])}" for k in keys if case.parameters.get(k) is not None)


def width_tag(width: float) -> str:
    return f"{width:g}"


def plan(conv: dict, cases, files: Files) -> dict:
    """Resolve a convergence block against the expanded cases (granflow.config.sweep.expand).

    Returns plain data (JSON-able): per scene the reference case, its replicates, and per
    choice the members with their value, profiles.nc, benchmark files and atom-steps;
    plus the CG jobs the workflow must run. The file names come from `files` (the
    caller's: the workflow's rules declare them); the plan only fills them in. Raises
    ConvergenceError when a choice study changes anything but its parameter, or a
    reference study varies a parameter.
    """
    if isinstance(cases, dict):
        cases = list(cases.values())
    settings = settings_of(conv)
    by_study: dict[str, list] = {}
    for c in cases:
        by_study.setdefault(c.study, []).append(c)
    flows = (conv or {}).get("flows") or {}
    if not flows:
        raise ConvergenceError("convergence.flows: name at least one scene (flow label -> reference, choices)")
    scenes: dict[str, Any] = {}
    cg_jobs: list[dict] = []
    for label, spec in flows.items():
        scenes[label] = _scene(label, spec or {}, by_study, files, settings, cg_jobs)
    return {"settings": settings, "scenes": scenes, "cg_jobs": cg_jobs}


# The stages of plan: per scene (_scene) its reference and per choice its members: widths of
# the reference's own coarse-graining (_width_members) or the runs of the choice's studies
# (_run_members).


def _paths(case, files: Files) -> dict:
    return {"profiles": files.profiles.format(case=case.name),
            "benchmarks": {stage: pattern.format(case=case.name)
                           for stage, pattern in files.benchmarks.items()}}


def _scene(label: str, spec: dict, by_study: dict, files: Files, settings: dict, cg_jobs: list[dict]) -> dict:
    """One scene: its reference (one parameter point, its seeds the replicates) and its
    choices with their members; the width choices' CG jobs are appended to `cg_jobs`."""
    where = f"convergence.flows.{label}"
    ref_study = spec.get("reference", f"{label}_ref")
    refs = sorted(by_study.get(ref_study, []), key=lambda c: c.seed)
    if not refs:
        raise ConvergenceError(f"{where}.reference: no study named {ref_study!r} in `studies`")
    if any(c.varied for c in refs):
        raise ConvergenceError(f"{where}.reference: study {ref_study!r} varies "
                               f"{sorted(refs[0].varied)}; the reference is one parameter point "
                               "(replicates come from `seeds`)")
    ref = refs[0]
    flow = ref.flow
    ref_member = {"id": ref.name, "case": ref.name, "kind": "run", "is_reference": True,
                  "atom_steps": float(ref.derived["atom_steps"]), "parameters": dict(ref.parameters),
                  **_paths(ref, files)}
    choices: dict[str, Any] = {}
    for choice, cspec in (spec.get("choices") or {}).items():
        c = _norm_choice(label, choice, cspec)
        if c["parameter"] == "width_d":
            members = _width_members(label, ref, ref_member, c, files, cg_jobs)
        else:
            members = _run_members(f"{where}.choices.{choice}", ref, ref_member, c, by_study, files)
        values = [m["value"] for m in members]
        try:
            refined = pick_refined(values, c["refined"])
        except ConvergenceError as exc:
            raise ConvergenceError(f"{where}.choices.{choice}: {exc}") from None
        choices[choice] = {**c, "members": members, "refined_index": refined}
    if not choices:
        raise ConvergenceError(f"{where}.choices: name at least one choice")
    return {
        "flow": flow,
        "reference": ref_member,
        "replicates": [{"case": r.name, **_paths(r, files)} for r in refs],
        "parameters": dict(ref.parameters),
        "coarse_grain": dict(ref.coarse_grain),
        "conventional_atom_steps": conventional_atom_steps(flow, ref.parameters, settings["conventional"]),
        "choices": choices,
    }


def _width_members(label: str, ref, ref_member: dict, c: dict, files: Files, cg_jobs: list[dict]) -> list[dict]:
    """The reference coarse-grained at each width of the choice (the reference's own width first)."""
    ref_w = float(ref.coarse_grain.get("width_d", 1.0))
    members = [{**ref_member, "value": ref_w, "setting": f"width_d={ref_w:g}"}]
    for w in c["widths"]:
        if math.isclose(w, ref_w):
            continue
        tag = width_tag(w)
        prof = files.cg_profiles.format(scene=label, width=tag)
        members.append({
            "id": f"{ref.name}@cg_width~{tag}", "case": ref.name, "kind": "cg", "is_reference": False,
            "value": w, "setting": f"width_d={w:g}", "atom_steps": ref_member["atom_steps"],
            "profiles": prof, "parameters": ref_member["parameters"],
            # the reference's runs up to its particles, then its own coarse-graining
            "benchmarks": {**{s: f for s, f in ref_member["benchmarks"].items()
                              if s in ("simulate", "parse")},
                           "coarse_grain": files.cg_benchmark.format(scene=label, width=tag)},
        })
        cg_jobs.append({"scene": label, "width": tag, "case": ref.name, "profiles": prof})
    return members


def _run_members(where: str, ref, ref_member: dict, c: dict, by_study: dict, files: Files) -> list[dict]:
    """The reference and every run of the choice's studies, each checked to differ from the
    reference in the choice's parameter only (and what it carries along)."""
    param = c["parameter"]
    flow = ref.flow
    members = [{**ref_member, "value": _value(ref, param), "setting": _setting(ref, param, c["also"])}]
    allowed = {param, *c["also"], "seed", "ranks"}  # ranks: same physics, other cost
    if param == "kappa":
        allowed |= {"kn"}
    if param == "steps_per_collision":
        allowed |= {"dt"}
    for study in c["studies"]:
        if study not in by_study:
            raise ConvergenceError(f"{where}: no study named {study!r} in `studies`")
        for case in by_study[study]:
            if case.flow != flow:
                raise ConvergenceError(f"{where}: study {study!r} is flow "
                                       f"{case.flow!r}, the reference is {flow!r}")
            diff = sorted(k for k in set(case.parameters) | set(ref.parameters)
                          if case.parameters.get(k) != ref.parameters.get(k) and k not in allowed)
            if diff:
                raise ConvergenceError(
                    f"{where}: case {case.name} differs from the reference "
                    f"{ref.name} in {diff}, not only in {param!r}: vary one choice at a time")
            if case.coarse_grain != ref.coarse_grain:
                raise ConvergenceError(f"{where}: case {case.name} coarse-grains "
                                       "differently from the reference")
            members.append({
                "id": case.name, "case": case.name, "kind": "run", "is_reference": False,
                "value": _value(case, param),
                "setting": _setting(case, param, c["also"]),
                "atom_steps": float(case.derived["atom_steps"]),
                "parameters": dict(case.parameters), **_paths(case, files)})
    return members


def plan_inputs(p: dict) -> dict[str, list[str]]:
    """Every file the report reads, grouped (profiles, benchmarks), deduplicated, ordered."""
    profiles, benches = [], []
    for scene in p["scenes"].values():
        for r in scene["replicates"]:
            profiles.append(r["profiles"])
            benches += list(r["benchmarks"].values())
        for ch in scene["choices"].values():
            for m in ch["members"]:
                profiles.append(m["profiles"])
                benches += list(m["benchmarks"].values())
    return {"profiles": list(dict.fromkeys(profiles)), "benchmarks": list(dict.fromkeys(benches))}
