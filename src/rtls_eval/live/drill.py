"""Safety drill: the run-time monitor against twin-generated tagged and untagged people.

Before trusting Table 6's margins, a safety engineer asks how often the monitor raises a
hazard for a worker who *is* tagged (a false hazard: the line stops for nothing) and how
often it misses a person who is not (a missed hazard). :func:`run_drill` answers on
synthetic data that looks like the campaign's recordings:

- **people**: ``tagged`` workers present the whole time and untagged visitors arriving as a
  Poisson process, each walking between random waypoints of the floor at about
  ``speed_m_s`` and standing at each for a random while;
- **sensors**: each person's CV detections from the CV twins, each worker's UWB positions
  from the UWB twins (the static twin while standing, the mobile twin while walking);
- **monitor**: the same :class:`~rtls_eval.live.monitor.SafetyEngine` as ``rtls-eval
  monitor``, fed in time order (UWB updates, CV frames with every person a camera sees),
  with the campaign's Table 6 margins and thresholds;
- **scores**: false hazards per hour (hazard alerts on a worker's track) and the missed
  fraction (visitors seen by a camera for whom no hazard was raised within
  ``deadline_s`` of their first detection), with the median time to the alert.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.live.monitor import SafetyEngine
from rtls_eval.safety import MonitorSettings, SafetyMargins
from rtls_eval.twin.model import SEGMENT_GAP_S, TwinModel, TwinSimulation
from rtls_eval.twin.scene import cv_frames, simulate_tracks


@dataclass(frozen=True)
class DrillSettings:
    """The scene of a drill.

    Attributes
    ----------
    duration_s
        Simulated time [s].
    tagged
        Tagged workers, present throughout [count].
    visitors_per_hour
        Mean arrival rate of untagged visitors [1/h].
    visit_s
        Range of a visitor's stay [s].
    speed_m_s
        Mean walking speed [m/s].
    pause_s
        Range of the standing time at a waypoint [s].
    area_m
        ``(x_min, x_max, y_min, y_max)`` of the waypoints [m].
    deadline_s
        A hazard later than this after a visitor's first detection is a miss [s].
    sample_hz
        Rate of the ground-truth tracks [Hz] (the twins resample them to their own rates).
    """

    duration_s: float = 3600.0
    tagged: int = 3
    visitors_per_hour: float = 20.0
    visit_s: tuple[float, float] = (60.0, 240.0)
    speed_m_s: float = 1.0
    pause_s: tuple[float, float] = (5.0, 30.0)
    area_m: tuple[float, float, float, float] = (5.0, 10.8, 3.5, 21.0)
    deadline_s: float = 3.0
    sample_hz: float = 10.0


@dataclass(frozen=True)
class DrillResult:
    """What the monitor did.

    Attributes
    ----------
    hours
        Simulated time [h].
    false_hazards
        Hazard alerts on tagged workers' tracks.
    false_hazards_per_hour
        ``false_hazards / hours``.
    false_by_state
        False hazards by the monitor's scenario of the track ("static", "mobile").
    visitors, detected, missed
        Visitors, those a camera saw, and those without a hazard within the deadline.
    missed_fraction
        ``missed / detected`` (NaN without a detected visitor).
    time_to_alert_s
        Median time from a visitor's first detection to the hazard [s].
    messages
        UWB updates and CV frames fed to the monitor.
    alerts
        Every alert the monitor raised.
    settings, margins
        The drill's scene and the margins used (``thresholds``, ``level``).
    """

    hours: float
    false_hazards: int
    false_hazards_per_hour: float
    false_by_state: Mapping[str, int]
    visitors: int
    detected: int
    missed: int
    missed_fraction: float
    time_to_alert_s: float
    messages: Mapping[str, int]
    alerts: tuple[Mapping[str, Any], ...] = field(repr=False)
    settings: DrillSettings = field(default_factory=DrillSettings)
    margins: Mapping[str, Any] = field(default_factory=dict)

    def summary(self) -> str:
        """The drill in three lines: thresholds, false hazards, missed visitors (or why the
        missed fraction is not computable)."""
        th = self.margins.get("thresholds_m", {})
        lines = []
        if th:
            lines.append("thresholds: " + ", ".join(f"{k} {float(v):.2f} m"
                                                    for k, v in th.items()))
        lines.append(f"false hazards: {self.false_hazards_per_hour:.0f} per hour over "
                     f"{60 * self.hours:.0f} min ("
                     + ", ".join(f"{k} {v}" for k, v in self.false_by_state.items()) + ")")
        if not self.detected:
            lines.append(f"missed hazards: not computable: {self.visitors} visitor(s), none "
                         "seen by a camera (a longer drill or more visitors per hour)")
        else:
            alert = (f"median time to alert {self.time_to_alert_s:.2f} s"
                     if not math.isnan(self.time_to_alert_s) else "no visitor alerted")
            lines.append(f"missed hazards: {self.missed} of {self.detected} visitors seen "
                         f"({self.missed / self.detected:.1%}); {alert}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the alerts)."""
        return {"hours": self.hours, "false_hazards": self.false_hazards,
                "false_hazards_per_hour": self.false_hazards_per_hour,
                "false_by_state": dict(self.false_by_state),
                "visitors": self.visitors, "detected": self.detected, "missed": self.missed,
                "missed_fraction": None if math.isnan(self.missed_fraction)
                else self.missed_fraction,
                "time_to_alert_s": None if math.isnan(self.time_to_alert_s)
                else self.time_to_alert_s,
                "messages": dict(self.messages), "alerts": len(self.alerts),
                "margins": dict(self.margins), "settings": self.settings.__dict__}


