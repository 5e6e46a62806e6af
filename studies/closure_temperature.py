"""Which temperature carries information for the closure: T, T_local or T_cell as an input.

The granular temperature is the fluctuation state that kinetic theory and fluidity models
carry. dataset.nc holds three (granflow.dataset.build): T about the
window's mean flow (it holds the whole plane's swings, which grow with the box), T_local
about each snapshot's plane mean, and T_cell about the mean of lateral cells of about
coarse_grain.lateral_cell_d diameters (config/study.yaml: 4 d). This script trains each
task's closure with its default inputs and with each temperature added as
log10(rho_p T / p), all with the train config given (its cv_grid chooses width and
modes by cross-validation over the training cases), and prints the CV score of the
chosen point beside the test metrics.

Declared before any number was seen: a temperature input counts as better
for a task only if its CV score over the training cases is lower than the default
inputs'; the test splits are reported, never used to choose. A model with a temperature
input is told the DEM's fluctuation field, which no baseline is (NGF-bc gets the DEM's I
at both ends, mu(I) nothing): it answers "does the state carry it", not "does the learned
closure beat physics with the same information".

Run: .venv/bin/python -m studies.closure_temperature results/study/dataset/dataset.nc
     --train-config config/study.yaml [--tasks state,stress] [--json out.json] [--md out.md]
     [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import yaml

VARIANTS = {"default": None, "+T": "log10_T_star", "+T_local": "log10_T_local_star",
            "+T_cell": "log10_T_cell_star"}


def one(dataset: str, train_cfg: dict, task: str, variant: str) -> dict:
    """Train one (task, variant) in this process; the figures of its metrics."""
    import xarray as xr

    from granflow.closure import train as gt
    from granflow.closure.config import TASKS

    ds = xr.load_dataset(dataset)
    inputs = list(TASKS[task][0]) + ([VARIANTS[variant]] if VARIANTS[variant] else [])
    cfg = {**train_cfg, "direction": task, "inputs": inputs, "outputs": None, "extra_tasks": []}
    t0 = time.perf_counter()
    _, met, _ = gt.train(ds, cfg)
    seconds = time.perf_counter() - t0
    cv = met.get("cv", {}).get("table") or []
    best = min(cv, key=lambda r: r["score"]) if cv else {}
    row = {"task": task, "variant": variant, "inputs": inputs, "seconds": seconds,
           "cv_point": best.get("point"), "cv_score": best.get("score"),
           "cv_fno_rel_l2": best.get("fno_rel_l2"), "cv_fno_rmse_creeping": best.get("fno_rmse_creeping")}
    out = met["task"]["outputs"][0]
    for split in ("train", "test_interp", "test_extrap"):
        m = met["metrics"].get(split, {}).get(out, {})
        for model in ("fno", "mlp", "ngf_bc", "mu_I"):
            if model in m:
                row[f"{split}.{model}.rel_l2"] = m[model].get("rel_l2")
                row[f"{split}.{model}.rmse_creeping"] = m[model].get("rmse_creeping")
    row["n_cases"] = {k: int(v) for k, v in met["splits"].items()}
    return row


def table(rows: list[dict]) -> str:
    head = ("| task | inputs | CV score (chosen point) | test_interp FNO / MLP / NGF-bc rel L2 | "
            "test_interp creeping RMSE FNO / MLP / NGF-bc | test_extrap FNO / MLP / NGF-bc rel L2 |")
    lines = [head, "|---|---|---|---|---|---|"]
    f = lambda v: "-" if v is None else f"{v:.3f}"
    for r in rows:
        pt = r["cv_point"] or {}
        lines.append(
            f"| {r['task']} | {r['variant']} | {f(r['cv_score'])} ({', '.join(f'{k} {v}' for k, v in pt.items())}) | "
            + " / ".join(f(r.get(f"test_interp.{m}.rel_l2")) for m in ("fno", "mlp", "ngf_bc")) + " | "
            + " / ".join(f(r.get(f"test_interp.{m}.rmse_creeping")) for m in ("fno", "mlp", "ngf_bc")) + " | "
            + " / ".join(f(r.get(f"test_extrap.{m}.rel_l2")) for m in ("fno", "mlp", "ngf_bc")) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--train-config", required=True, help="a config whose train: section is used")
    ap.add_argument("--tasks", default="state,stress")
    ap.add_argument("--jobs", type=int, default=2, help="trainings at once (each on one thread)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--md", default=None)
    a = ap.parse_args(argv)
    with open(a.train_config) as fh:
        train_cfg = (yaml.safe_load(fh) or {}).get("train", {})
    train_cfg = {**train_cfg, "num_threads": 1}
    jobs = [(t, v) for t in a.tasks.split(",") for v in VARIANTS]
    print(f"# {len(jobs)} trainings, {a.jobs} at a time; load {os.getloadavg()[0]:.2f}", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        futs = [pool.submit(one, a.dataset, train_cfg, t, v) for t, v in jobs]
        rows = []
        for fut, (t, v) in zip(futs, jobs):
            rows.append(fut.result())
            print(f"# {t} {v}: CV {rows[-1]['cv_score']}, {rows[-1]['seconds']:.0f} s", flush=True)
    text = table(rows)
    print(text)
    print(f"# total {time.perf_counter() - t0:.0f} s; load {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=str))
    if a.md:
        Path(a.md).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
