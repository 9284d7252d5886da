"""KITTI and EuRoC pose files, the other two layouts evo reads (besides TUM).

KITTI odometry poses: one pose per line, the 3 x 4 matrix ``[R | t]`` row by row, 12 numbers
separated by spaces, no time::

    1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 ...

Poses are matched by their line: the time of pose k is k (0, 1, 2, ...) in ``time_unit``
(``time_unit = 0.1`` for a 10 Hz sequence), as evo associates KITTI files by index. The
camera frame of KITTI has the ground in x-z: map ``columns = { x_m = "x_m", y_m = "z_m" }``
(or ``rtls-eval ape --plane xz``) to evaluate on the ground.

EuRoC MAV ground truth (``state_groundtruth_estimate0/data.csv``) and estimates in that
layout: a CSV whose header starts with ``#``, the time in integer nanoseconds, then
``p_x, p_y, p_z`` [m] and the quaternion ``q_w, q_x, q_y, q_z``; further columns
(velocities, biases) are ignored.

Both are read by pandas' C parser; the raw table has ``t_s, x_m, y_m, z_m`` and the
orientation, for lever arms: the rotation matrix ``r11 ... r33`` (KITTI) or the quaternion
``qx, qy, qz, qw`` (EuRoC; scalar last, as TUM).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.fileio import DAMAGED, describe
from rtls_eval.io.dialect import TableOptions
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import register_layout, to_positions
from rtls_eval.schema import Unit

#: Columns of the raw table of :func:`read_euroc_table` (a quaternion, scalar last).
POSE_TABLE_COLUMNS: tuple[str, ...] = ("t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
#: The rotation matrix of a KITTI pose, row by row, in the raw table of
#: :func:`read_kitti_table` (for lever arms).
ROTATION_COLUMNS: tuple[str, ...] = ("r11", "r12", "r13", "r21", "r22", "r23", "r31", "r32",
                                     "r33")


def _read_numbers(p: Path, sep: str, width: int, what: str) -> np.ndarray:
    """The numbers of a pose file (no comment lines: pandas reads half as fast with
    ``comment``) as an (n, >= width) array; a line with fewer fields, or text, is an error
    naming its line."""
    if not p.is_file():
        raise InputError("file not found", path=p)
    try:
        raw = pd.read_csv(p, sep=sep, header=None, skipinitialspace=True,
                          dtype="float64", encoding="utf-8-sig")
    except pd.errors.EmptyDataError:
        return np.empty((0, width))
    except (OSError, UnicodeDecodeError, *DAMAGED) as exc:
        raise InputError(f"cannot read: {describe(exc)}", path=p) from None
    except (ValueError, pd.errors.ParserError):
        raw = None
    a = None if raw is None else raw.to_numpy()
    if a is None or a.shape[1] < width or np.isnan(a[:, :width]).any():
        _first_bad_line(p, sep, width, what)
        raise InputError(f"cannot read as {what}", path=p)
    return a


def _first_bad_line(p: Path, sep: str, width: int, what: str) -> None:
    """Raise naming the first line that is not a pose (for messages only: a slow pass)."""
    with open(p, encoding="utf-8-sig", errors="replace") as f:
        for n, line in enumerate(f, start=1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            parts = s.split() if sep != "," else [x.strip() for x in s.split(",")]
            if len(parts) < width:
                raise InputError(f"{what} holds {width} numbers per line, got {len(parts)}",
                                 path=p, line=n)
            for x in parts[:width]:
                try:
                    float(x)
                except ValueError:
                    raise InputError(f"non-numeric value {x[:30]!r} in {what}", path=p,
                                     line=n) from None


def read_kitti_table(path: str | Path) -> pd.DataFrame:
    """A KITTI pose file as a raw table (``t_s, x_m, y_m, z_m`` and
    :data:`ROTATION_COLUMNS`; ``t_s`` is the pose's line index, 0, 1, 2, ...: scale it with
    ``time_unit``).

    Raises
    ------
    InputError
        A line of fewer than 12 numbers, or text (its line).
    """
    p = Path(path)
    a = _read_numbers(p, r"\s+", 12, "a KITTI pose file")
    if a.shape[1] != 12:
        raise InputError(f"a KITTI pose line holds 12 numbers (the 3 x 4 matrix [R | t]), "
                         f"got {a.shape[1]}", path=p, line=1)
    register_layout(p, (0, None, "utf-8-sig", False))
    cols = {"t_s": np.arange(len(a), dtype="float64"), "x_m": a[:, 3], "y_m": a[:, 7],
            "z_m": a[:, 11]}
    cols.update({name: a[:, 4 * (k // 3) + k % 3] for k, name in enumerate(ROTATION_COLUMNS)})
    return pd.DataFrame(cols)


def read_euroc_table(path: str | Path) -> pd.DataFrame:
    """A EuRoC ground-truth (or estimate) CSV as a raw table (:data:`POSE_TABLE_COLUMNS`;
    ``t_s`` in seconds, exact to the nanosecond in its integer part).

    Raises
    ------
    InputError
        A line of fewer than 8 fields, or text (its line).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", path=p)
    try:  # the time as integers: float64 nanoseconds since 1970 lose the microseconds
        raw = pd.read_csv(p, sep=",", header=None, skipinitialspace=True,
                          skiprows=_leading_comments(p), dtype={0: "int64"},
                          encoding="utf-8-sig")
        ns = raw[0].to_numpy()
        a = raw.iloc[:, :8].to_numpy(dtype="float64")
        if raw.shape[1] < 8 or np.isnan(a).any():
            raise ValueError("short line")
    except pd.errors.EmptyDataError:
        ns, a = np.empty(0, dtype=np.int64), np.empty((0, 8))
    except (ValueError, pd.errors.ParserError):
        _first_bad_line(p, ",", 8, "a EuRoC pose file")
        raise InputError("cannot read the times as integer nanoseconds", path=p) from None
    except (OSError, UnicodeDecodeError, *DAMAGED) as exc:
        raise InputError(f"cannot read: {describe(exc)}", path=p) from None
    whole, frac = np.divmod(ns, 1_000_000_000)
    register_layout(p, (_leading_comments(p), None, "utf-8-sig", False))
    return pd.DataFrame({"t_s": whole.astype("float64") + frac.astype("float64") / 1e9,
                         "x_m": a[:, 1], "y_m": a[:, 2], "z_m": a[:, 3], "qx": a[:, 5],
                         "qy": a[:, 6], "qz": a[:, 7], "qw": a[:, 4]})


