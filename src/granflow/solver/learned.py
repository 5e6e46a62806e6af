"""A learned closure inside the solver: a small 1-D FNO correcting NGF, trained end to end.

The model reads, on the solver's nodes, three fields that mean the same in every flow:
the stress ratio mu, the volume fraction phi and the height in mean diameters z/d (no
pressure scale, no stiffness label). It returns two positive factor fields,

    f_a = exp(F tanh(o_1)),  f_g = exp(F tanh(o_2)),   F = FACTOR_LOG_MAX (so 1/e^F .. e^F),

that multiply NGF's nonlocal amplitude and local fluidity node by node:

    -(A^2 f_a) d^2 g'' + k g = k f_g g_loc,   k = |mu - mu_s|

(granflow.solver.closures.NGFClosure's a2_factor and gloc_factor). With k >= 0, positive
f_a, f_g, g_loc >= 0 and non-negative wall values the matrix is an M-matrix, so g >= 0: the
solve stays well posed whatever the network says. The last layer starts at zero, so the
untrained model is the fitted NGF exactly. mu_s, b, A, the wall law, phi(I) and the
normal-stress ratio are the fitted NGF's (granflow.solver.fit), held fixed.

Training (`train`), on training cases only: per step and case the full solver
(granflow.solver.core, no gradient) gives the converged phi, p, bed height and, in plate
flows, the plate stress tau*; then a torch copy of the fluidity solve (dense
torch.linalg.solve of the same finite differences) gives vx and I with gradients. In plate
flows tau depends on the model through V(tau, theta) = V: the implicit-function step
tau = tau* + (V - V(tau*, theta)) / (dV/dtau) (dV/dtau by finite difference, detached)
carries d tau / d theta = -(dV/d theta) / (dV/d tau). phi and p are held at the converged
state within a step (their coupling to the model is left out of the gradient; every
reported number comes from the full, converged solve). Loss: granflow.solver.evaluate.loss,
the one the other closures were fitted with, on the DEM points of the whole bed.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from granflow.errors import InputError
from granflow.solver import evaluate
from granflow.solver.closures import NGFClosure, from_params
from granflow.solver.core import solve_profile

FACTOR_LOG_MAX = 1.5
Z_SCALE_D = 20.0  # z/d is fed as z / (20 d)


class Spectral1d(nn.Module):
    def __init__(self, width: int, modes: int):
        super().__init__()
        self.modes = modes
        self.w = nn.Parameter(torch.randn(width, width, modes, 2, dtype=torch.float64) / (width * width))

    def forward(self, x):  # (B, C, N)
        n = x.shape[-1]
        xf = torch.fft.rfft(x, norm="forward")
        m = min(self.modes, xf.shape[-1])
        out = torch.zeros_like(xf)
        out[..., :m] = torch.einsum("bik,iok->bok", xf[..., :m], torch.view_as_complex(self.w[:, :, :m]))
        return torch.fft.irfft(out, n=n, norm="forward")


class CorrectionFNO(nn.Module):
    """(mu, phi, z/d) -> the two log-factor fields (module docstring)."""

    def __init__(self, width: int = 8, modes: int = 6, n_layers: int = 2):
        super().__init__()
        self.config = {"width": width, "modes": modes, "n_layers": n_layers}
        self.lift = nn.Conv1d(3, width, 1).double()
        self.spec = nn.ModuleList(Spectral1d(width, modes) for _ in range(n_layers))
        self.skip = nn.ModuleList(nn.Conv1d(width, width, 1).double() for _ in range(n_layers))
        self.out = nn.Conv1d(width, 2, 1).double()
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, mu, phi, z_d):
        x = torch.stack([(mu - 0.35) / 0.1, (phi - 0.58) / 0.03, z_d / Z_SCALE_D])[None]
        v = self.lift(x)
        pad = v.shape[-1] // 4
        v = nn.functional.pad(v, (0, pad))
        for k, w in zip(self.spec, self.skip):
            v = nn.functional.gelu(k(v) + w(v))
        v = v[..., :x.shape[-1]]
        o = self.out(v)[0]
        return FACTOR_LOG_MAX * torch.tanh(o[0]), FACTOR_LOG_MAX * torch.tanh(o[1])


def numpy_weights(model: CorrectionFNO) -> dict:
    """The model's weights as numpy arrays (a copy: refreshed whenever the model trains)."""
    sd = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
    sd["n_layers"] = len(model.spec)
    sd["modes"] = model.spec[0].modes if len(model.spec) else 0
    return sd


