"""The evaluation plan, written once for every engine: manifest -> what to compute.

:func:`make_plan` reads the ground truth (points, static windows, routes, reference
trajectories), pairs each typed configuration (:mod:`rtls_eval.config`) with it, routes
each CV–UWB delta (static or mobile), and fixes the site extent. This module holds the
plan's data only; the steps every engine, the registration and the per-camera evaluation
apply to it are :mod:`rtls_eval.engine.steps`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from rtls_eval.align import Route
from rtls_eval.camera import FUSION_GATE_M
from rtls_eval.campaign import Campaign
from rtls_eval.config import (
    DeltaConfiguration,
    DetectionConfiguration,
    MobileConfiguration,
    ReferenceSpec,
    SourceConfiguration,
    StaticConfiguration,
    TargetConfiguration,
)
from rtls_eval.engine.registration import FrameTransform
from rtls_eval.exceptions import InputError, quote
from rtls_eval.io.groundtruth import (
    check_points_known,
    read_points,
    read_route,
    read_trajectory,
    read_windows,
)
from rtls_eval.schema import CV_FRAME_PERIOD_S, time_factor

#: Smallest site extent assumed for the unit sanity check [m].
MIN_SITE_EXTENT_M = 10.0


@dataclass(frozen=True)
class SourcePlan:
    """How to prepare one source's positions.

    Attributes
    ----------
    name, system
        Manifest name and system ("uwb", "cv", ...).
    ids
        Tag / track ids to keep (None: all).
    offset_s
        Clock offset added to ``t_s`` [s].
    calibration
        Camera calibration to fuse at read time, or None.
    frame_s
        CV frame period [s] (fusion groups detections by frame).
    fusion_gate_m
        Largest distance between two cameras' detections of one person [m].
    """

    name: str
    system: str
    ids: tuple[str, ...] | None = None
    offset_s: float = 0.0
    calibration: Path | None = None
    frame_s: float = CV_FRAME_PERIOD_S
    fusion_gate_m: float = FUSION_GATE_M


@dataclass(frozen=True)
class ConfigurationPlan:
    """One static, mobile or detection configuration with its ground truth read.

    Attributes
    ----------
    configuration
        The typed configuration of the manifest (:mod:`rtls_eval.config`); the plan's
        ``name``, ``label``, ``source``, ``window``, ``ids``, ... are its fields.
    system
        The system of its source ("uwb", "cv", ...).
    points
        GT points.
    windows
        Static windows (``point, t_start_s, t_end_s``), static only.
    route, trajectory
        Mobile ground truth: a route, or a reference trajectory; a detection
        configuration's people per frame are its ``trajectory``.
    frame
        The transform applied to the source's positions before alignment (estimated by
        :func:`rtls_eval.engine.evaluate.register`), or None.
    """

    configuration: SourceConfiguration
    system: str
    points: pd.DataFrame = field(repr=False)
    windows: pd.DataFrame | None = field(default=None, repr=False)
    route: Route | None = field(default=None, repr=False)
    trajectory: pd.DataFrame | None = field(default=None, repr=False)
    frame: FrameTransform | None = None

    @property
    def name(self) -> str:
        """The configuration's name."""
        return self.configuration.name

    @property
    def label(self) -> str:
        """The configuration's table heading."""
        return self.configuration.label

    @property
    def source(self) -> str:
        """The source it reads."""
        return self.configuration.source

    @property
    def window(self) -> tuple[float, float] | None:
        """Evaluation window ``(t0, t1)`` [s], or None."""
        return self.configuration.window

    @property
    def ids(self) -> tuple[str, ...] | None:
        """The ids of the source this configuration evaluates (None: all)."""
        return self.configuration.ids

    @property
    def min_error_m(self) -> float | None:
        """The floor of the engines' sufficient statistics [m], or None."""
        return self.configuration.min_error_m

    @property
    def stationary(self) -> bool:
        """Whether the person stands on GT points during windows (static)."""
        return self.configuration.stationary

    @property
    def one_target(self) -> bool:
        """Whether one target is compared with its ground truth (static, mobile), as
        opposed to unlabelled detections against the people of each frame."""
        return isinstance(self.configuration, TargetConfiguration)

    @property
    def pool_ids(self) -> bool:
        """Whether ids seen at the same time may be pooled against the one ground truth
        (always for detections: they are matched per frame)."""
        c = self.configuration
        return c.pool_ids if isinstance(c, TargetConfiguration) else True

    @property
    def match(self) -> Mapping[str, str] | None:
        """Source id -> ground-truth id, or None (bodies joined by a list in the manifest
        are one id here: :func:`join_bodies`)."""
        c = self.configuration
        if not isinstance(c, TargetConfiguration) or c.match is None:
            return None
        joined = {k: v for k, v in c.match.items() if isinstance(v, str)}
        assert len(joined) == len(c.match), "join_bodies resolves every list"
        return joined

    @property
    def align(self) -> str:
        """The frame registration asked for ("none", "se2", "sim2")."""
        c = self.configuration
        return c.align if isinstance(c, TargetConfiguration) else "none"

    @property
    def axes(self) -> str:
        """The system's axis order ("xy", "yx")."""
        c = self.configuration
        return c.axes if isinstance(c, TargetConfiguration) else "xy"

    @property
    def max_gap_s(self) -> float:
        """Largest reference gap bridged by interpolation [s] (mobile; 0 otherwise)."""
        c = self.configuration
        return c.max_gap_s if isinstance(c, MobileConfiguration) else 0.0

    @property
    def gate_m(self) -> float:
        """The association gate of a detection configuration [m] (0 otherwise)."""
        c = self.configuration
        return c.gate if isinstance(c, DetectionConfiguration) else 0.0

    @property
    def gates_m(self) -> tuple[float, ...]:
        """Every gate of a detection configuration [m], the first driving the errors."""
        c = self.configuration
        return c.gate_m if isinstance(c, DetectionConfiguration) else ()

    @property
    def truth(self) -> pd.DataFrame | None:
        """The ground truth as a table: the static windows, or the reference trajectory
        (None for a route)."""
        return self.windows if self.stationary else self.trajectory


