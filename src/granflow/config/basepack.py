"""The chute's amorphous rough base: a saturated random sequential adsorption (RSA) layer.

A square base lattice of grains one diameter apart orders a monodisperse chute bed into
layers that slide over each other and accelerate at every angle (Silbert et al. 2002,
"Boundary effects and self-organization in dense granular flows"); a dense random layer
of overlapping grains is smooth and lets the bed slip. Saturated RSA is neither: disks of
diameter d are placed one at a time at uniformly random free points of the periodic
Lx x Ly cell until no point is left at distance >= s = SPACING_D d from every centre.
Saturation is the property that matters: no point of the plane is farther than s from
every centre, so no grain of diameter d can pass between base grains, while the holes
between them are where the first layer nests at random heights. s = d is not enough:
the grains are soft, and a loaded grain squeezed through a hole 0.995 d wide in a first
try (lost atom); s = 0.8 d leaves the holes 0.2 d narrower than a grain, some 50 times
the typical overlap (~4e-3 d at kappa 2000).

Free points are tracked on a grid of spacing `resolution` s; the layer is saturated to
that resolution (about 0.69 centres per s^2, Feder 1980: ~1.1 per d^2). Centres get a
uniform z jitter of +-roughness d. Everything is a deterministic function of the
arguments (numpy's PCG64 seeded with `seed`).
"""

from __future__ import annotations

import functools

import numpy as np

SPACING_D = 0.8  # RSA exclusion distance between base centres, in diameters


@functools.lru_cache(maxsize=64)
def rsa_layer(lx: float, ly: float, d: float, z_base: float, roughness_d: float,
              seed: int, resolution: float = 0.04,
              spacing_d: float = SPACING_D) -> tuple[tuple[float, float, float], ...]:
    """Centres (x, y, z) in m of a saturated RSA layer (exclusion distance spacing_d * d)
    in the periodic cell [0, lx) x [0, ly), z uniform in z_base +- roughness_d * d."""
    s = spacing_d * d
    rng = np.random.default_rng(seed)
    nx = max(4, int(np.ceil(lx / (resolution * s))))
    ny = max(4, int(np.ceil(ly / (resolution * s))))
    gx = (np.arange(nx) + 0.5) * lx / nx
    gy = (np.arange(ny) + 0.5) * ly / ny
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    free = np.ones((nx, ny), dtype=bool)
    centres: list[tuple[float, float]] = []
    while True:
        idx = np.flatnonzero(free)
        if idx.size == 0:
            break
        k = idx[rng.integers(idx.size)]
        cx, cy = X.flat[k], Y.flat[k]
        centres.append((float(cx), float(cy)))
        dx = np.abs(X - cx)
        dx = np.minimum(dx, lx - dx)
        dy = np.abs(Y - cy)
        dy = np.minimum(dy, ly - dy)
        free &= dx * dx + dy * dy >= s * s
    z = z_base + roughness_d * d * rng.uniform(-1.0, 1.0, size=len(centres))
    return tuple((x, y, float(zz)) for (x, y), zz in zip(centres, z))
