"""Scenes of twins: simulated campaigns in any reader format, and MQTT captures.

- :func:`recorded_tracks` is the ground truth a configuration was recorded on (per id);
  :func:`layout_tracks` the ground truth a campaign's layout prescribes (static windows at
  GT points, routes, reference trajectories);
- :func:`simulate_tracks` is the one loop of a twin over ground-truth tracks (a campaign's,
  a track file's people, a drill's stretches); :func:`simulate_people` the twins of several
  configurations over a track file's people (UWB: the tagged ones);
- :func:`simulate_twin_campaign` simulates every twinned configuration on the recorded
  ground truth of an evaluated campaign, or on the layout of another manifest, and writes a
  campaign (``campaign.toml`` plus one file per source, as Pozyx / CV MQTT captures, CSV or
  Parquet) that the readers evaluate like a recorded one (the campaign simulator's twin
  form: :func:`rtls_eval.simulate.simulate_campaign` with ``twins``);
- :func:`capture_lines` turns simulations into MQTT capture lines in time order (Pozyx
  updates, including the failed ones of dropped slots, and CV frames), which
  ``rtls-eval twin publish`` replays in real time.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
import tomli_w

from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.config import TargetConfiguration
from rtls_eval.engine.plan import ConfigurationPlan, make_plan
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import staged_entries
from rtls_eval.io import cv, pozyx
from rtls_eval.io.captures import capture_line, write_capture
from rtls_eval.results import CampaignResult, ConfigurationResult
from rtls_eval.twin.document import TwinSet
from rtls_eval.twin.model import SEGMENT_GAP_S, TwinModel, TwinSimulation

#: Formats :func:`simulate_twin_campaign` writes, with the file suffix.
SCENE_FORMATS: Mapping[str, str] = {"mqtt": "jsonl.gz", "csv": "csv", "parquet": "parquet"}

#: Manifest keys that name files (made absolute in a simulated campaign's manifest).
_FILE_KEYS = {"points", "windows", "route", "path", "calibration", "cameras", "truth"}

#: Pozyx rates field of simulated updates (the update rate of the twin).
_CONFIDENCE = 0.9


def recorded_tracks(c: ConfigurationResult) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(id, t_s, xy_m)`` of the aligned ground truth of each id of a configuration, in
    time order (static: the GT point of each sample)."""
    f = c.errors.frame
    if f is None:
        raise InputError(f"configuration {c.name!r} has no per-sample rows",
                         field="configuration")
    ids = f["id"].astype(str).to_numpy() if "id" in f else np.full(len(f), "twin")
    out = []
    for i in pd.unique(ids):  # loop over ids (few)
        s = ids == i
        t = f["t_s"].to_numpy()[s]
        o = np.argsort(t, kind="stable")
        xy = np.column_stack([f["x_gt_m"].to_numpy()[s][o], f["y_gt_m"].to_numpy()[s][o]])
        ok = np.all(np.isfinite(xy), axis=1)
        out.append((str(i), t[o][ok], xy[ok]))
    return out


#: A track: (id or None for the twin's own, t_s, xy_m, largest gap between rows [s]).
Track = tuple[str | None, np.ndarray, np.ndarray, float]


def layout_tracks(cfg: ConfigurationPlan) -> list[Track]:
    """The ground truth a configuration's layout prescribes: the GT point of each static
    window from its start to its end (one track per window), a route's vertices at their
    passage times, or a reference trajectory per body (id: the source id its ``match``
    maps to the body, else the body's; None: the twin's own)."""
    if cfg.stationary:
        w = cfg.windows
        if w is None or len(w) == 0:
            raise InputError(f"static configuration {cfg.name!r} has no windows",
                             field="windows")
        w = w.sort_values("t_start_s", kind="stable")
        xy = cfg.points.set_index("point").loc[w["point"].astype(str), ["x_m", "y_m"]]
        xy = xy.to_numpy(dtype="float64")
        return [(None, np.array([a, b], dtype="float64"), np.repeat(xy[k:k + 1], 2, axis=0),
                 np.inf) for k, (a, b) in enumerate(zip(w["t_start_s"], w["t_end_s"],
                                                        strict=True))]
    if cfg.route is not None:
        return [(None, np.asarray(cfg.route.t_s, dtype="float64"), cfg.route.xy_m, np.inf)]
    tr = cfg.trajectory
    if tr is None:
        raise InputError(f"mobile configuration {cfg.name!r} has no ground truth",
                         field="route")
    body_of = {v: k for k, v in (cfg.match or {}).items()}
    out: list[Track] = []
    ids = tr["id"].astype(str).to_numpy() if "id" in tr else np.full(len(tr), "")
    for body in pd.unique(ids):  # loop over bodies (few)
        s = ids == body
        o = np.argsort(tr["t_s"].to_numpy()[s], kind="stable")
        out.append((body_of.get(str(body), str(body)) or None,
                    tr["t_s"].to_numpy(dtype="float64")[s][o],
                    tr[["x_m", "y_m"]].to_numpy(dtype="float64")[s][o], SEGMENT_GAP_S))
    return out


