"""Generic tabular positions: CSV and Parquet with a column map and units.

A source is described in the manifest by a column map from canonical names to the file's
columns, e.g. ``columns = { t_s = "timestamp", id = "tag", x_m = "x", y_m = "y" }``, a
``time_unit`` (s, ms, us, ns) and a ``length_unit`` (m, cm, mm). Units are converted here,
once; the returned frame is canonical (see :mod:`rtls_eval.schema`).

Line numbers in error messages are 1-based file lines with the header on line 1 (CSV) or
0-based row numbers (Parquet, which has no lines).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rtls_eval.exceptions import InputError, InputWarning, interrupted, quote, raise_interrupt
from rtls_eval.fileio import DAMAGED, describe
from rtls_eval.io.dialect import (
    TABLE_OPTIONS,
    TableOptions,
    datetime_seconds,
    parse_datetimes,
    physical_line,
    read_csv_table,
)
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.metrics import run_codes
from rtls_eval.schema import Unit, length_factor, time_factor
from rtls_eval.validate import describe as describe_faults
from rtls_eval.validate import raise_first, row_faults

#: Canonical position columns a column map may name.
MAPPABLE: tuple[str, ...] = ("t_s", "id", "x_m", "y_m", "z_m", "camera", "quality", "t_rx_s",
                             "level")
#: Canonical columns that must be present.
REQUIRED: tuple[str, ...] = ("t_s", "x_m", "y_m")


#: How CSV files with a preamble, comment lines or no header were read (skiprows, comment,
#: encoding, header), by path: error messages name the file's own line numbers.
_LAYOUTS: dict[str, tuple[int, str | None, str, bool]] = {}
#: The file line of each data row, by path, for files whose rows are not their data lines
#: in order (lines of other records skipped).
_LINES: dict[str, np.ndarray] = {}


def register_layout(path: str | Path, layout: tuple[int, str | None, str, bool]) -> None:
    """Record how ``path`` was read (skiprows, comment, encoding, header), so that
    :func:`row_label` finds the file line of a row when a message needs it."""
    _LAYOUTS[str(path)] = layout
    _LINES.pop(str(path), None)


def read_table(path: str | Path, options: TableOptions | None = None, *,
               select: Callable[[list[str]], list[str]] | None = None) -> pd.DataFrame:
    """Read a CSV or Parquet file into a raw frame (no conversion).

    The format is chosen by the suffix: ``.parquet``/``.pq`` for Parquet, anything else CSV
    in the dialect of ``options`` (delimiter sniffed unless given; see
    :mod:`rtls_eval.io.dialect`). ``raw.attrs["dialect"]`` says how a CSV was read.
    ``select``: given a Parquet file's column names, the ones to read (the others are
    not read at all); CSV files are read whole.

    Raises
    ------
    InputError
        The file is missing, empty or not parseable.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", path=p)
    opts = options or TableOptions()
    try:
        if p.suffix.lower() in (".parquet", ".pq"):
            return _read_parquet_table(p, select)
        raw, _ = read_csv_table(p, opts)
        if opts.skiprows or opts.comment or not opts.header:
            _LAYOUTS[str(path)] = raw.attrs["layout"]
        else:
            _LAYOUTS.pop(str(path), None)
        lines = raw.attrs.get("lines")
        if lines is not None:
            _LINES[str(path)] = lines
        else:
            _LINES.pop(str(path), None)
        for note in raw.attrs.get("notes", ()):
            warnings.warn(note, InputWarning, stacklevel=3)
        return raw
    except UnicodeDecodeError as exc:
        raise InputError(f"not {opts.encoding} text ({describe(exc)}); set encoding = ...",
                         path=p, field="encoding") from None
    except pd.errors.EmptyDataError:
        raise InputError("file is empty (no header line)", path=p) from None
    except pd.errors.ParserError as exc:
        if interrupted() is not None:  # pandas' C reader makes Ctrl-C / SIGTERM its error
            raise_interrupt()
        raise InputError(f"cannot parse as CSV: {_parser_message(exc)}", path=p) from None
    except (OSError, ValueError, *DAMAGED) as exc:
        if interrupted() is not None:
            raise_interrupt()
        if isinstance(exc, InputError):
            raise
        raise InputError(f"cannot read: {describe(exc)}", path=p) from None


