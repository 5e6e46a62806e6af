"""Shared vocabulary of depth profiles: what several stages mean by the same word.

interp_finite   linear interpolation through the finite points of a profile, NaN outside
                their span (never extrapolated). Used where one profile is read on another
                grid: granflow.convergence.compare (a variant on the refined run's grid)
                and granflow.dataset.build (a profile on the normalised depth grid xi).

The material extent and the bulk are *not* shared: each stage trims differently for its
own reason, and the names say how (granflow.dataset.build.material_extent: interpolated
crossings of a fraction of the 90th-percentile phi; granflow.analysis.checks.bulk_mask: phi above
0.8 of its maximum less 3.5 diameters; granflow.convergence.compare.peak_fraction_extent
and trimmed_bulk_mask: grid points with phi >= phi_frac of its maximum less wall_d
diameters).
"""

from __future__ import annotations

import numpy as np


def interp_finite(z_to, z_from, f_from) -> np.ndarray:
    """f_from(z_from), through its points where both z and f are finite, at z_to; NaN
    outside their span and everywhere when fewer than two points are finite."""
    z_from, f_from = np.asarray(z_from, float), np.asarray(f_from, float)
    z_to = np.asarray(z_to, float)
    ok = np.isfinite(f_from) & np.isfinite(z_from)
    if ok.sum() < 2:
        return np.full(z_to.shape, np.nan)
    zs, fs = z_from[ok], f_from[ok]
    out = np.interp(z_to, zs, fs)
    out[(z_to < zs[0]) | (z_to > zs[-1])] = np.nan
    return out
