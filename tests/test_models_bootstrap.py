"""Intervals on sufficient statistics: against scipy loops, closed forms, dependence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import linalg, signal, special, stats

from rtls_eval.exceptions import FitError
from rtls_eval.models import bootstrap as bs
from rtls_eval.models.bootstrap import bootstrap_gamma, fit_ar, integrated_autocorrelation_time
from rtls_eval.models.gamma import fit_gamma


def _jackknife_t(groups: list[np.ndarray], level: float = 0.95) -> dict[str, tuple]:
    """The delete-one-block jackknife-t interval on the log scale, one scipy fit at a time."""
    k = len(groups)
    full = stats.gamma.fit(np.concatenate(groups), floc=0)
    loo = [stats.gamma.fit(np.concatenate(groups[:i] + groups[i + 1:]), floc=0)
           for i in range(k)]
    t = stats.t.ppf(0.5 + level / 2, k - 1)
    out = {}
    for name, f in (("shape", lambda p: p[0]), ("scale", lambda p: p[2]),
                    ("q999", lambda p: stats.gamma.ppf(0.999, p[0], scale=p[2]))):
        th = math.log(f(full))
        v = np.log([f(p) for p in loo])
        se = math.sqrt((k - 1) / k * np.sum((v - v.mean()) ** 2))
        out[name] = (math.exp(th - t * se), math.exp(th + t * se))
    return out


def test_point_jackknife_equals_a_scipy_loop():
    rng = np.random.default_rng(0)
    x = rng.gamma(2.2, 0.088, 3000)
    blocks = np.repeat(np.arange(10), 300)
    ci = bootstrap_gamma(x, blocks=blocks)
    ref = _jackknife_t([x[blocks == k] for k in range(10)])
    assert ci.shape == pytest.approx(ref["shape"], rel=1e-6)
    assert ci.scale == pytest.approx(ref["scale"], rel=1e-6)
    assert ci.q999 == pytest.approx(ref["q999"], rel=1e-6)
    assert ci.n_blocks == 10 and ci.blocks == "point" and ci.interval == "jackknife-t"
    assert ci.n_resamples == 0
    # the same from the points' sufficient statistics alone (the Dask engine's path)
    st = np.array([[300, x[blocks == k].sum(), np.log(x[blocks == k]).sum()]
                   for k in range(10)])
    assert bs.jackknife_blocks(st, x.size, float(np.var(x, ddof=1))).shape == pytest.approx(
        ci.shape, rel=1e-12)


def test_fit_ar_recovers_an_ar2_and_its_variance():
    rng = np.random.default_rng(4)
    phi1, phi2 = 1.2, -0.5
    z = signal.lfilter([1.0], [1.0, -phi1, -phi2], rng.standard_normal(200_000))[1000:]
    coef, ratio = fit_ar(z)
    assert coef[:2] == pytest.approx([phi1, phi2], abs=0.01)
    assert np.all(np.abs(coef[2:]) < 0.01)
    # closed form of var(z) / var(e) for an AR(2)
    closed = (1 - phi2) / ((1 + phi2) * ((1 - phi2) ** 2 - phi1**2))
    assert ratio == pytest.approx(closed, rel=0.03)
    # at a fixed order it is the Yule-Walker solution
    c1, _ = fit_ar(z, max_order=1)
    r = np.array([np.dot(z[: z.size - k] - z.mean(), z[k:] - z.mean()) for k in range(2)])
    assert c1 == pytest.approx(linalg.solve_toeplitz(r[:1], r[1:2]), rel=1e-3)


def test_calibrated_interval_covers_at_few_effective_samples():
    """A strongly correlated walk (AR(1) copula, phi = 0.96, ~20 effective samples): the
    calibrated jackknife-t covers about 95% where the Student t interval on the same
    batches under-covers. 120 seeds: the bounds are about 2 binomial sd wide."""
    from rtls_eval.models.coverage import draw

    a, b, n = 2.13, 0.1458, 936
    hits_cal = hits_t = 0
    root = np.random.default_rng(11)
    trials = 120
    t4 = stats.t.ppf(0.975, 4)
    for _ in range(trials):
        rng = np.random.default_rng(root.integers(2**63))
        x = draw(a, b, 1, n, correlated=True, rng=rng)
        ci = bootstrap_gamma(x, n_resamples=199, rng=rng)
        assert ci.interval == "calibrated jackknife-t" and ci.n_blocks == 5
        hits_cal += ci.shape[0] <= a <= ci.shape[1]
        full, se, _ = bs._jackknife(bs._batch_sums(x, np.log(x), 5))
        lo, hi = np.exp(full[0] - t4 * se[0]), np.exp(full[0] + t4 * se[0])
        hits_t += lo <= a <= hi
    assert hits_cal / trials >= 0.91
    assert hits_t < hits_cal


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
    assert blk.blocks == "time" and blk.interval == "calibrated jackknife-t"
    assert blk.ar_order >= 1
    assert (blk.shape[1] - blk.shape[0]) > 3 * (iid.shape[1] - iid.shape[0])
    tau = integrated_autocorrelation_time(x)
    assert 30 < tau < 150  # AR(1) with phi = 0.98 on the normal scale: ~ (1+phi)/(1-phi)
    # what the iid interval saw (independent values) against the data's n_eff, which
    # both report alike
    assert iid.n_eff_interval == pytest.approx(n, rel=0.25)
    assert blk.n_eff < n / 10 and iid.n_eff == pytest.approx(blk.n_eff)
    assert blk.n_eff == pytest.approx(n / ((1 + phi) / (1 - phi)), rel=0.3)


def test_long_series_gets_student_t_batches():
    """Far more effective samples than CALIBRATE_MAX_NEFF: no simulation, batches of at
    least T_BATCH_TAUS autocorrelation times, Student t with K - 1 degrees of freedom."""
    rng = np.random.default_rng(3)
    n = 400_000
    phi = 0.5
    z = signal.lfilter([1], [1, -phi], rng.standard_normal(n) * np.sqrt(1 - phi**2))
    x = stats.gamma.ppf(special.ndtr(z), 2.2, scale=0.088)
    ci = bootstrap_gamma(x, n_resamples=300, rng=0)
    assert ci.interval == "jackknife-t" and ci.n_resamples == 0
    assert 5 <= ci.n_blocks <= 30 and ci.block_len >= bs.T_BATCH_TAUS * ci.tau_int
    full, se, _ = bs._jackknife(bs._batch_sums(x, np.log(x), ci.n_blocks))
    t = stats.t.ppf(0.975, ci.n_blocks - 1)
    assert ci.shape == pytest.approx((math.exp(full[0] - t * se[0]),
                                      math.exp(full[0] + t * se[0])), rel=1e-12)
    g = fit_gamma(x)
    assert ci.shape[0] < g.shape < ci.shape[1]


def test_bad_input():
    with pytest.raises(FitError):
        bootstrap_gamma(np.array([0.1]))
    with pytest.raises(FitError, match="2 blocks"):
        bootstrap_gamma(np.array([0.1, 0.2]), blocks=np.array([1, 1]))
    with pytest.raises(FitError, match="method"):
        bootstrap_gamma(np.array([0.1, 0.2]), method="jackknife")
    assert fit_gamma(np.array([0.1, 0.2])).n == 2


def test_time_series_edge_cases_are_named():
    from rtls_eval.models.coverage import draw

    x = draw(2.13, 0.1458, 1, 936, correlated=True, rng=np.random.default_rng(5))
    # too few simulated series for a 95% interval: Student t, labelled as uncalibrated
    ci = bootstrap_gamma(x, n_resamples=20, rng=0)
    assert ci.interval == "jackknife-t (uncalibrated)" and ci.n_resamples == 0
    cal = bootstrap_gamma(x, n_resamples=199, rng=0)
    assert (cal.shape[1] - cal.shape[0]) > (ci.shape[1] - ci.shape[0])
    with pytest.raises(FitError, match="at least 10 values"):
        bootstrap_gamma(x[:8])
    with pytest.raises(FitError, match="no spread"):
        bootstrap_gamma(np.full(100, 0.3))


def test_tau_int_is_robust_to_a_handful_of_outliers():
    """An AR(1) series with tau ~ 39 samples: ten gross errors (0.07 %) collapse the raw
    autocorrelation time, not the normal-scores one."""
    from rtls_eval.models.bootstrap import integrated_autocorrelation_time

    rng = np.random.default_rng(4)
    n, phi = 15_000, 0.95
    z = np.empty(n)
    z[0] = rng.normal()
    e = rng.normal(0, np.sqrt(1 - phi**2), n)
    for i in range(1, n):
        z[i] = phi * z[i - 1] + e[i]
    x = np.exp(0.3 * z) * 0.1  # positive errors with a copula latent of tau (1+phi)/(1-phi)
    clean_raw = integrated_autocorrelation_time(x, scores=False)
    clean = integrated_autocorrelation_time(x)
    y = x.copy()
    y[rng.choice(n, 10, replace=False)] = rng.uniform(1.5, 3.9, 10)
    assert clean == pytest.approx((1 + phi) / (1 - phi), rel=0.25)
    assert integrated_autocorrelation_time(y) == pytest.approx(clean, rel=0.05)
    assert integrated_autocorrelation_time(y, scores=False) < 0.5 * clean_raw


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("distinct", [0.0, bs.HASHED_RANKS_MAX_DISTINCT, 1.0])
@pytest.mark.parametrize("chunk", [7, bs._RANK_CHUNK])
def test_average_ranks_equal_scipy_rankdata(seed, distinct, chunk, monkeypatch):
    """The ranks equal scipy's rankdata ("average") bit for bit, and the normal scores
    ndtri of them over n + 1, by either way of placing them (an argsort, or a hash table
    of the distinct values: the share of distinct values that picks the hash table is set
    to 0, the default and 1), a chunk at a time: continuous values, millimetre-quantised
    ones full of ties, both signs of zero, one value, all equal, empty; with the caller's
    sorted copy or without."""
    monkeypatch.setattr(bs, "HASHED_RANKS_MAX_DISTINCT", distinct)
    monkeypatch.setattr(bs, "_RANK_CHUNK", chunk)
    rng = np.random.default_rng(seed)
    signed_zeros = np.where(rng.random(300) < 0.5, -0.0, 0.0)
    signed_zeros[rng.choice(300, 40, replace=False)] = rng.integers(1, 5, 40)
    for x in (rng.gamma(2.0, 0.05, 1000), np.round(rng.gamma(2.0, 0.05, 5000), 3),
              rng.integers(0, 4, 777).astype(float), signed_zeros, np.array([0.3]),
              np.full(9, 2.0), np.empty(0)):
        ranks = stats.rankdata(x)
        scores = special.ndtri(ranks / (x.size + 1))
        for sorted_x in (None, np.sort(x)):
            assert np.array_equal(bs.average_ranks(x, sorted_x), ranks)
            assert np.array_equal(bs.normal_scores(x, sorted_x), scores, equal_nan=True)


def test_ranks_take_the_hash_table_only_with_few_distinct_finite_values(monkeypatch):
    """The hash table places the ranks when at most HASHED_RANKS_MAX_DISTINCT of the values
    are distinct and none is NaN; otherwise the argsort does (observed by counting argsort
    calls); both give scipy's ranks (of the values that are not NaN: NaNs rank last)."""
    real = np.argsort
    rng = np.random.default_rng(3)
    few = np.round(rng.gamma(2.0, 0.05, 4000), 2)  # ~60 distinct values
    many = rng.gamma(2.0, 0.05, 4000)
    with_inf, with_nan = few.copy(), few.copy()
    with_inf[7] = np.inf
    with_nan[[7, 9]] = np.nan
    for x, argsorts in ((few, 0), (many, 1), (with_inf, 0), (with_nan, 1)):
        ok = ~np.isnan(x)
        expected = stats.rankdata(x[ok])
        calls: list[int] = []
        with monkeypatch.context() as m:
            m.setattr(np, "argsort", lambda *a, c=calls, **k: c.append(1) or real(*a, **k))
            got = bs.average_ranks(x)
        assert np.array_equal(got[ok], expected)
        assert len(calls) == argsorts


