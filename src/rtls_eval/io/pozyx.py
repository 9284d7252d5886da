"""Pozyx UWB position messages recorded from MQTT (manifest ``format = "pozyx-mqtt"``).

Pozyx publishes on topic ``tags`` (or ``tags/<tagId>``) a JSON array of *updates*; the
local stream sends one update per message, the cloud stream may batch several. A v1
update::

    {"version": "1", "alive": true, "tagId": "27196", "success": true,
     "timestamp": 1589960921.2,
     "data": {"tagData": {}, "anchorData": [],
              "coordinates": {"x": 11680, "y": 44505, "z": 783},
              "orientation": {"yaw": 3.437, "roll": -0.003, "pitch": -0.036},
              "metrics": {"latency": 33.6, "rates": {"update": 12.9, "success": 12.9}}}}

Coordinates are in mm, ``timestamp`` in UNIX seconds, ``metrics.latency`` in ms. Version
"2.0" adds ``data.tagData`` (IMU), ``data.anchorData`` ({tagId, anchorId, rss}) and
``metrics.rates.packetLoss``; those extra fields are read past.

An update with ``success: false`` has no usable position: it is never returned as one,
and is counted per tag (``meta.details["tags"]``) as the availability figure of
ISO/IEC 18305 (successful updates / all updates of the tag).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from rtls_eval.io.captures import CaptureLog, Message, loads
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.mqtt_records import (
    categorical,
    column,
    finish,
    first_line,
    fixed_schema,
    num,
    read_records,
)
from rtls_eval.io.registry import register_reader
from rtls_eval.schema import Unit
from rtls_eval.validate import REASONS, nonfinite_faults, usable_value

#: Pozyx coordinates are millimetres: the factor to metres.
LENGTH_FACTOR = 1e-3

#: Topics Pozyx publishes positions on.
POZYX_TOPICS: tuple[str, ...] = ("tags", "tags/+")

_F = pa.float64()
_COORDS = pa.struct([("x", _F), ("y", _F), ("z", _F)])
_RATES = pa.struct([("update", _F), ("success", _F), ("packetLoss", _F)])
_METRICS = pa.struct([("latency", _F), ("rates", _RATES)])
_DATA = pa.struct([("coordinates", _COORDS), ("metrics", _METRICS)])
_UPDATE = pa.struct([("tagId", pa.string()), ("success", pa.bool_()), ("timestamp", _F),
                     ("data", _DATA)])
#: A ``jsonl`` capture line as the fast path parses it (other fields are read past).
ENVELOPE = pa.schema([("t_rx", _F), ("topic", pa.string()), ("payload", pa.list_(_UPDATE))])
#: One record per update.
FLAT = pa.schema([("line", pa.int64()), ("t_rx", _F), ("tag", pa.string()),
                  ("bad", pa.bool_()), ("success", pa.bool_()), ("ts", _F), ("x", _F),
                  ("y", _F), ("z", _F), ("latency", _F), ("rate_update", _F),
                  ("rate_success", _F), ("packet_loss", _F)])

#: Optional columns of the positions frame, from the update's metrics.
METRIC_COLUMNS: dict[str, str] = {"latency": "latency_ms", "rate_update": "update_rate_hz",
                                  "rate_success": "success_rate_hz",
                                  "packet_loss": "packet_loss"}


def _fast(tb: pa.Table, first: int, log: CaptureLog) -> pa.Table | None:

    payload = tb.column("payload").combine_chunks()
    n_null = payload.null_count
    if n_null:
        lines = np.flatnonzero(payload.is_null().to_numpy(zero_copy_only=False)) + first
        log.bad("wrong_shape_message", int(lines[0]),
                "message without a payload array of updates",
                n=n_null)
    parent = pc.list_parent_indices(payload).to_numpy(zero_copy_only=False)
    upd = pc.list_flatten(payload)
    data = pc.struct_field(upd, "data")
    coords = pc.struct_field(data, "coordinates")
    metrics = pc.struct_field(data, "metrics")
    rates = pc.struct_field(metrics, "rates")
    t_rx = tb.column("t_rx").combine_chunks().take(pa.array(parent))
    return pa.table({
        "line": pa.array(parent.astype(np.int64) + first),
        "t_rx": t_rx,
        "tag": pc.struct_field(upd, "tagId"),
        "bad": pa.nulls(len(upd), pa.bool_()),
        "success": pc.struct_field(upd, "success"),
        "ts": pc.struct_field(upd, "timestamp"),
        "x": pc.struct_field(coords, "x"),
        "y": pc.struct_field(coords, "y"),
        "z": pc.struct_field(coords, "z"),
        "latency": pc.struct_field(metrics, "latency"),
        "rate_update": pc.struct_field(rates, "update"),
        "rate_success": pc.struct_field(rates, "success"),
        "packet_loss": pc.struct_field(rates, "packetLoss"),
    })


def _updates(payload: Any) -> Iterable[Any] | None:
    if isinstance(payload, dict):
        return [payload]
    if isinstance(payload, list):
        out: list[Any] = []
        for u in payload:  # a saved array of payloads is a list of lists
            out.extend(u if isinstance(u, list) else [u])
        return out
    return None


def _slow(m: Message, log: CaptureLog) -> Iterable[dict[str, Any]]:
    ups = _updates(m.payload)
    if ups is None:
        log.bad("wrong_shape_message", m.line or None,
                f"payload is a JSON {type(m.payload).__name__}, not an array of updates")
        return []
    out = []
    for u in ups:
        rec: dict[str, Any] = {"line": m.line, "t_rx": m.t_rx}
        if not isinstance(u, dict):
            rec["bad"] = True
            out.append(rec)
            continue
        tag = u.get("tagId")
        rec["tag"] = None if tag is None else str(tag)
        ok = u.get("success")
        rec["success"] = ok if isinstance(ok, bool) else None
        rec["ts"] = num(u.get("timestamp"))
        data = u.get("data")
        data = data if isinstance(data, dict) else {}
        c = data.get("coordinates")
        c = c if isinstance(c, dict) else {}
        rec["x"], rec["y"], rec["z"] = num(c.get("x")), num(c.get("y")), num(c.get("z"))
        met = data.get("metrics")
        met = met if isinstance(met, dict) else {}
        rec["latency"] = num(met.get("latency"))
        r = met.get("rates")
        r = r if isinstance(r, dict) else {}
        rec["rate_update"] = num(r.get("update"))
        rec["rate_success"] = num(r.get("success"))
        rec["packet_loss"] = num(r.get("packetLoss"))
        out.append(rec)
    return out


@register_reader("pozyx-mqtt", options={"tags", "topics", "container", "strict"},
                 description="Pozyx UWB position messages from an MQTT capture")
def read_pozyx(
    path: str | Path,
    *,
    tags: Sequence[str | int] | None = None,
    topics: Sequence[str] | None = POZYX_TOPICS,
    container: str | None = None,
    strict: bool = False,
    system: str = "uwb",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "mm",
    chunk_bytes: int = 32 << 20,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read Pozyx position updates from an MQTT capture.

    Parameters
    ----------
    path
        Capture file in any container of :mod:`rtls_eval.io.captures` (gzip allowed).
    tags
        Tag ids to keep (None: all); updates of other tags are counted as ``other_tag``.
    topics
        MQTT topic filters of position messages (default ``tags`` and ``tags/+``); messages
        on other topics are counted as ``other_topic``. None takes every topic.
    container
        Capture container, or None to detect it.
    strict
        Raise :class:`InputError` at the first unreadable line or update.
    system
        Value of the ``system`` column.
    source_name
        Unused (every update names its tag); accepted for the reader interface.
    columns, time_unit, length_unit
        The Pozyx schema is fixed: no column map; times in s; ``length_unit`` is the unit of
        the coordinates (mm as Pozyx publishes; change it only for a re-scaled feed).
    chunk_bytes
        Block size of the fast path [bytes]: memory is bounded by the output plus a block.

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time, with ``t_rx_s`` (when the capture has
        receive times) and ``latency_ms``, ``update_rate_hz``, ``success_rate_hz``,
        ``packet_loss`` (NaN where the update has none). ``meta.skipped`` counts every
        update or message not returned, by reason: ``not_success``, ``missing_data`` (no
        coordinates), ``missing_timestamp``, ``wrong_shape``, ``other_tag``,
        ``other_topic``, ``duplicate`` (same tag and timestamp: a QoS 1 redelivery),
        ``malformed_line``, ``payload_not_json``, ``payload_not_utf8``.
        ``meta.details`` has per-tag update counts and availability, messages per topic
        and the line numbers of every problem.
    """
    lf = fixed_schema(path, "pozyx-mqtt", "message", "Pozyx", columns, time_unit, length_unit)
    log = CaptureLog(path, strict=strict)
    counts: dict[str, int] = {}
    topic_list = None if topics is None else [str(t) for t in topics]
    tb, n_msgs = read_records(path, container=container, log=log, flat=FLAT,
                              envelope=ENVELOPE, fast=_fast, slow=_slow, topics=topic_list,
                              topic_counts=counts, chunk_bytes=chunk_bytes)
    lines = column(tb, "line", "int64")
    tag_cat = categorical(tb.column("tag"))
    tag_codes = tag_cat.codes
    bad = np.asarray(tb.column("bad").fill_null(False).to_numpy(zero_copy_only=False), bool)
    wrong = bad | (tag_codes < 0)
    keep_tags = None if tags is None else {str(t) for t in tags}
    if keep_tags is not None:
        ok_cat = np.array([c in keep_tags for c in tag_cat.categories], dtype=bool)
        other = ~wrong & ~ok_cat[np.maximum(tag_codes, 0)]
    else:
        other = np.zeros(len(lines), dtype=bool)
    success = np.asarray(tb.column("success").fill_null(True).to_numpy(zero_copy_only=False),
                         bool)
    x, y, ts = column(tb, "x"), column(tb, "y"), column(tb, "ts")
    live = ~wrong & ~other
    failed = live & ~success
    missing = live & success & (np.isnan(x) | np.isnan(y))
    no_time = live & success & ~missing & np.isnan(ts)
    per_tag = _per_tag(tag_cat, live, failed)
    for reason, mask, what in (
            ("wrong_shape", wrong, "update is not an object with a tagId"),
            ("other_tag", other, "update of a tag not in 'tags'"),
            ("not_success", failed, "update with success=false (no position)"),
            ("missing_data", missing, "update without data.coordinates x/y"),
            ("missing_timestamp", no_time, "update without a numeric timestamp")):
        k = int(mask.sum())
        if k:
            log.bad(reason, first_line(lines, mask), what, n=k,
                    field="tagId" if reason in ("wrong_shape", "other_tag") else reason)
    keep = live & success & ~missing & ~no_time
    for reason, mask in nonfinite_faults(ts, x, y, column(tb, "z"), keep,
                                                  length_factor=lf).items():
        log.bad(reason, first_line(lines, mask), f"update with {REASONS[reason]}",
                n=int(mask.sum()), field=reason)
        keep &= ~mask
    every = bool(keep.all())

    def sel(a: np.ndarray) -> np.ndarray:
        return a if every else a[keep]

    t_rx = sel(column(tb, "t_rx"))
    n_keep = len(t_rx)
    data: dict[str, Any] = {
        "t_s": sel(ts),
        "system": pd.Categorical.from_codes(np.zeros(n_keep, np.int8), categories=[system]),
        "id": pd.Categorical.from_codes(sel(tag_codes), categories=tag_cat.categories,
                                        validate=False),
        "x_m": sel(x) * lf,
        "y_m": sel(y) * lf,
        "z_m": sel(column(tb, "z")) * lf,
    }
    if not np.all(np.isnan(t_rx)):
        data["t_rx_s"] = t_rx
    for src, dst in METRIC_COLUMNS.items():
        v = sel(column(tb, src))
        if not np.all(np.isnan(v)):
            data[dst] = v
    df = pd.DataFrame(data, copy=False)
    return finish(df, log, path=path, fmt="pozyx-mqtt", n_rows=len(lines),
                  n_msgs=n_msgs, topics=counts, details={"tags": per_tag}, key="id")


