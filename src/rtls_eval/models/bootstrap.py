"""Bootstrap confidence intervals for Gamma fits, vectorised on sufficient statistics.

Samples of a person standing still at 50 Hz are strongly autocorrelated: an iid bootstrap
then gives intervals far too narrow. The default resamples *blocks* — the GT points of a
static configuration (each point summarised once by its sufficient statistics
``(n, sum x, sum log x)``; a resample is a (B x K) count matrix times a (K x 3) matrix), or,
for a time series, the circular block bootstrap with blocks of max(n^(1/3), 5 tau_int)
samples (block sums from prefix sums). Then a vectorised Newton solve gives the B fits:
1000 resamples of 10^6 samples take well under a second.

Limitation, measured by :mod:`rtls_eval.models.coverage`: with few effective samples (a
strongly correlated walk of a few thousand samples, n_eff ~ 20-50) every block interval
under-covers (about 75-90% for a nominal 95%); campaign-sized static data cover 93-97%.

The iid option treats each value as its own block; above ``max_iid_groups`` values it
resamples random groups of exchangeable values instead (for iid data the group sums are iid,
so the bootstrap distribution is the iid one to within O(1/K)), which keeps it as fast as
the block bootstrap.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import fft as sp_fft
from scipy import special

from rtls_eval.exceptions import FitError
from rtls_eval.models.gamma import gamma_shape_mle_vec

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class BootstrapCI:
    """Bootstrap intervals of a Gamma fit.

    Attributes
    ----------
    method
        "block" or "iid".
    blocks
        What a block is: "point", "time", or "sample" (iid).
    n_blocks
        Number of blocks resampled.
    block_len
        Mean samples per block.
    n_resamples
        Resamples drawn.
    level
        Confidence level (e.g. 0.95).
    shape, scale
        (low, high) percentile intervals of alpha and beta [unit].
    q90, q999
        (low, high) intervals of the model's 90% and 99.9% quantiles [unit].
    n_eff
        Effective sample size: var(x) / (bootstrap variance of the mean).
    tau_int
        Integrated autocorrelation time of the series [samples] (1 for iid data).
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def integrated_autocorrelation_time(x: np.ndarray, c: float = 5.0,
                                    max_segment: int = 2**18) -> float:
    """Integrated autocorrelation time with Sokal's automatic window [samples].

    ``tau = 1 + 2 sum_{k=1}^{M} rho_k`` with the smallest window ``M >= c tau(M)``;
    computed with an FFT. Series longer than ``2 * max_segment`` are cut into consecutive
    segments whose autocovariances are averaged (lags up to ``max_segment``).
    """
    n = x.size
    if n < 4:
        return 1.0
    d = x - x.mean()
    # Long series: average the autocovariance of consecutive segments (lags < segment).
    seg = n if n <= 2 * max_segment else max_segment
    k = n // seg
    size = sp_fft.next_fast_len(2 * seg, real=True)
    f = sp_fft.rfft(d[: k * seg].reshape(k, seg), n=size, axis=1, workers=-1)
    acf = sp_fft.irfft(f * np.conj(f), n=size, axis=1, workers=-1)[:, :seg].sum(axis=0)
    if acf[0] <= 0:
        return 1.0
    rho = acf / acf[0]
    n = seg
    taus = 2.0 * np.cumsum(rho) - 1.0
    m = np.arange(n)
    ok = np.flatnonzero(m >= c * taus)
    tau = float(taus[ok[0]]) if ok.size else float(taus[-1])
    return max(tau, 1.0)


def default_time_block(x: np.ndarray, tau: float | None = None) -> int:
    """Block length for a time series: max(n^(1/3), 5 tau_int) samples.

    Blocks much longer than the correlation time keep the variance that crosses block
    boundaries (with 2 tau, about a fifth of it is lost and intervals under-cover).
    """
    if tau is None:
        tau = integrated_autocorrelation_time(x)
    return int(max(math.ceil(x.size ** (1 / 3)), math.ceil(5 * tau)))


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
    max_iid_groups: int = 4096,
) -> BootstrapCI:
    """Percentile bootstrap intervals of the Gamma MLE and its 90% / 99.9% quantiles.

    Parameters
    ----------
    x
        Positive values in time order [unit].
    blocks
        Block label of each value (e.g. GT point codes). None with ``method="block"``:
        consecutive time blocks of :func:`default_time_block` samples.
    block_kind
        Description stored in the result ("point", "time").
    method
        "block" (default) or "iid".
    n_resamples
        Number of resamples.
    level
        Confidence level of the intervals.
    rng
        Generator or seed.
    chunk
        Resamples drawn at once (memory: chunk x blocks counts).
    progress
        Called with (done, total) after each chunk.

    Raises
    ------
    FitError
        Fewer than 2 blocks, or invalid values.
    """
    a = np.asarray(x, dtype="float64").ravel()
    if a.size < 2 or not np.all(np.isfinite(a)) or np.min(a) <= 0:
        raise FitError("bootstrap needs at least 2 positive, finite values")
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
            return _circular_block(a, la, default_time_block(a, tau), n_resamples, level,
                                   gen, tau, chunk, progress)
        else:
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
    return bootstrap_blocks(stats, a.size, float(np.var(a, ddof=1)), method=method,
                            kind=kind, n_resamples=n_resamples, level=level, rng=gen,
                            tau=tau, chunk=chunk, progress=progress)