#: pandas' tokenizer error, in its words.
_TOKENIZER = re.compile(r"Expected (\d+) fields in line (\d+), saw (\d+)")


def _parser_message(exc: Exception) -> str:
    """pandas' parser error in rtls-eval's words (the line and what it holds)."""
    m = _TOKENIZER.search(str(exc))
    if m is None:
        return str(exc).replace("Error tokenizing data. C error: ", "")
    return (f"line {m.group(2)} has {m.group(3)} fields where the lines before have "
            f"{m.group(1)}; a log of several record types: keep one with rows = {{ COLUMN = "
            "\"VALUE\" }")


def _read_parquet_table(p: Path, select: Callable[[list[str]], list[str]] | None = None
                        ) -> pd.DataFrame:
    """Parquet -> DataFrame with string columns dictionary-encoded (categoricals): ids and
    cameras repeat, and factorising millions of strings afterwards is the slow part.
    ``select``: see :func:`read_table`."""

    schema = pq.read_schema(p)
    names = None if select is None else select(list(schema.names))
    strings = [f.name for f in schema if (pa.types.is_string(f.type)
               or pa.types.is_large_string(f.type)) and (names is None or f.name in names)]
    file = pq.ParquetFile(p, read_dictionary=strings or None)
    if _by_row_groups(file, names):
        return _read_row_groups(file, names)
    table = pq.read_table(p, columns=names, read_dictionary=strings or None)
    return table.to_pandas(split_blocks=True, self_destruct=True)


#: pandas' types of a text column (in a file's pandas metadata) that
#: :func:`_read_row_groups` reads: it leaves their dtype to ``to_pandas``.
_TEXT_PANDAS_TYPES = frozenset({"unicode", "object", "categorical", "string"})


def _by_row_groups(file: pq.ParquetFile, names: list[str] | None) -> bool:
    """Whether :func:`_read_row_groups` gives what ``to_pandas`` of the whole table gives:
    several row groups of numeric columns (integers without nulls: those would become
    floats) and dictionary-encoded text, and no pandas index or attributes to restore."""
    meta = file.metadata
    if meta.num_row_groups < 2:
        return False  # one group: nothing to save
    schema = file.schema_arrow
    pandas_meta = schema.pandas_metadata or {}
    index = pandas_meta.get("index_columns") or []
    if pandas_meta.get("attributes") or any(
            not isinstance(i, dict) or i.get("kind") != "range" or i.get("start") != 0
            or i.get("step") != 1 or i.get("stop") != meta.num_rows for i in index):
        return False
    described = {c.get("field_name", c.get("name")): c for c in pandas_meta.get("columns", [])}
    wanted = schema.names if names is None else names
    column_index = {meta.row_group(0).column(j).path_in_schema: j
                    for j in range(meta.num_columns)}
    for name in schema.names:
        if name not in wanted:
            continue
        t = schema.field(name).type
        said = described.get(name, {})
        if pa.types.is_dictionary(t):
            if not (pa.types.is_string(t.value_type) or pa.types.is_large_string(t.value_type)):
                return False
            if said and said.get("pandas_type") not in _TEXT_PANDAS_TYPES:
                return False
        elif pa.types.is_integer(t) or (pa.types.is_floating(t) and t.bit_width > 16):
            if said and said.get("numpy_type") != np.dtype(t.to_pandas_dtype()).name:
                return False  # e.g. a nullable Int64 column pandas would restore
            if pa.types.is_integer(t):
                k = column_index.get(name)
                if k is None:
                    return False
                for g in range(meta.num_row_groups):
                    stats = meta.row_group(g).column(k).statistics
                    if stats is None or not stats.has_null_count or stats.null_count:
                        return False
        else:
            return False
    return True


