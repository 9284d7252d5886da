"""How a user's table is written: CSV dialects, date-time strings, time zones, duplicates.

Exports from Excel, European locales, motion-capture and RTLS tools differ in delimiter
(``,`` ``;`` tab, aligned whitespace), decimal mark, comment lines, preamble lines and
encoding (UTF-8 with or without BOM), and write time as numbers or as date-time strings.
:class:`TableOptions` names all of it once; readers of positions and references accept its
fields as manifest keys (:data:`TABLE_OPTIONS`).

Inside the library time is float seconds since the UNIX epoch, UTC: date-time strings are
parsed (ISO 8601, or ``time_format`` in strftime notation), naive ones are placed in
``timezone`` (an IANA name, via zoneinfo), and strings with different UTC offsets in one
column are refused with the line.
"""

from __future__ import annotations

import codecs
import csv
import re
import warnings
import zoneinfo
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from rtls_eval.exceptions import InputError, quote

#: Manifest keys of :class:`TableOptions` (sources in csv/parquet/tum, references).
TABLE_OPTIONS: frozenset[str] = frozenset({
    "delimiter", "comment", "decimal", "skiprows", "encoding", "time_format", "timezone",
    "duplicates", "strict", "header", "names", "rows"})

#: Delimiters the sniffer chooses between ("whitespace": runs of spaces or tabs).
DELIMITERS: tuple[str, ...] = (",", ";", "\t", "whitespace")

#: What to do with several rows of one target at one time.
DUPLICATE_POLICIES: tuple[str, ...] = ("error", "mean", "first", "last", "keep")

#: Bytes read to sniff a delimiter.
SNIFF_BYTES = 64 * 1024


