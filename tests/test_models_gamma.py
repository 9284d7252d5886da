"""Gamma MLE on sufficient statistics: scipy as the reference, closed forms, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

from rtls_eval.exceptions import FitError
from rtls_eval.models.gamma import (
    GammaSuffStats,
    ecdf_at_sorted,
    fit_from_stats,
    fit_gamma,
    gamma_shape_mle,
    gamma_shape_mle_vec,
)


@pytest.mark.parametrize("shape", [0.3, 2.2, 8.88, 500.0])
@pytest.mark.parametrize("n", [10, 1_000, 100_000, 10_000_000])
def test_agrees_with_scipy_floc0(shape, n):
    rng = np.random.default_rng(int(shape * 1000) + n)
    x = rng.gamma(shape, 0.0493, n)
    fit = fit_gamma(x, full=False)
    a, loc, b = stats.gamma.fit(x, floc=0)
    assert loc == 0
    assert fit.shape == pytest.approx(a, rel=1e-9)
    assert fit.scale == pytest.approx(b, rel=1e-9)
    assert fit.iterations <= 5
    assert fit.loglik == pytest.approx(stats.gamma.logpdf(x, a, scale=b).sum(), rel=1e-9)


def test_newton_solves_the_likelihood_equation():
    for s in [1e-4, 0.01, 0.3, 2.0, 10.0]:
        a, it = gamma_shape_mle(s)
        assert math.log(a) - special.digamma(a) == pytest.approx(s, rel=1e-12)
        assert it <= 6
    v = gamma_shape_mle_vec(np.array([1e-4, 0.3, 10.0]))
    np.testing.assert_allclose(v, [gamma_shape_mle(s)[0] for s in (1e-4, 0.3, 10.0)],
                               rtol=1e-12)


def test_sufficient_statistics_merge_exactly():
    rng = np.random.default_rng(1)
    x = rng.gamma(2.2, 0.088, 100_001)
    parts = np.array_split(x, 7)
    merged = sum(GammaSuffStats.from_array(p) for p in parts)
    assert isinstance(merged, GammaSuffStats)
    whole = GammaSuffStats.from_array(x)
    assert merged.n == whole.n
    assert merged.sum_x == pytest.approx(whole.sum_x, rel=1e-13)
    streamed = GammaSuffStats.from_chunks(iter(parts))
    f1, f2 = fit_from_stats(streamed), fit_gamma(x, full=False)
    assert f1.shape == pytest.approx(f2.shape, rel=1e-11)
    assert f1.scale == pytest.approx(f2.scale, rel=1e-11)
    assert (GammaSuffStats.from_array(parts[0]) + GammaSuffStats.from_array(parts[1])
            == GammaSuffStats.from_array(parts[1]) + GammaSuffStats.from_array(parts[0]))


def test_standard_errors_from_observed_information():
    rng = np.random.default_rng(2)
    x = rng.gamma(2.44, 0.0493, 5000)
    f = fit_gamma(x)

    def nll(p):
        return -stats.gamma.logpdf(x, p[0], scale=p[1]).sum()

    # Numerical Hessian of the negative log-likelihood at the MLE.
    p0 = np.array([f.shape, f.scale])
    h = np.empty((2, 2))
    eps = p0 * 1e-4
    for i in range(2):
        for j in range(2):
            e_i, e_j = np.eye(2)[i] * eps[i], np.eye(2)[j] * eps[j]
            h[i, j] = (nll(p0 + e_i + e_j) - nll(p0 + e_i - e_j) - nll(p0 - e_i + e_j)
                       + nll(p0 - e_i - e_j)) / (4 * eps[i] * eps[j])
    cov = np.linalg.inv(h)
    assert f.se_shape == pytest.approx(math.sqrt(cov[0, 0]), rel=1e-3)
    assert f.se_scale == pytest.approx(math.sqrt(cov[1, 1]), rel=1e-3)
    # and the MLE is a stationary point (central differences, relative steps).
    grad = [(nll(p0 + e) - nll(p0 - e)) / (2 * e.sum()) for e in np.diag(p0 * 1e-6)]
    assert np.abs(np.array(grad) * p0).max() < 1e-3


def test_gof_statistics_against_scipy():
    rng = np.random.default_rng(3)
    x = rng.gamma(2.2, 0.088, 2000)
    f = fit_gamma(x)
    d = stats.gamma(f.shape, scale=f.scale)
    assert f.ks == pytest.approx(stats.kstest(x, d.cdf).statistic, rel=1e-12)
    assert f.cvm == pytest.approx(stats.cramervonmises(x, d.cdf).statistic, rel=1e-10)
    ad = stats.goodness_of_fit(stats.gamma, x[:300], known_params={
        "a": f.shape, "scale": f.scale, "loc": 0}, statistic="ad", n_mc_samples=9, rng=0)
    f300 = fit_gamma(x[:300])
    # Same statistic formula, evaluated against the 2000-sample fit's parameters:
    xs = np.sort(x[:300])
    from rtls_eval.models.gamma import gof_statistics

    assert gof_statistics(xs, f.shape, f.scale)["ad"] == pytest.approx(ad.statistic, rel=1e-9)
    assert f300.ad > 0
    # The paper's GOF: right-continuous ECDF at the sample points vs the model CDF.
    xs = np.sort(x)
    ref = np.mean((np.arange(1, xs.size + 1) / xs.size - d.cdf(xs)) ** 2)
    assert f.gof_mse == pytest.approx(ref, rel=1e-10)
    assert f.skewness_sample == pytest.approx(stats.skew(x), rel=1e-10)
    assert f.skewness_model == pytest.approx(2 / math.sqrt(f.shape))


def test_ecdf_ties_take_the_value_after_the_tie():
    np.testing.assert_allclose(ecdf_at_sorted(np.array([1.0, 2.0, 2.0, 3.0])),
                               [0.25, 0.75, 0.75, 1.0])
    np.testing.assert_allclose(ecdf_at_sorted(np.array([1.0, 2.0])), [0.5, 1.0])


def test_model_functions():
    f = fit_gamma(np.random.default_rng(4).gamma(3.0, 2.0, 1000))
    d = stats.gamma(f.shape, scale=f.scale)
    q = np.array([0.1, 0.5, 0.9, 0.999])
    np.testing.assert_allclose(f.ppf(q), d.ppf(q), rtol=1e-10)
    np.testing.assert_allclose(f.cdf([1.0, 5.0]), d.cdf([1.0, 5.0]), rtol=1e-12)
    np.testing.assert_allclose(f.pdf([1.0, 5.0]), d.pdf([1.0, 5.0]), rtol=1e-12)
    s = f.sample(200_000, np.random.default_rng(0))
    assert s.mean() == pytest.approx(f.mean, rel=0.01)
    d2 = f.to_dict()
    assert d2["shape"] == f.shape and set(d2) >= {"gof_mse", "ks", "se_shape", "loglik"}
    assert f.to_series()["n"] == 1000


@pytest.mark.parametrize(("x", "match"), [
    ([], "no values"),
    ([0.2], "1 value"),
    ([0.1, 0.1, 0.1], "all values are equal"),
    ([0.1, 0.0, 0.2, 0.0], "2 zero .*min_error"),
    ([0.1, -0.2], "1 negative"),
    ([0.1, np.nan, 0.3], "1 NaN"),
    ([0.1, np.inf], "1 infinite"),
])
def test_bad_input(x, match):
    with pytest.raises(FitError, match=match):
        fit_gamma(np.array(x, dtype=float))


def test_min_error_floor_is_explicit_and_counted():
    x = np.array([0.0, 0.025, 0.05, 0.0, 0.075, 0.1, 0.025])  # a 2.5 cm grid
    with pytest.raises(FitError, match="min_error"):
        fit_gamma(x)
    f = fit_gamma(x, min_error=0.0125)
    assert f.n_floored == 2 and f.min_error == 0.0125 and f.n == 7
    ref = stats.gamma.fit(np.maximum(x, 0.0125), floc=0)
    assert f.shape == pytest.approx(ref[0], rel=1e-9)
    with pytest.raises(FitError, match="min_error must be positive"):
        fit_gamma(x, min_error=0.0)


@pytest.mark.parametrize("shape", [0.3, 1.0, 2.2, 9.0, 50.0])
def test_log_cdf_and_sf_equal_scipy_across_the_whole_range(shape):
    """log F and log(1 - F) against scipy.stats.gamma.logcdf / logsf from 1e-12 to
    1 - 1e-12, on both sides of where log(1 - F) switches from log1p(-F) to the upper
    incomplete gamma function."""
    from scipy import special, stats

    from rtls_eval.models.gamma import SF_DIRECT_ABOVE, gamma_log_cdf_sf

    p = np.r_[np.geomspace(1e-12, 0.5, 2001), 1 - np.geomspace(0.5, 1e-12, 2001)]
    # jittered: at x = ppf(p) F(x) is a double and log1p(-F) exact, wherever p is
    jitter = np.random.default_rng(0).uniform(-1e-6, 1e-6, p.size)
    x = stats.gamma.ppf(p, shape, scale=0.3) * (1 + jitter)
    f = special.gammainc(shape, x / 0.3)
    assert (f > SF_DIRECT_ABOVE).any() and ((f > 0.9) & (f <= SF_DIRECT_ABOVE)).any()
    lf, l1f = gamma_log_cdf_sf(shape, 0.3, x, f)
    # log F near F = 1 is -(1 - F): the rounding of F leaves it an absolute 1e-16 off
    np.testing.assert_allclose(lf, stats.gamma.logcdf(x, shape, scale=0.3), rtol=1e-13,
                               atol=1e-15)
    np.testing.assert_allclose(l1f, stats.gamma.logsf(x, shape, scale=0.3), rtol=1e-13,
                               atol=1e-15)


def test_anderson_darling_is_finite_with_gross_outliers_and_equals_scipy_logcdf_logsf():
    """Errors of 1.7-3.9 m beside a 10 cm bulk make F round to 1: A^2 from log sf stays
    finite, equal to the statistic built from scipy.stats.gamma.logcdf / logsf."""
    from scipy import stats

    from rtls_eval.models.gamma import gamma_log_cdf_sf

    rng = np.random.default_rng(0)
    x = np.sort(np.r_[rng.gamma(2.4, 0.044, 14000), [1.7, 2.5, 3.9]])
    f = fit_gamma(x)
    n, i = x.size, np.arange(1, x.size + 1)
    lc = stats.gamma.logcdf(x, f.shape, scale=f.scale)
    ls = stats.gamma.logsf(x, f.shape, scale=f.scale)
    assert np.isfinite(f.ad)
    assert f.ad == pytest.approx(-n - np.sum((2 * i - 1) * (lc + ls[::-1])) / n, rel=1e-9)
    # beyond the underflow of the upper incomplete gamma function (z > ~745): the
    # asymptotic series, continuous with the exact value where both exist
    z = np.array([700.0, 2000.0])
    _, hi = gamma_log_cdf_sf(2.4, 1.0, z, np.ones(2))
    assert hi[0] == pytest.approx(stats.gamma.logsf(700.0, 2.4), rel=1e-8)
    assert np.isfinite(hi[1]) and hi[1] < hi[0]
    d = f.to_dict()
    assert d["ad"] is not None and "missing" not in d


@pytest.mark.parametrize("seed", range(12))
def test_an_ecdf_block_is_that_slice_of_the_whole_ecdf(seed):
    """The GOF pass takes the ECDF a block at a time: every block, at every edge, equals
    the slice of ecdf_at_sorted exactly (ties inside a block, across an edge, longer than
    a block, to the end; exact ties and ties within a tolerance)."""
    from rtls_eval.models.gamma import ecdf_block

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    levels = int(rng.integers(1, 40))  # few levels: long runs of ties
    xs = np.sort(rng.integers(0, levels, n) * 0.01 + (rng.random(n) * 1e-9 if seed % 2
                                                      else 0.0))
    if seed % 4 == 3:
        xs = np.sort(rng.gamma(2.0, 0.1, n))  # no ties
    tol = 1e-8 if seed % 2 else 0.0
    want = ecdf_at_sorted(xs, tol=tol)
    for block in (1, 2, 7, 64, 1000, n, n + 5):
        got = np.concatenate([ecdf_block(xs, s, s + block, tol=tol)
                              for s in range(0, n, block)])
        assert got.tobytes() == want.tobytes()
    assert ecdf_block(xs, n, n + 3, tol=tol).size == 0


def test_an_ecdf_block_follows_a_tie_far_past_its_end():
    """A tie of 30,000 values (past the 4,096 values looked at first) across blocks."""
    from rtls_eval.models.gamma import ecdf_block

    xs = np.r_[np.linspace(0.0, 1.0, 500), np.full(30_000, 1.5), np.linspace(2.0, 3.0, 500)]
    want = ecdf_at_sorted(xs)
    for block in (1000, 4097, 1 << 20):
        got = np.concatenate([ecdf_block(xs, s, s + block) for s in range(0, xs.size, block)])
        assert got.tobytes() == want.tobytes()


def test_gof_statistics_are_the_same_bits_on_any_number_of_cores(monkeypatch):
    """Above 500,000 values the GOF pass shares its blocks among up to four threads; the
    blocks' sums are added in block order, so the statistics are the same bits on one
    core as on two, three or four (results.json does not depend on the machine), and they
    agree with scipy's KS and CvM statistics."""
    from rtls_eval.models import gamma

    monkeypatch.setattr(gamma, "GOF_BLOCK", 40_000)  # 13 blocks
    rng = np.random.default_rng(8)
    xs = np.sort(rng.gamma(2.3, 0.07, 500_003))
    shape, scale = 2.28, 0.071
    got = {}
    for cores in (1, 2, 3, 4):
        monkeypatch.setattr(gamma.os, "cpu_count", lambda c=cores: c)
        got[cores] = gamma.gof_statistics(xs, shape, scale)
    assert got[2] == got[1] and got[3] == got[1] and got[4] == got[1]
    d = stats.gamma(shape, scale=scale)
    assert got[1]["ks"] == pytest.approx(stats.kstest(xs, d.cdf).statistic, rel=1e-12)
    assert got[1]["cvm"] == pytest.approx(stats.cramervonmises(xs, d.cdf).statistic, rel=1e-9)