def walker(t0: float, t1: float, s: DrillSettings, rng: np.random.Generator
           ) -> pd.DataFrame:
    """``t_s, x_m, y_m, walking`` of a person between random waypoints from ``t0`` to
    ``t1`` [s], sampled at ``s.sample_hz``."""
    x0, x1, y0, y1 = s.area_m
    ts, xs, ys, ws = [], [], [], []
    t = t0
    p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
    while t < t1:  # loop over legs (a few per minute)
        stay = rng.uniform(*s.pause_s)
        ts.append(t)
        xs.append(p[0])
        ys.append(p[1])
        ws.append(False)
        t += stay
        q = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        ts.append(t)
        xs.append(p[0])
        ys.append(p[1])
        ws.append(True)
        t += float(np.hypot(*(q - p))) / (s.speed_m_s * rng.uniform(0.8, 1.2))
        p = q
    ts.append(t)
    xs.append(p[0])
    ys.append(p[1])
    ws.append(False)
    knots = pd.DataFrame({"t": ts, "x": xs, "y": ys, "walking": ws})
    tt = np.arange(t0, min(t, t1), 1.0 / s.sample_hz)
    k = np.clip(np.searchsorted(knots["t"].to_numpy(), tt, side="right") - 1, 0,
                len(knots) - 1)
    return pd.DataFrame({"t_s": tt, "x_m": np.interp(tt, knots["t"], knots["x"]),
                         "y_m": np.interp(tt, knots["t"], knots["y"]),
                         "walking": knots["walking"].to_numpy()[k]})


def people(s: DrillSettings, rng: np.random.Generator, t0: float = 0.0) -> pd.DataFrame:
    """The scene's ground truth: ``t_s, x_m, y_m, walking, id, tagged``."""
    rows = []
    for k in range(s.tagged):  # workers
        rows.append(walker(t0, t0 + s.duration_s, s, rng).assign(id=f"worker-{k + 1}",
                                                                   tagged=True))
    n = rng.poisson(s.visitors_per_hour * s.duration_s / 3600.0)
    starts = np.sort(rng.uniform(t0, t0 + s.duration_s, n))
    for k, a in enumerate(starts):  # visitors
        b = min(a + rng.uniform(*s.visit_s), t0 + s.duration_s)
        if b - a > 2.0:
            rows.append(walker(float(a), float(b), s, rng).assign(id=f"visitor-{k + 1}",
                                                                  tagged=False))
    return pd.concat(rows, ignore_index=True)


def _by_state(track: pd.DataFrame, static: TwinModel, mobile: TwinModel, who: str,
              rng: np.random.Generator, anchor: float) -> list[TwinSimulation]:
    """Simulations of a person's standing stretches by ``static`` and walking ones by
    ``mobile``."""
    w = track["walking"].to_numpy()
    cut = np.flatnonzero(np.diff(w.astype(np.int8)) != 0) + 1
    out = []
    for a, b in zip(np.r_[0, cut], np.r_[cut, len(w)], strict=True):  # stretches
        if b - a < 2:
            continue
        tw = mobile if w[a] else static
        seg = track.iloc[a:b]
        t = seg["t_s"].to_numpy()
        if t[-1] - t[0] < 2.0 / tw.rate_hz:  # shorter than the twin's update period
            continue
        out += simulate_tracks(tw, [(who, t, seg[["x_m", "y_m"]].to_numpy(), SEGMENT_GAP_S)],
                               rng, anchor_s=anchor)
    return out


@dataclass(frozen=True)
class DrillScene:
    """The ground truth of a drill and what the twins reported.

    Attributes
    ----------
    people
        ``t_s, x_m, y_m, walking, id, tagged`` of everyone (:func:`people`).
    uwb, cv
        The simulations of the workers' tags and of everyone's CV detections.
    """

    people: pd.DataFrame
    uwb: tuple[TwinSimulation, ...]
    cv: tuple[TwinSimulation, ...]