@dataclass(frozen=True)
class DeltaPlan:
    """A CV–UWB delta between configurations ``a`` (CV) and ``b`` (UWB).

    Attributes
    ----------
    configuration
        The typed ``[[delta]]`` configuration (``a``, ``b``, ``a_id``, ``b_id``,
        ``max_gap_s``, ``align`` are its fields).
    scenario
        "static" (distance of per-point mean positions) or "mobile" (a interpolated at
        each sample of b, never across a gap of a longer than ``max_gap_s`` [s]).
    frame
        The transform of a's positions into b's frame (``align``), or None.
    """

    configuration: DeltaConfiguration
    scenario: str
    frame: FrameTransform | None = None

    @property
    def name(self) -> str:
        """The delta's name."""
        return self.configuration.name

    @property
    def label(self) -> str:
        """The delta's table heading."""
        return self.configuration.label

    @property
    def a(self) -> str:
        """The CV configuration."""
        return self.configuration.a

    @property
    def b(self) -> str:
        """The UWB configuration."""
        return self.configuration.b

    @property
    def a_id(self) -> str | None:
        """The one id of a to use, or None."""
        return self.configuration.a_id

    @property
    def b_id(self) -> str | None:
        """The one id of b to use, or None."""
        return self.configuration.b_id

    @property
    def max_gap_s(self) -> float:
        """Largest gap of a bridged by interpolation [s]."""
        return self.configuration.max_gap_s

    @property
    def min_error_m(self) -> float | None:
        """The floor of the engines' sufficient statistics [m], or None."""
        return self.configuration.min_error_m

    @property
    def align(self) -> str:
        """Register a's frame onto b's ("none", "se2", "sim2")."""
        return self.configuration.align

    def a_side(self, a: pd.DataFrame) -> pd.DataFrame:
        """The samples of a in b's frame (``align`` on the delta; unchanged without)."""
        if self.frame is None or a.empty:
            return a
        x, y = self.frame.apply(a["x_m"].to_numpy(dtype="float64"),
                                a["y_m"].to_numpy(dtype="float64"))
        return a.assign(x_m=x, y_m=y)


