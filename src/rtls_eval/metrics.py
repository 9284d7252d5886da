"""Errors (paper Eq. 1-2), the CV-UWB delta (Eq. 3) and summary statistics.

Conventions, fixed throughout: ``std`` is the sample standard deviation (ddof=1);
percentiles use numpy's default linear interpolation between order statistics
(Hyndman-Fan type 7); RMSE is sqrt(mean(error^2)).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.align import OK, resample_positions
from rtls_eval.schema import with_columns

#: Percentile levels reported by :class:`SummaryStats` [%] and their JSON keys.
PERCENTILES: Mapping[str, float] = {
    "p50": 50.0, "p75": 75.0, "p90": 90.0, "p95": 95.0, "p99": 99.0, "p999": 99.9,
}


def add_errors(df: pd.DataFrame) -> pd.DataFrame:
    """Add ``dx_m``, ``dy_m`` and the 2D Euclidean error ``error_m`` [m] (Eq. 1-2)."""
    dx = df["x_m"].to_numpy() - df["x_gt_m"].to_numpy()
    dy = df["y_m"].to_numpy() - df["y_gt_m"].to_numpy()
    return with_columns(df, dx_m=dx, dy_m=dy, error_m=np.hypot(dx, dy))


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
        cls, err: np.ndarray, dx: np.ndarray | None = None, dy: np.ndarray | None = None
    ) -> SummaryStats:
        """Compute the statistics of error magnitudes ``err`` and error vectors (dx, dy)."""
        err = np.asarray(err, dtype="float64")
        n = int(err.size)
        if n == 0:
            nan = math.nan
            return cls(0, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
        q = np.percentile(err, list(PERCENTILES.values()))
        mean = float(err.mean())
        ssq = float(np.dot(err, err))
        std = math.sqrt(max(ssq - n * mean * mean, 0.0) / (n - 1)) if n > 1 else math.nan
        if n > 1 and std < 0.1 * abs(mean):  # one pass would lose > 1e-14: use two

            std = float(err.std(ddof=1))
        extra: dict[str, float] = {}
        if dx is not None and dy is not None:
            extra["bias_x"] = float(np.mean(dx))
            extra["bias_y"] = float(np.mean(dy))
            if n > 1:
                ux = dx - extra["bias_x"]
                uy = dy - extra["bias_y"]
                extra.update(cov_xx=float(np.dot(ux, ux)) / (n - 1),
                             cov_xy=float(np.dot(ux, uy)) / (n - 1),
                             cov_yy=float(np.dot(uy, uy)) / (n - 1))
        return cls(
            n=n, mean=mean, std=std, median=float(q[0]), max=float(err.max()),
            rmse=math.sqrt(ssq / n),
            **dict(zip(PERCENTILES, map(float, q), strict=True)), **extra,
        )

    def stats_dict(self) -> dict[str, float | None]:
        """The ``stats_m`` block of results.json (mean, std, median, max, rmse, p50..p999)."""
        keys = ("mean", "std", "median", "max", "rmse", *PERCENTILES)
        return {k: _f(getattr(self, k)) for k in keys}

    def to_dict(self) -> dict[str, Any]:
        """All fields, JSON-ready (non-finite values as None)."""
        return {k: (v if isinstance(v, int) else _f(v)) for k, v in asdict(self).items()}


def summarize_by_point(df: pd.DataFrame, value: str = "error_m", by: str = "point"
                       ) -> dict[str, SummaryStats]:
    """Location-specific statistics (ISO/IEC 18305): one :class:`SummaryStats` per point
    (or per value of another column ``by``, e.g. ``id``)."""
    out: dict[str, SummaryStats] = {}
    if by not in df.columns or df.empty:
        return out
    has_vec = "dx_m" in df.columns
    codes, names = pd.factorize(df[by], sort=False)
    v = df[value].to_numpy()
    dx = df["dx_m"].to_numpy() if has_vec else None
    dy = df["dy_m"].to_numpy() if has_vec else None
    change = np.flatnonzero(codes[1:] != codes[:-1]) + 1
    if change.size + 1 == len(names):
        # Each point is one contiguous run (static samples in time order): slice, no copy.
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [codes.size]])
        order = None
        spans = {int(codes[a]): slice(int(a), int(b)) for a, b in zip(starts, ends,
                                                                      strict=True)}
    else:
        order = np.argsort(codes, kind="stable")
        bounds = np.searchsorted(codes[order], np.arange(len(names) + 1))
        v = v[order]
        dx = None if dx is None else dx[order]
        dy = None if dy is None else dy[order]
        spans = {k: slice(int(bounds[k]), int(bounds[k + 1])) for k in range(len(names))}
    for k, name in enumerate(names):  # loop over points, vectorised within
        s = spans[k]
        out[str(name)] = SummaryStats.from_values(
            v[s], None if dx is None else dx[s], None if dy is None else dy[s]
        )
    return out


def point_position_sums(df: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per GT point: (count, sum t [s], sum x [m], sum y [m]) of aligned samples.

    Mergeable (add the arrays of the same point), so an engine can collect them per chunk;
    :func:`static_delta_from_sums` turns two configurations' sums into the static delta.
    Points in order of first sight.
    """
    if df.empty:
        return {}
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
