"""Camera-vision person detections: MQTT captures (``format = "cv-mqtt"``) and CSV
(``format = "cv-csv"``).

The detection payload rtls-eval defines for CV systems (one message per camera frame, on
topic ``cv/<camera>/detections``)::

    {"timestamp": 1734502018.04, "camera": "cam1",
     "detections": [{"id": "17", "x": 5.4563, "y": 5.2599, "confidence": 0.93}]}

``timestamp`` is the frame time [s, UNIX epoch]; ``x``, ``y`` are floor coordinates [m] in
the site frame; ``id`` is the camera's track id (a string; numbers are accepted);
``confidence`` is the detector's score in [0, 1] (optional). A frame with no person has
``"detections": []``. When ``camera`` is missing, the topic's second level names it.

The equivalent CSV has one row per detection with the header
``t_s,camera,id,x_m,y_m,confidence``. Many cameras may share one capture or file.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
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
from rtls_eval.io.tabular import read_table, to_positions
from rtls_eval.schema import Unit
from rtls_eval.validate import REASONS, nonfinite_faults, usable

#: Topics CV detections are published on.
CV_TOPICS: tuple[str, ...] = ("cv/+/detections",)


def topic_of(camera: str) -> str:
    """The topic a camera publishes its detections on (``cv/<camera>/detections``)."""
    return f"cv/{camera}/detections"

_F = pa.float64()
_DET = pa.struct([("id", pa.string()), ("x", _F), ("y", _F), ("confidence", _F)])
#: A ``jsonl`` capture line as the fast path parses it.
ENVELOPE = pa.schema([("t_rx", _F), ("topic", pa.string()),
                      ("payload", pa.struct([("timestamp", _F), ("camera", pa.string()),
                                             ("detections", pa.list_(_DET))]))])
#: One record per detection (frames without detections leave none).
FLAT = pa.schema([("line", pa.int64()), ("t_rx", _F), ("camera", pa.string()),
                  ("id", pa.string()), ("bad", pa.bool_()), ("ts", _F), ("x", _F),
                  ("y", _F), ("confidence", _F)])


def camera_of_topic(topic: str | None) -> str | None:
    """``cam1`` of ``cv/cam1/detections`` (None for other topics)."""
    if topic is None:
        return None
    parts = topic.split("/")
    return parts[1] if len(parts) >= 3 and parts[0] == "cv" else None


class _Frames:
    """Frames (messages) per camera, counted by both paths."""

    def __init__(self) -> None:
        self.per_camera: dict[str, int] = {}
        self.empty = 0

    def add(self, camera: str | None, n: int = 1) -> None:
        key = "(unknown)" if camera is None else camera
        self.per_camera[key] = self.per_camera.get(key, 0) + n


def _fast_fn(frames: _Frames) -> Any:
    def fast(tb: pa.Table, first: int, log: CaptureLog) -> pa.Table | None:

        payload = tb.column("payload").combine_chunks()
        dets = pc.struct_field(payload, "detections")
        ok = ~np.asarray(dets.is_null().to_numpy(zero_copy_only=False), bool)
        if not ok.all():  # wrong shape, or a camera frame without a detections list
            return None
        cam = pc.struct_field(payload, "camera")
        if cam.null_count:  # camera from the topic: the slow path does it
            return None
        frames_cam = pc.value_counts(cam).to_pylist()
        for item in frames_cam:
            frames.add(str(item["values"]), int(item["counts"]))
        lens = pc.list_value_length(dets).to_numpy(zero_copy_only=False)
        frames.empty += int(np.count_nonzero(lens == 0))
        parent = pc.list_parent_indices(dets).to_numpy(zero_copy_only=False)
        take = pa.array(parent)
        flat = pc.list_flatten(dets)
        return pa.table({
            "line": pa.array(parent.astype(np.int64) + first),
            "t_rx": tb.column("t_rx").combine_chunks().take(take),
            "camera": cam.take(take),
            "id": pc.struct_field(flat, "id"),
            "bad": pa.nulls(len(flat), pa.bool_()),
            "ts": pc.struct_field(payload, "timestamp").take(take),
            "x": pc.struct_field(flat, "x"),
            "y": pc.struct_field(flat, "y"),
            "confidence": pc.struct_field(flat, "confidence"),
        })

    return fast


def _payloads(p: Any) -> list[Any] | None:
    if isinstance(p, dict):
        return [p]
    if isinstance(p, list):  # a saved array of payloads
        return p
    return None


def _slow_fn(frames: _Frames) -> Any:
    def slow(m: Message, log: CaptureLog) -> Iterable[dict[str, Any]]:
        pls = _payloads(m.payload)
        if pls is None:
            log.bad("wrong_shape_message", m.line or None,
                    f"payload is a JSON {type(m.payload).__name__}, not a detections object")
            return []
        out = []
        for p in pls:
            if not isinstance(p, dict) or not isinstance(p.get("detections"), list):
                log.bad("wrong_shape_message", m.line or None,
                        "payload has no 'detections' array", field="detections")
                continue
            cam = p.get("camera")
            cam = str(cam) if cam is not None else camera_of_topic(m.topic)
            frames.add(cam)
            if not p["detections"]:
                frames.empty += 1
            ts = num(p.get("timestamp"))
            for d in p["detections"]:
                rec: dict[str, Any] = {"line": m.line, "t_rx": m.t_rx, "camera": cam,
                                       "ts": ts}
                if not isinstance(d, dict):
                    rec["bad"] = True
                else:
                    i = d.get("id")
                    rec["id"] = None if i is None or isinstance(i, dict | list) else str(i)
                    rec["x"], rec["y"] = num(d.get("x")), num(d.get("y"))
                    rec["confidence"] = num(d.get("confidence"))
                out.append(rec)
        return out

    return slow


@register_reader("cv-mqtt", options={"cameras", "topics", "container", "strict"},
                 description="camera-vision detections from an MQTT capture")
def read_cv_mqtt(
    path: str | Path,
    *,
    cameras: Sequence[str] | None = None,
    topics: Sequence[str] | None = CV_TOPICS,
    container: str | None = None,
    strict: bool = False,
    system: str = "cv",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    chunk_bytes: int = 32 << 20,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read CV detections from an MQTT capture.

    Parameters
    ----------
    path
        Capture file in any container of :mod:`rtls_eval.io.captures` (gzip allowed).
    cameras
        Cameras to keep (None: all); detections of others are counted as ``other_camera``.
    topics
        MQTT topic filters of detection messages (default ``cv/+/detections``); None takes
        every topic.
    container, strict, chunk_bytes
        As for :func:`rtls_eval.io.pozyx.read_pozyx`.
    system
        Value of the ``system`` column.
    source_name
        ``camera`` of detections whose message names none (default: unknown).
    columns, time_unit, length_unit
        The payload schema is fixed (times in s); ``length_unit`` is the unit of ``x``,
        ``y`` (m by the definition above).

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] with ``camera``, ``quality`` (the confidence) and
        ``t_rx_s`` (when the capture has receive times), sorted by time. ``meta.skipped``
        counts by reason what was not returned (``missing_position``, ``missing_id``,
        ``missing_timestamp``, ``wrong_shape``, ``other_camera``, ``other_topic``,
        ``duplicate``, ``malformed_line``, ``payload_not_json``, ``payload_not_utf8``);
        ``meta.details`` has frames per camera and the lines of every problem.
    """
    lf = fixed_schema(path, "cv-mqtt", "payload", "CV", columns, time_unit, length_unit)
    log = CaptureLog(path, strict=strict)
    frames = _Frames()
    counts: dict[str, int] = {}
    tb, n_msgs = read_records(
        path, container=container, log=log, flat=FLAT, envelope=ENVELOPE,
        fast=_fast_fn(frames), slow=_slow_fn(frames),
        topics=None if topics is None else [str(t) for t in topics], topic_counts=counts,
        chunk_bytes=chunk_bytes)
    if source_name is not None:
        tb = tb.set_column(tb.schema.get_field_index("camera"), "camera",
                           tb.column("camera").fill_null(source_name))
    lines = column(tb, "line", "int64")
    cam = categorical(tb.column("camera"))
    ids = categorical(tb.column("id"))
    bad = np.asarray(tb.column("bad").fill_null(False).to_numpy(zero_copy_only=False), bool)
    x, y, ts = column(tb, "x"), column(tb, "y"), column(tb, "ts")
    wrong = bad
    keep_cams = None if cameras is None else {str(c) for c in cameras}
    if keep_cams is not None:
        ok_cat = np.array([c in keep_cams for c in cam.categories], dtype=bool)
        other = ~wrong & ((cam.codes < 0) | ~ok_cat[np.maximum(cam.codes, 0)])
    else:
        other = np.zeros(len(lines), dtype=bool)
    live = ~wrong & ~other
    no_id = live & (ids.codes < 0)
    no_pos = live & ~no_id & (np.isnan(x) | np.isnan(y))
    no_time = live & ~no_id & ~no_pos & np.isnan(ts)
    for reason, mask, what, fld in (
            ("wrong_shape", wrong, "detection is not an object", "detections"),
            ("other_camera", other, "detection of a camera not in 'cameras'", "camera"),
            ("missing_id", no_id, "detection without an id", "id"),
            ("missing_position", no_pos, "detection without numeric x/y", "x"),
            ("missing_timestamp", no_time, "frame without a numeric timestamp",
             "timestamp")):
        k = int(mask.sum())
        if k:
            log.bad(reason, first_line(lines, mask), what, n=k, field=fld)
    keep = live & ~no_id & ~no_pos & ~no_time
    for reason, mask in nonfinite_faults(ts, x, y, None, keep, length_factor=lf).items():
        log.bad(reason, first_line(lines, mask), f"detection with {REASONS[reason]}",
                n=int(mask.sum()), field=reason)
        keep &= ~mask
    idx = np.flatnonzero(keep)
    t_rx = column(tb, "t_rx")[idx]
    cam_codes = cam.codes[idx]
    if (cam_codes < 0).any():
        cam = cam.add_categories(["(unknown)"]) if "(unknown)" not in cam.categories else cam
        cam_codes = np.where(cam_codes < 0, list(cam.categories).index("(unknown)"),
                             cam_codes)
    data: dict[str, Any] = {
        "t_s": ts[idx],
        "system": pd.Categorical.from_codes(np.zeros(idx.size, np.int8), categories=[system]),
        "id": pd.Categorical.from_codes(ids.codes[idx], categories=ids.categories,
                                        validate=False),
        "x_m": x[idx] * lf,
        "y_m": y[idx] * lf,
        "z_m": np.full(idx.size, np.nan),
        "camera": pd.Categorical.from_codes(cam_codes, categories=cam.categories,
                                            validate=False),
    }
    conf = column(tb, "confidence")[idx]
    if not np.all(np.isnan(conf)):
        data["quality"] = conf
    if not np.all(np.isnan(t_rx)):
        data["t_rx_s"] = t_rx
    df = pd.DataFrame(data, copy=False)
    return finish(df, log, path=path, fmt="cv-mqtt", n_rows=len(lines),
                  n_msgs=n_msgs, topics=counts, key="id",
                  details={"frames": dict(frames.per_camera), "empty_frames": frames.empty})


