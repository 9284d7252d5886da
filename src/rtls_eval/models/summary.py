"""Mergeable summaries of error samples: what a Dask partition sends back.

An :class:`ErrorSummary` holds, for one configuration (and per GT point):

- exact sums: n, sum e, sum e^2, sum e^3, sum log e (the Gamma sufficient statistics), min,
  max, and the error-vector sums (dx, dy, dx^2, dy^2, dx dy) and GT-position sums;
- a sparse fine histogram of the magnitudes: bin ``floor(e / width)`` -> count.

Merging is exact and associative (``a + b``). From a merged summary come the exact
statistics (n, mean, std, max, RMSE, bias, covariance, Gamma MLE, log-likelihood, standard
errors, skewness) and the approximate ones, from the histogram, with a bound:

- percentiles: every value is known to within one bin, so a percentile (numpy's linear
  interpolation) is within ``width`` of the exact one (default 1 µm: 0.001 mm, well inside
  the documented 0.1 mm);
- GOF (the paper's MSE, KS, CvM, AD): each value is replaced by its bin centre, ranks kept
  distinct, so every model-CDF term moves by at most ``f_max * width / 2`` with ``f_max``
  the largest Gamma density; :func:`gof_error_bound` gives the bound for a fit (about
  3e-6 for the paper's models at 1 µm; the documented target is 1e-5).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy import special

from rtls_eval.metrics import PERCENTILES, SummaryStats, group_codes, group_spans

#: Positions an :class:`ErrorSummary` keeps for figures (evenly thinned when merged).
MAX_SAMPLE = 20_000
#: Default histogram bin width [m].
DEFAULT_WIDTH_M = 1e-6


@dataclass(frozen=True)
class Moments:
    """Exact, mergeable sums of one sample of error magnitudes (and vectors).

    ``s1, s2`` are sums of the raw magnitudes (statistics); ``g1, g2, g3, glog`` those of
    the magnitudes raised to the configuration's ``min_error_m`` floor (the Gamma fit and
    its skewness, as the in-memory engine).
    """

    n: int = 0
    s1: float = 0.0
    s2: float = 0.0
    g1: float = 0.0
    g2: float = 0.0
    g3: float = 0.0
    glog: float = 0.0
    vmin: float = math.inf
    vmax: float = -math.inf
    n_floored: int = 0
    dx: float = 0.0
    dy: float = 0.0
    dxx: float = 0.0
    dyy: float = 0.0
    dxy: float = 0.0
    x: float = 0.0
    y: float = 0.0
    t: float = 0.0
    tmin: float = math.inf
    tmax: float = -math.inf
    has_vec: bool = False

    def __add__(self, o: Moments) -> Moments:
        return Moments(self.n + o.n, self.s1 + o.s1, self.s2 + o.s2, self.g1 + o.g1,
                       self.g2 + o.g2, self.g3 + o.g3, self.glog + o.glog,
                       min(self.vmin, o.vmin), max(self.vmax, o.vmax),
                       self.n_floored + o.n_floored, self.dx + o.dx, self.dy + o.dy,
                       self.dxx + o.dxx, self.dyy + o.dyy, self.dxy + o.dxy, self.x + o.x,
                       self.y + o.y, self.t + o.t, min(self.tmin, o.tmin),
                       max(self.tmax, o.tmax), self.has_vec or o.has_vec)


#: :meth:`Histogram.of_bins` counts with a dense buffer when the bin range is narrower than
#: this many bins per value (measured: at 1 um, a 10^6-value partition's range of 1.1 M
#: bins took 19 ms dense and 14 ms sorted; one GT point's 9 x 10^4 values 3.6 and 1.3 ms).
DENSE_RANGE_FACTOR = 1


def bin_index(v: np.ndarray, width: float) -> np.ndarray:
    """Bin indices ``floor(v / width)`` (int64) of the values ``v`` [m]."""
    return np.floor(np.asarray(v, dtype=float) / width).astype(np.int64)


@dataclass(frozen=True)
class Histogram:
    """Sparse histogram: sorted bin indices ``floor(e / width)`` and their counts."""

    width: float
    bins: np.ndarray = field(repr=False)
    counts: np.ndarray = field(repr=False)

    @classmethod
    def of(cls, v: np.ndarray, width: float) -> Histogram:
        """Histogram of the values ``v`` [m] in bins of ``width`` [m]."""
        return cls.of_bins(bin_index(v, width), width)

    @classmethod
    def of_bins(cls, b: np.ndarray, width: float) -> Histogram:
        """Histogram of the bin indices ``b`` (:func:`bin_index`): a bincount over their
        range when it is narrow, else a sort and its runs (a dense buffer as wide as a
        1 um histogram's range costs more to zero and scan than sorting the values)."""
        if b.size == 0:
            return cls(width, np.empty(0, np.int64), np.empty(0, np.int64))
        lo, hi = int(b.min()), int(b.max())
        if hi - lo < DENSE_RANGE_FACTOR * b.size:
            dense = np.bincount(b - lo)
            nz = np.flatnonzero(dense)
            return cls(width, nz + lo, dense[nz].astype(np.int64))
        s = np.sort(b)
        starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
        return cls(width, s[starts], np.diff(np.r_[starts, s.size]).astype(np.int64))

    def __add__(self, o: Histogram) -> Histogram:
        return Histogram.merge([self, o])

    @classmethod
    def merge(cls, hs: Sequence[Histogram]) -> Histogram:
        """The sum of several histograms of one width in one pass (what ``h1 + h2 + ...``
        gives, with one dense buffer instead of one per pair: a merge of partition
        summaries costs about what one pairwise merge did).

        Raises
        ------
        ValueError
            Histograms of different widths, or none.
        """
        if not hs:
            raise ValueError("no histogram to merge")
        if len({h.width for h in hs}) > 1:
            raise ValueError("histograms of different widths")
        full = [h for h in hs if h.bins.size]
        if len(full) <= 1:
            return full[0] if full else hs[0]
        lo = min(int(h.bins[0]) for h in full)
        hi = max(int(h.bins[-1]) for h in full)
        size = sum(h.bins.size for h in full)
        if hi - lo > 16 * size + 1_000_000:
            b = np.concatenate([h.bins for h in full])
            c = np.concatenate([h.counts for h in full])
            u, inv = np.unique(b, return_inverse=True)
            return cls(full[0].width, u, np.bincount(inv, weights=c).astype(np.int64))
        dense = np.zeros(hi - lo + 1, dtype=np.int64)
        for h in full:
            dense[h.bins - lo] += h.counts  # bins are unique within a histogram
        nz = np.flatnonzero(dense)
        return cls(full[0].width, nz + lo, dense[nz])

    @property
    def n(self) -> int:
        """Values counted."""
        return int(self.counts.sum())

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        """Pickled compactly (partition summaries travel between Dask workers): the bins
        as offsets from the first and the counts, each in the smallest unsigned integer
        type that holds them; restored exactly as int64."""
        if self.bins.size == 0:
            return (_restore_histogram, (self.width, 0, self.bins, self.counts))
        lo = int(self.bins[0])
        return (_restore_histogram, (self.width, lo, _compact(self.bins - lo),
                                     _compact(self.counts)))

    def centres(self) -> np.ndarray:
        """Bin centres [m]."""
        return (self.bins + 0.5) * self.width

    def order_statistic(self, rank: np.ndarray) -> np.ndarray:
        """Approximate sorted values at 0-based ``rank`` (the bin centres) [m]."""
        cum = np.cumsum(self.counts)
        return self.centres()[np.searchsorted(cum, np.asarray(rank) + 1, side="left")]

    def percentile(self, q: Any) -> np.ndarray:
        """numpy-style (linear interpolation) percentiles ``q`` [%] of the counted values."""
        n = self.n
        h = (n - 1) * np.asarray(q, dtype=float) / 100.0
        lo = np.floor(h).astype(np.int64)
        hi = np.minimum(lo + 1, n - 1)
        xl, xh = self.order_statistic(lo), self.order_statistic(hi)
        return np.asarray(xl + (h - lo) * (xh - xl))


def _compact(a: np.ndarray) -> np.ndarray:
    """Non-negative integers in the smallest unsigned type that holds their maximum."""
    top = int(a.max()) if a.size else 0
    for t in (np.uint8, np.uint16, np.uint32):
        if top <= np.iinfo(t).max:
            return a.astype(t)
    return a


def _restore_histogram(width: float, lo: int, offsets: np.ndarray, counts: np.ndarray
                       ) -> Histogram:
    return Histogram(width, offsets.astype(np.int64) + lo, counts.astype(np.int64))


@dataclass(frozen=True)
class ErrorSummary:
    """Mergeable summary of a configuration's errors: overall and per GT point."""

    total: Moments
    hist: Histogram
    points: dict[str, tuple[Moments, Histogram]]
    excluded: dict[str, int] = field(default_factory=dict)
    sample: pd.DataFrame | None = field(default=None, repr=False)  # positions, for figures
    #: (t, e) of every sample, for the time-block bootstrap of mobile configurations;
    #: None when not collected or over the limit (``series_dropped`` then says why).
    series: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    series_limit: int = 0

    def __add__(self, o: ErrorSummary) -> ErrorSummary:
        pts = dict(self.points)
        for k, (m, h) in o.points.items():
            if k in pts:
                pm, ph = pts[k]
                pts[k] = (pm + m, ph + h)
            else:
                pts[k] = (m, h)
        ex = dict(self.excluded)
        for k, v in o.excluded.items():
            ex[k] = ex.get(k, 0) + v
        sample = self.sample
        if o.sample is not None:

            sample = o.sample if sample is None else pd.concat([sample, o.sample],
                                                               ignore_index=True)
            if len(sample) > MAX_SAMPLE:
                keep = np.linspace(0, len(sample) - 1, MAX_SAMPLE).astype(np.int64)
                sample = sample.iloc[keep].reset_index(drop=True)
        series = None
        limit = max(self.series_limit, o.series_limit)
        if self.series is not None and o.series is not None:
            if self.total.n + o.total.n <= limit:
                series = (np.concatenate([self.series[0], o.series[0]]),
                          np.concatenate([self.series[1], o.series[1]]))
        return ErrorSummary(self.total + o.total, self.hist + o.hist, pts, ex, sample,
                            series, limit)


    @staticmethod
    def merge(*parts: ErrorSummary) -> ErrorSummary:
        """The sum of several summaries: ``parts[0] + parts[1] + ...`` left to right (the
        same moments, counts, sample and series), with each histogram merged once
        (:meth:`Histogram.merge`) instead of once per pair.

        Raises
        ------
        ValueError
            No summary, or histograms of different widths.
        """
        if not parts:
            raise ValueError("no summary to merge")
        if len(parts) == 1:
            return parts[0]
        hists: dict[str, list[Histogram]] = {}
        for p in parts:
            for k, (_, h) in p.points.items():
                hists.setdefault(k, []).append(h)
        none = Histogram(parts[0].hist.width, np.empty(0, np.int64), np.empty(0, np.int64))

        def bare(p: ErrorSummary) -> ErrorSummary:  # the rest, added pairwise at no cost
            return replace(p, hist=none, points={k: (m, none) for k, (m, _) in p.points.items()})

        acc = bare(parts[0])
        for p in parts[1:]:
            acc = acc + bare(p)
        return replace(acc, hist=Histogram.merge([p.hist for p in parts]),
                       points={k: (m, Histogram.merge(hists[k]))
                               for k, (m, _) in acc.points.items()})


def moments(e: np.ndarray, dx: np.ndarray | None = None, dy: np.ndarray | None = None,
            gx: np.ndarray | None = None, gy: np.ndarray | None = None,
            floor: float | None = None, t: np.ndarray | None = None, *,
            floored: np.ndarray | None = None, logs: np.ndarray | None = None) -> Moments:
    """Exact sums of magnitudes ``e`` [m] (floored at ``floor`` for the Gamma sums only,
    as :func:`rtls_eval.models.gamma.fit_gamma`), vectors and GT positions.

    ``floored`` and ``logs``, when given, are ``maximum(e, floor)`` and its logarithm,
    computed once for a whole partition and sliced per point (the same values)."""
    e = np.asarray(e, dtype=float)
    if e.size == 0:
        return Moments()
    ef = floored if floored is not None else (np.maximum(e, floor) if floor else e)
    with np.errstate(divide="ignore"):
        glog = float((logs if logs is not None else np.log(ef)).sum())
    kw: dict[str, Any] = {}
    if dx is not None and dy is not None:
        kw = {"dx": float(dx.sum()), "dy": float(dy.sum()), "dxx": float(dx @ dx),
              "dyy": float(dy @ dy), "dxy": float(dx @ dy), "has_vec": True}
    if gx is not None and gy is not None:
        kw.update(x=float(gx.sum()), y=float(gy.sum()))
    if t is not None:
        kw.update(t=float(t.sum()), tmin=float(t.min()), tmax=float(t.max()))
    return Moments(int(e.size), float(e.sum()), float(e @ e), float(ef.sum()),
                   float(ef @ ef), float((ef ** 3).sum()), glog, float(e.min()),
                   float(e.max()),
                   int(np.count_nonzero(e < floor)) if floor else 0, **kw)


def summarize(e: np.ndarray, point: np.ndarray | None, *, dx: np.ndarray | None = None,
              dy: np.ndarray | None = None, px: np.ndarray | None = None,
              py: np.ndarray | None = None, t: np.ndarray | None = None,
              width: float = DEFAULT_WIDTH_M,
              floor: float | None = None, excluded: dict[str, int] | None = None
              ) -> ErrorSummary:
    """The :class:`ErrorSummary` of one partition's errors ``e`` [m] with their GT
    ``point`` labels, error vectors (dx, dy), measured positions (px, py) [m] and times
    ``t`` [s] (per-point means: the static delta)."""
    pts: dict[str, tuple[Moments, Histogram]] = {}
    e = np.asarray(e, dtype=float)
    # the floored values, their logs and the bin indices once; each point takes its rows
    ef = np.maximum(e, floor) if floor else e
    with np.errstate(divide="ignore"):
        logs = np.log(ef)
    bins = bin_index(e, width)
    if point is not None and len(point):  # labels, or a pandas Categorical (fast)
        codes, names = group_codes(point)
        for name, idx in zip(names, group_spans(codes, len(names)), strict=True):
            def sel(a: np.ndarray | None, i: Any = idx) -> np.ndarray | None:
                return None if a is None else a[i]

            pts[str(name)] = (moments(e[idx], sel(dx), sel(dy), sel(px), sel(py), floor,
                                      sel(t), floored=ef[idx], logs=logs[idx]),
                              Histogram.of_bins(bins[idx], width))
    return ErrorSummary(moments(e, dx, dy, px, py, floor, t, floored=ef, logs=logs),
                        Histogram.of_bins(bins, width), pts, dict(excluded or {}))


def summary_stats(m: Moments, h: Histogram) -> SummaryStats:
    """:class:`SummaryStats` of a summary: exact moments, histogram percentiles."""
    n = m.n
    nan = math.nan
    if n == 0:
        return SummaryStats(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    mean = m.s1 / n
    q = h.percentile(list(PERCENTILES.values()))
    std = math.sqrt(max(m.s2 - n * mean * mean, 0.0) / (n - 1)) if n > 1 else nan
    extra: dict[str, float] = {}
    if m.has_vec:
        bx, by = m.dx / n, m.dy / n
        extra = {"bias_x": bx, "bias_y": by}
        if n > 1:
            extra.update(cov_xx=(m.dxx - n * bx * bx) / (n - 1),
                         cov_xy=(m.dxy - n * bx * by) / (n - 1),
                         cov_yy=(m.dyy - n * by * by) / (n - 1))
    return SummaryStats(n=n, mean=mean, std=std, median=float(q[0]), max=m.vmax,
                        rmse=math.sqrt(m.s2 / n),
                        **dict(zip(PERCENTILES, map(float, q), strict=True)), **extra)


def skewness(m: Moments) -> float:
    """Population skewness g1 of the (floored) magnitudes, from raw moments."""
    n = m.n
    mu = m.g1 / n
    m2 = m.g2 / n - mu * mu
    if m2 <= 0:
        return math.nan
    m3 = m.g3 / n - 3 * mu * m.g2 / n + 2 * mu**3
    return m3 / m2**1.5


def gof_from_histogram(h: Histogram, shape: float, scale: float) -> dict[str, float]:
    """The GOF statistics of :func:`rtls_eval.models.gamma.gof_statistics` with each value
    at its bin centre and distinct ranks (see :func:`gof_error_bound`)."""
    n = h.n
    f = special.gammainc(shape, h.centres() / scale)
    c = h.counts.astype(float)
    hi = np.cumsum(c)             # last rank of each bin (1-based)
    lo = hi - c + 1               # first rank
    # sums over the ranks i of a bin: S0 = c, S1 = sum i, S2 = sum i^2
    s1 = (lo + hi) * c / 2
    s2 = (hi * (hi + 1) * (2 * hi + 1) - (lo - 1) * lo * (2 * lo - 1)) / 6
    # paper's GOF: mean (i/n - F)^2
    gof = float(np.sum(s2 / n**2 - 2 * f * s1 / n + c * f * f) / n)
    ks = float(max(np.max(hi / n - f), np.max(f - (lo - 1) / n)))
    # CvM: sum ((2i - 1)/(2n) - F)^2 = sum (i/n - (F + 1/(2n)))^2
    g = f + 1 / (2 * n)
    cvm = float(1 / (12 * n) + np.sum(s2 / n**2 - 2 * g * s1 / n + c * g * g))
    # AD: -n - (1/n) sum_i (2i - 1) [ln F(x_i) + ln(1 - F(x_{n+1-i}))]
    with np.errstate(divide="ignore"):
        lf, l1f = np.log(f), np.log1p(-f)
    a1 = np.sum((2 * s1 - c) * lf)
    # ln(1 - F(x_j)) enters with weight 2(n + 1 - j) - 1 = 2n + 1 - 2j
    a2 = np.sum(((2 * n + 1) * c - 2 * s1) * l1f)
    ad = float(-n - (a1 + a2) / n)
    return {"gof_mse": gof, "ks": ks, "cvm": cvm, "ad": ad}


def gof_error_bound(shape: float, scale: float, width: float) -> float:
    """Largest change of a model-CDF term when values move by ``width / 2``:
    ``f_max * width / 2`` with ``f_max`` the Gamma density at its mode (shape > 1)."""
    if shape <= 1:
        return math.inf  # unbounded density at 0
    mode = (shape - 1) * scale
    logf = ((shape - 1) * math.log(mode) - mode / scale - special.gammaln(shape)
            - shape * math.log(scale))
    return math.exp(logf) * width / 2
