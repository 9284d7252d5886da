"""Confidence intervals for Gamma fits of autocorrelated errors, on sufficient statistics.

Samples of a person standing still at 50 Hz are strongly autocorrelated: an iid bootstrap
then gives intervals far too narrow. The default ("block") method works on *blocks* and on
the log scale of alpha, beta and the 90% / 99.9% model quantiles:

- GT points (static configurations): each point is its own session, so the points are
  independent blocks. The delete-one-point jackknife gives a standard error and the interval
  is ``exp(log theta +- t_{K-1} se)`` (Student t with K - 1 degrees of freedom for K points).
  Only the points' sufficient statistics ``(n, sum x, sum log x)`` are needed (mergeable
  across files and Dask partitions).
- A time series (mobile configurations): K = 5 consecutive batches give a delete-one-batch
  jackknife t statistic (a fixed-b interval: valid for any dependence shorter than a batch).
  With few effective samples the batches are not independent and the statistic is not
  Student t, so its quantiles are *calibrated*: ``n_resamples`` series are simulated from a
  Gaussian copula fitted to the data (the Gamma fit's marginal; an AR(p) latent process,
  p <= 8 by AIC, on the normal scores of the ranks) and the interval is the bootstrap-t
  interval of those statistics. Above ``CALIBRATE_MAX_NEFF`` effective samples (or
  ``CALIBRATE_MAX_VALUES`` simulated values) the batches are long enough for Student t:
  K = n / (50 tau_int) batches, between 5 and 30.

Measured by :mod:`rtls_eval.models.coverage` at the paper's sample counts (AR(1) copula,
phi = 0.96 at 50 Hz), these cover the generating alpha and beta in 93-97% of campaigns,
including the mobile ones with only 20-50 effective samples, where a circular block
bootstrap covers 71-85% and a GT-point percentile bootstrap 90-91%.

The iid option ("iid") is the percentile bootstrap of single values, for comparison; above
``max_iid_groups`` values it resamples random groups of exchangeable values instead (for iid
data the group sums are iid, so the bootstrap distribution is the iid one to within O(1/K)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import FitError
from rtls_eval.models.gamma import censored_gamma_mle, gamma_shape_mle_vec
from rtls_eval.schema import Progress

#: Batches of a time series in the calibrated interval.
TIME_BATCHES = 5
#: Largest AR order of the calibration's latent process.
AR_MAX_ORDER = 8
#: Above this many effective samples (n / tau_int), Student t quantiles (no calibration).
CALIBRATE_MAX_NEFF = 2000.0
#: Above this many simulated values (n x n_resamples), Student t quantiles.
CALIBRATE_MAX_VALUES = 2 * 10**8
#: Batches of at least this many tau_int when the quantiles are Student t.
T_BATCH_TAUS = 50.0
#: Values simulated at once (memory: 8 bytes x 3 per value).
_SIM_CHUNK_VALUES = 4 * 10**6


@dataclass(frozen=True)
class BootstrapCI:
    """Confidence intervals of a Gamma fit.

    Attributes
    ----------
    method
        "block" or "iid".
    blocks
        What a block is: "point", "time", or "sample" (iid).
    n_blocks
        Number of blocks (GT points, time batches, or resampled groups).
    block_len
        Mean samples per block.
    n_resamples
        Resamples (iid) or simulated series (calibrated) drawn; 0 for a Student t interval.
    level
        Confidence level (e.g. 0.95).
    shape, scale
        (low, high) intervals of alpha and beta [unit].
    q90, q999
        (low, high) intervals of the model's 90% and 99.9% quantiles [unit].
    n_eff
        Effective sample size, stable: ``n`` over the autocorrelation time of an AR model
        of the values' normal scores (:func:`ar_autocorrelation_time`: robust to outliers,
        a few per cent between series of one process) for a time series and iid values;
        for independent blocks (GT points) the blocks' own, ``n_eff_interval``, which
        carries the between-point variance a series' autocorrelation does not see.
        ``aic_eff`` and the † flags use it.
    n_eff_interval
        var(x) / (the interval method's variance of the mean): with a handful of batches a
        noisy number (kept to show what the interval saw).
    tau_int
        Integrated autocorrelation time of the series [samples] (1 for iid data; NaN when
        only block statistics were available).
    interval
        "percentile" (iid bootstrap), "jackknife-t" (independent blocks, or batches long
        against tau_int: Student t with n_blocks - 1 degrees of freedom), "calibrated
        jackknife-t" (quantiles of the batch jackknife t statistic simulated from a fitted
        Gaussian-copula AR model) or "jackknife-t (uncalibrated)" (few effective samples,
        but fewer than 2 / (1 - level) simulated series were asked for, or more than
        ``CALIBRATE_MAX_VALUES`` values would be simulated: Student t, which under-covers).
    ar_order
        AR order of the calibration's latent process (0 when not calibrated).
    mc_error
        Monte Carlo error of a simulated interval (the calibrated jackknife-t and the
        percentile bootstrap; None for the others, which draw nothing): per quantity
        (``shape``, ``scale``, ``q90``, ``q999``) the larger of its two ends' Monte Carlo
        standard errors as a fraction of the interval's width
        (:func:`order_statistic_se`). It falls as ``1 / sqrt(n_resamples)``, about 0.03
        at 1000 series for five time batches, whatever the sample size.
    """

    method: str
    blocks: str
    n_blocks: int
    block_len: float
    n_resamples: int
    level: float
    shape: tuple[float, float]
    scale: tuple[float, float]
    q90: tuple[float, float]
    q999: tuple[float, float]
    n_eff: float
    tau_int: float
    interval: str = "percentile"
    ar_order: int = 0
    n_eff_interval: float = math.nan
    mc_error: dict[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


#: The quantities of an interval, in the order of the (..., 4) parameter arrays.
QUANTITIES: tuple[str, ...] = ("shape", "scale", "q90", "q999")

#: Monte Carlo error of a simulated interval above which a run says so, as a fraction of
#: the interval's width (:attr:`BootstrapCI.mc_error`).
MC_ERROR_NOTE = 0.01


def order_statistic_se(sorted_draws: np.ndarray, p: float) -> float:
    """Monte Carlo standard error of the ``p`` quantile of ``sorted_draws`` as an order
    statistic estimates it: half the distance between the order statistics one binomial
    standard deviation, ``sqrt(m p (1 - p))`` ranks, either side of rank ``m p``
    (interpolated; distribution-free). With a few draws in the tail (a few hundred series
    for a 95% interval) it overstates the error of a heavy-tailed pivot by up to about 2x;
    from 1000 series on it agrees with the spread between seeds."""
    m = sorted_draws.size
    c = math.sqrt(m * p * (1.0 - p))
    # 1-based ranks m p -/+ c, interpolated between the order statistics
    lo, hi = np.interp([m * p - c - 1.0, m * p + c - 1.0], np.arange(m), sorted_draws)
    return float(hi - lo) / 2.0


def _mc_errors(low_se: np.ndarray, high_se: np.ndarray, ends: list[tuple[float, float]]
               ) -> dict[str, float]:
    """Per quantity the larger end's Monte Carlo standard error over the interval width."""
    out = {}
    for j, name in enumerate(QUANTITIES):
        width = ends[j][1] - ends[j][0]
        worst = max(float(low_se[j]), float(high_se[j]))
        out[name] = worst / width if width > 0 else math.inf
    return out


