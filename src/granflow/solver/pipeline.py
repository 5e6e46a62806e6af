"""The solver's stages as the workflow runs them: fit a fold, train its learned closures,
solve and score every case (rules solve_fit, solve_train, solve; workflow/rules/solve.smk).

Settings are the config's ``solve`` section (workflow/schemas/config.schema.yaml owns
every default; granflow.config.schema.defaults("solve")).

Folds. ``all`` fits on every training case (dataset.nc ``split == "train"``) except those
of the ``never_train`` flows (the vertical chute by default: it is scored from parameters
alone, never fitted); ``lofo_<flow>`` also leaves out every case of one flow of
``lofo_flows``. Couette stays in every fold: the local mu(I) is calibrated on it.

1. `fit_fold`: granflow.solver.fit.fit_all on the fold's training cases ->
   closures.json (local, local_linear, ngf).
2. `train_fold`: the learned closure (granflow.solver.learned.train) on the fold's NGF and
   training cases, ``members`` times in the ``all`` fold (seeds seed, seed + 1, ...: the
   ensemble) and ``lofo_members`` times in a leave-one-flow-out fold -> learned_<k>.pt and
   learned.json (training loss per member, CPU seconds).
3. `solve_cases`: every case of the sweep solved from its case.yaml alone with every
   closure of the ``all`` fold and, where its flow has a fold of its own, of that fold;
   scored against its profiles.nc (granflow.solver.evaluate.compare) ->
   ``<case>.nc`` (one NetCDF group per closure, ``lofo_<closure>`` for the fold without
   the case's flow), ``<case>.comparison.json``, ``<case>.png`` (DEM against every
   closure) and solve_metrics.json: per flow and closure the pooled scores with 95 %
   bootstrap intervals over cases, for the held-out cases (every case of a fitted flow
   that is not a training or an excluded case: test_interp, test_extrap and val, since no
   solver fit reads val), the leave-one-flow-out cases (every non-excluded case of a
   left-out or never-trained flow, with its fold's closures) and the training cases; the
   ensemble's interval coverage of the DEM points; and the cost of a solve against the
   DEM's.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import xarray as xr

from granflow.atomic import atomic_path, write_text
from granflow.config import case as caserecord
from granflow.errors import InputError
from granflow.solver import evaluate, fit
from granflow.solver.closures import from_params
from granflow.solver.core import NoSteadySolution, solve_profile
from granflow.solver.output import to_dataset
from granflow.solver.spec import FlowSpec

PHYSICS = ("local", "local_linear", "ngf")
CLOSURES = (*PHYSICS, "learned")
HELD_OUT = ("test_interp", "test_extrap", "val")


def folds(flows, settings: dict) -> list[str]:
    """The fold names for a sweep whose cases have ``flows``: ``all`` and one
    ``lofo_<flow>`` per flow of ``lofo_flows`` that the sweep has and that is trained."""
    never = set(settings["never_train"])
    return ["all"] + [f"lofo_{f}" for f in settings["lofo_flows"] if f in set(flows) and f not in never]


def excluded_flows(fold: str, settings: dict) -> list[str]:
    """The flows a fold leaves out of its training cases."""
    out = list(settings["never_train"])
    if fold.startswith("lofo_"):
        out.append(fold[len("lofo_"):])
    elif fold != "all":
        raise InputError(f"solver fold {fold!r}: not 'all' or 'lofo_<flow>'")
    return sorted(set(out))


def n_members(fold: str, settings: dict) -> int:
    return int(settings["members"] if fold == "all" else settings["lofo_members"])


def fit_fold(dataset, fold: str, settings: dict, output, runs=None, log=print) -> int:
    """Step 1 of the module docstring: write the fold's closures.json."""
    doc = fit.fit_all(dataset, runs, exclude_flows=excluded_flows(fold, settings),
                      maxfev=int(settings["maxfev"]), log=log)
    doc["fold"] = fold
    write_text(output, json.dumps(doc, indent=1))
    return 0


def train_fold(dataset, closures_json, fold: str, settings: dict, models: list, record,
               runs=None, log=print) -> int:
    """Step 2 of the module docstring: len(models) learned closures, seeds seed + k."""
    import torch

    from granflow.solver import learned

    torch.set_num_threads(int(settings["num_threads"]))
    doc = json.loads(Path(closures_json).read_text())
    base = from_params(doc["closures"]["ngf"], "ngf")
    train_names = set(doc["training_cases"])
    cases = [c for c in fit.load_cases(dataset, runs, splits=("train",)) if c.name in train_names]
    if not cases:
        raise InputError(f"{closures_json}: fold {fold} has no training case to train on")
    rec = {"fold": fold, "training_cases": sorted(train_names), "members": []}
    keys = ("epochs", "lr", "width", "modes", "n_layers", "resolve_every")
    for k, path in enumerate(models):
        seed = int(settings["seed"]) + k
        t0 = time.process_time()
        closure, history = learned.train(base, cases, seed=seed, log=log,
                                         **{key: settings[key] for key in keys})
        cpu = time.process_time() - t0
        learned.save(closure, path)
        log(f"learned member {k} (seed {seed}): training loss {history[0]:.4g} -> "
            f"{history[-1]:.4g}, {cpu:.1f} s CPU")
        rec["members"].append({"file": Path(path).name, "seed": seed, "train_loss_first": history[0],
                               "train_loss_last": history[-1], "cpu_s": cpu,
                               "history_every_10": history[::10]})
    rec["settings"] = {key: settings[key] for key in keys}
    write_text(record, json.dumps(rec, indent=1))
    return 0