@dataclass(frozen=True)
class Plan:
    """Everything an engine needs to evaluate a campaign.

    Attributes
    ----------
    campaign
        The manifest.
    points
        GT points.
    extent_m
        Site extent [m]: a median error above it suggests a wrong length unit.
    sources
        Per source, how to prepare its positions.
    configurations, deltas
        What to evaluate.
    """

    campaign: Campaign
    points: pd.DataFrame = field(repr=False)
    extent_m: float
    sources: Mapping[str, SourcePlan]
    configurations: tuple[ConfigurationPlan, ...]
    deltas: tuple[DeltaPlan, ...]

    @property
    def order(self) -> tuple[str, ...]:
        """Configuration names in manifest order (results and tables follow it)."""
        return tuple(self.campaign.configuration_names)


def site_extent(campaign: Campaign, points: pd.DataFrame) -> float:
    """The manifest's ``site_extent_m``, or the diagonal of the GT points (at least
    :data:`MIN_SITE_EXTENT_M`) [m]."""
    if campaign.site_extent_m is not None:
        return campaign.site_extent_m
    span = float(np.hypot(np.ptp(points["x_m"]), np.ptp(points["y_m"])))
    return max(span, MIN_SITE_EXTENT_M)


def route_of(mo: MobileConfiguration, points: pd.DataFrame) -> Route:
    """The GT route of a mobile configuration (file of passage times or constant speed)."""
    r = mo.route
    if r is None:
        raise InputError(f"configuration {quote(mo.name)} has no route", field=f"{mo.name}.route")
    if r.path is not None:
        return read_route(r.path, points, time_unit=r.time_unit, t_start_s=r.t_start_s,
                          t_end_s=r.t_end_s)
    if r.points is None or r.t_start_s is None or r.t_end_s is None:
        raise InputError(f"configuration {quote(mo.name)}: a constant-speed route needs points, "
                         "t_start_s and t_end_s", field=f"{mo.name}.route")
    check_points_known(list(r.points), points, path="manifest", field=f"{mo.name}.route.points")
    f = time_factor(r.time_unit)
    return Route.constant_speed(r.points, points, r.t_start_s * f, r.t_end_s * f)


def axes_only(axes: str) -> FrameTransform | None:
    """The identity transform with the axes swapped (``axes = "yx"``), or None."""
    if axes == "xy":
        return None
    return FrameTransform(kind="none", rotation_deg=0.0, translation_m=(0.0, 0.0), scale=1.0,
                          rms_residual_m=math.nan, axes=axes)


def campaign_points(camp: Campaign) -> pd.DataFrame:
    """The GT points of a campaign (``point, x_m, y_m``; none when it has no
    ``[ground_truth]``: every configuration then has a reference of its own)."""
    if camp.points_path is None:
        return pd.DataFrame({"point": pd.Series([], dtype=object), "x_m": np.empty(0),
                             "y_m": np.empty(0)})
    return read_points(camp.points_path, columns=camp.points_columns,
                       length_unit=camp.points_length_unit, origin_m=camp.points_origin_m,
                       options=camp.points_options)


def campaign_anchors(campaign: Campaign, sources: Iterable[str] | None = None
                     ) -> pd.DataFrame | None:
    """The anchors of a campaign's range or TDoA sources (their ``anchors`` files; of
    ``sources`` only, when given): ``anchor, x_m, y_m, z_m``, an anchor named in two files
    once; None when no source has any."""
    from rtls_eval.io.ranges import read_anchors

    files = []
    for name in campaign.sources if sources is None else sources:
        spec = campaign.sources.get(name)
        path = spec.options.get("anchors") if spec is not None else None
        if path and path not in files:
            files.append(path)
    if not files:
        return None
    frames = [read_anchors(f) for f in files]
    return pd.concat(frames, ignore_index=True).drop_duplicates("anchor")


