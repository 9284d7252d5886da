"""Alignment of RTLS samples with ground truth (paper Fig. 8).

- static: each sample gets the GT point of the window it falls in (half-open windows);
- mobile along a route: GT interpolated linearly in time between passage times;
- mobile against a reference trajectory: the reference interpolated at each sample time,
  never extrapolated and never across reference gaps longer than ``max_gap_s``;
- CV -> UWB resampling for the CV-UWB delta, with the same gap rule.

Every function returns the aligned samples and a ``{reason: count}`` dict of the samples
that were not used; nothing is dropped without being counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.schema import constant_view, with_columns

#: Reason codes of :func:`interp_at`.
OK, OUTSIDE, GAP = 0, 1, 2


@dataclass(frozen=True)
class Route:
    """A walked route: polyline vertices and the time each vertex was passed.

    Attributes
    ----------
    points
        GT point names in walking order (a point may repeat: there and back).
    xy_m
        (K, 2) vertex coordinates [m].
    t_s
        (K,) passage times [s], strictly increasing.
    """

    points: tuple[str, ...]
    xy_m: np.ndarray
    t_s: np.ndarray

    @property
    def length_m(self) -> float:
        """Polyline length [m]."""
        return float(np.hypot(*np.diff(self.xy_m, axis=0).T).sum())

    def position_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolate the GT position at times ``t`` [s] (linear in time between vertices).

        Returns
        -------
        (x, y, inside)
            Coordinates [m] and a mask of the samples within the route's time span.
        """
        t = np.asarray(t, dtype="float64")
        z = np.interp(t, self.t_s, self.xy_m[:, 0] + 1j * self.xy_m[:, 1])
        x, y = z.real.copy(), z.imag.copy()
        inside = (t >= self.t_s[0]) & (t <= self.t_s[-1])
        return x, y, inside

    @classmethod
    def constant_speed(
        cls, points: Sequence[str], gt: pd.DataFrame, t_start_s: float, t_end_s: float
    ) -> Route:
        """Build a route walked at constant speed from ``t_start_s`` to ``t_end_s`` [s]."""
        xy = xy_of(points, gt)
        seg = np.hypot(*np.diff(xy, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] <= 0:
            raise InputError("route has zero length", field="route")
        if not t_end_s > t_start_s:
            raise InputError("route t_end_s must be after t_start_s", field="route.t_end_s")
        t = t_start_s + (t_end_s - t_start_s) * cum / cum[-1]
        if np.any(np.diff(t) <= 0):
            raise InputError("a constant-speed route cannot stay on a point (repeated vertex)",
                             field="route.points")
        return cls(tuple(points), xy, t)


def xy_of(names: Sequence[str], gt: pd.DataFrame) -> np.ndarray:
    """(K, 2) coordinates [m] of the GT points ``names`` (in that order)."""
    idx = gt.set_index("point")
    return idx.loc[list(names), ["x_m", "y_m"]].to_numpy(dtype="float64")


def apply_window(
    pos: pd.DataFrame, window: tuple[float, float] | None
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Keep samples with ``t_start_s <= t_s <= t_end_s``; count the others."""
    if window is None:
        return pos, {}
    t = pos["t_s"].to_numpy()
    keep = (t >= window[0]) & (t <= window[1])
    n_out = int((~keep).sum())
    return (pos[keep].reset_index(drop=True), {"outside_window": n_out} if n_out else {})


def filter_ids(
    pos: pd.DataFrame, ids: tuple[str, ...] | None
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Keep samples whose ``id`` is in ``ids`` (all if None); count the others."""
    if ids is None:
        return pos, {}
    keep = np.asarray(pos["id"].isin(ids))
    n_out = int((~keep).sum())
    return pos[keep].reset_index(drop=True), ({"other_id": n_out} if n_out else {})


def align_static(
    pos: pd.DataFrame, windows: pd.DataFrame, points: pd.DataFrame, *, consume: bool = False
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Give each sample the GT point of the static window it falls in.

    Parameters
    ----------
    pos
        Positions frame (sorted or not).
    windows
        ``point, t_start_s, t_end_s``, sorted and non-overlapping (see
        :func:`rtls_eval.io.groundtruth.read_windows`); windows are half-open.
    points
        Ground-truth points.
    consume
        The caller hands ``pos`` over: its columns are removed as the rows inside the
        windows are copied out, so that the whole source and its copy never coexist
        (``pos`` is left without columns when a copy is made).

    Returns
    -------
    (DataFrame, dict)
        The samples inside a window with ``point, x_gt_m, y_gt_m`` added, and
        ``{"outside_static_windows": n}``.
    """
    t = pos["t_s"].to_numpy()
    n_all = t.size
    t0 = windows["t_start_s"].to_numpy()
    t1 = windows["t_end_s"].to_numpy()
    names = list(points["point"])
    wcode = pd.Index(names).get_indexer(windows["point"])  # window -> point index
    edges = _window_edges(t, t0, t1)
    if edges is not None:  # time-sorted: each window is one run of rows
        i0, i1 = edges
        del t  # (a consumed t_s column is freed once copied)
        runs = [slice(int(a), int(b)) for a, b in zip(i0, i1, strict=True) if b > a]
        n_in = int(np.sum(i1 - i0))
        out = (pos.reset_index(drop=True) if n_in == n_all
               else _take(pos, None, runs=runs, consume=consume))

        def per_sample(values: np.ndarray) -> np.ndarray:
            return np.repeat(values[wcode], i1 - i0)  # each window's value over its run
    else:
        kin, inside = window_index(t, t0, t1)
        del t
        n_in = int(kin.size)
        out = _take(pos, inside, consume=consume)

        def per_sample(values: np.ndarray) -> np.ndarray:
            return values[wcode[kin]]
    # the points' codes in the integer type the Categorical keeps (int8 for up to 126
    # points): no 8-byte code per sample on the way
    code = per_sample(np.arange(len(names), dtype=_code_type(len(names))))
    out = with_columns(out, point=pd.Categorical.from_codes(code, categories=names),
                       x_gt_m=per_sample(points["x_m"].to_numpy(dtype="float64")),
                       y_gt_m=per_sample(points["y_m"].to_numpy(dtype="float64")))
    if "z_m" in points.columns and np.isfinite(points["z_m"].to_numpy(dtype="float64")).any():
        out = with_columns(out, z_gt_m=per_sample(points["z_m"].to_numpy(dtype="float64")))
    if "level" in points.columns and "level" in out.columns:
        out = with_columns(out, level_gt=per_sample(points["level"].to_numpy(dtype=object)))
    n_out = n_all - n_in
    return out, ({"outside_static_windows": n_out} if n_out else {})


def window_index(
    t: np.ndarray, t0: np.ndarray, t1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Window of each sample for sorted, non-overlapping half-open windows [t0, t1).

    Returns
    -------
    (k, inside)
        The window index of each sample inside a window (in sample order) and the mask of
        those samples. For time-sorted samples only the window edges are searched.
    """
    if t.size and bool(np.all(t[1:] >= t[:-1])):
        i0 = np.searchsorted(t, t0, side="left")
        i1 = np.searchsorted(t, t1, side="left")
        delta = np.zeros(t.size + 1, dtype=np.int8)
        np.add.at(delta, i0, 1)
        np.add.at(delta, i1, -1)
        inside = np.cumsum(delta[:-1], dtype=np.int8).astype(bool)
        k = np.repeat(np.arange(t0.size), i1 - i0)
        return k, inside
    k = np.searchsorted(t0, t, side="right") - 1
    inside = k >= 0
    kk = np.where(inside, k, 0)
    inside &= t < t1[kk]
    return kk[inside], inside


def _window_edges(t: np.ndarray, t0: np.ndarray, t1: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """For time-sorted ``t``: the first and one-past-last row of each window [t0, t1)
    (sorted, non-overlapping windows); None if ``t`` is not sorted."""
    if not (t.size and bool(np.all(t[1:] >= t[:-1]))):
        return None
    return np.searchsorted(t, t0, side="left"), np.searchsorted(t, t1, side="left")


def _code_type(n_categories: int) -> type[np.signedinteger[Any]]:
    """The integer type pandas keeps the codes of ``n_categories`` categories in."""
    for kind in (np.int8, np.int16, np.int32):
        if n_categories < np.iinfo(kind).max:
            return kind
    return np.int64


def take_rows(df: pd.DataFrame, index: np.ndarray) -> pd.DataFrame:
    """Rows ``index`` of ``df`` as a new frame, column by column with numpy."""
    cols: dict[str, object] = {}
    for c in df.columns:
        s = df[c]
        if isinstance(s.dtype, pd.CategoricalDtype):
            cols[c] = pd.Categorical.from_codes(s.cat.codes.to_numpy()[index], dtype=s.dtype,
                                                validate=False)
        else:
            a = s.to_numpy()
            same = constant_view(a, len(index))
            cols[c] = a[index] if same is None else same
    return pd.DataFrame(cols, copy=False)


def _take(df: pd.DataFrame, mask: np.ndarray | None, runs: list[slice] | None = None,
          *, consume: bool = False) -> pd.DataFrame:
    """Rows of ``df`` where ``mask``, or in the ascending, disjoint ranges ``runs`` (then
    ``mask`` is not used), as a new frame, column by column with numpy (much faster than a
    DataFrame take on frames of unconsolidated columns; ranges are copied, not masked).

    ``consume``: each column is removed from ``df`` once copied (when the caller holds no
    other reference to it, its memory is freed before the next column is copied)."""
    if runs is None:
        assert mask is not None
        if mask.all():
            return df.reset_index(drop=True)
        n_out = int(np.count_nonzero(mask))
    else:
        n_out = sum(r.stop - r.start for r in runs)

    def pick(a: np.ndarray) -> np.ndarray:
        same = constant_view(a, n_out)
        if same is not None:  # a missing z stays a view that takes no memory
            return same
        if runs is not None:
            return np.concatenate([a[r] for r in runs]) if runs else a[:0]
        assert mask is not None
        return a[mask]

    cols: dict[str, object] = {}
    for c in list(df.columns):
        s = df[c]
        if isinstance(s.dtype, pd.CategoricalDtype):
            cols[c] = pd.Categorical.from_codes(pick(s.cat.codes.to_numpy()), dtype=s.dtype,
                                                validate=False)
        else:
            cols[c] = pick(s.to_numpy())
        if consume:
            del s, df[c]
    return pd.DataFrame(cols, copy=False)


def nearest_point(x: np.ndarray, y: np.ndarray, points: pd.DataFrame) -> pd.Categorical:
    """Name of the GT point nearest to each (x, y) [m] (for location-specific statistics)."""
    px = points["x_m"].to_numpy()
    py = points["y_m"].to_numpy()
    names = list(points["point"])
    best = np.zeros(len(x), dtype=np.intp)
    if names:
        best_d = np.full(len(x), np.inf)
        for j in range(len(names)):  # loop over points (few), vectorised over samples
            d = (x - px[j]) ** 2 + (y - py[j]) ** 2
            better = d < best_d
            best[better] = j
            best_d[better] = d[better]
    return pd.Categorical.from_codes(best, categories=names or [""])


def align_route(
    pos: pd.DataFrame, route: Route, points: pd.DataFrame
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Interpolate the GT position along ``route`` at each sample time (paper Fig. 8).

    Samples before the first or after the last passage time are counted as
    ``outside_route``. ``point`` is the route point nearest to the interpolated GT position.
    """
    t = pos["t_s"].to_numpy()
    sel = within(t, route.t_s[0], route.t_s[-1])
    out = pos.iloc[sel].reset_index(drop=True)
    ti = t[sel]
    # One complex interpolation gives x (real) and y (imaginary) in a single pass.
    z = np.interp(ti, route.t_s, route.xy_m[:, 0] + 1j * route.xy_m[:, 1])
    out = with_columns(out, x_gt_m=z.real.copy(), y_gt_m=z.imag.copy())
    # Location-specific statistics: the nearer (in time) end of the segment being walked.
    mid = 0.5 * (route.t_s[1:] + route.t_s[:-1])
    names = list(dict.fromkeys(route.points))
    vcode = pd.Index(names).get_indexer(list(route.points)).astype(np.int16)
    if isinstance(sel, slice):  # sorted: the vertex is constant over contiguous runs
        edges = np.searchsorted(ti, mid, side="left")
        codes = np.repeat(vcode, np.diff(edges, prepend=0, append=ti.size))
    else:
        codes = vcode[np.searchsorted(mid, ti, side="right")]
    out = with_columns(out, point=pd.Categorical.from_codes(
        codes, dtype=pd.CategoricalDtype(names), validate=False))
    n_out = len(t) - len(ti)
    return out, ({"outside_route": n_out} if n_out else {})


def within(t: np.ndarray, lo: float, hi: float) -> slice | np.ndarray:
    """Selector of the samples with ``lo <= t <= hi``: a slice when ``t`` is sorted (as
    readers return it; no copy), a boolean mask otherwise."""
    if t.size and bool(np.all(t[1:] >= t[:-1])):
        return slice(int(np.searchsorted(t, lo, "left")), int(np.searchsorted(t, hi, "right")))
    return (t >= lo) & (t <= hi)


def interp_at(
    t_ref: np.ndarray, values: np.ndarray, t: np.ndarray, max_gap_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of ``values`` (M, k) sampled at ``t_ref`` at times ``t``.

    No extrapolation outside ``[t_ref[0], t_ref[-1]]`` and no interpolation across a gap
    between consecutive reference samples longer than ``max_gap_s`` [s].

    Parameters
    ----------
    t_ref
        (M,) strictly increasing reference times [s].
    values
        (M, k) reference values.
    t
        (N,) query times [s].
    max_gap_s
        Longest reference gap bridged [s].

    Returns
    -------
    (out, code)
        (N, k) interpolated values (NaN where not available) and (N,) int8 reason codes:
        :data:`OK`, :data:`OUTSIDE`, :data:`GAP`.
    """
    t_ref = np.asarray(t_ref, dtype="float64")
    values = np.asarray(values, dtype="float64")
    t = np.asarray(t, dtype="float64")
    m = t_ref.size
    if m >= 2 and t.size and bool(np.all(t[1:] >= t[:-1])):
        return _interp_sorted(t_ref, values, t, max_gap_s)
    j = np.searchsorted(t_ref, t, side="right")  # t_ref[j-1] <= t < t_ref[j]
    exact_last = t == t_ref[-1]
    j = np.where(exact_last, m - 1, j)
    outside = (j == 0) | (j >= m)
    jj = np.clip(j, 1, m - 1)
    t0 = t_ref[jj - 1]
    t1 = t_ref[jj]
    gap = ~outside & ((t1 - t0) > max_gap_s)
    w = (t - t0) / (t1 - t0)
    out = values[jj - 1] + w[:, None] * (values[jj] - values[jj - 1])
    code = np.zeros(t.size, dtype=np.int8)
    code[outside] = OUTSIDE
    code[gap] = GAP
    out[code != OK] = np.nan
    return out, code


def _interp_sorted(t_ref: np.ndarray, values: np.ndarray, t: np.ndarray, max_gap_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interp_at` for time-sorted queries (as readers return them): ``np.interp``
    per column (a C loop that walks both sorted arrays) and the few reference gaps located
    by searching their ends, instead of a binary search and gathers per sample. Same
    bracketing: a query in ``[t_ref[k], t_ref[k + 1])`` of a gap interval k is GAP, and so
    is ``t == t_ref[-1]`` when the last interval is a gap."""
    m = t_ref.size
    out = np.empty((t.size, values.shape[1]))
    for c in range(values.shape[1]):
        out[:, c] = np.interp(t, t_ref, values[:, c])
    code = np.zeros(t.size, dtype=np.int8)
    lo = int(np.searchsorted(t, t_ref[0], side="left"))
    hi = int(np.searchsorted(t, t_ref[-1], side="right"))
    code[:lo] = OUTSIDE
    code[hi:] = OUTSIDE
    gaps = np.flatnonzero(np.diff(t_ref) > max_gap_s)
    if gaps.size:
        a = np.searchsorted(t, t_ref[gaps], side="left")
        b = np.searchsorted(t, t_ref[gaps + 1], side="left")
        if gaps[-1] == m - 2:  # the last reference time belongs to the last interval
            b[-1] = hi
        for i0, i1 in zip(a, b, strict=True):
            code[i0:i1] = GAP
    out[code != OK] = np.nan
    return out, code


def align_trajectory(
    pos: pd.DataFrame, traj: pd.DataFrame, max_gap_s: float, points: pd.DataFrame | None = None
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Interpolate a reference trajectory at each sample time.

    Samples outside the reference's time span are counted as ``outside_reference``, those
    inside a reference gap longer than ``max_gap_s`` [s] as ``reference_gap``.
    """
    xy, code = interp_at(traj["t_s"].to_numpy(), traj[["x_m", "y_m"]].to_numpy(),
                         pos["t_s"].to_numpy(), max_gap_s)
    ok = code == OK
    out = _take(pos, ok)
    gx, gy = xy[ok, 0], xy[ok, 1]
    if points is not None and len(points):
        point = nearest_point(gx, gy, points)
    else:
        point = pd.Categorical.from_codes(np.zeros(len(out), np.int8), categories=[""])
    out = with_columns(out, x_gt_m=gx, y_gt_m=gy, point=point)
    if "z_m" in traj.columns and np.isfinite(traj["z_m"].to_numpy(dtype="float64")).any():
        z, _ = interp_at(traj["t_s"].to_numpy(), traj[["z_m"]].to_numpy(dtype="float64"),
                         out["t_s"].to_numpy(), max_gap_s)
        out = with_columns(out, z_gt_m=z[:, 0])
    excluded = {}
    for reason, c in (("outside_reference", OUTSIDE), ("reference_gap", GAP)):
        n = int((code == c).sum())
        if n:
            excluded[reason] = n
    return out, excluded


def resample_positions(
    a: pd.DataFrame, t: np.ndarray, max_gap_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate the positions ``a`` (one person) at times ``t`` (CV -> UWB, Fig. 8).

    Returns
    -------
    (xy, code)
        (N, 2) positions [m] (NaN where unavailable) and :func:`interp_at` reason codes.
    """
    a = a.sort_values("t_s", kind="stable")
    ta = a["t_s"].to_numpy()
    xy = a[["x_m", "y_m"]].to_numpy()
    # Several detections in one frame (duplicate time): use their mean.
    if ta.size > 1 and np.any(np.diff(ta) == 0):
        g = a.groupby("t_s", sort=True)[["x_m", "y_m"]].mean()
        ta = g.index.to_numpy(dtype="float64")
        xy = g.to_numpy()
    if ta.size < 2:
        return np.full((len(t), 2), np.nan), np.full(len(t), OUTSIDE, dtype=np.int8)
    return interp_at(ta, xy, t, max_gap_s)