# ------------------------------------------------------------------------- solving
def _splits(dataset) -> dict:
    with xr.open_dataset(dataset, decode_times=False) as ds:
        return {str(n): str(s) for n, s in zip(ds["case_name"].values, ds["split"].values)}


def _closures(fold_dir: Path, fold: str, settings: dict) -> tuple[dict, list]:
    from granflow.solver import learned

    closures = fit.load_closures(fold_dir / "closures.json")
    members = [learned.load(fold_dir / f"learned_{k}.pt") for k in range(n_members(fold, settings))]
    closures["learned"] = members[0]
    return closures, members


def _solve(spec, closure):
    try:
        return solve_profile(spec, closure), None
    except NoSteadySolution as exc:
        return None, str(exc)


def _write_groups(path: Path, groups: dict) -> None:
    """One NetCDF file, one group per entry (each a CF profile of granflow.solver.output)."""
    from granflow.io import cf

    with atomic_path(path) as tmp:
        mode = "w"
        for name, ds in groups.items():
            ds.to_netcdf(tmp, mode=mode, group=name, engine="netcdf4", encoding=cf.encoding(ds))
            mode = "a"


def _table(rows_by: dict, n_boot: int, seed: int) -> dict:
    """{flow: {closure: pooled + "ci95"}} of {flow: {closure: [rows]}}."""
    out = {}
    for flow, by in sorted(rows_by.items()):
        out[flow] = {}
        for cl, rows in by.items():
            out[flow][cl] = {**evaluate.pooled(rows),
                             "ci95": evaluate.bootstrap_pooled(rows, n=n_boot, seed=seed)}
    return out


def solve_cases(dataset, cases: list[str], fold_dirs: dict, settings: dict, out_dir,
                metrics_path, runs=None, benchmarks=None, log=print) -> int:
    """Step 3 of the module docstring (``fold_dirs``: {fold: folder with closures.json and
    learned_<k>.pt}; ``cases``: names below runs/)."""
    dataset, out_dir = Path(dataset), Path(out_dir)
    runs = Path(runs) if runs else dataset.parent.parent / "runs"
    bench = Path(benchmarks) if benchmarks else dataset.parent.parent / "benchmarks"
    split_of = _splits(dataset)
    loaded = {fold: _closures(Path(d), fold, settings) for fold, d in fold_dirs.items()}
    never = set(settings["never_train"])
    fold_of_flow = {f[len("lofo_"):]: f for f in fold_dirs if f.startswith("lofo_")}
    fold_of_flow.update({f: "all" for f in never})
    per_case, held, lofo, train, excl = {}, {}, {}, {}, {}
    ens_held, ens_lofo = {}, {}
    times = {cl: [] for cl in CLOSURES}
    for name in cases:
        folder = runs / name
        case = caserecord.Case.from_yaml(folder / "case.yaml")
        spec = FlowSpec.from_case(case)
        dem = evaluate.dem_profile(folder / "profiles.nc", spec)
        split = split_of.get(name, "not_in_dataset")
        flow = spec.flow
        own = fold_of_flow.get(flow)
        row = {"flow": flow, "split": split, "lofo_fold": own,
               "dem_cost": evaluate.dem_cpu_seconds(bench, name), "closures": {}, "lofo": {}}
        groups, sols = {}, {}
        for fold in (["all"] + ([own] if own and own != "all" else [])):
            _solve_fold(name, spec, dem, fold, loaded[fold], row, groups, sols, times,
                        settings=settings, split=split, own=own, never=never,
                        ens_held=ens_held, ens_lofo=ens_lofo)
        _write_case(out_dir, name, row, groups, sols, dem, spec)
        per_case[name] = row
        for cl in CLOSURES:
            if split == "train" and flow not in never:
                train.setdefault(flow, {}).setdefault(cl, []).append(row["closures"][cl])
            elif split == "excluded":
                excl.setdefault(flow, {}).setdefault(cl, []).append(row["closures"][cl])
            elif split in HELD_OUT and flow not in never:
                held.setdefault(flow, {}).setdefault(cl, []).append(row["closures"][cl])
            if own and split != "excluded":
                src = row["closures"] if own == "all" else row["lofo"]
                lofo.setdefault(flow, {}).setdefault(cl, []).append(src[cl])
        log(f"{name} [{split}]: " + ", ".join(
            f"{cl} vx {r['vx_rmse_U']:.3f} U" if "vx_rmse_U" in r else f"{cl} failed"
            for cl, r in row["closures"].items()))
    doc = _metrics(settings, fold_dirs, per_case, times,
                   per_flow={"held_out": held, "lofo": lofo, "train": train, "excluded": excl},
                   ens_held=ens_held, ens_lofo=ens_lofo)
    write_text(metrics_path, json.dumps(doc, indent=1, default=_jsonable))
    return 0


