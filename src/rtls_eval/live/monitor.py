"""Run-time safety monitor: CV–UWB agreement and hazard alerts (paper section IV-D).

In run time UWB is the primary RTLS and CV the backup. A CV detection with no UWB tag
within the maximum observed CV–UWB difference of its scenario is a person without a
working tag: a hazard, whose safety radius is Table 6's hazard margin instead of the
nominal one. :class:`SafetyEngine` is the event-driven core (no I/O): feed it UWB updates
and CV frames in arrival order and it returns alerts. :class:`Monitor` runs it on a live
MQTT feed and publishes the alerts and a periodic status.

Alert semantics, per CV track (``camera/id``):

- ``hazard``: the track had no tag within the gate in ``confirm_frames`` consecutive
  frames (a single noisy frame raises nothing); published once, again when the person's
  scenario (hence radius) changes, and every ``repeat_s`` while it lasts;
- ``cleared``: a hazard track matched a tag in ``confirm_frames`` consecutive frames, or
  was not seen for ``lost_s``.

A hazard track within ``merge_m`` of an active hazard of another camera is the same person
seen twice: it is linked to it and raises no second alert.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import orjson

from rtls_eval.assignment import use_library
from rtls_eval.io import cv, pozyx
from rtls_eval.io.captures import check_topic_filter, topic_matches
from rtls_eval.live.mqtt import LOG_EVERY_S, BrokerConfig, ConnectionStats, Subscriber, logger
from rtls_eval.safety import (
    HAZARD,
    NOMINAL,
    MonitorSettings,
    SafetyMargins,
    assign,
    in_window,
    radius,
    same_person,
    scenario_of,
)
from rtls_eval.validate import usable_rows


@dataclass
class _Track:
    key: str
    camera: str
    id: str
    hist: deque[tuple[float, float, float]] = field(default_factory=deque)
    unmatched: int = 0
    matched: int = 0
    hazard: bool = False
    linked: str | None = None
    state: str = "static"
    last_alert: float = -np.inf

    @property
    def last(self) -> tuple[float, float, float]:
        return self.hist[-1]


class SafetyEngine:
    """Event-driven classification of CV persons against UWB tags.

    Parameters
    ----------
    margins
        Table 6 margins and thresholds of a fitted campaign (never hard-coded:
        :func:`rtls_eval.output.results_json.read_margins`).
    settings
        Level, speed threshold and windows (:class:`rtls_eval.safety.MonitorSettings`).
    confirm_frames
        Consecutive frames that raise or clear a hazard.
    lost_s
        A track not seen for this long is gone [s, data time].
    repeat_s
        Re-publish an ongoing hazard this often [s, data time]; 0 never.
    clock
        Wall clock for the alerts' ``t_alert`` (time.time).
    """

    def __init__(self, margins: SafetyMargins, settings: MonitorSettings | None = None, *,
                 confirm_frames: int = 3, lost_s: float = 1.0, repeat_s: float = 5.0,
                 clock: Callable[[], float] = time.time) -> None:
        self.margins = margins
        self.settings = settings or MonitorSettings()
        radius(margins, HAZARD, "static", self.settings.level)  # the level must exist
        self.merge_m = (self.settings.merge_m if self.settings.merge_m is not None
                        else margins.thresholds["static"])
        self.confirm_frames = confirm_frames
        self.lost_s = lost_s
        self.repeat_s = repeat_s
        self.clock = clock
        self.tags: dict[str, tuple[float, float, float]] = {}
        self.tracks: dict[str, _Track] = {}
        self.t_data = -np.inf
        self.counts = {"uwb_updates": 0, "cv_frames": 0, "detections": 0, "hazards": 0,
                       "cleared": 0, "unusable_detections": 0}

    # inputs ----------------------------------------------------------------------------
    def on_uwb(self, tag: str, t: float, x: float, y: float) -> None:
        """A UWB position of ``tag`` at ``t`` [s] and (x, y) [m]."""
        old = self.tags.get(tag)
        if old is None or t >= old[0]:
            self.tags[tag] = (t, x, y)
        self.t_data = max(self.t_data, t)
        self.counts["uwb_updates"] += 1

    def on_cv_frame(self, camera: str, t: float,
                    detections: Sequence[tuple[str, float, float]],
                    t_rx: float | None = None) -> list[dict[str, Any]]:
        """One camera frame at ``t`` [s] with (id, x, y) [m] detections; returns alerts.

        A detection whose position breaks the validation rule (NaN, infinite, out of
        range: :func:`rtls_eval.validate.usable`) is left out and counted as
        ``unusable_detections``; the frame's other detections are classified as usual."""
        st = self.settings
        self.t_data = max(self.t_data, t)
        self.counts["cv_frames"] += 1
        if detections:
            ok = usable_rows(np.array([d[1:3] for d in detections], dtype="float64"))
            if not ok.all():
                self.counts["unusable_detections"] += int(ok.size - ok.sum())
                detections = [d for d, good in zip(detections, ok, strict=True) if good]
        self.counts["detections"] += len(detections)
        alerts: list[dict[str, Any]] = []
        if not detections:
            return alerts
        trks = []
        for tid, x, y in detections:
            key = f"{camera}/{tid}"
            tr = self.tracks.get(key)
            if tr is None:
                tr = self.tracks[key] = _Track(key, camera, str(tid))
            tr.hist.append((t, x, y))
            while tr.hist and not in_window(tr.hist[0][0], t, st.speed_window_s):
                tr.hist.popleft()
            trks.append(tr)
        states = [self._state(tr) for tr in trks]
        fresh = [(k, v) for k, v in self.tags.items() if v[0] > t - st.max_age_s
                 and v[0] <= t + st.max_age_s]
        tag_xy = np.array([[v[1], v[2]] for _, v in fresh]).reshape(-1, 2)
        det_xy = np.array([[d[1], d[2]] for d in detections]).reshape(-1, 2)
        idx, nearest, gates = assign(det_xy, tag_xy, states, self.margins)
        for k, tr in enumerate(trks):
            near_tag = fresh[int(np.argmin(np.hypot(*(tag_xy - det_xy[k]).T)))][0] \
                if len(fresh) else None
            changed = states[k] != tr.state
            tr.state = states[k]
            if idx[k] >= 0:
                tr.matched += 1
                tr.unmatched = 0
                if tr.hazard and tr.matched >= self.confirm_frames:
                    tr.hazard = False
                    if tr.linked is None:
                        alerts.append(self._alert("cleared", tr, t, t_rx, near_tag, nearest[k],
                                                  f"tag {fresh[idx[k]][0]} within "
                                                  f"{nearest[k]:.2f} m"))
                    tr.linked = None
                continue
            tr.matched = 0
            tr.unmatched += 1
            why = (f"no UWB tag within {gates[k]:.2f} m ({tr.state} threshold); "
                   + (f"nearest {near_tag} at {nearest[k]:.2f} m" if near_tag is not None
                      else "no tag seen"))
            if not tr.hazard and tr.unmatched >= self.confirm_frames:
                tr.hazard = True
                tr.linked = self._twin(tr)
                if tr.linked is None:
                    alerts.append(self._alert("hazard", tr, t, t_rx, near_tag, nearest[k], why))
            elif tr.hazard and tr.linked is None and (
                    changed or (self.repeat_s > 0 and t - tr.last_alert >= self.repeat_s)):
                alerts.append(self._alert("hazard", tr, t, t_rx, near_tag, nearest[k], why,
                                          update=True))
        return alerts

    def expire(self) -> list[dict[str, Any]]:
        """Drop tracks not seen for ``lost_s`` (a hazard among them is cleared) and tags
        silent for 10 x ``max_age_s``; returns the alerts."""
        alerts = []
        for key in [k for k, tr in self.tracks.items() if tr.last[0] < self.t_data
                    - self.lost_s]:
            tr = self.tracks.pop(key)
            if tr.hazard and tr.linked is None:
                alerts.append(self._alert("cleared", tr, tr.last[0], None, None, np.inf,
                                          f"track not seen for {self.lost_s:g} s"))
        old = self.t_data - 10 * self.settings.max_age_s
        for tag in [k for k, v in self.tags.items() if v[0] < old]:
            del self.tags[tag]
        return alerts

    def status(self) -> dict[str, Any]:
        """Counts and the active hazards (a JSON-ready dict)."""
        t = self.t_data
        fresh = sum(v[0] > t - self.settings.max_age_s for v in self.tags.values())
        hz = [tr for tr in self.tracks.values() if tr.hazard and tr.linked is None]
        return {"t_data": None if not np.isfinite(t) else t, "tags": len(self.tags),
                "tags_fresh": fresh, "tracks": len(self.tracks),
                "active_hazards": [{"person": tr.key, "x": tr.last[1], "y": tr.last[2],
                                    "state": tr.state} for tr in hz], **self.counts}

    # helpers ---------------------------------------------------------------------------
    def _state(self, tr: _Track) -> str:
        t1, x1, y1 = tr.hist[-1]
        t0, x0, y0 = tr.hist[0]
        return scenario_of(t1 - t0, float(np.hypot(x1 - x0, y1 - y0)), self.settings,
                           tr.state)

    def _twin(self, tr: _Track) -> str | None:
        _, x, y = tr.last
        for other in self.tracks.values():
            if other is tr or not other.hazard or other.linked is not None:
                continue
            t_o, xo, yo = other.last
            if abs(t_o - tr.last[0]) <= self.settings.max_age_s and same_person(
                    tr.camera, other.camera, float(np.hypot(xo - x, yo - y)), self.merge_m):
                return other.key
        return None

    def _alert(self, kind: str, tr: _Track, t: float, t_rx: float | None,
               tag: str | None, dist: float, reason: str, *, update: bool = False
               ) -> dict[str, Any]:
        tr.last_alert = t
        self.counts["hazards" if kind == "hazard" and not update else
                    "cleared" if kind == "cleared" else "hazards"] += 0 if update else 1
        lab = HAZARD if kind == "hazard" else NOMINAL
        now = self.clock()
        _, x, y = tr.last
        return {"type": kind, "update": update, "person": tr.key, "camera": tr.camera,
                "track": tr.id, "x": round(x, 4), "y": round(y, 4), "state": tr.state,
                "radius_m": radius(self.margins, lab, tr.state, self.settings.level),
                "level": self.settings.level, "reason": reason, "nearest_tag": tag,
                "nearest_m": None if not np.isfinite(dist) else round(float(dist), 4),
                "t_detection": t, "t_rx": t_rx, "t_alert": now,
                "latency_s": now - t,
                "processing_s": None if t_rx is None else now - t_rx}


