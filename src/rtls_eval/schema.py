"""Canonical column names, units and validation of the library's DataFrames.

All lengths inside rtls_eval are metres and all times are seconds (float64 UNIX epoch).
Units are converted once, at the reader, with the factors below.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError

#: Columns every positions frame has.
POSITION_COLUMNS: tuple[str, ...] = ("t_s", "system", "id", "x_m", "y_m", "z_m")
#: Optional columns of a positions frame.
OPTIONAL_POSITION_COLUMNS: tuple[str, ...] = ("camera", "quality", "t_rx_s", "level")
#: Columns of a ground-truth points frame.
POINT_COLUMNS: tuple[str, ...] = ("point", "x_m", "y_m", "z_m")
#: Columns of an errors frame (added to the positions columns).
ERROR_COLUMNS: tuple[str, ...] = ("point", "x_gt_m", "y_gt_m", "error_m")

#: Frame period of the camera-vision system [s] (25 fps: the paper's cameras and the sample).
CV_FRAME_PERIOD_S: float = 0.04

#: Progress callback of long library calls: ``progress(message)`` before a step, or
#: ``progress(message, done, total)`` during one (the CLI draws it; the library never prints).
Progress = Callable[..., None]

def with_columns(df: pd.DataFrame, **columns: object) -> pd.DataFrame:
    """``df`` with ``columns`` added (or replaced), copying no column.

    Assigning an array to a column copies it (pandas' copy-on-write); at 10^7 rows each
    such copy is a pass over freshly mapped memory, so the pipeline builds its frames with
    this instead.
    """
    cols: dict[str, object] = {c: df[c] for c in df.columns if c not in columns}
    cols.update(columns)
    return pd.DataFrame(cols, index=df.index, copy=False)


def constant_view(a: np.ndarray, n: int) -> np.ndarray | None:
    """For a column that is one value broadcast over its rows (a read-only view with
    stride 0, as :func:`rtls_eval.io.tabular.missing_column` makes for a 2D system's z),
    the same value broadcast over ``n`` rows: a selection of its rows that takes no memory.
    None for any other array (its selections are copied)."""
    if a.ndim == 1 and a.size and a.strides == (0,):
        return np.broadcast_to(a[:1], (n,))
    return None


def no_progress(*_args: object) -> None:
    """The silent :data:`Progress`."""


#: Multiplier from a time unit to seconds.
TIME_UNITS: Mapping[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
#: Multiplier from a length unit to metres.
LENGTH_UNITS: Mapping[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


#: A unit of input columns: a name of :data:`TIME_UNITS` / :data:`LENGTH_UNITS`, or a
#: positive number of seconds / metres per unit (a 2.5 cm grid: ``0.025``; frame numbers
#: at 10 Hz: ``0.1``).
Unit = str | float


def unit_factor(unit: Unit, named: Mapping[str, float], *, what: str, per: str,
                key: str, path: str | None = None) -> float:
    """The factor of ``unit``: its entry in ``named``, or the unit itself when it is a
    positive finite number.

    Raises
    ------
    InputError
        Neither a known name nor a positive finite number.
    """
    if isinstance(unit, int | float) and not isinstance(unit, bool):
        f = float(unit)
        if f > 0 and math.isfinite(f):
            return f
        raise InputError(f"a {what} unit given as a number is {per} per unit and must be "
                         f"positive, got {unit!r}", path=path, field=key)
    try:
        if not isinstance(unit, str):
            raise TypeError(unit)
        return named[unit]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown {what} unit {unit!r}; allowed: {', '.join(named)}, or a positive "
            f"number ({per} per unit)", path=path, field=key
        ) from None


def time_factor(unit: Unit, *, key: str = "time_unit", path: str | None = None) -> float:
    """Return the factor that converts ``unit`` to seconds (a name of :data:`TIME_UNITS`,
    or seconds per unit).

    Raises
    ------
    InputError
        If ``unit`` is neither one of :data:`TIME_UNITS` nor a positive number.
    """
    return unit_factor(unit, TIME_UNITS, what="time", per="seconds", key=key, path=path)


def length_factor(unit: Unit, *, key: str = "length_unit", path: str | None = None) -> float:
    """Return the factor that converts ``unit`` to metres (a name of
    :data:`LENGTH_UNITS`, or metres per unit).

    Raises
    ------
    InputError
        If ``unit`` is neither one of :data:`LENGTH_UNITS` nor a positive number.
    """
    return unit_factor(unit, LENGTH_UNITS, what="length", per="metres", key=key, path=path)


def require_columns(
    df: pd.DataFrame, columns: Iterable[str], *, path: str | None = None, what: str = "file"
) -> None:
    """Raise :class:`InputError` naming the first missing column and the columns present."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputError(
            f"{what} lacks column(s) {', '.join(map(repr, missing))}; "
            f"columns present: {', '.join(map(repr, map(str, df.columns)))}",
            path=path,
            field=missing[0],
        )


def validate_positions(df: pd.DataFrame, *, path: str | None = None) -> pd.DataFrame:
    """Check that ``df`` is a canonical positions frame and return it.

    Parameters
    ----------
    df
        Frame with at least :data:`POSITION_COLUMNS`.
    path
        Source file, for error messages.

    Returns
    -------
    pandas.DataFrame
        ``df`` itself (no copy).

    Raises
    ------
    InputError
        A column is missing or has the wrong dtype.
    """
    require_columns(df, POSITION_COLUMNS, path=path, what="positions frame")
    for col in ("t_s", "x_m", "y_m", "z_m"):
        if df[col].dtype.kind != "f":
            raise InputError(f"column must be float64, got {df[col].dtype}", path=path, field=col)
    return df


def empty_positions() -> pd.DataFrame:
    """Return an empty positions frame with the canonical columns and dtypes."""
    return pd.DataFrame(
        {
            "t_s": pd.Series(dtype="float64"),
            "system": pd.Series(dtype="object"),
            "id": pd.Series(dtype="object"),
            "x_m": pd.Series(dtype="float64"),
            "y_m": pd.Series(dtype="float64"),
            "z_m": pd.Series(dtype="float64"),
        }
    )