def bootstrap_blocks(stats: np.ndarray, n: int, var: float, *, method: str = "block",
                     kind: str = "point", n_resamples: int = 1000, level: float = 0.95,
                     rng: np.random.Generator | int | None = 0, tau: float = math.nan,
                     chunk: int = 100, progress: Progress | None = None) -> BootstrapCI:
    """The block bootstrap of :func:`bootstrap_gamma` from the blocks' sufficient
    statistics alone: ``stats`` is (K, 3) of (count, sum x, sum log x) per block (for GT
    points, mergeable across files and Dask partitions); ``n`` and ``var`` are the
    sample's size and variance (for ``n_eff``)."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    k = stats.shape[0]
    if k < 2:
        raise FitError("bootstrap needs at least 2 blocks")
    out = np.empty((n_resamples, 3))
    done = 0
    while done < n_resamples:
        b = min(chunk, n_resamples - done)
        counts = gen.multinomial(k, np.full(k, 1.0 / k), size=b).astype("float64")
        out[done:done + b] = counts @ stats
        done += b
        if progress is not None:
            progress(done, n_resamples)
    return _summarise(n, var, out, method=method, kind=kind, k=k, level=level, tau=tau)


def _circular_block(a: np.ndarray, la: np.ndarray, length: int, n_resamples: int,
                    level: float, gen: np.random.Generator, tau: float, chunk: int,
                    progress: Progress | None) -> BootstrapCI:
    """Circular block bootstrap (Politis & Romano): blocks of ``length`` consecutive values
    starting anywhere (wrapping around), ceil(n / length) of them per resample; block sums
    come from prefix sums, so a resample costs O(n / length)."""
    n = a.size
    length = max(1, min(length, n))
    k = math.ceil(n / length)
    ext = np.concatenate([a, a[:length]])
    lext = np.concatenate([la, la[:length]])
    cx = np.concatenate([[0.0], np.cumsum(ext)])
    cl = np.concatenate([[0.0], np.cumsum(lext)])
    out = np.empty((n_resamples, 3))
    done = 0
    while done < n_resamples:
        b = min(chunk, n_resamples - done)
        st = gen.integers(0, n, size=(b, k))
        out[done:done + b, 0] = k * length
        out[done:done + b, 1] = (cx[st + length] - cx[st]).sum(axis=1)
        out[done:done + b, 2] = (cl[st + length] - cl[st]).sum(axis=1)
        done += b
        if progress is not None:
            progress(done, n_resamples)
    return _summarise(a.size, float(np.var(a, ddof=1)), out, method="block", kind="time",
                      k=k, level=level, tau=tau)


def _summarise(n_a: int, var_a: float, out: np.ndarray, *, method: str, kind: str, k: int,
               level: float, tau: float) -> BootstrapCI:
    n, sx, sl = out.T
    mean = sx / n
    s = np.log(mean) - sl / n
    good = s > 0
    shape = gamma_shape_mle_vec(np.where(good, s, 1.0))[good]
    scale = mean[good] / shape
    alpha = (1 - level) / 2
    qs = [alpha * 100, (1 - alpha) * 100]

    def ci(v: np.ndarray) -> tuple[float, float]:
        lo, hi = np.percentile(v, qs)
        return float(lo), float(hi)

    q90 = special.gammaincinv(shape, 0.9) * scale
    q999 = special.gammaincinv(shape, 0.999) * scale
    var_mean = float(np.var(mean, ddof=1))
    n_eff = float(var_a / var_mean) if var_mean > 0 else math.inf
    return BootstrapCI(method=method, blocks=kind, n_blocks=k, block_len=n_a / k,
                       n_resamples=int(good.sum()), level=level, shape=ci(shape),
                       scale=ci(scale), q90=ci(q90), q999=ci(q999), n_eff=n_eff,
                       tau_int=tau)