def simulate_tracks(twin: TwinModel, tracks: Iterable[Track], rng: np.random.Generator, *,
                    anchor_s: float | None = None) -> list[TwinSimulation]:
    """A twin's simulation of each ground-truth track, in order (the one simulation loop of
    the twin campaign, ``rtls-eval twin simulate | publish`` and the drill).

    Parameters
    ----------
    twin
        The twin.
    tracks
        ``(id, t_s, xy_m, max_gap_s)`` per track: the id reported (None: the twin's own),
        times [s], ground-truth positions [m] and the largest gap between rows [s].
    rng
        Random generator (drawn from in track order).
    anchor_s
        Time of one update slot [s] shared by the tracks (None: each track's first time).
    """
    return [twin.simulate(t, xy, rng, id=tag, anchor_s=anchor_s, max_gap_s=gap)
            for tag, t, xy, gap in tracks]


def simulate_people(twins: TwinSet, names: Sequence[str], people: pd.DataFrame, *,
                    seed: int = 0, max_gap_s: float = SEGMENT_GAP_S
                    ) -> tuple[list[TwinSimulation], list[str]]:
    """Each named twin's simulation of every person of a track file (``t_s, x_m, y_m, id,
    tagged``; :func:`rtls_eval.io.track.read_track`); a UWB twin reports tagged people only.

    Returns
    -------
    (list, list)
        The simulations, and a note per simulation whose positions left the bias field's
        support (extrapolated).
    """
    rng = np.random.default_rng(seed)
    anchor = float(people["t_s"].min())
    sims: list[TwinSimulation] = []
    notes: list[str] = []
    for name in names:  # loop over configurations
        twin = twins[name]
        tracks: list[Track] = [
            (str(who) or None, g["t_s"].to_numpy(), g[["x_m", "y_m"]].to_numpy(), max_gap_s)
            for who, g in people.groupby("id", sort=False)
            if twin.system != "uwb" or bool(g["tagged"].iloc[0])]
        for tag, sim in zip((t[0] for t in tracks),
                            simulate_tracks(twin, tracks, rng, anchor_s=anchor), strict=True):
            sims.append(sim)
            if sim.counts["extrapolated"]:
                notes.append(f"{name}, id {tag or twin.ids[0]}: "
                             f"{sim.counts['extrapolated']:,} of {sim.counts['reported']:,} "
                             "positions are outside the bias field's support (flagged; bias "
                             "clamped to the nearest support value)")
    return sims, notes