def drill_scene(uwb: tuple[TwinModel, TwinModel], cv: tuple[TwinModel, TwinModel],
                settings: DrillSettings | None = None, *, seed: int = 0) -> DrillScene:
    """Simulate a drill's people and sensors (see :func:`run_drill`)."""
    s = settings or DrillSettings()
    rng = np.random.default_rng(seed)
    gt = people(s, rng)
    sims_u: list[TwinSimulation] = []
    sims_c: list[TwinSimulation] = []
    for who, tr in gt.groupby("id", sort=False):  # loop over people
        if bool(tr["tagged"].iloc[0]):
            sims_u += _by_state(tr, uwb[0], uwb[1], str(who), rng, 0.0)
        sims_c += _by_state(tr, cv[0], cv[1], str(who), rng, 0.0)
    return DrillScene(gt, tuple(sims_u), tuple(sims_c))


def run_drill(uwb: tuple[TwinModel, TwinModel], cv: tuple[TwinModel, TwinModel],
              margins: SafetyMargins, settings: DrillSettings | None = None, *,
              monitor: MonitorSettings | None = None, confirm_frames: int = 3,
              seed: int = 0) -> DrillResult:
    """Run the drill (see the module notes).

    Parameters
    ----------
    uwb, cv
        (static twin, mobile twin) of the UWB tags and of the CV detections.
    margins
        Table 6 margins and thresholds (:func:`rtls_eval.output.results_json.read_margins`).
    settings
        The scene.
    monitor, confirm_frames
        The monitor's settings, as ``rtls-eval monitor`` takes them.
    seed
        Seed of the scene and the sensors.
    """
    s = settings or DrillSettings()
    scene = drill_scene(uwb, cv, s, seed=seed)
    engine = SafetyEngine(margins, monitor or MonitorSettings(),
                          confirm_frames=confirm_frames, clock=lambda: 0.0)
    u = pd.concat([x.positions for x in scene.uwb], ignore_index=True) if scene.uwb else None
    c = pd.concat([x.positions for x in scene.cv], ignore_index=True)
    alerts: list[dict[str, Any]] = []
    next_expire = 0.0
    n_u = n_c = 0
    for kind, t, payload in _events(u, c):  # the stream, in time order
        if kind == 0:
            tag, x, y = payload
            engine.on_uwb(tag, t, x, y)
            n_u += 1
        else:
            cam, dets = payload
            alerts += engine.on_cv_frame(cam, t, dets)
            n_c += 1
        if t >= next_expire:
            alerts += engine.expire()
            next_expire = t + 1.0
    alerts += engine.expire()
    return score_drill(scene, alerts, s, margins, engine.settings.level,
                       {"uwb_updates": n_u, "cv_frames": n_c})


def _events(u: pd.DataFrame | None, c: pd.DataFrame) -> list[tuple[int, float, Any]]:
    """(0, t, (tag, x, y)) UWB updates and (1, t, (camera, [(id, x, y)])) CV frames, in
    time order (a frame after the updates of its instant)."""
    ev: list[tuple[int, float, Any]] = []
    if u is not None:
        ev += [(0, float(t), (str(i), float(x), float(y))) for t, i, x, y in
               zip(u["t_s"], u["id"], u["x_m"], u["y_m"], strict=True)]
    ev += [(1, t, (cam, dets)) for t, cam, dets in cv_frames(c)]
    ev.sort(key=lambda e: (e[1], e[0]))
    return ev


def score_drill(scene: DrillScene, alerts: list[dict[str, Any]], s: DrillSettings,
                margins: SafetyMargins, level: float, messages: Mapping[str, int]
                ) -> DrillResult:
    """Score a drill's alerts (from :func:`run_drill`, or from ``rtls-eval monitor`` fed
    the scene through a broker: the alerts carry the same fields)."""
    gt = scene.people
    c = pd.concat([x.positions for x in scene.cv], ignore_index=True)
    hazards = [a for a in alerts if a["type"] == "hazard" and not a["update"]]
    tagged = set(gt.loc[gt["tagged"], "id"])
    false = [a for a in hazards if a["track"] in tagged]
    first_seen = c.groupby(c["id"].astype(str))["t_s"].min()
    first_alert: dict[str, float] = {}
    for a in hazards:
        if a["track"] not in tagged:
            first_alert.setdefault(a["track"], a["t_detection"])
    visitors = [str(v) for v in pd.unique(gt.loc[~gt["tagged"], "id"])]
    detected = [v for v in visitors if v in first_seen.index]
    delays = {v: first_alert[v] - float(first_seen[v]) for v in detected if v in first_alert}
    missed = [v for v in detected if delays.get(v, math.inf) > s.deadline_s]
    hours = s.duration_s / 3600.0
    ok = [d for v, d in delays.items() if d <= s.deadline_s]
    return DrillResult(
        hours=hours, false_hazards=len(false), false_hazards_per_hour=len(false) / hours,
        false_by_state={st: sum(a["state"] == st for a in false) for st in ("static",
                                                                           "mobile")},
        visitors=len(visitors), detected=len(detected), missed=len(missed),
        missed_fraction=len(missed) / len(detected) if detected else math.nan,
        time_to_alert_s=float(np.median(ok)) if ok else math.nan, messages=dict(messages),
        alerts=tuple(alerts), settings=s,
        margins={"thresholds_m": dict(margins.thresholds), "level": level,
                 "sources": dict(margins.sources)})
