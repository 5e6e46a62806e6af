"""Evaluating closure predictions on chosen cases: zone metrics per model and percentile
bootstrap intervals over cases (the studies' shared statistics).

`metrics_on(ds, preds, sel)` scores each model's predicted log10 I on the cases `sel` with
`granflow.closure.metrics.zone_metrics` (rel. L2, creeping RMSE, ...). `case_bootstrap`
resamples whole cases with replacement (a case's depth points move together: they are
not independent) and reports the 2.5 and 97.5 percentiles of each model's rel. L2 and
creeping RMSE over the draws, and of the ratio of one reference model's figure to each
other model's, taken draw by draw (so the interval of the ratio carries the pairing).
`percentile_bootstrap` (granflow.stats) is the bare resampler: B draws of `rng.choice(cases, cases.size,
replace=True)`, the same statistic on each, percentile intervals (Efron's percentile
interval, as scipy.stats.bootstrap(method="percentile"); tests/test_evaluation.py checks
them against each other). NaN draws (a statistic undefined on a draw) are left out of
the percentiles.
"""

from __future__ import annotations

import numpy as np

from granflow.closure.data import field
from granflow.closure.metrics import zone_metrics
from granflow.stats import N_BOOT, percentile_bootstrap, percentile_interval

__all__ = ["N_BOOT", "metrics_on", "percentile_bootstrap", "percentile_interval", "case_bootstrap"]


def metrics_on(ds, preds: dict, sel: np.ndarray) -> dict:
    """{model: zone_metrics} of log10_I on the cases `sel` (a boolean or index array over
    cases); `preds[model]` is (case, output, xi) with log10_I the first output."""
    y, intensity = field(ds, "log10_I"), field(ds, "I")
    return {k: zone_metrics(p[sel, 0], y[sel], intensity[sel]) for k, p in preds.items()}


def case_bootstrap(ds, preds: dict, cases: np.ndarray, *, n: int = N_BOOT, seed: int = 0,
                   reference: str = "fno") -> dict:
    """95 % intervals over `cases` (indices, resampled with replacement) of each model's
    rel. L2 and creeping RMSE, and of the `reference` model's ratios to every other model
    ("<metric>_ratio_to_<model>" under the reference's entry)."""
    y, intensity = field(ds, "log10_I"), field(ds, "I")

    def statistic(pick):
        out = {}
        for k, p in preds.items():
            z = zone_metrics(p[pick, 0], y[pick], intensity[pick])
            out[f"{k}\0rel_l2"] = z["rel_l2"]
            out[f"{k}\0rmse_creeping"] = np.nan if z["rmse_creeping"] is None else z["rmse_creeping"]
        return out

    draws = percentile_bootstrap(cases, statistic, n=n, seed=seed)
    metrics = ("rel_l2", "rmse_creeping")
    out = {k: {m: percentile_interval(draws[f"{k}\0{m}"]) for m in metrics} for k in preds}
    if reference in preds:
        for k in preds:
            if k == reference:
                continue
            for m in metrics:
                ratio = draws[f"{reference}\0{m}"] / draws[f"{k}\0{m}"]
                out[reference][f"{m}_ratio_to_{k}"] = percentile_interval(ratio)
    return out
