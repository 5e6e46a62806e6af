"""The steady continuum solver on a sweep's data: fit on training cases, solve every case.

    python -m studies.solver --dataset results/dataset/dataset.nc -o OUT [--page docs/results/solver.md]
    python -m studies.solver -o OUT --page docs/results/solver.md --page-only

Runs the workflow's three solver stages (granflow.solver.pipeline, the rules solve_fit,
solve_train and solve) on a dataset.nc with the ``solve`` settings of --config (default
config/config.yaml, filled from the schema): every fold's closures fitted on its training
cases only (``all``; ``lofo_<flow>`` without that flow; the vertical chute never trained),
the learned closure trained per fold (an ensemble of ``members`` seeds on ``all``), every
case solved from its case.yaml and scored against its profiles.nc. Writes
OUT/fits/<fold>/{closures.json, learned_<k>.pt, learned.json}, OUT/solve/ (the rule
solve's files: <case>.nc, .comparison.json, .png, solve_metrics.json), OUT/cost.json (CPU
seconds of each stage, one thread: the cost of the rules) and, with --page, the results
page (figures into <page stem>/). Per-flow figures pool the points of the flow's cases;
the intervals are 95 % percentile bootstraps over cases; the ensemble interval is the
members' mean +- z sigma, sigma^2 = members' variance + DEM standard error^2.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import datetime as dt
import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import xarray as xr

from granflow.atomic import write_text
from granflow.config import schema
from granflow.solver import pipeline

CLOSURES = pipeline.CLOSURES


def run(dataset: Path, out: Path, settings: dict, log) -> dict:
    with xr.open_dataset(dataset, decode_times=False) as ds:
        flows = sorted({str(f) for f in ds["flow"].values})
        cases = [str(c) for c in ds["case_name"].values]
    folds = pipeline.folds(flows, settings)
    cost = {}
    for fold in folds:
        d = out / "fits" / fold
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.process_time()
        pipeline.fit_fold(dataset, fold, settings, d / "closures.json", log=log)
        cost[f"solve_fit {fold}"] = time.process_time() - t0
    for fold in folds:
        d = out / "fits" / fold
        t0 = time.process_time()
        pipeline.train_fold(dataset, d / "closures.json", fold, settings,
                            [d / f"learned_{k}.pt" for k in range(pipeline.n_members(fold, settings))],
                            d / "learned.json", log=log)
        cost[f"solve_train {fold}"] = time.process_time() - t0
    t0 = time.process_time()
    pipeline.solve_cases(dataset, cases, {f: out / "fits" / f for f in folds}, settings, out / "solve",
                         out / "solve" / "solve_metrics.json", log=log)
    cost["solve"] = time.process_time() - t0
    doc = {"meta": meta(dataset), "cpu_s": cost}
    write_text(out / "cost.json", json.dumps(doc, indent=1))
    return doc


def meta(dataset: Path) -> dict:
    def git(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, check=True,
                                  cwd=Path(__file__).parent).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None
    return {"date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "commit": git("rev-parse", "--short", "HEAD"), "dirty": bool(git("status", "--porcelain")),
            "dataset": str(dataset), "command": "python -m " + " ".join(["studies.solver"] + sys.argv[1:]),
            "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, "
                       f"python {platform.python_version()}"}


def _f(v, p=3):
    return "-" if v is None else f"{v:.{p}f}"


def _ci(r, key, p=3):
    """value [lo, hi] of a pooled row and its bootstrap interval (none for one case: every
    resample of one case is that case)."""
    ci = (r.get("ci95") or {}).get(key) if r.get("n_cases", 0) > 1 else None
    return _f(r.get(key), p) + (f" [{ci[0]:.{p}f}, {ci[1]:.{p}f}]" if ci else "")


def _table(tab: dict, head: str) -> list[str]:
    lines = [(f"| {head} | closure | cases | vx RMSE/U [95 %] | /noise | vx max/U | creeping RMSE (dec) "
              "[95 %] | /noise | flowing RMSE (dec) [95 %] | /noise |"),
             "|---|---|---|---|---|---|---|---|---|---|"]
    for flow, by in tab.items():
        for cl, r in by.items():
            lines.append(f"| {flow} | {cl} | {r['n_cases']} | {_ci(r, 'vx_rmse_U')} | "
                         f"{_f(r.get('vx_rmse_U_over_noise'), 1)} | {_f(r.get('vx_max_U'))} | "
                         f"{_ci(r, 'rmse_log10_I_creeping')} ({r.get('n_creeping', 0)}) | "
                         f"{_f(r.get('rmse_log10_I_creeping_over_noise'), 1)} | "
                         f"{_ci(r, 'rmse_log10_I_flowing')} | {_f(r.get('rmse_log10_I_flowing_over_noise'), 1)} |")
    return lines + [""]


def page(out: Path, fig_names: list[str]) -> str:
    cost = json.loads((out / "cost.json").read_text())
    m = cost["meta"]
    res = json.loads((out / "solve" / "solve_metrics.json").read_text())
    fit_all = json.loads((out / "fits" / "all" / "closures.json").read_text())
    learned = json.loads((out / "fits" / "all" / "learned.json").read_text())
    fits, cl = fit_all["fits"], fit_all["closures"]
    L = fits["local_laws"]
    st = res["settings"]
    lines = ["# The steady continuum solver from parameters alone", "",
             f"- date: {m['date_utc']}; commit {m['commit']}{' (uncommitted changes)' if m['dirty'] else ''}",
             f"- data: {m['dataset']} ({len(res['per_case'])} cases)",
             f"- command: `{m['command']}` (the workflow's rules solve_fit, solve_train, solve: "
             "granflow.solver.pipeline)",
             f"- machine: {m['machine']}; one thread", "",
             ("`granflow solve` (granflow.solver) predicts phi, p, tau, mu, I, gamma_dot, g and vx "
              "from base to plate or free surface, wall layers included, from a case's parameters "
              "alone. No DEM number of a scored case enters its solve."), "",
             "## What was fitted, on the training cases only", "",
             ("Folds: " + "; ".join(f"`{f}` ({len(r['training_cases'])} training cases, without "
                                   f"{', '.join(r['exclude_flows'])}; {r['members']} learned member(s))"
                                   for f, r in res["folds"].items()) + "."), "",
             f"Fold `all`, training cases: {', '.join(fit_all['training_cases'])}.", "",
             (f"- phi(I) = {fits['phi_law']['phi_c']:.4f} - {fits['phi_law']['a']:.4f} I "
              f"(all training points, rms {fits['phi_law']['rms']:.3f})."),
             (f"- p / (-sigma_zz) = {fits['normal_ratio']['normal_ratio']:.4f} (median; 10-90 %: "
              f"{fits['normal_ratio']['q10']:.3f}-{fits['normal_ratio']['q90']:.3f})."),
             (f"- Local law on the couette training points (I {L['I_range'][0]:.4f}-{L['I_range'][1]:.4f}), "
              f"least squares in mu: `local` (Jop form) mu_s {L['jop']['mu_s']:.4f}, mu_2 "
              f"{L['jop']['mu_2']:.4f}, I_0 {L['jop']['I_0']:.4f}"
              + (" (mu_2 - mu_s fixed at Jop et al. 2006's 0.2616: the free fit is unconstrained by this "
                 "range)" if L["jop_free"].get("unconstrained") else "")
              + f"; linear (`local_linear`, NGF's mu_s and b): mu_s {L['linear']['mu_s']:.4f}, "
                f"b {L['linear']['b']:.3f}."),
             ]
    for name in pipeline.PHYSICS:
        p = cl[name]
        w = p["wall"]
        extra = f"A = {p['A']:.4f}, " if name == "ngf" else ""
        lines.append(f"- `{name}`: {extra}wall law {fits[name]['chosen']}: slip coefficients "
                     f"lattice {w['slip_coef']['lattice']:.3f}, amorphous {w['slip_coef']['amorphous']:.3f}; "
                     f"training loss {fits[name]['train_loss']:.3f}.")
    mem = learned["members"]
    ls = learned["settings"]
    lines.append(f"- `learned`: a 1-D FNO (width {ls['width']}, {ls['modes']} modes, {ls['n_layers']} layers) "
                 "reading (mu, phi, z/d) and returning positive factor fields on NGF's A^2 and g_loc, "
                 f"trained end to end through the fluidity solve, Adam lr {ls['lr']:g}, {ls['epochs']} epochs, "
                 f"on the fitted NGF; {len(mem)} members (seeds {', '.join(str(x['seed']) for x in mem)}): "
                 "training loss " + ", ".join(f"{x['train_loss_first']:.2f} -> {x['train_loss_last']:.2f}"
                                              for x in mem) + ".")
    lines += ["", ("Loss of every end-to-end fit: mean over training cases of (vx RMSE / 0.05 U)^2 + "
                   "(RMSE of log10 I / 0.25 decades)^2 over the whole DEM bed. The settings (loss scales, "
                   f"epochs {ls['epochs']}, {st['members']} members, interval {st['interval']}) were set "
                   "before any test case was solved; the epochs were chosen for the cost of the rule "
                   "(training numbers only). No choice was made after seeing test numbers."), "",
              "## Scores per flow", "",
              (f"Creeping: DEM I < {res['groups']['creeping_I']:g}; log10 I floored at "
               f"{res['groups']['I_floor']:g}; vx error over U (plate speed; the DEM's surface speed on the "
               "chute, its largest speed on the vertical chute), over the whole DEM bed, wall layers "
               "included. `/noise`: over the DEM's pooled noise floor on the same points. Brackets: 95 % "
               "percentile bootstrap over the flow's cases (none for a single case)."), "",
              ("### Held-out cases (test_interp, test_extrap and val: no solver fit reads val)"), ""]
    lines += _table(res["per_flow"]["held_out"], "flow")
    lines += ["### Leave one flow out", "",
              ("Every closure fitted (the learned one trained) without the flow's cases, then scored on all "
               "its non-excluded cases; the vertical chute is in no fold's training cases (scored with fold "
               "`all`). Couette is in every fold: it calibrates mu(I). Without the chute no case informs "
               "the amorphous walls, whose slip coefficient is held at its start."), ""]
    lines += _table(res["per_flow"]["lofo"], "left out")
    if res["per_flow"].get("excluded"):
        lines += ["### Excluded cases (the DEM failed its steady test; scored apart)", ""] + \
            _table(res["per_flow"]["excluded"], "flow")
    if res["per_flow"].get("train"):
        lines += ["### Training cases (in sample)", ""] + _table(res["per_flow"]["train"], "flow")
    ens = res["ensemble"]
    lines += [f"## The ensemble's {100 * ens['interval']:.0f} % interval", "",
              ("Members' mean +- z sigma at each DEM point, sigma^2 = the members' variance (ddof 1) plus the "
               "DEM's squared standard error there; coverage: the fraction of DEM points inside. `spread "
               "share`: median of member spread / sigma."), "",
              "| cases | flow | vx coverage | points | spread share | log10 I coverage | spread share |",
              "|---|---|---|---|---|---|---|"]
    for g in ("held_out", "lofo"):
        for flow, c in ens.get(g, {}).items():
            lines.append(f"| {g} | {flow} | {_f(c['vx']['coverage'], 2)} | {c['vx']['n_points']} | "
                         f"{_f(c['vx']['spread_share_median'], 2)} | {_f(c['log10_I']['coverage'], 2)} | "
                         f"{_f(c['log10_I']['spread_share_median'], 2)} |")
    lines += [""] + goals(res)
    t = res["timing"]
    lines += ["## Cost", "",
              "Median solve per case, one thread: " + ", ".join(
                  f"{c} {t['solve_s_median'][c] * 1e3:.1f} ms (max {t['solve_s_max'][c] * 1e3:.1f})"
                  for c in t["solve_s_median"]) +
              f". The DEM's median CPU time per case: {_f(t['dem_total_cpu_s_median'], 1)} s (simulate + "
              "parse + coarse-grain; Snakemake benchmark files).", "",
              "CPU seconds of the solver's stages (one thread; each is one workflow job): " + ", ".join(
                  f"{k} {v:.1f}" for k, v in cost["cpu_s"].items()) +
              f"; total {sum(cost['cpu_s'].values()):.0f} s.", "",
              "## Figures", ""]
    lines += [f"![{n}](solver/{n})" for n in fig_names]
    return "\n".join(lines) + "\n"


def goals(res: dict) -> list[str]:
    """The issue's goals for the learned closure, measured (held-out cases; LOFO folds)."""
    out = ["## The goals, measured", "", "| goal | flow | learned | NGF | met |", "|---|---|---|---|---|"]
    for flow, by in res["per_flow"]["held_out"].items():
        le, ng = by["learned"], by["ngf"]
        out.append(f"| vx within 0.05 U at every height (held out) | {flow} | {_f(le.get('vx_max_U'))} | "
                   f"{_f(ng.get('vx_max_U'))} | {'yes' if (le.get('vx_max_U') or 1) <= 0.05 else 'no'} |")
        lc, nc = le.get("rmse_log10_I_creeping"), ng.get("rmse_log10_I_creeping")
        if lc is not None and nc:
            out.append(f"| creeping RMSE <= 0.5 x NGF (held out) | {flow} | {lc / nc:.2f} x | 1 | "
                       f"{'yes' if lc <= 0.5 * nc else 'no'} |")
            r = le.get("rmse_log10_I_creeping_over_noise")
            out.append(f"| creeping RMSE <= 2 x DEM noise floor (held out) | {flow} | {_f(r, 2)} x | "
                       f"{_f(ng.get('rmse_log10_I_creeping_over_noise'), 2)} x | "
                       f"{'yes' if r is not None and r <= 2 else 'no'} |")
    for flow, by in res["per_flow"]["lofo"].items():
        le, ng = by["learned"], by["ngf"]
        for key, what in (("vx_rmse_U", "vx RMSE"), ("rmse_log10_I_creeping", "creeping RMSE"),
                          ("rmse_log10_I_flowing", "flowing RMSE")):
            if le.get(key) is not None and ng.get(key):
                q = le[key] / ng[key]
                out.append(f"| leave-one-flow-out {what} <= 1.1 x NGF | {flow} | {q:.2f} x | 1 | "
                           f"{'yes' if q <= 1.1 else 'no'} |")
    t = res["timing"]
    out.append(f"| a solve <= 0.1 s on one core | all | median {t['solve_s_median']['learned'] * 1e3:.0f} ms, "
               f"max {t['solve_s_max']['learned'] * 1e3:.0f} ms | median {t['solve_s_median']['ngf'] * 1e3:.1f} ms | "
               f"{'yes' if t['solve_s_max']['learned'] <= 0.1 else 'no'} |")
    for g in ("held_out", "lofo"):
        for flow, c in res["ensemble"].get(g, {}).items():
            v = c["all"]["coverage"]
            out.append(f"| {100 * res['ensemble']['interval']:.0f} % interval covers 85-95 % of DEM points "
                       f"({g}, vx and log10 I) | {flow} | {_f(v, 2)} | | "
                       f"{'yes' if v is not None and 0.85 <= v <= 0.95 else 'no'} |")
    if "vertical_chute" not in res["per_flow"]["lofo"]:
        out.append("| vertical chute no worse than NGF by 10 % | vertical_chute | not measured: no vertical "
                   "chute in this dataset | | - |")
    return out + [""]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset")
    ap.add_argument("--config", default=None, help="its solve section (default config/config.yaml)")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--page", help="write the results page here (figures into <page stem>/)")
    ap.add_argument("--page-only", action="store_true", help="only rewrite the page from OUT")
    args = ap.parse_args(argv)
    out = Path(args.output)
    if not args.page_only:
        if not args.dataset:
            ap.error("--dataset is required unless --page-only")
        cfg = schema.with_default_config(
            __import__("yaml").safe_load(Path(args.config).read_text()) if args.config else {})
        settings = schema.fill(cfg)["solve"]
        run(Path(args.dataset), out, settings, log=lambda m: print(m, file=sys.stderr))
    if args.page:
        res = json.loads((out / "solve" / "solve_metrics.json").read_text())
        page_path = Path(args.page)
        assets = page_path.with_suffix("")
        assets.mkdir(parents=True, exist_ok=True)
        figs = []
        for name, row in res["per_case"].items():
            if row["split"] in pipeline.HELD_OUT or row["lofo_fold"] == "all":
                f = f"{name.replace('/', '__')}.png"
                shutil.copyfile(out / "solve" / f"{name}.png", assets / f)
                figs.append(f)
        write_text(page_path, page(out, figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