@dataclass(frozen=True)
class TableOptions:
    """How a table file is written (every field optional).

    Attributes
    ----------
    delimiter
        ``","``, ``";"``, ``"\\t"`` (or ``"tab"``), ``"whitespace"``; None: sniffed.
    comment
        A character starting comment lines (and the rest of a line), e.g. ``"#"``.
    decimal
        Decimal mark of numbers (``"."`` or ``","``).
    skiprows
        Lines before the header (a preamble).
    encoding
        Text encoding; the default reads UTF-8 with or without a BOM.
    time_format
        strftime format of date-time strings (default: ISO 8601).
    timezone
        IANA time-zone name for naive date-times (``"Europe/Copenhagen"``); None: UTC
        (with a warning).
    duplicates
        Several rows of one target at one time: ``"error"``, ``"mean"``, ``"first"``,
        ``"last"`` or ``"keep"``; None: the reader's default.
    strict
        A row without a usable time or position (NaN, infinite, beyond
        :data:`rtls_eval.validate.MAX_COORDINATE_M`) is an error naming its line and field,
        instead of being skipped and counted.
    header
        Whether the first line (after the preamble) names the columns. A file without one
        (``header = false``) gets its names from ``names``, or is numbered "1", "2", ...
        (the fields as awk counts them).
    names
        Names of the columns of a file without a header, in order.
    rows
        Keep only the rows whose named column equals the value (``rows = { 1 = "range2" }``
        keeps one record type of a mixed log); the others, and rows with more fields than
        the header, are counted as ``other_record``.
    """

    delimiter: str | None = None
    comment: str | None = None
    decimal: str = "."
    skiprows: int = 0
    encoding: str = "utf-8-sig"
    time_format: str | None = None
    timezone: str | None = None
    duplicates: str | None = None
    strict: bool = False
    header: bool = True
    names: tuple[str, ...] | None = None
    rows: tuple[tuple[str, str], ...] = ()

    @classmethod
    def from_options(cls, options: dict[str, Any] | None, *, path: str | Path | None = None
                     ) -> TableOptions:
        """Check and collect the :data:`TABLE_OPTIONS` of a manifest table.

        Raises
        ------
        InputError
            An option of the wrong type or value (naming it).
        """
        o = dict(options or {})
        unknown = sorted(set(o) - TABLE_OPTIONS)
        if unknown:
            raise InputError(f"unknown table option {quote(unknown[0])}; allowed: "
                             f"{', '.join(sorted(TABLE_OPTIONS))}", path=path, field=unknown[0])
        for k in ("delimiter", "comment", "decimal", "encoding", "time_format", "timezone",
                  "duplicates"):
            if k in o and not isinstance(o[k], str):
                raise InputError(f"{k} must be a string, got {quote(o[k])}", path=path, field=k)
        d = o.get("delimiter")
        if d is not None:
            d = {"tab": "\t", "\\t": "\t", "space": "whitespace"}.get(d, d)
            if d not in DELIMITERS and len(d) != 1:
                raise InputError(f"delimiter must be one character or 'whitespace', got "
                                 f"{quote(o['delimiter'])}", path=path, field="delimiter")
        c = o.get("comment")
        if c is not None and len(c) != 1:
            raise InputError(f"comment must be one character, got {quote(c)}", path=path,
                             field="comment")
        dec = o.get("decimal", ".")
        if dec not in (".", ","):
            raise InputError(f"decimal must be '.' or ',', got {quote(dec)}", path=path,
                             field="decimal")
        if dec == "," and d == ",":
            raise InputError("decimal ',' needs another delimiter", path=path, field="decimal")
        sk = o.get("skiprows", 0)
        if isinstance(sk, bool) or not isinstance(sk, int) or sk < 0:
            raise InputError(f"skiprows must be a whole number >= 0, got {quote(sk)}", path=path,
                             field="skiprows")
        enc = o.get("encoding", "utf-8-sig")
        try:  # any spelling of UTF-8 reads with or without a BOM
            enc = "utf-8-sig" if codecs.lookup(enc).name == "utf-8" else enc
        except LookupError:
            raise InputError(f"unknown encoding {quote(enc)}", path=path,
                             field="encoding") from None
        tz = o.get("timezone")
        if tz is not None:
            zone(tz, path=path)
        dup = o.get("duplicates")
        if dup is not None and dup not in DUPLICATE_POLICIES:
            raise InputError(f"duplicates must be one of {', '.join(DUPLICATE_POLICIES)}, got "
                             f"{quote(dup)}", path=path, field="duplicates")
        strict = o.get("strict", False)
        if not isinstance(strict, bool):
            raise InputError(f"strict must be true or false, got {quote(strict)}", path=path,
                             field="strict")
        header = o.get("header", True)
        if not isinstance(header, bool):
            raise InputError(f"header must be true or false, got {quote(header)}", path=path,
                             field="header")
        names = o.get("names")
        if names is not None:
            if header:
                raise InputError("names are for a file without a header: add header = false",
                                 path=path, field="names")
            if (not isinstance(names, list | tuple) or not names
                    or not all(isinstance(x, str) and x.strip() for x in names)):
                raise InputError(f"names must be a list of column names, got {quote(names)}",
                                 path=path, field="names")
            names = tuple(x.strip() for x in names)
            twice = sorted({x for x in names if names.count(x) > 1})
            if twice:
                raise InputError(f"column name {quote(twice[0])} given twice in names",
                                 path=path, field="names")
        rows = o.get("rows", {})
        if not isinstance(rows, dict) or not all(
                isinstance(v, str | int | float) and not isinstance(v, bool)
                for v in rows.values()):
            raise InputError("rows must be a table of column = value (rows = { 1 = "
                             f"\"range2\" }}), got {quote(rows)}", path=path, field="rows")
        return cls(delimiter=d, comment=c, decimal=dec, skiprows=sk, encoding=enc,
                   time_format=o.get("time_format"), timezone=tz, duplicates=dup,
                   strict=strict, header=header, names=names,
                   rows=tuple((str(k), _cell_text(v)) for k, v in rows.items()))


def _cell_text(v: str | int | float) -> str:
    """A ``rows`` value as the text of a cell (an integral number without ".0")."""
    if isinstance(v, float) and v.is_integer():
        return str(int(v))
    return str(v).strip()