def _read_row_groups(file: pq.ParquetFile, names: list[str] | None) -> pd.DataFrame:
    """The table one row group at a time, each numeric column copied into its own numpy
    array as it comes (see :func:`_by_row_groups`): Arrow holds one row group, not the
    whole table next to its conversion (0.12 GB less at the peak for 4.85 x 10^6 UWB
    samples), and the frame is the one ``to_pandas`` makes."""
    schema = file.schema_arrow
    fields = [f for f in schema if names is None or f.name in names]
    n = file.metadata.num_rows
    arrays = {f.name: np.empty(n, dtype=f.type.to_pandas_dtype()) for f in fields
              if not pa.types.is_dictionary(f.type)}
    chunks: dict[str, list[pa.Array]] = {f.name: [] for f in fields if f.name not in arrays}
    start = 0
    for g in range(file.metadata.num_row_groups):
        group = file.read_row_group(g, columns=[f.name for f in fields])
        for name, col in zip(group.column_names, group.columns, strict=True):
            if name in chunks:  # codes and a small dictionary: unified by pyarrow below
                chunks[name].extend(col.chunks)
                continue
            at = start
            for part in col.chunks:
                arrays[name][at:at + len(part)] = part.to_numpy(zero_copy_only=False)
                at += len(part)
        start += group.num_rows
        del group
    # the text columns through to_pandas of a table (codes and dictionaries: small), so
    # that the file's pandas metadata decides their dtype as it would for the whole table
    texts = pa.table({k: pa.chunked_array(v, type=schema.field(k).type)
                      for k, v in chunks.items()}, metadata=schema.metadata
                     ).to_pandas(split_blocks=True) if chunks else None
    data = {f.name: arrays[f.name] if f.name in arrays else texts[f.name]  # type: ignore[index]
            for f in fields}
    return pd.DataFrame(data, copy=False)


def is_parquet(path: str | Path) -> bool:
    """Return True if ``path`` is read as Parquet."""
    return Path(path).suffix.lower() in (".parquet", ".pq")


def row_label(path: str | Path, index: int) -> int:
    """Return the line (CSV: header is line 1, or the file's own line after a preamble and
    comment lines) or row (Parquet) number of raw row ``index``."""
    if is_parquet(path):
        return index
    lines = _LINES.get(str(path))
    if lines is not None and 0 <= index < lines.size:
        return int(lines[index])
    layout = _LAYOUTS.get(str(path))
    return index + 2 if layout is None else physical_line(path, index, layout)


def numeric(raw: pd.DataFrame, column: str, *, path: str | Path, field: str) -> np.ndarray:
    """Return ``raw[column]`` as float64, naming the first non-numeric line if any.

    Empty cells become NaN (counted by the caller); any other text is an error.

    Raises
    ------
    InputError
        Naming the file, line, field and offending value.
    """
    s = raw[column]
    if s.dtype.kind in "fiu":
        return s.to_numpy(dtype="float64")
    if s.dtype.kind == "b":
        raise InputError("expected numbers, got booleans", path=path, field=field)
    conv = pd.to_numeric(s, errors="coerce")
    bad = conv.isna() & s.notna() & (s.astype(str).str.strip() != "")
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise InputError(
            f"non-numeric value {quote(s.iloc[i])} (expected a number; {int(bad.sum())} such "
            "row(s))",
            path=path,
            line=row_label(path, i),
            field=column,
        )
    return conv.to_numpy(dtype="float64")