def simulate_twin_campaign(twins: TwinSet, layout: CampaignResult | Campaign | str | Path,
                           out_dir: str | Path, *, fmt: str = "mqtt", seed: int = 0,
                           configurations: Sequence[str] | None = None,
                           twin_of: Mapping[str, str] | None = None) -> Path:
    """Write a campaign of the twins' simulations of a ground truth.

    Parameters
    ----------
    twins
        The twins.
    layout
        An evaluated campaign (its *recorded* ground truth: the round trip), or a campaign
        manifest / :class:`~rtls_eval.campaign.Campaign` read as a layout (its windows,
        routes and references; its sources' files need not exist,
        :func:`rtls_eval.campaign.load_campaign` with ``layout=True``).
    out_dir
        Folder to write (outputs are staged: a failure leaves no partial campaign).
    fmt
        "mqtt" (Pozyx / CV captures), "csv" or "parquet" (canonical columns).
    seed
        Seed of the simulation.
    configurations
        Configurations to simulate (default: every static or mobile one with a twin).
    twin_of
        Configuration -> name of the twin that simulates it (default: the same name).

    Returns
    -------
    pathlib.Path
        The manifest written. Layout files (GT points, windows, routes, references) stay
        where the original manifest has them; the new manifest names them by absolute
        path.
    """
    if fmt not in SCENE_FORMATS:
        raise InputError(f"unknown format {fmt!r}; allowed: {', '.join(SCENE_FORMATS)}",
                         field="format")
    which = dict(twin_of or {})
    rng = np.random.default_rng(seed)
    by_source: dict[str, list[TwinSimulation]] = {}
    gts: dict[str, list[Track]]
    if isinstance(layout, CampaignResult):
        camp = layout.campaign
        gts = {c.name: [(i, t, xy, SEGMENT_GAP_S) for i, t, xy in recorded_tracks(c)]
               for c in layout.configurations
               if isinstance(c.configuration, TargetConfiguration)
               and c.errors.rows is not None}
    else:
        camp = layout if isinstance(layout, Campaign) else load_campaign(layout, layout=True)
        gts = {c.name: layout_tracks(c) for c in make_plan(camp).configurations
               if c.one_target}
    names = list(configurations) if configurations is not None else [
        n for n in gts if which.get(n, n) in twins.twins]
    source = {s.name: s.source for s in camp.configurations
              if isinstance(s, TargetConfiguration)}
    for name in names:  # loop over configurations
        if name not in gts:
            raise InputError(f"{name!r} is not a static or mobile configuration of the "
                             "campaign", field="configuration")
        by_source.setdefault(source[name], []).extend(
            simulate_tracks(twins[which.get(name, name)], gts[name], rng))
    raw = camp.raw
    base = camp.path.parent
    ext = SCENE_FORMATS[fmt]
    final = Path(out_dir)
    with staged_entries(final, last="campaign.toml") as tmp:
        sources: dict[str, Any] = {}
        for src, sims in by_source.items():
            system = camp.sources[src].system
            fname = f"{src}.{ext}"
            if fmt == "mqtt":
                write_capture(tmp / fname, capture_lines(sims))
                sources[src] = {"system": system,
                                "format": "pozyx-mqtt" if system == "uwb" else "cv-mqtt",
                                "path": fname}
            else:
                df = pd.concat([s.positions for s in sims], ignore_index=True)
                df = df.sort_values("t_s", kind="stable").drop(columns=["system"])
                if fmt == "csv":
                    df.to_csv(tmp / fname, index=False)
                else:
                    df.to_parquet(tmp / fname, index=False)
                cols = {c: c for c in df.columns}
                sources[src] = {"system": system, "format": fmt, "path": fname,
                                "columns": cols}
            old = raw.get("sources", {}).get(src, {})
            chosen = old.get("tags", old.get("ids"))
            if chosen is not None:  # the same tag choice, under the format's key
                sources[src]["tags" if fmt == "mqtt" else "ids"] = chosen
        kept = set(names)
        doc: dict[str, Any] = {
            "campaign": {**raw.get("campaign", {}),
                         "name": f"{camp.name} (twin simulation, seed {seed})"},
            "ground_truth": _absolute(raw.get("ground_truth", {}), base),
            "sources": sources}
        if "cameras" in raw:
            doc["cameras"] = _absolute(raw["cameras"], base)
        for table in ("static", "mobile"):
            rows = [_absolute(s, base) for s in raw.get(table, []) if s.get("name") in kept]
            if rows:
                doc[table] = rows
        deltas = [d for d in raw.get("delta", []) if d.get("a") in kept and d.get("b") in kept]
        if deltas:
            doc["delta"] = deltas
            kept |= {d["name"] for d in deltas}
        safety = raw.get("safety")
        if isinstance(safety, Mapping) and all(v in kept for v in safety.values()
                                               if isinstance(v, str)):
            doc["safety"] = dict(safety)
        if "fit" in raw:
            doc["fit"] = raw["fit"]
        (tmp / "campaign.toml").write_text(
            "# A twin simulation of the ground truth of " + repr(camp.name)
            + " (rtls-eval twin)\n" + tomli_w.dumps(doc))
    return final / "campaign.toml"


