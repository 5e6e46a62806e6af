"""The convergence reports from a resolved plan: the table of every member's errors and
costs (speed_vs_error.csv), the recommendations (csv, md), the Pareto and profile plots,
and `granflow convergence CONFIG`, which writes them again from a finished results folder."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from granflow.atomic import atomic_path, write_text
from granflow.convergence.compare import bulk_range, compare, fit_bulk, noise_floor, recommend, within_tolerance
from granflow.convergence.cost import atom_steps_of, member_cost
from granflow.convergence.plan import fmt
from granflow.convergence.settings import ERROR_COLUMNS, FIT_PARAMS, METRIC_COLUMN, SIMULATION_PARAMETERS


def _open(path: str):
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return ds.load()


def build_table(p: dict, loader=_open) -> tuple[list[dict], dict]:
    """One row per (scene, choice, member); and per scene its noise floor and throughput."""
    s = p["settings"]
    kw = dict(wall_d=s["wall_d"], phi_frac=s["phi_frac"], min_I_span=s["min_I_span"],
              max_rel_sigma=s["max_rel_sigma"])
    cache: dict[str, Any] = {}
    fits: dict[str, dict] = {}

    def get(path):
        if path not in cache:
            cache[path] = loader(path)
            fits[path] = fit_bulk(cache[path], **kw)
        return cache[path], fits[path]

    rows: list[dict] = []
    scene_info: dict[str, dict] = {}
    for label, scene in p["scenes"].items():
        reps = [get(r["profiles"]) for r in scene["replicates"]]
        noise = noise_floor([r[0] for r in reps], s, fits=[r[1] for r in reps])
        # measured throughput of the reference (mean over replicates) -> conventional wall estimate
        rep_costs = [member_cost(r) for r in scene["replicates"]]
        sim_walls = [c["wall_simulate_s"] for c in rep_costs if np.isfinite(c["wall_simulate_s"])]
        post_walls = [c["wall_post_s"] for c in rep_costs if np.isfinite(c["wall_post_s"])]
        ref_as = scene["reference"]["atom_steps"]
        conv_as = scene["conventional_atom_steps"]
        if sim_walls:
            throughput = ref_as / float(np.mean(sim_walls))
            conv_wall = conv_as / throughput + (float(np.mean(post_walls)) if post_walls else 0.0)
        else:
            throughput, conv_wall = float("nan"), float("nan")
        scene_info[label] = {"noise": noise, "throughput_atom_steps_per_s": throughput,
                             "conventional_wall_s": conv_wall, "conventional_atom_steps": conv_as,
                             "n_replicates": len(reps)}
        for choice, ch in scene["choices"].items():
            members = ch["members"]
            refined = members[ch["refined_index"]]
            ds_r, fit_r = get(refined["profiles"])
            for m in members:
                ds_m, fit_m = get(m["profiles"])
                err = compare(ds_m, ds_r, s, fit_variant=fit_m, fit_refined=fit_r)
                within, worst = within_tolerance(err, noise, s["tolerance"], s["metrics"], s["noise_factor"])
                cost = member_cost(m)
                row = {
                    "flow": label, "flow_type": scene["flow"], "choice": choice, "parameter": ch["parameter"],
                    "value": m["value"], "setting": m["setting"], "case": m["case"], "variant": m["id"],
                    "is_reference": bool(m["is_reference"]), "is_refined": m is refined,
                    "refined_value": refined["value"], "n_bulk": err["n_bulk"],
                    **{c: err[c] for c in ERROR_COLUMNS},
                    **{q: err[q] for q in FIT_PARAMS}, "fit_status": err["fit_status"],
                    **{f"noise_{c}": noise[c] for c in ERROR_COLUMNS},
                    "worst_ratio": worst, "within_tolerance": bool(within),
                    **cost,
                    "atom_steps": m["atom_steps"], "conventional_atom_steps": conv_as,
                    "speedup_vs_conventional": conv_as / m["atom_steps"],
                    "speedup_wall_vs_conventional": (conv_wall / cost["wall_s"]
                                                     if np.isfinite(cost["wall_s"]) and cost["wall_s"] > 0
                                                     else float("nan")),
                }
                rows.append(row)
    return rows, scene_info


def recommendations(p: dict, rows: list[dict]) -> list[dict]:
    """Per scene and choice the recommended value; then the combined setting of the scene."""
    s = p["settings"]
    out = []
    for label, scene in p["scenes"].items():
        combined = dict(scene["parameters"])
        cg_width = scene["coarse_grain"].get("width_d", 1.0)
        for choice, ch in scene["choices"].items():
            sub = [r for r in rows if r["flow"] == label and r["choice"] == choice]
            values = [r["value"] for r in sub]
            idx = recommend(values, [r["within_tolerance"] for r in sub], ch["refined"],
                            monotone=bool(s["monotone"]), costs=[r["atom_steps"] for r in sub])
            r = sub[idx]
            ref = next(x for x in sub if x["is_reference"])
            only_refined = r["is_refined"] and len(sub) > 1
            out.append({
                "flow": label, "choice": choice, "parameter": ch["parameter"],
                "reference_value": ref["value"], "refined_value": r["refined_value"],
                "recommended_value": r["value"], "setting": r["setting"], "variant": r["variant"],
                "worst_ratio": r["worst_ratio"], "atom_steps": r["atom_steps"],
                "speedup_vs_conventional": r["speedup_vs_conventional"],
                "speedup_wall_vs_conventional": r["speedup_wall_vs_conventional"],
                "note": ("only the refined run passes: not converged over the tested range" if only_refined
                         else ""),
            })
            if ch["parameter"] == "width_d":
                cg_width = r["value"]
            elif ch["parameter"] in SIMULATION_PARAMETERS:
                member = next(m for m in ch["members"] if m["id"] == r["variant"])
                if member["kind"] == "run":
                    # take the parameter (and its companions) from that member's case
                    case_params = _case_parameters(member, p)
                    for k in [ch["parameter"], *ch["also"]]:
                        if k in case_params:
                            combined[k] = case_params[k]
                    if ch["parameter"] == "kappa":
                        combined["kn"] = case_params.get("kn")
                    if ch["parameter"] == "steps_per_collision":
                        combined["dt"] = case_params.get("dt")
        as_comb = atom_steps_of(scene["flow"], combined)
        conv = scene["conventional_atom_steps"]
        keys = [k for k in SIMULATION_PARAMETERS if combined.get(k) != scene["parameters"].get(k)]
        note = "every recommendation at once; computed, not run (interactions untested)"
        loud = underpowered(rows, label, s)
        if loud:
            note += "; UNDERPOWERED: " + loud
        out.append({
            "flow": label, "choice": "combined", "parameter": "+".join(keys) or "-",
            "reference_value": float("nan"), "refined_value": float("nan"), "recommended_value": float("nan"),
            "setting": ", ".join(f"{k}={combined[k]:g}" for k in SIMULATION_PARAMETERS if k in combined)
            + f", width_d={cg_width:g}",
            "variant": "", "worst_ratio": float("nan"), "atom_steps": as_comb,
            "speedup_vs_conventional": conv / as_comb, "speedup_wall_vs_conventional": float("nan"),
            "note": note,
        })
    return out


def underpowered(rows: list[dict], label: str, settings: dict) -> str:
    """'' or which noise floors exceed the tolerance: errors below them are not resolved,
    so 'within tolerance' means 'hidden by noise' (a longer or wider reference is needed)."""
    row = next((r for r in rows if r["flow"] == label), None)
    if row is None:
        return ""
    loud = []
    for m in settings["metrics"]:
        n = row.get(f"noise_{METRIC_COLUMN[m]}", float("nan"))
        if np.isfinite(n) and settings["noise_factor"] * n > settings["tolerance"]:
            loud.append(f"{m} {n:.2g}")
    if not loud:
        return ""
    return (f"noise floor ({', '.join(loud)}) x {settings['noise_factor']:g} exceeds the "
            f"{settings['tolerance']:.0%} tolerance")


def _case_parameters(member: dict, p: dict) -> dict:
    """Resolved parameters of a member's case (the plan carries them for every run)."""
    return member["parameters"]


