"""Figures of a trained closure: mu(I) of every case, test profiles, training curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granflow.atomic import atomic_path
from granflow.closure import baselines as bl
from granflow.closure.data import field
from granflow.closure.metrics import CREEP_I
from granflow.report import figures


def plot_all(ds, metrics, history, outdir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fit, jop = metrics["mu_I_fit"], metrics["mu_I_jop_2006"]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    I, mu = field(ds, "I"), field(ds, "mu")
    flows = np.asarray(ds["flow"].values).astype(str) if "flow" in ds else np.array(["?"] * I.shape[0])
    split = np.asarray(ds["split"].values).astype(str)
    for fl in sorted(set(flows)):
        s = flows == fl
        ax.scatter(I[s].ravel(), mu[s].ravel(), s=6, alpha=0.6, label=fl)
    Ig = np.logspace(-6, 0, 200)
    ax.plot(Ig, bl.mu_of_I(Ig, fit["mu_s"], fit["mu_2"], fit["I_0"]), "k-",
            label=f"fit: mu_s={fit['mu_s']:.3f}, mu_2={fit['mu_2']:.3f}, I_0={fit['I_0']:.3f}")
    ax.plot(Ig, bl.mu_of_I(Ig, **jop), "k--", label="Jop et al. 2006")
    ax.axvline(CREEP_I, color="0.6", lw=0.8, ls=":")
    ax.set(xscale="log", xlabel="I", ylabel="mu", title="mu(I), every case")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(outdir / "mu_I.png")
    with atomic_path(paths[-1]) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)

    pred = history["predictions"]
    test = np.flatnonzero(np.isin(split, ["test_interp", "test_extrap"]))
    if test.size == 0:
        test = np.arange(min(4, len(split)))
    test = test[:8]
    outputs = metrics["task"]["outputs"]
    fig, axes = plt.subplots(len(outputs), len(test), figsize=(2.6 * len(test), 3 * len(outputs)),
                             squeeze=False)
    names = np.asarray(ds["case_name"].values).astype(str) if "case_name" in ds else test.astype(str)
    for j, o in enumerate(outputs):
        for k, c in enumerate(test):
            a = axes[j, k]
            xi = pred["xi"].values
            a.plot(pred[f"{o}_true"].values[c], xi, "k-", lw=2, label="DEM")
            for name, st in (("fno", "C0-"), ("mu_I", "C3--"), ("mlp", "C2:"), ("mean", "0.6"),
                             ("ngf_bc", "C1-.")):
                if f"{o}_{name}" not in pred:
                    continue
                a.plot(pred[f"{o}_{name}"].values[c], xi, st, label=name)
            a.set(xlabel=o, title=f"{names[c]}\n({split[c]})")
            a.title.set_fontsize(7)
            if k == 0:
                a.set_ylabel("xi")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(outdir / "predictions.png")
    with atomic_path(paths[-1]) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, h, st in (("FNO", history["fno"], "C0"), ("MLP", history["mlp"], "C2")):
        ax.plot(h["epoch"], h["train_loss"], color=st, label=f"{key} train")
        if np.isfinite(h["val_loss"]).any():
            ax.plot(h["epoch"], h["val_loss"], color=st, ls="--", label=f"{key} val")
    ax.set(yscale="log", xlabel="epoch", ylabel="relative L2", title="training")
    ax.legend()
    fig.tight_layout()
    paths.append(outdir / "training.png")
    with atomic_path(paths[-1]) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    paths.append(figures.plot_parity(pred, outdir / "parity.png", creep_i=CREEP_I))
    return paths