def read_reference(r: ReferenceSpec, *, min_positions: int = 2,
                   several_per_time: bool = False) -> pd.DataFrame:
    """The trajectory of a manifest ``reference`` (or detection ``truth``) table
    (``several_per_time``: see :func:`rtls_eval.io.groundtruth.read_trajectory`)."""
    return read_trajectory(r.path, columns=r.columns, time_unit=r.time_unit,
                           length_unit=r.length_unit, offset_s=r.offset_s,
                           min_positions=min_positions, format=r.format, options=r.options,
                           bag=r.bag, origin_m=r.origin_m, several_per_time=several_per_time)


def join_bodies(name: str, match: Mapping[str, str | tuple[str, ...]] | None,
                truth: pd.DataFrame | None, path: Path, what: str
                ) -> tuple[Mapping[str, str] | None, pd.DataFrame | None]:
    """Resolve a ``match`` whose values list several ground-truth ids (a camera track that
    restarted under a new id): their rows become one body named ``"A+B"`` in the
    ground truth, and the match maps to it.

    Raises
    ------
    InputError
        A listed id the ground truth lacks, or two listed bodies that overlap in time
        (naming both and their spans).
    """
    if match is None or not any(isinstance(v, tuple) for v in match.values()):
        return (None if match is None else {k: str(v) for k, v in match.items()}), truth
    check_match(name, match, truth, path, what)
    assert truth is not None
    ids = truth["id"].astype(str).to_numpy(dtype=object)
    start = truth["t_start_s" if "t_start_s" in truth.columns else "t_s"].to_numpy()
    end = truth["t_end_s" if "t_end_s" in truth.columns else "t_s"].to_numpy()
    resolved: dict[str, str] = {}
    for k, v in match.items():
        if not isinstance(v, tuple):
            resolved[k] = v
            continue
        spans = sorted((float(start[ids == b].min()), float(end[ids == b].max()), b)
                       for b in v)
        for (_, e0, b0), (s1, _, b1) in itertools.pairwise(spans):
            if s1 < e0:
                raise InputError(
                    f"configuration {quote(name)}: match joins {what} bodies {b0!r} and "
                    f"{b1!r} of {k!r}, but they overlap in time ({b0!r} until {e0:.3f} s, "
                    f"{b1!r} from {s1:.3f} s): one person cannot be two bodies at once",
                    path=path, field=f"{name}.match.{k}")
        joined = "+".join(b for _, _, b in spans)
        ids = np.where(np.isin(ids, list(v)), joined, ids)
        resolved[k] = joined
    out = truth.assign(id=pd.Categorical(ids))
    sort = ["id", "t_start_s" if "t_start_s" in truth.columns else "t_s"]
    if "t_start_s" in truth.columns:  # windows: in time order
        sort = ["t_start_s"]
    return resolved, out.sort_values(sort, kind="stable").reset_index(drop=True)