def _per_tag(tag_cat: pd.Categorical, live: np.ndarray, failed: np.ndarray
             ) -> dict[str, dict[str, float]]:
    codes = tag_cat.codes
    n_cat = len(tag_cat.categories)
    tot = np.bincount(codes[live], minlength=n_cat)
    bad = np.bincount(codes[failed], minlength=n_cat)
    out = {}
    for k, name in enumerate(tag_cat.categories):
        if tot[k]:
            out[str(name)] = {"updates": int(tot[k]), "failed": int(bad[k]),
                              "availability": float(1.0 - bad[k] / tot[k])}
    return out


# --------------------------------------------------------------------------- payloads
# The one place the Pozyx update layout is written (simulator) and read outside the
# tabular fast path (the run-time monitor).


def encode_update(tag: str, timestamp: float, xyz_mm: tuple[int, int, int] | None, *,
                  latency_ms: float, rates: dict[str, float]) -> dict[str, Any]:
    """A Pozyx v1 update (the module docstring's layout): a position in mm, or, with
    ``xyz_mm=None``, a failed update (``success: false``, no coordinates)."""
    data: dict[str, Any] = {"tagData": {}, "anchorData": []}
    if xyz_mm is not None:
        data["coordinates"] = {"x": xyz_mm[0], "y": xyz_mm[1], "z": xyz_mm[2]}
    data["metrics"] = {"latency": latency_ms, "rates": rates}
    return {"version": "1", "alive": True, "tagId": str(tag), "success": xyz_mm is not None,
            "timestamp": timestamp, "data": data}


