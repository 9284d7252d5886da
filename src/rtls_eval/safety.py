"""Operational safety margins (paper Table 6) and the rule behind them.

Table 6 of the paper combines, for each confidence level, the *experimental* UWB error
percentile with the *maximum* CV-UWB difference:

- nominal margin (a tagged worker, seen by both systems) = the UWB error percentile of the
  configuration (static: UWB tag on a human; mobile: the walking UWB configuration) —
  the 50% level is Table 3's median, 90% and 99.9% are Table 5's experimental values;
- hazard margin (a worker seen by CV with no matching tag) = nominal margin + the maximum
  CV-UWB difference of that scenario (Table 3, "Maximum", run-time safety columns), which
  is also the association threshold (0.52 m static, 0.97 m mobile in the paper).

All 12 cells of the paper's Table 6 follow from Tables 3 and 5 by this rule exactly
(e.g. static hazard 99.9% = 0.93 + 0.52 = 1.45 m; mobile hazard 50% = 0.23 + 0.97 = 1.20 m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.association import match
from rtls_eval.exceptions import InputError, quote

#: Confidence levels of Table 6 [%].
LEVELS: tuple[float, ...] = (99.9, 90.0, 50.0)


@dataclass(frozen=True)
class SafetyMargins:
    """Safety radii around a worker [m], by scenario and confidence level.

    Attributes
    ----------
    nominal, hazard
        ``{"static": {level: radius}, "mobile": {level: radius}}`` [m].
    thresholds
        Maximum CV-UWB difference by scenario [m]: CV and UWB positions closer than this
        are the same (tagged) person.
    sources
        Configuration names the margins were taken from.
    """

    nominal: Mapping[str, Mapping[float, float]]
    hazard: Mapping[str, Mapping[float, float]]
    thresholds: Mapping[str, float]
    sources: Mapping[str, str]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: levels as strings ("99.9"), radii in metres."""
        def lv(d: Mapping[str, Mapping[float, float]]) -> dict[str, dict[str, float]]:
            return {sc: {_key(k): v for k, v in m.items()} for sc, m in d.items()}

        return {"unit": "m", "nominal": lv(self.nominal), "hazard": lv(self.hazard),
                "thresholds_m": dict(self.thresholds), "sources": dict(self.sources),
                "rule": "nominal = UWB error percentile (50%: median); hazard = nominal + "
                        "maximum CV-UWB difference of the scenario"}


def _key(level: float) -> str:
    return f"{level:g}"


def safety_margins(
    uwb_static: Mapping[float, float],
    uwb_mobile: Mapping[float, float],
    max_delta_static: float,
    max_delta_mobile: float,
    *,
    sources: Mapping[str, str] | None = None,
) -> SafetyMargins:
    """Apply the Table 6 rule.

    Parameters
    ----------
    uwb_static, uwb_mobile
        UWB error percentiles by level [%] -> [m] (experimental; 50 is the median).
    max_delta_static, max_delta_mobile
        Maximum CV-UWB difference in each scenario [m].
    """
    nominal = {"static": dict(uwb_static), "mobile": dict(uwb_mobile)}
    hazard = {"static": {k: v + max_delta_static for k, v in uwb_static.items()},
              "mobile": {k: v + max_delta_mobile for k, v in uwb_mobile.items()}}
    return SafetyMargins(nominal=nominal, hazard=hazard,
                         thresholds={"static": max_delta_static, "mobile": max_delta_mobile},
                         sources=dict(sources or {}))


def margins_from_document(doc: Any, where: str | None = None) -> SafetyMargins:
    """The Table 6 margins of a fitted campaign's results.json document (parsed; the file
    is read by :func:`rtls_eval.output.results_json.read_margins`).

    Parameters
    ----------
    doc
        The parsed results.json.
    where
        The file it came from, for the messages.

    Raises
    ------
    InputError
        No ``safety_margins`` (the campaign lacks a static or mobile UWB configuration or a
        delta), or margins that are not usable (another unit, a missing scenario, a
        negative or non-numeric radius).
    """
    sm = doc.get("safety_margins") if isinstance(doc, Mapping) else None
    if not isinstance(sm, Mapping):
        raise InputError("no safety_margins: fit a campaign with static and mobile UWB "
                         "configurations and both deltas (rtls-eval fit)", path=where,
                         field="safety_margins")
    return _parse_margins(sm, where)