def zone(name: str, *, path: str | Path | None = None) -> zoneinfo.ZoneInfo:
    """The IANA time zone ``name``.

    Raises
    ------
    InputError
        An unknown name.
    """
    try:
        return zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError):
        raise InputError(f"unknown timezone {quote(name)} (an IANA name such as "
                         "'Europe/Copenhagen' or 'UTC')", path=path, field="timezone") from None


def _head_lines(path: Path, options: TableOptions) -> list[str]:
    """The first (up to 50) lines after the preamble that are neither blank nor comments
    (the header, if any, first)."""
    with open(path, "rb") as f:
        head = f.read(SNIFF_BYTES)
    text = head.decode(options.encoding, errors="replace")
    lines = text.splitlines()[options.skiprows:]
    if len(head) == SNIFF_BYTES and lines:
        lines = lines[:-1]  # the last line may be cut
    if options.comment:
        lines = [ln for ln in lines if not ln.lstrip().startswith(options.comment)]
    return [ln for ln in lines if ln.strip()][:50]


def _fields(line: str, delimiter: str) -> list[str]:
    """The fields of one line in ``delimiter`` ("whitespace": runs of blanks)."""
    if delimiter == "whitespace":
        return line.split()
    try:
        return next(csv.reader([line], delimiter=delimiter, skipinitialspace=True))
    except (csv.Error, StopIteration):
        return line.split(delimiter)


def sniff_delimiter(path: Path, options: TableOptions,
                    lines: list[str] | None = None) -> str:
    """The delimiter of a CSV file: ``,`` ``;`` tab, or whitespace (aligned columns).

    Looks at the first lines after the preamble (comment lines left out): a delimiter that
    splits every line into the same number (> 1) of fields wins, in the order of
    :data:`DELIMITERS`; a decimal comma rules out the comma. Lines of several lengths (a
    log of several record types) choose the delimiter that splits the most of them.
    ``lines``: the file's first lines when the caller has read them (:func:`_head_lines`).
    """
    if lines is None:
        lines = _head_lines(path, options)
    if not lines:
        return ","
    candidates = [d for d in DELIMITERS if not (d == "," and options.decimal == ",")]
    for d in candidates:
        counts = {len(_fields(ln, d)) for ln in lines}
        if len(counts) == 1 and counts.pop() > 1:
            return d
    # ragged lines (several record types): the delimiter splitting most lines, the header
    # line deciding ties
    def score(d: str) -> tuple[int, int]:
        split = sum(len(_fields(ln, d)) > 1 for ln in lines)
        return split, len(_fields(lines[0], d))

    best = max(candidates, key=score)
    return best if score(best)[0] else ","


#: pandas' warning for a line with more fields than the header.
BAD_LINE = re.compile(r"Skipping line (\d+): expected (\d+) fields, saw (\d+)")


