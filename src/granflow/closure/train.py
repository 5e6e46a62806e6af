"""Fit the FNO closure and its baselines on dataset.nc; write model.pt, metrics.json, plots.

Task (config): ``inputs`` and ``outputs`` name fields of dataset.nc along (case, xi):
any data variable, ``xi`` (the coordinate as a channel), ``log10_<var>`` (log10 of a
positive variable), or a per-case variable (``H_d``, ``param_theta``...) broadcast along
xi. Default (``direction: inverse``): mu, p_star, phi, xi -> log10_I; ``direction:
forward``: log10_I, phi, xi -> mu; ``state`` (= inverse), ``stress`` and ``stress_v``
(issue 13.2, granflow.closure_config.TASKS). Explicit ``inputs``/``outputs`` override the
direction. `granflow train` trains the configured task, then ``extra_tasks`` (default
stress, stress_v) with the same settings: metrics.json ``tasks.<task>``, model_<task>.pt.

Baselines (fitted on the training cases only, scored like the FNO): ``mu_I_couette``
(linear law on couette + log10 floor), ``mu_I`` (Jop law + floor fitted in log10 I),
``ngf_bc`` and ``ngf_v`` (nonlocal fluidity, granflow.ngf), ``mlp`` (pointwise), ``mean``.
metrics.json ``information`` says what each model is given.

Modules: closure_config (keys, defaults, tasks), closure_data (fields, normalisers),
closure_fit (fitting the operator and the baselines), closure_metrics (metrics, goals),
closure_cv (cross-validation), closure_plots, closure_io (model.pt and the files); this
module trains and evaluates one task (``train``) and is the command (``main``).

Normalisers: per channel mean and std over the training split only (NaN ignored). NaN
inputs become 0 after normalising; NaN targets are masked out of the loss and metrics.

Loss: masked relative L2 per case and output channel, ||m (y_hat - y)|| / ||m y||, in the
output's own units (not normalised), averaged over cases and channels (Li et al. 2021).
``loss_min_snr`` > 0 also masks the targets the DEM does not resolve, |v| < loss_min_snr
v_sem (v = I for log10_I): deep in a creeping zone the time-averaged shear rate is below
its standard error, and an FNO fitted to those points learns their noise (training rel
L2 0.004 against 0.09 on test_interp, default sweep). They are left out of the output
normaliser too, and they still count in every metric.

Metrics per split and output (FNO and each baseline, same masks): ``rel_l2`` (mean over
cases of the per-case masked relative L2), ``rmse`` (all points), ``rmse_creeping`` (points
with the DEM's I < 1e-3) and ``rmse_flowing`` (I >= 1e-3), in the output's units
(decades for log10_I). ``rmse_creeping_resolved``: the creeping points where the DEM
resolves I at all, I_sem <= I / RESOLVED_SNR (SNR 2). Deep in a creeping layer the
time-averaged shear rate is below its own standard error (gravity_shear V = 0.2 of the
default sweep: 14 of 32 points have I_sem > I), so there the "truth" is noise that no
model can predict; the goal is still stated on the plain creeping zone, as asked.

Determinism: torch.manual_seed(seed), numpy seed, torch.use_deterministic_algorithms,
torch.set_num_threads(num_threads); the batch order comes from a seeded generator.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import xarray as xr

from granflow.closure import baselines as bl
# the closure's modules; their names are re-exported here (granflow.train is the entry point)
from granflow.closure.config import (DEFAULT_CONFIG, INFORMATION, POST_HOC_CHOICES, TASKS,  # noqa: F401
                                     resolve_config)
from granflow.closure.cv import cross_validate, cv_folds, grid_points, select_by_cv  # noqa: F401
from granflow.closure.data import Normaliser, check_inputs, field, prepare_inputs, resolved, stack  # noqa: F401
from granflow.closure.fit import (fit_baselines, fit_operator, fit_predict, masked_rel_l2,  # noqa: F401
                                  predict, set_determinism)
from granflow.closure.hybrid import CHANNEL, ngf_channel
from granflow.closure.io import load_model, save, save_model  # noqa: F401
from granflow.closure.metrics import (CREEP_I, RESOLVED_SNR, goal_summary, split_metrics,  # noqa: F401
                                      zone_metrics)
from granflow.closure.plots import plot_all  # noqa: F401
from granflow.errors import InputError, report
from granflow.closure.fno import count_parameters


def train(dataset: xr.Dataset, cfg: dict | None = None, *, fine_dataset: xr.Dataset | None = None):
    """Train the FNO and the baselines. Returns (model, metrics, history).

    With ``cv_folds`` and a ``cv_grid``, the grid point with the best cross-validated score
    over the training cases is chosen first (test splits are never looked at), then
    everything is refitted on all training cases. The val split, when not empty, still
    drives ``select_best``.

    history: {"fno": {...}, "mlp": {...}, "predictions": xr.Dataset, "normalisers": {...}}.
    """
    cfg = resolve_config(cfg)
    ds = dataset
    split = np.asarray(ds["split"].values).astype(str)
    tr, va = split == "train", split == "val"
    if not tr.any():
        raise ValueError("the dataset has no case in split 'train'; check the dataset split rules")
    hyb = ngf_channel(cfg["inputs"])  # a hybrid's NGF channel is formed in fit_predict
    check_inputs(ds, [n for n in cfg["inputs"] if hyb is None or n != CHANNEL[hyb]], split != "excluded")
    cv_table, cv_seconds = None, 0.0
    if cfg["cv_folds"] and cfg["cv_grid"]:
        t0 = time.perf_counter()
        cfg, cv_table = select_by_cv(ds, cfg)
        cv_seconds = time.perf_counter() - t0
    res = fit_predict(ds, cfg, tr, va=va)
    model, mlp, hist, hist_mlp = res["model"], res["mlp"], res["hist"], res["hist_mlp"]
    x, y, x_norm, y_norm = res["x"], res["y"], res["x_norm"], res["y_norm"]
    fits = res["fits"]
    train_seconds = res["train_seconds"]
    val = va.any()
    I_true = field(ds, "I")
    xt = torch.tensor(x)
    with torch.no_grad():
        model(xt)
        t1 = time.perf_counter()
        for _ in range(cfg["inference_repeats"]):
            model(xt)
        infer = (time.perf_counter() - t1) / cfg["inference_repeats"] / x.shape[0]

    preds = dict(res["preds"])
    I_sem = field(ds, "I_sem") if "I_sem" in ds else None
    per_split = split_metrics(preds, y, I_true, split, cfg["outputs"], I_sem)
    flows = np.asarray(ds["flow"].values).astype(str) if "flow" in ds else np.array(["?"] * split.size)
    per_flow = {fl: split_metrics(preds, y, I_true, np.where(flows == fl, split, ""), cfg["outputs"], I_sem)
                for fl in sorted(set(flows))}

    n_params = count_parameters(model)
    metrics = {
        "task": {"direction": cfg["direction"], "inputs": cfg["inputs"], "outputs": cfg["outputs"],
                 "creeping_zone": f"I < {CREEP_I:g}"},
        "splits": {s: int((split == s).sum()) for s in ("train", "val", "test_interp", "test_extrap")},
        "metrics": per_split,
        "metrics_per_flow": per_flow,
        "information": {"fno": f"inputs {cfg['inputs']}", "mlp": f"inputs {cfg['inputs']}, pointwise",
                        **{k: v for k, v in INFORMATION.items() if k in preds}},
        "baselines": {k: v for k, v in fits.items() if k != "phi_I"},
        "mu_I_fit": {**fits["mu_I"], "fit_flows": cfg["mu_I_fit_flows"]},
        "mu_I_jop_2006": dict(bl.JOP_2006),
        "phi_I_fit": fits["phi_I"],
        "fno": {"n_params": n_params, "train_seconds": train_seconds,
                "inference_seconds_per_profile": infer, "epochs": cfg["epochs"],
                "final_train_loss": hist["train_loss"][-1],
                "best_val_loss": (float(np.nanmin(hist["val_loss"])) if val else None)},
        "mlp": {"n_params": count_parameters(mlp)},
        "config": cfg,
        "post_hoc_choices": POST_HOC_CHOICES,
        "dataset": {k: ds.attrs[k] for k in ("n_xi", "wall_layer_d", "extent_phi_fraction", "I_floor",
                                             "arrested_I") if k in ds.attrs},
    }
    if cv_table is not None:
        metrics["cv"] = {"folds": cfg["cv_folds"], "metric": cfg["cv_metric"], "seconds": cv_seconds,
                         "table": cv_table}
    if "dem_wall_s" in ds:
        w = np.asarray(ds["dem_wall_s"].values, float)
        sp = w / infer
        metrics["fno"]["speedup_vs_dem"] = {
            "median": float(np.nanmedian(sp)),
            "per_case": {str(n): float(s) for n, s in zip(ds["case_name"].values, sp)},
        }
    metrics["goal"] = goal_summary(per_split, cfg["outputs"], cfg["direction"], per_flow)

    if fine_dataset is not None:
        fx = prepare_inputs(fine_dataset, cfg, x_norm)
        fy = stack(fine_dataset, cfg["outputs"])
        fsplit = np.asarray(fine_dataset["split"].values).astype(str)
        fp = predict(model, fx, y_norm)
        fine = split_metrics({"fno": fp}, fy, field(fine_dataset, "I"), fsplit, cfg["outputs"])
        ratio = {s: {o: (fine[s][o]["fno"]["rel_l2"] / per_split[s][o]["fno"]["rel_l2"]
                         if s in per_split and per_split[s][o]["fno"]["rel_l2"] else None)
                     for o in cfg["outputs"]} for s in fine}
        metrics["resolution"] = {"n_xi": int(ds.sizes["xi"]), "n_xi_fine": int(fine_dataset.sizes["xi"]),
                                 "fine": fine, "rel_l2_ratio_fine_over_coarse": ratio}

    pred_ds = xr.Dataset(coords={"case": ds["case"].values, "xi": ds["xi"].values})
    for j, o in enumerate(cfg["outputs"]):
        pred_ds[f"{o}_true"] = (("case", "xi"), y[:, j])
        for name, p in preds.items():
            pred_ds[f"{o}_{name}"] = (("case", "xi"), p[:, j])
    for v in ("split", "flow", "case_name"):
        if v in ds:
            pred_ds[v] = ("case", np.asarray(ds[v].values).astype(str).astype(object))
    history = {"fno": hist, "mlp": hist_mlp, "predictions": pred_ds, "mlp_model": mlp,
               "normalisers": {"inputs": x_norm.state(), "outputs": y_norm.state()}}
    return model, metrics, history


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow train", description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("-o", "--output", required=True, help="output folder (results/model/)")
    ap.add_argument("--config", default=None, help="train.json|yaml (keys: %s)" % ", ".join(DEFAULT_CONFIG))
    ap.add_argument("--fine-dataset", default=None, help="same cases on a 2x finer grid")
    a = ap.parse_args(argv)
    try:
        cfg = {}
        if a.config:
            if a.config.endswith(".json"):
                with open(a.config) as fh:
                    cfg = json.load(fh)
            else:  # bounded: size, UTF-8, depth, aliases (granflow.yamlsafe)
                from granflow import yamlsafe
                cfg = yamlsafe.load_file(a.config, "train config") or {}
    except (OSError, ValueError) as exc:  # bad input: exit 2, one line
        return report("granflow train", exc)
    return run(a.dataset, a.output, cfg, fine_dataset=a.fine_dataset)


def run(dataset: str, output: str, settings: dict | None, *, fine_dataset: str | None = None) -> int:
    """Fit the closure of `dataset` (its train section `settings` over the schema's defaults)
    and its extra tasks, evaluate the baselines and write model.pt, metrics.json, the
    predictions and plots into the folder `output`; the entry point of `granflow train` and
    of the train rule, which passes its params straight here. Returns the exit code: 0
    done, 2 bad input (one line)."""
    cfg = dict(settings or {})
    try:
        resolve_config(cfg)  # bad settings: refused before the data is read
        ds = xr.load_dataset(dataset)
        fine = xr.load_dataset(fine_dataset) if fine_dataset else None
    except (OSError, ValueError, KeyError) as exc:  # bad input: exit 2, one line
        return report("granflow train", exc)
    try:
        model, metrics, history = train(ds, cfg, fine_dataset=fine)
    except InputError as exc:  # an input the dataset cannot give (check_inputs, field)
        return report("granflow train", exc)
    extra = resolve_config(cfg)["extra_tasks"] if resolve_config(cfg)["direction"] in ("inverse", "state") else []
    metrics["tasks"] = {metrics["task"]["direction"]: {"see": "top level"}}
    for task in extra:
        needs = ngf_channel(TASKS[task][0])  # a hybrid task needs its NGF baseline fitted
        if needs is not None and needs not in metrics.get("baselines", {}):
            why = (f"its input needs the {needs} baseline, which was not fitted (no couette "
                   "training case with flowing points)")
            print(f"WARNING: train: task {task} skipped: {why}", file=sys.stderr)
            metrics["tasks"][task] = {"skipped": why}
            continue
        m_t, met_t, hist_t = train(ds, {**(cfg.get("train", cfg)), "direction": task, "inputs": None,
                                   "outputs": None})
        metrics["tasks"][task] = {k: met_t[k] for k in ("task", "metrics", "metrics_per_flow", "goal",
                                                        "information", "baselines", "fno")}
        save_model(m_t, met_t, hist_t["normalisers"], Path(output) / f"model_{task}.pt",
                   hist_t["mlp_model"])
    save(model, metrics, history, output, ds)
    g = metrics["goal"]
    print(f"granflow train: {metrics['fno']['n_params']} params, "
          f"{metrics['fno']['train_seconds']:.1f} s; goal {json.dumps(g)} -> {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