def lever_arm_bodies(name: str, arms: Mapping[str, tuple[float, ...]],
                     match: Mapping[str, str] | None, traj: pd.DataFrame, path: Path
                     ) -> tuple[Mapping[str, str], pd.DataFrame]:
    """Each tag of ``arms`` (``lever_arm_m``: tag -> [dx, dy(, dz)] in the body frame, m)
    gets a reference body of its own, ``"TAG@BODY"``: the point of the body where the tag
    sits, p + R d, with R the body's heading (``yaw_rad``) or orientation (quaternion
    ``qx, qy, qz, qw``) at each reference time. The match maps the tag to it.

    Raises
    ------
    InputError
        A reference without a heading or orientation, or a tag whose body it lacks.
    """
    has_yaw = "yaw_rad" in traj.columns
    has_q = {"qx", "qy", "qz", "qw"} <= set(traj.columns) or "r11" in traj.columns
    if not (has_yaw or has_q):
        raise InputError(f"configuration {quote(name)}: lever_arm_m needs the body's heading "
                         "in the reference: map yaw_rad, or qx, qy, qz, qw, in its columns "
                         "(a TUM file carries the quaternion)", path=path,
                         field=f"{name}.reference.lever_arm_m")
    resolved = dict(match or {})
    named = "id" in traj.columns
    parts = [traj] if named else [traj.assign(id="reference")]
    for tag, d in arms.items():
        body = resolved.get(tag, tag) if named else None
        rows = traj[np.asarray(traj["id"].astype(str) == body)] if named else traj
        if named and rows.empty:
            held = ", ".join(map(repr, sorted(map(str, traj["id"].cat.categories))))
            raise InputError(f"configuration {quote(name)}: lever_arm_m names tag {tag!r}, "
                             f"whose reference body {body!r} is not in the reference (it "
                             f"holds {held})", path=path,
                             field=f"{name}.reference.lever_arm_m.{tag}")
        off = body_offsets(rows, d)
        moved = rows.assign(x_m=rows["x_m"].to_numpy() + off[:, 0],
                            y_m=rows["y_m"].to_numpy() + off[:, 1],
                            z_m=rows["z_m"].to_numpy() + off[:, 2],
                            id=f"{tag}@{body or 'reference'}")
        parts.append(moved)
        resolved[tag] = f"{tag}@{body or 'reference'}"
    out = pd.concat(parts, ignore_index=True)
    out["id"] = pd.Categorical(out["id"].astype(str))
    return resolved, out.sort_values(["id", "t_s"], kind="stable").reset_index(drop=True)


