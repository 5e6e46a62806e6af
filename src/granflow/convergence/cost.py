"""What a run costs: atom-steps (granflow.config.sweep.derive), the conventional setting's, and
the wall and CPU seconds of the Snakemake benchmark files the plan names."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from granflow.convergence.settings import DEFAULT_SETTINGS


def conventional_parameters(flow: str, parameters: dict, conventional: dict | None = None) -> dict:
    """The scene's parameters at the conventional setting kn = 2e5 m g/d, dt = t_c/50."""
    from granflow.config.sweep import masses

    conv = {**DEFAULT_SETTINGS["conventional"], **(conventional or {})}
    p = dict(parameters)
    m = masses(flow, p)["small"]
    p["kn"] = float(conv["kn_mgd"]) * m * float(conv["g"]) / p["d"]
    p["steps_per_collision"] = float(conv["steps_per_collision"])
    p["dt"] = None
    return p


def atom_steps_of(flow: str, parameters: dict) -> float:
    from granflow.config.sweep import derive

    return float(derive(flow, parameters, where="convergence")["atom_steps"])


def conventional_atom_steps(flow: str, parameters: dict, conventional: dict | None = None) -> float:
    return atom_steps_of(flow, conventional_parameters(flow, parameters, conventional))


def read_benchmark(path: str | Path | None) -> dict[str, float]:
    """Wall (s) and CPU (cpu_time) seconds of a Snakemake benchmark tsv (mean over repeats)."""
    nan = {"s": float("nan"), "cpu_time": float("nan")}
    if path is None or not Path(path).exists():
        return nan
    with open(path) as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    if not rows:
        return nan
    out = {}
    for key in nan:
        vals = [float(r[key]) for r in rows if r.get(key) not in (None, "", "NA", "-")]
        out[key] = float(np.mean(vals)) if vals else float("nan")
    return out


def member_cost(member: dict) -> dict[str, float]:
    """Summed wall and CPU seconds of a member's jobs; simulate alone beside them."""
    b = {stage: read_benchmark(p) for stage, p in (member.get("benchmarks") or {}).items()}
    sim = b.get("simulate", {"s": float("nan"), "cpu_time": float("nan")})
    stages = list(b.values())
    wall = float(sum(x["s"] for x in stages)) if stages else float("nan")
    cpu = float(sum(x["cpu_time"] for x in stages)) if stages else float("nan")
    post = [x for k, x in b.items() if k != "simulate"]
    return {"wall_s": wall, "cpu_s": cpu, "wall_simulate_s": sim["s"], "cpu_simulate_s": sim["cpu_time"],
            "wall_post_s": float(sum(x["s"] for x in post)) if post else float("nan")}