def _solve_fold(name: str, spec, dem, fold: str, fold_closures, row: dict, groups: dict,
                sols: dict, times: dict, *, settings: dict, split: str, own, never: set,
                ens_held: dict, ens_lofo: dict) -> None:
    """Solve one case with every closure of one fold (and the fold's ensemble members):
    its scores into `row`, its profiles into `groups` and `sols`, the solve times of fold
    "all" into `times`, its ensemble points into `ens_held` / `ens_lofo`."""
    closures, members = fold_closures
    flow = spec.flow
    tag = "" if fold == "all" else "lofo_"
    for cl in CLOSURES:
        prof, err = _solve(spec, closures[cl])
        if prof is None:
            m = {"case": name, "error": err}
        else:
            t0 = time.perf_counter()
            solve_profile(spec, closures[cl])
            dt = time.perf_counter() - t0
            if fold == "all":
                times[cl].append(dt)
            m = {"case": name, **evaluate.compare(prof, dem, spec.d_mean), "solve_s": dt,
                 "iterations": prof["iterations"]}
            groups[tag + cl] = to_dataset(spec, closures[cl], prof)
            if cl in ("local", "ngf", "learned"):
                sols[cl if fold == "all" else f"{cl}, without {flow}"] = prof
        (row["closures"] if fold == "all" else row["lofo"])[cl] = m
    if len(members) > 1:
        profs = [p for p in (_solve(spec, mb)[0] for mb in members) if p is not None]
        if len(profs) == len(members):
            pts = evaluate.ensemble_points(profs, dem, interval=float(settings["interval"]))
            cov = evaluate.coverage([pts])
            row["ensemble" if fold == "all" else "lofo_ensemble"] = cov
            scored_lofo = own == fold and split != "excluded"
            if fold == "all" and split in HELD_OUT and flow not in never:
                ens_held.setdefault(flow, []).append(pts)
            if scored_lofo:
                ens_lofo.setdefault(flow, []).append(pts)
        else:
            row["ensemble_error"] = f"{len(members) - len(profs)} member(s) had no steady solution"


def _write_case(out_dir: Path, name: str, row: dict, groups: dict, sols: dict, dem, spec) -> None:
    """A case's solver profiles (<case>.nc), its scores (<case>.comparison.json) and its
    figure (<case>.png) below `out_dir`."""
    flow, split, own = row["flow"], row["split"], row["lofo_fold"]
    stem = str(out_dir / name)  # case names hold dots (V~0.1): no with_suffix
    Path(stem).parent.mkdir(parents=True, exist_ok=True)
    _write_groups(Path(stem + ".nc"), groups)
    write_text(Path(stem + ".comparison.json"), json.dumps(
        {"case": name, "flow": flow, "split": split, "lofo_fold": own,
         "creeping_I": evaluate.CREEP_I, "I_floor": evaluate.I_FLOOR,
         "closures": row["closures"], "lofo": row["lofo"]}, indent=1))
    evaluate.figure(dem, sols, Path(stem + ".png"), d_mean=spec.d_mean,
                    title=f"{name} ({split}): DEM against the solver from parameters alone")


def _metrics(settings: dict, fold_dirs: dict, per_case: dict, times: dict, *, per_flow: dict,
             ens_held: dict, ens_lofo: dict) -> dict:
    """The metrics document: the folds, the per-flow tables with bootstrap intervals, the
    ensemble coverage, the solve and DEM timings, and every case's row."""
    nb, seed = int(settings["n_boot"]), int(settings["seed"])
    dem_total = [r["dem_cost"]["total_cpu_s"] for r in per_case.values() if r["dem_cost"]]
    return {
        "settings": dict(settings),
        "folds": {f: {"exclude_flows": excluded_flows(f, settings),
                      "training_cases": json.loads((Path(d) / "closures.json").read_text())["training_cases"],
                      "members": n_members(f, settings)} for f, d in fold_dirs.items()},
        "groups": {"held_out": list(HELD_OUT), "lofo": "every non-excluded case of a left-out or never-trained flow",
                   "creeping_I": evaluate.CREEP_I, "I_floor": evaluate.I_FLOOR},
        "per_flow": {k: _table(rows_by, nb, seed) for k, rows_by in per_flow.items()},
        "ensemble": {"interval": float(settings["interval"]),
                     "held_out": {f: evaluate.coverage(p) for f, p in sorted(ens_held.items())},
                     "lofo": {f: evaluate.coverage(p) for f, p in sorted(ens_lofo.items())}},
        "timing": {"solve_s_median": {cl: statistics.median(t) for cl, t in times.items() if t},
                   "solve_s_max": {cl: max(t) for cl, t in times.items() if t},
                   "dem_total_cpu_s_median": statistics.median(dem_total) if dem_total else None},
        "per_case": per_case,
    }


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


__all__ = ["CLOSURES", "HELD_OUT", "excluded_flows", "fit_fold", "folds", "n_members",
           "solve_cases", "train_fold"]