#: Scenarios every margins table has.
SCENARIOS: tuple[str, ...] = ("static", "mobile")


def _parse_margins(sm: Mapping[str, Any], where: str | None) -> SafetyMargins:
    """Checked margins: metres, both scenarios in every table, finite non-negative radii."""

    def bad(msg: str, key: str) -> InputError:
        return InputError(msg, path=where, field=f"safety_margins.{key}")

    unit = sm.get("unit", "m")
    if unit != "m":
        raise bad(f"unit {quote(unit)}: rtls-eval writes margins in metres ('m')", "unit")

    def radius_of(v: Any, key: str) -> float:
        try:
            r = float(v)
        except (TypeError, ValueError):
            raise bad(f"{quote(v)} is not a number", key) from None
        if not math.isfinite(r) or r < 0:
            raise bad(f"radius {quote(v)} must be a finite, non-negative length [m]", key)
        return r

    def table(name: str) -> dict[str, dict[float, float]]:
        t = sm.get(name)
        if not isinstance(t, Mapping):
            raise bad(f"missing the {name} table", name)
        out: dict[str, dict[float, float]] = {}
        for sc in SCENARIOS:
            levels = t.get(sc)
            if not isinstance(levels, Mapping) or not levels:
                raise bad(f"missing the {sc} radii", f"{name}.{sc}")
            out[sc] = {}
            for k, v in levels.items():
                try:
                    lv = float(k)
                except (TypeError, ValueError):
                    raise bad(f"level {quote(k)} is not a percentage", f"{name}.{sc}") from None
                out[sc][lv] = radius_of(v, f"{name}.{sc}.{k}")
        return out

    th = sm.get("thresholds_m")
    if not isinstance(th, Mapping):
        raise bad("missing thresholds_m", "thresholds_m")
    thresholds = {}
    for sc in SCENARIOS:
        if sc not in th:
            raise bad(f"missing the {sc} threshold", f"thresholds_m.{sc}")
        thresholds[sc] = radius_of(th[sc], f"thresholds_m.{sc}")
    src = sm.get("sources", {})
    return SafetyMargins(nominal=table("nominal"), hazard=table("hazard"),
                         thresholds=thresholds,
                         sources={str(k): str(v) for k, v in dict(src or {}).items()})


#: Labels of :func:`classify`.
NOMINAL, HAZARD, TAG_ONLY = "nominal", "hazard", "tag_only"


@dataclass(frozen=True)
class MonitorSettings:
    """Knobs of the run-time classification (defaults suit 50 Hz UWB and 25 fps CV).

    Attributes
    ----------
    level
        Table 6 confidence level of the radii [%].
    speed_mobile_m_s
        A person moving faster than this is in the mobile scenario [m/s].
    speed_window_s
        Time over which the speed is estimated [s].
    max_age_s
        A position older than this (relative to the newest data) is not used [s].
    merge_m
        CV detections of different cameras closer than this are one person [m]
        (default: the static CV-UWB threshold).
    """

    level: float = 99.9
    speed_mobile_m_s: float = 0.3
    speed_window_s: float = 1.0
    max_age_s: float = 0.5
    merge_m: float | None = None


def radius(margins: SafetyMargins, label: str, state: str, level: float) -> float:
    """Safety radius [m] of a person: ``label`` nominal or hazard, ``state`` static or
    mobile, at Table 6 ``level`` [%].

    Raises
    ------
    InputError
        ``level`` is not a level of the margins.
    """
    table = margins.hazard if label == HAZARD else margins.nominal
    by_level = table[state]
    for k, v in by_level.items():
        if abs(float(k) - level) < 1e-9:
            return float(v)
    raise InputError(f"level {level:g} not in the margins (have "
                     f"{', '.join(f'{float(k):g}' for k in by_level)})", field="level")


#: Shortest time span over which a track's speed is estimated [s]; over a shorter span the
#: track keeps its previous scenario.
MIN_SPEED_SPAN_S = 0.1


# The decision rules shared by the batch :func:`classify` and the streaming
# :class:`rtls_eval.live.monitor.SafetyEngine` (a test feeds both the same stream).


