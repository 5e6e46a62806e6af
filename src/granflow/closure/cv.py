"""Cross-validation of the closure over the training cases only (test splits untouched),
and the choice of a cv_grid point by its CV score."""

from __future__ import annotations

import itertools
import time

import numpy as np
import xarray as xr

from granflow.closure.config import resolve_config
from granflow.closure.data import field, stack
from granflow.closure.fit import fit_predict
from granflow.closure.metrics import zone_metrics


def cv_folds(ds: xr.Dataset, tr: np.ndarray, folds) -> list[np.ndarray]:
    """Held-out case indices per fold, over the training cases only.

    ``folds == "loco"``: one training case per fold. An integer k: the training cases,
    sorted by (study, case), are dealt round-robin into k folds, so each fold mixes studies.
    """
    idx = np.flatnonzero(tr)
    if folds == "loco":
        return [np.array([i]) for i in idx]
    k = int(folds)
    if k < 2 or k > idx.size:
        raise ValueError(f"cv_folds={k} needs 2 <= k <= {idx.size} (the number of training cases)")
    study = np.asarray(ds["study"].values).astype(str) if "study" in ds else np.array([""] * tr.size)
    order = sorted(idx, key=lambda i: (study[i], i))
    return [np.array(sorted(order[f::k])) for f in range(k)]


def cross_validate(ds: xr.Dataset, cfg: dict | None = None, *, folds=None,
                   with_mlp: bool = False) -> dict:
    """Cross-validate FNO and local mu(I) over the training split (test splits untouched).

    Each fold refits everything (normalisers, FNO, mu(I)) on the other training cases and
    predicts the held-out ones. Returns pooled held-out metrics per model (zone_metrics on
    the first output: rel_l2 = mean over held-out cases, rmse_creeping pooled over points),
    the CV ratios FNO / mu(I), the score (cv_metric) and the mean FNO training time.
    """
    cfg = resolve_config(cfg)
    folds = folds if folds is not None else (cfg["cv_folds"] or "loco")
    split = np.asarray(ds["split"].values).astype(str)
    tr = split == "train"
    held = {}
    secs = []
    for hold in cv_folds(ds, tr, folds):
        sub = tr.copy()
        sub[hold] = False
        res = fit_predict(ds, cfg, sub, with_mlp=with_mlp)
        secs.append(res["train_seconds"])
        for name, p in res["preds"].items():
            held.setdefault(name, {})
            for i in hold:
                held[name][int(i)] = p[i]
    y = stack(ds, cfg["outputs"])
    I_true = field(ds, "I")
    cases = sorted(held["fno"])
    out = {"folds": folds, "n_folds": len(secs), "cases": cases, "train_seconds_mean": float(np.mean(secs)),
           "models": {}}
    for name in held:
        p = np.stack([held[name][i] for i in cases])
        out["models"][name] = zone_metrics(p[:, 0], y[cases, 0], I_true[cases])
    names = np.asarray(ds["case_name"].values).astype(str) if "case_name" in ds else np.array(cases).astype(str)
    out["per_case_rel_l2"] = {
        name: {str(names[i]): zone_metrics(np.stack([held[name][i]])[:, 0], y[[i], 0], I_true[[i]])["rel_l2"]
               for i in cases} for name in held}
    f, b = out["models"]["fno"], out["models"]["mu_I"]
    r = lambda a, c: (a / c) if (a is not None and c) else None
    out["rel_l2_ratio"] = r(f["rel_l2"], b["rel_l2"])
    out["rmse_creeping_ratio"] = r(f["rmse_creeping"], b["rmse_creeping"])
    if cfg["cv_metric"] == "goal" and out["rel_l2_ratio"] is not None:
        out["score"] = max(out["rel_l2_ratio"] / 0.5, (out["rmse_creeping_ratio"] or 0.0) / 0.3)
    else:
        out["score"] = f["rel_l2"]
    return out


def grid_points(grid: dict) -> list[dict]:
    """Every combination of a {key: [values]} grid, in declared order."""
    keys = list(grid or {})
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]


def select_by_cv(ds: xr.Dataset, cfg: dict) -> tuple[dict, list[dict]]:
    """Return (cfg with the best cv_grid point applied, table of every point's CV result)."""
    table = []
    for point in grid_points(cfg["cv_grid"]):
        c = {**cfg, **point, "cv_grid": {}}
        t0 = time.perf_counter()
        res = cross_validate(ds, c)
        table.append({"point": point, "score": res["score"], "cv_seconds": time.perf_counter() - t0,
                      "fno_rel_l2": res["models"]["fno"]["rel_l2"],
                      "fno_rmse_creeping": res["models"]["fno"]["rmse_creeping"],
                      "mu_I_rel_l2": res["models"]["mu_I"]["rel_l2"],
                      "mu_I_rmse_creeping": res["models"]["mu_I"]["rmse_creeping"],
                      "rel_l2_ratio": res["rel_l2_ratio"], "rmse_creeping_ratio": res["rmse_creeping_ratio"],
                      "train_seconds_mean": res["train_seconds_mean"]})
    best = min(table, key=lambda r: r["score"])
    return {**cfg, **best["point"]}, table


