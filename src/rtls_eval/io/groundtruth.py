"""Ground truth: surveyed points, static windows, routes and reference trajectories.

Two kinds of ground truth are supported, as in ISO/IEC 18305: surveyed points (a person
stands on a point during a time window, or walks a route through the points) and a
reference trajectory recorded by a more accurate system (motion capture, RTK, a total
station in tracking mode).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from rtls_eval.align import Route, xy_of
from rtls_eval.exceptions import InputError, InputWarning, quote
from rtls_eval.io.dialect import TableOptions
from rtls_eval.io.motchallenge import read_motchallenge_table
from rtls_eval.io.poses import POSE_TABLES, ROTATION_COLUMNS
from rtls_eval.io.registry import origin_offsets
from rtls_eval.io.rosbag import read_bag_table
from rtls_eval.io.tabular import (
    labels,
    missing_column,
    numeric,
    read_table,
    resolve_columns,
    row_label,
    times_to_seconds,
)
from rtls_eval.io.tum import read_tum_table
from rtls_eval.schema import Unit, length_factor, require_columns, time_factor
from rtls_eval.validate import MAX_COORDINATE_M, raise_first, row_faults, usable
from rtls_eval.validate import describe as describe_faults


def read_points(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    length_unit: Unit = "m",
    origin_m: Sequence[float] | None = None,
    options: TableOptions | None = None,
) -> pd.DataFrame:
    """Read surveyed ground-truth points.

    Parameters
    ----------
    path
        CSV/Parquet with columns ``point, x_m, y_m[, z_m][, level]`` (or mapped by
        ``columns``).
    length_unit
        Unit of the coordinates (m, cm, mm, or metres per unit).
    origin_m
        ``[x, y]`` or ``[x, y, z]`` added to the coordinates after their unit [m].
    options
        The table's dialect (header, names, delimiter, ...).

    Returns
    -------
    pandas.DataFrame
        ``point`` (str), ``x_m``, ``y_m``, ``z_m`` [m] (NaN if absent), one row per point.

    Raises
    ------
    InputError
        Missing columns, non-numeric or NaN coordinates, duplicate point names.
    """
    raw = read_table(path, options)
    cmap = resolve_columns(raw, columns, path=path, required=("point", "x_m", "y_m"),
                           mappable=("point", "x_m", "y_m", "z_m", "level"))
    lf = length_factor(length_unit, path=str(path))
    shift = origin_offsets(origin_m)
    out = pd.DataFrame({"point": raw[cmap["point"]].astype(str).str.strip()})
    for c in ("x_m", "y_m", "z_m"):
        out[c] = (numeric(raw, cmap[c], path=path, field=cmap[c]) * lf + shift[c]
                  if c in cmap else np.nan)
    if "level" in cmap:  # the floor of each point (ISO/IEC 18305 floor detection)
        out["level"] = raw[cmap["level"]].astype(str).str.strip()
    for c in ("x_m", "y_m", "z_m"):  # a surveyed point is never skipped: an error
        v = out[c].to_numpy(dtype="float64")
        broken = ~usable(v)
        if c == "z_m":  # a NaN height is no height, not a fault
            broken &= ~np.isnan(v)
        bad = np.flatnonzero(broken)
        if bad.size:
            what = ("missing coordinate" if np.isnan(v[bad[0]]) else
                    f"unusable coordinate {v[bad[0]]!r} (infinite, or beyond "
                    f"{MAX_COORDINATE_M:g} m)")
            raise InputError(f"{what} of a ground-truth point", path=path,
                             line=row_label(path, int(bad[0])), field=cmap[c])
    dup = out["point"].duplicated(keep="first").to_numpy()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise InputError(f"point {quote(out['point'].iloc[i])} defined twice", path=path,
                         line=row_label(path, i), field=cmap["point"])
    if out.empty:
        raise InputError("no ground-truth points", path=path)
    return out.reset_index(drop=True)


def check_points_known(
    names: Sequence[str], points: pd.DataFrame, *, path: str | Path, field: str = "point"
) -> None:
    """Raise :class:`InputError` if a point named in ``names`` is not in ``points``."""
    known = set(points["point"])
    for i, name in enumerate(names):
        if name not in known:
            raise InputError(
                f"point {quote(name)} is not in the ground-truth points file "
                f"(known: {', '.join(sorted(known))})",
                path=path,
                line=row_label(path, i),
                field=field,
            )


def read_windows(
    path: str | Path, points: pd.DataFrame, *, time_unit: Unit = "s", offset_s: float = 0.0
) -> pd.DataFrame:
    """Read static windows: when a person (or tripod) stood on each point.

    Parameters
    ----------
    path
        CSV/Parquet with ``point, t_start_s, t_end_s``, and optionally ``id``: who stood
        there (several people on different points at once; each source id is then
        compared with its own windows). A window is half-open, ``t_start_s <= t < t_end_s``.
    points
        Ground-truth points, to check names.
    time_unit
        Unit of the times.
    offset_s
        Added to every time [s].

    Returns
    -------
    pandas.DataFrame
        ``point``, ``t_start_s``, ``t_end_s`` (and ``id``) sorted by start.

    Raises
    ------
    InputError
        Unknown point, end not after start, overlapping windows of one person (naming
        both lines), an empty id.
    """
    raw = read_table(path)
    require_columns(raw, ("point", "t_start_s", "t_end_s"), path=str(path))
    names = raw["point"].astype(str).str.strip().tolist()
    check_points_known(names, points, path=path)
    t0 = times_to_seconds(raw, "t_start_s", time_unit, path=path) + offset_s
    t1 = times_to_seconds(raw, "t_end_s", time_unit, path=path) + offset_s
    for arr, col in ((t0, "t_start_s"), (t1, "t_end_s")):
        bad = np.flatnonzero(np.isnan(arr))
        if bad.size:
            raise InputError("missing time", path=path, line=row_label(path, int(bad[0])),
                             field=col)
    bad = np.flatnonzero(t1 <= t0)
    if bad.size:
        raise InputError("window ends before it starts (t_end_s <= t_start_s)", path=path,
                         line=row_label(path, int(bad[0])), field="t_end_s")
    who = None
    if "id" in raw.columns:
        who = raw["id"].astype("string").str.strip().to_numpy(dtype=object, na_value="")
        bad = np.flatnonzero(who == "")
        if bad.size:
            raise InputError("empty id (a window file with an id column names who stood on "
                             "every window)", path=path, line=row_label(path, int(bad[0])),
                             field="id")
    order = np.argsort(t0, kind="stable")
    groups = [order] if who is None else [order[who[order] == w] for w in pd.unique(who)]
    for g in groups:
        s0, s1 = t0[g], t1[g]
        over = np.flatnonzero(s0[1:] < s1[:-1])
        if over.size:
            a, b = int(g[over[0]]), int(g[over[0] + 1])
            whose = "" if who is None else f" of id {who[a]!r}"
            raise InputError(
                f"windows{whose} overlap: line {row_label(path, a)} ({names[a]}) and line "
                f"{row_label(path, b)} ({names[b]})",
                path=path, line=row_label(path, b), field="t_start_s",
            )
    out = pd.DataFrame({"point": [names[i] for i in order], "t_start_s": t0[order],
                        "t_end_s": t1[order]})
    if who is not None:
        out["id"] = pd.Categorical(who[order])
    return out


def read_route(
    path: str | Path,
    points: pd.DataFrame,
    *,
    time_unit: Unit = "s",
    offset_s: float = 0.0,
    t_start_s: float | None = None,
    t_end_s: float | None = None,
) -> Route:
    """Read a route: ordered points with the time each was passed.

    Parameters
    ----------
    path
        CSV/Parquet with ``point, t_s`` (passage times), or just ``point`` when
        ``t_start_s`` and ``t_end_s`` give a constant walking speed along the polyline.
    points
        Ground-truth points.
    time_unit, offset_s
        Unit of the times, and a clock offset [s] added to them.

    Raises
    ------
    InputError
        Unknown point, fewer than two vertices, passage times not strictly increasing.
    """
    raw = read_table(path)
    require_columns(raw, ("point",), path=str(path))
    names = raw["point"].astype(str).str.strip().tolist()
    check_points_known(names, points, path=path)
    if len(names) < 2:
        raise InputError("a route needs at least two points", path=path)
    if "t_s" in raw.columns and t_start_s is None:
        t = times_to_seconds(raw, "t_s", time_unit, path=path) + offset_s
        bad = np.flatnonzero(np.isnan(t))
        if bad.size:
            raise InputError("missing passage time", path=path,
                             line=row_label(path, int(bad[0])), field="t_s")
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            i = int(back[0]) + 1
            raise InputError("passage times must be strictly increasing", path=path,
                             line=row_label(path, i), field="t_s")
        return Route(tuple(names), xy_of(names, points), t)
    if t_start_s is None or t_end_s is None:
        raise InputError("route file has no t_s column: give t_start_s and t_end_s for a "
                         "constant-speed route", path=path, field="t_s")
    f = time_factor(time_unit)
    return Route.constant_speed(names, points, t_start_s * f + offset_s, t_end_s * f + offset_s)


def read_trajectory(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    offset_s: float = 0.0,
    min_positions: int = 2,
    format: str = "csv",
    options: TableOptions | None = None,
    bag: Mapping[str, str] | None = None,
    origin_m: Sequence[float] | None = None,
    several_per_time: bool = False,
) -> pd.DataFrame:
    """Read a reference trajectory (time-stamped positions of a reference system).

    With an ``id`` column (mapped in ``columns``), the file holds several bodies (a
    motion-capture export of several rigid bodies, or people): each id is a trajectory of
    its own, a function of time. ``format`` is "csv" / "parquet" (by the suffix) or
    "tum" (:mod:`rtls_eval.io.tum`) or "rosbag" (:mod:`rtls_eval.io.rosbag`, with ``bag``
    its ``topic``, ``stamp`` and ``child_frame``); ``options`` the CSV dialect, date-times
    and what to do with two positions of one body at one time (``duplicates``: "error" by
    default, or "mean", "first", "last"; merged rows are counted in a warning).
    ``origin_m`` ([x, y] or [x, y, z]) is added to the coordinates after their unit.
    ``several_per_time``: without an id column, rows at one time are different bodies (a
    detection truth of unnamed people), not duplicates.

    The bodies are read in one pass over the table (sorted by id and time once), so a file
    of many bodies costs what one of as many rows does.

    Returns
    -------
    pandas.DataFrame
        ``t_s``, ``x_m``, ``y_m``, ``z_m`` (and ``id``) sorted by (id and) time [s, m].

    Raises
    ------
    InputError
        Missing columns, non-numeric values, two positions of one body at one time
        (naming both lines).
    """
    opts = options or TableOptions()
    if format == "rosbag":
        raw = read_bag_table(path, **dict(bag or {}))[0].drop(columns="t_rx_s")
    else:
        raw = (read_tum_table(path) if format == "tum" else POSE_TABLES[format](path)
               if format in POSE_TABLES else read_motchallenge_table(path)
               if format == "motchallenge" else read_table(path, opts))
    cmap = resolve_columns(raw, columns, path=path, required=("t_s", "x_m", "y_m"),
                           mappable=("t_s", "x_m", "y_m", "z_m", "id", *POSE_COLUMNS))
    ids = labels(raw[cmap["id"]]) if "id" in cmap else None
    return read_trajectory_frame(raw, cmap, path, time_unit, length_unit, offset_s,
                                 min_positions=min_positions, options=opts, ids=ids,
                                 origin_m=origin_m, several_per_time=several_per_time)


#: Orientation columns a reference may carry (the body's heading, for lever arms).
POSE_COLUMNS: tuple[str, ...] = ("yaw_rad", "qx", "qy", "qz", "qw", *ROTATION_COLUMNS)


def read_trajectory_frame(raw: pd.DataFrame, cmap: Mapping[str, str], path: str | Path,
                          time_unit: Unit, length_unit: Unit, offset_s: float,
                          body: str | None = None, min_positions: int = 2,
                          options: TableOptions | None = None, *,
                          ids: pd.Categorical | None = None,
                          origin_m: Sequence[float] | None = None,
                          several_per_time: bool = False) -> pd.DataFrame:
    """The trajectories of a raw table's rows (see :func:`read_trajectory`): one body
    (``body`` names it in messages), or one per category of ``ids``."""
    opts = options or TableOptions()
    lf = length_factor(length_unit, path=str(path))
    shift = origin_offsets(origin_m)
    t = times_to_seconds(raw, cmap["t_s"], time_unit, path=path, options=opts)
    if offset_s:
        t = t + offset_s
    cols: dict[str, np.ndarray] = {"t_s": t}
    for c in ("x_m", "y_m", "z_m"):
        if c in cmap:
            v = numeric(raw, cmap[c], path=path, field=cmap[c])
            v = v * lf if lf != 1.0 else v
            cols[c] = v + shift[c] if shift[c] else v
        else:
            cols[c] = missing_column(len(t))
    for c in POSE_COLUMNS:
        if c in cmap:
            cols[c] = numeric(raw, cmap[c], path=path, field=cmap[c])
    rows = raw.index.to_numpy()  # the rows' numbers in the file

    def line(i: int) -> int:
        return row_label(path, int(rows[i]))

    codes = (None if ids is None else np.asarray(ids.codes, dtype=np.int64))
    names = None if ids is None else ids.categories

    def who(i: int) -> str:
        if names is not None and codes is not None:
            return f" of body {names[int(codes[i])]!r}"
        return f" of body {body!r}" if body is not None else ""

    faults = row_faults(t, cols["x_m"], cols["y_m"], cols["z_m"])
    keep = None
    if faults:  # the validation boundary's rule (rtls_eval.validate)
        if opts.strict:
            raise_first(faults, path=str(path), line_of=line, values=cols)
        bad = np.zeros(len(t), dtype=bool)
        for m in faults.values():
            bad |= m

        def where(i: int) -> str:
            return f"on line {line(i)}"

        warnings.warn(f"{path}: {int(bad.sum())} reference row(s) without a usable time or "
                      f"position skipped ({describe_faults(faults, where)}); they count as "
                      "gaps", InputWarning, stacklevel=2)
        keep = np.flatnonzero(~bad)
    index = np.arange(len(t)) if keep is None else keep  # kept rows, in file order
    ts = t[index]
    key = None if codes is None else codes[index]
    order = None
    if key is None:
        if ts.size > 1 and not bool(np.all(ts[1:] >= ts[:-1])):
            order = np.argsort(ts, kind="stable")
            warnings.warn(f"{path}: reference timestamps not monotonic; sorted",
                          InputWarning, stacklevel=2)
    else:  # bodies interleaved row by row (a mocap export) are grouped without a warning
        by_body = np.argsort(key, kind="stable")
        kb, tb = key[by_body], ts[by_body]
        if bool(np.any((kb[1:] == kb[:-1]) & (tb[1:] < tb[:-1]))):
            order = np.lexsort((ts, key))
            warnings.warn(f"{path}: reference timestamps not monotonic; sorted",
                          InputWarning, stacklevel=2)
        elif not bool(np.all(by_body[1:] > by_body[:-1])):
            order = by_body
    if order is not None:
        index, ts = index[order], ts[order]
        key = None if key is None else key[order]
    same_time = ts[1:] == ts[:-1]
    if key is not None:
        same_time &= key[1:] == key[:-1]
    same = np.flatnonzero(same_time) if not (several_per_time and key is None) else \
        np.empty(0, dtype=np.int64)
    policy = opts.duplicates or "error"
    out = pd.DataFrame({c: v[index] for c, v in cols.items()}, copy=False)
    if key is not None:  # the bodies in the order the file first names them
        assert ids is not None
        out["id"] = pd.Categorical.from_codes(key, categories=ids.categories, validate=False)
    if same.size and policy in ("error", "keep"):
        a, b = int(index[same[0]]), int(index[same[0] + 1])
        hint = ("" if key is not None or body is not None else "; several bodies in one "
                "file need an id column (columns = { id = ... })")
        raise InputError(
            f"two reference positions{who(a)} at one time t={float(ts[same[0]]):.6f} s "
            f"(lines {line(a)} and {line(b)}); a trajectory must be a function of time"
            f"{hint}; or merge them with duplicates = \"mean\", \"first\" or \"last\"",
            path=path, line=line(b), field=cmap["t_s"],
        )
    if same.size:
        keys = ["t_s"] if key is None else ["id", "t_s"]
        if policy == "mean":
            out = out.groupby(keys, sort=False, as_index=False, observed=True).mean()
        else:
            out = out.drop_duplicates(keys, keep=policy).reset_index(drop=True)
        whose = f" (body {body!r})" if body is not None else ""
        warnings.warn(f"{path}: {same.size} reference row(s){whose} at the time of an "
                      f"earlier row merged (duplicates = {policy!r})", InputWarning,
                      stacklevel=2)
    if key is None:
        if len(out) < min_positions:
            whose = f" (body {body!r})" if body is not None else ""
            raise InputError(f"a reference trajectory needs at least {min_positions} "
                             f"position(s){whose}", path=path)
    else:
        n_of = np.bincount(out["id"].cat.codes.to_numpy(),
                           minlength=0 if names is None else len(names))
        present = np.flatnonzero(n_of)
        short = present[n_of[present] < min_positions]
        if short.size:
            name = out["id"].cat.categories[int(short[0])]
            raise InputError(f"a reference trajectory needs at least {min_positions} "
                             f"position(s) (body {str(name)!r})", path=path)
    return out.reset_index(drop=True)
