"""Closure study: model selection by cross-validation over the training
cases only, then one test_interp report per final choice.

    .venv/bin/python -m studies.closure_study                       # default sweep
    .venv/bin/python -m studies.closure_study --extra /tmp/more      # + extra train cases

1. Local mu(I) baseline variants (which points the law is fitted on): fitted params and
   leave-one-case-out (LOCO) CV error of the inverted law, over the training cases.
2. FNO (and pointwise MLP) configurations, declared below before any test number was
   seen: LOCO CV rel L2 of log10_I, CV creeping RMSE (I < 1e-3), CV ratios to the mu(I)
   baseline refitted in each fold, and the wall time of one training on all train cases.
3. The configuration with the lowest CV score is trained on all training cases and
   evaluated on test_interp: FNO / mu(I) ratios, overall and creeping (the goal: 0.5, 0.3).

``--extra DIR``: profiles.nc + case.yaml under DIR/results/runs are added to the dataset
as training cases (the default cases keep their splits, so the test sets are unchanged);
``--learning-curve`` trains the final config on nested subsets of the extra cases.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from granflow.atomic import write_text
from granflow.closure import evaluation as ev
from granflow.closure import train as gt
from granflow.closure.evaluation import metrics_on
from granflow.config.case import Case
from granflow.dataset import build as gd

ROOT = Path(__file__).resolve().parents[1]

BASE = {"epochs": 500, "num_threads": 1, "seed": 0}  # 2 threads: 80x slower when the 2 cores are shared
SMALL = {"width": 16, "modes": 8, "n_layers": 2}
# declared grid (name, overrides of the train defaults)
CONFIGS = [
    ("default w32 m12 L4", {}),
    ("w16 m8 L2", SMALL),
    ("w8 m4 L1", {"width": 8, "modes": 4, "n_layers": 1}),
    ("w16 m4 L2", {**SMALL, "modes": 4}),
    ("w16 m12 L4", {**SMALL, "modes": 12, "n_layers": 4}),
    ("w32 m8 L2", {**SMALL, "width": 32}),
    ("w16 m8 L2 wd1e-2", {**SMALL, "weight_decay": 1e-2}),
    ("w16 m8 L2 wd1e-1", {**SMALL, "weight_decay": 1e-1}),
    ("w16 m8 L2 ep150", {**SMALL, "epochs": 150}),
    ("w16 m8 L2 ep1500", {**SMALL, "epochs": 1500}),
    ("w16 m8 L2 +log10_p_star", {**SMALL, "inputs": ["mu", "log10_p_star", "phi", "xi"]}),
    ("w16 m8 L2 +p_rel", {**SMALL, "inputs": ["mu", "p_star", "p_rel", "phi", "xi"]}),
    ("w16 m8 L2 +H_d", {**SMALL, "inputs": ["mu", "p_star", "phi", "xi", "H_d"]}),
    ("w16 m8 L2 mu,p_rel,xi", {**SMALL, "inputs": ["mu", "p_rel", "xi"]}),
    ("w16 m8 L2 mu,xi", {**SMALL, "inputs": ["mu", "xi"]}),
    # the second grid, for the 16-case default sweep (denser gravity_shear, flowing chutes). The FNO at the
    # default settings fits its training cases to 0.4 % (noise included: deep in the creeping
    # zone I_sem > I), so: leave unresolved targets out of the loss, fewer modes, more decay
    ("w16 m12 L4 snr1", {**SMALL, "modes": 12, "n_layers": 4, "loss_min_snr": 1.0}),
    ("w16 m12 L4 snr2", {**SMALL, "modes": 12, "n_layers": 4, "loss_min_snr": 2.0}),
    ("w16 m6 L4 snr1", {**SMALL, "modes": 6, "n_layers": 4, "loss_min_snr": 1.0}),
    ("w16 m8 L2 snr1", {**SMALL, "loss_min_snr": 1.0}),
    ("w16 m12 L4 snr1 wd1e-2", {**SMALL, "modes": 12, "n_layers": 4, "loss_min_snr": 1.0,
                                "weight_decay": 1e-2}),
    ("w16 m12 L4 snr1 ep250", {**SMALL, "modes": 12, "n_layers": 4, "loss_min_snr": 1.0, "epochs": 250}),
    ("w8 m6 L2 snr1", {"width": 8, "modes": 6, "n_layers": 2, "loss_min_snr": 1.0}),
    # other inputs (not the default task): + the granular temperature over the pressure scale
    ("w16 m12 L4 snr1 +T*", {**SMALL, "modes": 12, "n_layers": 4, "loss_min_snr": 1.0,
                             "inputs": ["mu", "p_star", "phi", "xi", "log10_T_star"]}),
]
SECOND_GRID = ["w16 m12 L4"] + [n for n, _ in CONFIGS[[n for n, _ in CONFIGS].index("w16 m12 L4 snr1"):]]
MU_I_VARIANTS = [
    ("all flows, I>1e-3 (default)", {}),
    ("all flows, I>1e-2", {"mu_I_fit_min_I": 1e-2}),
    ("couette+chute, I>1e-3", {"mu_I_fit_flows": ["couette", "chute"]}),
    ("couette+chute, I>1e-2", {"mu_I_fit_flows": ["couette", "chute"], "mu_I_fit_min_I": 1e-2}),
]


def f3(v):
    return "  -  " if v is None else f"{v:.3f}"


def load(extra: str | None, path: str | None = None) -> xr.Dataset:
    ds = xr.load_dataset(path or ROOT / "results/dataset/dataset.nc")
    if not extra:
        return ds
    runs = [Path(p).parent for p in sorted(glob.glob(str(ROOT / "results/runs/*/*/profiles.nc")))]
    new = [Path(p).parent for p in sorted(glob.glob(f"{extra}/results/runs/*/*/profiles.nc"))]
    names = {str(n): str(s) for n, s in zip(ds["case_name"].values, ds["split"].values)}
    assign = dict(names)
    for r in new:
        assign[Case.from_yaml(r / "case.yaml").name] = "train"
    allr = runs + new
    settings = {"n_xi": int(ds.attrs["n_xi"]), "wall_layer_d": float(ds.attrs["wall_layer_d"]),
                "split": {"assign": assign}, "seed": int(ds.attrs["seed"]),
                "extent_phi_fraction": float(ds.attrs["extent_phi_fraction"]),
                "I_floor": float(ds.attrs["I_floor"])}
    return gd.build_dataset([str(r / "profiles.nc") for r in allr], [str(r / "case.yaml") for r in allr],
                            settings)


def mu_I_study(ds) -> None:
    split = np.asarray(ds["split"].values).astype(str)
    tr = split == "train"
    y, I = gt.stack(ds, ["log10_I"]), gt.field(ds, "I")
    print("\n== local mu(I) baseline: fit variants (train cases; LOCO CV of the inverted law) ==")
    print(f"{'variant':32s} {'mu_s':>6s} {'mu_2':>6s} {'I_0':>7s} {'n':>4s} {'CV rel':>7s} {'CV creep':>8s}")
    for name, over in MU_I_VARIANTS:
        cfg = gt.resolve_config({**over, "ngf": False})
        fit = gt.fit_baselines(ds, cfg, tr)[1]["mu_I"]
        held = {}
        for i in np.flatnonzero(tr):
            sub = tr.copy()
            sub[i] = False
            held[i] = gt.fit_baselines(ds, cfg, sub)[0]["mu_I"][i, 0]
        cs = sorted(held)
        z = gt.zone_metrics(np.stack([held[i] for i in cs]), y[cs, 0], I[cs])
        print(f"{name:32s} {fit['mu_s']:6.3f} {fit['mu_2']:6.3f} {fit['I_0']:7.3f} {fit['n_points']:4d} "
              f"{f3(z['rel_l2']):>7s} {f3(z['rmse_creeping']):>8s}")


def cv_study(ds, names: list[str] | None) -> list[dict]:
    print("\n== FNO configurations: LOCO CV over the training cases (test splits unused) ==")
    print(f"{'config':28s} {'params':>6s} {'FNO rel':>7s} {'MLP rel':>7s} {'muI rel':>7s} {'ratio':>6s} "
          f"{'FNO crp':>7s} {'muI crp':>7s} {'r crp':>6s} {'t_train':>7s}")
    rows = []
    for name, over in CONFIGS:
        if names and name not in names:
            continue
        cfg = gt.resolve_config({**BASE, **over})
        t0 = time.perf_counter()
        cv = gt.cross_validate(ds, cfg, folds="loco", with_mlp=True)
        t_cv = time.perf_counter() - t0
        split = np.asarray(ds["split"].values).astype(str)
        full = gt.fit_predict(ds, cfg, split == "train", with_mlp=False)  # timing on all train cases
        m = cv["models"]
        row = {"name": name, "overrides": over, "n_params": gt.count_parameters(full["model"]),
               "cv_fno_rel_l2": m["fno"]["rel_l2"], "cv_mlp_rel_l2": m["mlp"]["rel_l2"],
               "cv_mu_I_rel_l2": m["mu_I"]["rel_l2"], "cv_ratio": cv["rel_l2_ratio"],
               "cv_fno_creep": m["fno"]["rmse_creeping"], "cv_mu_I_creep": m["mu_I"]["rmse_creeping"],
               "cv_mlp_creep": m["mlp"]["rmse_creeping"],
               "cv_creep_ratio": cv["rmse_creeping_ratio"], "train_seconds": full["train_seconds"],
               "cv_seconds": t_cv}
        row["per_case_rel_l2"] = cv["per_case_rel_l2"]
        rows.append(row)
        print(f"{name:28s} {row['n_params']:6d} {f3(row['cv_fno_rel_l2']):>7s} {f3(row['cv_mlp_rel_l2']):>7s} "
              f"{f3(row['cv_mu_I_rel_l2']):>7s} {f3(row['cv_ratio']):>6s} {f3(row['cv_fno_creep']):>7s} "
              f"{f3(row['cv_mu_I_creep']):>7s} {f3(row['cv_creep_ratio']):>6s} {row['train_seconds']:7.1f}",
              flush=True)
    if rows:
        print("  per held-out case rel L2 (first config): FNO | MLP | mu(I)")
        pc = rows[0]["per_case_rel_l2"]
        for c in pc["fno"]:
            print(f"    {c:40s} {pc['fno'][c]:.3f} | {pc['mlp'][c]:.3f} | {pc['mu_I'][c]:.3f}")
    return rows


def final_report(ds, over: dict, label: str) -> dict:
    cfg = {**BASE, **over}
    t0 = time.perf_counter()
    _, metrics, _ = gt.train(ds, cfg)
    wall = time.perf_counter() - t0
    ti = metrics["metrics"]["test_interp"]["log10_I"]
    g = metrics["goal"]["log10_I"]
    fit = metrics["mu_I_fit"]
    print(f"\n== test_interp, final choice [{label}] (reported once) ==")
    for k in ("fno", "mlp", "mu_I", "mean"):
        print(f"  {k:5s} rel L2 {f3(ti[k]['rel_l2'])}  rmse_creeping {f3(ti[k]['rmse_creeping'])} "
              f"({ti[k]['n_points_creeping']} pts)  rmse_flowing {f3(ti[k]['rmse_flowing'])}")
    print(f"  ratio FNO/mu(I): overall {g['rel_l2_ratio']:.3f} (goal 0.5), creeping "
          f"{g['rmse_creeping_ratio']:.3f} (goal 0.3); met: {g['met']}")
    print(f"  mu(I) fit: mu_s {fit['mu_s']:.3f}, mu_2 {fit['mu_2']:.3f}, I_0 {fit['I_0']:.4f} "
          f"({fit['n_points']} points)")
    print(f"  FNO {metrics['fno']['n_params']} params, train {metrics['fno']['train_seconds']:.1f} s "
          f"(whole train() incl. CV selection and MLP: {wall:.1f} s)")
    return metrics


# ----------------------------------------------------------------------------- generalisation
MODELS = ("fno", "mlp", "mu_I_couette", "mu_I", "ngf_bc", "ngf_v")
GEN_TASKS = ("state", "stress")
N_SEEDS = 5
TRAIN_SIZES = (4, 8, 16, 32)  # and every training case (the largest size)
N_SUBSETS = 2
N_BOOT = ev.N_BOOT


TRAIN_CONFIG = ROOT / "config/config.yaml"  # --train-config: whose `train:` block the fits use


def default_train() -> dict:
    """The `train:` settings of TRAIN_CONFIG, without its CV grid (nothing here chooses)."""
    import yaml
    with open(TRAIN_CONFIG) as fh:
        train = dict(yaml.safe_load(fh).get("train") or {})
    return {k: v for k, v in train.items() if k not in ("cv_folds", "cv_grid", "cv_metric")}


def run_fit(ds, task: str, tr: np.ndarray, **over) -> dict:
    cfg = gt.resolve_config({**default_train(), "direction": task, "extra_tasks": [], **over})
    return gt.fit_predict(ds, cfg, tr)["preds"]


def lofo(ds) -> dict:
    """Train on the training cases of three flows, test on every flowing case of the fourth.
    With couette held out, law (a) (and NGF's mu_s, b) is calibrated on the chutes instead."""
    split = np.asarray(ds["split"].values).astype(str)
    flows = np.asarray(ds["flow"].values).astype(str)
    out = {}
    for task in GEN_TASKS:
        for fl in sorted(set(flows)):
            tr = (split == "train") & (flows != fl)
            test = (flows == fl) & (split != "excluded")
            over = {"mu_I_calib_flows": ["chute"]} if fl == "couette" else {}
            out.setdefault(task, {})[fl] = {"n_train": int(tr.sum()), "n_test": int(test.sum()),
                                            "calib": over.get("mu_I_calib_flows", ["couette"]),
                                            "metrics": metrics_on(ds, run_fit(ds, task, tr, **over), test)}
            print(f"  LOFO {task} {fl}: " + ", ".join(
                f"{k} {f3(v['rel_l2'])}" for k, v in out[task][fl]["metrics"].items()), flush=True)
    return out


def data_efficiency(ds) -> dict:
    """test_interp error against the number of training cases: nested random subsets of the
    training split that keep at least one couette case (law (a) needs it)."""
    split = np.asarray(ds["split"].values).astype(str)
    flows = np.asarray(ds["flow"].values).astype(str)
    idx = np.flatnonzero(split == "train")
    test = split == "test_interp"
    out = {}
    for task in GEN_TASKS:
        for rep in range(N_SUBSETS):
            rng = np.random.default_rng(rep)
            cou = [i for i in idx if flows[i] == "couette"]
            first = int(rng.choice(cou))
            order = [first] + [int(i) for i in rng.permutation([i for i in idx if i != first])]
            for n in [n for n in TRAIN_SIZES if n < idx.size] + [idx.size]:
                tr = np.zeros(split.size, bool)
                tr[order[:n]] = True
                m = metrics_on(ds, run_fit(ds, task, tr), test)
                out.setdefault(task, {}).setdefault(str(n), []).append(m)
                print(f"  size {task} n={n} rep {rep}: " + ", ".join(
                    f"{k} {f3(v['rel_l2'])}" for k, v in m.items() if k in MODELS), flush=True)
    return out


def ensemble(ds) -> dict:
    """N_SEEDS FNOs per task: ensemble mean metrics, mean spread, the fraction of DEM points
    of test_interp inside mean +- 2 sigma; per-seed predictions for the bootstrap."""
    split = np.asarray(ds["split"].values).astype(str)
    tr, test = split == "train", split == "test_interp"
    y, I = gt.field(ds, "log10_I"), gt.field(ds, "I")
    out = {}
    for task in GEN_TASKS:
        runs = [run_fit(ds, task, tr, seed=s) for s in range(N_SEEDS)]
        P = np.stack([r["fno"][:, 0] for r in runs])
        mean, sd = P.mean(0), P.std(0, ddof=1)
        ok = test[:, None] & np.isfinite(y)
        inside = np.abs(y - mean) <= 2 * sd
        creep = ok & (I < gt.CREEP_I)
        per_seed = [gt.zone_metrics(p[test], y[test], I[test]) for p in P]
        out[task] = {
            "n_seeds": N_SEEDS,
            "per_seed_rel_l2": [m["rel_l2"] for m in per_seed],
            "per_seed_rmse_creeping": [m["rmse_creeping"] for m in per_seed],
            "ensemble_mean": gt.zone_metrics(mean[test], y[test], I[test]),
            "mean_sigma": float(sd[ok].mean()),
            "coverage_2sigma": float(inside[ok].mean()),
            "coverage_2sigma_creeping": float(inside[creep].mean()) if creep.any() else None,
            "preds": {**{k: v for k, v in runs[0].items() if k != "fno"}, "fno": mean[:, None, :]},
        }
        print(f"  ensemble {task}: per-seed rel L2 " + " ".join(f3(v) for v in out[task]["per_seed_rel_l2"])
              + f"; mean {f3(out[task]['ensemble_mean']['rel_l2'])}; coverage(2 sigma) "
              f"{out[task]['coverage_2sigma']:.3f}", flush=True)
    return out


def bootstrap(ds, preds: dict, *, n: int = N_BOOT, seed: int = 0) -> dict:
    """95 % intervals over test_interp cases (resampled with replacement) of each model's
    rel. L2 and creeping RMSE, and of the FNO's ratios to each baseline."""
    split = np.asarray(ds["split"].values).astype(str)
    return ev.case_bootstrap(ds, preds, np.flatnonzero(split == "test_interp"), n=n, seed=seed)


POST_HOC = gt.POST_HOC_CHOICES


def read_run(results: str | Path) -> dict:
    """metrics.json and predict_metrics.json of a results folder, where they exist."""
    out = {}
    for key, rel in (("train_metrics", "model/metrics.json"), ("predict_metrics", "predict/predict_metrics.json")):
        p = Path(results) / rel
        if p.is_file():
            out[key] = json.loads(p.read_text())
    return out


def generalisation(ds, out_md: Path, out_json: Path | None, model_dir: str | Path) -> dict:
    t0 = time.perf_counter()
    print("\n== generalisation on this dataset (default train settings, no choice made here) ==")
    split = np.asarray(ds["split"].values).astype(str)
    res = {"dataset": {"n_cases": int(ds.sizes["case"]),
                       **{s: int((split == s).sum()) for s in gd.SPLITS}},
           "train_settings": default_train(), "post_hoc_choices": POST_HOC}
    res["ensemble"] = ensemble(ds)
    res["bootstrap"] = {t: bootstrap(ds, res["ensemble"][t].pop("preds")) for t in GEN_TASKS}
    res["lofo"] = lofo(ds)
    res["data_efficiency"] = data_efficiency(ds)
    res["seconds"] = time.perf_counter() - t0
    if out_json:
        Path(out_json).write_text(json.dumps(res, indent=1, default=float))
    write_md(out_md, closure_md({**res, **read_run(model_dir)}))
    print(f"wrote {out_md} ({res['seconds']:.0f} s)")
    return res


def write_md(md: Path, text: str) -> None:
    """The study's page, written whole (atomically); the hybrid study writes its own."""
    write_text(md, text)


def run_tables(metrics: dict | None, pred: dict | None) -> list[str]:
    """Markdown of a `granflow train` metrics.json (every task, model: test_interp rel. L2
    and creeping RMSE; the goal ratios) and a `granflow predict` predict_metrics.json."""
    L = []
    if metrics:
        tasks = {{"inverse": "state"}.get(metrics["task"]["direction"], metrics["task"]["direction"]): metrics,
                 **{t: v for t, v in metrics.get("tasks", {}).items() if "metrics" in v}}
        L += ["## Every model, every task (test_interp, `granflow train`)", "",
              "| task | inputs | " + " | ".join(MODELS + ("mean",)) + " |", "|---|---|" + "---|" * (len(MODELS) + 1)]
        for t, m in tasks.items():
            ti = m["metrics"]["test_interp"]["log10_I"]
            L.append(f"| {t} | {', '.join(m['task']['inputs'])} | " + " | ".join(
                f"{f3(ti[k]['rel_l2'])} / {f3(ti[k]['rmse_creeping'])}" if k in ti else "-"
                for k in MODELS + ("mean",)) + " |")
        n = metrics["metrics"]["test_interp"]["log10_I"]["fno"]["n_points_creeping"]
        L += ["", f"Cells: rel. L2 / creeping RMSE (decades, {n} creeping points).", "",
              "Goal ratios (FNO over the named model; the closure's goals):", ""]
        for t, m in tasks.items():
            g = m["goal"]["log10_I"]
            line = (f"- {t}: / mu_I (b) rel. L2 {f3(g['rel_l2_ratio'])} (state goal 0.5), creeping "
                    f"{f3(g['rmse_creeping_ratio'])}")
            if "ngf" in g:
                line += (f"; / {g['ngf']} rel. L2 {f3(g['rel_l2_ratio_ngf'])} (goal 1), creeping "
                         f"{f3(g['rmse_creeping_ratio_ngf'])} (goal 0.5); / mlp rel. L2 "
                         f"{f3(g['rel_l2_ratio_mlp'])} (goal 0.7)")
            pf = ", ".join(f"{fl} {f3(v['ratio'])} ({v['best_baseline']})" for fl, v in g.get("per_flow", {}).items())
            L.append(line + f"; per flow / best baseline (goal 1.1): {pf}; met: {g['met']}")
        L += ["", "Fits: " + "; ".join(
            f"{k}: " + ", ".join(f"{q} {v[q]:.4g}" for q in ("mu_s", "b", "mu_2", "I_0", "floor", "A") if q in v)
            for k, v in metrics["baselines"].items()), ""]
    if pred:
        L += ["## Forward use (`granflow predict`, test_interp and test_extrap cases)", "",
              "| case | U (m/s) | " + " | ".join(f"vx err {k}" for k in MODELS) + " | decay length DEM (d) | "
              + " | ".join(f"lambda {k}" for k in MODELS) + " |", "|---|---|" + "---|" * (2 * len(MODELS) + 1)]
        for c, m in pred["cases"].items():
            L.append(f"| {c} | {m['U']:.3f} | " + " | ".join(f3(m["vx_err_max"].get(k)) for k in MODELS)
                     + f" | {f3(m['decay_length_d']['dem'])} | "
                     + " | ".join(f3(m["decay_length_d"].get(k)) for k in MODELS) + " |")
        L += ["", "vx err: max over the profile of |vx - vx_DEM| / U (goal on gravity_shear: 0.1); "
              "lambda: creep decay length in diameters (goal: within 25 % of the DEM's).", ""]
        for k, v in pred["summary"].items():
            L.append(f"- {k}: median vx err {f3(v['vx_err_max_median'])}, worst gravity_shear "
                     f"{f3(v['vx_err_max_gravity_shear_worst'])}, median |decay length error| "
                     f"{f3(v['decay_length_abs_rel_err_median'])} ({v['n_cases_with_decay_length']} cases)")
        L.append("")
    return L


def closure_md(res: dict) -> str:
    L = ["# Closure: baselines, tasks, forward use, generalisation", "",
         "Written by `python -m studies.closure_study --generalisation` on the dataset it was given "
         f"({res['dataset']['n_cases']} cases: " + ", ".join(f"{s} {res['dataset'][s]}" for s in gd.SPLITS)
         + f"), with the train settings of {Path(TRAIN_CONFIG).name} "
         f"(`{json.dumps(res['train_settings'])}`); nothing here chooses a setting. Every number is "
         "log10 I: rel. L2 (mean over cases) and creeping RMSE (decades, DEM I < 1e-3). "
         f"Run time {res['seconds']:.0f} s. The first two tables are read from the results folder's "
         "model/metrics.json (`granflow train`, rule train) and predict/predict_metrics.json "
         "(`granflow predict`, rule predict).", ""]
    L += run_tables(res.get("train_metrics"), res.get("predict_metrics"))
    L += ["## Ensemble of FNOs (test_interp)", "",
          "| task | seeds | per-seed rel. L2 | ensemble-mean rel. L2 | mean-of-ensemble creeping | mean sigma (dec.) "
          "| DEM points inside +-2 sigma | creeping points inside |", "|---|---|---|---|---|---|---|---|"]
    for t, e in res["ensemble"].items():
        L.append(f"| {t} | {e['n_seeds']} | {' '.join(f3(v) for v in e['per_seed_rel_l2'])} | "
                 f"{f3(e['ensemble_mean']['rel_l2'])} | {f3(e['ensemble_mean']['rmse_creeping'])} | "
                 f"{e['mean_sigma']:.3f} | {e['coverage_2sigma']:.3f} | {f3(e['coverage_2sigma_creeping'])} |")
    L += ["", "## Bootstrap 95 % intervals over test_interp cases (FNO = ensemble mean)", "",
          "| task | model | rel. L2 | creeping RMSE |", "|---|---|---|---|"]
    for t, b in res["bootstrap"].items():
        for k in MODELS:
            if k in b:
                L.append(f"| {t} | {k} | {f3(b[k]['rel_l2'][0])}-{f3(b[k]['rel_l2'][1])} | "
                         f"{f3(b[k]['rmse_creeping'][0])}-{f3(b[k]['rmse_creeping'][1])} |")
    L += ["", "FNO ratio intervals (rel. L2; creeping):", ""]
    for t, b in res["bootstrap"].items():
        for k in MODELS[1:]:
            if f"rel_l2_ratio_to_{k}" in b["fno"]:
                a, c = b["fno"][f"rel_l2_ratio_to_{k}"], b["fno"][f"rmse_creeping_ratio_to_{k}"]
                L.append(f"- {t}, FNO / {k}: {f3(a[0])}-{f3(a[1])}; {f3(c[0])}-{f3(c[1])}")
    L += ["", "## Leave one flow out (train: the training cases of three flows; test: every flowing case "
          "of the fourth; with couette out, law (a) and NGF's mu_s, b are calibrated on the chutes)", "",
          "| task | held-out flow | n test | " + " | ".join(MODELS) + " |", "|---|---|---|" + "---|" * len(MODELS)]
    for t, per in res["lofo"].items():
        for fl, r in per.items():
            L.append(f"| {t} | {fl} | {r['n_test']} | " + " | ".join(
                f"{f3(r['metrics'][k]['rel_l2'])} / {f3(r['metrics'][k]['rmse_creeping'])}"
                if k in r["metrics"] else "-" for k in MODELS) + " |")
    L += ["", "Cells: rel. L2 / creeping RMSE.", "",
          f"## Data efficiency (test_interp; {N_SUBSETS} nested random subsets per size, each with a couette case)",
          "", "| task | n train | " + " | ".join(MODELS) + " |", "|---|---|" + "---|" * len(MODELS)]
    for t, per in res["data_efficiency"].items():
        for n, runs in per.items():
            L.append(f"| {t} | {n} | " + " | ".join(
                f3(float(np.mean([r[k]["rel_l2"] for r in runs]))) if all(k in r for r in runs) else "-"
                for k in MODELS) + " |")
    L += ["", "Cells: mean rel. L2 over the subsets.", "", "## Choices made after looking at test numbers", ""]
    L += [f"- {c}" for c in res["post_hoc_choices"]]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--extra", default=None, help="folder of an extra sweep (DIR/results/runs)")
    ap.add_argument("--dataset", default=None, help="dataset.nc (default results/dataset/dataset.nc)")
    ap.add_argument("--configs", nargs="*", default=None,
                    help="names from CONFIGS, or second-grid: the grid declared for the 16-case sweep (default: all)")
    ap.add_argument("--skip-cv", action="store_true", help="only the final report of --final")
    ap.add_argument("--final", default=None, help="name of the final config (default: best CV)")
    ap.add_argument("--select", choices=["rel_l2", "goal"], default="rel_l2",
                    help="best CV by FNO rel L2, or by max(CV ratio / 0.5, CV creeping ratio / 0.3)")
    ap.add_argument("--report", action="store_true",
                    help="train the final choice (--final, else best CV) and report test_interp")
    ap.add_argument("--json", default=None, help="write the rows and final metrics here")
    ap.add_argument("--generalisation", action="store_true",
                    help="ensemble, bootstrap, leave-one-flow-out, data efficiency -> --md")
    ap.add_argument("--md", default=str(ROOT / "docs/results/closure.md"), help="markdown of --generalisation")
    ap.add_argument("--model-dir", default=str(ROOT / "results"),
                    help="results folder whose model/metrics.json and predict/predict_metrics.json go into --md")
    ap.add_argument("--from-json", default=None, help="rewrite --md from a --json of an earlier run")
    ap.add_argument("--train-config", default=None,
                    help="config whose train: block the --generalisation fits use (default config/config.yaml)")
    a = ap.parse_args(argv)
    if a.train_config:
        global TRAIN_CONFIG
        TRAIN_CONFIG = Path(a.train_config)
    if a.from_json:
        res = json.loads(Path(a.from_json).read_text())
        res.update(read_run(a.model_dir))
        write_md(Path(a.md), closure_md(res))
        return 0
    ds = load(a.extra, a.dataset)
    split = np.asarray(ds["split"].values).astype(str)
    print(f"dataset: {ds.sizes['case']} cases; " + ", ".join(f"{s} {int((split == s).sum())}" for s in gd.SPLITS))
    if a.generalisation:
        generalisation(ds, Path(a.md), a.json, a.model_dir)
        return 0
    mu_I_study(ds)
    names = SECOND_GRID if a.configs == ["second-grid"] else a.configs
    rows = [] if a.skip_cv else cv_study(ds, names)
    if not (a.report or a.skip_cv):
        return 0
    if a.final:
        name = a.final
    elif rows:
        # the default task only: a row with other inputs is reported, never chosen
        cands = [r for r in rows if "inputs" not in r["overrides"]] or rows
        if a.select == "goal":  # both goal ratios at once: max(ratio / 0.5, creep ratio / 0.3)
            name = min(cands, key=lambda r: max(r["cv_ratio"] / 0.5, (r["cv_creep_ratio"] or 0) / 0.3))["name"]
        else:
            name = min(cands, key=lambda r: r["cv_fno_rel_l2"])["name"]
    else:
        return 0
    over = dict(CONFIGS)[name]
    metrics = final_report(ds, over, name)
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "final": name, "metrics": metrics}, indent=1,
                                           default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
