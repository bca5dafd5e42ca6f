"""The paper's metrics (eegexp/core/metrics.py) against hand computations."""

import numpy as np
import pandas as pd
import pytest

from eegexp.core.metrics import regression_metrics


def test_against_an_independent_computation(rng):
    F, N, k = 60, 8, 3
    target = rng.normal(0, 50, (F, N, k)) + rng.normal(0, 200, (1, N, k))
    pred = target + rng.normal(0, 4, (F, N, k))
    m = regression_metrics(pred, target)
    long = pd.DataFrame({
        "f": np.repeat(np.arange(F), N * k), "n": np.tile(np.repeat(np.arange(N), k), F),
        "c": np.tile(np.arange(k), F * N), "p": pred.ravel(), "t": target.ravel(),
    })
    long["ae"] = (long.p - long.t).abs()
    assert np.isclose(m["mae"], long.ae.mean()) and np.isclose(m["mae_std"], long.ae.std(ddof=0))
    per = long.groupby(["n", "c"]).apply(lambda g: g.ae.mean() / g.t.std(ddof=0), include_groups=False)
    assert np.isclose(m["rmae"], per.mean()) and np.isclose(m["rmae_std"], per.std(ddof=0))
    cc = long.groupby(["n", "c"]).apply(lambda g: g.p.corr(g.t), include_groups=False)
    assert np.isclose(m["acc"], cc.mean())
    dist = np.sqrt(((pred - target) ** 2).sum(-1))
    assert np.isclose(m["dist_mean"], dist.mean()) and np.isclose(m["dist_p95"], np.percentile(dist, 95))
    assert np.isclose(m["per_electrode"]["3"], dist[:, 3].mean())


def test_perfect_and_missing():
    t = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2) ** 1.5
    m = regression_metrics(t, t, ["a", "b", "c"])
    assert m["mae"] == 0 and m["rmae"] == 0 and np.isclose(m["acc"], 1.0)
    rng = np.random.default_rng(0)
    target = rng.normal(size=(20, 2, 2))
    pred = target + 0.1
    target[3, 1] = np.nan  # a missing manual label
    m = regression_metrics(pred, target)
    assert np.isclose(m["mae"], 0.1) and m["n_values"] == 20 * 4 - 2
    with pytest.raises(ValueError, match="frames, N, k"):
        regression_metrics(pred[0], target[0])


def test_a_hand_computed_example():
    # 3 frames, 1 electrode, 2 coordinates; targets u = 0, 2, 4 and v = 1, 1, 4
    target = np.array([[[0.0, 1.0]], [[2.0, 1.0]], [[4.0, 4.0]]])
    pred = np.array([[[1.0, 1.0]], [[2.0, 3.0]], [[3.0, 4.0]]])
    m = regression_metrics(pred, target)
    # |errors| = 1, 0, 1 (u) and 0, 2, 0 (v): mean 4/6, std sqrt(mean(e^2) - mean^2) = sqrt(1 - 4/9)
    assert np.isclose(m["mae"], 4 / 6) and np.isclose(m["mae_std"], np.sqrt(1 - 4 / 9))
    # per output: u MAE 2/3 over std(0, 2, 4) = sqrt(8/3); v MAE 2/3 over std(1, 1, 4) = sqrt(2)
    ru, rv = (2 / 3) / np.sqrt(8 / 3), (2 / 3) / np.sqrt(2)
    assert np.isclose(m["rmae"], (ru + rv) / 2) and np.isclose(m["rmae_std"], abs(ru - rv) / 2)
    # Pearson: u (1, 2, 3) vs (0, 2, 4) = 1; v (1, 3, 4) vs (1, 1, 4) = 0.6547 (scipy.stats.pearsonr)
    from scipy.stats import pearsonr

    assert np.isclose(m["acc"], (1.0 + pearsonr([1, 3, 4], [1, 1, 4])[0]) / 2)
    assert np.isclose(m["dist_mean"], (1 + 2 + 1) / 3)
