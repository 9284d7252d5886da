"""Qorvo (Decawave) DWM1001 tag output: the ``lec`` / ``lep`` shell streams (manifest
``format = "dwm1001"``).

A DWM1001 tag in shell mode prints, after ``lec``, one CSV line per location update::

    DIST,4,AN0,1151,5.00,8.00,2.25,6.48,AN1,0CA8,0.00,0.00,2.25,6.51,AN2,111C,5.00,0.00,2.25,3.18,AN3,1150,0.00,8.00,2.25,6.16,POS,1.19,5.28,2.15,97

``DIST,<n>`` is followed by ``n`` anchor blocks ``AN<i>,<anchor id>,<x>,<y>,<z>,<range>``
and, when the tag computed a position, ``POS,<x>,<y>,<z>,<qf>``; ``lep`` prints only the
``POS,...`` part. Coordinates and ranges are metres, ``qf`` the position quality factor
[%] (returned as ``quality``).

The tag prints no time. A file log needs one: each line prefixed with the UNIX time in
seconds (or an ISO 8601 time) and a comma, ``1722.105,DIST,...``, as a serial logger
writes it. A capture (a gateway publishing the lines on MQTT, recorded as ``jsonl``
whose payload is the line) takes the receive time. The tag id is the source's name.

``solve = "device"`` returns the tag's own POS; ``solve = "multilateration"`` solves each
line's ranges with :func:`rtls_eval.multilateration.multilaterate` against the anchor
positions the line carries, so the DWM1001 feeds the same range-based estimator as the
``ranges`` format (:func:`read_dwm1001_ranges` returns the range table itself).

Counted, not returned: shell prompts and echoes (``shell_output``), lines without POS in
device mode (``no_position``), malformed records (``bad_record``: too few fields, a
non-number), lines without a time (``missing_timestamp``), fixes that cannot be solved
(``not_estimable``). The binary TLV/SPI API and the PANS MQTT JSON are not supported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from rtls_eval.exceptions import InputError, quote
from rtls_eval.fileio import reading
from rtls_eval.io.captures import CaptureLog, iter_messages, open_capture
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.mqtt_records import MESSAGE_REASONS, fixed_schema
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import constant_labels
from rtls_eval.io.vendor import iso_seconds
from rtls_eval.multilateration import solve_fixes
from rtls_eval.schema import Unit

#: Ways to get a position from a line.
SOLVE: tuple[str, ...] = ("device", "multilateration")
#: Fields of one anchor block after ``DIST,<n>``: AN<i>, id, x, y, z, range.
ANCHOR_FIELDS = 6

_NUMBER = r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$"


class _Lines:
    """The non-blank lines of a log or capture, with line numbers and times."""

    def __init__(self, text: pa.Array, line: np.ndarray, t_rx: np.ndarray) -> None:
        self.text, self.line, self.t_rx = text, line, t_rx


def _split_lines(data: bytes, path: str | Path) -> pa.Array:
    """The lines of ``data`` as one Arrow string array over the same buffer (no copy)."""
    nl = np.flatnonzero(np.frombuffer(data, np.uint8) == 10)
    ends = nl if data.endswith(b"\n") else np.r_[nl, len(data)]
    # line k runs from the newline that ends line k-1 to the one that ends it: that
    # leading newline is whitespace, which the caller's trim removes
    offsets = np.r_[0, ends].astype(np.int64)
    arr = pa.LargeStringArray.from_buffers(ends.size, pa.py_buffer(offsets),
                                           pa.py_buffer(data))
    try:
        arr.validate(full=True)
    except pa.ArrowInvalid:
        raise InputError("not UTF-8 text (a DWM1001 log is the shell's ASCII output)",
                         path=path) from None
    return arr


def _read_lines(path: str | Path, container: str | None, log: CaptureLog) -> tuple[_Lines, int]:
    with open_capture(path) as fh:
        data = fh.read()
    head = data.lstrip()[:1]
    if container is None and head != b"{":  # a text log
        arr = pc.utf8_trim_whitespace(_split_lines(data, path))
        nonblank = np.asarray(pc.not_equal(arr, "").to_numpy(zero_copy_only=False), bool)
        idx = np.flatnonzero(nonblank)
        return _Lines(arr.filter(pa.array(nonblank)), idx.astype(np.int64) + 1,
                      np.full(idx.size, np.nan)), idx.size
    texts: list[str] = []
    lines: list[int] = []
    times: list[float] = []
    n = 0
    cap = CaptureLog(path, strict=log.strict, keep_raw=True)
    for m in iter_messages(path, container=container, log=cap):
        n += 1
        if isinstance(m.payload, str):
            s = m.payload
        elif m.raw is not None:
            try:
                s = m.raw.decode("utf-8")
            except UnicodeDecodeError:
                cap.bad("payload_not_utf8", m.line or None, "payload is not UTF-8 text")
                continue
        else:
            cap.bad("wrong_shape_message", m.line or None,
                    "payload is not a DWM1001 shell line (text)")
            continue
        texts.append(s.strip())
        lines.append(m.line)
        times.append(np.nan if m.t_rx is None else float(m.t_rx))
    log.merge(cap)
    return _Lines(pa.array(texts, pa.string()), np.asarray(lines, np.int64),
                  np.asarray(times, dtype="float64")), n


def _numbers(tok: pa.Array) -> np.ndarray:
    """Tokens as float64, NaN where a token is not a plain number."""
    tok = pc.utf8_trim_whitespace(tok)
    if tok.null_count == 0:
        try:  # the common case: every token a number, one cast
            v = np.asarray(pc.cast(tok, pa.float64()).to_numpy(zero_copy_only=False),
                           dtype="float64")
        except pa.ArrowInvalid:
            pass
        else:
            if np.isfinite(v).all():
                return v
    ok = pc.match_substring_regex(tok, _NUMBER).fill_null(False)
    clean = pc.if_else(ok, tok, pa.scalar(None, pa.string()))
    return np.asarray(pc.cast(clean, pa.float64()).to_numpy(zero_copy_only=False),
                      dtype="float64")


class _Parsed:
    """Every record line split into its fields (vectorised)."""

    def __init__(self, ls: _Lines) -> None:
        parts = pc.split_pattern(ls.text, ",")
        self.n = len(parts)
        self.lens = np.asarray(pc.list_value_length(parts).to_numpy(zero_copy_only=False),
                               np.int64)
        self.start = np.cumsum(self.lens) - self.lens
        self.tok = pc.list_flatten(parts)  # numbers are trimmed where they are read
        tok = self.tok
        n_tok = len(tok)
        f0 = self.keyword(self.start, self.lens > 0)
        f1 = self.keyword(self.start + 1, self.lens > 1)
        is_kw0 = f0 > 0
        is_kw1 = (f1 > 0) & ~is_kw0
        self.record = is_kw0 | is_kw1
        self.k0 = self.start + is_kw1  # index of the DIST/POS keyword
        self.end = self.start + self.lens
        # the line's time prefix
        t = np.full(self.n, np.nan)
        if is_kw1.any():
            pre = tok.take(pa.array(self.start[is_kw1]))
            v = _numbers(pre)
            iso = np.isnan(v)
            if iso.any():
                v[iso] = iso_seconds(pre.filter(pa.array(iso)))
            t[is_kw1] = v
        self.t_prefix = t
        # POS: the last "POS" keyword of each line
        is_pos = np.asarray(pc.equal(tok, "POS").to_numpy(zero_copy_only=False), bool)
        pos_at = np.full(self.n, -1, np.int64)
        hits = np.flatnonzero(is_pos)
        pos_at[np.searchsorted(self.start, hits, "right") - 1] = hits  # the last one wins
        self.pos_at = pos_at
        has_pos = self.record & (pos_at >= 0)
        self.pos_ok = has_pos & (pos_at + 4 < self.end)
        self.pos = np.full((self.n, 4), np.nan)
        if self.pos_ok.any():
            idx = pos_at[self.pos_ok][:, None] + np.arange(1, 5)
            vals = _numbers(tok.take(pa.array(idx.ravel()))).reshape(-1, 4)
            self.pos[self.pos_ok] = vals
        self.pos_bad = has_pos & (~self.pos_ok | np.isnan(self.pos[:, :3]).any(axis=1))
        # DIST,<n> and the anchor blocks
        self.is_dist = (is_kw0 & (f0 == 1)) | (is_kw1 & (f1 == 1))
        n_an = np.zeros(self.n, np.int64)
        if self.is_dist.any():
            cnt = _numbers(tok.take(pa.array(np.minimum(self.k0[self.is_dist] + 1,
                                                        max(n_tok - 1, 0)))))
            n_an[self.is_dist] = np.where(np.isfinite(cnt) & (cnt >= 0) & (cnt == np.floor(cnt)),
                                          cnt, -1).astype(np.int64)
        stop = np.where(pos_at >= 0, pos_at, self.end)
        self.dist_bad = self.is_dist & ((n_an < 0) | (self.k0 + 2 + ANCHOR_FIELDS * n_an > stop))
        self.n_an = np.where(self.dist_bad, 0, n_an)

    def keyword(self, at: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """1 where the token at ``at`` is DIST, 2 where POS, else 0 (and where not ``ok``)."""
        out = np.zeros(self.n, np.int8)
        if ok.any():
            tok = self.tok.take(pa.array(at[ok]))
            code = pc.index_in(pc.utf8_trim_whitespace(tok), value_set=pa.array(["DIST", "POS"]))
            out[ok] = np.asarray(code.fill_null(-1).to_numpy(zero_copy_only=False)) + 1
        return out

    def anchors(self, rows: np.ndarray) -> tuple[np.ndarray, pa.Array, np.ndarray]:
        """(line row, anchor id, [x, y, z, range]) of every anchor block of ``rows``."""
        k = self.n_an[rows]
        row = np.repeat(rows, k)
        j = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
        base = self.k0[row] + 2 + ANCHOR_FIELDS * j
        ids = self.tok.take(pa.array(base + 1))
        idx = base[:, None] + np.arange(2, 6)
        vals = _numbers(self.tok.take(pa.array(idx.ravel()))).reshape(-1, 4)
        return row, ids, vals


def _parse(path: str | Path, container: str | None, log: CaptureLog
           ) -> tuple[_Lines, _Parsed, np.ndarray, int]:
    ls, n_msgs = _read_lines(path, container, log)
    p = _Parsed(ls)
    if not p.record.any():
        raise InputError("no DWM1001 'lec'/'lep' record (DIST,... or POS,...) in the file",
                         path=path, field="line")
    t = np.where(np.isnan(p.t_prefix), ls.t_rx, p.t_prefix)
    if np.isnan(t[p.record]).all():
        first = int(ls.line[np.flatnonzero(p.record)[0]])
        raise InputError("DWM1001 lines carry no time: prefix each with the UNIX time "
                         "(t,DIST,...) or record them as an MQTT capture", path=path,
                         line=first, field="time")
    return ls, p, t, n_msgs


def read_dwm1001_ranges(path: str | Path, *, container: str | None = None,
                        strict: bool = False, source_name: str | None = None
                        ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The ranges of a DWM1001 ``lec`` log as the ``ranges`` format's tables.

    Returns
    -------
    (pandas.DataFrame, pandas.DataFrame)
        Ranges ``t_s, id, anchor, range_m`` [s, m] (one row per anchor block, lines with a
        time) and anchors ``anchor, x_m, y_m, z_m`` [m] as the lines report them.

    Raises
    ------
    InputError
        No record or no time (see the module notes); an anchor reported at two different
        positions (its line).
    """
    log = CaptureLog(path, strict=strict)
    with reading(path):
        ls, p, t, _ = _parse(path, container, log)
    rows = np.flatnonzero(p.is_dist & ~p.dist_bad & ~np.isnan(t))
    row, ids, vals = p.anchors(rows)
    ok = ~np.isnan(vals).any(axis=1)
    row, vals = row[ok], vals[ok]
    names = np.asarray(ids.filter(pa.array(ok)).to_pylist(), dtype=object)
    tag = source_name or Path(path).stem
    ranges = pd.DataFrame({"t_s": t[row], "id": constant_labels(tag, row.size),
                           "anchor": names, "range_m": vals[:, 3]})
    anchors = _anchor_table(path, names, vals[:, :3], ls.line[row])
    return ranges, anchors