@pytest.mark.parametrize("k", [1, 3, 4, 5, 9, 20])
def test_segment_autocovariances_are_summed_as_one_transform_would(k):
    """The segments' autocovariances, transformed a few at a time, add up bit for bit to
    the sum over one transform of all segments (numpy's sum along the first axis), so the
    integrated autocorrelation time of a long series is what that sum gives."""
    from rtls_eval.models import bootstrap

    rng = np.random.default_rng(k)
    rows = rng.normal(size=(k, 512)) * 10.0 ** rng.uniform(-3, 3, (k, 1))
    want = bootstrap._autocov(rows, 512).sum(axis=0)
    assert np.array_equal(bootstrap._autocov_sum(rows, 512), want)
    # a series of 2k + 1 segments of 256 (longer than two segments: segmented)
    x = np.cumsum(rng.normal(size=(2 * k + 1) * 256 + 100)) * 0.01 + 5.0
    d = x - x.mean()
    m = d.size // 256
    acf = bootstrap._autocov(d[: m * 256].reshape(m, 256), 256).sum(axis=0)
    taus = 2.0 * np.cumsum(acf / acf[0]) - 1.0
    ok = np.flatnonzero(np.arange(256) >= 5.0 * taus)
    tau = max(float(taus[ok[0]]) if ok.size else float(taus[-1]), 1.0)
    assert integrated_autocorrelation_time(x, max_segment=256, scores=False) == tau > 1.0


