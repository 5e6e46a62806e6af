"""Closure metrics: per split, output and model; zones of the DEM's I; the goal ratios against the baselines.

``rel_l2`` (mean over cases of the per-case masked relative L2), ``rmse`` (all points),
``rmse_creeping`` (points with the DEM's I < CREEP_I) and ``rmse_flowing``, in the
output's units (decades for log10_I); ``rmse_creeping_resolved``: creeping points where
the DEM resolves I, I >= RESOLVED_SNR I_sem.
"""

from __future__ import annotations

import numpy as np

CREEP_I = 1e-3
RESOLVED_SNR = 2.0  # a creeping point counts as resolved when I >= RESOLVED_SNR * I_sem


def zone_metrics(pred: np.ndarray, true: np.ndarray, I_true: np.ndarray,
                 I_sem: np.ndarray | None = None) -> dict:
    """rel_l2, rmse, rmse_creeping, rmse_flowing for (case, xi) arrays (NaN masked); with
    ``I_sem`` also rmse_creeping_resolved (creeping points with I >= RESOLVED_SNR I_sem)."""
    ok = np.isfinite(pred) & np.isfinite(true)
    out = {"n_cases": int(pred.shape[0])}
    if not ok.any():
        return {**out, "rel_l2": None, "rmse": None, "rmse_creeping": None, "rmse_flowing": None,
                "n_points_creeping": 0, "n_points_flowing": 0}
    e = np.where(ok, pred - true, 0.0)
    t = np.where(ok, true, 0.0)
    per = np.sqrt((e ** 2).sum(1)) / np.maximum(np.sqrt((t ** 2).sum(1)), 1e-12)
    out["rel_l2"] = float(np.mean(per[ok.any(1)]))
    out["rmse"] = float(np.sqrt(np.mean((pred - true)[ok] ** 2)))
    zones = [("creeping", I_true < CREEP_I), ("flowing", I_true >= CREEP_I)]
    if I_sem is not None:
        with np.errstate(invalid="ignore"):
            zones.append(("creeping_resolved", (I_true < CREEP_I) & (I_true >= RESOLVED_SNR * I_sem)))
    for zone, sel in zones:
        z = ok & sel & np.isfinite(I_true)
        out[f"n_points_{zone}"] = int(z.sum())
        out[f"rmse_{zone}"] = float(np.sqrt(np.mean((pred - true)[z] ** 2))) if z.any() else None
    return out


def split_metrics(preds: dict, true: np.ndarray, I_true: np.ndarray, split: np.ndarray,
                  outputs: list[str], I_sem: np.ndarray | None = None) -> dict:
    """{split: {output: {model: zone_metrics}}} for every split present."""
    res = {}
    for s in ("train", "val", "test_interp", "test_extrap"):
        sel = split == s
        if not sel.any():
            continue
        sem = None if I_sem is None else I_sem[sel]
        res[s] = {o: {name: zone_metrics(p[sel, j], true[sel, j], I_true[sel], sem)
                      for name, p in preds.items()} for j, o in enumerate(outputs)}
    return res


def _ratio(a, c):
    return (a / c) if (a is not None and c) else None


NGF_OF_TASK = {"stress": "ngf_bc", "stress_v": "ngf_v", "stress_ngf": "ngf_bc", "stress_v_ngf": "ngf_v"}
BASELINES = ("mu_I_couette", "mu_I", "ngf_bc", "ngf_v", "mlp")


def goal_summary(per_split: dict, outputs: list[str], task: str = "inverse",
                 per_flow: dict | None = None) -> dict:
    """Goal ratios on test_interp. Every task: FNO / baseline (b) ``mu_I``
    (state goal: rel. L2 <= 0.5) and the creeping ratio. ``stress``/``stress_v``: against
    the NGF closure with the same boundary information, creeping RMSE <= 0.5x, rel. L2 <= 1x,
    and rel. L2 <= 0.7x the MLP's. Per flow: FNO rel. L2 <= 1.1x that flow's best baseline."""
    if "test_interp" not in per_split:
        return {"test_interp": None, "note": "no test_interp cases"}
    out = {}
    for o in outputs:
        m = per_split["test_interp"][o]
        f, b = m["fno"], m["mu_I"]
        ro, rc = _ratio(f["rel_l2"], b["rel_l2"]), _ratio(f["rmse_creeping"], b["rmse_creeping"])
        g = {"baseline": "mu_I", "rel_l2_ratio": ro, "rmse_creeping_ratio": rc}
        if "rmse_creeping_resolved" in f:  # reported beside the goal, not part of it
            g["rmse_creeping_resolved_ratio"] = _ratio(f["rmse_creeping_resolved"], b["rmse_creeping_resolved"])
        ngf = NGF_OF_TASK.get(task)
        if ngf in m:
            n = m[ngf]
            g.update(ngf=ngf, rel_l2_ratio_ngf=_ratio(f["rel_l2"], n["rel_l2"]),
                     rmse_creeping_ratio_ngf=_ratio(f["rmse_creeping"], n["rmse_creeping"]),
                     rel_l2_ratio_mlp=_ratio(f["rel_l2"], m["mlp"]["rel_l2"]) if "mlp" in m else None)
            g["met"] = bool(g["rmse_creeping_ratio_ngf"] is not None and g["rmse_creeping_ratio_ngf"] <= 0.5
                            and g["rel_l2_ratio_ngf"] is not None and g["rel_l2_ratio_ngf"] <= 1.0
                            and g["rel_l2_ratio_mlp"] is not None and g["rel_l2_ratio_mlp"] <= 0.7)
        else:
            g["met"] = bool(ro is not None and ro <= 0.5)
        if per_flow:
            pf = {}
            for fl, res in per_flow.items():
                mm = res.get("test_interp", {}).get(o)
                if not mm:
                    continue
                best = min(((k, mm[k]["rel_l2"]) for k in BASELINES if k in mm and mm[k]["rel_l2"] is not None),
                           key=lambda t: t[1], default=(None, None))
                r = _ratio(mm["fno"]["rel_l2"], best[1])
                pf[fl] = {"best_baseline": best[0], "ratio": r, "met": bool(r is not None and r <= 1.1)}
            g["per_flow"] = pf
        out[o] = g
    return out


