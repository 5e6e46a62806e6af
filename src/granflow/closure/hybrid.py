"""Hybrid closure: an operator that corrects nonlocal granular fluidity.

The tasks ``stress_ngf`` and ``stress_v_ngf`` (granflow.closure.config.TASKS) give the
operator (FNO or pointwise MLP) the inputs of ``stress`` / ``stress_v`` plus one more
channel: NGF's own solution for the case, log10 I_ngf (``ngf_bc_log10_I`` /
``ngf_v_log10_I``), from the closure with the same boundary information (ngf_bc: the
DEM's I at both ends; ngf_v: the velocity difference) and mu_s, b, A fitted on the
training cases only (granflow.closure.fit.fit_baselines, exactly as the baseline is; the
training cases use that same train-fitted A). The network learns the residual:

    log10 I = log10 I_ngf + net(x) * std_y

``ResidualOnChannel`` adds the NGF channel (decoded from its normalised input) to the
net's output in the output's normalised units; the net's last layer starts at zero, so
the untrained hybrid is NGF exactly (up to float32 rounding) and training moves it away
from NGF only where the loss says so. Where NGF has no solution (NaN: a profile with
fewer than 3 finite points) the channel is the training mean, like every NaN input.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from granflow.closure import ngf

# hybrid task -> (task whose information it adds NGF to, the NGF closure it corrects)
HYBRID_TASKS = {"stress_ngf": ("stress", "ngf_bc"), "stress_v_ngf": ("stress_v", "ngf_v")}
CHANNEL = {"ngf_bc": "ngf_bc_log10_I", "ngf_v": "ngf_v_log10_I"}
CLOSURE = {"ngf_bc": "bc", "ngf_v": "velocity"}


def ngf_channel(inputs: list[str]) -> str | None:
    """The NGF baseline whose solution is one of ``inputs`` (None: not a hybrid)."""
    found = [name for name, ch in CHANNEL.items() if ch in inputs]
    if len(found) > 1:
        raise ValueError(f"inputs {inputs} name more than one NGF channel")
    return found[0] if found else None


def with_ngf_channel(ds, name: str, log10_I: np.ndarray):
    """``ds`` with the data variable CHANNEL[name] (case, xi) = ``log10_I``."""
    return ds.assign({CHANNEL[name]: (("case", "xi"), np.asarray(log10_I, float))})


def ngf_log10_I(ds, fit: dict, name: str) -> np.ndarray:
    """(case, xi) log10 I of a stored NGF fit (mu_s, b, A, I_floor) on every case of ds."""
    I = ngf.predict_cases(ngf.profile_inputs(ds), mu_s=fit["mu_s"], b=fit["b"], A=fit["A"],
                          closure=CLOSURE[name])
    return ngf.log10_clipped(I, fit["I_floor"])


def _last_conv(net: nn.Module) -> nn.Conv1d:
    convs = [m for m in net.modules() if isinstance(m, nn.Conv1d)]
    if not convs:
        raise ValueError("the residual net has no Conv1d output layer")
    return convs[-1]


class ResidualOnChannel(nn.Module):
    """out = (x_k * xs + xm - ym) / ys + net(x): the net corrects input channel k (raw
    units = the output's), all in the output's normalised units. ``zero_init`` zeroes the
    net's last layer, so out starts at channel k."""

    def __init__(self, net: nn.Module, channel: int, x_mean: float = 0.0, x_std: float = 1.0,
                 y_mean: float = 0.0, y_std: float = 1.0, zero_init: bool = True):
        super().__init__()
        self.net, self.channel = net, int(channel)
        for k, v in (("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean), ("y_std", y_std)):
            self.register_buffer(k, torch.tensor(float(v)))
        if zero_init:
            last = _last_conv(net)
            with torch.no_grad():
                last.weight.zero_()
                if last.bias is not None:
                    last.bias.zero_()
        if hasattr(net, "config"):
            self.config = {**net.config, "residual_channel": self.channel}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        base = (x[:, self.channel:self.channel + 1] * self.x_std + self.x_mean - self.y_mean) / self.y_std
        return base + self.net(x)


def wrap(net: nn.Module, inputs: list[str], x_norm, y_norm) -> nn.Module:
    """``net`` as the residual of its NGF input channel (unchanged when there is none)."""
    name = ngf_channel(inputs)
    if name is None:
        return net
    k = inputs.index(CHANNEL[name])
    return ResidualOnChannel(net, k, x_norm.mean[k], x_norm.std[k], y_norm.mean[0], y_norm.std[0])


def build_fno(model_config: dict) -> nn.Module:
    """An FNO1d (or its residual wrapper) from a stored ``model_config``."""
    from granflow.closure.fno import FNO1d
    cfg = dict(model_config)
    k = cfg.pop("residual_channel", None)
    net = FNO1d(**cfg)
    return net if k is None else ResidualOnChannel(net, k, zero_init=False)