@pytest.mark.parametrize("chunk", [1000, bs._INTERP_CHUNK])
def test_interp_grid_is_numpys_interp_bit_for_bit(chunk, monkeypatch):
    """interp_grid equals np.interp exactly: on the calibration's grid of log Gamma
    quantiles (infinite at the top end, and for a tiny shape at the bottom too, where
    numpy's NaN rule applies) for small and large shapes, at random values beyond both
    ends, at the grid points and their neighbours, at both ends exactly, in 2-D; on an
    uneven increasing grid (the guessed intervals are off and bisected); and by np.interp
    itself for fewer values than grid points or a NaN."""
    monkeypatch.setattr(bs, "_INTERP_CHUNK", chunk)
    rng = np.random.default_rng(11)
    grid = np.linspace(-9.0, 9.0, 8193)
    probe = np.concatenate([rng.standard_normal(30_000) * 4.0, grid,
                            np.nextafter(grid, np.inf), np.nextafter(grid, -np.inf),
                            [-9.0, 9.0, -np.inf, np.inf, 1e300, -1e300]])
    for shape in (0.02, 0.3, 2.0, 40.0):  # 0.02: -inf at the bottom end too
        with np.errstate(divide="ignore"):
            logq = np.log(special.gammaincinv(shape, special.ndtr(grid))) + math.log(0.07)
        assert np.isinf(logq[-1]) and (shape > 0.02 or np.isinf(logq[0]))
        with np.errstate(invalid="ignore"):
            want = np.interp(probe, grid, logq)
        assert np.array_equal(bs.interp_grid(probe, grid, logq), want, equal_nan=True)
        two_d = probe[: 2 * 10_000].reshape(2, 10_000)
        assert np.array_equal(bs.interp_grid(two_d, grid, logq), np.interp(two_d, grid, logq),
                              equal_nan=True)
    uneven = np.cumsum(rng.exponential(1.0, 500))
    fp = np.sin(uneven)
    x = rng.uniform(uneven[0] - 5, uneven[-1] + 5, 20_000)
    assert np.array_equal(bs.interp_grid(x, uneven, fp), np.interp(x, uneven, fp))
    few, with_nan = x[:100], x.copy()
    with_nan[3] = np.nan
    assert np.array_equal(bs.interp_grid(few, uneven, fp), np.interp(few, uneven, fp))
    assert np.array_equal(bs.interp_grid(with_nan, uneven, fp), np.interp(with_nan, uneven, fp),
                          equal_nan=True)