def times_to_seconds(raw: pd.DataFrame, column: str, unit: Unit, *, path: str | Path,
                     options: TableOptions | None = None) -> np.ndarray:
    """Convert a time column to float64 seconds, exactly for integer nanoseconds epochs.

    A date-time column (Parquet timestamps, or strings: ISO 8601 or ``time_format``)
    becomes UNIX seconds: UTC when it carries a time zone or offset, in ``timezone`` when
    it is naive, and read as UTC when it is naive and no timezone is given (an InputWarning
    says so).
    """
    factor = time_factor(unit, path=str(path))
    opts = options or TableOptions()
    s = raw[column]
    if s.dtype.kind not in "fiubM" and not isinstance(s.dtype, pd.DatetimeTZDtype) and (
            opts.time_format is not None or not _all_numeric(s)):
        if factor != 1.0:
            raise InputError("a date-time column carries its own unit: remove time_unit",
                             path=path, field=column)
        out, naive = parse_datetimes(s, opts, path=path, field=column,
                                     line=lambda i: row_label(path, i))
        if naive:
            warnings.warn(f"{path}: column {quote(column)} holds date-times without a time "
                          "zone; read as UTC (set timezone = ... for local times)",
                          InputWarning, stacklevel=3)
        return out
    if s.dtype.kind == "M" or isinstance(s.dtype, pd.DatetimeTZDtype):
        if factor != 1.0:
            raise InputError("a date-time column carries its own unit: remove time_unit",
                             path=path, field=column)
        if not isinstance(s.dtype, pd.DatetimeTZDtype):
            warnings.warn(f"{path}: column {quote(column)} holds date-times without a time zone; "
                          "read as UTC", InputWarning, stacklevel=3)
        return datetime_seconds(s)
    per = round(1.0 / factor) if factor < 1.0 else 0
    if s.dtype.kind in "iu" and per and abs(per * factor - 1.0) < 1e-12:  # exact: 1/k s
        v = s.to_numpy(dtype="int64")
        whole, frac = np.divmod(v, per)
        return whole.astype("float64") + frac.astype("float64") / per
    v = numeric(raw, column, path=path, field=column)
    return v * factor if factor != 1.0 else v


#: Cells of a text time column looked at to tell numbers from date-times.
SNIFF_CELLS = 64


def _all_numeric(s: pd.Series) -> bool:
    """Whether a text time column holds numbers (its first non-empty cells parse as
    numbers): then :func:`numeric` reads it and names any cell that is not one."""
    head = s.dropna().head(SNIFF_CELLS * 4).astype(str).str.strip()
    head = head[head != ""].head(SNIFF_CELLS)
    if head.empty:
        return True
    return bool(pd.to_numeric(head, errors="coerce").notna().any())


def labels(s: pd.Series) -> pd.Categorical:
    """A label column (ids, cameras) as a Categorical of strings.

    Factorises in the column's own dtype (fast for integer tag ids), then names the
    categories as strings (integral floats without ".0"); missing labels become the string
    "nan".
    """
    if isinstance(s.dtype, pd.CategoricalDtype):
        cats = pd.Index([str(u) for u in s.cat.categories])
        if not cats.has_duplicates and not bool(s.isna().any()):
            return pd.Categorical.from_codes(s.cat.codes.to_numpy(), categories=cats,
                                             validate=False)
        s = s.astype(object)
    codes, uniques = pd.factorize(s, use_na_sentinel=False)
    cats = pd.Index(_label_texts(uniques), dtype=object)
    if np.asarray(uniques).dtype.kind in "iu":  # distinct integers: distinct texts
        return pd.Categorical.from_codes(codes, categories=cats, validate=False)
    if cats.has_duplicates:  # e.g. 1 and "1" in one column
        return pd.Categorical([_label(u) for u in s])
    return pd.Categorical.from_codes(codes, categories=cats)


def _label_texts(uniques: Any) -> list[str] | np.ndarray:
    """The texts of factorised labels, integers (and integral floats) spelt as integers;
    whole arrays at a time for integer and text columns (a truth of 40 000 people)."""
    a = np.asarray(uniques)
    if a.dtype.kind in "iu":  # str of Python ints: faster than numpy's astype(str)
        return np.array(list(map(str, a.tolist())), dtype=object)
    if a.dtype.kind == "f" and a.size and bool(np.all(np.isfinite(a))) and bool(
            np.all(a == np.round(a))) and float(np.max(np.abs(a))) < 2.0**53:
        return np.array(list(map(str, a.astype(np.int64).tolist())), dtype=object)
    if a.dtype == object and all(type(u) is str for u in a):
        return a
    return [_label(u) for u in uniques]


def _label(u: object) -> str:
    """A label as text; an integral float (a tag id column with a gap, read as float) keeps
    its integer spelling: 27196.0 -> "27196"."""
    if isinstance(u, float | np.floating) and np.isfinite(u) and float(u).is_integer():
        return str(int(u))
    return str(u)