# ------------------------------------------------------------------------------ output

def write_csv(rows: list[dict], path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not rows:
        write_text(path, "")
        return
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt(v) for k, v in r.items()})


def recommendations_markdown(recs: list[dict], scene_info: dict, settings: dict) -> str:
    f = settings["noise_factor"]
    lines = [
        f"Cheapest setting per choice whose error (rel. L2 of vx, phi, mu in the bulk; mu(I) "
        f"parameters where identifiable) stays within max({f:g} x noise floor, {settings['tolerance']:.0%}) "
        "of the most refined run; speed-up in atom-steps against the conventional setting "
        "(kn = 2e5 m g/d, dt = t_c/50) of the same scene.", "",
        "| flow | choice | reference | recommended | worst error/threshold | speed-up vs conventional | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in recs:
        if r["choice"] == "combined":
            lines.append(f"| {r['flow']} | **combined** | | {r['setting']} | | "
                         f"**{r['speedup_vs_conventional']:.3g}x** | {r['note']} |")
        else:
            name = r["choice"] if r["choice"] == r["parameter"] else f"{r['choice']} ({r['parameter']})"
            lines.append(f"| {r['flow']} | {name} | {r['reference_value']:g} | "
                         f"{r['recommended_value']:g} | {fmt(r['worst_ratio'])} | "
                         f"{r['speedup_vs_conventional']:.3g}x | {r['note']} |")
    lines += ["", "Noise floor (mean pairwise error between replicate seeds of the reference):", "",
              "| flow | replicates | vx | phi | mu | I | mu_s | mu_2 | I_0 |", "|---|---|---|---|---|---|---|---|---|"]
    for label, info in scene_info.items():
        n = info["noise"]
        lines.append(f"| {label} | {info['n_replicates']} | " + " | ".join(fmt(n[c]) for c in ERROR_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


MARKERS = {"steps_per_collision": "o", "kappa": "s", "lateral": "^", "t_steady": "v", "t_sample": "D",
           "n_snapshots": "P", "cg_width": "X"}


def plot_pareto(rows: list[dict], scene_info: dict, settings: dict, path: str | Path) -> None:
    """Cost against error, one curve per choice; rows: scenes, columns: vx, phi, mu."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fields = ["vx", "phi", "mu"]
    scenes = list(dict.fromkeys(r["flow"] for r in rows))
    cost_key = settings["pareto_cost"]
    fig = Figure(figsize=(4.2 * len(fields), 3.4 * max(1, len(scenes))), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(max(1, len(scenes)), len(fields), squeeze=False))
    tol = settings["tolerance"]
    for i, label in enumerate(scenes):
        noise = scene_info[label]["noise"]
        sub = [r for r in rows if r["flow"] == label]
        for j, f in enumerate(fields):
            ax = axes[i, j]
            col = f"rel_l2_{f}"
            pos = [r[col] for r in sub if np.isfinite(r[col]) and r[col] > 0]
            floor = min(pos + [tol] + ([noise[col]] if np.isfinite(noise[col]) and noise[col] > 0 else [])) / 3.0
            for k, choice in enumerate(dict.fromkeys(r["choice"] for r in sub)):
                pts = sorted((r for r in sub if r["choice"] == choice), key=lambda r: r[cost_key])
                x = np.array([r[cost_key] for r in pts], float)
                y = np.array([r[col] if r[col] > 0 else floor for r in pts], float)
                ln, = ax.plot(x, y, "-", marker=MARKERS.get(choice, "o"), color=f"C{k}", ms=5, lw=1,
                              label=choice)
                for r, xx, yy in zip(pts, x, y):
                    if r["is_refined"]:
                        ax.plot(xx, yy, marker=MARKERS.get(choice, "o"), mfc="white", mec=ln.get_color(), ms=7)
                    if r["is_reference"]:
                        ax.plot(xx, yy, "*", color="k", ms=9, zorder=5)
            if np.isfinite(noise[col]) and noise[col] > 0:
                ax.axhspan(floor / 10, noise[col], color="0.6", alpha=0.3, lw=0, label="noise floor")
                if settings["noise_factor"] != 1:
                    ax.axhline(settings["noise_factor"] * noise[col], color="0.4", ls=":", lw=1,
                               label=f"{settings['noise_factor']:g} x noise floor")
            ax.axhline(tol, color="k", ls="--", lw=0.8, label=f"{tol:.0%}")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_ylim(bottom=floor / 1.5)
            ax.grid(alpha=0.3, which="both")
            ax.set_title(f"{label}: {f}", fontsize="medium")
            ax.set_xlabel({"atom_steps": "cost [atom-steps]", "cpu_s": "cost [CPU s]",
                           "wall_s": "cost [wall s]"}[cost_key])
            if j == 0:
                ax.set_ylabel("rel. L2 error vs refined")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize="small",
                   title="star: reference\nhollow: refined\n(plotted at the floor)", title_fontsize="x-small")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def plot_scene_profiles(p: dict, label: str, path: str | Path, loader=_open) -> None:
    """vx, phi, mu against z of every member of every choice (refined in black)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scene = p["scenes"][label]
    choices = list(scene["choices"])
    fields = ["vx", "phi", "mu"]
    fig = Figure(figsize=(3.2 * len(fields), 2.8 * len(choices)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(len(choices), len(fields), squeeze=False, sharey=True))
    s = p["settings"]
    for i, choice in enumerate(choices):
        ch = scene["choices"][choice]
        for k, m in enumerate(ch["members"]):
            ds = loader(m["profiles"])
            lo, hi = bulk_range(ds, s["wall_d"], s["phi_frac"])
            refined = k == ch["refined_index"]
            for j, f in enumerate(fields):
                ax = axes[i, j]
                ax.plot(ds[f].values, ds["z"].values * 1e3, color="k" if refined else f"C{k}",
                        lw=1.6 if refined else 1.0, label=f"{m['value']:g}" + (" (refined)" if refined else ""))
                if refined:
                    ax.axhspan(lo * 1e3, hi * 1e3, color="0.85", alpha=0.5, lw=0, zorder=0)
        for j, f in enumerate(fields):
            axes[i, j].set_xlabel(f)
            axes[i, j].grid(alpha=0.3)
        axes[i, 0].set_ylabel(f"{choice}\nz [mm]")
        axes[i, -1].legend(fontsize="x-small", title=ch["parameter"], title_fontsize="x-small")
    fig.suptitle(f"{label}: profiles of every variant (shaded: bulk of the refined run)", fontsize="medium")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)


def write_reports(p: dict, outputs: dict, loader=_open) -> tuple[list[dict], list[dict]]:
    """speed_vs_error.csv, recommendations.csv/.md, pareto.png (+ per-scene profile plots).

    outputs: {"table", "recommendations", "recommendations_md", "pareto"} and optionally
    {"profiles": {scene: png}}; returns (rows, recommendations).
    """
    rows, scene_info = build_table(p, loader)
    recs = recommendations(p, rows)
    write_csv(rows, outputs["table"])
    write_csv(recs, outputs["recommendations"])
    write_text(outputs["recommendations_md"], recommendations_markdown(recs, scene_info, p["settings"]))
    plot_pareto(rows, scene_info, p["settings"], outputs["pareto"])
    for label, png in (outputs.get("profiles") or {}).items():
        plot_scene_profiles(p, label, png, loader)
    for label, info in scene_info.items():
        print(f"{label}: {info['n_replicates']} replicates, noise floor "
              + ", ".join(f"{c[7:]}={info['noise'][c]:.3g}" for c in ERROR_COLUMNS[:4])
              + f"; conventional {info['conventional_atom_steps']:.3g} atom-steps")
    for r in recs:
        print(f"  {r['flow']:>16s} {r['choice']:>20s}: {r['setting']}  "
              f"(speed-up {r['speedup_vs_conventional']:.3g}x) {r['note']}")
    return rows, recs


def report_paths(outdir: str | Path, scenes: Iterable[str]) -> dict:
    outdir = Path(outdir)
    return {"table": str(outdir / "speed_vs_error.csv"),
            "recommendations": str(outdir / "recommendations.csv"),
            "recommendations_md": str(outdir / "recommendations.md"),
            "pareto": str(outdir / "pareto.png"),
            "profiles": {s: str(outdir / f"convergence_{s}.png") for s in scenes}}


# -------------------------------------------------------------------------------- CLI