def decode_positions(payload: bytes, length_factor: float = LENGTH_FACTOR
                     ) -> list[tuple[str, float, float, float]]:
    """(tag, t [s], x [m], y [m]) of the successful updates of one Pozyx message; [] when
    the payload is not JSON or has none (the monitor counts such messages)."""
    return decode_updates(payload, length_factor)[0]


def decode_updates(payload: bytes, length_factor: float = LENGTH_FACTOR
                   ) -> tuple[list[tuple[str, float, float, float]], int, int]:
    """(positions as :func:`decode_positions`, failed updates, unusable updates): a
    well-formed update with ``success: false`` is a failed update of the tag, not a
    malformed message; an update whose time or position breaks the validation rule
    (``Infinity``, ``NaN``, ``1e300``: :mod:`rtls_eval.validate`) is counted as unusable
    and left out."""
    try:
        v = loads(payload)
    except orjson.JSONDecodeError:
        return [], 0, 0
    ups = v if isinstance(v, list) else [v]
    out = []
    failed = unusable_updates = 0
    for u in ups:
        if not isinstance(u, dict):
            continue
        if u.get("success") is False:
            failed += "tagId" in u
            continue
        try:
            c = u["data"]["coordinates"]
            update = (str(u["tagId"]), float(u["timestamp"]), float(c["x"]) * length_factor,
                      float(c["y"]) * length_factor)
        except (KeyError, TypeError, ValueError):
            continue
        if math.isfinite(update[1]) and usable_value(update[2]) and usable_value(update[3]):
            out.append(update)
        else:
            unusable_updates += 1
    return out, failed, unusable_updates