def constant_labels(value: str, n: int) -> pd.Categorical:
    """A Categorical of ``n`` copies of ``value``."""
    return pd.Categorical.from_codes(np.zeros(n, dtype=np.int8), categories=[value])


def resolve_columns(
    raw: pd.DataFrame,
    columns: Mapping[str, str] | None,
    *,
    path: str | Path,
    required: tuple[str, ...] = REQUIRED,
    mappable: tuple[str, ...] = MAPPABLE,
) -> dict[str, str]:
    """Return the map canonical name -> file column, checking both sides.

    Without a column map, canonical names are looked up in the file as they are (``t_s``,
    ``id``, ``x_m``, ...). With one, a required column the map leaves out is still found
    under its canonical name, but an optional one (``id``, ``z_m``, ``camera``, ...) is
    read only when the map names it: a file column that happens to be named like one (an
    ``id`` beside a one-body reference) changes nothing unless it is mapped.
    """
    if columns is None:
        cmap = {c: c for c in mappable if c in raw.columns}
    else:
        unknown = [k for k in columns if k not in mappable]
        if unknown:
            raise InputError(
                f"column map names unknown canonical column {quote(unknown[0])}; "
                f"allowed: {', '.join(mappable)}",
                path=path,
                field=f"columns.{unknown[0]}",
            )
        cmap = dict(columns)
        for c in required:
            if c not in cmap and c in raw.columns and c not in cmap.values():
                cmap[c] = c
    missing = [c for c in required if c not in cmap]
    if missing:
        raise InputError(
            f"no column for {', '.join(missing)}: map it with "
            f"columns = {{ {missing[0]} = \"...\" }}; "
            f"file columns: {file_columns(raw)}{_no_header_hint(raw)}",
            path=path,
            field=missing[0],
        )
    written = raw.attrs.get("header_names")
    for canon, col in cmap.items():
        if written is not None and written.count(col) > 1:
            at = [i + 1 for i, w in enumerate(written) if w == col]
            raise InputError(
                f"column {quote(col)} (mapped to {canon}) is named {len(at)} times in the "
                f"header (fields {', '.join(map(str, at))}); rename one, or read the file "
                "with header = false and names = [...]", path=path, field=col)
        if col not in raw.columns:
            raise InputError(
                f"column {quote(col)} (mapped to {canon}) is not in the file; file columns: "
                f"{file_columns(raw)}{_no_header_hint(raw)}",
                path=path, field=col,
            )
    return cmap


def file_columns(raw: pd.DataFrame) -> str:
    """The file's column names for a message, as the header writes them."""
    written = raw.attrs.get("header_names")
    names = written if written is not None else list(map(str, raw.columns))
    return ", ".join(names)


def _no_header_hint(raw: pd.DataFrame) -> str:
    """A hint when the "header" read is a row of numbers (a file without a header)."""
    written = raw.attrs.get("header_names") or list(map(str, raw.columns))
    if not raw.attrs.get("dialect") or not written:
        return ""
    numeric_names = sum(_is_number(str(w)) for w in written)
    if numeric_names * 2 < len(written):
        return ""
    return ("; the first line holds numbers: a file without a header needs header = false "
            "(and names = [...], or the fields by number: \"1\", \"2\", ...)")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def sort_by_time(
    df: pd.DataFrame, *, path: str | Path, notes: list[str], by: tuple[str, ...] = ("t_s",)
) -> pd.DataFrame:
    """Sort ``df`` by time (stable) if it is not, with an :class:`InputWarning` and a note."""
    t = df["t_s"].to_numpy()
    back = t[1:] < t[:-1]  # a boolean pass, no float temporary
    if t.size > 1 and bool(back.any()):
        n_back = int(np.count_nonzero(back))
        msg = f"{path}: timestamps not monotonic ({n_back} step(s) back in time); sorted"
        warnings.warn(msg, InputWarning, stacklevel=3)
        notes.append(msg)
        df = df.sort_values(list(by), kind="stable").reset_index(drop=True)
    return df