def read_csv_table(path: Path, options: TableOptions) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read a CSV file as written (no conversion) with its dialect.

    Lines with more fields than the header (or than ``names``), and with a ``rows``
    filter the rows of other record types, are not returned: they are counted in
    ``raw.attrs["skipped"]`` (``other_record``) with a note, and ``raw.attrs["lines"]``
    gives the file line of each row returned (None: the rows are the file's data lines in
    order).

    Returns
    -------
    (DataFrame, dict)
        The raw table (an unnamed leading index column dropped) and the dialect used
        (``delimiter``, ``sniffed``, ...) for the read metadata.

    Raises
    ------
    InputError
        A ``rows`` filter naming a column the file lacks; a header naming one column twice
        where that column is used (see :func:`rtls_eval.io.tabular.resolve_columns`).
    """
    sniffed = options.delimiter is None
    head = _head_lines(path, options)
    d = sniff_delimiter(path, options, head) if sniffed else options.delimiter
    assert d is not None
    sep = r"\s+" if d == "whitespace" else d
    kwargs: dict[str, Any] = {}
    extra: list[str] = []
    if not options.header:
        width = max((len(_fields(ln, d)) for ln in head), default=0)
        names = list(options.names or (str(i) for i in range(1, width + 1)))
        extra = [f"\x00extra{i}" for i in range(max(0, width - len(names)))]
        kwargs = {"header": None, "names": names + extra, "index_col": False}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", pd.errors.ParserWarning)
        raw = pd.read_csv(path, sep=sep, comment=options.comment, decimal=options.decimal,
                          skiprows=options.skiprows, encoding=options.encoding,
                          skipinitialspace=d != "whitespace", on_bad_lines="warn", **kwargs)
    long_lines = [int(m.group(1)) for w in caught if issubclass(w.category,
                                                                  pd.errors.ParserWarning)
                  for m in BAD_LINE.finditer(str(w.message))]
    for w in caught:  # anything else pandas says is passed on
        if not (issubclass(w.category, pd.errors.ParserWarning)
                and BAD_LINE.search(str(w.message))):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    dropped = []
    if not isinstance(raw.index, pd.RangeIndex):  # rows one field longer than the header
        raw = raw.reset_index(drop=True)
        dropped.append("(index)")
    if options.header and len(raw.columns) and str(raw.columns[0]).startswith("Unnamed: 0"):
        dropped.append(str(raw.columns[0]))
        raw = raw.drop(columns=raw.columns[0])
    raw.columns = [str(c).strip() for c in raw.columns]
    keep = np.ones(len(raw), dtype=bool)
    too_long = np.zeros(len(raw), dtype=bool)
    for c in extra:  # a line longer than ``names``: another record type
        too_long |= raw[c].notna().to_numpy()
    if extra:
        raw = raw.drop(columns=extra)
    other = too_long.copy()
    for column, value in options.rows:
        if column not in raw.columns:
            raise InputError(f"rows names column {quote(column)}, which is not in the file; "
                             f"file columns: {', '.join(map(str, raw.columns))}", path=path,
                             field=f"rows.{column}")
        other |= ~_equals(raw[column], value)
    dialect: dict[str, Any] = {"delimiter": "tab" if d == "\t" else d, "sniffed": sniffed}
    if not options.header:
        dialect["header"] = False
    if options.decimal != ".":
        dialect["decimal"] = options.decimal
    if options.comment:
        dialect["comment"] = options.comment
    if options.skiprows:
        dialect["skiprows"] = options.skiprows
    if dropped:
        dialect["index_column_ignored"] = True
    layout = (options.skiprows, options.comment, options.encoding, options.header)
    lines: np.ndarray | None = None
    n_other = len(long_lines) + int(other.sum())
    if n_other:
        lines = data_lines(path, layout)
        if long_lines:
            lines = lines[~np.isin(lines, np.asarray(long_lines, dtype=np.int64))]
        if lines.size != len(raw):  # quoted line breaks: rows are not lines
            lines = None
        keep = ~other
        first = [*long_lines[:1]]
        if other.any() and lines is not None:
            first.append(int(lines[np.flatnonzero(other)[0]]))
        raw = raw[keep].reset_index(drop=True)
        if lines is not None:
            lines = lines[keep]
        what = "of another record type (rows = ...) or " if options.rows else ""
        where = f", first on line {min(first)}" if first else ""
        raw.attrs["skipped"] = {"other_record": n_other}
        raw.attrs["notes"] = (f"{path}: {n_other} line(s) {what}with more fields than "
                              f"{'names' if not options.header else 'the header'} skipped "
                              f"(other_record{where})",)
    header_names = _header_names(head, d) if options.header else None
    if header_names is not None and len(set(header_names)) < len(header_names):
        raw.attrs["header_names"] = header_names
    raw.attrs["dialect"] = dialect
    raw.attrs["layout"] = layout
    raw.attrs["lines"] = lines
    return raw, dialect


def _header_names(head: list[str], delimiter: str) -> list[str] | None:
    """The header line's names as written (pandas renames a repeated one ``x.1``)."""
    if not head:
        return None
    return [f.strip() for f in _fields(head[0], delimiter)]


