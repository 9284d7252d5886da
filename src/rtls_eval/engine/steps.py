"""The evaluation steps, written once: what every engine, the frame and offset registration
and the per-camera evaluation apply to a plan's sources and configurations.

- :func:`prepare_source`: a source's clock offset and camera fusion (whole or per chunk);
- :func:`target_positions`: a configuration's samples (the source's and its own ids, its
  evaluation window) in the ground truth's frame;
- :func:`align_configuration` / :func:`align_detection`: those samples against the ground
  truth (windows, route, reference, people per frame) and their errors;
- the checks and messages around them (:func:`check_one_target`, :func:`pick_id`,
  :func:`no_sample_error`, :func:`warn_extent`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import numpy as np
import pandas as pd

from rtls_eval.align import (
    align_route,
    align_static,
    align_trajectory,
    apply_window,
    filter_ids,
    nearest_point,
)
from rtls_eval.camera import Calibration, fuse
from rtls_eval.detection import DetectionCounts, evaluate_detections
from rtls_eval.engine.plan import ConfigurationPlan, SourcePlan
from rtls_eval.exceptions import AlignmentError, InputError, InputWarning, quote
from rtls_eval.io.tabular import labels
from rtls_eval.metrics import SummaryStats, add_errors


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


def target_positions(df: pd.DataFrame, cfg: ConfigurationPlan, src: SourcePlan
                     ) -> tuple[pd.DataFrame, dict[str, int]]:
    """A configuration's samples in the ground truth's frame: the source's ids, the
    configuration's evaluation window and ids, then its frame transform (reported in
    results.json); with the counts of the samples left out (``other_id``,
    ``outside_window``)."""
    df, excl = select_samples(df, src.ids, cfg.window)
    if cfg.ids is not None:
        df, e = filter_ids(df, cfg.ids)
        excl = add_counts(excl, e)
    if cfg.frame is not None:
        x, y = cfg.frame.apply(df["x_m"].to_numpy(dtype="float64"),
                               df["y_m"].to_numpy(dtype="float64"))
        df = df.assign(x_m=x, y_m=y)
        if "x_ls_m" in df.columns:  # a range log's least-squares positions, alike
            x, y = cfg.frame.apply(df["x_ls_m"].to_numpy(dtype="float64"),
                                   df["y_ls_m"].to_numpy(dtype="float64"))
            df = df.assign(x_ls_m=x, y_ls_m=y)
    return df, excl


def align_configuration(df: pd.DataFrame, cfg: ConfigurationPlan, src: SourcePlan, *,
                        consume: bool = False, pooled: bool = False
                        ) -> tuple[pd.DataFrame, dict[str, int]]:
    """Select, align and compute the errors of one configuration's samples (a whole source
    or one chunk of it); returns the errors frame and the counts of samples not used.

    ``consume``: the caller hands ``df`` over (its last use): a static alignment that
    copies the rows inside the windows removes the source's columns as it goes (see
    :func:`rtls_eval.align.align_static`), so the peak holds one column of both, not two
    frames. Without it, ``df`` keeps its columns.

    ``pooled``: the caller knows the samples are of one target although several ids are
    seen at a time (the per-camera evaluation: several cameras' tracks of one person).
    """
    given = df
    df, excl = target_positions(df, cfg, src)
    truth = cfg.truth
    per_id = truth is not None and "id" in truth.columns
    if not (cfg.pool_ids or pooled or per_id):
        check_one_target(df, cfg)
    if per_id:
        df, e = align_per_id(df, cfg)
        return add_errors(df), add_counts(excl, e)
    if cfg.stationary:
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
    df, excl = target_positions(df, cfg, src)
    assert cfg.trajectory is not None
    matched, counts = evaluate_detections(df, cfg.trajectory, cfg.gates_m)
    if counts.fp:
        excl = add_counts(excl, {"false_positive": counts.fp})
    if len(cfg.points):
        matched["point"] = nearest_point(matched["x_gt_m"].to_numpy(),
                                         matched["y_gt_m"].to_numpy(), cfg.points)
    else:
        matched["point"] = pd.Categorical([""] * len(matched))
    return add_errors(as_categories(matched)), excl, counts


def align_step(df: pd.DataFrame, cfg: ConfigurationPlan, src: SourcePlan, *,
               consume: bool = False
               ) -> tuple[pd.DataFrame, dict[str, int], DetectionCounts | None]:
    """The alignment a configuration asks for: :func:`align_configuration` for one target,
    :func:`align_detection` (with its counts) for detections."""
    if cfg.one_target:
        aligned, excl = align_configuration(df, cfg, src, consume=consume)
        return aligned, excl, None
    return align_detection(df, cfg, src)


def align_per_id(df: pd.DataFrame, cfg: ConfigurationPlan
                 ) -> tuple[pd.DataFrame, dict[str, int]]:
    """Each source id against its own ground truth: the reference body (mobile) or the
    windows (static) of the id ``cfg.match`` maps it to, or of the same name.

    Raises
    ------
    InputError
        A source id with nothing to compare with (the ids on both sides are named).
    """
    static = cfg.stationary
    truth = cfg.truth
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
        table = f"[[{cfg.configuration.kind}]]"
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


def warn_extent(name: str, stats: SummaryStats, extent_m: float, n_beyond: int = 0,
                deltas: tuple[str, ...] = ()) -> None:
    """Warn (InputWarning) when the median error exceeds the site (a unit is likely wrong),
    or when some errors do (impossible positions that make the mean and RMSE meaningless);
    the ``deltas`` built from the configuration are named too (their differences carry the
    same positions)."""
    also = (f" (and so the delta(s) built from it: {', '.join(map(quote, deltas))})"
            if deltas else "")
    if stats.median > extent_m:
        warnings.warn(
            f"configuration {quote(name)}{also}: median error {stats.median:.3g} m exceeds the "
            f"site's extent ({extent_m:.3g} m); is a length_unit wrong (mm data declared as "
            "m?)", InputWarning, stacklevel=3,
        )
    elif n_beyond:
        warnings.warn(
            f"configuration {quote(name)}{also}: {n_beyond} error(s) exceed the site's extent "
            f"({extent_m:.3g} m; the largest {stats.max:.3g} m): impossible positions; the "
            "mean, std and RMSE are dominated by them (the median and percentiles are not)",
            InputWarning, stacklevel=3,
        )


#: Share of evaluated frames with only truth or only detections above which the two spans
#: are said not to match.
UNPAIRED_FRAME_SHARE = 0.2


def detection_spans(per_frame: pd.DataFrame) -> tuple[tuple[float, float] | None,
                                                      tuple[float, float] | None]:
    """The time spans [s] of the frames with people and of those with detections."""
    t = per_frame["t_s"].to_numpy(dtype="float64")
    gt, det = per_frame["n_gt"].to_numpy() > 0, per_frame["n_det"].to_numpy() > 0
    return ((float(t[gt].min()), float(t[gt].max())) if gt.any() else None,
            (float(t[det].min()), float(t[det].max())) if det.any() else None)


def warn_detection_spans(name: str, per_frame: pd.DataFrame) -> None:
    """Warn (InputWarning) when more than :data:`UNPAIRED_FRAME_SHARE` of a detection
    configuration's evaluated frames hold only truth or only detections: recall, precision
    and MODA then measure the mismatch of the two files' spans, not the detector. The
    message names both spans and the ``window`` that would align them."""
    if per_frame.empty:
        return
    n_gt, n_det = per_frame["n_gt"].to_numpy(), per_frame["n_det"].to_numpy()
    truth_only = int(np.count_nonzero((n_gt > 0) & (n_det == 0)))
    det_only = int(np.count_nonzero((n_gt == 0) & (n_det > 0)))
    share = (truth_only + det_only) / len(per_frame)
    if share <= UNPAIRED_FRAME_SHARE:
        return
    truth, det = detection_spans(per_frame)
    text = (f"configuration {quote(name)}: {100 * share:.0f} % of the {len(per_frame):,} "
            f"evaluated frames hold only truth ({truth_only:,}) or only detections "
            f"({det_only:,})")
    if truth is not None and det is not None:
        lo, hi = max(truth[0], det[0]), min(truth[1], det[1])
        text += (f": the truth spans [{truth[0]:.3f}, {truth[1]:.3f}] s, the detections "
                 f"[{det[0]:.3f}, {det[1]:.3f}] s")
        if hi > lo:
            text += (f"; window = {{ t_start_s = {lo:.3f}, t_end_s = {hi:.3f} }} evaluates "
                     "where both are")
    warnings.warn(text + " (recall, precision and MODA count the rest as misses or false "
                  "positives)", InputWarning, stacklevel=3)


def frames_do_not_meet(name: str, per_frame: pd.DataFrame) -> AlignmentError | None:
    """The error of a detection configuration in which no frame of detections meets a
    frame of the truth (every record read, none paired): the nearest time difference seen
    between the two, instead of a hint at the reader. None when some frame pairs."""
    t = per_frame["t_s"].to_numpy(dtype="float64")
    gt, det = per_frame["n_gt"].to_numpy() > 0, per_frame["n_det"].to_numpy() > 0
    if not gt.any() or not det.any() or bool((gt & det).any()):
        return None
    truth, detections = np.sort(t[gt]), t[det]
    k = np.clip(np.searchsorted(truth, detections), 0, truth.size - 1)
    near = np.minimum(np.abs(truth[k] - detections),
                      np.abs(truth[np.maximum(k - 1, 0)] - detections))
    return AlignmentError(
        f"configuration {quote(name)}: no frame of detections meets a frame of its truth "
        f"({int(per_frame['n_det'].sum()):,} detections in {int(det.sum()):,} frames, all "
        f"read; the nearest truth frame is {float(near.min()):.4g} s away): the two clocks "
        "or frame times do not meet; give the source an offset_s (or the truth its own)")


#: Relative difference in mean error between a range log's robust and least-squares fixes
#: above which the run says so.
SOLVER_DIFFERENCE = 0.10


def solver_note(name: str, frame: pd.DataFrame | None, mean_m: float) -> str | None:
    """The note of a configuration of range-log fixes whose positions (outliers rejected, or
    Huber) and plain least-squares ones differ by more than :data:`SOLVER_DIFFERENCE` in
    mean error: the loss then
    moves the answer, and the user should know by how much (None otherwise, or without the
    least-squares columns)."""
    if frame is None or "x_ls_m" not in frame.columns or not len(frame):
        return None
    plain = np.hypot(frame["x_ls_m"].to_numpy(dtype="float64")
                     - frame["x_gt_m"].to_numpy(dtype="float64"),
                     frame["y_ls_m"].to_numpy(dtype="float64")
                     - frame["y_gt_m"].to_numpy(dtype="float64"))
    plain_mean = float(np.nanmean(plain))
    if not (plain_mean > 0 and abs(mean_m - plain_mean) > SOLVER_DIFFERENCE * plain_mean):
        return None
    return (f"configuration {quote(name)}: the fixes' mean error, {100 * mean_m:.1f} cm, "
            f"differs by {100 * (mean_m / plain_mean - 1):+.0f} % from plain least squares' "
            f"({100 * plain_mean:.1f} cm): the solver's loss moves the answer (the source's "
            "solver note says which; huber_m = \"none\" solves by plain least squares)")