def duplicate_rows(df: pd.DataFrame) -> np.ndarray:
    """Mask of the samples that repeat an earlier sample exactly (same id, camera, time and
    position) in a time-sorted frame: a row exported twice. Only runs of equal times are
    examined, so the usual case costs one comparison per row."""
    t = df["t_s"].to_numpy()
    out = np.zeros(t.size, dtype=bool)
    if t.size < 2:
        return out
    rows = _equal_time_rows(t)
    if rows.size == 0:
        return out
    key = _id_time_key(df, rows)
    if key is not None:  # an exact repeat shares its id and time: only those rows
        rows = rows[pd.Series(key).duplicated(keep=False).to_numpy()]
        if rows.size == 0:
            return out
    cols = [c for c in ("id", "camera", "t_s", "x_m", "y_m", "z_m") if c in df.columns]
    out[rows] = df.iloc[rows].duplicated(cols).to_numpy()
    return out


def duplicate_times(df: pd.DataFrame) -> int:
    """Number of samples repeating the (id, t_s) of an earlier sample, for a time-sorted
    frame (cheap: only runs of equal times are examined)."""
    t = df["t_s"].to_numpy()
    if t.size < 2:
        return 0
    rows = _equal_time_rows(t)
    if rows.size == 0:
        return 0
    key = _id_time_key(df, rows)
    if key is not None:
        return int(pd.Series(key).duplicated().sum())
    return int(df.iloc[rows].duplicated(["id", "t_s"]).sum())


def _id_time_key(df: pd.DataFrame, rows: np.ndarray) -> np.ndarray | None:
    """One int64 per row of ``rows`` (the ascending rows of equal-time runs of a
    time-sorted frame), equal exactly for rows of the same id and time: the run of the time
    and the id's category code (a missing id is one value, as pandas' ``duplicated`` counts
    it). None when the ids are not categorical."""
    ids = df["id"]
    if not isinstance(ids.dtype, pd.CategoricalDtype):
        return None
    run = run_codes(df["t_s"].to_numpy()[rows])  # different runs have different times
    codes = ids.cat.codes.to_numpy()[rows].astype(np.int64) + 1
    return run * (len(ids.cat.categories) + 1) + codes


def _equal_time_rows(t: np.ndarray) -> np.ndarray:
    """Ascending indices of the rows whose time equals a neighbour's, in time-sorted
    ``t`` (one mask: no sort or hash of the indices)."""
    same = t[1:] == t[:-1]
    mask = np.zeros(t.size, dtype=bool)
    mask[:-1] = same
    mask[1:] |= same
    return np.flatnonzero(mask)


def missing_column(n: int) -> np.ndarray:
    """A column of ``n`` NaN that takes no memory (a read-only broadcast view): the z of 2D
    systems. The fusion's and the alignment's row selections keep it a view
    (:func:`rtls_eval.schema.constant_view`); a pandas selection copies it."""
    return np.broadcast_to(np.nan, n)


