"""Quuppa Positioning Engine (QPE) tag locations (manifest ``format = "quuppa"``).

The QPE pushes one JSON object per tag location to its output targets (MQTT, UDP,
websocket), in its ``DefaultLocation`` format::

    {"tagId": "a4da22e0f1c2", "tagName": "operator-7", "locationType": "position",
     "location": [12.41, 3.92, 1.20], "locationTS": 1700000000123,
     "locationRadius": 0.31, "locationCoordSysId": "cs-hall-a",
     "locationCoordSysName": "Hall A", "locationMovementStatus": "moving"}

and answers the REST requests ``/qpe/getTagData`` / ``getTagPosition`` with the same
objects in ``"tags": [...]`` beside ``code``, ``status`` and ``responseTS``.

Fields read: ``tagId``; ``location`` ([x, y] or [x, y, z], metres); ``locationTS``
(UNIX milliseconds; ``lastPacketTS`` is not a location time and is not used);
``locationRadius`` (the QPE's accuracy estimate [m], returned as
``location_radius_m``); ``locationType``; ``locationCoordSysId``.

Not read (counted, never guessed): locations whose ``locationType`` is present and not
``position`` (a proximity or presence "location" is where a locator is, not a fix:
``not_position``), tags without a location (``missing_data``), and locations in another
coordinate system than the one selected (``other_coordinate_system``). A capture whose
positions are in several coordinate systems is refused unless ``coordinate_system``
names one: pooled, they would be errors between different frames. WGS84 outputs
(``locationLatitude``...) and the CSV output formats are not supported.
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
from rtls_eval.io.mqtt_records import categorical, column, fixed_schema, num, read_records
from rtls_eval.io.registry import register_reader
from rtls_eval.io.vendor import reasons_of, records_to_positions, with_reasons
from rtls_eval.schema import Unit

#: Quuppa location times are UNIX milliseconds: the divisor to seconds (a division, not a
#: product with 1e-3, so a whole millisecond gives the nearest double of its second).
TIME_DIVISOR = 1000.0
#: The ``locationType`` of a positioning fix.
POSITION_TYPE = "position"

_F = pa.float64()
_S = pa.string()
_FIELDS = [("tagId", _S), ("locationType", _S), ("location", pa.list_(_F)),
           ("locationTS", _F), ("locationRadius", _F), ("locationCoordSysId", _S)]
_TAG = pa.struct(_FIELDS)
#: A ``jsonl`` capture line as the fast path parses it: a pushed tag object, or a REST
#: response with its ``tags`` (other fields are read past).
ENVELOPE = pa.schema([("t_rx", _F), ("topic", _S),
                      ("payload", pa.struct([*_FIELDS, ("tags", pa.list_(_TAG))]))])
#: One record per tag location.
FLAT = pa.schema([("line", pa.int64()), ("t_rx", _F), ("tag", _S), ("reason", _S),
                  ("ltype", _S), ("ts", _F), ("x", _F), ("y", _F), ("z", _F),
                  ("radius", _F), ("cs", _S)])

REASONS: dict[str, str] = {
    "not_position": "locationType is not 'position' (proximity/presence, not a fix)",
    "other_coordinate_system": "location in another coordinate system than selected",
    "bad_location": "location is not a list of 2 or 3 numbers",
}


def _records(objs: Any, parent: np.ndarray, first: int, t_rx: pa.Array) -> pa.Table | None:
    loc = pc.struct_field(objs, "location")
    lens = np.asarray(pc.list_value_length(loc).fill_null(0).to_numpy(zero_copy_only=False))
    n = len(objs)
    bad = (lens > 0) & ((lens < 2) | (lens > 3))
    if bad.any():
        return None
    flat = pc.list_flatten(loc)
    if flat.null_count:
        return None  # a null coordinate: bad_location, message by message
    vals = np.asarray(flat.to_numpy(zero_copy_only=False), dtype="float64")
    start = np.cumsum(lens) - lens
    xyz = []
    for k in range(3):
        v = np.full(n, np.nan)
        has = lens > k
        v[has] = vals[start[has] + k]
        xyz.append(v)
    return pa.table({
        "line": pa.array(parent.astype(np.int64) + first),
        "t_rx": t_rx.take(pa.array(parent)),
        "tag": pc.struct_field(objs, "tagId"),
        "reason": pa.nulls(n, _S),
        "ltype": pc.struct_field(objs, "locationType"),
        "ts": pc.divide(pc.struct_field(objs, "locationTS"), TIME_DIVISOR),
        "x": xyz[0], "y": xyz[1], "z": xyz[2],
        "radius": pc.struct_field(objs, "locationRadius"),
        "cs": pc.struct_field(objs, "locationCoordSysId"),
    })


def _fast(tb: pa.Table, first: int, log: CaptureLog) -> pa.Table | None:
    payload = tb.column("payload").combine_chunks()
    t_rx = tb.column("t_rx").combine_chunks()
    if payload.null_count:
        return None
    tags = pc.struct_field(payload, "tags")
    own = np.asarray(pc.struct_field(payload, "tagId").is_valid().to_numpy(
        zero_copy_only=False), bool)
    many = np.asarray(tags.is_valid().to_numpy(zero_copy_only=False), bool)
    if np.any(own == many):  # neither (another shape) or both: message by message
        return None
    parts = []
    if own.any():
        idx = np.flatnonzero(own)
        objs = pa.StructArray.from_arrays(
            [pc.struct_field(payload, name).take(pa.array(idx)) for name, _ in _FIELDS],
            fields=list(_TAG))
        parts.append(_records(objs, idx, first, t_rx))
    if many.any():
        parent = pc.list_parent_indices(tags).to_numpy(zero_copy_only=False)
        parts.append(_records(pc.list_flatten(tags), parent, first, t_rx))
    if any(p is None for p in parts):
        return None
    return pa.concat_tables([p for p in parts if p is not None])


def _objects(payload: Any) -> list[Any] | None:
    if isinstance(payload, dict):
        if isinstance(payload.get("tags"), list):
            return list(payload["tags"])
        if "tagId" in payload:
            return [payload]
        return None
    if isinstance(payload, list):
        out: list[Any] = []
        for p in payload:
            o = _objects(p)
            if o is None:
                return None
            out.extend(o)
        return out
    return None


def _slow(m: Message, log: CaptureLog) -> Iterable[dict[str, Any]]:
    objs = _objects(m.payload)
    if objs is None:
        log.bad("wrong_shape_message", m.line or None,
                "payload is not a Quuppa tag object or a response with 'tags'")
        return []
    out = []
    for o in objs:
        rec: dict[str, Any] = {"line": m.line, "t_rx": m.t_rx}
        if not isinstance(o, dict):
            out.append(rec)
            continue
        tag = o.get("tagId")
        rec["tag"] = None if tag is None or isinstance(tag, dict | list) else str(tag)
        lt = o.get("locationType")
        rec["ltype"] = lt if isinstance(lt, str) else None
        ts = num(o.get("locationTS"))
        rec["ts"] = None if ts is None else ts / TIME_DIVISOR
        loc = o.get("location")
        if isinstance(loc, list) and loc:
            v = [num(c) for c in loc]
            if not 2 <= len(v) <= 3 or any(c is None for c in v):
                rec["reason"] = "bad_location"
            else:
                rec["x"], rec["y"] = v[0], v[1]
                rec["z"] = v[2] if len(v) == 3 else None
        elif loc is not None and not isinstance(loc, list):
            rec["reason"] = "bad_location"
        rec["radius"] = num(o.get("locationRadius"))
        cs = o.get("locationCoordSysId")
        rec["cs"] = cs if isinstance(cs, str) else None
        out.append(rec)
    return out


@register_reader("quuppa", options={"tags", "topics", "container", "strict",
                                    "coordinate_system"},
                 description="Quuppa QPE tag locations (JSON, pushed or getTagData)")
def read_quuppa(
    path: str | Path,
    *,
    tags: Sequence[str | int] | None = None,
    topics: Sequence[str] | None = None,
    container: str | None = None,
    strict: bool = False,
    coordinate_system: str | None = None,
    system: str = "ble",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    chunk_bytes: int = 32 << 20,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read Quuppa tag locations from a recorded output target or REST poll.

    Parameters
    ----------
    path
        The recorded messages in any container of :mod:`rtls_eval.io.captures`.
    tags
        ``tagId`` values to keep (None: all); others are counted as ``other_tag``.
    topics
        MQTT topic filters (None: every topic).
    container, strict, chunk_bytes
        As for :func:`rtls_eval.io.pozyx.read_pozyx`.
    coordinate_system
        The ``locationCoordSysId`` to keep; required when the positions are in more than
        one.
    system
        Value of the ``system`` column (Quuppa is Bluetooth angle-of-arrival: ``ble``).
    source_name
        Unused (every location names its tag).
    columns, time_unit, length_unit
        The payload is fixed (``locationTS`` in ms, converted here); ``length_unit`` is
        that of ``location`` (m as the QPE publishes).

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time, with ``location_radius_m`` and
        ``t_rx_s`` when present. ``meta.skipped`` counts every location not returned by
        reason; ``meta.details`` has the records per tag, the positions per coordinate
        system and the problem lines.

    Raises
    ------
    InputError
        Positions in several coordinate systems and none selected (naming them), a
        selected coordinate system that does not occur, or with ``strict`` the first
        malformed location (its line).
    """
    lf = fixed_schema(path, "quuppa", "location", "Quuppa", columns, time_unit, length_unit)
    log = CaptureLog(path, strict=strict)
    counts: dict[str, int] = {}
    tb, n_msgs = read_records(
        path, container=container, log=log, flat=FLAT, envelope=ENVELOPE, fast=_fast,
        slow=_slow, topics=None if topics is None else [str(t) for t in topics],
        topic_counts=counts, chunk_bytes=chunk_bytes)
    reason = reasons_of(tb)
    given = reason != None  # noqa: E711 (object array of str | None)
    lt = tb.column("ltype").combine_chunks() if tb.num_rows else pa.array([], _S)
    not_pos = ~given & np.asarray(
        pc.and_(lt.is_valid(), pc.not_equal(lt, POSITION_TYPE).fill_null(False))
        .to_numpy(zero_copy_only=False), bool)
    reason[not_pos] = "not_position"
    cs = categorical(tb.column("cs"))
    cs_codes = np.asarray(cs.codes)
    usable = (~np.asarray(reason != None, bool)  # noqa: E711 (object array of str | None)
              & ~np.isnan(column(tb, "x")) & ~np.isnan(column(tb, "y")))
    used = {str(cs.categories[k]): int(np.count_nonzero(usable & (cs_codes == k)))
            for k in range(len(cs.categories))}
    used = {k: v for k, v in used.items() if v}
    if coordinate_system is not None:
        if coordinate_system not in used:
            raise InputError(f"coordinate system {quote(coordinate_system)} has no positions; "
                             f"found: {', '.join(sorted(used)) or 'none'}", path=path,
                             field="coordinate_system")
        k = list(cs.categories).index(coordinate_system)
        reason[usable & (cs_codes != k)] = "other_coordinate_system"
    elif len(used) > 1:
        raise InputError(f"positions in {len(used)} coordinate systems "
                         f"({', '.join(f'{k}: {v}' for k, v in sorted(used.items()))}); "
                         "set coordinate_system to the one the reference is in",
                         path=path, field="locationCoordSysId")
    tb = with_reasons(tb, reason)
    return records_to_positions(
        tb, log, path=path, fmt="quuppa", n_msgs=n_msgs, topics=counts, tags=tags,
        system=system, length_factor=lf, reasons=REASONS,
        extra={"radius": ("location_radius_m", lf)},
        details={"coordinate_systems": used})