def _anchor_table(path: str | Path, names: np.ndarray, xyz: np.ndarray, lines: np.ndarray
                  ) -> pd.DataFrame:
    df = pd.DataFrame({"anchor": names, "x_m": xyz[:, 0], "y_m": xyz[:, 1],
                       "z_m": xyz[:, 2]})
    first = df.drop_duplicates("anchor")
    moved = df.merge(first, on="anchor", suffixes=("", "_0"))
    diff = np.flatnonzero((np.abs(moved[["x_m", "y_m", "z_m"]].to_numpy()
                                  - moved[["x_m_0", "y_m_0", "z_m_0"]].to_numpy()) > 1e-9)
                          .any(axis=1))
    if diff.size:
        i = int(diff[0])
        raise InputError(f"anchor {quote(moved['anchor'].iloc[i])} is reported at two "
                         "positions; multilateration needs fixed anchors", path=path,
                         line=int(lines[i]), field="AN")
    return first.reset_index(drop=True)


@register_reader("dwm1001", options={"container", "strict", "solve", "dims", "tag_z_m",
                                     "huber_m"},
                 description="Qorvo/Decawave DWM1001 tag shell output (lec/lep CSV lines)")
def read_dwm1001(
    path: str | Path,
    *,
    container: str | None = None,
    strict: bool = False,
    solve: str = "device",
    dims: int = 2,
    tag_z_m: float = 0.0,
    huber_m: float | str = "reject",
    system: str = "uwb",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read DWM1001 location updates (see the module notes).

    Parameters
    ----------
    path
        A text log of ``lec``/``lep`` lines with time prefixes, or an MQTT capture of them.
    container
        Capture container, or None: a file starting with ``{`` is a capture, any other a
        text log.
    strict
        Raise :class:`InputError` at the first malformed line.
    solve
        ``device`` (the tag's POS) or ``multilateration`` (from the line's ranges).
    dims, tag_z_m, huber_m
        As :func:`rtls_eval.multilateration.multilaterate` (multilateration only).
    system
        Value of the ``system`` column.
    source_name
        The tag id (default: the file's stem).
    columns, time_unit, length_unit
        The line layout is fixed: no column map; lengths in ``length_unit`` (m as the
        shell prints them).

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time with ``quality`` (qf [%] in device mode,
        GDOP in multilateration mode) and ``t_rx_s`` for a capture. ``meta.skipped``
        counts every line not returned by reason.

    Raises
    ------
    InputError
        An unknown ``solve``; a file without records or times; with ``strict``, the first
        malformed line.
    """
    if solve not in SOLVE:
        raise InputError(f"unknown solve {quote(solve)}; allowed: {', '.join(SOLVE)}",
                         path=path, field="solve")
    lf = fixed_schema(path, "dwm1001", "line", "DWM1001", columns, time_unit, length_unit)
    log = CaptureLog(path, strict=strict)
    ls, p, t, n_msgs = _parse(path, container, log)
    lines = ls.line
    shell = ~p.record
    bad = p.record & (p.pos_bad | p.dist_bad)
    no_pos = p.record & ~bad & ((p.pos_at < 0) if solve == "device" else ~p.is_dist)
    usable = p.record & ~bad & ~no_pos
    no_time = usable & np.isnan(t)
    skipped: dict[str, int] = {}

    def count(reason: str, mask: np.ndarray, what: str) -> None:
        k = int(mask.sum())
        if k:
            first = int(lines[np.flatnonzero(mask)[0]])
            log.bad(reason, first, what, n=k, field="line")
            skipped[reason] = k

    count("shell_output", shell, "not a DIST/POS record (shell prompt or echo)")
    count("bad_record", bad, "a DIST/POS record with missing or non-numeric fields")
    count("no_position", no_pos, "record without POS" if solve == "device"
          else "record without DIST ranges")
    count("missing_timestamp", no_time, "record without a time prefix or receive time")
    keep = np.flatnonzero(usable & ~no_time)
    tag = source_name or Path(path).stem
    details: dict[str, Any] = {"solve": solve, "problems": log.to_dict()}
    solved = ""  # the solver's line, when the positions are ours
    if solve == "device":
        pos = p.pos[keep]
        xyz = pos[:, :3] * lf
        quality = pos[:, 3]
        tt = t[keep]
        rx = ls.t_rx[keep]
    else:
        row, ids, vals = p.anchors(keep)
        ok = ~np.isnan(vals).any(axis=1)
        names = np.asarray(ids.to_pylist(), dtype=object)
        anc = _anchor_table(path, names[ok], vals[ok, :3] * lf, lines[row[ok]])
        a_idx = pd.Index(anc["anchor"]).get_indexer(names)
        fix = np.searchsorted(keep, row)
        mat = np.full((keep.size, len(anc)), np.nan)
        mat[fix[ok], a_idx[ok]] = vals[ok, 3] * lf
        try:
            fx, _, solver = solve_fixes(mat, anc[["x_m", "y_m", "z_m"]].to_numpy(), dims=dims,
                                        tag_z_m=tag_z_m, huber_m=huber_m)
        except InputError as exc:
            raise InputError(exc.detail, path=path, field=exc.field) from None
        details["solver"] = solver.to_dict()
        solved = solver.describe()
        est = fx.estimable
        lost = np.zeros(len(lines), dtype=bool)
        lost[keep[~est]] = True
        count("not_estimable", lost,
              "ranges that do not determine a position (too few, degenerate geometry)")
        sel = np.flatnonzero(est)
        xyz = fx.position_m[sel]
        if dims == 2:
            xyz = np.column_stack([xyz[:, :2], np.full(sel.size, float(tag_z_m))])
        quality = fx.gdop[sel]
        tt = t[keep][sel]
        rx = ls.t_rx[keep][sel]
        details["anchors"] = len(anc)
    order = np.argsort(tt, kind="stable")
    data: dict[str, Any] = {
        "t_s": tt[order], "system": constant_labels(system, order.size),
        "id": constant_labels(tag, order.size),
        "x_m": xyz[order, 0], "y_m": xyz[order, 1], "z_m": xyz[order, 2],
        "quality": quality[order]}
    if not np.all(np.isnan(rx)):
        data["t_rx_s"] = rx[order]
    df = pd.DataFrame(data, copy=False)
    for r, c in log.counts.items():  # messages a capture could not turn into lines
        if r not in skipped:
            skipped[r] = c
    notes: tuple[str, ...] = (
        (f"{path}: {sum(skipped.values())} line(s) not returned: {log.summary()}",)
        if skipped else ())
    if solved:
        notes = (*notes, solved)
    meta = ReadMeta(format="dwm1001", path=str(path),
                    lines_read=len(lines) + sum(v for k, v in skipped.items()
                                                if k in MESSAGE_REASONS),
                    rows=len(df), skipped=skipped, notes=notes,
                    details={"messages": n_msgs, **details})
    assert meta.lines_read - meta.rows == sum(skipped.values())
    return df, meta
