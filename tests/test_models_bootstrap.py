"""Bootstrap intervals on sufficient statistics: against a plain resampling loop, coverage."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal, special, stats

from rtls_eval.exceptions import FitError
from rtls_eval.models.bootstrap import bootstrap_gamma, integrated_autocorrelation_time
from rtls_eval.models.gamma import fit_gamma


def test_block_bootstrap_equals_a_plain_loop():
    rng = np.random.default_rng(0)
    x = rng.gamma(2.2, 0.088, 3000)
    blocks = np.repeat(np.arange(10), 300)
    ci = bootstrap_gamma(x, blocks=blocks, n_resamples=200, rng=np.random.default_rng(7),
                         chunk=50)
    # The same resamples, one by one with scipy.
    g = np.random.default_rng(7)
    shapes = []
    for _ in range(4):
        counts = g.multinomial(10, np.full(10, 0.1), size=50)
        for c in counts:
            xs = np.concatenate([np.repeat(x[blocks == k][None, :], c[k], axis=0).ravel()
                                 for k in range(10) if c[k]])
            shapes.append(stats.gamma.fit(xs, floc=0)[0])
    lo, hi = np.percentile(shapes, [2.5, 97.5])
    assert ci.shape == pytest.approx((lo, hi), rel=1e-8)
    assert ci.n_blocks == 10 and ci.blocks == "point" and ci.n_resamples == 200


def test_iid_coverage_of_shape_and_quantile():
    rng = np.random.default_rng(1)
    a, b = 2.44, 0.0493
    q999 = special.gammaincinv(a, 0.999) * b
    hit_a = hit_q = 0
    trials = 60
    for _ in range(trials):
        x = rng.gamma(a, b, 2000)
        ci = bootstrap_gamma(x, method="iid", n_resamples=400, rng=rng)
        hit_a += ci.shape[0] <= a <= ci.shape[1]
        hit_q += ci.q999[0] <= q999 <= ci.q999[1]
    assert 0.85 <= hit_a / trials <= 1.0
    assert 0.85 <= hit_q / trials <= 1.0


def test_correlated_series_gets_wider_intervals_and_small_n_eff():
    rng = np.random.default_rng(2)
    n = 20_000
    phi = 0.98
    z = signal.lfilter([1], [1, -phi], rng.standard_normal(n) * np.sqrt(1 - phi**2))
    x = stats.gamma.ppf(special.ndtr(z), 2.2, scale=0.088)
    iid = bootstrap_gamma(x, method="iid", n_resamples=300, rng=0)
    blk = bootstrap_gamma(x, n_resamples=300, rng=0)
    assert blk.blocks == "time"
    assert (blk.shape[1] - blk.shape[0]) > 3 * (iid.shape[1] - iid.shape[0])
    tau = integrated_autocorrelation_time(x)
    assert 30 < tau < 150  # AR(1) with phi = 0.98 on the normal scale: ~ (1+phi)/(1-phi)
    assert iid.n_eff == pytest.approx(n, rel=0.25)
    assert blk.n_eff < n / 10


def test_bad_input():
    with pytest.raises(FitError):
        bootstrap_gamma(np.array([0.1]))
    with pytest.raises(FitError, match="2 blocks"):
        bootstrap_gamma(np.array([0.1, 0.2]), blocks=np.array([1, 1]))
    with pytest.raises(FitError, match="method"):
        bootstrap_gamma(np.array([0.1, 0.2]), method="jackknife")
    assert fit_gamma(np.array([0.1, 0.2])).n == 2