def in_window(t_sample: Any, t: float, window_s: float) -> Any:
    """Whether samples at ``t_sample`` [s] are in the window ``(t - window_s, t]``."""
    return (t_sample > t - window_s) & (t_sample <= t)


def scenario_of(span_s: float, moved_m: float, settings: MonitorSettings,
                previous: str = "static") -> str:
    """"mobile" when a track moved faster than ``settings.speed_mobile_m_s`` over its
    window (``moved_m`` [m] in ``span_s`` [s]), else "static"; ``previous`` when the span is
    at most :data:`MIN_SPEED_SPAN_S`."""
    if span_s <= MIN_SPEED_SPAN_S:
        return previous
    return "mobile" if moved_m / span_s > settings.speed_mobile_m_s else "static"


def assign(det_xy: Any, tag_xy: Any, states: Any, margins: SafetyMargins
           ) -> tuple[Any, Any, Any]:
    """Match CV persons (``det_xy``) to tags (``tag_xy``) gated by each person's scenario
    threshold; returns (tag index or -1, nearest tag distance [m], gates [m])."""
    gates = np.array([margins.thresholds[s] for s in states], dtype=float)
    idx, nearest = match(det_xy, tag_xy, gates)
    return idx, nearest, gates


def same_person(camera_a: str, camera_b: str, distance_m: float, merge_m: float) -> bool:
    """Detections of two different cameras closer than ``merge_m`` [m] are one person."""
    return camera_a != camera_b and distance_m < merge_m


def _latest(df: pd.DataFrame, t: float, max_age: float) -> pd.DataFrame:
    """Latest sample of each id in (t - max_age, t]."""
    w = df[in_window(df["t_s"], t, max_age)]
    return w.sort_values("t_s", kind="stable").groupby("key", observed=True).tail(1)


