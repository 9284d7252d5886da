"""MOTChallenge text files with world coordinates (the 3D tasks), detections and truth.

One row per detection or ground-truth box, comma-separated, no header::

    frame, id, bb_left, bb_top, width, height, conf, x, y, z

``x, y, z`` are world coordinates (metres on the ground plane in the 3D sequences; -1 in
files of the 2D tasks, which are refused here). ``frame`` is a frame number: ``time_unit``
is the frame period (``time_unit = 0.04`` at 25 fps). ``id`` is the track id of a
detection (-1 when a detector gives none) or the person of a ground-truth row; ``conf``
becomes ``quality``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.io.dialect import TableOptions
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import numeric, read_table, to_positions
from rtls_eval.schema import Unit

#: The columns of a MOTChallenge file, in order.
MOT_COLUMNS: tuple[str, ...] = ("frame", "id", "bb_left", "bb_top", "width", "height", "conf",
                                "x", "y", "z")


def read_motchallenge_table(path: str | Path) -> pd.DataFrame:
    """A MOTChallenge file as a raw table with canonical names: ``t_s`` (the frame number),
    ``id``, ``x_m``, ``y_m``, ``z_m``, ``quality`` (conf); rows without an id (-1) keep one
    id per row only where the file gives one.

    Raises
    ------
    InputError
        A file without world coordinates (every x and y -1: a 2D task's file).
    """
    raw = read_table(path, TableOptions(header=False, names=MOT_COLUMNS, delimiter=","))
    x = numeric(raw, "x", path=path, field="x")
    y = numeric(raw, "y", path=path, field="y")
    if len(raw) and bool(np.all((x == -1) & (y == -1))):
        raise InputError("no world coordinates (x and y are -1 on every line): a file of "
                         "MOTChallenge's 2D tasks; rtls-eval evaluates positions on the floor",
                         path=path, field="x")
    out = pd.DataFrame({"t_s": raw["frame"], "id": raw["id"], "x_m": x, "y_m": y,
                        "z_m": numeric(raw, "z", path=path, field="z"),
                        "quality": raw["conf"]})
    ids = out["id"].to_numpy()
    if ids.dtype.kind in "iuf" and bool(np.all(ids == -1)):
        out = out.drop(columns="id")  # a detector without tracks
    out.attrs.update(raw.attrs)
    return out


@register_reader("motchallenge", options={"duplicates", "strict"},
                 description="MOTChallenge 3D text (frame, id, bb_*, conf, x, y, z)")
def read_motchallenge(path: str | Path, *, columns: Mapping[str, str] | None = None,
                      time_unit: Unit = "s", length_unit: Unit = "m", system: str = "cv",
                      source_name: str | None = None, **options: Any
                      ) -> tuple[pd.DataFrame, ReadMeta]:
    """Read detections from a MOTChallenge 3D file (see the module notes); ``time_unit``
    is the frame period."""
    opts = TableOptions.from_options(options, path=path)
    raw = read_motchallenge_table(path)
    cmap = dict(columns) if columns else {c: c for c in ("t_s", "id", "x_m", "y_m", "z_m",
                                                         "quality") if c in raw.columns}
    return to_positions(raw, path=path, fmt="motchallenge", columns=cmap, time_unit=time_unit,
                        length_unit=length_unit, system=system, source_name=source_name,
                        options=opts)
