"""Closure study (issue 4, item 6): model selection by cross-validation over the training
cases only, then one test_interp report per final choice.

    .venv/bin/python benchmarks/closure_study.py                       # default sweep
    .venv/bin/python benchmarks/closure_study.py --extra /tmp/more      # + extra train cases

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

from granflow import dataset as gd
from granflow import train as gt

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
    # session 2 (16-case default sweep: denser gravity_shear, flowing chutes). The FNO at the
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
SESSION2 = ["w16 m12 L4"] + [n for n, _ in CONFIGS[[n for n, _ in CONFIGS].index("w16 m12 L4 snr1"):]]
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
        assign[str(gd.load_case_yaml(r / "case.yaml")["case"])] = "train"
    allr = runs + new
    return gd.build_dataset([str(r / "profiles.nc") for r in allr], [str(r / "case.yaml") for r in allr],
                            n_xi=int(ds.attrs["n_xi"]), wall_layer_d=float(ds.attrs["wall_layer_d"]),
                            split_rules={"assign": assign}, seed=int(ds.attrs["seed"]),
                            extent_phi_fraction=float(ds.attrs["extent_phi_fraction"]),
                            I_floor=float(ds.attrs["I_floor"]))


def mu_I_study(ds) -> None:
    split = np.asarray(ds["split"].values).astype(str)
    tr = split == "train"
    y, I = gt.stack(ds, ["log10_I"]), gt.field(ds, "I")
    print("\n== local mu(I) baseline: fit variants (train cases; LOCO CV of the inverted law) ==")
    print(f"{'variant':32s} {'mu_s':>6s} {'mu_2':>6s} {'I_0':>7s} {'n':>4s} {'CV rel':>7s} {'CV creep':>8s}")
    for name, over in MU_I_VARIANTS:
        cfg = gt.resolve_config(over)
        fit = gt.fit_mu_I_baseline(ds, cfg, tr)[0]
        held = {}
        for i in np.flatnonzero(tr):
            sub = tr.copy()
            sub[i] = False
            held[i] = gt.baseline_mu_I(ds, ["log10_I"], "inverse", *gt.fit_mu_I_baseline(ds, cfg, sub))[i, 0]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--extra", default=None, help="folder of an extra sweep (DIR/results/runs)")
    ap.add_argument("--dataset", default=None, help="dataset.nc (default results/dataset/dataset.nc)")
    ap.add_argument("--configs", nargs="*", default=None, help="names from CONFIGS (default: all)")
    ap.add_argument("--skip-cv", action="store_true", help="only the final report of --final")
    ap.add_argument("--final", default=None, help="name of the final config (default: best CV)")
    ap.add_argument("--select", choices=["rel_l2", "goal"], default="rel_l2",
                    help="best CV by FNO rel L2, or by max(CV ratio / 0.5, CV creeping ratio / 0.3)")
    ap.add_argument("--report", action="store_true",
                    help="train the final choice (--final, else best CV) and report test_interp")
    ap.add_argument("--json", default=None, help="write the rows and final metrics here")
    a = ap.parse_args(argv)
    ds = load(a.extra, a.dataset)
    split = np.asarray(ds["split"].values).astype(str)
    print(f"dataset: {ds.sizes['case']} cases; " + ", ".join(f"{s} {int((split == s).sum())}" for s in gd.SPLITS))
    mu_I_study(ds)
    names = SESSION2 if a.configs == ["session2"] else a.configs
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
