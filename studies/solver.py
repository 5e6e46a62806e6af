"""The steady continuum solver on a sweep's data: fit on training cases, solve every case.

    python -m studies.solver --dataset results/dataset/dataset.nc -o OUT [--page docs/results/solver.md]

Fits every closure of granflow.solver.fit on the dataset's training split (nothing else),
solves every case of the dataset from its case.yaml alone, and scores each against its
profiles.nc (granflow.solver.evaluate). Writes OUT/closures.json, OUT/solver_metrics.json
(per case and per flow, the fits, the timing), OUT/<case>.png (vx, I, phi: DEM and every
closure) and, with --page, the results page. Splits: ``test`` = test_interp + test_extrap,
``train``, ``excluded`` (the DEM failed the steady test: scored, but apart). Per flow the
RMSEs pool the points of the flow's cases (sqrt of the point-weighted mean square).
Timing: the median of 7 solves per case and closure, one thread (OMP/BLAS threads set to 1
before numpy loads), against the DEM's CPU time from the Snakemake benchmark files.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import datetime as dt
import json
import platform
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

from granflow.atomic import write_text
from granflow.solver import evaluate, fit, from_params, solve_profile
from granflow.solver.core import NoSteadySolution

CLOSURES = ("local", "local_linear", "ngf", "learned")
# the learned closure's settings, fixed before it was trained (the project's FNO size: width 8,
# 6 modes, 2 layers); no setting was chosen on a test number
LEARNED = {"epochs": 300, "lr": 3e-3, "width": 8, "modes": 6, "n_layers": 2, "seed": 0}
GROUPS = {"test": ("test_interp", "test_extrap"), "train": ("train",), "excluded": ("excluded",),
          "all": ("train", "test_interp", "test_extrap", "val", "excluded")}


def pooled(rows: list[dict]) -> dict:
    """Per-flow summary of per-case metrics: point-weighted RMS of the RMSEs and noise floors,
    the worst vx error, and the cases."""
    out = {"n_cases": len(rows), "cases": [r["case"] for r in rows]}
    ok = [r for r in rows if "error" not in r]
    out["n_failed"] = len(rows) - len(ok)
    if not ok:
        return out

    def pool(key, nkey):
        num = sum(r[nkey] * r[key] ** 2 for r in ok if r.get(key) is not None and r[nkey])
        den = sum(r[nkey] for r in ok if r.get(key) is not None and r[nkey])
        return float(np.sqrt(num / den)) if den else None

    out["vx_rmse_U"] = pool("vx_rmse_U", "n_points")
    out["vx_max_U"] = max(r["vx_max_U"] for r in ok)
    out["noise_vx_U"] = pool("noise_vx_U", "n_points")
    for zone in ("creeping", "flowing"):
        out[f"rmse_log10_I_{zone}"] = pool(f"rmse_log10_I_{zone}", f"n_{zone}")
        out[f"noise_log10_I_{zone}"] = pool(f"noise_log10_I_{zone}", f"n_{zone}")
        out[f"n_{zone}"] = int(sum(r[f"n_{zone}"] for r in ok))
    for a, b in (("vx_rmse_U", "noise_vx_U"), ("rmse_log10_I_creeping", "noise_log10_I_creeping"),
                 ("rmse_log10_I_flowing", "noise_log10_I_flowing")):
        out[f"{a}_over_noise"] = (out[a] / out[b]) if out.get(a) is not None and out.get(b) else None
    out["phi_rmse"] = pool("phi_rmse", "n_points")
    out["H_err_d_mean"] = float(np.mean([r["H_err_d"] for r in ok]))
    return out


def run(dataset: Path, out: Path, runs: Path | None, benchmarks: Path | None) -> dict:
    doc = fit.fit_all(dataset, runs, log=lambda m: print(m, file=sys.stderr))
    write_text(out / "closures.json", json.dumps(doc, indent=1))
    closures = fit.load_closures(out / "closures.json")
    cases = fit.load_cases(dataset, runs)
    train_cases = [c for c in cases if c.split == "train"]
    import torch

    from granflow.solver import learned
    torch.set_num_threads(1)
    lc, history = learned.train(closures["ngf"], train_cases, **LEARNED,
                                log=lambda m: print(m, file=sys.stderr))
    learned.save(lc, out / "learned.pt")
    closures["learned"] = learned.load(out / "learned.pt")
    bench = Path(benchmarks) if benchmarks else dataset.parent.parent / "benchmarks"
    per_case = {}
    for c in cases:
        row = {"flow": c.flow, "split": c.split, "dem_cost": evaluate.dem_cpu_seconds(bench, c.name),
               "closures": {}}
        sols = {}
        for name in CLOSURES:
            cl = closures[name]
            try:
                prof = solve_profile(c.spec, cl)
            except NoSteadySolution as exc:
                row["closures"][name] = {"case": c.name, "error": str(exc)}
                continue
            sols[name] = prof
            m = evaluate.compare(prof, c.dem, c.spec.d_mean)
            m["solve_s"] = evaluate.solve_seconds(lambda c=c, cl=cl: solve_profile(c.spec, cl))
            m["iterations"] = prof["iterations"]
            row["closures"][name] = {"case": c.name, **m}
        per_case[c.name] = row
        evaluate.figure(c.dem, sols, out / f"{c.name.replace('/', '__')}.png", d_mean=c.spec.d_mean,
                        title=f"{c.name} ({c.split}): DEM against the solver from parameters alone")
        print(f"{c.name} [{c.split}]: " + ", ".join(
            f"{n} vx {r.get('vx_rmse_U', float('nan')):.3f} U" for n, r in row["closures"].items()),
            file=sys.stderr)
    per_flow = {}
    for group, splits in GROUPS.items():
        per_flow[group] = {}
        for flow in sorted({r["flow"] for r in per_case.values()}):
            names = [n for n, r in per_case.items() if r["flow"] == flow and r["split"] in splits]
            if names:
                per_flow[group][flow] = {cl: pooled([per_case[n]["closures"][cl] for n in names])
                                         for cl in CLOSURES}
    times = {cl: [r["closures"][cl]["solve_s"] for r in per_case.values()
                  if "solve_s" in r["closures"][cl]] for cl in CLOSURES}
    dem = [r["dem_cost"]["total_cpu_s"] for r in per_case.values() if r["dem_cost"]]
    sim = [r["dem_cost"]["simulate"]["cpu_s"] for r in per_case.values() if "simulate" in r["dem_cost"]]
    timing = {"solve_s_median": {cl: statistics.median(t) for cl, t in times.items() if t},
              "solve_s_max": {cl: max(t) for cl, t in times.items() if t},
              "dem_total_cpu_s_median": statistics.median(dem) if dem else None,
              "dem_simulate_cpu_s_median": statistics.median(sim) if sim else None,
              "threads": os.environ.get("OMP_NUM_THREADS")}
    return {"meta": meta(dataset), "settings": {"creeping_I": evaluate.CREEP_I, "I_floor": evaluate.I_FLOOR,
                                                "extent_fraction": evaluate.EXTENT_FRACTION,
                                                "groups": {k: list(v) for k, v in GROUPS.items()}},
            "fits": {**doc["fits"], "learned": {**LEARNED, "train_loss_first": history[0],
                                                "train_loss_last": history[-1],
                                                "history_every_10": history[::10]}},
            "closures": {**doc["closures"], "learned": closures["learned"].params()},
            "training_cases": doc["training_cases"],
            "per_flow": per_flow, "per_case": per_case, "timing": timing}


LOFO_FLOWS = ("gravity_shear", "chute", "bidisperse_shear")  # couette calibrates the local law


def lofo(dataset: Path, runs: Path | None) -> dict:
    """Leave one flow out: fit every closure (and train the learned one) on the training
    cases of the other flows, then solve every case of the left-out flow. Couette stays in
    every fold: it calibrates mu(I). Without the chute no case informs the amorphous walls,
    whose slip coefficient is held at its start (granflow.solver.fit)."""
    from granflow.solver import learned
    out = {}
    cases = fit.load_cases(dataset, runs)
    for flow in LOFO_FLOWS:
        doc = fit.fit_all(dataset, runs, exclude_flows=(flow,), log=lambda m: print(m, file=sys.stderr))
        closures = {n: from_params(p, n) for n, p in doc["closures"].items()}
        train_cases = [c for c in cases if c.split == "train" and c.flow != flow]
        closures["learned"], hist = learned.train(closures["ngf"], train_cases, **LEARNED,
                                                  log=lambda m: print(m, file=sys.stderr))
        rows = {cl: [] for cl in CLOSURES}
        for c in (c for c in cases if c.flow == flow and c.split != "excluded"):
            for cl in CLOSURES:
                try:
                    m = evaluate.compare(solve_profile(c.spec, closures[cl]), c.dem, c.spec.d_mean)
                    rows[cl].append({"case": c.name, **m})
                except NoSteadySolution as exc:
                    rows[cl].append({"case": c.name, "error": str(exc)})
        out[flow] = {"closures": doc["closures"], "training_cases": [c.name for c in train_cases],
                     "learned_train_loss": [hist[0], hist[-1]],
                     "scores": {cl: pooled(r) for cl, r in rows.items()},
                     "per_case": {cl: r for cl, r in rows.items()}}
    return out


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


def page(res: dict, fig_names: list[str]) -> str:
    m, fits = res["meta"], res["fits"]
    L = fits["local_laws"]
    lines = ["# The steady continuum solver from parameters alone (draft)", "",
             f"- date: {m['date_utc']}; commit {m['commit']}{' (uncommitted changes)' if m['dirty'] else ''}",
             ("- config: config/config.yaml (the default sweep: couette, gravity_shear, chute, "
             f"bidisperse_shear; 16 cases), data {m['dataset']}"),
             f"- command: `{m['command']}`", f"- machine: {m['machine']}", "",
             ("`granflow solve` (granflow.solver) predicts phi, p, tau, mu, I, gamma_dot, g and vx "
             "from base to plate or free surface, wall layers included, from a case's parameters "
             "alone: the stress from each flow's momentum balance, phi from phi(I) iterated with "
             "p, the bed height from the case's amount of grains, the plate stress from V by a "
             "root find. No DEM number of a scored case enters its solve."), "",
             "## What was fitted, on the training cases only", "",
             f"Training cases ({len(res['training_cases'])}): " + ", ".join(res["training_cases"]) + ".", "",
             (f"- phi(I) = {fits['phi_law']['phi_c']:.4f} - {fits['phi_law']['a']:.4f} I "
             f"(all training points, rms {fits['phi_law']['rms']:.3f})."),
             (f"- p / (-sigma_zz) = {fits['normal_ratio']['normal_ratio']:.4f} (median; 10-90 %: "
             f"{fits['normal_ratio']['q10']:.3f}-{fits['normal_ratio']['q90']:.3f}): the DEM's "
             "normal-stress differences, so that mu and I mean the DEM's tau/p and p."),
             (f"- Local law on the couette training points (I {L['I_range'][0]:.4f}-{L['I_range'][1]:.4f}), "
             f"least squares in mu: Jop form with all three free gives mu_s {L['jop_free'].get('mu_s', float('nan')):.3f}, "
             f"mu_2 {L['jop_free'].get('mu_2', float('nan')):.3f} +- {L['jop_free'].get('mu_2_err', float('nan')):.3f}, "
             f"I_0 {L['jop_free'].get('I_0', float('nan')):.3f} +- {L['jop_free'].get('I_0_err', float('nan')):.3f}: "
             f"{'unconstrained' if L['jop_free']['unconstrained'] else 'constrained'} by this range, so "
             f"`local` fixes mu_2 - mu_s = 0.2616 (Jop et al. 2006): mu_s {L['jop']['mu_s']:.4f}, "
             f"I_0 {L['jop']['I_0']:.4f}. Linear law (`local_linear`, and NGF's mu_s, b): "
             f"mu_s {L['linear']['mu_s']:.4f} +- {L['linear']['mu_s_err']:.4f}, b {L['linear']['b']:.3f} "
             f"+- {L['linear']['b_err']:.3f}."),
             ]
    for name in CLOSURES[:3]:
        p = res["closures"][name]
        w = p["wall"]
        extra = f"A = {p['A']:.4f}, " if name == "ngf" else ""
        lines.append(f"- `{name}`: {extra}wall law {fits[name]['chosen']}: slip coefficients "
                     f"lattice {w['slip_coef']['lattice']:.3f}, amorphous {w['slip_coef']['amorphous']:.3f} "
                     f"({w['slip_law']}); training loss {fits[name]['train_loss']:.3f}.")
    lf = fits["learned"]
    lines.append(f"- `learned`: a 1-D FNO (width {lf['width']}, {lf['modes']} modes, {lf['n_layers']} "
                 "layers) reading (mu, phi, z/d) and returning two positive factor fields on NGF's "
                 "A^2 and g_loc (each in [e^-1.5, e^1.5]), trained end to end through a torch copy of "
                 f"the fluidity solve, Adam lr {lf['lr']:g}, {lf['epochs']} epochs, on the fitted NGF "
                 f"(its A, walls, phi(I) held): training loss {lf['train_loss_first']:.3f} -> "
                 f"{lf['train_loss_last']:.3f} (granflow.solver.learned).")
    lines += ["", ("Loss of every end-to-end fit: mean over training cases of (vx RMSE / 0.05 U)^2 + "
              "(RMSE of log10 I / 0.25 decades)^2 over the whole DEM bed; the scales and every "
              "option were set before any test case was solved. No choice was made after seeing "
              "test numbers."), "",
              "## Scores per flow", "",
              (f"Creeping: DEM I < {res['settings']['creeping_I']:g}; log10 I floored at "
              f"{res['settings']['I_floor']:g}; vx error over U (plate speed; the DEM's surface speed "
              "on the chute). `/noise`: over the DEM's pooled noise floor on the same points."), ""]
    for group in ("test", "all", "excluded"):
        tab = res["per_flow"].get(group)
        if not tab:
            continue
        lines += [f"### {group} cases", "",
                  ("| flow | closure | cases | vx RMSE/U | /noise | vx max/U | creeping RMSE (dec) | /noise | "
                  "flowing RMSE (dec) | /noise | H err (d) |"),
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for flow, by in tab.items():
            for cl, r in by.items():
                lines.append(f"| {flow} | {cl} | {r['n_cases']} | {_f(r.get('vx_rmse_U'))} | "
                             f"{_f(r.get('vx_rmse_U_over_noise'), 1)} | {_f(r.get('vx_max_U'))} | "
                             f"{_f(r.get('rmse_log10_I_creeping'))} ({r.get('n_creeping', 0)}) | "
                             f"{_f(r.get('rmse_log10_I_creeping_over_noise'), 1)} | "
                             f"{_f(r.get('rmse_log10_I_flowing'))} | {_f(r.get('rmse_log10_I_flowing_over_noise'), 1)} | "
                             f"{_f(r.get('H_err_d_mean'), 2)} |")
        lines.append("")
    if res.get("lofo"):
        lines += ["### Leave one flow out", "",
                  ("Every closure fitted (the learned one trained) without the flow's cases, then "
                  "scored on all its steady cases. Couette is in every fold (it calibrates mu(I)); "
                  "without the chute no case informs the amorphous walls, whose slip coefficient "
                  "is held at its start (1 navier, 2 friction)."), "",
                  ("| left out | closure | cases | vx RMSE/U | vx max/U | creeping RMSE (dec) | /noise | "
                  "flowing RMSE (dec) | /noise |"), "|---|---|---|---|---|---|---|---|---|"]
        for flow, fold in res["lofo"].items():
            for cl, r in fold["scores"].items():
                lines.append(f"| {flow} | {cl} | {r['n_cases']} | {_f(r.get('vx_rmse_U'))} | "
                             f"{_f(r.get('vx_max_U'))} | {_f(r.get('rmse_log10_I_creeping'))} | "
                             f"{_f(r.get('rmse_log10_I_creeping_over_noise'), 1)} | "
                             f"{_f(r.get('rmse_log10_I_flowing'))} | "
                             f"{_f(r.get('rmse_log10_I_flowing_over_noise'), 1)} |")
        lines.append("")
    lines += goals(res)
    t = res["timing"]
    lines += ["## Cost", "",
              "Median solve per case, one thread: " + ", ".join(
                  f"{cl} {t['solve_s_median'][cl] * 1e3:.1f} ms (max {t['solve_s_max'][cl] * 1e3:.1f})"
                  for cl in t["solve_s_median"]) +
              f". The DEM's median CPU time per case: {_f(t['dem_simulate_cpu_s_median'], 1)} s "
              f"(simulate), {_f(t['dem_total_cpu_s_median'], 1)} s (simulate + parse + coarse-grain; "
              "Snakemake benchmark files).", "",
              "## Figures", ""]
    lines += [f"![{n}](solver/{n})" for n in fig_names]
    return "\n".join(lines) + "\n"


def goals(res: dict) -> list[str]:
    """The issue's goals for the learned closure, measured (test cases; LOFO folds)."""
    test, t = res["per_flow"]["test"], res["timing"]
    out = ["## The goals, measured", "",
           "| goal | flow | learned | NGF | met |", "|---|---|---|---|---|"]
    for flow, by in test.items():
        le, ng = by["learned"], by["ngf"]
        out.append(f"| vx within 0.05 U at every height (test) | {flow} | {_f(le.get('vx_max_U'))} | "
                   f"{_f(ng.get('vx_max_U'))} | {'yes' if (le.get('vx_max_U') or 1) <= 0.05 else 'no'} |")
        lc, nc = le.get("rmse_log10_I_creeping"), ng.get("rmse_log10_I_creeping")
        if lc is not None and nc:
            out.append(f"| creeping RMSE <= 0.5 x NGF (test) | {flow} | {lc / nc:.2f} x | 1 | "
                       f"{'yes' if lc <= 0.5 * nc else 'no'} |")
            r = le.get("rmse_log10_I_creeping_over_noise")
            out.append(f"| creeping RMSE <= 2 x DEM noise floor (test) | {flow} | {_f(r, 2)} x | "
                       f"{_f(ng.get('rmse_log10_I_creeping_over_noise'), 2)} x | {'yes' if r is not None and r <= 2 else 'no'} |")
    for flow, fold in (res.get("lofo") or {}).items():
        le, ng = fold["scores"]["learned"], fold["scores"]["ngf"]
        for key, what in (("vx_rmse_U", "vx RMSE"), ("rmse_log10_I_creeping", "creeping RMSE"),
                          ("rmse_log10_I_flowing", "flowing RMSE")):
            if le.get(key) is not None and ng.get(key):
                q = le[key] / ng[key]
                out.append(f"| leave-one-flow-out {what} <= 1.1 x NGF | {flow} | {q:.2f} x | 1 | "
                           f"{'yes' if q <= 1.1 else 'no'} |")
    out.append(f"| a solve <= 0.1 s on one core | all | median {t['solve_s_median']['learned'] * 1e3:.0f} ms, "
               f"max {t['solve_s_max']['learned'] * 1e3:.0f} ms | median {t['solve_s_median']['ngf'] * 1e3:.1f} ms | "
               f"{'yes' if t['solve_s_max']['learned'] <= 0.1 else 'no'} |")
    out += ["| 90 % interval covers 85-95 % of DEM points | all | not measured: no ensemble yet | | no |",
            ("| vertical chute no worse than NGF by 10 % | vertical_chute | not measured: no DEM data yet "
            "(the solver supports the flow) | | - |"), "",
            ("Couette has no test case: its two faster points failed the DEM's steady test (split "
            "`excluded`), so it is scored only as a training and an excluded flow. One or two test "
            "cases per flow: no bootstrap intervals."), ""]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--runs")
    ap.add_argument("--benchmarks")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--page", help="write the results page here (figures into <page stem>/)")
    ap.add_argument("--lofo", action="store_true", help="also leave each gravity flow out")
    ap.add_argument("--page-only", action="store_true",
                    help="only rewrite the page from OUT/solver_metrics.json")
    args = ap.parse_args(argv)
    out = Path(args.output)
    if args.page_only:
        res = json.loads((out / "solver_metrics.json").read_text())
        write_text(Path(args.page), page(res, [f"{n.replace('/', '__')}.png" for n, r in res["per_case"].items()
                                                if r["split"] in GROUPS["test"]]))
        return 0
    res = run(Path(args.dataset), out, Path(args.runs) if args.runs else None, args.benchmarks)
    if args.lofo:
        res["lofo"] = lofo(Path(args.dataset), Path(args.runs) if args.runs else None)
    write_text(out / "solver_metrics.json", json.dumps(res, indent=1))
    if args.page:
        import shutil
        page_path = Path(args.page)
        assets = page_path.with_suffix("")
        assets.mkdir(parents=True, exist_ok=True)
        figs = []
        for name, row in res["per_case"].items():
            if row["split"] in GROUPS["test"]:
                f = f"{name.replace('/', '__')}.png"
                shutil.copyfile(out / f, assets / f)
                figs.append(f)
        write_text(page_path, page(res, figs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