def test_gof_of_quantised_values_takes_the_cdf_once_per_value(monkeypatch):
    """Millimetre-quantised errors (a UWB series has one distinct value in six): each
    block's F, log F and log(1 - F) are computed once per distinct value and repeated,
    the same bits as per sample, in both tails (F rounding to 1, log F from its series)
    and with a declared resolution."""
    import scipy.special

    from rtls_eval.models import gamma

    monkeypatch.setattr(gamma, "GOF_BLOCK", 30_000)
    rng = np.random.default_rng(12)
    xs = np.sort(np.concatenate([np.round(rng.gamma(2.4, 0.05, 200_000), 3),
                                 [1e-150, 1e-150, 1e-9, 5.0, 5.0, 50.0, 50.0]]))
    xs = np.maximum(xs, 1e-150)  # F underflows at 1e-150, 1 - F at 50 m
    shape, scale = 2.4, 0.05
    evaluated = []
    real = scipy.special.gammainc

    def counting(a, z):
        evaluated.append(np.size(z))
        return real(a, z)

    monkeypatch.setattr(scipy.special, "gammainc", counting)
    for resolution in (None, 0.001):
        evaluated.clear()
        got = gamma.gof_statistics(xs, shape, scale, resolution=resolution)
        assert sum(evaluated) < xs.size / 5  # per distinct value of each block
        monkeypatch.setattr(gamma, "GOF_DISTINCT_MAX", 0.0)  # per sample
        evaluated.clear()
        want = gamma.gof_statistics(xs, shape, scale, resolution=resolution)
        assert sum(evaluated) == xs.size
        monkeypatch.setattr(gamma, "GOF_DISTINCT_MAX", 0.5)
        assert got == want
        assert all(math.isfinite(v) for v in got.values())
