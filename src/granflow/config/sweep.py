"""Sweep configuration: validation, expansion into cases, derived contact quantities.

A config holds a list of *studies*. Each study names a flow, base parameters and the
parameters it varies; the cases are the cartesian product of the varied values times the
replicate seeds. Every case resolves to a full parameter set (SI units) plus derived
quantities (the contact law's closed forms):

    m_eff = m_i m_j / (m_i + m_j)                      (lightest pair: two small grains)
    gamma_n = 2 sqrt(kn/m_eff) |ln e| / sqrt(pi^2 + ln^2 e)   (e = restitution, lightest pair)
    t_c   = pi / sqrt(kn/m_eff - gamma_n^2/4)          (collision time)
    e_n   = exp(-gamma_n t_c / 2)                      (per pair; Hookean: differs by size)
    dt    = t_c / steps_per_collision                  (refused when dt > t_c/10)
    kappa = kn / (P_ref d)                             (stiffness number)
    delta/d ~ 1/kappa                                  (expected overlap)

P_ref is the plate stress P for plate flows (the wall stress P for the vertical chute) and
the basal weight of the bed,
rho_p phi_0 g cos(theta) H with phi_0 = 0.6, for the chute. LAMMPS' gran/hooke/history
damps with m_eff * gamma_n (pair_gran.rst), which is the convention used here.

Case names are `<study>/<k1>~<v1>_<k2>~<v2>_seed~<s>` with the varied keys in config
order and values printed with `%g`: readable and deterministic.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from granflow import yamlsafe
from granflow.config import basepack, trust
from granflow.config import case as caserecord
from granflow.config import schema as settings
from granflow.config.schema import ConfigError
from granflow.errors import InputError
from granflow.rheology import CHUTE_START, I_of_mu

FLOWS = ("couette", "gravity_shear", "chute", "bidisperse_shear", "vertical_chute")
PLATE_FLOWS = ("couette", "gravity_shear", "bidisperse_shear")  # a top plate driven at V
# flows whose top wall is a servo: a layer of frozen grains that moves along z only, under
# the normal stress P (the plate flows' plate; the vertical chute's second wall, at rest in x)
SERVO_FLOWS = PLATE_FLOWS + ("vertical_chute",)
GRAVITY_FLOWS = ("gravity_shear", "chute", "bidisperse_shear", "vertical_chute")
# flows whose walls are amorphous (granflow.config.basepack RSA layers), not square lattices
AMORPHOUS_WALL_FLOWS = ("chute", "vertical_chute")
PHI_0 = 0.6  # volume fraction assumed for the chute's basal pressure scale

# the parameter defaults are the schema's (workflow/schemas/config.schema.yaml, the one
# owner); a flow takes those of the parameters that apply to it
_FLOW_KEYS = {"V", "P", "g", "theta", "v_start", "size_ratio", "fraction_large", "wall_spacing_d",
              "walls"}
_PARAMETER_DEFAULTS = settings.defaults("parameters")
COMMON_DEFAULTS: dict[str, Any] = {k: v for k, v in _PARAMETER_DEFAULTS.items()
                                   if k not in _FLOW_KEYS}
FLOW_DEFAULTS: dict[str, dict[str, Any]] = {
    "couette": {k: _PARAMETER_DEFAULTS[k] for k in ("V", "P", "wall_spacing_d", "walls")},
    "gravity_shear": {k: _PARAMETER_DEFAULTS[k] for k in ("V", "P", "g", "wall_spacing_d", "walls")},
    "chute": {k: _PARAMETER_DEFAULTS[k] for k in ("theta", "v_start", "g")},
    "bidisperse_shear": {k: _PARAMETER_DEFAULTS[k]
                         for k in ("V", "P", "g", "size_ratio", "fraction_large", "wall_spacing_d",
                                   "walls")},
    "vertical_chute": {k: _PARAMETER_DEFAULTS[k] for k in ("P", "g")},
}

STEPS_PER_COLLISION_MIN = 10.0


schema_path = settings.schema_path


def validate_schema(config: dict) -> None:
    """Check `config` against workflow/schemas/config.schema.yaml; raise ConfigError."""
    settings.validate(config)


# the case record (its derived block computed once, by `derive`, in `expand`) and its
# case.yaml: granflow.config.case
Case = caserecord.Case


def applicable_parameters(flow: str) -> set[str]:
    keys = set(COMMON_DEFAULTS)
    if flow in PLATE_FLOWS:
        keys |= {"V", "P", "wall_spacing_d", "walls"}
    if flow in GRAVITY_FLOWS:
        keys |= {"g"}
    if flow == "chute":
        keys |= {"theta", "v_start"}
    if flow == "bidisperse_shear":
        keys |= {"size_ratio", "fraction_large"}
    if flow == "vertical_chute":
        keys |= {"P"}  # the servo wall's normal stress; no V (gravity drives it), walls RSA
    return keys


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return f"{value:g}"
    return str(value)


def masses(flow: str, p: dict[str, Any]) -> dict[str, float]:
    """Grain masses (kg): small (and base/plate, same diameter), large if bidisperse,
    lightest if polydisperse (diameter d (1 - polydispersity))."""
    m_small = p["rho_p"] * math.pi * p["d"] ** 3 / 6.0
    out = {"small": m_small}
    w = p.get("polydispersity") or 0.0
    if w:
        out["lightest"] = m_small * (1.0 - w) ** 3
    if flow == "bidisperse_shear":
        out["large"] = m_small * p["size_ratio"] ** 3
    return out


def gamma_n_for_restitution(kn: float, m_eff: float, e: float) -> float:
    """Damping rate (1/s) giving restitution e for a pair of effective mass m_eff."""
    ln_e = math.log(e)
    return 2.0 * math.sqrt(kn / m_eff) * abs(ln_e) / math.sqrt(math.pi**2 + ln_e**2)


def collision_time(kn: float, m_eff: float, gamma_n: float) -> float:
    """t_c = pi / sqrt(kn/m_eff - gamma_n^2/4) (LAMMPS' m_eff * gamma_n damping)."""
    w2 = kn / m_eff - gamma_n**2 / 4.0
    if w2 <= 0:
        return math.inf  # overdamped: no rebound
    return math.pi / math.sqrt(w2)


def reference_pressure(flow: str, p: dict[str, Any]) -> float:
    """Pressure scale P_ref (Pa) used by kappa = kn/(P_ref d)."""
    if flow in SERVO_FLOWS:
        return float(p["P"])
    height = p["h_d"] * p["d"]
    return p["rho_p"] * PHI_0 * p["g"] * math.cos(math.radians(p["theta"])) * height


def geometry(flow: str, p: dict[str, Any]) -> dict[str, Any]:
    """Box, lattice and particle counts (all lengths in m).

    Flowing grains start on a simple-cubic lattice of spacing a = 1.1 d_max whose cell
    count divides the periodic lengths exactly, jittered by less than (a - d_max)/2 in
    each direction, so no two grains overlap, across the periodic boundary included.
    The base (and the plate) is one square layer of grains of diameter d, spacing
    L / floor(L / (wall_spacing_d d)) >= wall_spacing_d d along each periodic length L (so
    it depends on the box: (1.056, 1.131) d in the polydisperse 10 x 8 d box, 1.0065 d in
    80 x 80 d), jittered in z by +-roughness*d; the chute's base is amorphous instead, a
    saturated random sequential adsorption layer in the same z range
    (granflow.config.basepack: a square lattice orders the monodisperse bed into layers that
    slide and accelerate). The vertical chute's two walls (the base at z_base, the servo
    wall at z_plate) are both such layers, of their own seeds; h_d is its channel width W.
    """
    d = p["d"]
    w = p.get("polydispersity") or 0.0
    d_max = d * p.get("size_ratio", 1.0) if flow == "bidisperse_shear" else d * (1.0 + w)
    a = 1.1 * d_max
    nx = max(2, round(p["lx_d"] * d / a))
    ny = max(2, round(p["ly_d"] * d / a))
    lx, ly = nx * a, ny * a
    wall = p["wall_spacing_d"] * d if flow in PLATE_FLOWS else d  # (unused where amorphous)
    nbx, nby = max(1, math.floor(lx / wall)), max(1, math.floor(ly / wall))
    v_small = math.pi * d**3 / 6.0
    if flow == "bidisperse_shear":
        f = p["fraction_large"]
        v_mean = v_small * ((1 - f) + f * p["size_ratio"] ** 3)
    else:
        v_mean = v_small * (1.0 + w * w)  # <(1 + w u)^3> for u uniform in [-1, 1]
    n_target = PHI_0 * lx * ly * p["h_d"] * d / v_mean
    nz = max(2, math.ceil(n_target / (nx * ny)))
    rough = p["roughness"] * d
    gap = 0.05 * d
    z_base = 0.5 * d + rough  # base centres in [0.5d, 0.5d + 2 rough]
    z1 = z_base + rough + 0.5 * d + 0.5 * d_max + gap  # first flowing layer
    z_top_centre = z1 + (nz - 1) * a
    z_plate = z_top_centre + 0.5 * d_max + gap + rough + 0.5 * d
    lz = (z_plate if flow in SERVO_FLOWS else z_top_centre) + 2.0 * d + 2 * rough
    n_base = nbx * nby
    n_plate = nbx * nby if flow in PLATE_FLOWS else 0
    if amorphous_walls(flow, p):
        n_base = len(chute_base_sites(lx, ly, p, z_base))
        if flow in SERVO_FLOWS:
            n_plate = len(wall_sites(lx, ly, p, z_plate))
    return {
        "lattice_spacing": a,
        "d_max": d_max,
        "d_pair_min": d * (1.0 - w),  # closest two grains of the overlap monitor's group touch
        "jitter": 0.45 * (a - d_max),
        "nx": nx, "ny": ny, "nz": nz,
        "lx": lx, "ly": ly, "lz": lz,
        "base_nx": nbx, "base_ny": nby,
        "base_dx": lx / nbx, "base_dy": ly / nby,
        "z_base": z_base, "z_fill_first": z1, "z_fill_last": z_top_centre,
        "z_plate": z_plate,
        "n_flow": nx * ny * nz,
        "n_base": n_base,
        "n_plate": n_plate,
    }


def amorphous_walls(flow: str, p: dict[str, Any]) -> bool:
    """Whether the case's walls are RSA layers (granflow.config.basepack): always on the chutes,
    on a plate flow when `walls` is "amorphous" (their density and disorder do not change
    with the box, as a square lattice of spacing L / floor(L / d) does)."""
    return flow in AMORPHOUS_WALL_FLOWS or p.get("walls") == "amorphous"


def chute_base_sites(lx: float, ly: float, p: dict[str, Any],
                     z_base: float) -> tuple[tuple[float, float, float], ...]:
    """Centres of the chute's amorphous base (granflow.config.basepack, seeded by the case)."""
    return basepack.rsa_layer(lx, ly, p["d"], z_base, p["roughness"], 1000 + int(p["seed"]))


def wall_sites(lx: float, ly: float, p: dict[str, Any],
               z_wall: float) -> tuple[tuple[float, float, float], ...]:
    """Centres of an amorphous servo wall or plate (the vertical chute's; a plate flow's with
    walls "amorphous"): an RSA layer like the base, of its own seed (3000 + seed, the
    plate's), at the wall's starting height z_wall."""
    return basepack.rsa_layer(lx, ly, p["d"], z_wall, p["roughness"], 3000 + int(p["seed"]))


def bagnold_guess(p: dict[str, Any]) -> dict[str, float]:
    """Initial chute profile: Bagnold's v(z) = (2 I/3d) sqrt(phi g cos theta) [h^1.5 - (h-z)^1.5]
    with I from mu(I) = tan(theta) on granflow.rheology.CHUTE_START (fitted so that the bed starts
    at the steady mean speed of this workflow's default chute grains; clipped to [1e-3, 0.5]),
    or the surface speed `v_start` where a case sets it. Only a starting point, not a result:
    the approach to steady flow relaxes over ~1 s, so a start 18 % slow (the first fit, to the
    surface speed) still creeps after 3 s in a 20 x 16 d box.
    """
    height = p["h_d"] * p["d"]
    scale = 2 / (3 * p["d"]) * math.sqrt(PHI_0 * p["g"] * math.cos(math.radians(p["theta"])))
    if p.get("v_start") is not None:
        v_surface = float(p["v_start"])
        return {"I": v_surface / (scale * height**1.5), "height": height, "v_surface": v_surface,
                "source": "v_start"}
    mu = math.tan(math.radians(p["theta"]))
    inertial = min(0.5, max(1e-3, float(I_of_mu(mu, **CHUTE_START))))
    return {"I": inertial, "height": height, "v_surface": scale * inertial * height**1.5,
            "source": "CHUTE_START"}


def wall_stress_ratio(p: dict[str, Any], geo: dict[str, Any]) -> float:
    """The vertical chute's sigma_xz / P at the walls in steady flow: the walls carry the
    bed's weight, half each, so tau_wall = M g / (2 Lx Ly) with M the flowing mass
    (n_flow grains of the mean volume): rho_p phi g W / (2 P) with phi W = PHI_0 h_d d up to
    the lattice's rounding. Above mu_s (~0.37) at the walls and below it in a central plug
    (|z - W/2| < W mu_s / (2 mu_wall)); well above ~0.5 the bed accelerates, as a chute
    steeper than ~26 deg."""
    w = p.get("polydispersity") or 0.0
    v_mean = math.pi * p["d"] ** 3 / 6.0 * (1.0 + w * w)
    mass = geo["n_flow"] * p["rho_p"] * v_mean
    return mass * p["g"] / (2.0 * p["P"] * geo["lx"] * geo["ly"])


def derive(flow: str, p: dict[str, Any], where: str = "") -> dict[str, Any]:
    """Derived quantities of a resolved parameter set; raises ConfigError when unsafe."""
    if flow == "bidisperse_shear" and p.get("polydispersity"):
        raise ConfigError(f"{where}: polydispersity = {p['polydispersity']:g} is for monodisperse "
                          "flows; a bidisperse_shear case sets its sizes by size_ratio and "
                          "fraction_large (polydispersity: 0)")
    m = masses(flow, p)
    p_ref = reference_pressure(flow, p)
    kn = p["kn"] if p.get("kn") else p["kappa"] * p_ref * p["d"]
    kappa = kn / (p_ref * p["d"])
    # restitution is that of two grains of diameter d; with polydispersity the time step
    # resolves the lightest pair (diameter d (1 - polydispersity)), whose e is a little lower
    gamma_n = gamma_n_for_restitution(kn, m["small"] / 2.0, p["restitution"])
    m_light = m.get("lightest", m["small"])
    m_eff = m_light / 2.0
    t_c = collision_time(kn, m_eff, gamma_n)
    e_pairs = {"small-small": p["restitution"]}
    if "lightest" in m:
        e_pairs["lightest"] = math.exp(-gamma_n * t_c / 2.0)
    if "large" in m:
        for name, (mi, mj) in {"small-large": (m["small"], m["large"]),
                               "large-large": (m["large"], m["large"])}.items():
            me = mi * mj / (mi + mj)
            e_pairs[name] = math.exp(-gamma_n * collision_time(kn, me, gamma_n) / 2.0)
    if p.get("dt"):
        dt = float(p["dt"])
    else:
        dt = t_c / p["steps_per_collision"]
    if dt > t_c / STEPS_PER_COLLISION_MIN and not p.get("unsafe_allow_large_dt"):
        raise ConfigError(
            f"{where}: time step dt = {dt:.3g} s is above t_c/10 = {t_c / 10:.3g} s "
            f"(t_c = {t_c:.3g} s for the lightest pair, m_eff = {m_eff:.3g} kg): "
            f"raise steps_per_collision to >= 10 or lower dt")
    g = p.get("g", 0.0)
    if flow == "chute":
        th = math.radians(p["theta"])
        gravity = [g * math.sin(th), 0.0, -g * math.cos(th)]
    elif flow == "vertical_chute":
        gravity = [g, 0.0, 0.0]  # along the walls, +x: the flow direction
    elif flow in GRAVITY_FLOWS:
        gravity = [0.0, 0.0, -g]
    else:
        gravity = [0.0, 0.0, 0.0]
    geo = geometry(flow, p)
    n_steps = {k: int(math.ceil(p[f"t_{k}"] / dt)) for k in ("prepare", "steady", "sample")}
    sample_every = max(1, n_steps["sample"] // p["n_snapshots"])
    n_steps["sample"] = sample_every * p["n_snapshots"]
    n_total = geo["n_flow"] + geo["n_base"] + geo["n_plate"]
    extra = {}
    if flow == "chute":
        extra["bagnold_guess"] = bagnold_guess(p)
    if flow == "vertical_chute":
        extra["mu_wall"] = wall_stress_ratio(p, geo)
    return {
        **extra,
        "kn": kn,
        "kt": p["kt_ratio"] * kn,
        "gamma_n": gamma_n,
        "gamma_t": p["gamma_t_ratio"] * gamma_n,
        "m_small": m["small"],
        "m_large": m.get("large"),
        "m_eff": m_eff,
        "t_c": t_c,
        "e_n": e_pairs,
        "dt": dt,
        "steps_per_collision": t_c / dt,
        "kappa": kappa,
        "p_ref": p_ref,
        "overlap_expected_d": 1.0 / kappa,
        "gravity": gravity,
        "geometry": geo,
        "n_particles": n_total,
        "n_flowing": geo["n_flow"],
        "frozen_types": [3, 4],
        "steps": n_steps,
        "sample_every": sample_every,
        "atom_steps": n_total * sum(n_steps.values()),
    }


def _resolve(study: dict, defaults: dict, values: dict, seed: int,
             index: int = 0) -> tuple[dict, dict]:
    """A case's parameters, and where each came from (for messages)."""
    flow = study["flow"]
    p = dict(COMMON_DEFAULTS)
    p.update(FLOW_DEFAULTS[flow])
    origin = {k: f"{k} (default)" for k in p}
    allowed = applicable_parameters(flow)
    for source_name, source in (("defaults", defaults), ("base", study.get("base") or {}),
                                ("vary", values)):
        for key, value in source.items():
            if key not in allowed:
                if source_name == "defaults":
                    continue  # shared defaults may name keys other flows use
                raise ConfigError(
                    f"config studies[{index}] (study {study['name']!r}).{source_name}.{key} = "
                    f"{value!r}: parameter {key!r} does not apply to flow {flow!r} (it takes "
                    f"{', '.join(sorted(allowed))})")
            p[key] = value
            origin[key] = f"{source_name}.{key}"
    p["seed"] = seed
    return p, origin


def _caps(config: dict) -> tuple[int, float]:
    top = settings.defaults("top")
    return (config.get("max_particles", top["max_particles"]),
            config.get("max_atom_steps", top["max_atom_steps"]))


def expand(config: dict) -> list[Case]:
    """Validate `config` and return its cases in a deterministic order.

    Every case is validated again after expansion (defaults + base + vary) against the
    parameter schema, its derived quantities are computed (dt against t_c/10), and its
    size is held against `max_particles` and `max_atom_steps`: all before any job."""
    settings.validate(config)
    defaults = config.get("defaults") or {}
    cg_top = settings.merge(settings.defaults("coarse_grain"), config.get("coarse_grain") or {})
    max_particles, max_atom_steps = _caps(config)
    cases: list[Case] = []
    names: set[str] = set()
    study_names: set[str] = set()
    for index, study in enumerate(config["studies"]):
        if study["name"] in study_names:
            raise ConfigError(f"config studies: study name {study['name']!r} is used twice")
        study_names.add(study["name"])
        at = f"config studies[{index}] (study {study['name']!r})"
        if not trust.STUDY_RE.fullmatch(study["name"]):  # the schema's pattern, in full
            raise ConfigError(f"{at}.name = {study['name']!r}: a study name must full-match "
                              f"{trust.STUDY_RE.pattern}")
        seen: dict[tuple[int, ...], int] = {}
        for j, seed in enumerate(study.get("seeds") or [1]):
            try:
                key = trust.lammps_seeds(trust.check_seed(seed, at, f"seeds[{j}]"))
            except InputError as exc:
                raise ConfigError(str(exc)) from None
            if key in seen:
                raise ConfigError(f"{at}.seeds[{j}] = {seed!r}: gives the same LAMMPS seeds as "
                                  f"seed {seen[key]!r} (a duplicate replicate)")
            seen[key] = seed
        vary = study.get("vary") or {}
        keys = list(vary)
        for combo in itertools.product(*(vary[k] for k in keys)):
            values = dict(zip(keys, combo))
            for seed in study.get("seeds") or [1]:
                params, origin = _resolve(study, defaults, values, seed, index)
                label = "_".join([f"{k}~{_fmt(v)}" for k, v in values.items()]
                                 + [f"seed~{seed}"])
                name = f"{study['name']}/{label}"
                where = f"config studies[{index}] (study {study['name']!r}) case {name}"
                if name in names:
                    raise ConfigError(f"{where}: the case name occurs twice")
                names.add(name)
                settings.check_parameters(params, where, lambda k: origin.get(k, k))
                # a key left null (lateral_cell_d) is left out: the coarse_grain rule's params
                # of a config that does not use it stay those from before the key existed
                cg = {k: v for k, v in settings.merge(cg_top, study.get("coarse_grain") or {}).items()
                      if v is not None}
                try:  # raises ConfigError on unsafe settings, before any job
                    dv = derive(study["flow"], params, where=f"case {name}")
                except ConfigError as exc:
                    raise ConfigError(f"config studies[{index}] (study {study['name']!r}) {exc}") \
                        from None
                except ArithmeticError as exc:  # a combination the ranges let through
                    raise ConfigError(f"{where}: its parameters give no finite derived "
                                      f"quantities ({exc})") from None
                bad = [k for k in ("kn", "gamma_n", "t_c", "dt", "kappa")
                       if not math.isfinite(dv[k]) or dv[k] < 0]
                if bad:
                    raise ConfigError(f"{where}: derived {', '.join(bad)} not finite "
                                      f"({', '.join(f'{k} = {dv[k]:g}' for k in bad)})")
                if dv["n_particles"] > max_particles:
                    raise ConfigError(
                        f"{where}: {dv['n_particles']} grains exceed max_particles = "
                        f"{max_particles:g} (lx_d, ly_d, h_d = {params['lx_d']:g}, "
                        f"{params['ly_d']:g}, {params['h_d']:g}); raise max_particles in the "
                        "config to run it")
                if dv["atom_steps"] > max_atom_steps:
                    raise ConfigError(
                        f"{where}: {dv['atom_steps']:.3g} atom-steps exceed max_atom_steps = "
                        f"{max_atom_steps:.3g} ({dv['n_particles']} grains x "
                        f"{sum(dv['steps'].values())} steps); raise max_atom_steps in the "
                        "config to run it")
                cases.append(Case(name=name, study=study["name"], flow=study["flow"], seed=seed,
                                  parameters=params, varied=values, coarse_grain=cg,
                                  derived=dv))
    return cases


def load(path: str | Path) -> dict:
    """Read a config file within granflow.yamlsafe's bounds (size, UTF-8, nesting depth,
    aliases); a missing file, a YAML error or a bound passed is a ConfigError naming it."""
    try:
        config = yamlsafe.load_file(path, "config")
    except InputError as exc:
        raise ConfigError(str(exc)) from None
    if not isinstance(config, dict):
        raise ConfigError(f"{path}: a config must be a mapping with a `studies` list")
    return config


def resolve(path: str | Path, *, default_config: bool = True) -> dict:
    """The config the workflow runs for `snakemake --configfile path`: the file merged
    over config/config.yaml (the Snakefile's `configfile:`), unless default_config=False."""
    config = load(path)
    if default_config and Path(path).resolve() != settings.default_config_path().resolve():
        config = settings.with_default_config(config)
    return config


def write_case_yaml(case: Case, path: str | Path) -> None:
    """case.yaml of `case` (= case.simulation().to_yaml(path), as the case_yaml rule writes)."""
    case.simulation().to_yaml(path)
