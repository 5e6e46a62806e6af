"""The convergence block (config `convergence:`): its keys and defaults, the choices and
their refined directions, the error metrics' names (docs/results/convergence.md, "Settings")."""

from __future__ import annotations

import copy
from typing import Any

from granflow.config import schema as _settings
from granflow.errors import InputError

PROFILE_FIELDS = ("vx", "phi", "mu", "I")
FIT_PARAMS = ("mu_s", "mu_2", "I_0")
ERROR_COLUMNS = tuple(f"rel_l2_{f}" for f in PROFILE_FIELDS) + tuple(f"rel_err_{q}" for q in FIT_PARAMS)
METRIC_COLUMN = {**{f: f"rel_l2_{f}" for f in PROFILE_FIELDS}, **{q: f"rel_err_{q}" for q in FIT_PARAMS}}

# parameter -> direction of the most refined run ("max": the largest value is refined)
REFINED = {
    "steps_per_collision": "max",
    "kappa": "max",
    "lx_d": "max",
    "ly_d": "max",
    "t_steady": "max",
    "t_sample": "max",
    "n_snapshots": "max",
    "width_d": "min",
}
# choice name -> (parameter, parameters that may change with it)
CHOICES = {
    "steps_per_collision": ("steps_per_collision", ("dt",)),
    "kappa": ("kappa", ("kn",)),
    "lateral": ("lx_d", ("ly_d",)),
    "t_steady": ("t_steady", ()),
    "t_sample": ("t_sample", ()),
    "n_snapshots": ("n_snapshots", ()),
    "cg_width": ("width_d", ()),
}
SIMULATION_PARAMETERS = ("steps_per_collision", "kappa", "lx_d", "ly_d", "t_steady", "t_sample",
                         "n_snapshots")

# the defaults are the schema's (workflow/schemas/config.schema.yaml, `convergence:`), which
# gives `metrics` none: its default, every field but I and every fit parameter, is here
DEFAULT_METRICS = ["vx", "phi", "mu", "mu_s", "mu_2", "I_0"]
DEFAULT_SETTINGS: dict[str, Any] = {**_settings.defaults("convergence"), "metrics": DEFAULT_METRICS}
DEFAULT_SETTINGS["conventional"] = {k: float(v) for k, v in DEFAULT_SETTINGS["conventional"].items()}


class ConvergenceError(InputError):
    """A convergence block that cannot be evaluated; the message names the scene and key."""


def settings_of(conv: dict | None) -> dict[str, Any]:
    """The convergence block's settings with the defaults filled in."""
    conv = conv or {}
    out = copy.deepcopy(DEFAULT_SETTINGS)
    for key, value in conv.items():
        if key == "flows":
            continue
        if key == "conventional":
            unknown = set(value or {}) - set(out["conventional"])
            if unknown:
                raise ConvergenceError(f"convergence.conventional: unknown key(s) {sorted(unknown)} "
                                       "(kn_mgd, steps_per_collision, g)")
            try:
                out["conventional"].update({k: float(v) for k, v in (value or {}).items()})
            except (TypeError, ValueError):
                raise ConvergenceError(f"convergence.conventional: numbers expected, got {value!r} "
                                       "(kn_mgd, steps_per_collision, g)") from None
        elif key in out:
            out[key] = value
        else:
            raise ConvergenceError(f"convergence.{key}: unknown key (known: flows, "
                                   f"{', '.join(sorted(DEFAULT_SETTINGS))})")
    unknown = [m for m in out["metrics"] if m not in METRIC_COLUMN]
    if unknown:
        raise ConvergenceError(f"convergence.metrics: unknown {unknown} (choose from {list(METRIC_COLUMN)})")
    if out["pareto_cost"] not in ("atom_steps", "cpu_s", "wall_s"):
        raise ConvergenceError("convergence.pareto_cost: atom_steps, cpu_s or wall_s")
    return out