def _equals(column: pd.Series, value: str) -> np.ndarray:
    """Which cells of ``column`` equal the ``rows`` value ``value`` (numbers compared as
    numbers, text stripped)."""
    if column.dtype.kind in "fiu":
        try:
            return (column.to_numpy(dtype="float64") == float(value))
        except ValueError:
            return np.zeros(len(column), dtype=bool)
    text = column.astype("string").str.strip()
    return (text == value).fillna(False).to_numpy(dtype=bool)


def _data_line_numbers(path: str | Path, skip: int, comment: str | None, encoding: str,
                       header: bool) -> Iterator[int]:
    """The 1-based file lines of a CSV's data rows, in order: the lines after the preamble
    that are neither blank nor comments, less the header (the first such line)."""
    seen_header = not header
    with open(path, encoding=encoding, errors="replace") as f:
        for n, line in enumerate(f, start=1):
            if n <= skip:
                continue
            s = line.strip()
            if not s or (comment and s.startswith(comment)):
                continue
            if not seen_header:
                seen_header = True
                continue
            yield n


def data_lines(path: str | Path, layout: tuple[int, str | None, str, bool]) -> np.ndarray:
    """1-based file lines of the data rows of a CSV read with ``layout`` (skiprows,
    comment, encoding, header). One pass over the file (for files whose rows are not
    their lines in order)."""
    return np.fromiter(_data_line_numbers(path, *layout), dtype=np.int64)


def physical_line(path: str | Path, index: int,
                  layout: tuple[int, str | None, str] | tuple[int, str | None, str, bool]
                  ) -> int:
    """1-based file line of data row ``index`` of a CSV read with ``layout`` (skiprows,
    comment, encoding[, header]). Scans the file, so it is for error messages only."""
    skip, comment, encoding = layout[:3]
    header = bool(layout[3]) if len(layout) > 3 else True
    for k, n in enumerate(_data_line_numbers(path, skip, comment, encoding, header)):
        if k == index:
            return n
    return index + (2 if header else 1) + skip


#: A UTC offset at the end of a date-time string (``Z``, ``+02:00``, ``-0500``).
_OFFSET = re.compile(r"(Z|[+-]\d{2}:?\d{2})\s*$")


def parse_datetimes(s: pd.Series, options: TableOptions, *, path: str | Path, field: str,
                    line: Any) -> tuple[np.ndarray, bool]:
    """Date-time strings as float UNIX seconds (UTC); empty cells NaN.

    ``line(i)`` gives the file line of row ``i`` for messages.

    Returns
    -------
    (numpy.ndarray, bool)
        The seconds, and whether they were naive with no ``timezone`` (read as UTC: the
        caller warns).

    Raises
    ------
    InputError
        A string that is not a date-time of the format (its line), several UTC offsets in
        one column (the first line that differs), a local time that does not exist or is
        ambiguous in ``timezone`` (its line).
    """
    text = s if isinstance(s.dtype, pd.StringDtype) else s.astype("string")
    empty = text.isna()
    fmt = options.time_format or "ISO8601"
    fast = _arrow_iso(text) if options.time_format is None else None
    try:
        parsed = fast if fast is not None else pd.to_datetime(text, format=fmt, errors="coerce")
        bad = parsed.isna() & ~empty
        if bool(bad.any()):  # blanks and padded cells: parse them stripped
            text = text.str.strip()
            empty = text.isna() | (text == "")
            parsed = pd.to_datetime(text.where(~empty), format=fmt, errors="coerce")
    except ValueError as exc:
        if "Mixed timezones" not in str(exc) and "mixed time" not in str(exc).lower():
            raise InputError(f"cannot read date-times: {exc}", path=path, field=field) from None
        offsets = text[~empty].str.extract(_OFFSET, expand=False).fillna("none")
        first = offsets.iloc[0]
        i = int(np.flatnonzero((offsets != first).to_numpy())[0])
        row = int(offsets.index[i])
        raise InputError(f"date-times with different UTC offsets in one column ({first} and "
                         f"{offsets.iloc[i]}); give every time in one offset, or naive local "
                         "times with timezone = ...", path=path, line=line(row),
                         field=field) from None
    bad = parsed.isna() & ~empty
    if bool(bad.any()):
        i = int(np.flatnonzero(bad.to_numpy())[0])
        value = str(text.iloc[i])
        comma = (options.decimal == "." and re.fullmatch(r"[+-]?\d+,\d+", value.strip())
                 is not None)
        what = (f"is not a date-time in time_format {quote(options.time_format)}"
                if options.time_format else
                "is a number with a decimal comma: set decimal = \",\" (with a delimiter "
                "other than the comma)" if comma else
                "is neither a number nor an ISO 8601 date-time "
                "(set time_format = ... for other forms)")
        raise InputError(f"{quote(text.iloc[i])} {what} ({int(bad.sum())} such row(s))",
                         path=path, line=line(i), field=field)
    if parsed.dt.tz is None:
        if options.timezone is None:
            return datetime_seconds(parsed), bool((~empty).any())
        parsed = _localize(parsed, zone(options.timezone, path=path), path=path, field=field,
                           line=line)
    return datetime_seconds(parsed), False