def body_offsets(rows: pd.DataFrame, d: tuple[float, ...]) -> np.ndarray:
    """The lever arm ``d`` ([dx, dy(, dz)], body frame, m) in the site frame at each row:
    rotated by ``yaw_rad`` about z, by the unit quaternion ``qx, qy, qz, qw``, or by the
    rotation matrix ``r11 ... r33``."""
    dx, dy, dz = (*d, 0.0)[:3]
    if "yaw_rad" in rows.columns:
        yaw = rows["yaw_rad"].to_numpy()
        c, s = np.cos(yaw), np.sin(yaw)
        return np.c_[c * dx - s * dy, s * dx + c * dy, np.full(yaw.size, dz)]
    if "r11" in rows.columns:  # a rotation matrix (KITTI), row by row
        rot = rows[[f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]].to_numpy(
            dtype="float64").reshape(-1, 3, 3)
        return rot @ np.array([dx, dy, dz])
    q = rows[["qx", "qy", "qz", "qw"]].to_numpy(dtype="float64")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    rot = np.stack([
        np.c_[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        np.c_[2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        np.c_[2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]], axis=1)
    return rot @ np.array([dx, dy, dz])


def check_match(name: str, match: Mapping[str, str | tuple[str, ...]] | None,
                truth: pd.DataFrame | None, path: Path, what: str) -> None:
    """Check a configuration's ``match`` (source id -> ground-truth id) against its ground
    truth (``what``: "reference" or "windows").

    Raises
    ------
    InputError
        A match without an id column in the ground truth, or naming an id it lacks.
    """
    if match is None:
        return
    if truth is None or "id" not in truth.columns:
        how = ("a reference with an id column (columns = { id = ... })" if what == "reference"
               else "a windows file with an id column")
        raise InputError(f"configuration {quote(name)}: match needs {how}", path=path,
                         field=f"{name}.match")
    held = set(map(str, truth["id"].cat.categories))
    named = {b for v in match.values() for b in ((v,) if isinstance(v, str) else v)}
    missing = sorted(named - held)
    if missing:
        raise InputError(f"configuration {quote(name)}: match names {what} id(s) "
                         f"{', '.join(map(repr, missing))} the {what} file does not hold (it "
                         f"holds {', '.join(map(repr, sorted(held)))})", path=path,
                         field=f"{name}.match")


def source_plan(camp: Campaign, name: str) -> SourcePlan:
    """How to prepare the source ``name`` of a campaign (its ids, offset, calibration)."""
    s = camp.sources[name]
    frame_s = camp.cameras.frame_s if camp.cameras is not None else CV_FRAME_PERIOD_S
    return SourcePlan(name=name, system=s.system, ids=s.ids, offset_s=s.offset_s,
                      calibration=s.cameras, frame_s=frame_s,
                      fusion_gate_m=s.fusion_gate_m)


def make_plan(camp: Campaign) -> Plan:
    """Read a campaign's ground truth and resolve what to compute.

    Raises
    ------
    InputError
        Bad ground-truth files, or a delta that pairs a static and a mobile configuration.
    """
    points = campaign_points(camp)
    sources = {n: source_plan(camp, n) for n in camp.sources}
    cfgs = [configuration_plan(camp, cfg, points)
            for cfg in (*camp.static, *camp.mobile, *camp.detection)]
    by_name = {c.name: c for c in cfgs}
    deltas = []
    for de in camp.delta:
        if de.a == de.b:
            raise InputError(f"delta {quote(de.name)} compares {quote(de.a)} with itself; a and "
                             "b name the CV and the UWB configuration", path=camp.path,
                             field=f"{de.name}.b")
        a, b = by_name[de.a].configuration, by_name[de.b].configuration
        if type(a) is not type(b):
            raise InputError(f"delta {quote(de.name)} pairs a {a.kind} and a {b.kind} "
                             "configuration; both must be static or both mobile",
                             path=camp.path, field=f"{de.name}.b")
        deltas.append(DeltaPlan(configuration=de, scenario=a.kind))
    return Plan(campaign=camp, points=points, extent_m=site_extent(camp, points),
                sources=sources, configurations=tuple(cfgs), deltas=tuple(deltas))


def configuration_plan(camp: Campaign, cfg: SourceConfiguration, points: pd.DataFrame
                       ) -> ConfigurationPlan:
    """A configuration with its ground truth read (windows, route, reference, truth).

    Raises
    ------
    InputError
        Bad ground-truth files; a ``match`` naming ids the ground truth lacks.
    """
    system = camp.sources[cfg.source].system
    if isinstance(cfg, StaticConfiguration):
        windows = read_windows(cfg.windows, points, time_unit=cfg.time_unit)
        check_match(cfg.name, cfg.match, windows, camp.path, "windows")
        match, joined = join_bodies(cfg.name, cfg.match, windows, camp.path, "windows")
        assert joined is not None
        return ConfigurationPlan(configuration=replace(cfg, match=match), system=system,
                                 points=points, windows=joined, frame=axes_only(cfg.axes))
    if isinstance(cfg, MobileConfiguration):
        traj = read_reference(cfg.reference) if cfg.reference is not None else None
        check_match(cfg.name, cfg.match, traj, camp.path, "reference")
        match, traj = join_bodies(cfg.name, cfg.match, traj, camp.path, "reference")
        if cfg.reference is not None and cfg.reference.lever_arm_m:
            assert traj is not None
            match, traj = lever_arm_bodies(cfg.name, cfg.reference.lever_arm_m, match, traj,
                                           camp.path)
        return ConfigurationPlan(
            configuration=replace(cfg, match=match), system=system, points=points,
            route=route_of(cfg, points) if cfg.route is not None else None,
            trajectory=traj, frame=axes_only(cfg.axes))
    if isinstance(cfg, DetectionConfiguration):
        truth = read_reference(cfg.truth, min_positions=1, several_per_time=True)
        if cfg.window is not None:
            truth = truth[(truth["t_s"] >= cfg.window[0]) & (truth["t_s"] < cfg.window[1])]
        return ConfigurationPlan(configuration=cfg, system=system, points=points,
                                 trajectory=truth)
    raise TypeError(f"not a source configuration: {type(cfg).__name__}")
