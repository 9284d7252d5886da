"""The evaluation plan, written once for every engine: manifest -> what to compute.

:func:`make_plan` reads the ground truth (points, static windows, routes, reference
trajectories), resolves the configurations, routes each CV–UWB delta (static or mobile),
and fixes the site extent. An engine then reduces the plan (:mod:`rtls_eval.engine.memory`,
:mod:`rtls_eval.engine.dask`); both apply the same per-chunk steps defined here:
:func:`prepare_source` (clock offset, camera fusion) and :func:`align_configuration`
(id filter, evaluation window, alignment, errors).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from rtls_eval.align import (
    Route,
    align_route,
    align_static,
    align_trajectory,
    apply_window,
    filter_ids,
    nearest_point,
)
from rtls_eval.camera import FUSION_GATE_M, Calibration, fuse
from rtls_eval.campaign import Campaign, MobileSpec, ReferenceSpec
from rtls_eval.detection import DetectionCounts, evaluate_detections
from rtls_eval.engine.registration import FrameTransform
from rtls_eval.exceptions import AlignmentError, InputError, InputWarning, quote
from rtls_eval.io.groundtruth import (
    check_points_known,
    read_points,
    read_route,
    read_trajectory,
    read_windows,
)
from rtls_eval.io.tabular import labels
from rtls_eval.metrics import SummaryStats, add_errors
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
    """One static or mobile configuration, its ground truth read.

    Attributes
    ----------
    name, label, kind, system, source
        As in the manifest; ``kind`` is "static" or "mobile".
    window
        Evaluation window ``(t0, t1)`` [s], or None.
    min_error_m
        Floor of the Gamma fit [m], or None.
    points
        GT points.
    windows
        Static windows (``point, t_start_s, t_end_s``), static only.
    route, trajectory, max_gap_s
        Mobile ground truth: a route, or a reference trajectory with its largest gap [s].
    ids, pool_ids
        The ids of the source this configuration evaluates (None: all), and whether ids
        seen at the same time may be pooled against the one ground truth.
    match
        Source id -> reference body, for a reference with an ``id`` column (default: the
        same names).
    gate_m
        Detection configurations (kind "detection", ``trajectory`` = the people per frame):
        the association gate [m].
    align, axes
        Frame registration asked for (``"none"``, ``"se2"``, ``"sim2"``) and the system's
        axis order.
    frame
        The transform applied to the source's positions before alignment (estimated by
        :func:`rtls_eval.engine.evaluate.register`), or None.
    """

    name: str
    label: str
    kind: str
    system: str
    source: str
    points: pd.DataFrame = field(repr=False)
    window: tuple[float, float] | None = None
    min_error_m: float | None = None
    windows: pd.DataFrame | None = field(default=None, repr=False)
    route: Route | None = field(default=None, repr=False)
    trajectory: pd.DataFrame | None = field(default=None, repr=False)
    max_gap_s: float = 0.0
    ids: tuple[str, ...] | None = None
    pool_ids: bool = False
    match: Mapping[str, str] | None = None
    gate_m: float = 0.0
    align: str = "none"
    axes: str = "xy"
    frame: FrameTransform | None = None


@dataclass(frozen=True)
class DeltaPlan:
    """A CV–UWB delta between configurations ``a`` (CV) and ``b`` (UWB).

    Attributes
    ----------
    scenario
        "static" (distance of per-point mean positions) or "mobile" (a interpolated at
        each sample of b, never across a gap of a longer than ``max_gap_s`` [s]).
    a_id, b_id
        The one id of a and b to use (None: the configuration's only person).
    """

    name: str
    label: str
    a: str
    b: str
    scenario: str
    max_gap_s: float = 0.0
    a_id: str | None = None
    b_id: str | None = None
    min_error_m: float | None = None
    align: str = "none"
    frame: FrameTransform | None = None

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


def route_of(mo: MobileSpec, points: pd.DataFrame) -> Route:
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
                       length_unit=camp.points_length_unit)


def read_reference(r: ReferenceSpec, *, min_positions: int = 2) -> pd.DataFrame:
    """The trajectory of a manifest ``reference`` (or detection ``truth``) table."""
    return read_trajectory(r.path, columns=r.columns, time_unit=r.time_unit,
                           length_unit=r.length_unit, offset_s=r.offset_s,
                           min_positions=min_positions, format=r.format, options=r.options,
                           bag=r.bag)


def check_match(name: str, match: Mapping[str, str] | None, truth: pd.DataFrame | None,
                path: Path, what: str) -> None:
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
    missing = sorted(set(match.values()) - held)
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
    cfgs: list[ConfigurationPlan] = []
    for st in camp.static:
        windows = read_windows(st.windows, points, time_unit=st.time_unit)
        check_match(st.name, st.match, windows, camp.path, "windows")
        cfgs.append(ConfigurationPlan(
            name=st.name, label=st.label, kind="static", system=camp.sources[st.source].system,
            source=st.source, points=points, window=st.window, min_error_m=st.min_error_m,
            windows=windows, ids=st.ids, pool_ids=st.pool_ids, match=st.match,
            align=st.align, axes=st.axes, frame=axes_only(st.axes)))
    for mo in camp.mobile:
        traj = None
        if mo.reference is not None:
            traj = read_reference(mo.reference)
        cfgs.append(ConfigurationPlan(
            name=mo.name, label=mo.label, kind="mobile", system=camp.sources[mo.source].system,
            source=mo.source, points=points, window=mo.window, min_error_m=mo.min_error_m,
            route=route_of(mo, points) if mo.route is not None else None, trajectory=traj,
            max_gap_s=mo.max_gap_s, ids=mo.ids, pool_ids=mo.pool_ids, match=mo.match,
            align=mo.align, axes=mo.axes, frame=axes_only(mo.axes)))
        check_match(mo.name, mo.match, traj, camp.path, "reference")
    for dt in camp.detection:
        truth = read_reference(dt.truth, min_positions=1)
        if dt.window is not None:
            truth = truth[(truth["t_s"] >= dt.window[0]) & (truth["t_s"] < dt.window[1])]
        cfgs.append(ConfigurationPlan(
            name=dt.name, label=dt.label, kind="detection",
            system=camp.sources[dt.source].system, source=dt.source, points=points,
            window=dt.window, min_error_m=dt.min_error_m, trajectory=truth, ids=dt.ids,
            pool_ids=True, gate_m=dt.gate_m))
    kinds = {c.name: c.kind for c in cfgs}
    deltas = []
    for de in camp.delta:
        if de.a == de.b:
            raise InputError(f"delta {quote(de.name)} compares {quote(de.a)} with itself; a and "
                             "b name the CV and the UWB configuration", path=camp.path,
                             field=f"{de.name}.b")
        ka, kb = kinds[de.a], kinds[de.b]
        if ka != kb:
            raise InputError(f"delta {quote(de.name)} pairs a {ka} and a {kb} configuration; both "
                             "must be static or both mobile", path=camp.path,
                             field=f"{de.name}.b")
        deltas.append(DeltaPlan(name=de.name, label=de.label, a=de.a, b=de.b, scenario=ka,
                                max_gap_s=de.max_gap_s, a_id=de.a_id, b_id=de.b_id,
                                min_error_m=de.min_error_m, align=de.align))
    return Plan(campaign=camp, points=points, extent_m=site_extent(camp, points),
                sources=sources, configurations=tuple(cfgs), deltas=tuple(deltas))


def as_categories(df: pd.DataFrame) -> pd.DataFrame:
    """Label columns (system, id, camera) as pandas categories (codes, not strings)."""
    for c in ("system", "id", "camera"):
        if c in df.columns and not isinstance(df[c].dtype, pd.CategoricalDtype):
            df[c] = labels(df[c].astype(str))
    return df


def prepare_source(df: pd.DataFrame, src: SourcePlan
                   ) -> tuple[pd.DataFrame, dict[str, int], dict[str, int] | None]:
    """A source's clock offset and camera fusion, on the whole source or one chunk.

    Returns
    -------
    (DataFrame, dict, dict or None)
        The prepared positions, the counts left out (``other_camera``), and the fusion's
        frame counts (None without a calibration).
    """
    if src.offset_s:
        df["t_s"] = df["t_s"] + src.offset_s
    if src.calibration is None or df.empty:
        return df, {}, None
    fused, counts = fuse(df, Calibration.from_json(src.calibration), frame_s=src.frame_s,
                         gate_m=src.fusion_gate_m)
    left = len(df) - len(fused)
    return fused, ({"other_camera": left} if left else {}), counts


def select_samples(df: pd.DataFrame, ids: tuple[str, ...] | None,
                   window: tuple[float, float] | None) -> tuple[pd.DataFrame, dict[str, int]]:
    """A source's id filter and a configuration's evaluation window, with the counts of
    the samples they leave out (``other_id``, ``outside_window``)."""
    df, excl = filter_ids(df, ids)
    df, e = apply_window(df, window)
    return df, add_counts(excl, e)


def add_counts(a: Mapping[str, int], b: Mapping[str, int]) -> dict[str, int]:
    """Exclusion counts of a and b, added by reason."""
    out = dict(a)
    for k, v in b.items():
        out[k] = out.get(k, 0) + int(v)
    return out


def align_configuration(df: pd.DataFrame, cfg: ConfigurationPlan, src: SourcePlan, *,
                        consume: bool = False) -> tuple[pd.DataFrame, dict[str, int]]:
    """Select, align and compute the errors of one configuration's samples (a whole source
    or one chunk of it); returns the errors frame and the counts of samples not used.

    ``consume``: the caller hands ``df`` over (its last use): a static alignment that
    copies the rows inside the windows removes the source's columns as it goes (see
    :func:`rtls_eval.align.align_static`), so the peak holds one column of both, not two
    frames. Without it, ``df`` keeps its columns.
    """
    given = df
    df, excl = select_samples(df, src.ids, cfg.window)
    if cfg.ids is not None:
        df, e = filter_ids(df, cfg.ids)
        excl = add_counts(excl, e)
    if cfg.frame is not None:  # into the ground truth's frame (reported in results.json)
        x, y = cfg.frame.apply(df["x_m"].to_numpy(dtype="float64"),
                               df["y_m"].to_numpy(dtype="float64"))
        df = df.assign(x_m=x, y_m=y)
    truth = cfg.windows if cfg.kind == "static" else cfg.trajectory
    per_id = truth is not None and "id" in truth.columns
    if not cfg.pool_ids and not per_id:
        check_one_target(df, cfg)
    if per_id:
        df, e = align_per_id(df, cfg)
        return add_errors(df), add_counts(excl, e)
    if cfg.kind == "static":
        if cfg.windows is None:
            raise InputError(f"static configuration {quote(cfg.name)} has no windows")
        # a frame made here (ids, window, frame registration) is ours to consume too
        df, e = align_static(df, cfg.windows, cfg.points, consume=consume or df is not given)
    elif cfg.route is not None:
        df, e = align_route(df, cfg.route, cfg.points)
    elif cfg.trajectory is not None:
        df, e = align_trajectory(df, cfg.trajectory, cfg.max_gap_s, cfg.points)
    else:
        raise InputError(f"mobile configuration {quote(cfg.name)} has neither route nor reference")
    return add_errors(df), add_counts(excl, e)


def align_detection(df: pd.DataFrame, cfg: ConfigurationPlan, src: SourcePlan
                    ) -> tuple[pd.DataFrame, dict[str, int], DetectionCounts]:
    """A detection configuration: detections matched to the people of each frame
    (:func:`rtls_eval.detection.evaluate_detections`); unmatched detections are counted as
    ``false_positive`` in the exclusions."""
    df, excl = select_samples(df, src.ids, cfg.window)
    if cfg.ids is not None:
        df, e = filter_ids(df, cfg.ids)
        excl = add_counts(excl, e)
    assert cfg.trajectory is not None
    matched, counts = evaluate_detections(df, cfg.trajectory, cfg.gate_m)
    if counts.fp:
        excl = add_counts(excl, {"false_positive": counts.fp})
    if len(cfg.points):
        matched["point"] = nearest_point(matched["x_gt_m"].to_numpy(),
                                         matched["y_gt_m"].to_numpy(), cfg.points)
    else:
        matched["point"] = pd.Categorical([""] * len(matched))
    return add_errors(as_categories(matched)), excl, counts


def align_per_id(df: pd.DataFrame, cfg: ConfigurationPlan
                 ) -> tuple[pd.DataFrame, dict[str, int]]:
    """Each source id against its own ground truth: the reference body (mobile) or the
    windows (static) of the id ``cfg.match`` maps it to, or of the same name.

    Raises
    ------
    InputError
        A source id with nothing to compare with (the ids on both sides are named).
    """
    static = cfg.kind == "static"
    truth = cfg.windows if static else cfg.trajectory
    assert truth is not None

    def align(sel: pd.DataFrame, body: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, int]]:
        body = body.reset_index(drop=True)
        if static:
            return align_static(sel, body, cfg.points)
        return align_trajectory(sel, body, cfg.max_gap_s, cfg.points)

    bodies = {str(b): g for b, g in truth.groupby("id", observed=True)}
    what = "windows" if static else "reference body"
    parts: list[pd.DataFrame] = []
    excl: dict[str, int] = {}
    ids = [str(i) for i in pd.unique(df["id"])] if len(df) else []
    for i in ids:
        body = (cfg.match or {}).get(i, i)
        if body not in bodies:
            raise InputError(
                f"configuration {quote(cfg.name)}: source id {i!r} has no {what} "
                f"{body!r} (ids: {', '.join(map(repr, sorted(bodies)))}); map it with "
                f"match = {{ {i} = \"...\" }} or choose ids = [...]",
                field=f"{cfg.name}.match")
        a, e = align(df[np.asarray(df["id"] == i)].reset_index(drop=True), bodies[body])
        parts.append(a)
        excl = add_counts(excl, e)
    if not parts:
        return align(df, next(iter(bodies.values())))
    out = pd.concat(parts, ignore_index=True).sort_values("t_s", kind="stable")
    return as_categories(out.reset_index(drop=True)), excl


#: Two ids whose samples overlap in time for longer than this are two targets [s] (ids one
#: after another, a tag swapped or a camera track restarted, are one).
SIMULTANEOUS_S = 1.0


def simultaneous_ids(df: pd.DataFrame) -> list[str]:
    """The ids of ``df`` whose time spans overlap another id's by more than
    :data:`SIMULTANEOUS_S` (empty when at most one target is seen at a time)."""
    if "id" not in df.columns or len(df) == 0:
        return []
    ids = df["id"]
    if isinstance(ids.dtype, pd.CategoricalDtype) and len(ids.cat.categories) < 2:
        return []  # one tag (or none): nothing to group
    g = df.groupby("id", observed=True)["t_s"].agg(["min", "max"]).sort_values("min")
    if len(g) < 2:
        return []
    lo, hi = g["min"].to_numpy(), g["max"].to_numpy()
    ends = np.maximum.accumulate(hi)
    if not bool(np.any(ends[:-1] - lo[1:] > SIMULTANEOUS_S)):
        return []
    return [str(i) for i in g.index]


def check_one_target(df: pd.DataFrame, cfg: ConfigurationPlan) -> None:
    """Refuse several ids at the same time against one ground truth (a silent pooling).

    Raises
    ------
    InputError
        Listing the ids and the two ways out (``ids`` to choose, ``pool_ids`` to pool).
    """
    ids = simultaneous_ids(df)
    if ids:
        shown = ", ".join(repr(i) for i in ids[:10]) + (", ..." if len(ids) > 10 else "")
        table = "[[static]]" if cfg.kind == "static" else "[[mobile]]"
        raise InputError(
            f"configuration {quote(cfg.name)} sees several ids at the same time ({shown}) "
            f"but its ground truth is one target: choose one with ids = [{ids[0]!r}] in its "
            f"{table} table, or pool them on purpose with pool_ids = true",
            field=f"{cfg.name}.ids")


def pick_id(df: pd.DataFrame, want: str | None, delta: str, side: str) -> pd.DataFrame:
    """The samples of one person for a delta: ``want`` when given, else every sample when
    one id is seen at a time.

    Raises
    ------
    InputError
        Several ids at the same time and no ``<side>_id`` to choose one.
    """
    if want is not None:
        return df[df["id"] == want]
    if df["id"].nunique() > 1 and _repeats_a_time(df["t_s"].to_numpy()):
        ids = ", ".join(map(str, df["id"].unique()[:10]))
        raise InputError(f"configuration {quote(delta)} has several ids at the same time; "
                         f"the delta needs one person: set {side}_id in the [[delta]] table "
                         f"(ids: {ids})",
                         field=f"delta.{side}_id")
    return df


def _repeats_a_time(t: np.ndarray) -> bool:
    """Whether two samples share a time: neighbours of time-sorted samples (the usual
    case, one pass), else a hash of the times."""
    if t.size < 2:
        return False
    if bool(np.all(t[1:] >= t[:-1])):
        return bool(np.any(t[1:] == t[:-1]))
    return bool(pd.Series(t).duplicated().any())


#: Exclusion reasons that are about time (windows, routes, references, offsets).
TIME_REASONS = frozenset({"outside_static_windows", "outside_route", "outside_reference",
                          "reference_gap", "outside_window", "outside_a", "a_gap"})


def no_sample_error(name: str, excluded: Mapping[str, int], *,
                    source: str | None = None, ids: tuple[str, ...] | None = None,
                    ids_seen: tuple[str, ...] = ()) -> AlignmentError:
    """The error of a configuration without a usable sample: what the exclusions say, and
    the hint that fits the largest of them (ids, unreadable records, or times)."""
    why = ", ".join(f"{k}={v}" for k, v in excluded.items())
    src = f" of {source}" if source else ""
    if not excluded or not any(excluded.values()):
        return AlignmentError(f"configuration {quote(name)} has no usable sample: the source{src} "
                              "holds no position")
    top = max(excluded, key=lambda k: excluded[k])
    if top == "other_id":
        seen = ", ".join(repr(i) for i in ids_seen[:8]) or "none"
        hint = (f"no sample has the ids {list(ids or ())} (ids in the source: {seen}); fix "
                "the source's ids (or tags) list")
    elif top in TIME_REASONS:
        hint = ("check its windows, route or reference times against the source's times "
                "and the source's offset_s")
    else:
        hint = (f"the reader could use no record{src} ({top}); is the format or the "
                "column mapping right?")
    return AlignmentError(f"configuration {quote(name)} has no usable sample ({why}); {hint}")


def warn_extent(name: str, stats: SummaryStats, extent_m: float, n_beyond: int = 0) -> None:
    """Warn (InputWarning) when the median error exceeds the site (a unit is likely wrong),
    or when some errors do (impossible positions that make the mean and RMSE meaningless).
    """
    if stats.median > extent_m:
        warnings.warn(
            f"configuration {quote(name)}: median error {stats.median:.3g} m exceeds the site's "
            f"extent ({extent_m:.3g} m); is a length_unit wrong (mm data declared as m?)",
            InputWarning, stacklevel=3,
        )
    elif n_beyond:
        warnings.warn(
            f"configuration {quote(name)}: {n_beyond} error(s) exceed the site's extent "
            f"({extent_m:.3g} m; the largest {stats.max:.3g} m): impossible positions; the "
            "mean, std and RMSE are dominated by them (the median and percentiles are not)",
            InputWarning, stacklevel=3,
        )
