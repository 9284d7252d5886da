"""Shared last step of the vendor position readers (Sewio, Quuppa, DWM1001): records to
canonical positions.

A vendor reader turns every message (or log line) into *records* of one flat pyarrow
table with at least ``line``, ``t_rx``, ``tag``, ``reason``, ``ts``, ``x``, ``y``, ``z``:
``reason`` is null for a usable position and otherwise names why the record is not one
(``no_position``, ``missing_timestamp``, ...). :func:`records_to_positions` filters the
tags, counts every reason with its first line, converts the units once and returns the
frame and meta of :func:`rtls_eval.io.mqtt_records.finish`, so ``lines_read - rows`` is
always the sum of ``skipped``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from rtls_eval.io.captures import CaptureLog
from rtls_eval.io.dialect import datetime_seconds
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.mqtt_records import categorical, column, finish, first_line
from rtls_eval.validate import REASONS, nonfinite_faults


def iso_seconds(a: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """ISO 8601 date-times (``2016-10-18 14:16:56.365``, ``...T...Z``, ``...+01:00``) as
    UNIX seconds, converted as the tabular readers convert them
    (:func:`rtls_eval.io.dialect.datetime_seconds`); a time without a zone offset is UTC.
    Nulls and unparseable strings give NaN (the caller counts them).

    Parameters
    ----------
    a
        Strings.

    Returns
    -------
    numpy.ndarray
        float64 seconds [s].
    """
    if isinstance(a, pa.ChunkedArray):
        a = a.combine_chunks() if a.num_chunks else pa.array([], pa.string())
    if len(a) == 0:
        return np.empty(0)
    try:  # the common case: naive times, Arrow's C++ parser
        parsed = pd.Series(pc.cast(a, pa.timestamp("ns")).to_numpy(zero_copy_only=False))
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):  # offsets, mixed or broken
        text = pd.Series(a.to_pandas(), dtype="string").str.strip()
        parsed = pd.to_datetime(text, format="ISO8601", utc=True, errors="coerce")
    return datetime_seconds(parsed)


def reasons_of(tb: pa.Table) -> np.ndarray:
    """The ``reason`` column as an object array (None for a usable record)."""
    cat = categorical(tb.column("reason"))
    codes = np.asarray(cat.codes)
    out = np.full(len(codes), None, dtype=object)
    names = np.asarray(list(cat.categories), dtype=object)
    out[codes >= 0] = names[codes[codes >= 0]]
    return out


def with_reasons(tb: pa.Table, reasons: np.ndarray) -> pa.Table:
    """``tb`` with its ``reason`` column replaced by ``reasons`` (see :func:`reasons_of`)."""
    return tb.set_column(tb.schema.get_field_index("reason"), "reason",
                         pa.array(reasons, type=pa.string()))


def records_to_positions(
    tb: pa.Table, log: CaptureLog, *, path: str | Path, fmt: str, n_msgs: int,
    topics: dict[str, int], tags: Sequence[str | int] | None, system: str,
    length_factor: float, reasons: Mapping[str, str],
    extra: Mapping[str, tuple[str, float]] | None = None,
    details: dict[str, Any] | None = None,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Positions of the usable records of ``tb`` (see the module notes).

    Parameters
    ----------
    tb
        Records (``line``, ``t_rx``, ``tag``, ``reason``, ``ts`` [s], ``x``, ``y``, ``z``
        in the source unit, and the ``extra`` columns).
    log
        Where the reasons are counted (strict logs raise at the first malformed one).
    tags
        Tag ids to keep (None: all); the others are counted as ``other_tag``.
    length_factor
        Source length unit to metres.
    reasons
        Every reason the reader may write, with the one-line explanation for the log.
    extra
        Optional columns: record column -> (frame column, factor); all-NaN ones are left
        out.
    details
        Reader figures for ``meta.details``.

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        As :func:`rtls_eval.io.mqtt_records.finish`; ``meta.details["tags"]`` has the
        records per tag and how many of them were positions.
    """
    lines = column(tb, "line", "int64")
    tag_cat = categorical(tb.column("tag"))
    codes = np.asarray(tag_cat.codes)
    reason = categorical(tb.column("reason"))
    r_codes = np.asarray(reason.codes)
    ts, x, y = column(tb, "ts"), column(tb, "x"), column(tb, "y")
    wrong = (codes < 0) & (r_codes < 0)  # a record with a reason is counted by it
    keep_tags = None if tags is None else {str(t) for t in tags}
    if keep_tags is not None:
        ok_cat = np.array([c in keep_tags for c in tag_cat.categories], dtype=bool)
        other = ~wrong & ~ok_cat[np.maximum(codes, 0)]
    else:
        other = np.zeros(len(lines), dtype=bool)
    live = ~wrong & ~other
    masks: list[tuple[str, np.ndarray, str]] = [
        ("wrong_shape", wrong, "record without a tag id"),
        ("other_tag", other, "record of a tag not in 'tags'")]
    flagged = np.zeros(len(lines), dtype=bool)
    for k, name in enumerate(reason.categories):
        m = live & (r_codes == k)
        flagged |= m
        masks.append((str(name), m, reasons.get(str(name), str(name))))
    ok = live & ~flagged
    no_pos = ok & (np.isnan(x) | np.isnan(y))
    no_time = ok & ~no_pos & np.isnan(ts)
    masks += [("missing_data", no_pos, "record without a numeric x/y position"),
              ("missing_timestamp", no_time, "record without a usable timestamp")]
    for name, m, what in masks:
        k = int(m.sum())
        if k:
            log.bad(name, first_line(lines, m), what, n=k, field=name)
    keep = ok & ~no_pos & ~no_time
    masks = [(reason, m, f"record with {REASONS[reason]}")
             for reason, m in nonfinite_faults(ts, x, y, column(tb, "z"), keep,
                                                        length_factor=length_factor).items()]
    for name, m, what in masks:
        log.bad(name, first_line(lines, m), what, n=int(m.sum()), field=name)
        keep &= ~m
    every = bool(keep.all())
    idx = None if every else np.flatnonzero(keep)

    def sel(a: np.ndarray, factor: float = 1.0) -> np.ndarray:
        # no copy when every record is kept in metres (the common case)
        out = a if idx is None else a[idx]
        return out if factor == 1.0 else out * factor

    n_cat = len(tag_cat.categories)
    per_tag: dict[str, dict[str, int]] = {}
    tot = np.bincount(codes[live & (codes >= 0)], minlength=n_cat)
    good = np.bincount(codes[keep], minlength=n_cat)
    for k, name in enumerate(tag_cat.categories):
        if tot[k]:
            per_tag[str(name)] = {"records": int(tot[k]), "positions": int(good[k])}
    n_keep = len(lines) if idx is None else idx.size
    data: dict[str, Any] = {
        "t_s": sel(ts),
        "system": pd.Categorical.from_codes(np.zeros(n_keep, np.int8), categories=[system]),
        "id": pd.Categorical.from_codes(sel(codes), categories=tag_cat.categories,
                                        validate=False),
        "x_m": sel(x, length_factor),
        "y_m": sel(y, length_factor),
        "z_m": sel(column(tb, "z"), length_factor),
    }
    t_rx = sel(column(tb, "t_rx"))
    if not np.all(np.isnan(t_rx)):
        data["t_rx_s"] = t_rx
    for src, (dst, factor) in (extra or {}).items():
        v = sel(column(tb, src), factor)
        if not np.all(np.isnan(v)):
            data[dst] = v
    df = pd.DataFrame(data, copy=False)
    return finish(df, log, path=path, fmt=fmt, n_rows=len(lines), n_msgs=n_msgs,
                  topics=topics, details={"tags": per_tag, **(details or {})}, key="id")
