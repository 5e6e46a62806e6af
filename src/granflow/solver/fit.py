"""Fitting the solver's closures on the training cases of a dataset.nc, and only on them.

Everything here reads the training split (dataset.nc ``split == "train"``) and nothing
else; the cases a closure is scored on never enter a fit.

1. ``phi_law``: phi = phi_c - a I, least squares in phi on every training point of
   dataset.nc (wall layers cut, all flows).
2. ``normal_ratio``: c = p / (-sigma_zz), the median over the same points (the DEM's
   normal-stress differences: the solver's balance gives sigma_zz, the laws speak of the
   mean pressure p).
3. The local law, calibrated as the field does on homogeneous shear: the couette training
   points of dataset.nc, least squares in mu (not in log10 I). The Jop et al. (2006) form
   is fitted with all three numbers first; where the data leave I_0 or mu_2 unconstrained
   (1-sigma error above half the value: the couette training range of I is narrow), mu_2 -
   mu_s is fixed at the glass-bead value of Jop et al., tan 32.76 - tan 20.9 = 0.2616, and
   mu_s, I_0 fitted (``jop``, the closure ``local``); the linear law mu = mu_s + b I is
   fitted on the same points (``local_linear``; NGF's local limit, its mu_s and b).
4. End to end, in the solver: each closure's free numbers minimise the mean over training
   cases of granflow.solver.evaluate.loss (vx over 0.05 U and log10 I over 0.25 decades,
   squared, over the whole DEM bed) by bounded Powell from a stated start:
   - ``local``, ``local_linear``: the two wall slip coefficients (lattice and amorphous
     walls), once for each slip law (navier, friction: granflow.solver.closures.WallLaw);
   - ``ngf``: A and the two slip coefficients, for each slip law with zero-flux and with
     the ``local`` wall fluidity;
   the lowest training loss picks the wall law of each closure. The coefficient of a wall
   kind that no training case has (the amorphous walls when the chute is left out) is
   held at its start.
   A case with no steady solution adds a loss of FAILED_LOSS.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.optimize import curve_fit, minimize

from granflow import rheology as rh
from granflow.config import case as caserecord
from granflow.errors import InputError
from granflow.solver import evaluate
from granflow.solver.closures import (
    LocalClosure,
    NGFClosure,
    PhiLaw,
    WallLaw,
    from_params,
)
from granflow.solver.core import NoSteadySolution, solve_profile
from granflow.solver.spec import FlowSpec

JOP_DMU = rh.JOP_2006["mu_2"] - rh.JOP_2006["mu_s"]   # 0.2616
UNCONSTRAINED_REL = 0.5
FAILED_LOSS = 1.0e4
SLIP_BOUNDS = (0.0, 20.0)
A_BOUNDS = (0.05, 3.0)
A_START = 0.5


@dataclass
class DemCase:
    """One case of the dataset: its record, what the solver knows, and its DEM profile."""

    name: str
    flow: str
    split: str
    case: caserecord.Case
    spec: FlowSpec
    dem: dict


def load_cases(dataset: str | Path, runs: str | Path | None = None,
               splits: tuple | None = None) -> list[DemCase]:
    """The cases of dataset.nc (those in ``splits``, all by default) with case.yaml and
    profiles.nc from ``runs`` (default: the runs folder beside the dataset folder)."""
    dataset = Path(dataset)
    if not dataset.is_file():
        raise InputError(f"{dataset}: no such file (a dataset.nc)")
    runs = Path(runs) if runs else dataset.parent.parent / "runs"
    with xr.open_dataset(dataset, decode_times=False) as ds:
        names = [str(v) for v in ds["case_name"].values]
        flows = [str(v) for v in ds["flow"].values]
        split = [str(v) for v in ds["split"].values]
    out = []
    for name, flow, sp in zip(names, flows, split):
        if splits and sp not in splits:
            continue
        folder = runs / name
        case = caserecord.Case.from_yaml(folder / "case.yaml")
        spec = FlowSpec.from_case(case)
        out.append(DemCase(name, flow, sp, case, spec, evaluate.dem_profile(folder / "profiles.nc", spec)))
    return out


def _train_points(dataset: Path):
    with xr.open_dataset(dataset, decode_times=False) as ds:
        tr = np.asarray(ds["split"].values).astype(str) == "train"
        if not tr.any():
            raise InputError(f"{dataset}: no case in split 'train'")
        flows = np.asarray(ds["flow"].values).astype(str)
        get = {k: np.asarray(ds[k].values, float) for k in ("mu", "I", "phi", "p", "sigma_zz")}
    return tr, flows, get


def fit_phi_law(tr, f) -> dict:
    x, y = f["I"][tr].ravel(), f["phi"][tr].ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    A = np.stack([np.ones(ok.sum()), -np.maximum(x[ok], 0.0)], axis=1)
    (phi_c, a), *_ = np.linalg.lstsq(A, y[ok], rcond=None)
    res = y[ok] - A @ np.array([phi_c, a])
    return {"phi_c": float(phi_c), "a": float(a), "n_points": int(ok.sum()),
            "rms": float(np.sqrt(np.mean(res ** 2)))}


def fit_normal_ratio(tr, f) -> dict:
    with np.errstate(divide="ignore", invalid="ignore"):
        r = f["p"][tr] / -f["sigma_zz"][tr]
    r = r[np.isfinite(r) & (r > 0)]
    return {"normal_ratio": float(np.median(r)), "q10": float(np.percentile(r, 10)),
            "q90": float(np.percentile(r, 90)), "n_points": int(r.size)}


def fit_local_laws(tr, flows, f, calib_flows=("couette",)) -> dict:
    """Step 3 of the module docstring: {"linear": ..., "jop_free": ..., "jop": ...}."""
    sel = tr & np.isin(flows, calib_flows)
    mu, I = f["mu"][sel].ravel(), f["I"][sel].ravel()
    ok = np.isfinite(mu) & np.isfinite(I) & (I > 0)
    if ok.sum() < 4:
        raise InputError(f"local law: fewer than 4 training points of flow(s) {list(calib_flows)}")
    x, y = I[ok], mu[ok]
    lin = rh.fit_linear_law(y, x)
    out = {"calibration_flows": list(calib_flows), "I_range": [float(x.min()), float(x.max())],
           "linear": lin}
    try:
        p3, c3 = curve_fit(rh.mu_of_I, x, y, p0=list(rh.JOP_2006.values()),
                           bounds=([0, 0, 1e-6], [2, 5, 1e3]), maxfev=20000)
        e3 = np.sqrt(np.clip(np.diag(c3), 0, None))
        free = {"mu_s": float(p3[0]), "mu_2": float(p3[1]), "I_0": float(p3[2]),
                "mu_s_err": float(e3[0]), "mu_2_err": float(e3[1]), "I_0_err": float(e3[2])}
        unconstrained = bool(e3[2] > UNCONSTRAINED_REL * p3[2]
                             or e3[1] - e3[0] > UNCONSTRAINED_REL * (p3[1] - p3[0]))
    except RuntimeError as exc:
        free, unconstrained = {"failed": str(exc)}, True
    out["jop_free"] = {**free, "unconstrained": unconstrained}
    if unconstrained:
        fixed = lambda I_, ms, i0: rh.mu_of_I(I_, ms, ms + JOP_DMU, i0)
        p2, c2 = curve_fit(fixed, x, y, p0=[lin["mu_s"], JOP_DMU / max(lin["b"], 1e-3)],
                           bounds=([0, 1e-6], [2, 1e3]), maxfev=20000)
        e2 = np.sqrt(np.clip(np.diag(c2), 0, None))
        res = y - fixed(x, *p2)
        out["jop"] = {"mu_s": float(p2[0]), "mu_2": float(p2[0] + JOP_DMU), "I_0": float(p2[1]),
                      "mu_s_err": float(e2[0]), "I_0_err": float(e2[1]),
                      "mu_2_minus_mu_s_fixed": JOP_DMU, "rms": float(np.sqrt(np.mean(res ** 2)))}
    else:
        res = y - rh.mu_of_I(x, free["mu_s"], free["mu_2"], free["I_0"])
        out["jop"] = {**free, "rms": float(np.sqrt(np.mean(res ** 2)))}
    return out


def training_loss(closure, cases: list[DemCase], *, per_case: bool = False):
    losses = {}
    for c in cases:
        try:
            prof = solve_profile(c.spec, closure)
            losses[c.name] = evaluate.loss(evaluate.compare(prof, c.dem, c.spec.d_mean))
        except NoSteadySolution:
            losses[c.name] = FAILED_LOSS
    mean = float(np.mean(list(losses.values())))
    return (mean, losses) if per_case else mean


def _fit(make, x0, bounds, cases, free=None, maxfev=400):
    """Bounded Powell on the training loss of closure make(x), over the entries ``free``
    (default all; the others stay at x0)."""
    x0 = np.asarray(x0, float)
    free = np.arange(x0.size) if free is None else np.asarray(free)
    lo, hi = (np.array(b, float)[free] for b in zip(*bounds))

    def full(y):
        x = x0.copy()
        x[free] = np.clip(y, lo, hi)
        return x

    cost = lambda y: training_loss(make(full(y)), cases)
    r = minimize(cost, x0[free], method="Powell", bounds=list(zip(lo, hi)),
                 options={"xtol": 1e-3, "ftol": 1e-5, "maxfev": maxfev})
    return full(r.x), float(r.fun), int(r.nfev)


def fit_all(dataset: str | Path, runs: str | Path | None = None, *, exclude_flows=(),
            maxfev: int = 400, log=print) -> dict:
    """Every fit of the module docstring on the training cases (less those of
    ``exclude_flows``: a leave-one-flow-out fold; ``maxfev``: the most loss evaluations of
    each Powell fit); a closures.json record:
    {"closures": {name: params}, "fits": {...}, "training_cases": [...]}."""
    dataset = Path(dataset)
    tr, flows, f = _train_points(dataset)
    tr = tr & ~np.isin(flows, list(exclude_flows))  # along case; f[...][tr] picks whole cases
    phi_fit = fit_phi_law(tr, f)
    ratio = fit_normal_ratio(tr, f)
    laws = fit_local_laws(tr, flows, f)
    phi = PhiLaw(phi_fit["phi_c"], phi_fit["a"])
    c = ratio["normal_ratio"]
    cases = [c_ for c_ in load_cases(dataset, runs, splits=("train",)) if c_.flow not in exclude_flows]
    log(f"fit: {len(cases)} training cases; phi_c {phi.phi_c:.4f} a {phi.a:.4f}; "
        f"p/(-sigma_zz) {c:.4f}")
    slip0 = {"navier": (1.0, 1.0), "friction": (2.0, 2.0)}
    # a wall kind no training case has keeps its starting coefficient (nothing constrains it)
    kinds = {w for c_ in cases for w in c_.spec.walls if w}
    held = [k for k in ("lattice", "amorphous") if k not in kinds]
    sb = [SLIP_BOUNDS, SLIP_BOUNDS]

    def wall(x, fluidity="flux", law="navier"):
        return WallLaw(slip_coef={"lattice": float(x[0]), "amorphous": float(x[1])},
                       fluidity=fluidity, slip_law=law)

    j, lin = laws["jop"], laws["linear"]
    closures, fits = {}, {}
    makers = {
        "local": lambda x, fl, law: LocalClosure(
            law="jop", mu_s=j["mu_s"], mu_2=j["mu_2"], I_0=j["I_0"], phi_law=phi,
            wall=wall(x, fl, law), normal_ratio=c, name="local"),
        "local_linear": lambda x, fl, law: LocalClosure(
            law="linear", mu_s=lin["mu_s"], b=lin["b"], phi_law=phi, wall=wall(x, fl, law),
            normal_ratio=c, name="local_linear"),
        "ngf": lambda x, fl, law: NGFClosure(
            mu_s=lin["mu_s"], b=lin["b"], A=float(x[2]), phi_law=phi, wall=wall(x, fl, law),
            normal_ratio=c, name="ngf"),
    }
    for name, make in makers.items():
        # a local closure has no fluidity condition: only the slip law is chosen
        options = [(fl, law) for fl in (("flux", "local") if name == "ngf" else ("flux",))
                   for law in ("navier", "friction")]
        best = None
        for fl, law in options:
            x0 = slip0[law] + ((A_START,) if name == "ngf" else ())
            bounds = sb + ([A_BOUNDS] if name == "ngf" else [])
            free = [i for i, k in enumerate(("lattice", "amorphous")) if k in kinds] + \
                ([2] if name == "ngf" else [])
            x, L, nfev = _fit(lambda x_, fl=fl, law=law, mk=make: mk(x_, fl, law), x0, bounds,
                              cases, free, maxfev)
            key = f"{name}[{law}{', ' + fl + ' walls' if name == 'ngf' else ''}]"
            fits[key] = {"x": x.tolist(), "train_loss": L, "n_evaluations": nfev,
                         "start": list(x0), "bounds": [list(b) for b in bounds],
                         "held_at_start": held}
            log(f"fit {key}: {f'A {x[2]:.4f}, ' if name == 'ngf' else ''}slip coefficients "
                f"{x[:2].round(3).tolist()}, training loss {L:.4g} ({nfev} evaluations)")
            if best is None or L < best[0]:
                best = (L, make(x, fl, law).params(), key)
        closures[name] = best[1]
        fits[name] = {"chosen": best[2], "train_loss": best[0],
                      "rule": "the lowest training loss of the wall-law options"}
    per = {name: training_loss(from_params(p, name), cases, per_case=True)[1]
           for name, p in closures.items()}
    return {"closures": closures,
            "fits": {"phi_law": phi_fit, "normal_ratio": ratio, "local_laws": laws, **fits,
                     "train_loss_per_case": per, "loss": {"vx_scale_U": evaluate.VX_SCALE,
                                                          "log10_I_scale": evaluate.LOG_SCALE}},
            "training_cases": [c_.name for c_ in cases], "dataset": str(dataset),
            "exclude_flows": list(exclude_flows)}


def load_closures(path: str | Path) -> dict:
    """{name: closure} from a closures.json of `fit_all`."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (a closures.json)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("closures"), dict):
        raise InputError(f"{path}: not a closures.json (no 'closures' mapping)")
    return {name: from_params(p, name) for name, p in doc["closures"].items()}


__all__ = ["DemCase", "fit_all", "load_cases", "load_closures", "math", "replace", "training_loss"]