def test_iid_bootstrap_equals_scipys_percentile_bootstrap():
    """The iid interval (resample counts drawn as uniform draws per resample) against
    scipy.stats.bootstrap's percentile interval of the Gamma MLE on the same sample: the
    same distribution of resamples, so the ends agree to their Monte Carlo error."""
    x = np.random.default_rng(4).gamma(2.5, 0.05, 600)
    ours = bootstrap_gamma(x, method="iid", n_resamples=4000, rng=1)

    def shape(sample, axis=-1):
        return np.apply_along_axis(lambda s: fit_gamma(s, full=False).shape, axis, sample)

    ref = stats.bootstrap((x,), shape, n_resamples=4000, method="percentile",
                          random_state=2, vectorized=True).confidence_interval
    width = ref.high - ref.low
    assert abs(ours.shape[0] - ref.low) < 0.08 * width
    assert abs(ours.shape[1] - ref.high) < 0.08 * width


def test_n_eff_is_stable_across_series_and_outliers():
    """n_eff is n over the AR model's autocorrelation time of the normal scores: 20 AR(1)
    walks of one process (13,000 samples, phi = 0.96 on normal scores, true tau 49) agree
    within 1.5x and are near n / 49, and 10 outliers move it by less than 1.3x; the
    interval's own (batch) figure, kept as n_eff_interval, is the noisy one."""
    from rtls_eval.models.coverage import draw

    rng = np.random.default_rng(8)
    values, own = [], []
    for _ in range(20):
        x = draw(2.4, 0.05, 1, 13_000, correlated=True, rng=rng)
        ci = bootstrap_gamma(x, method="block", n_resamples=0)
        values.append(ci.n_eff)
        own.append(ci.n_eff_interval)
        assert ci.n_eff == pytest.approx(x.size / bs.ar_autocorrelation_time(x))
    assert max(values) / min(values) < 1.5
    assert 0.75 < np.median(values) / (13_000 / 49.0) < 1.33
    assert max(own) / min(own) > max(values) / min(values)  # the noisy one it replaces
    x = draw(2.4, 0.05, 1, 13_000, correlated=True, rng=rng)
    clean = bootstrap_gamma(x, method="block", n_resamples=0).n_eff
    dirty = x.copy()
    dirty[rng.choice(x.size, 10, replace=False)] = 5.0  # 5 m outliers
    moved = bootstrap_gamma(dirty, method="block", n_resamples=0).n_eff
    assert 1 / 1.3 < moved / clean < 1.3