def numpy_forward(w: dict, mu, phi, z_d):
    """CorrectionFNO.forward in numpy (same operations, float64)."""
    from scipy.special import erf
    x = np.stack([(mu - 0.35) / 0.1, (phi - 0.58) / 0.03, z_d / Z_SCALE_D])
    v = w["lift.weight"][:, :, 0] @ x + w["lift.bias"][:, None]
    n = x.shape[-1]
    v = np.pad(v, ((0, 0), (0, n // 4)))
    for i in range(w["n_layers"]):
        sw = w[f"spec.{i}.w"]
        xf = np.fft.rfft(v, norm="forward")
        m = min(w["modes"], xf.shape[-1])
        out = np.zeros_like(xf)
        out[:, :m] = np.einsum("ik,iok->ok", xf[:, :m], sw[:, :, :m, 0] + 1j * sw[:, :, :m, 1])
        s = np.fft.irfft(out, n=v.shape[-1], norm="forward")
        s = s + w[f"skip.{i}.weight"][:, :, 0] @ v + w[f"skip.{i}.bias"][:, None]
        v = 0.5 * s * (1 + erf(s / math.sqrt(2)))
    v = v[:, :n]
    o = w["out.weight"][:, :, 0] @ v + w["out.bias"][:, None]
    return FACTOR_LOG_MAX * np.tanh(o[0]), FACTOR_LOG_MAX * np.tanh(o[1])


class LearnedClosure:
    """NGF with the model's factor fields: a granflow.solver Closure."""

    def __init__(self, base: NGFClosure, model: CorrectionFNO, name: str = "learned"):
        self.base, self.model, self.name = base, model, name
        self.phi_law, self.wall = base.phi_law, base.wall
        self.mu_s, self.mu_max, self.normal_ratio = base.mu_s, base.mu_max, base.normal_ratio

    def factors(self, z, mu, phi, spec):
        """f_a, f_g on the nodes: the model's forward pass in numpy (the solver calls this in
        every step of its root find, where torch's per-call overhead would dominate)."""
        if self.model.training or getattr(self, "_np", None) is None or self._np[0] is not self.model:
            self._np = (self.model, numpy_weights(self.model))
        la, lg = numpy_forward(self._np[1], np.asarray(mu, float), np.asarray(phi, float),
                               np.asarray(z, float) / spec.d_mean)
        return np.exp(la), np.exp(lg)

    def fluidity(self, z, mu, p, phi, spec, walls):
        fa, fg = self.factors(z, mu, phi, spec)
        return self.base.fluidity(z, mu, p, phi, spec, walls, a2_factor=fa, gloc_factor=fg)

    def params(self) -> dict:
        return {"kind": "learned", "model": self.model.config, "base": self.base.params(),
                "inputs": ["mu", "phi", "z/d"], "factor_log_max": FACTOR_LOG_MAX}


# ----------------------------------------------------------------------------- torch solve
def _torch_state(c, closure: LearnedClosure, prof: dict, tau):
    """vx, log10 I on the solver nodes, and the plate speed, with gradients (module docstring)."""
    base, spec = closure.base, c.spec
    z = torch.as_tensor(prof["z"])
    n = z.numel()
    h = float(prof["z"][1] - prof["z"][0])
    p = torch.as_tensor(prof["p"])
    phi = torch.as_tensor(prof["phi"])
    if spec.plate:
        sxz = tau * torch.ones(n, dtype=torch.float64)
        mu = sxz / p
    elif spec.flow == "chute":
        sxz = torch.as_tensor(prof["sigma_xz"])
        mu = torch.full((n,), math.tan(math.radians(spec.theta)) / base.normal_ratio, dtype=torch.float64)
    else:
        sxz = torch.as_tensor(prof["sigma_xz"])
        mu = sxz.abs() / p
    la, lg = closure.model(mu, phi, z / spec.d_mean)
    k = (mu - base.mu_s).abs()
    gl = torch.where(mu > base.mu_s, torch.sqrt(p.clamp(min=0) / (spec.rho_p * spec.d_mean ** 2))
                     * (mu - base.mu_s) / (base.b * mu), torch.zeros_like(mu)) * torch.exp(lg)
    c2 = (base.A * spec.d_mean) ** 2 * torch.exp(la) / h ** 2
    one = torch.ones(1, dtype=torch.float64)
    zero = torch.zeros(1, dtype=torch.float64)
    value = [kind is not None and base.wall.fluidity == "local" for kind in spec.walls]
    diag = 2 * c2 + k
    diag = torch.cat([one if value[0] else diag[:1], diag[1:-1], one if value[1] else diag[-1:]])
    up = torch.cat([zero if value[0] else -2 * c2[:1], -c2[1:-1]])
    lo = torch.cat([-c2[1:-1], zero if value[1] else -2 * c2[-1:]])
    M = torch.diag(diag) + torch.diag(up, 1) + torch.diag(lo, -1)
    rhs = k * gl
    rhs = torch.cat([gl[:1] if value[0] else rhs[:1], rhs[1:-1], gl[-1:] if value[1] else rhs[-1:]])
    g = torch.linalg.solve(M, rhs).clamp(min=0)
    gd = torch.sign(sxz) * mu * g
    if spec.flow == "chute":
        gd = torch.cat([gd[:-1], (mu[-1] * g[-1])[None]])

    def slip(kind, e):
        if kind is None:
            return torch.zeros((), dtype=torch.float64)
        cw = base.wall.slip(kind)
        if base.wall.slip_law == "navier":
            return cw * spec.d_mean * gd[e].abs()
        return cw * torch.sqrt(p[e] / spec.rho_p) * torch.relu(mu[e] - base.mu_s)

    sb, st = slip(spec.walls[0], 0), slip(spec.walls[1], -1)
    integ = torch.cat([torch.zeros(1, dtype=torch.float64), torch.cumsum(0.5 * (gd[1:] + gd[:-1]) * h, 0)])
    vx = sb + integ
    I = gd.abs() * spec.d_mean / torch.sqrt(p.clamp(min=1e-300) / spec.rho_p)
    if spec.flow == "chute":
        I = torch.cat([I[:-1], I[-2:-1]])
    logI = torch.log10(I.clamp(min=evaluate.I_FLOOR))
    return vx, logI, sb + integ[-1] + st


def _interp_matrix(prof, dem):
    s = np.asarray(prof["z"]) / prof["z"][-1]
    W = np.zeros((dem["s"].size, s.size))
    j = np.clip(np.searchsorted(s, dem["s"]) - 1, 0, s.size - 2)
    t = np.clip((dem["s"] - s[j]) / (s[j + 1] - s[j]), 0, 1)
    W[np.arange(j.size), j] = 1 - t
    W[np.arange(j.size), j + 1] = t
    return torch.as_tensor(W)


def converged(c, closure: LearnedClosure):
    """The full solve of one case (no gradient); None if it has no steady state."""
    from granflow.solver.core import NoSteadySolution
    try:
        return solve_profile(c.spec, closure)
    except NoSteadySolution:
        return None


def case_loss(c, closure: LearnedClosure, prof: dict | None = None):
    """The training loss of one case with gradients (module docstring) about the converged
    state ``prof`` (solved now when not given); None if there is no steady state."""
    prof = converged(c, closure) if prof is None else prof
    if prof is None:
        return None
    tau = None
    if c.spec.plate:
        t0 = float(prof["tau_plate"])
        with torch.no_grad():
            dt = 1e-6 * t0
            v1 = _torch_state(c, closure, prof, torch.tensor(t0 + dt, dtype=torch.float64))[2]
            v0 = _torch_state(c, closure, prof, torch.tensor(t0 - dt, dtype=torch.float64))[2]
            dv = float((v1 - v0) / (2 * dt))
        t = torch.tensor(t0, dtype=torch.float64)
        V_m = _torch_state(c, closure, prof, t)[2]
        tau = t + (c.spec.V - V_m) / dv
    vx, logI, _ = _torch_state(c, closure, prof, tau)
    W = _interp_matrix(prof, c.dem)
    U = c.dem["U"]
    e_v = (W @ vx - torch.as_tensor(c.dem["vx"])) / U
    e_l = W @ logI - torch.as_tensor(np.log10(np.maximum(np.nan_to_num(c.dem["I"], nan=evaluate.I_FLOOR),
                                                         evaluate.I_FLOOR)))
    return (torch.sqrt(torch.mean(e_v ** 2)) / evaluate.VX_SCALE) ** 2 + \
        (torch.sqrt(torch.mean(e_l ** 2)) / evaluate.LOG_SCALE) ** 2


def train(base: NGFClosure, cases: list, *, epochs: int = 60, lr: float = 3e-3, seed: int = 0,
          width: int = 8, modes: int = 6, n_layers: int = 2, resolve_every: int = 5,
          log=print) -> tuple[LearnedClosure, list]:
    """Adam on the mean training loss over ``cases`` (training cases only). The converged
    states are solved again every ``resolve_every`` epochs; in between each step is taken
    about the last ones (phi, p, H and tau* held; the implicit tau step still follows the
    model)."""
    torch.manual_seed(seed)
    model = CorrectionFNO(width, modes, n_layers)
    model.train()
    closure = LearnedClosure(base, model)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    history = []
    states = []
    for ep in range(epochs):
        if ep % resolve_every == 0:
            states = [converged(c, closure) for c in cases]
        opt.zero_grad()
        losses = [case_loss(c, closure, st) if st is not None else None
                  for c, st in zip(cases, states)]
        ok = [x for x in losses if x is not None]
        if not ok:
            raise InputError("learned closure: no training case has a steady solution")
        total = torch.stack(ok).mean()
        total.backward()
        opt.step()
        closure._np = None  # the numpy copy of the weights is stale
        history.append(float(total.detach()))
        if ep % 10 == 0 or ep == epochs - 1:
            log(f"learned: epoch {ep} training loss {history[-1]:.4g} ({len(ok)}/{len(cases)} cases)")
    model.eval()
    closure._np = None
    return closure, history


def save(closure: LearnedClosure, path) -> None:
    from granflow.atomic import atomic_path
    with atomic_path(path) as tmp:
        torch.save({"state_dict": closure.model.state_dict(), "model": closure.model.config,
                    "base": closure.base.params()}, tmp)


def load(path) -> LearnedClosure:
    """A learned closure from `save`'s file (a state dict and plain records: no code)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (a learned closure)")
    try:
        ck = torch.load(path, weights_only=True)
        model = CorrectionFNO(**ck["model"])
        model.load_state_dict(ck["state_dict"])
        base = from_params(ck["base"], "ngf")
    except (KeyError, RuntimeError, TypeError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        why = str(exc).split("\n")[0][:200]
        raise InputError(f"{path}: not a learned solver closure ({type(exc).__name__}: {why})") from None
    model.eval()
    return LearnedClosure(base, model)


__all__ = ["CorrectionFNO", "LearnedClosure", "asdict", "case_loss", "load", "save", "train"]
