"""ROS bags as sources and references (manifest ``format = "rosbag"``; the ``ros`` extra).

ROS 1 ``.bag`` files and ROS 2 bags (a folder with ``metadata.yaml`` and sqlite3 or mcap
storage, or the ``.db3`` / ``.mcap`` file in it) are read with the pure-Python
`rosbags <https://gitlab.com/ternaris/rosbags>`_ package (``pip install
rtls-eval[ros]``; no ROS installation). One topic is read per source or reference:

=====================================  ==========================================
message type                           position read
=====================================  ==========================================
``geometry_msgs/PoseStamped``          ``pose.position``
``geometry_msgs/PointStamped``         ``point``
``geometry_msgs/PoseWithCovarianceStamped``  ``pose.pose.position``
``nav_msgs/Odometry``                  ``pose.pose.position``
``tf2_msgs/TFMessage``                 ``transform.translation`` of the transforms whose
                                       ``child_frame_id`` is ``child_frame``
=====================================  ==========================================

Times: ``stamp = "header"`` (default) takes ``header.stamp`` (sec + nanosec) of the message
(of each transform for TF), ``stamp = "receive"`` the time the bag recorded the message.
Positions are metres (REP 103). The frame the positions are in (``header.frame_id``) is
reported in ``meta.details``; a topic whose messages name several frames is refused, as
their positions are not comparable.

Counted, not returned: messages with a zero header stamp (``missing_timestamp``: the
publisher set none; use ``stamp = "receive"``), TF transforms of other frames
(``other_frame``), non-finite positions (``nan_position``). Orientations and covariances
are not read.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError, quote
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.mqtt_records import fixed_schema
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import constant_labels
from rtls_eval.schema import Unit

#: Ways to time a message.
STAMPS: tuple[str, ...] = ("header", "receive")

#: Supported message types (rosbags' normalised names) and the position of each.
POSITION_OF: dict[str, Callable[[Any], Any]] = {
    "geometry_msgs/msg/PoseStamped": lambda m: m.pose.position,
    "geometry_msgs/msg/PointStamped": lambda m: m.point,
    "geometry_msgs/msg/PoseWithCovarianceStamped": lambda m: m.pose.pose.position,
    "nav_msgs/msg/Odometry": lambda m: m.pose.pose.position,
}
#: The TF message type (a list of transforms, one child frame selected).
TF_TYPE = "tf2_msgs/msg/TFMessage"


def _rosbags() -> Any:
    try:
        import rosbags.highlevel
        import rosbags.typesys
    except ImportError:  # the optional extra
        raise InputError("format 'rosbag' needs the ros extra: pip install "
                         "'rtls-eval[ros]'", field="format") from None
    return rosbags


def _bag_paths(path: Path) -> list[Path]:
    """What AnyReader opens: a ROS 1 file, or a ROS 2 bag folder (given or containing)."""
    if path.is_dir():
        return [path]
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return [path.parent]
    return [path]


def read_bag_table(path: str | Path, *, topic: str, stamp: str = "header",
                   child_frame: str | None = None) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The positions of one topic of a bag: ``t_s, x_m, y_m, z_m`` [s, m], the receive
    time ``t_rx_s`` and the frame, with the counts of what was not returned.

    Raises
    ------
    InputError
        Not a bag, a topic the bag does not have (naming those it has), an unsupported
        message type, a TF topic without ``child_frame`` (naming the frames), several
        frames on one topic, an unknown ``stamp``.
    """
    if stamp not in STAMPS:
        raise InputError(f"unknown stamp {quote(stamp)}; allowed: {', '.join(STAMPS)}",
                         path=path, field="stamp")
    rb = _rosbags()
    p = Path(path)
    if not p.exists():
        raise InputError("bag not found", path=p)
    store = rb.typesys.get_typestore(rb.typesys.Stores.LATEST)
    try:
        reader = rb.highlevel.AnyReader(_bag_paths(p), default_typestore=store)
        reader.open()
    except Exception as exc:  # rosbags raises its own error types per bag version
        raise InputError(f"not a readable ROS bag: {exc}", path=p) from None
    skipped: dict[str, int] = {}
    t: list[float] = []
    rx: list[float] = []
    xyz: list[tuple[float, float, float]] = []
    frames: dict[str, int] = {}
    n_read = 0
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections}))
            raise InputError(f"no topic {quote(topic)} in the bag; it has: {have or 'none'}",
                             path=p, field="topic")
        types = {c.msgtype for c in conns}
        msgtype = next(iter(types))
        if len(types) > 1 or (msgtype not in POSITION_OF and msgtype != TF_TYPE):
            allowed = ", ".join([*POSITION_OF, TF_TYPE])
            raise InputError(f"topic {quote(topic)} has type {', '.join(sorted(types))}; "
                             f"supported: {allowed}", path=p, field="topic")
        if msgtype == TF_TYPE and child_frame is None:
            raise InputError("a tf2_msgs/TFMessage topic needs child_frame (the body whose "
                             "translation to read)", path=p, field="child_frame")
        if msgtype != TF_TYPE and child_frame is not None:
            raise InputError(f"child_frame applies to TF topics, not {msgtype}", path=p,
                             field="child_frame")
        seen_children: set[str] = set()

        def add(header: Any, pos: Any, t_rx: float) -> None:
            frames[str(header.frame_id)] = frames.get(str(header.frame_id), 0) + 1
            ts = float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)
            if stamp == "receive":
                ts = t_rx
            elif header.stamp.sec == 0 and header.stamp.nanosec == 0:
                skipped["missing_timestamp"] = skipped.get("missing_timestamp", 0) + 1
                return
            v = (float(pos.x), float(pos.y), float(pos.z))
            if not all(np.isfinite(v)):
                skipped["nan_position"] = skipped.get("nan_position", 0) + 1
                return
            t.append(ts)
            rx.append(t_rx)
            xyz.append(v)

        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t_rx = t_ns * 1e-9
            if msgtype == TF_TYPE:
                for tr in msg.transforms:
                    n_read += 1
                    seen_children.add(str(tr.child_frame_id))
                    if tr.child_frame_id != child_frame:
                        skipped["other_frame"] = skipped.get("other_frame", 0) + 1
                        continue
                    add(tr.header, tr.transform.translation, t_rx)
            else:
                n_read += 1
                add(msg.header, POSITION_OF[msgtype](msg), t_rx)
        if msgtype == TF_TYPE and child_frame not in seen_children:
            raise InputError(f"no transform of child frame {quote(child_frame)} on "
                             f"{quote(topic)}; frames: {', '.join(sorted(seen_children))}",
                             path=p, field="child_frame")
    finally:
        reader.close()
    used = {f for f in frames if f}
    if len(used) > 1:
        raise InputError(f"topic {quote(topic)} has positions in {len(used)} frames "
                         f"({', '.join(sorted(used))}); they are not comparable", path=p,
                         field="frame_id")
    arr = np.asarray(xyz, dtype="float64").reshape(-1, 3)
    df = pd.DataFrame({"t_s": np.asarray(t, dtype="float64"), "x_m": arr[:, 0],
                       "y_m": arr[:, 1], "z_m": arr[:, 2],
                       "t_rx_s": np.asarray(rx, dtype="float64")})
    info = {"read": n_read, "skipped": skipped, "msgtype": msgtype, "topic": topic,
            "frame_id": next(iter(used)) if used else "", "stamp": stamp}
    return df, info


