"""TUM trajectory files, the format evo and most SLAM / motion-capture tools write.

One pose per line, space separated, ``#`` comments::

    # timestamp tx ty tz qx qy qz qw
    1305031102.175304 1.3405 0.6266 1.6575 0.6574 0.6126 -0.2949 -0.3248

``timestamp`` is seconds (float, any epoch), ``tx ty tz`` metres, ``qx qy qz qw`` the
orientation quaternion (Hamilton, scalar last). rtls_eval evaluates positions: the
orientation is kept in the raw table (``qx`` ... ``qw``) and not used. Lines with only
``timestamp tx ty tz`` are accepted.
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
from rtls_eval.io.tabular import register_lines, to_positions

#: Columns of a TUM file, in order.
TUM_COLUMNS: tuple[str, ...] = ("t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")


def read_tum_table(path: str | Path) -> pd.DataFrame:
    """A TUM file as a raw table with :data:`TUM_COLUMNS` (orientation NaN when absent).

    Raises
    ------
    InputError
        Missing file, a line with other than 4 or 8 numbers (its line).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", path=p)
    try:
        with open(p, encoding="utf-8-sig") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError, *DAMAGED) as exc:
        raise InputError(f"cannot read: {describe(exc)}", path=p) from None
    rows: list[list[float]] = []
    line_of: list[int] = []
    for n, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) not in (4, 8):
            raise InputError(f"a TUM line holds 8 numbers (timestamp tx ty tz qx qy qz qw), "
                             f"got {len(parts)}", path=p, line=n)
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise InputError(f"non-numeric value in a TUM line: {s[:60]!r}", path=p,
                             line=n) from None
        rows.append(vals + [np.nan] * (8 - len(vals)))
        line_of.append(n)
    arr = np.asarray(rows, dtype="float64").reshape(-1, 8)
    raw = pd.DataFrame(arr, columns=list(TUM_COLUMNS))
    register_lines(p, np.asarray(line_of, dtype=np.int64))
    return raw


@register_reader("tum", options={"duplicates"},
                 description="TUM trajectory (timestamp tx ty tz qx qy qz qw)")
def read_tum(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: str = "s",
    length_unit: str = "m",
    system: str = "unknown",
    source_name: str | None = None,
    **options: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read positions from a TUM file (one target: the id is the source name).

    Parameters are those of :func:`rtls_eval.io.tabular.read_csv`; ``columns`` is not
    needed (the layout is fixed), ``duplicates`` applies.
    """
    opts = TableOptions.from_options(options, path=path)
    raw = read_tum_table(path)
    cmap = dict(columns) if columns else {c: c for c in ("t_s", "x_m", "y_m", "z_m")}
    return to_positions(raw, path=path, fmt="tum", columns=cmap, time_unit=time_unit,
                        length_unit=length_unit, system=system, source_name=source_name,
                        options=opts)


def tum_lines(t_s: np.ndarray, xyz_m: np.ndarray, quaternion: np.ndarray | None = None
              ) -> str:
    """TUM text of poses: times [s], positions (n, 3) [m] and optional quaternions (n, 4)
    (identity when absent); microseconds and micrometres (6 decimals)."""
    t = np.asarray(t_s, dtype="float64")
    xyz = np.asarray(xyz_m, dtype="float64").reshape(-1, 3)
    q = (np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1)) if quaternion is None
         else np.asarray(quaternion, dtype="float64").reshape(-1, 4))
    body = "\n".join(f"{a:.6f} {x:.6f} {y:.6f} {z:.6f} {qx:.6f} {qy:.6f} {qz:.6f} {qw:.6f}"
                     for a, (x, y, z), (qx, qy, qz, qw) in zip(t, xyz, q, strict=True))
    return "# timestamp tx ty tz qx qy qz qw\n" + body + ("\n" if t.size else "")