def to_positions(
    raw: pd.DataFrame,
    *,
    path: str | Path,
    fmt: str,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "unknown",
    source_name: str | None = None,
    options: TableOptions | None = None,
    consume: bool = False,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Turn a raw table into a canonical positions frame.

    Rows with NaN time or NaN x/y are not returned; they are counted in
    ``meta.skipped`` (``nan_time``, ``nan_position``), and so are rows repeating an earlier
    row exactly (``duplicate``: id, time and position). Rows out of time order are sorted
    (warning, note). Several positions of one id (and camera) at one time follow
    ``options.duplicates``: ``"keep"`` (the default for positions: a detector reports many
    positions per frame; noted), ``"error"``, or ``"mean"`` / ``"first"`` / ``"last"``
    (one row each; the others counted as ``duplicate_time``).

    ``consume``: the caller hands ``raw`` over; a raw coordinate column is removed once it
    is converted (integer millimetres become new float arrays: the raw column and its
    conversion then coexist one at a time, not all three).
    """
    opts = options or TableOptions()
    lf = length_factor(length_unit, path=str(path))
    cmap = resolve_columns(raw, columns, path=path)
    n = len(raw)
    t = times_to_seconds(raw, cmap["t_s"], time_unit, path=path, options=opts)
    data: dict[str, object] = {"t_s": t}
    data["system"] = constant_labels(system, n)
    if "id" in cmap:
        data["id"] = labels(raw[cmap["id"]])
    else:
        data["id"] = constant_labels(source_name or Path(path).stem, n)
    mapped = list(cmap.values())
    for c in ("x_m", "y_m", "z_m"):
        if c in cmap:
            v = numeric(raw, cmap[c], path=path, field=cmap[c])
            if lf != 1.0:  # in place when the conversion made a new array (integer mm)
                v = (np.multiply(v, lf, out=v) if v.flags.owndata and v.flags.writeable
                     else v * lf)
            data[c] = v
            if consume and mapped.count(cmap[c]) == 1:
                del raw[cmap[c]]
        else:
            data[c] = missing_column(n)
    if "camera" in cmap:
        data["camera"] = labels(raw[cmap["camera"]])
    if "quality" in cmap:
        data["quality"] = numeric(raw, cmap["quality"], path=path, field=cmap["quality"])
    if "t_rx_s" in cmap:
        data["t_rx_s"] = times_to_seconds(raw, cmap["t_rx_s"], time_unit, path=path,
                                          options=opts)
    if "level" in cmap:  # the floor (building level) the system reports, as text
        data["level"] = labels(raw[cmap["level"]])
    df = pd.DataFrame(data, copy=False)  # no block consolidation: one array per column
    skipped: dict[str, int] = dict(raw.attrs.get("skipped", {}))
    notes: list[str] = list(raw.attrs.get("notes", ()))
    faults = row_faults(t, df["x_m"].to_numpy(), df["y_m"].to_numpy(),
                        df["z_m"].to_numpy())
    if faults:  # the validation boundary's rule, here where the file lines are known
        if opts.strict:
            raise_first(faults, path=str(path), line_of=lambda i: row_label(path, i),
                        values={"t_s": t, **{c: df[c].to_numpy() for c in
                                             ("x_m", "y_m", "z_m")}})
        bad = np.zeros(n, dtype=bool)
        for reason, mask in faults.items():
            skipped[reason] = int(mask.sum())
            bad |= mask
        msg = (f"{path}: {int(bad.sum())} row(s) without a usable time or position skipped "
               f"({describe_faults(faults, lambda i: f'on line {row_label(path, i)}')})")
        warnings.warn(msg, InputWarning, stacklevel=2)
        notes.append(msg)
        df = df[~bad].reset_index(drop=True)
    df = sort_by_time(df, path=path, notes=notes)
    dup = duplicate_rows(df)
    if dup.any():  # the same row twice would count twice in every statistic
        k = int(dup.sum())
        skipped["duplicate"] = k
        msg = (f"{path}: {k} row(s) repeating an earlier row exactly (id, time, position) "
               "skipped (duplicate)")
        warnings.warn(msg, InputWarning, stacklevel=2)
        notes.append(msg)
        df = df[~dup].reset_index(drop=True)
    policy = opts.duplicates or "keep"
    n_dup = duplicate_times(df)
    if n_dup and policy == "keep":
        notes.append(f"{n_dup} duplicate timestamp(s) within one id kept (different "
                     "positions)")
    elif n_dup and policy == "error":
        raise InputError(f"{n_dup} row(s) repeat the time of an earlier row of the same id "
                         "with another position; choose duplicates = \"mean\", \"first\" "
                         "or \"last\" (or \"keep\")", path=path, field="duplicates")
    elif n_dup:
        df = merge_duplicate_times(df, policy)
        skipped["duplicate_time"] = n_dup
        notes.append(f"{n_dup} row(s) at the time of an earlier row of the same id merged "
                     f"(duplicates = {policy!r}; counted as duplicate_time)")
    dialect = raw.attrs.get("dialect")
    if dialect:
        notes.append("read as " + ", ".join(f"{k} {v!r}" for k, v in dialect.items()))
    n_read = n + int(raw.attrs.get("skipped", {}).get("other_record", 0))
    meta = ReadMeta(format=fmt, path=str(path), lines_read=n_read, rows=len(df),
                    skipped=skipped,
                    notes=tuple(notes), details={"dialect": dialect} if dialect else {})
    return df, meta


def merge_duplicate_times(df: pd.DataFrame, policy: str) -> pd.DataFrame:
    """One row per (id, camera, time) of a time-sorted frame: the mean position
    (``"mean"``), or the first or last row (``"first"``, ``"last"``)."""
    keys = [c for c in ("id", "camera", "t_s") if c in df.columns]
    if policy in ("first", "last"):
        return df[~df.duplicated(keys, keep=policy)].reset_index(drop=True)
    dup = df.duplicated(keys, keep=False).to_numpy()
    if not dup.any():
        return df
    coords = [c for c in ("x_m", "y_m", "z_m", "quality") if c in df.columns]
    means = df[dup].groupby(keys, observed=True, sort=False)[coords].mean()
    first = df[dup & ~df.duplicated(keys, keep="first").to_numpy()]
    idx = pd.MultiIndex.from_frame(first[keys])
    first = first.copy()
    first[coords] = means.reindex(idx).to_numpy()
    out = pd.concat([df[~dup], first]).sort_values("t_s", kind="stable")
    return out.reset_index(drop=True)


@register_reader("csv", options=TABLE_OPTIONS,
                 description="CSV positions with a column map and units")
def read_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "unknown",
    source_name: str | None = None,
    **dialect: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read positions from a CSV file.

    Parameters
    ----------
    path
        CSV file with a header line.
    columns
        Map canonical name -> file column (``t_s``, ``x_m``, ``y_m`` required; ``id``,
        ``z_m``, ``camera``, ``quality``, ``t_rx_s`` optional). Without it the file must use
        the canonical names.
    time_unit
        Unit of the time columns: s, ms, us or ns (UNIX epoch), or a positive number of
        seconds per unit (frame numbers at 10 Hz: 0.1).
    length_unit
        Unit of the coordinates: m, cm or mm, or a positive number of metres per unit (a
        2.5 cm grid: 0.025).
    system
        Value of the ``system`` column ("uwb", "cv", ...).
    source_name
        ``id`` of every row when the file has no id column (default: the file's stem).
    **dialect
        :class:`rtls_eval.io.dialect.TableOptions` fields: ``delimiter`` (default sniffed),
        ``comment``, ``decimal``, ``skiprows``, ``encoding``, ``time_format``,
        ``timezone``, ``duplicates``.

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time, and what was read and skipped (the
        dialect used in ``meta.details["dialect"]`` and the notes).
    """
    return _read(path, "csv", columns, time_unit, length_unit, system, source_name, dialect)


@register_reader("parquet", options=TABLE_OPTIONS,
                 description="Parquet positions with a column map and units")
def read_parquet(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "unknown",
    source_name: str | None = None,
    **dialect: Any,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read positions from a Parquet file; the parameters are those of :func:`read_csv`
    (of the dialect, ``time_format``, ``timezone`` and ``duplicates`` apply)."""
    return _read(path, "parquet", columns, time_unit, length_unit, system, source_name,
                 dialect)


def _read(path: str | Path, fmt: str, columns: Mapping[str, str] | None, time_unit: Unit,
          length_unit: Unit, system: str, source_name: str | None, dialect: dict[str, Any]
          ) -> tuple[pd.DataFrame, ReadMeta]:
    opts = TableOptions.from_options(dialect, path=path)

    def mapped(names: list[str]) -> list[str]:  # only the columns the map resolves to
        cmap = resolve_columns(pd.DataFrame(columns=names), columns, path=path)
        return [n for n in names if n in cmap.values()]

    return to_positions(read_table(path, opts, select=mapped), path=path, fmt=fmt,
                        columns=columns, time_unit=time_unit, length_unit=length_unit,
                        system=system, source_name=source_name, options=opts, consume=True)