@register_reader("cv-csv", description="CV detections CSV: t_s,camera,id,x_m,y_m,confidence")
def read_cv_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
    system: str = "cv",
    source_name: str | None = None,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read the CSV form of CV detections (header ``t_s,camera,id,x_m,y_m,confidence``).

    ``columns`` may rename any of them (``confidence`` maps to the canonical ``quality``);
    the other parameters are those of :func:`rtls_eval.io.tabular.read_csv`.
    """
    raw = read_table(path)
    cmap = {c: c for c in ("t_s", "camera", "id", "x_m", "y_m") if c in raw.columns}
    if "confidence" in raw.columns:
        cmap["quality"] = "confidence"
    cmap.update(dict(columns or {}))
    if "confidence" in cmap:
        cmap["quality"] = cmap.pop("confidence")
    df, meta = to_positions(raw, path=path, fmt="cv-csv", columns=cmap, time_unit=time_unit,
                            length_unit=length_unit, system=system, source_name=source_name)
    return df, meta


# --------------------------------------------------------------------------- payloads
# The one place the detections layout is written (simulator) and read outside the tabular
# fast path (the run-time monitor).


def encode_frame(timestamp: float, camera: str,
                 detections: Sequence[tuple[str, float, float, float]]) -> dict[str, Any]:
    """A detections message of one camera frame: ``(id, x [m], y [m], confidence)`` each."""
    return {"timestamp": timestamp, "camera": str(camera),
            "detections": [{"id": str(i), "x": float(x), "y": float(y),
                            "confidence": float(q)} for i, x, y, q in detections]}


def decode_frame(payload: bytes, topic: str
                 ) -> tuple[str, float, list[tuple[str, float, float]]] | None:
    """(camera, t [s], [(id, x [m], y [m])]) of one detections message; None when malformed
    (the camera comes from the topic when the message names none). A detection without a
    usable position is left out (:func:`decode_frame_counted` counts them)."""
    return decode_frame_counted(payload, topic)[0]


def decode_frame_counted(payload: bytes, topic: str
                         ) -> tuple[tuple[str, float, list[tuple[str, float, float]]] | None,
                                    int]:
    """:func:`decode_frame` and the number of detections left out of the frame: those
    without an id or a numeric x/y, and those whose position breaks the validation rule
    (:func:`rtls_eval.validate.usable`: ``Infinity``, ``NaN``, ``1e300``). One bad
    detection costs itself, not its frame (whose other people still count)."""
    try:
        v = loads(payload)
        cam = v.get("camera") or camera_of_topic(topic)
        if cam is None:
            return None, 0
        t = float(v["timestamp"])
        raw = v["detections"]
        if not math.isfinite(t) or not isinstance(raw, list):
            return None, 0
    except (orjson.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError):
        return None, 0
    dets = []
    for d in raw:
        try:
            det = (str(d["id"]), float(d["x"]), float(d["y"]))
        except (KeyError, TypeError, ValueError):
            continue
        if usable(np.array(det[1:])).all():
            dets.append(det)
    return (str(cam), t, dets), len(raw) - len(dets)
