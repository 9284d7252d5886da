"""Sewio RTLS position feed (manifest ``format = "sewio"``).

Sewio RTLS Studio pushes every change of a tag's *datastreams* on its websocket (and the
same JSON through an MQTT bridge). A position update is one message::

    {"resource": "/feeds/18",
     "body": {"id": "18", "alias": "forklift-3", "title": "0x00205F1A2B3C",
              "datastreams": [
                {"id": "posX", "current_value": " 6.34", "at": "2016-10-18 14:16:56.365"},
                {"id": "posY", "current_value": " 2.27", "at": "2016-10-18 14:16:56.365"},
                {"id": "posZ", "current_value": "1.10", "at": "2016-10-18 14:16:56.365"},
                {"id": "clr", "current_value": " 0.10", "at": "2016-10-18 14:16:56.365"}]}}

Fields read:

- ``body.id`` (the feed id; ``id_field = "alias"`` or ``"title"`` names tags by alias or
  MAC instead; a zone event's ``body.feed_id`` when the body has no id);
- datastreams ``posX``, ``posY`` (required), ``posZ`` (optional) and ``clr`` (the
  position's confidence level radius, optional) with their ``current_value`` (text or a
  number, surrounding spaces allowed) in metres;
- ``at``: the time of the position, ``YYYY-MM-DD HH:MM:SS.fff`` in UTC (an ISO 8601 time
  with ``T``, ``Z`` or an offset is read too).

The REST API's feed object (``datastreams`` at the top, without ``body``) reads the same.

Not read (counted, never guessed): messages without ``posX``/``posY`` (battery, firmware,
button, sensor and zone events: ``no_position``), a posX/posY pair whose ``at`` differ
(``split_position``: not one fix), values that are not numbers (``bad_value``), times
that are not ISO 8601 (``missing_timestamp``). Sewio's binary UDP stream and the SAGE
history export are not supported.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from rtls_eval.exceptions import InputError, quote
from rtls_eval.io.captures import CaptureLog, Message
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.mqtt_records import column, fixed_schema, read_records
from rtls_eval.io.registry import register_reader
from rtls_eval.io.vendor import iso_seconds, reasons_of, records_to_positions, with_reasons
from rtls_eval.schema import Unit

#: Datastream ids of a position, and the record column each fills.
DATASTREAMS: dict[str, str] = {"posX": "x", "posY": "y", "posZ": "z", "clr": "clr"}
#: Tag naming fields of a feed body.
ID_FIELDS: tuple[str, ...] = ("id", "alias", "title")

_F = pa.float64()
_S = pa.string()
_DS = pa.struct([("id", _S), ("current_value", _S), ("at", _S)])
_FEED = pa.struct([("id", _S), ("alias", _S), ("title", _S), ("feed_id", _S),
                   ("datastreams", pa.list_(_DS))])
#: A ``jsonl`` capture line as the fast path parses it (other fields are read past).
ENVELOPE = pa.schema([("t_rx", _F), ("topic", _S),
                      ("payload", pa.struct([("body", _FEED), ("resource", _S)]))])
#: One record per message. ``xy`` counts the posX/posY datastreams present (0, 1 or 2).
FLAT = pa.schema([("line", pa.int64()), ("t_rx", _F), ("tag", _S), ("reason", _S),
                  ("xy", pa.int8()), ("at_x", _S), ("at_y", _S), ("x", _F), ("y", _F),
                  ("z", _F), ("clr", _F)])

REASONS: dict[str, str] = {
    "no_position": "message without posX/posY datastreams (battery, sensor, zone event)",
    "split_position": "posX and posY with different 'at' times (not one fix)",
    "bad_value": "a position datastream whose current_value is not a number",
}


def _fast_fn(id_field: str) -> Any:
    def fast(tb: pa.Table, first: int, log: CaptureLog) -> pa.Table | None:
        body = pc.struct_field(tb.column("payload").combine_chunks(), "body")
        if body.null_count:
            return None  # a bare feed or another shape: message by message
        n = len(body)
        tag = pc.coalesce(pc.struct_field(body, id_field), pc.struct_field(body, "feed_id"))
        ds = pc.struct_field(body, "datastreams")
        parent = pc.list_parent_indices(ds).to_numpy(zero_copy_only=False)
        flat = pc.list_flatten(ds)
        fid = pc.struct_field(flat, "id")
        cur = pc.struct_field(flat, "current_value")
        at = pc.struct_field(flat, "at")
        cols: dict[str, Any] = {}
        present = np.zeros(n, np.int8)
        for name, dst in DATASTREAMS.items():
            m = np.asarray(pc.equal(fid, name).fill_null(False).to_numpy(
                zero_copy_only=False), bool)
            p = parent[m]
            per_msg = np.bincount(p, minlength=n)
            if per_msg.size and per_msg.max() > 1:
                return None  # a datastream twice in one message
            try:
                v = pc.cast(pc.utf8_trim_whitespace(cur.filter(pa.array(m))), _F)
            except pa.ArrowInvalid:
                return None  # not a number: counted message by message
            full = np.full(n, np.nan)
            full[p] = np.asarray(v.to_numpy(zero_copy_only=False), dtype="float64")
            cols[dst] = full
            if dst in ("x", "y"):
                present += per_msg.astype(np.int8)
                rows = np.full(n, -1, np.int64)
                rows[p] = np.flatnonzero(m)
                cols["at_" + dst] = at.take(pa.array(rows, mask=rows < 0))
        return pa.table({
            "line": pa.array(np.arange(n, dtype=np.int64) + first),
            "t_rx": tb.column("t_rx").combine_chunks(),
            "tag": tag,
            "reason": pa.nulls(n, _S),
            "xy": pa.array(present),
            "at_x": cols["at_x"], "at_y": cols["at_y"],
            "x": cols["x"], "y": cols["y"], "z": cols["z"], "clr": cols["clr"],
        })

    return fast


def _feeds(payload: Any) -> list[Any] | None:
    if isinstance(payload, dict):
        if isinstance(payload.get("body"), dict):
            return [payload["body"]]
        if "datastreams" in payload:
            return [payload]
        if isinstance(payload.get("results"), list):  # a REST feed list
            return list(payload["results"])
        return None
    if isinstance(payload, list):  # a saved array of messages
        out: list[Any] = []
        for p in payload:
            f = _feeds(p)
            if f is None:
                return None
            out.extend(f)
        return out
    return None


def _value(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v.strip())
        except ValueError:
            return None
    return None


def _slow_fn(id_field: str) -> Any:
    def slow(m: Message, log: CaptureLog) -> Iterable[dict[str, Any]]:
        feeds = _feeds(m.payload)
        if feeds is None:
            log.bad("wrong_shape_message", m.line or None,
                    "payload is not a Sewio feed message (no 'body' or 'datastreams')")
            return []
        out = []
        for f in feeds:
            rec: dict[str, Any] = {"line": m.line, "t_rx": m.t_rx, "xy": 0}
            if not isinstance(f, dict):
                out.append(rec)  # no tag: wrong_shape
                continue
            tag = f.get(id_field)
            tag = f.get("feed_id") if tag is None else tag
            rec["tag"] = None if tag is None or isinstance(tag, dict | list) else str(tag)
            ds = f.get("datastreams")
            ds = ds if isinstance(ds, list) else []
            seen: set[str] = set()
            for d in ds:
                name = d.get("id") if isinstance(d, dict) else None
                dst = DATASTREAMS.get(name) if isinstance(name, str) else None
                if dst is None:
                    continue
                if dst in seen:
                    rec["reason"] = "bad_value"
                seen.add(dst)
                v = _value(d.get("current_value"))
                if v is None:
                    rec["reason"] = "bad_value"
                rec[dst] = v
                if dst in ("x", "y"):
                    rec["xy"] += 1
                    at = d.get("at")
                    rec["at_" + dst] = at if isinstance(at, str) else None
            out.append(rec)
        return out

    return slow


@register_reader("sewio", options={"tags", "topics", "container", "strict", "id_field"},
                 description="Sewio RTLS websocket/MQTT position feed (JSON datastreams)")
def read_sewio(
    path: str | Path,
    *,
    tags: Sequence[str | int] | None = None,
    topics: Sequence[str] | None = None,
    container: str | None = None,
    strict: bool = False,
    id_field: str = "id",
    system: str = "uwb",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    chunk_bytes: int = 32 << 20,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read Sewio position updates from a recorded feed (see the module notes).

    Parameters
    ----------
    path
        The recorded messages in any container of :mod:`rtls_eval.io.captures` (a
        websocket recording saved one JSON message per line reads as ``lines``; gzip
        allowed).
    tags
        Tag names to keep (None: all), in the naming of ``id_field``; others are counted
        as ``other_tag``.
    topics
        MQTT topic filters (None: every topic; a websocket recording has none).
    container, strict, chunk_bytes
        As for :func:`rtls_eval.io.pozyx.read_pozyx`.
    id_field
        Which feed field names the tag: ``id`` (the feed id), ``alias`` or ``title``.
    system
        Value of the ``system`` column.
    source_name
        Unused (every message names its feed).
    columns, time_unit, length_unit
        The payload is fixed (times are ISO 8601 UTC): no column map; ``length_unit`` is
        that of the datastreams (m as Sewio publishes them).

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time, with ``confidence_radius_m`` (the clr
        datastream) and ``t_rx_s`` when present. ``meta.skipped`` counts by reason every
        message not returned (``no_position``, ``split_position``, ``bad_value``,
        ``missing_data``, ``missing_timestamp``, ``wrong_shape``, ``other_tag``,
        ``other_topic``, ``duplicate``, ``malformed_line``, ``payload_not_json``,
        ``payload_not_utf8``), ``meta.details`` the records per tag and the problem lines.

    Raises
    ------
    InputError
        An unknown ``id_field``; with ``strict``, the first malformed message (its line).
    """
    if id_field not in ID_FIELDS:
        raise InputError(f"unknown id_field {quote(id_field)}; allowed: "
                         f"{', '.join(ID_FIELDS)}", path=path, field="id_field")
    lf = fixed_schema(path, "sewio", "message", "Sewio", columns, time_unit, length_unit)
    log = CaptureLog(path, strict=strict)
    counts: dict[str, int] = {}
    tb, n_msgs = read_records(
        path, container=container, log=log, flat=FLAT, envelope=ENVELOPE,
        fast=_fast_fn(id_field), slow=_slow_fn(id_field),
        topics=None if topics is None else [str(t) for t in topics], topic_counts=counts,
        chunk_bytes=chunk_bytes)
    t_x = iso_seconds(tb.column("at_x"))
    same = np.asarray(pc.equal(tb.column("at_x"), tb.column("at_y")).fill_null(True)
                      .to_numpy(zero_copy_only=False), bool)
    t_y = t_x.copy()  # the same text is the same time: parse only the others
    if not same.all():
        diff = np.flatnonzero(~same)
        t_y[diff] = iso_seconds(tb.column("at_y").take(pa.array(diff)))
    xy = column(tb, "xy", "int8")
    reason = reasons_of(tb)
    given = reason != None  # noqa: E711 (object array of str | None)
    reason[~given & (xy == 0)] = "no_position"
    split = ~given & (xy == 2) & ~np.isnan(t_x) & ~np.isnan(t_y) & (t_x != t_y)
    reason[split] = "split_position"
    tb = with_reasons(tb, reason).append_column("ts", pa.array(t_x))
    return records_to_positions(
        tb, log, path=path, fmt="sewio", n_msgs=n_msgs, topics=counts, tags=tags,
        system=system, length_factor=lf, reasons=REASONS,
        extra={"clr": ("confidence_radius_m", lf)})
