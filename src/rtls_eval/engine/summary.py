""":class:`SummaryErrors`: the :class:`rtls_eval.results.ErrorData` of mergeable summaries.

An engine that does not keep samples (the Dask engine) reduces each configuration to an
:class:`~rtls_eval.models.summary.ErrorSummary`: exact sums (counts, moments, the Gamma
sufficient statistics, per GT point) and a sparse histogram of bin width ``width`` [m].
Moments, the Gamma MLE and the point-block intervals are exact; order statistics and
percentiles are known within one bin, the GOF within
:func:`rtls_eval.models.summary.gof_error_bound`. A time series of the values comes along
up to a size limit, for the time-batch intervals of walks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import FitError
from rtls_eval.metrics import SummaryStats
from rtls_eval.models.gamma import GammaSuffStats
from rtls_eval.models.summary import (
    ErrorSummary,
    Histogram,
    gof_from_histogram,
    skewness,
    summary_stats,
)

_POSITION_COLUMNS = ["t_s", "x_m", "y_m"]


def floor_histogram(h: Histogram, floor: float) -> Histogram:
    """The histogram of the values raised to ``floor`` [m]."""
    fb = int(np.floor(floor / h.width))
    b = np.maximum(h.bins, fb)
    u, inv = np.unique(b, return_inverse=True)
    return Histogram(h.width, u, np.bincount(inv, weights=h.counts).astype(np.int64))


class SummaryErrors:
    """:class:`rtls_eval.results.ErrorData` of an :class:`ErrorSummary`.

    Parameters
    ----------
    summary
        The merged summary (its Gamma sums are floored at ``min_error_m``).
    min_error_m
        Floor of the Gamma answers [m], or None.
    point_order
        GT point names in the order to report them.
    note
        What is not kept (the per-sample rows; a series over its limit).
    name
        What the values are, for error messages.
    """

    frame = None
    rows = None
    point_columns = None

    def __init__(self, summary: ErrorSummary, min_error_m: float | None,
                 point_order: Sequence[str], *, note: str, name: str = "values") -> None:
        self.s = summary
        self.min_error_m = min_error_m
        self.n = int(summary.total.n)
        self.n_floored = int(summary.total.n_floored)
        self.bin_width_m = float(summary.hist.width)
        rank = {p: i for i, p in enumerate(point_order)}
        self._points = sorted(summary.points, key=lambda p: rank.get(p, len(rank)))
        self.name = name
        self.note = note
        self._hist_floored = (floor_histogram(summary.hist, min_error_m) if min_error_m
                              else summary.hist)

    @property
    def positions(self) -> pd.DataFrame:
        """An even sample of the measured positions (every sample is in the statistics)."""
        if self.s.sample is None:
            return pd.DataFrame({c: np.empty(0) for c in _POSITION_COLUMNS})
        return self.s.sample

    def summary(self) -> SummaryStats:
        """Exact moments; percentiles from the histogram (within one bin) [m]."""
        return summary_stats(self.s.total, self.s.hist)

    def point_summaries(self) -> dict[str, SummaryStats]:
        """Per GT point statistics [m], in GT point order."""
        return {p: summary_stats(*self.s.points[p]) for p in self._points}

    def id_summaries(self) -> dict[str, SummaryStats]:
        """Not kept by summaries: {} (the configuration's notes say the engine keeps
        no per-sample rows)."""
        return {}

    def point_means(self) -> dict[str, tuple[int, float, float, float]]:
        """Per point (count, mean t [s], mean x [m], mean y [m]) from exact sums."""
        out = {}
        for p in self._points:
            m = self.s.points[p][0]
            out[p] = (m.n, m.t / m.n, m.x / m.n, m.y / m.n)
        return out

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Order statistics at bin centres (within one bin) [m]."""
        return self.s.hist.order_statistic(np.asarray(ranks, dtype=np.int64))

    def percentile(self, levels: Any) -> np.ndarray:
        """Percentiles from the histogram (within one bin) [m]."""
        return np.asarray(self.s.hist.percentile(list(np.atleast_1d(levels))))

    def count_above(self, x_m: float) -> int:
        """Values in bins above ``x_m`` [m] (within one bin)."""
        h = self.s.hist
        return int(h.counts[h.bins > int(np.floor(x_m / h.width))].sum())

    def gamma_stats(self) -> GammaSuffStats:
        """Exact sufficient statistics (FitError for zeros without a floor)."""
        m = self.s.total
        if m.vmin <= 0 and not self.min_error_m:
            raise FitError(f"{self.name} contain zeros (the smallest value is {m.vmin:g}); a "
                           "Gamma model needs positive values: set min_error")
        return GammaSuffStats(m.n, m.g1, m.glog)

    def gof(self, shape: float, scale: float, *, resolution: float | None = None
            ) -> dict[str, float]:
        """GOF statistics from the floored histogram (values at bin centres; a bin groups
        ties, so ``resolution`` is not needed)."""
        return gof_from_histogram(self._hist_floored, shape, scale)

    def skewness(self) -> float:
        """Sample skewness from exact raw moments."""
        return skewness(self.s.total)

    @property
    def variance(self) -> float:
        """Sample variance of the floored values from exact sums [m^2]."""
        m = self.s.total
        return (m.g2 - m.g1 * m.g1 / m.n) / (m.n - 1) if m.n > 1 else math.nan

    def point_sums(self) -> np.ndarray:
        """(K, 3) exact count, sum and sum of logs per GT point."""
        rows = [[self.s.points[p][0].n, self.s.points[p][0].g1, self.s.points[p][0].glog]
                for p in self._points]
        return np.asarray(rows, dtype="float64").reshape(-1, 3)

    def series(self) -> np.ndarray | None:
        """The floored values in time order (stable), when the summary carries them."""
        if self.s.series is None:
            return None
        t, e = self.s.series
        v = e[np.argsort(t, kind="stable")]
        return np.maximum(v, self.min_error_m) if self.min_error_m else v

    def series_sorted(self) -> np.ndarray | None:
        """None: the series is sorted only where it is needed."""
        return None

    def compare_sample(self, max_n: int) -> np.ndarray:
        """Evenly spaced order statistics of the floored histogram."""
        step = max(1, math.ceil(self.n / max_n))
        return self._hist_floored.order_statistic(np.arange(0, self.n, step))