def classify(uwb: pd.DataFrame, cv: pd.DataFrame, *, margins: SafetyMargins,
             slot_s: float = 0.2, settings: MonitorSettings | None = None) -> pd.DataFrame:
    """Label every person in every time slot: nominal, hazard or tag only (section IV-D).

    In each slot (ending at a multiple of ``slot_s``) the latest CV detection of every
    track and the latest position of every UWB tag (no older than ``max_age_s``) are
    matched by optimal assignment on distance (:func:`match`), gated by the maximum
    CV-UWB difference of the person's scenario — static or mobile from the track's speed
    over ``speed_window_s``. A matched person is *nominal* (the nominal radius); a CV
    person with no tag within the threshold is a *hazard* (the hazard radius: a worker
    without a working tag); a tag with no CV person is reported as *tag_only* (the nominal
    radius; a tag left on a shelf, or a person the cameras do not see).

    Parameters
    ----------
    uwb
        Positions frame of the UWB tags (``t_s``, ``id``, ``x_m``, ``y_m``) [s, m].
    cv
        Positions frame of the CV detections (``t_s``, ``id``, ``x_m``, ``y_m`` and
        optionally ``camera``); detections of different cameras within ``merge_m`` in one
        slot are one person.
    margins
        Table 6 margins and thresholds of a fitted campaign
        (:func:`margins_from_document`).
    slot_s
        Slot length [s].
    settings
        :class:`MonitorSettings`.

    Returns
    -------
    pandas.DataFrame
        One row per person and slot: ``t_s`` (slot end), ``label``, ``person`` (CV
        ``camera/id``, or the tag id for tag_only), ``tag`` (matched tag or ""),
        ``x_m``, ``y_m``, ``state`` (static/mobile), ``radius_m``, ``distance_m`` (to the
        nearest tag or person), ``reason``.
    """

    st = settings or MonitorSettings()
    merge = st.merge_m if st.merge_m is not None else margins.thresholds["static"]
    u = pd.DataFrame({"t_s": uwb["t_s"].to_numpy(float), "key": uwb["id"].astype(str),
                      "x_m": uwb["x_m"].to_numpy(float), "y_m": uwb["y_m"].to_numpy(float)})
    cam = cv["camera"].astype(str) if "camera" in cv else pd.Series("cv", index=cv.index)
    c = pd.DataFrame({"t_s": cv["t_s"].to_numpy(float),
                      "key": (cam + "/" + cv["id"].astype(str)).to_numpy(),
                      "cam": cam.to_numpy(),
                      "x_m": cv["x_m"].to_numpy(float), "y_m": cv["y_m"].to_numpy(float)})
    rows: list[dict[str, Any]] = []
    if u.empty and c.empty:
        return pd.DataFrame(rows, columns=_CLASS_COLUMNS)
    t0 = min(u["t_s"].min() if len(u) else np.inf, c["t_s"].min() if len(c) else np.inf)
    t1 = max(u["t_s"].max() if len(u) else -np.inf, c["t_s"].max() if len(c) else -np.inf)
    ends = np.arange(np.ceil(t0 / slot_s) * slot_s, t1 + slot_s, slot_s)
    for t in ends:
        lu = _latest(u, t, st.max_age_s)
        lc = _latest(c, t, st.max_age_s)
        if len(lc) > 1:
            lc = _merge_cameras(lc, merge)
        state = _scenarios(c, lc, t, st)
        idx, nearest, gates = assign(lc[["x_m", "y_m"]].to_numpy(),
                                     lu[["x_m", "y_m"]].to_numpy(), state, margins)
        tags = lu["key"].to_numpy()
        for k, (key, x, y) in enumerate(zip(lc["key"], lc["x_m"], lc["y_m"], strict=True)):
            if idx[k] >= 0:
                lab, tag = NOMINAL, str(tags[idx[k]])
                why = f"tag {tag} at {nearest[k]:.2f} m"
            else:
                lab, tag = HAZARD, ""
                why = (f"no UWB tag within {gates[k]:.2f} m ({state[k]} threshold); "
                       + (f"nearest {nearest[k]:.2f} m" if np.isfinite(nearest[k])
                          else "no tag seen"))
            rows.append({"t_s": float(t), "label": lab, "person": key, "tag": tag,
                         "x_m": float(x), "y_m": float(y), "state": str(state[k]),
                         "radius_m": radius(margins, lab, str(state[k]), st.level),
                         "distance_m": float(nearest[k]), "reason": why})
        used = set(idx[idx >= 0].tolist())
        if len(lu):
            cxy = lc[["x_m", "y_m"]].to_numpy()
            for j, (key, x, y) in enumerate(zip(lu["key"], lu["x_m"], lu["y_m"],
                                                strict=True)):
                if j in used:
                    continue
                dist = float(np.hypot(cxy[:, 0] - x, cxy[:, 1] - y).min()) if len(cxy) \
                    else float("inf")
                rows.append({"t_s": float(t), "label": TAG_ONLY, "person": str(key),
                             "tag": str(key), "x_m": float(x), "y_m": float(y),
                             "state": "static", "radius_m": radius(margins, NOMINAL,
                                                                   "static", st.level),
                             "distance_m": dist,
                             "reason": "tag not matched to any CV detection"})
    return pd.DataFrame(rows, columns=_CLASS_COLUMNS)


_CLASS_COLUMNS = ["t_s", "label", "person", "tag", "x_m", "y_m", "state", "radius_m",
                  "distance_m", "reason"]


def _merge_cameras(lc: Any, merge_m: float) -> Any:
    """Greedy: a detection within ``merge_m`` of a kept one of another camera is dropped."""

    xy = lc[["x_m", "y_m"]].to_numpy()
    cams = lc["cam"].to_numpy()
    keep: list[int] = []
    for i in range(len(lc)):
        if not any(same_person(cams[i], cams[j], float(np.hypot(*(xy[i] - xy[j]))), merge_m)
                   for j in keep):
            keep.append(i)
    return lc.iloc[keep]


def _scenarios(c: Any, lc: Any, t: float, st: MonitorSettings) -> list[str]:
    """Scenario of each latest CV track from its first and latest sample in the speed
    window (:func:`scenario_of`)."""
    w = c[in_window(c["t_s"], t, st.speed_window_s)]
    first = w.groupby("key", observed=True).head(1).set_index("key")
    out = []
    for key, t_l, x, y in zip(lc["key"], lc["t_s"], lc["x_m"], lc["y_m"], strict=True):
        if key in first.index:
            f = first.loc[key]
            out.append(scenario_of(t_l - float(f["t_s"]),
                                   float(np.hypot(x - f["x_m"], y - f["y_m"])), st))
        else:
            out.append("static")
    return out
