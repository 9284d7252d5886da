"""The per-sample errors of a configuration kept in memory: the
:class:`rtls_eval.results.ErrorData` with exact order statistics, shared by the in-memory
engine and by any engine that keeps a configuration's rows (the Dask engine's deltas and
small series)."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.metrics import (
    PointColumns,
    SummaryStats,
    error_vectors,
    group_codes,
    point_position_sums,
    summarize_by_point,
)
from rtls_eval.models.gamma import (
    GammaSuffStats,
    gof_statistics,
    sample_skewness,
)

_POSITION_COLUMNS = ["t_s", "x_m", "y_m"]


class SampleErrors:
    """:class:`rtls_eval.results.ErrorData` of kept samples: exact order statistics.

    Parameters
    ----------
    frame
        Per-sample rows in time order (an errors frame, or a delta frame).
    value
        Column of the magnitudes: ``error_m`` or ``delta_m``.
    min_error_m
        Floor of the Gamma answers [m], or None.
    name
        What the values are, for error messages.
    keep_sorted
        The models follow: the statistics keep their sorted copy of the values for them
        (one sort, not two). Without, the statistics drop theirs (less memory when nothing
        else needs it).
    point_columns
        The columns ``frame`` keeps once per GT point instead of per sample
        (:func:`rtls_eval.metrics.split_point_columns`), or None: :attr:`frame` joins them
        back, :attr:`rows` is ``frame`` as given.
    """

    bin_width_m = 0.0
    note = ""

    def __init__(self, frame: pd.DataFrame, value: str = "error_m",
                 min_error_m: float | None = None, *, name: str = "values",
                 keep_sorted: bool = False, point_columns: PointColumns | None = None
                 ) -> None:
        self.rows: pd.DataFrame | None = frame
        self.point_columns = point_columns
        self.value = value
        self.min_error_m = min_error_m
        self.name = name
        self.keep_sorted = keep_sorted
        self._v = frame[value].to_numpy(dtype="float64")
        self.n = int(self._v.size)
        floor = min_error_m
        self.n_floored = int(np.count_nonzero(self._v < floor)) if floor else 0

    @property
    def frame(self) -> pd.DataFrame | None:
        """The per-sample rows with every documented column: :attr:`rows`, with the
        columns kept once per GT point joined back (made on each access, so that a static
        configuration of 4.85 x 10^6 samples keeps 78 MB less)."""
        if self.rows is None or self.point_columns is None:
            return self.rows
        return self.point_columns.join(self.rows)

    @property
    def positions(self) -> pd.DataFrame:
        """Measured positions of every sample (empty for a delta)."""
        f = self.rows
        if f is None or "x_m" not in f.columns:
            return pd.DataFrame({c: np.empty(0) for c in _POSITION_COLUMNS})
        return f[_POSITION_COLUMNS]

    @functools.cached_property
    def _sorted(self) -> np.ndarray:
        # a sort, not an argsort and a gather: 5x faster, and the figures of a fit without
        # models need nothing else; the autocorrelation time's ranks sort for themselves
        return np.sort(self._v)

    @functools.cached_property
    def _floored(self) -> np.ndarray:  # sample (time) order
        return np.maximum(self._v, self.min_error_m) if self.min_error_m else self._v

    @functools.cached_property
    def _floored_sorted(self) -> np.ndarray:
        s = self._sorted
        return np.maximum(s, self.min_error_m) if self.min_error_m else s

    def summary(self) -> SummaryStats:
        """Statistics of the magnitudes [m] (error vectors too, when the frame has them)."""
        return self._summaries[0]

    @functools.cached_property
    def _summaries(self) -> tuple[SummaryStats, dict[str, SummaryStats]]:
        """The pooled and the per-point statistics, from one computation of the error
        vectors (two columns of the frame's length)."""
        f = self.rows
        assert f is not None
        # the magnitudes first: their sorted copy (unless the models keep it) is gone
        # before the vectors are made
        pooled = SummaryStats.from_values(self._v,
                                          sorted_err=self._sorted if self.keep_sorted else None)
        vec = error_vectors(f, self.point_columns)
        by_point = summarize_by_point(f, self.value, vectors=vec)
        if vec is None:
            return pooled, by_point
        # vectors computed from the positions are scratch (a frame's own dx_m, dy_m are
        # not): the pooled statistics, last, may centre them in place
        own = not {"dx_m", "dy_m"} <= set(f.columns)
        return pooled.with_vectors(*vec, overwrite=own), by_point

    def point_summaries(self) -> dict[str, SummaryStats]:
        """Per GT point statistics [m] (points in order of first sight)."""
        return dict(self._summaries[1])

    def id_summaries(self) -> dict[str, SummaryStats]:
        """Per tag / track id statistics [m] (ids in order of first sight)."""
        f = self.rows
        assert f is not None
        if "id" in f.columns and len(f):
            ids = f["id"]
            first = ids.iloc[0]
            one = (len(ids.cat.categories) == 1 and not ids.isna().any()
                   if isinstance(ids.dtype, pd.CategoricalDtype) else bool((ids == first).all()))
            if one and pd.notna(first):  # one tag: its statistics are the pooled ones
                return {str(first): self.summary()}
        vec = (error_vectors(f, self.point_columns) if self.point_columns is not None
               else None)  # (else the rows have what the statistics make them from)
        return summarize_by_point(f, self.value, by="id", vectors=vec)

    def point_means(self) -> dict[str, tuple[int, float, float, float]]:
        """Per point (count, mean t [s], mean x [m], mean y [m])."""
        assert self.rows is not None
        return {p: (int(v[0]), v[1] / v[0], v[2] / v[0], v[3] / v[0])
                for p, v in point_position_sums(self.rows).items()}

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted magnitudes at 0-based ranks [m] (exact)."""
        return self._sorted[np.asarray(ranks, dtype=np.int64)]

    def percentile(self, levels: Any) -> np.ndarray:
        """Percentiles [m] at ``levels`` [%] (numpy's linear interpolation)."""
        return np.asarray(np.percentile(self._v, levels), dtype="float64")

    def count_above(self, x_m: float) -> int:
        """Values above ``x_m`` [m] (exact)."""
        return int(self.n - np.searchsorted(self._sorted, x_m, side="right"))

    def gamma_stats(self) -> GammaSuffStats:
        """Sufficient statistics of the floored values (FitError naming bad values)."""
        return GammaSuffStats.from_array(self._floored_sorted, name=self.name)

    def gof(self, shape: float, scale: float, *, resolution: float | None = None
            ) -> dict[str, float]:
        """The GOF statistics of the floored values (exact ECDF; ties within the declared
        resolution)."""
        return gof_statistics(self._floored_sorted, shape, scale, resolution=resolution)

    def skewness(self) -> float:
        """Sample skewness of the floored values."""
        return sample_skewness(self._floored_sorted)

    @property
    def variance(self) -> float:
        """Sample variance of the floored values (ddof = 1) [m^2]."""
        return float(np.var(self._floored, ddof=1)) if self.n > 1 else math.nan

    def point_sums(self) -> np.ndarray:
        """(K, 3) count, sum, sum of logs of the floored values per GT point."""
        assert self.rows is not None
        pt = self.rows["point"]
        if isinstance(pt.dtype, pd.CategoricalDtype):
            codes = group_codes(pt)[0]  # the points present, in category order
        else:
            codes = np.unique(pt.astype(str).to_numpy(), return_inverse=True)[1].ravel()
        a = self._floored
        k = int(codes.max()) + 1 if codes.size else 0
        with np.errstate(divide="ignore", invalid="ignore"):
            la = np.log(a)
        return np.stack([np.bincount(codes, minlength=k).astype("float64"),
                         np.bincount(codes, a, minlength=k),
                         np.bincount(codes, la, minlength=k)], axis=1)

    def series(self) -> np.ndarray:
        """The floored values in sample (time) order."""
        return self._floored

    def series_sorted(self) -> np.ndarray:
        """The floored values sorted ascending (the ones the percentiles and the GOF use)."""
        return self._floored_sorted

    def compare_sample(self, max_n: int) -> np.ndarray:
        """Every ``ceil(n / max_n)``-th floored value in sample order."""
        step = max(1, math.ceil(self.n / max_n))
        return self._floored[::step]
