"""granflow.closure.evaluation: the case bootstrap of the studies against scipy's percentile
bootstrap, and its ratios on predictions whose errors are known multiples of each other."""
from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import stats

from granflow.closure import evaluation as ev
from granflow.closure.metrics import zone_metrics


def test_percentile_bootstrap_matches_scipy():
    # the mean of a skewed sample (exponential, n = 40): the percentile interval is not
    # symmetric about the mean, so a basic or normal interval, or another level, differs
    x = np.random.default_rng(7).exponential(1.0, 40)
    n = 20000
    draws = ev.percentile_bootstrap(np.arange(x.size), lambda pick: {"mean": x[pick].mean()}, n=n, seed=1)
    ours = ev.percentile_interval(draws["mean"])
    ref = stats.bootstrap((x,), np.mean, n_resamples=n, method="percentile", confidence_level=0.95,
                          random_state=np.random.default_rng(2)).confidence_interval
    sd = float(np.std(draws["mean"]))  # the bootstrap distribution's spread
    # two independent 20000-draw estimates of a 2.5 % quantile differ by ~0.03 sd
    assert abs(ours[0] - ref.low) < 0.15 * sd, (ours, ref)
    assert abs(ours[1] - ref.high) < 0.15 * sd, (ours, ref)
    # the interval is the percentile one: the upper arm longer than the lower (skew)
    assert ours[1] - x.mean() > 1.1 * (x.mean() - ours[0])


def test_percentile_bootstrap_draws_whole_cases_with_replacement():
    cases = np.array([3, 5, 9])
    draws = ev.percentile_bootstrap(cases, lambda pick: {"first": pick[0], "size": pick.size}, n=300, seed=0)
    assert set(np.unique(draws["first"])) == {3, 5, 9}
    assert (draws["size"] == 3).all()


def _dataset(rng, n_case=12, n_xi=16):
    log10_i = rng.uniform(-5, -1, (n_case, n_xi))
    return xr.Dataset({"log10_I": (("case", "xi"), log10_i), "I": (("case", "xi"), 10.0 ** log10_i)},
                      coords={"xi": np.linspace(0, 1, n_xi)})


def test_case_bootstrap_ratios_of_known_multiples():
    rng = np.random.default_rng(3)
    ds = _dataset(rng)
    truth = ds["log10_I"].values[:, None, :]
    err = rng.normal(0, 0.2, truth.shape)
    preds = {"fno": truth + err, "same": truth + err, "double": truth + 2 * err}
    cases = np.arange(ds.sizes["case"])
    out = ev.case_bootstrap(ds, preds, cases, n=200, seed=0)
    # rel. L2 and RMSE are linear in the error: the ratios are exact on every draw
    assert out["fno"]["rel_l2_ratio_to_same"] == [1.0, 1.0]
    np.testing.assert_allclose(out["fno"]["rel_l2_ratio_to_double"], [0.5, 0.5], rtol=1e-12)
    np.testing.assert_allclose(out["fno"]["rmse_creeping_ratio_to_double"], [0.5, 0.5], rtol=1e-12)
    # the interval holds the full-sample figure
    full = zone_metrics(preds["fno"][:, 0], ds["log10_I"].values, ds["I"].values)["rel_l2"]
    lo, hi = out["fno"]["rel_l2"]
    assert lo < full < hi
    assert ev.metrics_on(ds, preds, cases)["fno"]["rel_l2"] == full