def _autocov(d: np.ndarray, lags: int) -> np.ndarray:
    """Sums ``sum_t d_t d_{t+k}`` for k < ``lags`` along the last axis of centred ``d``
    (an FFT, zero-padded so that nothing wraps around)."""
    size = scipy.fft.next_fast_len(2 * d.shape[-1], real=True)
    f = scipy.fft.rfft(d, n=size, axis=-1, workers=-1)
    return scipy.fft.irfft(f * np.conj(f), n=size, axis=-1, workers=-1)[..., :lags]


#: Segments whose transforms :func:`_autocov_sum` computes at once: 17 MB per segment of
#: 2^18 values (its padded spectrum, the spectrum's conjugate and product, and the inverse
#: transform); four are as fast as eight, with half the memory (69 against 137 MB).
_ACF_CHUNK_ROWS = 4


def _autocov_sum(rows: np.ndarray, lags: int) -> np.ndarray:
    """``_autocov(rows, lags).sum(axis=0)``, the same sum row after row, with the
    transforms of :data:`_ACF_CHUNK_ROWS` rows at a time: a 10^7-sample series' padded
    spectra and their products would be about 0.5 GB at once."""
    acc: np.ndarray | None = None
    for s in range(0, rows.shape[0], _ACF_CHUNK_ROWS):
        for r in _autocov(rows[s:s + _ACF_CHUNK_ROWS], lags):
            if acc is None:
                acc = r.copy()
            else:
                acc += r
    assert acc is not None
    return acc


#: Largest share of distinct values for which :func:`average_ranks` finds each value's rank
#: in a hash table of the distinct values; above it, from an argsort. A millimetre-quantised
#: UWB series has about one distinct value in six (0.26 against 0.49 s at 4.85 x 10^6).
HASHED_RANKS_MAX_DISTINCT = 0.25

#: Values placed at once by :func:`average_ranks` (8 MB temporaries).
_RANK_CHUNK = 1 << 20


def average_ranks(x: np.ndarray, sorted_x: np.ndarray | None = None) -> np.ndarray:
    """1-based ranks of ``x``, tied values sharing their mean rank: exactly
    ``scipy.stats.rankdata(x)`` (method "average").

    ``sorted_x``: ``x`` sorted ascending, when the caller has it (it is not checked).
    """
    return _rank_map(x, sorted_x, None)


