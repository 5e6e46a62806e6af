"""Saving and loading a trained closure: model.pt, metrics.json, predictions.nc, history.json."""

from __future__ import annotations

import json
from pathlib import Path

import torch
import xarray as xr

from granflow.atomic import atomic_path, write_text
from granflow.closure import modelfile
from granflow.closure.fno import FNO1d
from granflow.closure.hybrid import build_fno
from granflow.io import cf


def save_model(model, metrics, normalisers, path: str | Path, mlp=None,
               siblings: list[str] | None = None) -> None:
    """model.pt (granflow.closure.modelfile's format, plain data only): FNO weights and
    architecture, task, normalisers, train config, the pointwise MLP's weights, every
    baseline's fit and the dataset conventions (n_xi, wall_layer_d, ...) that `granflow
    predict` needs to rebuild inputs from profiles.nc; `siblings` names the extra tasks'
    model_<task>.pt files written beside it."""
    with atomic_path(path) as tmp:
        torch.save(modelfile.payload({"state_dict": model.state_dict(), "model_config": model.config,
                "inputs": metrics["task"]["inputs"], "outputs": metrics["task"]["outputs"],
                "task": metrics["task"]["direction"], "normalisers": normalisers,
                "train_config": metrics["config"], "baselines": metrics.get("baselines", {}),
                "phi_I_fit": metrics.get("phi_I_fit"), "dataset": metrics.get("dataset", {}),
                "mlp_state_dict": None if mlp is None else mlp.state_dict(),
                "mlp_residual_channel": getattr(mlp, "channel", None),
                "mlp_hidden": list(metrics["config"]["mlp_hidden"])}, siblings=siblings), tmp)


def save(model, metrics, history, outdir: str | Path, ds: xr.Dataset | None = None) -> None:
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    # the extra tasks trained with it (granflow.closure.train), listed so predict may open them
    sib = [f"model_{t}.pt" for t, v in (metrics.get("tasks") or {}).items()
           if "skipped" not in v and "see" not in v and (outdir / f"model_{t}.pt").is_file()]
    save_model(model, metrics, history["normalisers"], outdir / "model.pt", history.get("mlp_model"),
               siblings=sib)
    # each file under a temporary name, then renamed: a killed run leaves none half-written
    write_text(outdir / "metrics.json", json.dumps(metrics, indent=2, default=float))
    pred = cf.predictions(history["predictions"], metrics["task"]["outputs"])
    with atomic_path(outdir / "predictions.nc") as tmp:
        pred.to_netcdf(tmp, encoding=cf.encoding(pred))
    write_text(outdir / "history.json", json.dumps({k: history[k] for k in ("fno", "mlp")}))
    if ds is not None:
        from granflow.closure.plots import plot_all
        plot_all(ds, metrics, history, outdir)


def load_model(path: str | Path) -> tuple[FNO1d, dict]:
    """The FNO of a model.pt and its checkpoint, read as data (granflow.closure.modelfile)."""
    ck = modelfile.load(path)
    model = build_fno(ck["model_config"])
    model.load_state_dict(ck["state_dict"])
    model.eval()
    return model, ck


