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

import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.fileio import DAMAGED, describe
from rtls_eval.io.dialect import BAD_LINE, SNIFF_BYTES, TableOptions
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import register_layout, to_positions
from rtls_eval.schema import Unit

#: Columns of a TUM file, in order.
TUM_COLUMNS: tuple[str, ...] = ("t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")


def read_tum_table(path: str | Path) -> pd.DataFrame:
    """A TUM file as a raw table with :data:`TUM_COLUMNS` (orientation NaN when absent).

    Read by pandas' C parser (whitespace or commas between the numbers, ``#`` comments,
    blank lines), so a 10^6-pose file costs what ``pandas.read_csv`` of it does; the file
    lines of the rows are found only when a message needs them.

    Raises
    ------
    InputError
        Missing file, a line with other than 4 or 8 numbers (its line), text that is not
        a number (its line and column).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", path=p)
    try:
        with open(p, "rb") as f:
            head_bytes = f.read(SNIFF_BYTES)
        head = head_bytes.decode("utf-8-sig", errors="replace")
        first = next((ln for ln in head.splitlines()
                      if ln.strip() and not ln.lstrip().startswith("#")), "")
        fast = _read_single_spaced(p, head_bytes, first)
        if fast is not None:
            register_layout(p, (0, "#", "utf-8-sig", False))
            return fast
        sep = r"\s*,\s*" if "," in first else r"\s+"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", pd.errors.ParserWarning)
            raw = pd.read_csv(p, sep=sep, comment="#", header=None, names=list(TUM_COLUMNS),
                              index_col=False, on_bad_lines="warn", encoding="utf-8-sig",
                              skipinitialspace=True, engine="c" if sep == r"\s+" else "python",
                              dtype="float64")
    except (OSError, UnicodeDecodeError, *DAMAGED) as exc:
        raise InputError(f"cannot read: {describe(exc)}", path=p) from None
    except pd.errors.EmptyDataError:
        raw = pd.DataFrame({c: np.empty(0) for c in TUM_COLUMNS})
    except ValueError:  # text where a number belongs: found line by line below
        raw = None
    layout = (0, "#", "utf-8-sig", False)
    long_lines = [int(m.group(1)) for w in caught for m in BAD_LINE.finditer(str(w.message))]
    if raw is None or long_lines:
        _check_lines(p)  # raises naming the line
    if raw is None:
        raise InputError("cannot read as a TUM file (numbers separated by spaces)", path=p)
    register_layout(p, layout)
    n_fields = 8 - raw.isna().to_numpy()[:, ::-1].argmin(axis=1) if len(raw) else None
    if n_fields is not None:  # padded rows: 4 numbers are a TUM line, other counts are not
        suspect = ~np.isin(n_fields, (4, 8)) | raw["t_s"].isna().to_numpy()
        if suspect.any():
            _check_lines(p)
    return raw


def _read_single_spaced(p: Path, head: bytes, first: str) -> pd.DataFrame | None:
    """The common TUM file, as evo and most tools write it, read by pyarrow's CSV reader
    (about twice pandas' speed): single spaces between 8 (or 4) numbers on every line,
    ``#`` comments only before the first pose. None for anything else (the general
    reader takes it: runs of spaces, tabs, commas, comments further down, a byte-order
    mark, mixed field counts), so no file is read differently, only faster."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    if (not first or head.startswith(b"\xef\xbb\xbf") or b"\t" in head or b"\r" in head
            or "  " in first or first != first.strip()):
        return None
    fields = first.split(" ")
    if len(fields) not in (4, 8):
        return None
    lines = head.split(b"\n")
    skip = 0
    while skip < len(lines) and (not lines[skip].strip() or lines[skip].startswith(b"#")):
        skip += 1
    if skip == len(lines):
        return None
    names = list(TUM_COLUMNS[:len(fields)])
    try:
        table = pcsv.read_csv(
            p, read_options=pcsv.ReadOptions(skip_rows=skip, column_names=names),
            parse_options=pcsv.ParseOptions(delimiter=" ", quote_char=False),
            convert_options=pcsv.ConvertOptions(
                column_types={c: pa.float64() for c in names}, strings_can_be_null=False,
                quoted_strings_can_be_null=False, null_values=[]))
    except (pa.ArrowInvalid, OSError):
        return None
    # one copy at a time: each Arrow column is freed as pandas takes it
    raw = table.to_pandas(split_blocks=True, self_destruct=True)
    del table
    for c in TUM_COLUMNS[len(fields):]:
        raw[c] = np.nan
    if len(raw) and bool(raw["t_s"].isna().any()):
        return None
    return raw


def _check_lines(p: Path) -> None:
    """Find the first line that is not a TUM pose (field count or a non-number) and raise
    naming it; a slow pass over the file, for messages only."""
    with open(p, encoding="utf-8-sig", errors="replace") as f:
        for n, line in enumerate(f, start=1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            parts = s.replace(",", " ").split()
            if len(parts) not in (4, 8):
                raise InputError(f"a TUM line holds 8 numbers (timestamp tx ty tz qx qy qz "
                                 f"qw), got {len(parts)}", path=p, line=n)
            for k, x in enumerate(parts):
                try:
                    float(x)
                except ValueError:
                    raise InputError(f"non-numeric value {x[:30]!r} in a TUM line",
                                     path=p, line=n, field=TUM_COLUMNS[k]) from None


@register_reader("tum", options={"duplicates"},
                 description="TUM trajectory (timestamp tx ty tz qx qy qz qw)")
def read_tum(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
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
