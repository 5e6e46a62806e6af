"""The study report's figures (studies/study_report.py): small PNGs, matplotlib Agg.

fig_profiles   per flow one panel: the ensemble vx(z) of every point, +-2 SEM bands
fig_chute_map  theta x h_d, colour = fraction of the seeds that are steady
fig_floors     single-seed against pooled noise floors per flow and variable
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig_profiles(points: list[dict], path: Path, material_mask) -> None:
    plt = _plt()
    studies = list(dict.fromkeys(p["study"] for p in points))
    fig, axes = plt.subplots(1, max(len(studies), 1), figsize=(3.2 * max(len(studies), 1), 3.6),
                             squeeze=False)
    for ax, study in zip(axes[0], studies):
        ps = [p for p in points if p["study"] == study]
        cmap = plt.get_cmap("viridis")
        plate = all(float(p["ens"].attrs.get("parameters_V", np.nan)) > 0 for p in ps)
        keys = [k for k in ps[0]["ens"].attrs if k.startswith("varied_")]
        key = keys[0] if keys else None
        val = [float(p["ens"].attrs.get(key, np.nan)) if key else float(i) for i, p in enumerate(ps)]
        lo, hi = np.nanmin(val), np.nanmax(val)
        for k, p in enumerate(ps):
            e = p["ens"]
            d = float(e.attrs.get("parameters_d", 1e-3))
            scale = float(e.attrs["parameters_V"]) if plate else 1.0
            m = material_mask(e["phi"].values)
            z = np.asarray(e["z"].values)[m] / d
            vx, sem = np.asarray(e["vx"].values)[m] / scale, np.asarray(e["vx_sem"].values)[m] / scale
            c = cmap((val[k] - lo) / (hi - lo) if hi > lo else 0.5)
            ax.plot(vx, z, color=c, lw=0.8)
            ax.fill_betweenx(z, vx - 2 * sem, vx + 2 * sem, color=c, alpha=0.3, lw=0)
        ax.set_xlabel("vx / V" if plate else "vx (m/s)")
        what = f", colour {key[7:]} {lo:g}-{hi:g}" if key else ""
        ax.set_title(f"{study}: {len(ps)} points{what}", fontsize=8)
    axes[0][0].set_ylabel("z / d")
    fig.suptitle("ensemble vx(z), +-2 SEM bands (material region)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_chute_map(study: str, grid: dict, path: Path) -> None:
    plt = _plt()
    hs, ts = sorted({k[0] for k in grid}), sorted({k[1] for k in grid})
    frac = np.full((len(hs), len(ts)), np.nan)
    fig, ax = plt.subplots(figsize=(4.2, 2.6))
    for i, h in enumerate(hs):
        for j, t in enumerate(ts):
            done = [x for x in grid.get((h, t), []) if x is not None]
            if done:
                n = sum(x == "steady" for x in done)
                frac[i, j] = n / len(done)
                ax.text(j, i, f"{n}/{len(done)}", ha="center", va="center", fontsize=8)
    im = ax.imshow(frac, origin="lower", cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(ts)), [f"{t:g}" for t in ts])
    ax.set_yticks(range(len(hs)), [f"{h:g}" for h in hs])
    ax.set_xlabel("theta (deg)")
    ax.set_ylabel("h_d")
    ax.set_title(f"{study}: fraction of seeds steady", fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_chute_series(study: str, cases: list[dict], path: Path) -> None:
    """vx_flow against time from each chute case's thermo.parquet, a colour per angle (and a
    line style per depth, when there are several); the sampling window drawn thick, the rest
    of the run thin (the approach to steady flow)."""
    import pandas as pd
    plt = _plt()

    def angle(c):
        return float(c["varied"].get("theta", c.get("theta", np.nan)))
    thetas = sorted({angle(c) for c in cases})
    colours = dict(zip(thetas, plt.cm.viridis(np.linspace(0, 0.9, max(len(thetas), 1)))))

    def depth(c):
        return float(c["varied"].get("h_d", c.get("h_d", np.nan)))
    depths = sorted({depth(c) for c in cases})
    styles = dict(zip(depths, ["-", "--", ":", "-."] * len(depths)))
    fig, ax = plt.subplots(figsize=(6.0, 3.4))
    for c in cases:
        th = pd.read_parquet(c["dir"] / "thermo.parquet", columns=["time", "vx_flow", "phase"])
        th = th[th["phase"].isin(["steady", "sample"])]
        t = angle(c)
        mark = {"steady": "", "unsteady": " x", "arrested": " o"}.get(c["steady"].get("verdict"), " ?")
        run = th[th["phase"] == "steady"]
        ls = styles[depth(c)]
        ax.plot(run["time"], run["vx_flow"], color=colours[t], lw=0.6, alpha=0.6, ls=ls)
        smp = th[th["phase"] == "sample"]
        label = f"{t:g} deg" if len(depths) == 1 else f"h_d {depth(c):g}, {t:g} deg"
        ax.plot(smp["time"], smp["vx_flow"], color=colours[t], lw=1.4, ls=ls,
                label=label if c["seed"] == "1" else None)
        if mark.strip() and len(smp):
            ax.annotate(mark.strip(), (smp["time"].iloc[-1], smp["vx_flow"].iloc[-1]),
                        fontsize=8, color=colours[t])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("mean vx of the flowing grains (m/s)")
    ax.set_title(f"{study}: approach to steady flow (thick: sampling window; x: unsteady)",
                 fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_floors(summary: dict, path: Path, names: tuple[str, ...]) -> None:
    plt = _plt()
    studies = list(summary)
    fig, axes = plt.subplots(1, len(names), figsize=(3.3 * len(names), 3.0))
    x = np.arange(len(studies))
    for ax, n in zip(axes, names):
        f = 1.0 if n == "log10_I" else 100.0
        ax.bar(x - 0.2, [f * summary[s][n]["single_rel"] for s in studies], 0.4, label="single seed")
        ax.bar(x + 0.2, [f * summary[s][n]["pooled_rel"] for s in studies], 0.4, label="pooled")
        ax.set_xticks(x, studies, rotation=30, fontsize=7)
        ax.set_title(n + (" (decades)" if n == "log10_I" else " (% of RMS)"), fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
