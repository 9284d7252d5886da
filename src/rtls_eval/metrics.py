"""Errors (paper Eq. 1-2), the CV-UWB delta (Eq. 3) and summary statistics.

Conventions, fixed throughout: ``std`` is the sample standard deviation (ddof=1);
percentiles use numpy's default linear interpolation between order statistics
(Hyndman-Fan type 7); RMSE is sqrt(mean(error^2)).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.align import OK, resample_positions
from rtls_eval.schema import with_columns

#: Percentile levels reported by :class:`SummaryStats` [%] and their JSON keys.
PERCENTILES: Mapping[str, float] = {
    "p50": 50.0, "p75": 75.0, "p90": 90.0, "p95": 95.0, "p99": 99.0, "p999": 99.9,
}


_LEVELS = np.array(list(PERCENTILES.values()))


def sorted_percentiles(values: np.ndarray, levels: Any) -> np.ndarray:
    """Percentiles at ``levels`` [%] of ascending ``values``: ``np.percentile``'s default
    (linear) method, bit for bit, without its copy and partition (a sort is cheaper than
    the partition of six levels, and per-point slices are sorted anyway).

    Parameters
    ----------
    values
        Sorted 1-D float array (NaNs last, as ``np.sort`` puts them; any NaN gives NaN).
    levels
        Percentile levels in [0, 100].
    """
    q = np.true_divide(np.asarray(levels, dtype="float64"), 100)
    n = values.size
    if n == 0 or np.isnan(values[-1]):
        return np.full(q.shape, np.nan)
    virtual = (n - 1) * q  # numpy's "linear" virtual index, its operations in its order
    lo = np.floor(virtual)
    hi = lo + 1
    top = virtual >= n - 1
    lo[top] = -1
    hi[top] = -1
    lo_i, hi_i = lo.astype(np.intp), hi.astype(np.intp)
    a, b = values[lo_i], values[hi_i]
    gamma = np.asarray(virtual - lo_i, dtype=virtual.dtype)
    diff = b - a
    out = np.add(a, diff * gamma)
    np.subtract(b, diff * (1 - gamma), out=out, where=gamma >= 0.5)
    return out


def add_errors(df: pd.DataFrame) -> pd.DataFrame:
    """Add the 2D Euclidean error ``error_m`` [m] (Eq. 1-2).

    The error vector is not kept: it is the difference of two columns the frame has, and
    at 10^7 samples its two columns were a fifth of the errors frames' memory.
    :func:`error_vectors` gives it where it is needed.
    """
    x, xg = df["x_m"].to_numpy(), df["x_gt_m"].to_numpy()
    y, yg = df["y_m"].to_numpy(), df["y_gt_m"].to_numpy()
    err = np.empty(len(df))
    for a in range(0, err.size, ERROR_BLOCK_ROWS):  # blocks: the differences stay small
        b = a + ERROR_BLOCK_ROWS
        np.hypot(x[a:b] - xg[a:b], y[a:b] - yg[a:b], out=err[a:b])
    return with_columns(df, error_m=err)


#: Rows per block of :func:`add_errors`' differences (2 x 2 MB of temporaries).
ERROR_BLOCK_ROWS = 1 << 18


def error_vectors(df: pd.DataFrame, point_columns: PointColumns | None = None
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """The error vector ``(dx, dy)`` [m] of each row of an errors frame: the position minus
    the ground truth (the frame's own ``dx_m`` and ``dy_m`` columns where it has them, as a
    per-sample CSV export does). None for a frame without both (a CV-UWB delta).

    ``point_columns``: the ground truth of rows that keep it once per GT point
    (:func:`split_point_columns`); each vector is then made with one array per axis, as
    from the per-sample columns."""
    cols = set(df.columns)
    if {"dx_m", "dy_m"} <= cols:
        return df["dx_m"].to_numpy(), df["dy_m"].to_numpy()
    kept = set(point_columns.values) if point_columns is not None else set()
    if not ({"x_m", "y_m"} <= cols and {"x_gt_m", "y_gt_m"} <= cols | kept):
        return None
    out = []
    for axis in ("x", "y"):  # each ground truth from where it is kept
        gt = f"{axis}_gt_m"
        if gt in cols:
            out.append(df[f"{axis}_m"].to_numpy() - df[gt].to_numpy())
        else:
            assert point_columns is not None
            d = point_columns.column(df, gt)
            np.subtract(df[f"{axis}_m"].to_numpy(dtype="float64"), d, out=d)
            out.append(d)
    return out[0], out[1]


#: Columns of an errors frame that a static configuration has once per GT point (each
#: sample of a point gets the point's surveyed coordinates) [m].
POINT_COLUMNS: tuple[str, ...] = ("x_gt_m", "y_gt_m", "z_gt_m")

#: Rows per block when :func:`split_point_columns` checks that a column is one value per
#: point (a block's look-up is the only temporary) ...
POINT_CHECK_ROWS = 1 << 18
#: ... unless the points come in at most this many runs of rows, checked run by run.
POINT_CHECK_RUNS = 4096


@dataclass(frozen=True, eq=False)  # (arrays: identity, not an ambiguous ==)
class PointColumns:
    """The columns of an errors frame that are one value per GT point, kept once per point
    instead of once per sample (:func:`split_point_columns`; :meth:`join` restores them).

    Attributes
    ----------
    values
        Column name -> its value for each category of the rows' ``point`` categorical, in
        category order (NaN for a point without samples) [m].
    order
        The frame's columns in their order (where the point columns go back).
    """

    values: Mapping[str, np.ndarray]
    order: tuple[str, ...]

    def column(self, rows: pd.DataFrame, name: str) -> np.ndarray:
        """Column ``name`` for each of ``rows`` (a new array) [m]."""
        codes = np.asarray(rows["point"].cat.codes)
        # an index, not ``take``: take copies int8 codes to intp first (8 bytes a sample)
        return self.values[name][codes]

    def join(self, rows: pd.DataFrame, names: Iterable[str] | None = None) -> pd.DataFrame:
        """``rows`` with the point columns back (only those in ``names`` when given), in
        the frame's column order (the rows' own columns are not copied)."""
        want = set(self.values) if names is None else set(self.values) & set(names)
        made = {c: self.column(rows, c) for c in self.values if c in want}
        return pd.DataFrame({c: made[c] if c in made else rows[c] for c in self.order
                             if c in made or c not in self.values},
                            index=rows.index, copy=False)


def _one_value_per_point(v: np.ndarray, per: np.ndarray, codes: np.ndarray,
                         starts: np.ndarray) -> bool:
    """Whether every row's ``v`` is ``per`` of its point (NaN equal to NaN): run by run
    when the points come in few runs (static samples in time order), else block by
    block."""
    def same(a: np.ndarray, b: np.ndarray | float) -> bool:
        eq = a == b
        return bool(eq.all()) or bool(np.all(eq | (np.isnan(a) & np.isnan(b))))

    if starts.size <= POINT_CHECK_RUNS:
        ends = np.r_[starts[1:], codes.size]
        return all(same(v[a:b], per[codes[a]]) for a, b in zip(starts, ends, strict=True))
    return all(same(v[a:a + POINT_CHECK_ROWS], per[codes[a:a + POINT_CHECK_ROWS]])
               for a in range(0, v.size, POINT_CHECK_ROWS))


def split_point_columns(frame: pd.DataFrame
                        ) -> tuple[pd.DataFrame, PointColumns | None]:
    """The rows of an errors frame without its :data:`POINT_COLUMNS` that are one value per
    category of its ``point`` categorical, and those columns once per point; the frame
    itself and None when there is nothing to split (no categorical ``point``, a row
    without a point, or no such column that is one value per point: a column whose value
    varies within a point stays in the rows).

    A static configuration's frame of 4.85 x 10^6 samples keeps 78 MB less this way;
    ``PointColumns.join`` gives the frame back, equal column for column.
    """
    pt = frame["point"] if "point" in frame.columns else None
    if pt is None or not isinstance(pt.dtype, pd.CategoricalDtype) or not len(frame):
        return frame, None
    codes = np.asarray(pt.cat.codes)
    starts = run_starts(codes)
    seen = codes[starts]
    if seen.min() < 0:
        return frame, None
    first = np.full(len(pt.cat.categories), -1, dtype=np.int64)
    first[seen[::-1]] = starts[::-1]  # each point's first row
    present = first >= 0
    values: dict[str, np.ndarray] = {}
    for c in POINT_COLUMNS:
        if c not in frame.columns or frame[c].dtype != np.float64:
            continue
        v = frame[c].to_numpy()
        per = np.full(first.size, np.nan)
        per[present] = v[first[present]]
        if _one_value_per_point(v, per, codes, starts):
            values[c] = per
    if not values:
        return frame, None
    rows = pd.DataFrame({c: frame[c] for c in frame.columns if c not in values},
                        index=frame.index, copy=False)
    return rows, PointColumns(values, tuple(frame.columns))


def _f(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class SummaryStats:
    """Summary statistics of error magnitudes [m].

    Attributes
    ----------
    n
        Sample count.
    mean, std, median, max, rmse
        [m]; ``std`` with ddof=1 (NaN for n < 2).
    p50, p75, p90, p95, p99, p999
        Percentiles [m] (linear interpolation, numpy's default).
    bias_x, bias_y
        Mean error vector [m] (NaN when only magnitudes are known, as for the delta).
    cov_xx, cov_xy, cov_yy
        Error covariance [m^2] (ddof=1).
    """

    n: int
    mean: float
    std: float
    median: float
    max: float
    rmse: float
    p50: float
    p75: float
    p90: float
    p95: float
    p99: float
    p999: float
    bias_x: float = math.nan
    bias_y: float = math.nan
    cov_xx: float = math.nan
    cov_xy: float = math.nan
    cov_yy: float = math.nan

    @classmethod
    def from_values(
        cls, err: np.ndarray, dx: np.ndarray | None = None, dy: np.ndarray | None = None,
        *, overwrite_vectors: bool = False, sorted_err: np.ndarray | None = None,
    ) -> SummaryStats:
        """Compute the statistics of error magnitudes ``err`` and error vectors (dx, dy)
        (:meth:`with_vectors`; ``overwrite_vectors`` is its ``overwrite``).

        ``sorted_err``: ``np.sort(err)``, when the caller keeps it (not checked); else the
        percentiles sort a copy of their own, dropped before the vectors' statistics."""
        err = np.asarray(err, dtype="float64")
        n = int(err.size)
        if n == 0:
            nan = math.nan
            return cls(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
        ordered = np.sort(err) if sorted_err is None else sorted_err
        q = sorted_percentiles(ordered, _LEVELS)
        top = float(ordered[-1])  # err.max(): NaN sorts last, and max propagates it
        del ordered
        mean = float(err.mean())
        ssq = float(np.dot(err, err))
        std = math.sqrt(max(ssq - n * mean * mean, 0.0) / (n - 1)) if n > 1 else math.nan
        if n > 1 and std < 0.1 * abs(mean):  # one pass would lose > 1e-14: use two

            std = float(err.std(ddof=1))
        stats = cls(
            n=n, mean=mean, std=std, median=float(q[0]), max=top,
            rmse=math.sqrt(ssq / n),
            **dict(zip(PERCENTILES, map(float, q), strict=True)),
        )
        if dx is None or dy is None:
            return stats
        return stats.with_vectors(dx, dy, overwrite=overwrite_vectors)

    def with_vectors(self, dx: np.ndarray, dy: np.ndarray, *, overwrite: bool = False,
                     scratch: tuple[np.ndarray, np.ndarray] | None = None) -> SummaryStats:
        """These statistics with those of the error vectors (dx, dy) [m] of the same
        samples: the bias (mean vector) and the covariance (ddof=1).

        ``overwrite``: dx and dy are the caller's scratch arrays; the covariance centres
        them in place (as numpy's ``overwrite_input``: the same values, two fewer
        temporaries of the input's length), leaving them undefined. ``scratch``: two
        arrays of at least the vectors' length to centre them in instead (reused from
        call to call: no fresh pages). Either way the same values.
        """
        n = self.n
        if n == 0:
            return self
        bias_x, bias_y = float(np.mean(dx)), float(np.mean(dy))
        if n < 2:
            return replace(self, bias_x=bias_x, bias_y=bias_y)
        if overwrite:
            ux = np.subtract(dx, bias_x, out=dx)
            uy = np.subtract(dy, bias_y, out=dy)
        elif scratch is not None:
            ux = np.subtract(dx, bias_x, out=scratch[0][:n])
            uy = np.subtract(dy, bias_y, out=scratch[1][:n])
        else:
            ux = dx - bias_x
            uy = dy - bias_y
        return replace(self, bias_x=bias_x, bias_y=bias_y,
                       cov_xx=float(np.dot(ux, ux)) / (n - 1),
                       cov_xy=float(np.dot(ux, uy)) / (n - 1),
                       cov_yy=float(np.dot(uy, uy)) / (n - 1))

    def stats_dict(self) -> dict[str, float | None]:
        """The ``stats_m`` block of results.json (mean, std, median, max, rmse, p50..p999)."""
        keys = ("mean", "std", "median", "max", "rmse", *PERCENTILES)
        return {k: _f(getattr(self, k)) for k in keys}

    def to_dict(self) -> dict[str, Any]:
        """All fields, JSON-ready (non-finite values as None)."""
        return {k: (v if isinstance(v, int) else _f(v)) for k, v in asdict(self).items()}


def summarize_by_point(df: pd.DataFrame, value: str = "error_m", by: str = "point", *,
                       vectors: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> dict[str, SummaryStats]:
    """Location-specific statistics (ISO/IEC 18305): one :class:`SummaryStats` per point
    (or per value of another column ``by``, e.g. ``id``). ``vectors``: the frame's
    :func:`error_vectors`, when the caller has them already."""
    out: dict[str, SummaryStats] = {}
    if by not in df.columns or df.empty:
        return out
    vec = vectors if vectors is not None else error_vectors(df)
    runs = first_sight_runs(df[by])
    if runs is not None:
        names, spans = runs
    else:
        codes, names = pd.factorize(df[by], sort=False)
        spans = group_spans(codes, len(names))
    v = df[value].to_numpy()
    if vec is None:
        for name, s in zip(names, spans, strict=True):
            out[str(name)] = SummaryStats.from_values(v[s])
        return out
    dx, dy = vec
    longest = max((s.stop - s.start if isinstance(s, slice) else len(s) for s in spans),
                  default=0)
    scratch = (np.empty(longest), np.empty(longest))  # the groups' centred vectors, reused
    for name, s in zip(names, spans, strict=True):
        out[str(name)] = SummaryStats.from_values(v[s]).with_vectors(dx[s], dy[s],
                                                                     scratch=scratch)
    return out


def group_codes(labels: Any) -> tuple[np.ndarray, list[Any]]:
    """Group codes ``0 .. k - 1`` of ``labels`` (-1: missing) and the k group names: for a
    categorical (or a Series of one), the categories present, in category order, from the
    codes as they are (no string work); otherwise :func:`pandas.factorize` (order of first
    appearance)."""
    if isinstance(labels, pd.Series):
        labels = labels.array
    if isinstance(labels, pd.Categorical):
        codes = np.asarray(labels.codes)
        used = np.flatnonzero(np.bincount(codes[codes >= 0],
                                          minlength=len(labels.categories)))
        remap = np.full(len(labels.categories) + 1, -1, dtype=np.int64)  # [-1]: missing
        remap[used] = np.arange(used.size)
        return remap[codes], [labels.categories[k] for k in used]
    codes, names = pd.factorize(labels, sort=False)
    return np.asarray(codes), list(names)


#: Most segments whose gaps the ISO 18305 availability compacts in place, one by one.
COMPACT_MAX_SEGMENTS = 256

#: Most categories for which :func:`first_sight_codes` scans the codes once per category.
FIRST_SIGHT_MAX_CATEGORIES = 8


def first_sight_codes(labels: Any, *, compact: bool = False) -> tuple[np.ndarray, list[Any]]:
    """What :func:`pandas.factorize` gives (codes in order of first sight, -1 for missing,
    and the names), for a categorical of a few categories (the tags of a recording, the
    cameras of a detection stream) from its codes: a scan per category instead of hashing
    every row. ``compact``: those codes in the categorical's own integer type (int8 for up
    to 127 categories) instead of factorize's intp."""
    arr = labels.array if isinstance(labels, pd.Series) else labels
    if not isinstance(arr, pd.Categorical) or len(arr.categories) > FIRST_SIGHT_MAX_CATEGORIES:
        codes, names = pd.factorize(labels, sort=False)
        return np.asarray(codes), list(names)
    codes = np.asarray(arr.codes)
    first = []
    for k in range(len(arr.categories) if codes.size else 0):
        hit = codes == k
        at = int(hit.argmax())
        if hit[at]:
            first.append((at, k))
    order = [k for _, k in sorted(first)]
    remap = np.full(len(arr.categories) + 1, -1,  # [-1]: missing
                    dtype=codes.dtype if compact else np.intp)
    remap[order] = np.arange(len(order))
    return remap[codes], [arr.categories[k] for k in order]


def run_codes(values: np.ndarray) -> np.ndarray:
    """0-based run of each element of ``values``: a new run wherever an element differs
    from the one before (for sorted values, the code of each distinct value)."""
    run = np.zeros(values.size, dtype=np.int64)
    np.cumsum(values[1:] != values[:-1], out=run[1:])
    return run


def run_starts(values: np.ndarray) -> np.ndarray:
    """Index of the first element of each run of ``values`` (a run: equal neighbours)."""
    return np.flatnonzero(np.r_[True, values[1:] != values[:-1]]) if values.size else (
        np.zeros(0, dtype=np.intp))


def first_sight_runs(labels: pd.Series) -> tuple[list[Any], list[slice]] | None:
    """For a categorical whose every present category is one run of rows (static samples
    in time order: each GT point's window), without missing values: the categories in
    order of first sight and the slice of each, from the codes alone (what
    :func:`pandas.factorize` and :func:`group_spans` give, without hashing every row);
    None otherwise."""
    if not isinstance(labels.dtype, pd.CategoricalDtype) or labels.empty:
        return None
    codes = labels.cat.codes.to_numpy()
    starts = run_starts(codes)
    if starts.size > len(labels.cat.categories):  # a category comes back, or -1 runs
        return None
    first = codes[starts]
    if first.min() < 0 or np.unique(first).size != first.size:
        return None
    ends = np.r_[starts[1:], codes.size]
    cats = labels.cat.categories
    return ([cats[int(c)] for c in first],
            [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)])


def group_spans(codes: np.ndarray, n_groups: int) -> list[Any]:
    """The rows of each group ``0 .. n_groups - 1`` of ``codes`` (each group present; -1:
    none), in row order: slices when every group is one run (static samples in time order:
    no copies), else index arrays from one stable argsort."""
    starts = run_starts(codes)
    if starts.size == n_groups:  # as many runs as groups: one run each, no -1 run
        spans: list[Any] = [slice(0, 0)] * n_groups
        for a, b in zip(starts, np.r_[starts[1:], codes.size], strict=True):
            spans[int(codes[a])] = slice(int(a), int(b))
        return spans
    order = np.argsort(codes, kind="stable")
    bounds = np.searchsorted(codes[order], np.arange(n_groups + 1))
    return [order[bounds[k]:bounds[k + 1]] for k in range(n_groups)]


def point_position_sums(df: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per GT point: (count, sum t [s], sum x [m], sum y [m]) of aligned samples.

    Mergeable (add the arrays of the same point), so an engine can collect them per chunk;
    :func:`static_delta_from_sums` turns two configurations' sums into the static delta.
    Points in order of first sight.
    """
    if df.empty:
        return {}
    runs = first_sight_runs(df["point"])
    if runs is not None:  # one run per point: sequential sums of slices (bincount's order)
        values = [df[c].to_numpy(dtype="float64") for c in ("t_s", "x_m", "y_m")]
        return {str(p): np.array([float(s.stop - s.start),
                                  *(float(np.cumsum(v[s])[-1]) + 0.0 for v in values)])
                for p, s in zip(*runs, strict=True)}
    codes, names = pd.factorize(df["point"], sort=False)
    k = len(names)
    cols = [np.bincount(codes, minlength=k).astype("float64")]
    cols += [np.bincount(codes, df[c].to_numpy(dtype="float64"), minlength=k)
             for c in ("t_s", "x_m", "y_m")]
    arr = np.stack(cols, axis=1)
    return {str(p): arr[q] for q, p in enumerate(names)}


def merge_position_sums(*parts: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Sum per-point position sums of several chunks (see :func:`point_position_sums`)."""
    out: dict[str, np.ndarray] = {}
    for part in parts:
        for p, v in part.items():
            out[p] = out[p] + v if p in out else np.array(v, dtype="float64")
    return out


def static_delta_from_sums(
    a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Static CV-UWB delta (Eq. 3) from per-point position sums of a and b.

    Returns
    -------
    (DataFrame, dict)
        One row per GT point present in both, in b's order: ``t_s`` (mean time of b's
        samples), ``point``, ``delta_m`` [m]; and ``{"points_not_in_both": k}`` when some
        point is in only one of them.
    """
    common = [p for p in b if p in a]
    ma = {p: a[p][1:] / a[p][0] for p in common}
    mb = {p: b[p][1:] / b[p][0] for p in common}
    d = np.array([math.hypot(ma[p][1] - mb[p][1], ma[p][2] - mb[p][2]) for p in common],
                 dtype="float64")
    df = pd.DataFrame({"t_s": np.array([mb[p][0] for p in common], dtype="float64"),
                       "point": pd.Categorical(common, categories=common),
                       "delta_m": d})
    missing = len(set(a) ^ set(b))
    return df, ({"points_not_in_both": missing} if missing else {})


def static_delta(a: pd.DataFrame, b: pd.DataFrame) -> pd.DataFrame:
    """Static CV-UWB delta (Eq. 3): distance between per-point average positions.

    Parameters
    ----------
    a, b
        Aligned static samples of the two configurations (columns ``point, t_s, x_m,
        y_m``).

    Returns
    -------
    pandas.DataFrame
        One row per GT point present in both: ``point``, ``t_s`` (mean time of b's
        samples), ``delta_m`` [m].
    """
    return static_delta_from_sums(point_position_sums(a), point_position_sums(b))[0]


def mobile_delta(
    a: pd.DataFrame, b: pd.DataFrame, max_gap_s: float
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Mobile CV-UWB delta (Eq. 3) at each sample of ``b`` (UWB).

    ``a`` (CV) is interpolated at b's timestamps, never across a gap of ``a`` longer than
    ``max_gap_s`` [s] nor outside a's time span.

    Returns
    -------
    (DataFrame, dict)
        ``t_s``, ``point``, ``delta_m`` [m] per usable sample of b, and the counts of b's
        samples not used (``outside_a``, ``a_gap``).
    """
    tb = b["t_s"].to_numpy()
    xy, code = resample_positions(a, tb, max_gap_s)
    ok = code == OK
    d = np.hypot(xy[ok, 0] - b["x_m"].to_numpy()[ok], xy[ok, 1] - b["y_m"].to_numpy()[ok])
    pts = b["point"].to_numpy()[ok] if "point" in b.columns else np.full(int(ok.sum()), "")
    out = pd.DataFrame({"t_s": tb[ok], "point": pts, "delta_m": d})
    excluded = {}
    for reason, c in (("outside_a", 1), ("a_gap", 2)):
        n = int((code == c).sum())
        if n:
            excluded[reason] = n
    return out, excluded


# --------------------------------------------------------------------------- ISO/IEC 18305

#: Samples needed beside each other for an update interval to count (an id's samples in
#: one static window, or along one walk).
ISO_MIN_SAMPLES = 2


def _percentiles(v: np.ndarray, levels: tuple[float, ...]) -> list[float | None]:
    return [_f(float(q)) for q in np.percentile(v, levels)] if v.size else [None] * len(levels)


def _error_block(v: np.ndarray, prefix: str) -> dict[str, Any]:
    """n, mean, RMSE, <prefix>50, <prefix>95 and max of non-negative magnitudes [m]."""
    p50, p95 = _percentiles(v, (50.0, 95.0))
    return {"n": int(v.size), "mean_m": _f(float(v.mean())),
            "rmse_m": _f(math.sqrt(float(np.dot(v, v)) / v.size)),
            f"{prefix}50_m": p50, f"{prefix}95_m": p95, "max_m": _f(float(v.max()))}


@dataclass(frozen=True)
class Iso18305:
    """The ISO/IEC 18305 metric set of one configuration (results.json ``iso18305``).

    Attributes
    ----------
    horizontal
        2D error [m]: n, mean, RMSE, CE50, CE95 (the 50 % / 95 % circular error: percentiles
        of the horizontal error), max, bias (x, y) and covariance [m^2].
    vertical
        Height error ``z - z_gt`` [m] (n, bias, std, RMSE, VE50 / VE95 of its magnitude,
        max) when both sides have a height; else None.
    spatial
        3D error [m] (n, mean, RMSE, SE50 / SE95, max) when both sides have a height.
    latency
        ``t_rx_s - t_s`` [s] (n, mean, p50, p95, max) when the source has receive times.
    availability
        Received over expected updates per id and overall, the update rate [Hz] (declared
        on the source, or estimated from the median update interval) and the longest
        outage [s] (the longest interval between two updates of one id within one static
        window or one walk).
    floor_level
        Fraction of samples whose ``level`` equals the reference's ``level_gt`` when both
        exist.
    missing
        Why a block is None.
    """

    horizontal: Mapping[str, Any]
    vertical: Mapping[str, Any] | None
    spatial: Mapping[str, Any] | None
    latency: Mapping[str, Any] | None
    availability: Mapping[str, Any] | None
    floor_level: Mapping[str, Any] | None
    missing: Mapping[str, str]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite numbers as None)."""
        out: dict[str, Any] = {k: (None if v is None else dict(v)) for k, v in (
            ("horizontal", self.horizontal), ("vertical", self.vertical),
            ("spatial", self.spatial), ("latency", self.latency),
            ("availability", self.availability), ("floor_level", self.floor_level))}
        if self.missing:
            out["missing"] = dict(self.missing)
        return out


def iso18305(df: pd.DataFrame, stats: SummaryStats, *, update_rate_hz: float | None = None,
             static: bool = False) -> Iso18305:
    """The ISO/IEC 18305 metrics of an aligned errors frame (see :class:`Iso18305`).

    Parameters
    ----------
    df
        The configuration's per-sample rows (``t_s``, ``id``, ``error_m``, optional
        ``point``, ``z_m`` and ``z_gt_m``, ``t_rx_s``, ``level`` and ``level_gt``).
    stats
        Its summary statistics (the horizontal block reuses them).
    update_rate_hz
        The system's declared update rate [Hz]; None estimates it per id from the median
        update interval.
    static
        A static configuration: each run of one point is its own window (the time between
        windows is not an outage).

    Returns
    -------
    Iso18305
    """
    missing: dict[str, str] = {}
    hor = {"n": stats.n, "mean_m": _f(stats.mean), "rmse_m": _f(stats.rmse),
           "ce50_m": _f(stats.p50), "ce95_m": _f(stats.p95), "max_m": _f(stats.max),
           "bias_m": [_f(stats.bias_x), _f(stats.bias_y)],
           "cov_m2": [[_f(stats.cov_xx), _f(stats.cov_xy)], [_f(stats.cov_xy), _f(stats.cov_yy)]]}
    vertical = spatial = latency = floor = None
    if "z_m" in df.columns and "z_gt_m" in df.columns:
        dz = df["z_m"].to_numpy(dtype="float64") - df["z_gt_m"].to_numpy(dtype="float64")
        ok = np.isfinite(dz)
        if ok.any():
            d = dz[ok]
            a = np.abs(d)
            p50, p95 = _percentiles(a, (50.0, 95.0))
            vertical = {"n": int(d.size), "bias_m": _f(float(d.mean())),
                        "std_m": _f(float(d.std(ddof=1))) if d.size > 1 else None,
                        "rmse_m": _f(math.sqrt(float(np.dot(d, d)) / d.size)),
                        "ve50_m": p50, "ve95_m": p95, "max_m": _f(float(a.max()))}
            e3 = np.hypot(df["error_m"].to_numpy(dtype="float64")[ok], d)
            spatial = _error_block(e3, "se")
            if not ok.all():
                missing["vertical"] = f"{int((~ok).sum())} sample(s) without a height"
        else:
            missing["vertical"] = "no sample has a height on both sides"
    else:
        missing["vertical"] = ("no height in the " + ("ground truth" if "z_m" in df.columns
                                                     else "positions"))
    if "t_rx_s" in df.columns:
        lat = df["t_rx_s"].to_numpy(dtype="float64") - df["t_s"].to_numpy(dtype="float64")
        lat = lat[np.isfinite(lat)]
        if lat.size:
            p50, p95 = _percentiles(lat, (50.0, 95.0))
            latency = {"n": int(lat.size), "mean_s": _f(float(lat.mean())), "p50_s": p50,
                       "p95_s": p95, "max_s": _f(float(lat.max())),
                       "note": "receive time minus measurement time: includes any offset "
                               "between the two clocks"}
        else:
            missing["latency"] = "no sample has a receive time"
    else:
        missing["latency"] = "the source has no receive times (t_rx_s)"
    availability = _availability(df, update_rate_hz, static)
    if availability is None:
        missing["availability"] = "fewer than two updates per id in every segment"
    if "level" in df.columns and "level_gt" in df.columns:
        lv = np.asarray(df["level"].astype(str).to_numpy(), dtype=object)
        lg = df["level_gt"].to_numpy(dtype=object)
        has = np.asarray(pd.notna(lg), bool) & np.asarray(pd.notna(df["level"]), bool)
        if has.any():
            floor = {"n": int(has.sum()),
                     "fraction_correct": float(np.mean(lv[has] == lg[has].astype(str)))}
        else:
            missing["floor_level"] = "the reference has no level"
    else:
        missing["floor_level"] = "no level column in the positions and the reference"
    return Iso18305(hor, vertical, spatial, latency, availability, floor, missing)


def _availability(df: pd.DataFrame, update_rate_hz: float | None, static: bool
                  ) -> dict[str, Any] | None:
    """Received / expected updates (see :class:`Iso18305`).

    A segment is one id's samples (in a static configuration, one id's samples in one run
    of a point). The rows are sorted by (id, run, time) only if they are not already: a
    time-ordered recording of one tag, or of several, needs no lexicographic sort.
    """
    if df.empty:
        return None
    labels = df["id"] if "id" in df.columns else pd.Series([""] * len(df))
    codes = (labels.cat.codes.to_numpy() if isinstance(labels.dtype, pd.CategoricalDtype)
             else None)
    ids: np.ndarray | None  # None: one tag, code 0 on every row
    if codes is not None and codes.min() == codes.max() >= 0:  # one tag, none missing
        ids, names = None, [labels.cat.categories[int(codes[0])]]
    else:
        ids, names = first_sight_codes(labels)
    del codes
    pt = None
    if static and "point" in df.columns:
        point = df["point"]
        pt = (point.cat.codes.to_numpy() if isinstance(point.dtype, pd.CategoricalDtype)
              else pd.factorize(point)[0])
    t = df["t_s"].to_numpy(dtype="float64")
    t_sorted = bool(np.all(t[1:] >= t[:-1]))
    if t_sorted and len(names) == 1 and (ids is None or not (ids < 0).any()):
        # one id in time order (a recording of one tag): the segments are the runs of
        # the point (a static configuration's windows), without the (id, run) key
        del ids
        ts = t
        starts = run_starts(pt) if pt is not None else np.zeros(1, dtype=np.intp)
        id_of_seg = np.zeros(starts.size, dtype=np.int64)
    else:
        key = (np.zeros(t.size, dtype=np.int64) if ids is None
               else ids.astype(np.int64, copy=False))
        del ids
        n_run = 1
        if pt is not None:
            run = run_codes(pt)  # static windows: a new run where the point changes
            n_run = int(run[-1]) + 1
            key = key * n_run + run
            del run
        step = np.diff(key)
        if bool(np.all((step > 0) | ((step == 0) & (t[1:] >= t[:-1])))):
            ks, ts = key, t  # already in (id, run, time) order
        else:
            order = (np.argsort(key, kind="stable") if t_sorted else np.lexsort((t, key)))
            ks, ts = key[order], t[order]
            del order
        del step
        starts = run_starts(ks)
        id_of_seg = ks[starts] // n_run  # non-decreasing
    del pt
    n = ts.size
    ends = np.r_[starts[1:], n]  # one past each segment's last row
    count = ends - starts
    span = ts[ends - 1] - ts[starts]
    # the gaps between consecutive samples of one segment, segment after segment: the
    # gaps before segment s are starts[s] - s. A few segments (a static configuration's
    # windows) are compacted in place, each moved left past the gaps between segments:
    # no second array of the differences; many (tracks) by a mask.
    gaps = np.diff(ts)
    if starts.size <= COMPACT_MAX_SEGMENTS:
        for seg in range(1, starts.size):
            a, b = int(starts[seg]), int(ends[seg]) - 1  # this segment's gaps: gaps[a:b]
            gaps[a - seg:b - seg] = gaps[a:b]
        gaps = gaps[:max(n - starts.size, 0)]
    else:
        same = np.ones(gaps.size, dtype=bool)
        same[starts[1:] - 1] = False
        gaps = gaps[same]
        del same
    if gaps.size == 0:
        return None
    gap_start = starts - np.arange(starts.size)
    gap_end = np.r_[gap_start[1:], gaps.size]
    per_id: dict[str, Any] = {}
    tot_rx = tot_exp = 0.0
    for k, name in enumerate(names):
        s0, s1 = np.searchsorted(id_of_seg, [k, k + 1])
        if s1 <= s0:
            continue
        g = gaps[gap_start[s0]:gap_end[s1 - 1]]
        if g.size == 0:
            continue
        # g is this id's part of our gaps: the median may partition it in place
        rate = (float(update_rate_hz) if update_rate_hz
                else 1.0 / float(np.median(g, overwrite_input=True)))
        enough = count[s0:s1] >= ISO_MIN_SAMPLES
        rx = int(count[s0:s1][enough].sum())
        expected = float(np.sum(np.floor(span[s0:s1][enough] * rate + 1e-9) + 1.0))
        tot_rx += rx
        tot_exp += expected
        per_id[str(name)] = {"received": rx, "expected": expected,
                             "availability": rx / expected, "rate_hz": rate,
                             "longest_outage_s": float(g.max())}
    if not per_id:
        return None
    return {"availability": tot_rx / tot_exp if tot_exp else None,
            "rate_source": "declared" if update_rate_hz else "median update interval",
            "rate_hz": (float(update_rate_hz) if update_rate_hz
                        else float(np.median([v["rate_hz"] for v in per_id.values()]))),
            "longest_outage_s": max(v["longest_outage_s"] for v in per_id.values()),
            "per_id": per_id,
            "note": "expected updates: rate x span of each id's samples in each static "
                    "window or walk, plus one; outages at the ends of a span are not seen"}