def test_monte_carlo_error_matches_the_spread_between_seeds():
    """``mc_error`` (order-statistic standard errors of the ends over the width) against
    the spread of the ends over 24 seeds on one series: within the noise of 24 seeds
    (a factor 1.6 either way), for the calibrated jackknife-t and the percentile
    bootstrap (at 250 series not below it); Student t intervals draw nothing."""
    from rtls_eval.models.coverage import draw

    x = draw(2.13, 0.1458, 1, 936, correlated=True, rng=np.random.default_rng(5))
    y = np.random.default_rng(1).gamma(2.44, 0.0493, 2000)
    for values, method in ((x, "block"), (y, "iid")):
        cis = [bootstrap_gamma(values, method=method, n_resamples=1000, rng=s)
               for s in range(24)]
        for q in bs.QUANTITIES:
            ends = np.array([getattr(c, q) for c in cis])
            spread = float((ends.std(axis=0, ddof=1) / (ends[:, 1] - ends[:, 0]).mean()).max())
            said = float(np.mean([c.mc_error[q] for c in cis]))
            assert spread / 1.6 < said < spread * 1.6, (method, q, said, spread)
    # a few hundred series: not understated (the tails' few draws overstate it)
    cis = [bootstrap_gamma(x, n_resamples=250, rng=s) for s in range(16)]
    for q in bs.QUANTITIES:
        ends = np.array([getattr(c, q) for c in cis])
        spread = float((ends.std(axis=0, ddof=1) / (ends[:, 1] - ends[:, 0]).mean()).max())
        assert spread / 1.6 < float(np.mean([c.mc_error[q] for c in cis])) < 2.5 * spread
    t = bootstrap_gamma(x, n_resamples=20, rng=0)  # too few series: Student t
    assert t.mc_error is None and t.to_dict()["mc_error"] is None
    sorted_draws = np.sort(np.random.default_rng(0).standard_normal(100_000))
    # the binomial bracket against the asymptotic sd of a normal quantile
    assert bs.order_statistic_se(sorted_draws, 0.025) == pytest.approx(
        np.sqrt(0.025 * 0.975 / 1e5) / stats.norm.pdf(stats.norm.ppf(0.025)), rel=0.1)
