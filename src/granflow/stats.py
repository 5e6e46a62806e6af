"""Percentile bootstrap over cases: the resampler the studies and the solver's scores share.

`percentile_bootstrap` draws B resamples `rng.choice(cases, cases.size, replace=True)`,
evaluates the same statistic on each and returns the draws; `percentile_interval` gives
their (2.5, 97.5) percentiles (Efron's percentile interval, as
scipy.stats.bootstrap(method="percentile"); tests/test_evaluation.py checks them against
each other). NaN draws (a statistic undefined on a draw) are left out of the percentiles.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

N_BOOT = 2000  # bootstrap draws of the studies
LEVELS = (2.5, 97.5)  # the percentiles of a 95 % interval

__all__ = ["N_BOOT", "LEVELS", "percentile_bootstrap", "percentile_interval"]


def percentile_interval(values) -> list[float]:
    """The (2.5, 97.5) percentiles of `values`, NaNs left out."""
    return [float(np.nanpercentile(values, q)) for q in LEVELS]


def percentile_bootstrap(cases: np.ndarray, statistic: Callable[[np.ndarray], dict[str, float]], *,
                         n: int = N_BOOT, seed: int = 0) -> dict[str, np.ndarray]:
    """The draws of `statistic(pick)` over `n` resamples `pick` of `cases` (with
    replacement, each the size of `cases`), as {name: array of n values}."""
    cases = np.asarray(cases)
    rng = np.random.default_rng(seed)
    draws: dict[str, list[float]] = {}
    for _ in range(n):
        pick = rng.choice(cases, cases.size, replace=True)
        for name, value in statistic(pick).items():
            draws.setdefault(name, []).append(value)
    return {name: np.asarray(v, float) for name, v in draws.items()}