# --------------------------------------------------------------------------- MQTT

#: Topics whose kind (CV or UWB) the monitor remembers (a feed with a topic per tag has a
#: few hundred; beyond this many each is matched against the filters again).
MAX_CACHED_TOPICS = 10_000


@dataclass
class MonitorStats(ConnectionStats):
    """Live counters of a monitor."""

    uwb_messages: int = 0
    cv_messages: int = 0
    malformed: int = 0
    failed_updates: int = 0
    #: Detections left out of their frame (no id, no x/y, or a position that breaks the
    #: validation rule: NaN, infinite, out of range); the frame's others still count.
    unusable_detections: int = 0
    #: Pozyx updates with a time or position that breaks the validation rule.
    unusable_updates: int = 0
    alerts: int = 0
    processing_s: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))


class Monitor(Subscriber):
    """Subscribe to UWB and CV topics, classify, publish alerts and a status.

    Parameters
    ----------
    cfg
        Broker.
    engine
        The classification core.
    uwb_topics, cv_topics
        Topic filters of Pozyx and CV messages.
    alerts_topic
        Alerts are published here (QoS 1), the status on ``<alerts_topic>/status``.
    status_interval
        Seconds between status messages.
    uwb_qos
        QoS of the UWB subscriptions: 0 by default (a lost position is replaced by the
        tag's next one, 20 ms later at 50 Hz, while acknowledging every one of 10,000
        messages a second costs the monitor more time than a lost one is worth); 1 to have
        each acknowledged. The CV subscriptions are always QoS 1: a hazard comes from them.
    client_id, persistent_session
        By default a clean session: after an outage a live monitor wants the present, not
        a backlog of stale positions; ``persistent_session=True`` keeps the backlog.
    """

    def __init__(self, cfg: BrokerConfig, engine: SafetyEngine, *,
                 uwb_topics: Sequence[str] = pozyx.POZYX_TOPICS,
                 cv_topics: Sequence[str] = cv.CV_TOPICS,
                 alerts_topic: str = "rtls-eval/alerts", status_interval: float = 1.0,
                 client_id: str = "", persistent_session: bool = False,
                 uwb_length_factor: float = 1e-3, uwb_qos: int = 0) -> None:

        self.engine = engine
        self.uwb_topics = [check_topic_filter(t, field="uwb_topic") for t in uwb_topics]
        self.cv_topics = [check_topic_filter(t, field="cv_topic") for t in cv_topics]
        self.alerts_topic = alerts_topic
        self.status_topic = alerts_topic.rstrip("/") + "/status"
        self.status_interval = status_interval
        self.lf = uwb_length_factor
        self.stats: MonitorStats = MonitorStats()
        self.lock = threading.Lock()
        #: Called with each alert after it is published (the live floor view).
        self.alert_listeners: list[Callable[[dict[str, Any]], None]] = []
        #: Called after each message is classified (the live floor view's wake-up).
        self.message_listeners: list[Callable[[], None]] = []
        #: Wall time of the last message received [s], or None.
        self.last_rx: float | None = None
        #: The oldest data time among the messages of each system ("uwb", "cv") since a
        #: view last took it [s] (inf: none); :meth:`take_oldest_unshown` reads and resets.
        self.oldest_unshown = {"uwb": math.inf, "cv": math.inf}
        self._match = topic_matches
        self._is_cv: dict[str, bool] = {}  # topic -> a CV topic (filters matched once)
        cid = client_id or (f"rtls-eval-monitor-{threading.get_ident()}"
                            if not persistent_session else "rtls-eval-monitor")
        super().__init__(cfg, cid, [*((t, uwb_qos) for t in self.uwb_topics),
                                   *((t, 1) for t in self.cv_topics)],
                         clean_session=not persistent_session,
                         thread_name="rtls-eval-monitor")

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        t_rx = time.time()
        topic = msg.topic
        alerts: list[dict[str, Any]] = []
        with self.lock:
            self.last_rx = t_rx
            is_cv = self._is_cv.get(topic)
            if is_cv is None:
                is_cv = any(self._match(p, topic) for p in self.cv_topics)
                if len(self._is_cv) < MAX_CACHED_TOPICS:
                    self._is_cv[topic] = is_cv
            if is_cv:
                self.stats.cv_messages += 1
                fr, dropped = cv.decode_frame_counted(msg.payload, topic)
                self.stats.unusable_detections += dropped
                if fr is None:
                    self.stats.malformed += 1
                    return
                alerts = self.engine.on_cv_frame(fr[0], fr[1], fr[2], t_rx=t_rx)
                alerts += self.engine.expire()
                if fr[1] < self.oldest_unshown["cv"]:
                    self.oldest_unshown["cv"] = fr[1]
            else:
                self.stats.uwb_messages += 1
                pos, failed, unusable = pozyx.decode_updates(msg.payload, self.lf)
                self.stats.failed_updates += failed
                self.stats.unusable_updates += unusable
                if not pos and not failed and not unusable:
                    self.stats.malformed += 1
                oldest = self.oldest_unshown["uwb"]
                for tag, t, x, y in pos:
                    self.engine.on_uwb(tag, t, x, y)
                    if t < oldest:
                        oldest = t
                self.oldest_unshown["uwb"] = oldest
        for a in alerts:
            a["t_alert"] = time.time()
            a["processing_s"] = a["t_alert"] - t_rx
            client.publish(self.alerts_topic, orjson.dumps(a), qos=1)
            self.stats.alerts += 1
            self.stats.processing_s.append(a["processing_s"])
            for listener in self.alert_listeners:
                listener(a)
        for wake in self.message_listeners:
            wake()

    def take_oldest_unshown(self) -> dict[str, float | None]:
        """Per system ("uwb", "cv"), the oldest data time [s] among the messages since the
        last call (None: no message since), and reset them; call under :attr:`lock`."""
        out = {k: (v if math.isfinite(v) else None) for k, v in self.oldest_unshown.items()}
        self.oldest_unshown = {"uwb": math.inf, "cv": math.inf}
        return out

    def start(self) -> None:
        """Connect in the background (retried until it works). The assignment's solver
        is imported first: not in the middle of the stream (:mod:`rtls_eval.assignment`)."""
        use_library()
        self._start_network()

    def publish_status(self) -> dict[str, Any]:
        """Publish (and return) one status message."""
        with self.lock:
            st = self.engine.status()
        proc = np.array(self.stats.processing_s) if self.stats.processing_s else None
        st.update({"t": time.time(), "connected": self.stats.connected,
                   "reconnects": self.stats.reconnects,
                   "uwb_messages": self.stats.uwb_messages,
                   "cv_messages": self.stats.cv_messages, "malformed": self.stats.malformed,
                   "failed_updates": self.stats.failed_updates,
                   "unusable_detections": (self.stats.unusable_detections
                                           + st.get("unusable_detections", 0)),
                   "unusable_updates": self.stats.unusable_updates,
                   "alerts": self.stats.alerts,
                   "processing_p50_s": None if proc is None else float(np.median(proc)),
                   "processing_p99_s": None if proc is None else float(np.quantile(proc,
                                                                                    0.99))})
        if self.stats.connected:
            self._client.publish(self.status_topic, orjson.dumps(st), qos=1)
        return st

    def stop(self) -> None:
        """Disconnect and wait for the network thread."""
        self._stop_network()

    def run(self, *, duration: float | None = None,
            on_status: Callable[[dict[str, Any]], None] | None = None) -> MonitorStats:
        """Monitor until ``duration`` [s], :meth:`stop` or KeyboardInterrupt."""
        self.start()
        t_end = None if duration is None else time.monotonic() + duration
        next_status = time.monotonic() + self.status_interval
        last_log = time.monotonic()
        try:
            while not self.done.is_set():
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                wait = next_status - now
                if t_end is not None:
                    wait = min(wait, t_end - now)
                if wait > 0:
                    self.done.wait(wait)
                if time.monotonic() >= next_status:
                    next_status += self.status_interval
                    st = self.publish_status()
                    if time.monotonic() - last_log >= LOG_EVERY_S:
                        last_log = time.monotonic()
                        logger.info("monitored %d UWB and %d CV messages (%d malformed); "
                                 "%d alert(s), %d active hazard(s)", self.stats.uwb_messages,
                                 self.stats.cv_messages, self.stats.malformed,
                                 self.stats.alerts, len(st.get("active_hazards", [])),
                                 extra={"event": "counts",
                                        "uwb_messages": self.stats.uwb_messages,
                                        "cv_messages": self.stats.cv_messages,
                                        "malformed": self.stats.malformed,
                                        "alerts": self.stats.alerts})
                    if on_status is not None:
                        on_status(st)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
        self._check_connected_once()
        return self.stats