def _leading_comments(p: Path) -> int:
    """The ``#`` lines (EuRoC's header) before the first pose: skipped as rows, since
    pandas reads half as fast with ``comment``."""
    k = 0
    with open(p, encoding="utf-8-sig", errors="replace") as f:
        for line in f:
            if not line.lstrip().startswith("#") and line.strip():
                break
            k += 1
    return k


#: Raw-table readers of the pose formats, by manifest ``format``.
POSE_TABLES = {"kitti": read_kitti_table, "euroc": read_euroc_table}


def _positions(fmt: str, path: str | Path, columns: Mapping[str, str] | None, time_unit: Unit,
               length_unit: Unit, system: str, source_name: str | None,
               options: dict[str, Any]) -> tuple[pd.DataFrame, ReadMeta]:
    opts = TableOptions.from_options(options, path=path)
    raw = POSE_TABLES[fmt](path)
    cmap = dict(columns) if columns else {c: c for c in ("t_s", "x_m", "y_m", "z_m")}
    return to_positions(raw, path=path, fmt=fmt, columns=cmap, time_unit=time_unit,
                        length_unit=length_unit, system=system, source_name=source_name,
                        options=opts)


@register_reader("kitti", options={"duplicates"},
                 description="KITTI poses (3 x 4 matrix per line; time = line index)")
def read_kitti(path: str | Path, *, columns: Mapping[str, str] | None = None,
               time_unit: Unit = "s", length_unit: Unit = "m", system: str = "unknown",
               source_name: str | None = None, **options: Any
               ) -> tuple[pd.DataFrame, ReadMeta]:
    """Read positions from a KITTI pose file (one target; the time of pose k is k in
    ``time_unit``); parameters as :func:`rtls_eval.io.tabular.read_csv`."""
    return _positions("kitti", path, columns, time_unit, length_unit, system, source_name,
                      options)


@register_reader("euroc", options={"duplicates"},
                 description="EuRoC MAV pose CSV (#timestamp [ns], p_xyz, q_wxyz, ...)")
def read_euroc(path: str | Path, *, columns: Mapping[str, str] | None = None,
               time_unit: Unit = "s", length_unit: Unit = "m", system: str = "unknown",
               source_name: str | None = None, **options: Any
               ) -> tuple[pd.DataFrame, ReadMeta]:
    """Read positions from a EuRoC pose CSV (one target); parameters as
    :func:`rtls_eval.io.tabular.read_csv` (the times are seconds once read)."""
    return _positions("euroc", path, columns, time_unit, length_unit, system, source_name,
                      options)