@register_reader("rosbag", options={"topic", "stamp", "child_frame"},
                 description="ROS 1/ROS 2 bag: one pose/point/odometry/TF topic")
def read_rosbag(
    path: str | Path,
    *,
    topic: str,
    stamp: str = "header",
    child_frame: str | None = None,
    system: str = "mocap",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
) -> tuple[pd.DataFrame, ReadMeta]:
    """Positions of one topic of a ROS bag (see the module notes).

    Parameters
    ----------
    path
        A ROS 1 ``.bag`` file, or a ROS 2 bag folder (or its ``.db3`` / ``.mcap``).
    topic
        The topic, e.g. ``/vicon/tag0/pose``.
    stamp
        ``header`` (the message's header stamp) or ``receive`` (the bag's record time).
    child_frame
        The body of a TF topic.
    system
        Value of the ``system`` column.
    source_name
        The ``id`` of the positions (default: the topic).
    columns, time_unit, length_unit
        Messages are fixed: no column map; times in s; ``length_unit`` m by REP 103.

    Returns
    -------
    (pandas.DataFrame, ReadMeta)
        Canonical positions [s, m] sorted by time with ``t_rx_s`` (the record time);
        ``meta.details`` has the message type, frame and stamp.
    """
    lf = fixed_schema(path, "rosbag", "message", "ROS", columns, time_unit, length_unit)
    df, info = read_bag_table(path, topic=topic, stamp=stamp, child_frame=child_frame)
    order = np.argsort(df["t_s"].to_numpy(), kind="stable")
    df = df.iloc[order].reset_index(drop=True)
    n = len(df)
    out = pd.DataFrame({"t_s": df["t_s"].to_numpy(), "system": constant_labels(system, n),
                        "id": constant_labels(source_name or topic, n),
                        "x_m": df["x_m"].to_numpy() * lf, "y_m": df["y_m"].to_numpy() * lf,
                        "z_m": df["z_m"].to_numpy() * lf, "t_rx_s": df["t_rx_s"].to_numpy()})
    skipped = dict(info["skipped"])
    notes = [f"{path}: {info['msgtype']} on {topic} in frame "
             f"{quote(info['frame_id'])}, stamp = {stamp}"]
    if not np.array_equal(order, np.arange(n)):
        notes.append(f"{path}: messages not in stamp order; sorted")
    meta = ReadMeta(format="rosbag", path=str(path), lines_read=info["read"], rows=n,
                    skipped=skipped, notes=tuple(notes),
                    details={k: info[k] for k in ("msgtype", "topic", "frame_id", "stamp")})
    assert meta.lines_read - meta.rows == sum(skipped.values())
    return out, meta
