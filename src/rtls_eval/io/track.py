"""Ground-truth tracks for twin simulations: a CSV of ``t_s, x_m, y_m``.

Optional columns: ``id`` (a person or tag; one track per id) and ``tagged`` (true/false or
1/0: whether the person carries a UWB tag, for scenes of tagged and untagged people).
Times are seconds (UNIX epoch or any origin), positions metres in the site frame; a twin
interpolates linearly between rows (rows farther apart than ``--max-gap-s``, 5 s by
default, are a hole in the track). Every row is used: a missing or non-numeric value, or a
time that goes back within an id, is an error naming the line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.fileio import reading

#: Required columns of a track.
TRACK_COLUMNS: tuple[str, ...] = ("t_s", "x_m", "y_m")

_TRUE = {"true", "1", "yes", "y", "t"}
_FALSE = {"false", "0", "no", "n", "f"}


def read_track(path: str | Path) -> pd.DataFrame:
    """Read a track CSV.

    Returns
    -------
    pandas.DataFrame
        ``t_s, x_m, y_m`` (float64), ``id`` (str; "" when absent: the twin reports its
        recording's id) and ``tagged`` (bool; True when absent), in file order.

    Raises
    ------
    InputError
        A missing column, an empty file, a bad value or a time going back (file, line and
        column named).
    """
    with reading(path):
        try:
            df = pd.read_csv(path, dtype=str, keep_default_na=False)
        except pd.errors.EmptyDataError:
            raise InputError("the track is empty", path=path) from None
        except pd.errors.ParserError as exc:
            raise InputError(f"not a CSV table ({exc})", path=path) from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in TRACK_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"missing column {missing[0]!r} (a track has t_s, x_m, y_m; "
                         f"found: {', '.join(df.columns) or 'none'})", path=path,
                         field=missing[0])
    if len(df) == 0:
        raise InputError("the track has no rows", path=path)
    out = pd.DataFrame(index=df.index)
    for c in TRACK_COLUMNS:
        v = pd.to_numeric(df[c].str.strip(), errors="coerce").to_numpy(dtype="float64")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{df[c].iloc[k]!r} is not a finite number", path=path,
                             line=k + 2, field=c)
        out[c] = v
    out["id"] = df["id"].str.strip() if "id" in df.columns else ""
    if "tagged" in df.columns:
        low = df["tagged"].str.strip().str.lower()
        bad = np.flatnonzero(~low.isin(_TRUE | _FALSE).to_numpy())
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{df['tagged'].iloc[k]!r} is not true or false", path=path,
                             line=k + 2, field="tagged")
        out["tagged"] = low.isin(_TRUE).to_numpy()
    else:
        out["tagged"] = True
    for tid, grp in out.groupby("id", sort=False):  # loop over ids (few)
        back = np.flatnonzero(np.diff(grp["t_s"].to_numpy()) < 0)
        if back.size:
            k = int(grp.index[back[0] + 1])
            raise InputError(f"time goes back within id {tid!r}", path=path, line=k + 2,
                             field="t_s")
    return out.reset_index(drop=True)
