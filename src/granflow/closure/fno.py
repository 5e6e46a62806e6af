"""A 1-D Fourier neural operator (Li et al., ICLR 2021, arXiv 2010.08895), our own torch.

Shapes are channels-first: input (B, C_in, N), output (B, C_out, N), N grid points.

Spectral convolution (one layer), with the forward-normalised DFT
    v_hat_k = (1/N) sum_n v_n exp(-2 pi i k n / N),     k = 0 .. N/2
    w_hat_{o,k} = sum_i R_{i,o,k} v_hat_{i,k}            for k < modes, 0 otherwise
    w_n = sum_k c_k w_hat_k exp(2 pi i k n / N)         (irfft, norm="forward")
``modes`` counts the kept rfft modes k = 0 .. modes-1 (the paper's convention; the
neuraloperator package's n_modes=(2m,) keeps m). With norm="forward" the coefficients
v_hat_k approximate the continuous Fourier coefficients, so the same weights act on a
finer grid of the same function in the same way (resolution consistency).

FNO1d: lifting P (pointwise MLP C_in -> 2W -> W, GELU), zero padding of the
non-periodic depth on the right by ``padding`` (a float in [0, 1): fraction of N, so the
padded domain scales with the grid; an int: points), then ``n_layers`` of
    v <- GELU(K v + W v)      (K spectral, W 1x1 linear skip; no GELU after the last)
crop, and projection Q (pointwise MLP W -> 2W -> C_out, GELU).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class SpectralConv1d(nn.Module):
    """Multiply the lowest ``modes`` rfft coefficients by learned complex matrices."""

    def __init__(self, in_channels: int, out_channels: int, modes: int):
        super().__init__()
        if modes < 1:
            raise ValueError(f"modes must be >= 1, got {modes}")
        self.in_channels, self.out_channels, self.modes = in_channels, out_channels, modes
        scale = 1.0 / (in_channels * out_channels)
        # complex weights stored as (..., 2) real pairs: plain float parameters for Adam
        self.weight = nn.Parameter(scale * torch.rand(in_channels, out_channels, modes, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[-1]
        xf = torch.fft.rfft(x, norm="forward")
        m = min(self.modes, xf.shape[-1])
        w = torch.view_as_complex(self.weight[:, :, :m].contiguous())
        out = torch.zeros(x.shape[0], self.out_channels, xf.shape[-1], dtype=xf.dtype, device=x.device)
        out[..., :m] = torch.einsum("bik,iok->bok", xf[..., :m], w)
        return torch.fft.irfft(out, n=n, norm="forward")


class _PointwiseMLP(nn.Module):
    def __init__(self, c_in: int, c_hidden: int, c_out: int):
        super().__init__()
        self.fc1, self.fc2 = nn.Conv1d(c_in, c_hidden, 1), nn.Conv1d(c_hidden, c_out, 1)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class FNO1d(nn.Module):
    """Fourier neural operator on a 1-D non-periodic grid (see module docstring)."""

    def __init__(self, in_channels: int, out_channels: int, modes: int = 12, width: int = 32,
                 n_layers: int = 4, padding: float | int = 0.25):
        super().__init__()
        if isinstance(padding, float) and not 0.0 <= padding < 1.0:
            raise ValueError(f"padding as a float is a fraction of the grid in [0, 1), got {padding}")
        self.config = dict(in_channels=in_channels, out_channels=out_channels, modes=modes,
                           width=width, n_layers=n_layers, padding=padding)
        self.padding = padding
        self.lift = _PointwiseMLP(in_channels, 2 * width, width)
        self.spectral = nn.ModuleList(SpectralConv1d(width, width, modes) for _ in range(n_layers))
        self.skip = nn.ModuleList(nn.Conv1d(width, width, 1) for _ in range(n_layers))
        self.project = _PointwiseMLP(width, 2 * width, out_channels)

    def n_pad(self, n: int) -> int:
        if isinstance(self.padding, int):
            return self.padding
        return int(math.ceil(self.padding * n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[-1]
        v = self.lift(x)
        pad = self.n_pad(n)
        if pad:
            v = F.pad(v, (0, pad))
        for i, (k, w) in enumerate(zip(self.spectral, self.skip)):
            v = k(v) + w(v)
            if i < len(self.spectral) - 1:
                v = F.gelu(v)
        if pad:
            v = v[..., :n]
        return self.project(v)

    def n_params(self) -> int:
        return count_parameters(self)


def count_parameters(model: nn.Module) -> int:
    """Number of real trainable parameters (a complex weight counts twice)."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
