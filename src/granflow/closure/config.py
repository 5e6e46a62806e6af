"""The closure's settings: train config keys and defaults, tasks, what each model is told.

Tasks (``direction``): ``inverse`` = ``state`` (mu, p_star, phi, xi -> log10_I), ``forward``
(log10_I, phi, xi -> mu), ``stress`` and ``stress_v`` (see TASKS), and the
hybrids ``stress_ngf``, ``stress_v_ngf`` (granflow.closure.hybrid). Input names
are fields of dataset.nc (granflow.closure.data.field). ``resolve_config`` merges a user
config over DEFAULT_CONFIG and refuses unknown keys and values.
"""

from __future__ import annotations

from granflow.config import schema as _settings
from granflow.errors import InputError

# every key, its type, range and default: the config schema (workflow/schemas/
# config.schema.yaml, their one owner; granflow.config.schema reads it)
DEFAULT_CONFIG = _settings.defaults("train")

TASKS = {
    "inverse": (["mu", "p_star", "phi", "xi"], ["log10_I"]),
    "forward": (["log10_I", "phi", "xi"], ["mu"]),
    # what a continuum solver knows in a steady 1-D flow. `state` is today's
    # inverse task; `stress` adds the position in diameters and the DEM's I at both ends of
    # the profile (the information of NGF-bc); `stress_v` the velocity difference across
    # the profile instead (the information of NGF-velocity).
    "state": (["mu", "p_star", "phi", "xi"], ["log10_I"]),
    "stress": (["mu", "p_star", "z_d", "H_d", "bc_log10_I_lo", "bc_log10_I_hi"], ["log10_I"]),
    "stress_v": (["mu", "p_star", "z_d", "H_d", "log10_dv_star"], ["log10_I"]),
    # hybrid (granflow.closure.hybrid): the same information plus the NGF solution with it
    # (A fitted on the training cases), the nets learn the residual log10 I - log10 I_ngf
    "stress_ngf": (["mu", "p_star", "z_d", "H_d", "bc_log10_I_lo", "bc_log10_I_hi", "ngf_bc_log10_I"],
                   ["log10_I"]),
    "stress_v_ngf": (["mu", "p_star", "z_d", "H_d", "log10_dv_star", "ngf_v_log10_I"], ["log10_I"]),
}
# which boundary information each model gets (metrics.json "information")
INFORMATION = {
    "mu_I_couette": "mu pointwise; law calibrated on couette training cases, floor on all training cases",
    "mu_I": "mu pointwise; law and floor fitted on all training cases in log10 I",
    "ngf_bc": "mu(z), p(z), d, rho_p of the profile + the DEM's I at both ends (z_xi[0], z_xi[-1])",
    "ngf_v": "mu(z), p(z), d, rho_p of the profile + dv = vx[-1] - vx[0] across the profile "
             "(DEM); driven end shot, zero flux at the other",
    "mean": "nothing (mean training profile)",
}


def resolve_config(cfg: dict | None) -> dict:
    cfg = dict(cfg or {})
    cfg = cfg.get("train", cfg)
    unknown = set(cfg) - set(DEFAULT_CONFIG)
    if unknown:
        raise InputError(f"unknown train config key(s) {sorted(unknown)}; known: {sorted(DEFAULT_CONFIG)}")
    out = {**DEFAULT_CONFIG, **cfg}
    if out["direction"] not in TASKS:
        raise InputError(f"train.direction must be one of {sorted(TASKS)}, got {out['direction']!r}")
    ins, outs = TASKS[out["direction"]]
    out["inputs"] = list(out["inputs"] or ins)
    out["outputs"] = list(out["outputs"] or outs)
    if out["scheduler"] not in ("cosine", "step", "none"):
        raise InputError(f"train.scheduler must be cosine, step or none, got {out['scheduler']!r}")
    cv = out["cv_folds"]
    if not (cv == "loco" or (isinstance(cv, int) and (cv == 0 or cv >= 2))):
        raise InputError(f"train.cv_folds must be 0, an integer >= 2 or 'loco', got {cv!r}")
    bad = set(out["cv_grid"] or {}) - (set(DEFAULT_CONFIG) - {"cv_folds", "cv_grid", "cv_metric"})
    if bad:
        raise InputError(f"train.cv_grid names unknown or forbidden key(s) {sorted(bad)}")
    if out["cv_metric"] not in ("rel_l2", "goal"):
        raise InputError(f"train.cv_metric must be rel_l2 or goal, got {out['cv_metric']!r}")
    return out



# choices made after looking at test numbers: written into metrics.json
POST_HOC_CHOICES = [
    "2026-12-13: the 1 s sampling window of gravity_shear (chosen after test_interp numbers of the 0.25 s data)",
    "2026-12-13: train.loss_min_snr (a few variants looked at on test_interp before the CV grid was declared)",
    "2026-12-13: the arrested-case rule (dataset.arrested_I; the stopped chute moved the FNO's test error "
    "0.098 -> 0.140)",
    "NGF's boundary conditions (the DEM's fluidity at both ends) were chosen in a quick check after "
    "comparing zero-flux ends on test_interp (0.32 against 0.039); kept here as given",
    "hybrid (stress_ngf): one fit at the default settings was seen on test_interp before the CV grid of "
    "benchmarks/closure_hybrid.py was declared, and its post-hoc rows after the first choice's test numbers; "
    "the CV choice (the default settings) did not change",
]
