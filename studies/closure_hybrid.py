"""Hybrid closure study: an operator that corrects NGF, measured honestly.

    .venv/bin/python -m studies.closure_hybrid --json /tmp/hybrid.json   # CV, final, LOFO
    .venv/bin/python -m studies.closure_hybrid --from-json docs/results/closure_hybrid.json  # rewrite the md
    (the shipped run: --post-hoc)

Tasks ``stress_ngf`` / ``stress_v_ngf`` (granflow.closure.hybrid): the inputs of ``stress`` /
``stress_v`` plus NGF's own solution (ngf_bc / ngf_v, A fitted on the training cases only);
FNO and MLP learn the residual log10 I - log10 I_ngf from zero.

1. Settings by leave-one-case-out CV over the training cases only (granflow.closure.cv), on
   the grid GRID declared below before any CV number was seen; the point with the lowest CV
   rel. L2 of the hybrid FNO is chosen. The CV score of NGF itself (refitted per fold) says
   whether the hybrid helps.
2. The chosen settings, trained on every training case: test_interp and test_extrap rel. L2,
   creeping RMSE, per flow, bootstrap intervals over test cases, the goal ratios against NGF
   with the same information, the hybrid MLP (same NGF channel) and the plain MLP of the
   plain task (config/config.yaml settings, as `granflow train`).
3. Leave one flow out for the hybrid (as studies/closure_study.py --generalisation).

Writes its own page, docs/results/closure_hybrid.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from granflow.atomic import write_text
from granflow.closure import evaluation as ev
from granflow.closure import train as gt
from granflow.closure.hybrid import HYBRID_TASKS
from studies import closure_study as cs

ROOT = Path(__file__).resolve().parents[1]
# declared before any CV or test number of the hybrid grid was seen (overrides of config.yaml's train)
GRID = [
    ("w8 m6 L2 ep500 (config.yaml)", {}),
    ("w8 m6 L2 ep150", {"epochs": 150}),
    ("w8 m6 L2 ep50", {"epochs": 50}),
    ("w8 m6 L2 ep500 wd1e-1", {"weight_decay": 1e-1}),
    ("w16 m8 L2 ep150", {"width": 16, "modes": 8, "epochs": 150}),
    ("w8 m6 L2 ep150 snr0", {"epochs": 150, "loss_min_snr": 0.0}),
]
# declared AFTER the test numbers of the GRID's choice were seen (listed as post hoc wherever
# reported; --post-hoc): fewer inputs for the residual (local state + NGF: it cannot tell cases
# apart by H/d or the end values), a smaller step, a middle weight decay; chosen by CV as before
GRID_POST_HOC = [
    ("mu,p*,ngf ep500 (post hoc)", {"inputs": ["mu", "p_star", "ngf_bc_log10_I"]}),
    ("mu,p*,ngf ep150 (post hoc)", {"inputs": ["mu", "p_star", "ngf_bc_log10_I"], "epochs": 150}),
    ("mu,p*,z_d,H_d,ngf ep500 (post hoc)", {"inputs": ["mu", "p_star", "z_d", "H_d", "ngf_bc_log10_I"]}),
    ("w8 m6 L2 ep500 lr1e-3 (post hoc)", {"lr": 1e-3}),
    ("w8 m6 L2 ep500 wd1e-2 (post hoc)", {"weight_decay": 1e-2}),
]
TESTS = ("test_interp", "test_extrap")
MODELS = ("fno", "mlp", "mlp_plain", "fno_plain", "ngf_bc", "ngf_v", "mu_I")


def cfg_of(task: str, over: dict) -> dict:
    return gt.resolve_config({**cs.default_train(), "direction": task, "extra_tasks": [], **over})


def cv(ds, task: str, grid=GRID) -> list[dict]:
    ngf = HYBRID_TASKS[task][1]
    rows = []
    for name, over in grid:
        t0 = time.perf_counter()
        r = gt.cross_validate(ds, cfg_of(task, over), folds="loco")
        m = r["models"]
        rows.append({"name": name, "overrides": over, "seconds": time.perf_counter() - t0,
                     "fno_rel_l2": m["fno"]["rel_l2"], "fno_rmse_creeping": m["fno"]["rmse_creeping"],
                     "ngf_rel_l2": m[ngf]["rel_l2"], "ngf_rmse_creeping": m[ngf]["rmse_creeping"],
                     "per_case_fno": r["per_case_rel_l2"]["fno"], "per_case_ngf": r["per_case_rel_l2"][ngf]})
        print(f"  CV {task} {name}: hybrid {cs.f3(rows[-1]['fno_rel_l2'])} / {cs.f3(rows[-1]['fno_rmse_creeping'])}"
              f", {ngf} {cs.f3(rows[-1]['ngf_rel_l2'])} / {cs.f3(rows[-1]['ngf_rmse_creeping'])}"
              f" ({rows[-1]['seconds']:.0f} s)", flush=True)
    return rows


def final(ds, task: str, over: dict) -> dict:
    """Hybrid (chosen settings) and the plain task (config.yaml settings) on all training
    cases; metrics on each test split and per flow, bootstrap, goal ratios."""
    split = np.asarray(ds["split"].values).astype(str)
    flows = np.asarray(ds["flow"].values).astype(str)
    tr = split == "train"
    t0 = time.perf_counter()
    res = gt.fit_predict(ds, cfg_of(task, over), tr)
    hyb_seconds = time.perf_counter() - t0
    plain = gt.fit_predict(ds, cfg_of(HYBRID_TASKS[task][0], {}), tr)["preds"]
    preds = {**res["preds"], "mlp_plain": plain["mlp"], "fno_plain": plain["fno"]}
    ngf = HYBRID_TASKS[task][1]
    out = {"task": task, "overrides": over, "fit_seconds": hyb_seconds, "ngf": ngf,
           "A": res["fits"][ngf]["A"], "train_loss_first": res["hist"]["train_loss"][0],
           "train_loss_last": res["hist"]["train_loss"][-1], "splits": {}}
    for s in TESTS + ("train",):
        sel = split == s
        if not sel.any():
            continue
        m = ev.metrics_on(ds, preds, sel)
        f, n = m["fno"], m[ngf]
        r = lambda a, b: (a / b) if (a is not None and b) else None
        out["splits"][s] = {
            "metrics": {k: m[k] for k in MODELS if k in m},
            "per_flow": {fl: {k: v["rel_l2"] for k, v in ev.metrics_on(ds, preds, sel & (flows == fl)).items()
                              if k in MODELS} for fl in sorted(set(flows[sel]))},
            "goal": {"rel_l2_ratio_ngf": r(f["rel_l2"], n["rel_l2"]),
                     "rmse_creeping_ratio_ngf": r(f["rmse_creeping"], n["rmse_creeping"]),
                     "rel_l2_ratio_mlp": r(f["rel_l2"], m["mlp"]["rel_l2"]),
                     "rel_l2_ratio_mlp_plain": r(f["rel_l2"], m["mlp_plain"]["rel_l2"])},
        }
        if s in TESTS:
            out["splits"][s]["bootstrap"] = ev.case_bootstrap(ds, {k: preds[k] for k in MODELS if k in preds},
                                                              np.flatnonzero(sel), n=cs.N_BOOT)
    g = out["splits"].get("test_interp", {}).get("goal", {})
    out["met"] = bool(g and g["rmse_creeping_ratio_ngf"] is not None and g["rmse_creeping_ratio_ngf"] <= 0.5
                      and g["rel_l2_ratio_ngf"] <= 1.0 and g["rel_l2_ratio_mlp"] <= 0.7
                      and g["rel_l2_ratio_mlp_plain"] <= 0.7)
    return out


def lofo(ds, task: str, over: dict) -> dict:
    split = np.asarray(ds["split"].values).astype(str)
    flows = np.asarray(ds["flow"].values).astype(str)
    out = {}
    for fl in sorted(set(flows)):
        tr = (split == "train") & (flows != fl)
        test = (flows == fl) & (split != "excluded")
        o = {**over, "mu_I_calib_flows": ["chute"]} if fl == "couette" else over
        preds = gt.fit_predict(ds, cfg_of(task, o), tr)["preds"]
        out[fl] = {"n_test": int(test.sum()), "metrics": {k: v for k, v in ev.metrics_on(ds, preds, test).items()
                                                          if k in MODELS}}
        print(f"  LOFO {task} {fl}: " + ", ".join(f"{k} {cs.f3(v['rel_l2'])}"
                                                  for k, v in out[fl]["metrics"].items()), flush=True)
    return out


def cell(m: dict | None) -> str:
    return "-" if not m else f"{cs.f3(m['rel_l2'])} / {cs.f3(m['rmse_creeping'])}"


def hybrid_md(res: dict) -> str:
    L = ["# Hybrid closure: an FNO that corrects NGF (`stress_ngf`, `stress_v_ngf`)", "",
         "Written by `python -m studies.closure_hybrid` (run time "
         f"{res['seconds']:.0f} s). Inputs: the plain task's plus NGF's solution with the same boundary "
         "information (A fitted on the training cases only, the training cases use that same A); FNO and "
         "MLP learn log10 I - log10 I_ngf from a zero-initialised last layer (granflow.closure.hybrid). "
         "fno / mlp: the hybrids; fno_plain / mlp_plain: the plain task with config.yaml's settings. "
         "Settings chosen by leave-one-case-out CV over the training cases (grid declared in the script "
         "before any of its numbers were seen; lowest CV rel. L2 of the hybrid FNO).", ""]
    for task, t in res["tasks"].items():
        ngf = HYBRID_TASKS[task][1]
        folds = len(t["cv"][0]["per_case_fno"])
        L += [f"### {task} (corrects {ngf})", "", f"CV over the training cases (LOCO, {folds} folds):", "",
              f"| settings | hybrid FNO CV rel. L2 / creeping | {ngf} CV (refitted per fold) | s |",
              "|---|---|---|---|"]
        for r in t["cv"]:
            L.append(f"| {r['name']}{' (chosen)' if r['name'] == t['chosen'] else ''} | "
                     f"{cs.f3(r['fno_rel_l2'])} / {cs.f3(r['fno_rmse_creeping'])} | "
                     f"{cs.f3(r['ngf_rel_l2'])} / {cs.f3(r['ngf_rmse_creeping'])} | {r['seconds']:.0f} |")
        f = t["final"]
        L += ["", f"Chosen: {t['chosen']}; helps by CV (hybrid CV rel. L2 below {ngf}'s): {t['helps_by_cv']}. "
              f"Fitted A {f['A']:.4g}; training loss {f['train_loss_first']:.4f} (= NGF) -> "
              f"{f['train_loss_last']:.4f}.", "",
              "| split | " + " | ".join(MODELS) + " |", "|---|" + "---|" * len(MODELS)]
        for s, v in f["splits"].items():
            L.append(f"| {s} | " + " | ".join(cell(v["metrics"].get(k)) for k in MODELS) + " |")
        L += ["", "Cells: rel. L2 / creeping RMSE (decades). Goal ratios (hybrid FNO over):", ""]
        for s, v in f["splits"].items():
            g = v["goal"]
            L.append(f"- {s}: / {ngf} rel. L2 {cs.f3(g['rel_l2_ratio_ngf'])} (goal 1), creeping "
                     f"{cs.f3(g['rmse_creeping_ratio_ngf'])} (goal 0.5); / hybrid mlp {cs.f3(g['rel_l2_ratio_mlp'])}, "
                     f"/ plain mlp {cs.f3(g['rel_l2_ratio_mlp_plain'])} (goal 0.7)")
        L += ["", f"Goals met on test_interp: {f['met']}.", "", "Per flow (rel. L2):", "",
              "| split | flow | " + " | ".join(MODELS) + " |", "|---|---|" + "---|" * len(MODELS)]
        for s, v in f["splits"].items():
            if s == "train":
                continue
            for fl, pf in v["per_flow"].items():
                L.append(f"| {s} | {fl} | " + " | ".join(cs.f3(pf.get(k)) for k in MODELS) + " |")
        L += ["", "Bootstrap 95 % intervals over test cases (rel. L2; creeping RMSE):", ""]
        for s in TESTS:
            b = f["splits"].get(s, {}).get("bootstrap")
            if not b:
                continue
            for k in MODELS:
                if k in b:
                    L.append(f"- {s} {k}: {cs.f3(b[k]['rel_l2'][0])}-{cs.f3(b[k]['rel_l2'][1])}; "
                             f"{cs.f3(b[k]['rmse_creeping'][0])}-{cs.f3(b[k]['rmse_creeping'][1])}")
            for k in (ngf, "mlp", "mlp_plain"):
                a, c = b["fno"][f"rel_l2_ratio_to_{k}"], b["fno"][f"rmse_creeping_ratio_to_{k}"]
                L.append(f"- {s} hybrid FNO / {k}: {cs.f3(a[0])}-{cs.f3(a[1])}; {cs.f3(c[0])}-{cs.f3(c[1])}")
        if t.get("lofo"):
            L += ["", "Leave one flow out (hybrid, chosen settings; rel. L2 / creeping):", "",
                  "| held-out flow | n test | "
                  + " | ".join(k for k in MODELS if k in ("fno", "mlp", "ngf_bc", "ngf_v", "mu_I")) + " |",
                  "|---|---|" + "---|" * 5]
            for fl, r in t["lofo"].items():
                L.append(f"| {fl} | {r['n_test']} | " + " | ".join(
                    cell(r["metrics"].get(k)) for k in ("fno", "mlp", "ngf_bc", "ngf_v", "mu_I")) + " |")
        L.append("")
    L += ["Looked at before the grid was declared: one fit of `stress_ngf` at config.yaml's settings "
          "(test_interp hybrid FNO 0.068 against ngf_bc 0.028), while checking the code; it chose nothing "
          "but the decision to search shorter training and more weight decay."]
    if res.get("first_run"):
        L += ["", "Rows marked (post hoc) were declared after the test numbers of the first run's choice "
              f"were seen ({res['first_run']}); the choice among all rows is still by CV only."]
    return "\n".join(L) + "\n"


def write_md(md: Path, text: str) -> None:
    """The study's page, written whole (atomically)."""
    write_text(md, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None, help="dataset.nc (default results/dataset/dataset.nc)")
    ap.add_argument("--tasks", nargs="*", default=list(HYBRID_TASKS))
    ap.add_argument("--no-lofo", action="store_true")
    ap.add_argument("--resume", action="store_true", help="reuse the CV tables of an earlier --json")
    ap.add_argument("--post-hoc", action="store_true",
                    help="stress_ngf: also the GRID_POST_HOC points (declared after test numbers were seen)")
    ap.add_argument("--json", default=None, help="write every number here (after each stage)")
    ap.add_argument("--md", default=str(ROOT / "docs/results/closure_hybrid.md"))
    ap.add_argument("--from-json", default=None, help="rewrite the md page from a --json")
    a = ap.parse_args(argv)
    if a.from_json:
        write_md(Path(a.md), hybrid_md(json.loads(Path(a.from_json).read_text())))
        return 0
    ds = cs.load(None, a.dataset)
    t0 = time.perf_counter()
    res = {"dataset": str(a.dataset), "grid": GRID + (GRID_POST_HOC if a.post_hoc else []), "tasks": {},
           "seconds": 0.0}
    if a.post_hoc:
        res["first_run"] = ("stress_ngf chose w8 m6 L2 ep500 by CV; test_interp 0.068 / 0.209 against "
                            "ngf_bc 0.028 / 0.140")
    done = json.loads(Path(a.json).read_text())["tasks"] if a.resume and a.json and Path(a.json).is_file() else {}

    def dump():
        res["seconds"] = time.perf_counter() - t0
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=1, default=float))

    for task in a.tasks:
        rows = done[task]["cv"] if task in done and "cv" in done[task] else cv(ds, task)  # --resume
        if a.post_hoc and task == "stress_ngf":
            rows = [r for r in rows if "(post hoc)" not in r["name"]] + cv(ds, task, GRID_POST_HOC)
        best = min(rows, key=lambda r: r["fno_rel_l2"])
        t = res["tasks"][task] = {"cv": rows, "chosen": best["name"],
                                  "helps_by_cv": bool(best["fno_rel_l2"] < best["ngf_rel_l2"])}
        dump()
        t["final"] = final(ds, task, best["overrides"])
        print(f"  final {task}: " + json.dumps(t["final"]["splits"]["test_interp"]["goal"]), flush=True)
        dump()
    for task in a.tasks if not a.no_lofo else []:
        t = res["tasks"][task]
        t["lofo"] = lofo(ds, task, dict(GRID + GRID_POST_HOC)[t["chosen"]])
        dump()
    dump()
    write_md(Path(a.md), hybrid_md(res))
    print(f"wrote {a.md} ({res['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