def _arrow_iso(text: pd.Series) -> pd.Series | None:
    """Naive ISO 8601 strings parsed by Arrow's C++ parser (an order of magnitude faster
    than pandas' on millions of rows), or None when any cell is not of that form (offsets,
    one-digit hours, other text): then pandas parses them and names what fails."""
    if not hasattr(text.array, "__arrow_array__"):
        return None
    try:
        ts = pc.cast(pa.array(text.array), pa.timestamp("ns"))
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, TypeError, ValueError):
        return None
    return pd.Series(ts.to_numpy(zero_copy_only=False), index=text.index)


def _localize(parsed: pd.Series, tz: zoneinfo.ZoneInfo, *, path: str | Path, field: str,
              line: Any) -> pd.Series:
    """Naive local times in ``tz``: ambiguous ones (the repeated hour when clocks go back)
    are inferred from the order of the rows; times that do not exist (the skipped hour)
    are refused."""
    try:  # the usual case: no time near a DST change
        return parsed.dt.tz_localize(tz, ambiguous="raise", nonexistent="raise")
    except ValueError:
        pass
    valid = parsed.notna().to_numpy()
    gap = parsed.dt.tz_localize(tz, ambiguous=np.zeros(len(parsed), bool), nonexistent="NaT")
    missing = np.flatnonzero(gap.isna().to_numpy() & valid)
    if missing.size:
        i = int(missing[0])
        raise InputError(f"local time {parsed.iloc[i]} does not exist in {tz.key} (clocks "
                         f"went forward; {missing.size} such row(s))", path=path, line=line(i),
                         field=field)
    try:
        return parsed.dt.tz_localize(tz, ambiguous="infer", nonexistent="raise")
    except ValueError:
        pass
    probe = parsed.dt.tz_localize(tz, ambiguous="NaT", nonexistent="raise")
    hits = np.flatnonzero(probe.isna().to_numpy() & valid)
    i = int(hits[0]) if hits.size else 0
    raise InputError(f"local time {parsed.iloc[i]} is ambiguous in {tz.key} (clocks went "
                     "back) and the order of the rows does not tell which; give UTC offsets",
                     path=path, line=line(i), field=field)


#: Ticks per second of pandas' date-time units.
_TICKS = {"s": 1, "ms": 1_000, "us": 1_000_000, "ns": 1_000_000_000}


def datetime_seconds(parsed: pd.Series) -> np.ndarray:
    """Date-times (naive: UTC; or zone-aware) as float UNIX seconds (NaT as NaN), exact to
    the tick in the integer part. Reads the UTC epoch ticks pandas stores, without
    converting."""
    unit = getattr(parsed.dtype, "unit", None) or np.datetime_data(parsed.dtype)[0]
    per = _TICKS[unit]
    ticks = np.asarray(parsed.array.asi8 if hasattr(parsed.array, "asi8")
                       else parsed.to_numpy().astype("int64"))
    nat = parsed.isna().to_numpy()
    whole, frac = np.divmod(ticks, per)
    out = whole.astype("float64") + frac.astype("float64") / per
    out[nat] = np.nan
    return out