def _absolute(table: Any, base: Path) -> Any:
    """``table`` with its file names made absolute against ``base``."""
    if isinstance(table, Mapping):
        out = {}
        for k, v in table.items():
            if k in _FILE_KEYS and isinstance(v, str) and (base / v).is_file():
                out[k] = str((base / v).resolve())
            else:
                out[k] = _absolute(v, base)
        return out
    if isinstance(table, list):
        return [_absolute(v, base) for v in table]
    return table


def capture_lines(sims: Iterable[TwinSimulation]) -> Iterator[bytes]:
    """MQTT capture lines (rtls-eval JSONL) of simulations, merged in time order: one
    Pozyx update per UWB position (and a failed update per dropped slot), and one CV frame
    per camera and frame time holding every simulated person it sees. Receive times equal
    the positions' times."""
    sims = list(sims)
    cv_rows = [s.positions for s in sims if len(s.positions)
               and str(s.positions["system"].iloc[0]) == "cv"]
    streams = [_pozyx(s) for s in sims if not (len(s.positions)
                                               and str(s.positions["system"].iloc[0]) == "cv")]
    if cv_rows:
        streams.append(_frames(pd.concat(cv_rows, ignore_index=True)))
    for _, line in heapq.merge(*streams, key=lambda m: m[0]):
        yield line


def cv_frames(p: pd.DataFrame) -> Iterator[tuple[float, str, list[tuple[str, float, float]]]]:
    """``(t [s], camera, [(id, x [m], y [m])])`` of each camera frame of CV positions (the
    rows at one time and camera), in time order."""
    t = np.round(p["t_s"].to_numpy(dtype="float64"), 6)
    cams = p["camera"].astype(str).to_numpy()
    order = np.lexsort((cams, t))
    t, cams = t[order], cams[order]
    ids = p["id"].astype(str).to_numpy()[order]
    xs, ys = p["x_m"].to_numpy()[order], p["y_m"].to_numpy()[order]
    new = np.flatnonzero(np.r_[True, (t[1:] != t[:-1]) | (cams[1:] != cams[:-1])])
    for a, b in zip(new, np.r_[new[1:], len(t)], strict=True):  # one per frame
        yield float(t[a]), str(cams[a]), [(str(ids[k]), float(xs[k]), float(ys[k]))
                                          for k in range(a, b)]


def _frames(p: pd.DataFrame) -> Iterator[tuple[float, bytes]]:
    for t, cam, dets in cv_frames(p):  # one message per frame
        frame = cv.encode_frame(t, cam, [(i, x, y, _CONFIDENCE) for i, x, y in dets])
        yield t, capture_line(t, cv.topic_of(cam), 1, False, orjson.dumps(frame))[0]


def _pozyx(sim: TwinSimulation) -> Iterator[tuple[float, bytes]]:
    p = sim.positions
    t = p["t_s"].to_numpy(dtype="float64")
    n_ok, n_drop = len(t), sim.dropped_t_s.size
    if n_ok + n_drop == 0:
        return
    tag = str(p["id"].iloc[0]) if n_ok else "twin"
    z = p["z_m"].to_numpy(dtype="float64")
    xyz = np.column_stack([p["x_m"].to_numpy(), p["y_m"].to_numpy(),
                           np.where(np.isfinite(z), z, 0.0)])
    mm = np.rint(xyz * 1000.0).astype(np.int64)
    times = np.r_[t, sim.dropped_t_s]
    row = np.r_[np.arange(n_ok), np.full(n_drop, -1)]
    order = np.argsort(times, kind="stable")
    dts = np.diff(times[order])
    rate = float(1.0 / np.median(dts[dts > 0])) if (dts > 0).any() else 0.0
    rates = {"update": round(rate, 3), "success": round(rate * n_ok / (n_ok + n_drop), 3)}
    for k in order:  # one update per slot
        tk = round(float(times[k]), 6)
        j = row[k]
        coords = (int(mm[j, 0]), int(mm[j, 1]), int(mm[j, 2])) if j >= 0 else None
        upd = pozyx.encode_update(tag, round(float(times[k]), 3), coords, latency_ms=0.0,
                                  rates=rates)
        yield tk, capture_line(tk, pozyx.POZYX_TOPICS[0], 1, False, orjson.dumps([upd]))[0]