def normal_scores(x: np.ndarray, sorted_x: np.ndarray | None = None) -> np.ndarray:
    """``Phi^-1(rank / (n + 1))`` of each value (ties: their mean rank): the series' Gaussian
    copula scores, bounded whatever the outliers. ``sorted_x``: as in
    :func:`average_ranks`."""
    n1 = np.asarray(x).size + 1.0

    def score(r: np.ndarray) -> np.ndarray:
        r /= n1
        return np.asarray(scipy.special.ndtri(r, out=r))

    return _rank_map(x, sorted_x, score)


def _rank_map(x: np.ndarray, sorted_x: np.ndarray | None,
              f: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
    """``f`` (in place; None: the identity) of the average ranks of ``x``, computed once per
    distinct value and placed at each of its samples.

    The tie runs come from the sorted values. With few distinct values (at most
    :data:`HASHED_RANKS_MAX_DISTINCT` of them, no NaN) each sample finds its value in a
    hash table of the distinct ones; otherwise an argsort (unstable: the order within ties
    does not matter) places the runs. Elementwise ``f`` gives the same bits either way.
    """
    a = np.asarray(x, dtype="float64").ravel()
    n = a.size
    s = np.sort(a) if sorted_x is None else np.asarray(sorted_x, dtype="float64").ravel()
    new = np.empty(n, dtype=bool)
    if n:
        new[0] = True
        np.not_equal(s[1:], s[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], n)
    values = (starts + ends + 1) / 2.0  # the mean rank of each run
    if f is not None:
        values = f(values)
    out = np.empty(n)
    if n and starts.size <= HASHED_RANKS_MAX_DISTINCT * n and not np.isnan(s[-1]):
        index = pd.Index(s[starts])  # distinct (NaNs, sorted last, are each a run)
        for c in range(0, n, _RANK_CHUNK):
            np.take(values, index.get_indexer(a[c:c + _RANK_CHUNK]), out=out[c:c + _RANK_CHUNK])
        return out
    order = np.argsort(a)
    if starts.size == n:  # no ties
        out[order] = values
        return out
    run = np.empty(0, dtype=np.intp)
    for c in range(0, n, _RANK_CHUNK):  # the run of each sorted position, a chunk at a time
        run = np.cumsum(new[c:c + _RANK_CHUNK], dtype=np.intp) + (run[-1] if run.size else -1)
        out[order[c:c + _RANK_CHUNK]] = values[run]
    return out


def integrated_autocorrelation_time(x: np.ndarray, c: float = 5.0,
                                    max_segment: int = 2**18, *,
                                    scores: bool = True,
                                    sorted_x: np.ndarray | None = None) -> float:
    """Integrated autocorrelation time with Sokal's automatic window [samples].

    ``tau = 1 + 2 sum_{k=1}^{M} rho_k`` with the smallest window ``M >= c tau(M)``;
    computed with an FFT. Series longer than ``2 * max_segment`` are cut into consecutive
    segments whose autocovariances are averaged (lags up to ``max_segment``).

    With ``scores`` (the default) the autocorrelation is that of the values' normal scores
    (:func:`normal_scores`, a rank transform): a handful of gross errors, whose squares
    dominate the raw autocovariance, cannot collapse tau (and with it n_eff and the
    interval method); for a Gaussian copula series it is the latent's tau. ``sorted_x``:
    ``x`` sorted ascending, when the caller has it (spares the ranks' sort).
    """
    n = x.size
    if n < 4:
        return 1.0
    if scores:
        d = normal_scores(x, sorted_x)  # a new array: centred in place
        d -= d.mean()
    else:
        d = x - x.mean()
    # Long series: average the autocovariance of consecutive segments (lags < segment).
    seg = n if n <= 2 * max_segment else max_segment
    k = n // seg
    acf = _autocov_sum(d[: k * seg].reshape(k, seg), seg)
    if acf[0] <= 0:
        return 1.0
    rho = acf / acf[0]
    n = seg
    taus = 2.0 * np.cumsum(rho) - 1.0
    m = np.arange(n)
    ok = np.flatnonzero(m >= c * taus)
    tau = float(taus[ok[0]]) if ok.size else float(taus[-1])
    return max(tau, 1.0)


def bootstrap_gamma(
    x: Any,
    *,
    blocks: np.ndarray | None = None,
    block_kind: str = "point",
    method: str = "block",
    n_resamples: int = 1000,
    level: float = 0.95,
    rng: np.random.Generator | int | None = 0,
    chunk: int = 100,
    progress: Progress | None = None,
    label: str = "bootstrap",
    max_iid_groups: int = 4096,
) -> BootstrapCI:
    """Intervals of the Gamma MLE and of its 90% / 99.9% quantiles (see the module notes).

    Parameters
    ----------
    x
        Positive values in time order [unit].
    blocks
        Block label of each value (e.g. GT point codes): independent blocks, jackknife-t.
        None with ``method="block"``: a time series, calibrated batch jackknife-t.
    block_kind
        Description stored in the result ("point", ...).
    method
        "block" (default) or "iid" (percentile bootstrap of single values).
    n_resamples
        Resamples (iid) or simulated series (calibration) [count].
    level
        Confidence level of the intervals.
    rng
        Generator or seed.
    chunk
        Resamples drawn at once by the iid bootstrap (memory: chunk x groups counts).
    progress, label
        :data:`rtls_eval.schema.Progress`, called as ``progress(label, done, total)`` as
        resamples or simulated series are made.
    max_iid_groups
        Above this many values the iid bootstrap resamples random groups.

    Raises
    ------
    FitError
        Fewer than 2 blocks, or invalid values.
    """
    a = np.asarray(x, dtype="float64").ravel()
    if a.size < 2 or not np.all(np.isfinite(a)) or np.min(a) <= 0:
        raise FitError("bootstrap needs at least 2 positive, finite values")
    if a.max() == a.min():
        raise FitError("the values have no spread: no interval")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    la = np.log(a)
    tau = integrated_autocorrelation_time(a)
    if method == "iid":
        if a.size > max_iid_groups:
            # Random groups of exchangeable samples: for iid data their sums are iid, so
            # resampling groups has the iid bootstrap's distribution to within O(1/K).
            codes = gen.permutation(a.size) % max_iid_groups
            kind = f"sample (random groups of {a.size / max_iid_groups:.0f})"
        else:
            codes = np.arange(a.size)
            kind = "sample"
    elif method == "block":
        if blocks is None:
            return with_stable_n_eff(time_series_interval(
                a, la, tau=tau, n_resamples=n_resamples, level=level, rng=gen,
                progress=progress, label=label), a)
        bl = np.asarray(blocks)
        if bl.dtype.kind in "iu" and bl.size and bl.min() >= 0:
            used = np.flatnonzero(np.bincount(bl))  # relabel to 0..K-1
            codes = np.searchsorted(used, bl)
        else:
            codes = np.unique(bl, return_inverse=True)[1].ravel()
        kind = block_kind
    else:
        raise FitError(f"unknown bootstrap method {method!r}; allowed: block, iid")
    k = int(codes.max()) + 1
    if k < 2:
        raise FitError("bootstrap needs at least 2 blocks")
    stats = np.stack([np.bincount(codes, minlength=k).astype("float64"),
                      np.bincount(codes, a, minlength=k),
                      np.bincount(codes, la, minlength=k)], axis=1)  # (K, 3)
    var = float(np.var(a, ddof=1))
    if method == "block":
        return with_stable_n_eff(jackknife_blocks(stats, a.size, var, kind=kind, level=level,
                                                  tau=tau), a)
    return with_stable_n_eff(bootstrap_blocks(stats, a.size, var, method=method, kind=kind,
                                              n_resamples=n_resamples, level=level, rng=gen,
                                              tau=tau, chunk=chunk, progress=progress,
                                              label=label), a)


def _log_params(n: np.ndarray, sx: np.ndarray, sl: np.ndarray) -> np.ndarray:
    """log alpha, log beta, log q90, log q999 of the Gamma MLE of each set of sums (..., 4).

    NaN where the sums have no spread (log mean - mean log <= 0)."""
    mean = sx / n
    s = np.log(mean) - sl / n
    good = s > 0
    shape = gamma_shape_mle_vec(np.where(good, s, 1.0))
    scale = mean / shape
    out = np.stack([np.log(shape), np.log(scale),
                    np.log(scipy.special.gammaincinv(shape, 0.9) * scale),
                    np.log(scipy.special.gammaincinv(shape, 0.999) * scale)], axis=-1)
    out[~good] = np.nan
    return out


def _jackknife(stats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Delete-one-block jackknife of :func:`_log_params` from (..., K, 3) block sums.

    Returns the full-sample estimates (..., 4), their jackknife standard errors (..., 4)
    and the jackknife variance of the mean (...)."""
    k = stats.shape[-2]
    tot = stats.sum(axis=-2)
    full = _log_params(tot[..., 0], tot[..., 1], tot[..., 2])
    rest = tot[..., None, :] - stats
    loo = _log_params(rest[..., 0], rest[..., 1], rest[..., 2])  # (..., K, 4)
    se = np.sqrt((k - 1) / k * ((loo - loo.mean(axis=-2, keepdims=True)) ** 2).sum(axis=-2))
    m = rest[..., 1] / rest[..., 0]
    var_mean = (k - 1) / k * ((m - m.mean(axis=-1, keepdims=True)) ** 2).sum(axis=-1)
    return full, se, var_mean


def _make_ci(full: np.ndarray, se: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, n: int,
             var: float, var_mean: float, method: str, kind: str, k: int, resamples: int,
             level: float, tau: float, interval: str, ar_order: int = 0) -> BootstrapCI:
    """BootstrapCI from log-scale estimates, standard errors and pivot quantiles:
    ``exp(theta - hi se), exp(theta - lo se)``."""
    if not (np.all(np.isfinite(full)) and np.all(np.isfinite(se))):
        raise FitError("the blocks have no spread: no interval")
    ends = [(float(np.exp(full[j] - hi[j] * se[j])), float(np.exp(full[j] - lo[j] * se[j])))
            for j in range(4)]
    own = float(var / var_mean) if var_mean > 0 else math.inf
    return BootstrapCI(method=method, blocks=kind, n_blocks=k, block_len=n / k,
                       n_resamples=resamples, level=level, shape=ends[0], scale=ends[1],
                       q90=ends[2], q999=ends[3], n_eff=own, tau_int=tau,
                       interval=interval, ar_order=ar_order, n_eff_interval=own)


def ar_autocorrelation_time(x: np.ndarray, sorted_x: np.ndarray | None = None) -> float:
    """The integrated autocorrelation time of the AR(p) model of the values' normal scores
    (order by AIC, :func:`fit_ar`): ``S(0) / var = 1 / ((var(z) / var(e)) (1 - sum
    phi)^2)`` [samples]. A parametric estimate: on a 13,000-sample AR(1) walk it varies by
    about 6 % between series, where the windowed sum of :func:`integrated_autocorrelation_time`
    varies by 30 %; like it, it is robust to a handful of outliers (ranks)."""
    if x.size < 20:
        return 1.0
    z = normal_scores(x, sorted_x)
    phi, ratio = fit_ar(z)
    denominator = ratio * (1.0 - float(phi.sum())) ** 2
    return float(max(1.0 / denominator, 1.0)) if denominator > 0 else math.inf


def with_stable_n_eff(ci: BootstrapCI, x: np.ndarray) -> BootstrapCI:
    """``ci`` with the stable ``n_eff`` of a series or iid values: ``n`` over
    :func:`ar_autocorrelation_time` (GT-point blocks keep their own, which carries the
    between-point variance)."""
    if ci.blocks == "point":
        return ci
    return replace(ci, n_eff=float(x.size / ar_autocorrelation_time(x)))


def _student_t(k: int, level: float) -> np.ndarray:
    """The jackknife-t pivot's upper quantile for the 4 quantities: Student t, k - 1 dof."""
    return np.full(4, float(scipy.special.stdtrit(k - 1, 0.5 + level / 2)))


def jackknife_blocks(stats: np.ndarray, n: int, var: float, *, kind: str = "point",
                     level: float = 0.95, tau: float = math.nan) -> BootstrapCI:
    """Jackknife-t intervals from independent blocks' sufficient statistics.

    Parameters
    ----------
    stats
        (K, 3) array of (count, sum x, sum log x) per block, e.g. per GT point [-, unit,
        log unit].
    n, var
        The sample's size and variance [unit^2] (for ``n_eff``).
    kind
        What a block is ("point").
    level
        Confidence level.
    tau
        The series' integrated autocorrelation time, if known [samples].
    """
    st = np.asarray(stats, dtype="float64")
    k = st.shape[0]
    if k < 2:
        raise FitError("bootstrap needs at least 2 blocks")
    full, se, var_mean = _jackknife(st)
    q = _student_t(k, level)
    return _make_ci(full, se, -q, q, n=n, var=var, var_mean=float(var_mean), method="block",
                    kind=kind, k=k, resamples=0, level=level, tau=tau, interval="jackknife-t")


def censored_jackknife(x: Any, threshold: float, *, blocks: np.ndarray | None = None,
                       block_kind: str = "point", level: float = 0.95,
                       tau: float | None = None) -> BootstrapCI:
    """Jackknife-t intervals of the left-censored Gamma MLE (the small-values policy
    ``censor``): values below ``threshold`` [unit] are known only to lie below it.

    The blocks are the given ones (GT points: independent) or, without, consecutive time
    batches of the series (``n / (50 tau_int)`` of them, between 5 and 30, as the
    uncalibrated batch interval of :func:`time_series_interval`). Each block keeps the
    censored likelihood's sufficient statistics (observed count, sum, sum of logs, and the
    censored count), so a delete-one-block refit needs no values; the interval is
    ``exp(log theta +- t_{K-1} se)`` on the log scale of alpha, beta, q90 and q999.

    Parameters
    ----------
    x
        Non-negative values in time order [unit].
    threshold
        The censoring threshold [unit].
    blocks
        Block label of each value, or None (time batches).
    block_kind
        What a block is ("point").
    level
        Confidence level.
    tau
        The series' integrated autocorrelation time [samples]; estimated when None.

    Raises
    ------
    FitError
        Fewer than 2 blocks, too few values, or a block fit without spread.
    """
    a = np.asarray(x, dtype="float64").ravel()
    if a.size < 4 or not np.all(np.isfinite(a)) or float(a.min()) < 0:
        raise FitError("a censored interval needs at least 4 finite, non-negative values")
    c = float(threshold)
    tau = integrated_autocorrelation_time(a) if tau is None else tau
    if blocks is None:
        k = int(np.clip(a.size // (T_BATCH_TAUS * max(tau, 1.0)), TIME_BATCHES, 30))
        if a.size < 2 * k:
            raise FitError(f"a time-series interval needs at least {2 * k} values, got "
                           f"{a.size}")
        codes = (np.arange(a.size) * k) // a.size
        kind = "time"
    else:
        codes = np.unique(np.asarray(blocks), return_inverse=True)[1].ravel()
        k = int(codes.max()) + 1
        kind = block_kind
    if k < 2:
        raise FitError("bootstrap needs at least 2 blocks")
    obs = a >= c
    with np.errstate(divide="ignore"):
        la = np.where(obs, np.log(np.where(obs, a, 1.0)), 0.0)
    st = np.stack([np.bincount(codes, obs.astype("float64"), minlength=k),
                   np.bincount(codes, np.where(obs, a, 0.0), minlength=k),
                   np.bincount(codes, la, minlength=k),
                   np.bincount(codes, (~obs).astype("float64"), minlength=k)], axis=1)
    tot = st.sum(axis=0)
    mean, var = float(a.mean()), float(np.var(a, ddof=1))
    a0 = max(mean * mean / var, 0.05) if var > 0 else 1.0

    def log_params(sums: np.ndarray, start: tuple[float, float]) -> np.ndarray:
        if sums[0] < 2:
            return np.full(4, np.nan)
        res, _ = censored_gamma_mle(float(sums[0]), float(sums[1]), float(sums[2]),
                                    float(sums[3]), c, start=start)
        shape, scale = (float(v) for v in np.exp(res.x))
        return np.array([math.log(shape), math.log(scale),
                         math.log(float(scipy.special.gammaincinv(shape, 0.9)) * scale),
                         math.log(float(scipy.special.gammaincinv(shape, 0.999)) * scale)])

    full = log_params(tot, (a0, mean / a0))
    near = (math.exp(full[0]), math.exp(full[1]))  # each refit starts at the full fit
    loo = np.array([log_params(tot - st[j], near) for j in range(k)])
    se = np.sqrt((k - 1) / k * ((loo - loo.mean(axis=0)) ** 2).sum(axis=0))
    counts = np.bincount(codes, minlength=k).astype("float64")
    sums = np.bincount(codes, a, minlength=k)
    m = (sums.sum() - sums) / (a.size - counts)
    var_mean = float((k - 1) / k * ((m - m.mean()) ** 2).sum())
    q = _student_t(k, level)
    label = "jackknife-t (censored likelihood)"
    if blocks is None and a.size / tau < CALIBRATE_MAX_NEFF:
        label = "jackknife-t (censored likelihood, uncalibrated)"
    return _make_ci(full, se, -q, q, n=a.size, var=var, var_mean=var_mean, method="block",
                    kind=kind, k=k, resamples=0, level=level, tau=tau, interval=label)


def _batch_sums(a: np.ndarray, la: np.ndarray, k: int) -> np.ndarray:
    """(..., k, 3) sums of k consecutive, near-equal batches along the last axis."""
    n = a.shape[-1]
    edges = np.linspace(0, n, k + 1).astype(np.int64)[:-1]
    cnt = np.diff(np.append(edges, n)).astype("float64")
    sx = np.add.reduceat(a, edges, axis=-1)
    sl = np.add.reduceat(la, edges, axis=-1)
    return np.stack([np.broadcast_to(cnt, sx.shape), sx, sl], axis=-1)


def fit_ar(z: np.ndarray, max_order: int = AR_MAX_ORDER) -> tuple[np.ndarray, float]:
    """Yule-Walker AR(p) fit with the order chosen by AIC (Levinson-Durbin).

    Returns the coefficients ``phi_1..phi_p`` of ``z_t = sum phi_i z_{t-i} + e_t`` and the
    ratio var(z) / var(e) of the fitted model."""
    n = z.size
    r = _autocov(z - z.mean(), max_order + 1) / n
    if r[0] <= 0:
        return np.zeros(0), 1.0
    best = (n * math.log(r[0]), np.zeros(0), r[0])
    a = np.zeros(0)
    e = r[0]
    for k in range(1, min(max_order, n // 10) + 1):
        lam = (r[k] - a @ r[k - 1:0:-1]) / e if k > 1 else r[1] / e
        a = np.append(a - lam * a[::-1], lam)
        e *= 1.0 - lam * lam
        if e <= 0:
            break
        aic = n * math.log(e) + 2 * k
        if aic < best[0]:
            best = (aic, a.copy(), e)
    return best[1], float(r[0] / best[2])


def time_series_interval(a: np.ndarray, la: np.ndarray | None = None, *,
                         tau: float | None = None, n_resamples: int = 1000,
                         level: float = 0.95, rng: np.random.Generator | int | None = 0,
                         progress: Progress | None = None, label: str = "bootstrap"
                         ) -> BootstrapCI:
    """Batch jackknife-t intervals of a time series, calibrated when it has few
    effective samples (see the module notes).

    Parameters
    ----------
    a
        Positive values in time order [unit].
    la
        ``log(a)``, if already computed.
    tau
        Integrated autocorrelation time [samples]; estimated when None.
    n_resamples
        Simulated series for the calibration [count].
    level
        Confidence level.
    rng
        Generator or seed.
    progress, label
        Called as ``progress(label, done, total)`` as series are simulated.
    """
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    la = np.log(a) if la is None else la
    n = a.size
    tau = integrated_autocorrelation_time(a) if tau is None else tau
    var = float(np.var(a, ddof=1))
    calibrate = (n / tau < CALIBRATE_MAX_NEFF and n * n_resamples <= CALIBRATE_MAX_VALUES
                 and n_resamples >= math.ceil(2 / (1 - level)))
    k = TIME_BATCHES if calibrate else int(np.clip(n // (T_BATCH_TAUS * tau), TIME_BATCHES, 30))
    if n < 2 * k:
        raise FitError(f"a time-series interval needs at least {2 * k} values, got {n}")
    full, se, var_mean = _jackknife(_batch_sums(a, la, k))
    if not calibrate:
        q = _student_t(k, level)
        # few effective samples but too few (or too costly) simulated series: say so
        label = ("jackknife-t" if n / tau >= CALIBRATE_MAX_NEFF
                 else "jackknife-t (uncalibrated)")
        return _make_ci(full, se, -q, q, n=n, var=var, var_mean=float(var_mean),
                        method="block", kind="time", k=k, resamples=0, level=level, tau=tau,
                        interval=label)
    if not (np.all(np.isfinite(full)) and np.all(np.isfinite(se))):
        raise FitError("the batches have no spread: no interval")
    pv, coef = _simulate_pivots(a, full, k, n_resamples, gen, progress, label)
    lo, hi = np.empty(4), np.empty(4)
    lo_se, hi_se = np.empty(4), np.empty(4)
    tail = (1 - level) / 2
    for j in range(4):  # order statistics: the pivot quantiles' coverage is exact
        v = np.sort(pv[np.isfinite(pv[:, j]), j])  # (degenerate simulated series dropped)
        m = v.size
        if m < math.ceil(2 / (1 - level)):
            raise FitError("too few usable simulated series for the interval")
        k_lo = max(1, math.floor((m + 1) * tail))
        lo[j], hi[j] = v[k_lo - 1], v[m - k_lo]
        lo_se[j], hi_se[j] = order_statistic_se(v, tail), order_statistic_se(v, 1 - tail)
    ci = _make_ci(full, se, lo, hi, n=n, var=var, var_mean=float(var_mean),
                  method="block", kind="time", k=k, resamples=n_resamples, level=level,
                  tau=tau, interval="calibrated jackknife-t", ar_order=int(coef.size))
    ends = [ci.shape, ci.scale, ci.q90, ci.q999]
    # an end exp(theta - q se) moves by end * se * dq when the pivot quantile q does
    low_end_se = np.array([ends[j][0] * se[j] * hi_se[j] for j in range(4)])
    high_end_se = np.array([ends[j][1] * se[j] * lo_se[j] for j in range(4)])
    return replace(ci, mc_error=_mc_errors(low_end_se, high_end_se, ends))


#: Values interpolated at once by :func:`interp_grid` (its temporaries: 0.5 MB each).
_INTERP_CHUNK = 1 << 16


def interp_grid(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(x, xp, fp)`` bit for bit, for an evenly spaced grid ``xp`` (a
    ``linspace``), about five times faster: each value's interval comes from its distance
    to ``xp[0]`` (checked against the grid, and found by bisection where the guess is off)
    instead of a bisection of the whole grid.

    The interpolation is numpy's: its slopes ``(fp[j+1] - fp[j]) / (xp[j+1] - xp[j])``, the
    grid's values at its points and at the ends (``fp[0]`` below, ``fp[-1]`` from
    ``xp[-1]`` on), and its way around a NaN (the other end of the interval, then
    ``fp[j]`` of a flat one, as where ``fp`` is infinite). Fewer values than grid points,
    or a NaN among them: ``np.interp`` itself (which then does not precompute its slopes).
    """
    v_all = np.asarray(x, dtype="float64")
    m = xp.size
    if v_all.size < m or m < 3 or bool(np.isnan(v_all).any()):
        return np.interp(v_all, xp, fp)
    flat = v_all.ravel()
    out = np.empty(flat.size)
    with np.errstate(invalid="ignore"):  # inf - inf of infinite grid values: handled below
        slopes = (fp[1:] - fp[:-1]) / (xp[1:] - xp[:-1])
        per_step = (m - 1) / (xp[-1] - xp[0])
        for c in range(0, flat.size, _INTERP_CHUNK):
            v = flat[c:c + _INTERP_CHUNK]
            t = v - xp[0]
            t *= per_step
            np.clip(t, 0, m - 2, out=t)
            j = t.astype(np.intp)
            lo, hi = xp[j], xp[j + 1]
            inside = (v >= xp[0]) & (v < xp[-1])
            off = inside & ((v < lo) | (v >= hi))
            if off.any():  # xp[j] <= v < xp[j + 1], as numpy's search finds it
                j[off] = np.searchsorted(xp, v[off], side="right") - 1
                lo = xp[j]
            r = out[c:c + _INTERP_CHUNK]
            np.subtract(v, lo, out=r)
            r *= slopes[j]
            r += fp[j]
            at = v == lo
            if at.any():
                r[at] = fp[j[at]]
            nan = np.isnan(r)
            if nan.any():
                jn = j[nan]
                other = slopes[jn] * (v[nan] - xp[jn + 1]) + fp[jn + 1]
                flat_nan = np.isnan(other) & (fp[jn] == fp[jn + 1])
                other[flat_nan] = fp[jn[flat_nan]]
                r[nan] = other
            if not inside.all():
                r[v < xp[0]] = fp[0]
                r[v >= xp[-1]] = fp[-1]
    return out.reshape(v_all.shape)


def _simulate_pivots(a: np.ndarray, full: np.ndarray, k: int, m: int,
                     gen: np.random.Generator, progress: Progress | None, label: str
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Jackknife-t statistics ``(theta* - theta) / se*`` (m, 4) of ``m`` series simulated
    from the Gaussian copula fitted to ``a``, and the latent AR coefficients."""

    n = a.size
    z = normal_scores(a)
    coef, var_ratio = fit_ar(z)
    shape, scale = math.exp(full[0]), math.exp(full[1])
    # the fitted marginal's log quantile function on a normal-score grid (interpolated)
    grid = np.linspace(-9.0, 9.0, 8193)
    logq = np.log(scipy.special.gammaincinv(shape, scipy.special.ndtr(grid))) + math.log(scale)
    roots = np.abs(np.roots(np.r_[1.0, -coef])) if coef.size else np.zeros(1)
    rmax = min(float(roots.max()) if roots.size else 0.0, 1.0 - 1e-6)
    burn = int(min(10**5, math.ceil(math.log(1e-8) / math.log(rmax)))) if rmax > 0 else 0
    sd = math.sqrt(var_ratio)
    out = np.empty((m, 4))
    step = max(1, _SIM_CHUNK_VALUES // (n + burn))
    done = 0
    while done < m:
        b = min(step, m - done)
        e = gen.standard_normal((b, n + burn))
        lat = (scipy.signal.lfilter([1.0], np.r_[1.0, -coef], e, axis=1)[:, burn:]
               if coef.size else e)
        lx = interp_grid(lat / sd, grid, logq)
        st = _batch_sums(np.exp(lx), lx, k)
        f, s, _ = _jackknife(st)
        out[done:done + b] = (f - full) / s
        done += b
        if progress is not None:
            progress(label, done, m)
    return out, coef


def bootstrap_blocks(stats: np.ndarray, n: int, var: float, *, method: str = "iid",
                     kind: str = "sample", n_resamples: int = 1000, level: float = 0.95,
                     rng: np.random.Generator | int | None = 0, tau: float = math.nan,
                     chunk: int = 100, progress: Progress | None = None,
                     label: str = "bootstrap") -> BootstrapCI:
    """Percentile bootstrap of blocks from their sufficient statistics: ``stats`` is (K, 3)
    of (count, sum x, sum log x) per block; ``n`` and ``var`` are the sample's size and
    variance (for ``n_eff``). A resample is a multinomial count vector times ``stats``.
    Used for the iid interval (single values or random groups of them)."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    k = stats.shape[0]
    if k < 2:
        raise FitError("bootstrap needs at least 2 blocks")
    out = np.empty((n_resamples, 3))
    done = 0
    while done < n_resamples:
        b = min(chunk, n_resamples - done)
        # the multinomial(k, 1/k) counts of b resamples, as the counts of k uniform draws
        # each (the same distribution; numpy's multinomial draws k binomials in turn, about
        # ten times slower)
        index = np.int32 if b * k < 2**31 else np.int64
        draws = gen.integers(0, k, size=(b, k), dtype=index) + (
            np.arange(b, dtype=index)[:, None] * k)
        counts = np.bincount(draws.ravel(), minlength=b * k).reshape(b, k).astype("float64")
        out[done:done + b] = counts @ stats
        done += b
        if progress is not None:
            progress(label, done, n_resamples)
    nn, sx, sl = out.T
    lp = _log_params(nn, sx, sl)
    good = np.all(np.isfinite(lp), axis=1)
    alpha = (1 - level) / 2
    draws = np.exp(lp[good])
    lo, hi = np.percentile(draws, [alpha * 100, (1 - alpha) * 100], axis=0)
    ends = [(float(lo[j]), float(hi[j])) for j in range(4)]
    ordered = np.sort(draws, axis=0)
    mc = _mc_errors(np.array([order_statistic_se(ordered[:, j], alpha) for j in range(4)]),
                    np.array([order_statistic_se(ordered[:, j], 1 - alpha)
                              for j in range(4)]), ends)
    var_mean = float(np.var(sx / nn, ddof=1))
    own = float(var / var_mean) if var_mean > 0 else math.inf
    return BootstrapCI(method=method, blocks=kind, n_blocks=k, block_len=n / k,
                       n_resamples=int(good.sum()), level=level, shape=ends[0],
                       scale=ends[1], q90=ends[2], q999=ends[3], n_eff=own, tau_int=tau,
                       interval="percentile", n_eff_interval=own, mc_error=mc)
