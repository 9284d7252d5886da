"""The in-memory engine: every sample is kept, every statistic exact.

It reads each source once (all the files of a glob, in name order), prepares it
(:func:`rtls_eval.engine.plan.prepare_source`), aligns each configuration
(:func:`rtls_eval.engine.plan.align_configuration`) and keeps the per-sample frames as
:class:`SampleErrors`, the :class:`rtls_eval.results.ErrorData` of this engine.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.campaign import Campaign
from rtls_eval.engine.plan import (
    DeltaPlan,
    Plan,
    add_counts,
    align_configuration,
    align_detection,
    as_categories,
    pick_id,
    prepare_source,
    source_plan,
)
from rtls_eval.io import ReadMeta, read_positions
from rtls_eval.metrics import (
    SummaryStats,
    error_vectors,
    group_codes,
    mobile_delta,
    point_position_sums,
    static_delta_from_sums,
    summarize_by_point,
)
from rtls_eval.models.gamma import (
    GammaSuffStats,
    gof_statistics,
    sample_skewness,
)
from rtls_eval.schema import ErrorsHook, Progress, no_progress

_POSITION_COLUMNS = ["t_s", "x_m", "y_m"]


class SampleErrors:
    """:class:`rtls_eval.results.ErrorData` of kept samples: exact order statistics.

    Parameters
    ----------
    frame
        Per-sample rows in time order (an errors frame, or a delta frame).
    value
        Column of the magnitudes: ``error_m`` or ``delta_m``.
    min_error_m
        Floor of the Gamma answers [m], or None.
    name
        What the values are, for error messages.
    keep_sorted
        The models follow: the statistics keep their sorted copy of the values for them
        (one sort, not two). Without, the statistics drop theirs (less memory when nothing
        else needs it).
    """

    resolution_m = 0.0
    note = ""

    def __init__(self, frame: pd.DataFrame, value: str = "error_m",
                 min_error_m: float | None = None, *, name: str = "values",
                 keep_sorted: bool = False) -> None:
        self.frame: pd.DataFrame | None = frame
        self.value = value
        self.min_error_m = min_error_m
        self.name = name
        self.keep_sorted = keep_sorted
        self._v = frame[value].to_numpy(dtype="float64")
        self.n = int(self._v.size)
        floor = min_error_m
        self.n_floored = int(np.count_nonzero(self._v < floor)) if floor else 0

    @property
    def positions(self) -> pd.DataFrame:
        """Measured positions of every sample (empty for a delta)."""
        f = self.frame
        if f is None or "x_m" not in f.columns:
            return pd.DataFrame({c: np.empty(0) for c in _POSITION_COLUMNS})
        return f[_POSITION_COLUMNS]

    @functools.cached_property
    def _sorted(self) -> np.ndarray:
        # a sort, not an argsort and a gather: 5x faster, and the figures of a fit without
        # models need nothing else; the autocorrelation time's ranks sort for themselves
        return np.sort(self._v)

    @functools.cached_property
    def _floored(self) -> np.ndarray:  # sample (time) order
        return np.maximum(self._v, self.min_error_m) if self.min_error_m else self._v

    @functools.cached_property
    def _floored_sorted(self) -> np.ndarray:
        s = self._sorted
        return np.maximum(s, self.min_error_m) if self.min_error_m else s

    def summary(self) -> SummaryStats:
        """Statistics of the magnitudes [m] (error vectors too, when the frame has them)."""
        return self._summaries[0]

    @functools.cached_property
    def _summaries(self) -> tuple[SummaryStats, dict[str, SummaryStats]]:
        """The pooled and the per-point statistics, from one computation of the error
        vectors (two columns of the frame's length)."""
        f = self.frame
        assert f is not None
        # the magnitudes first: their sorted copy (unless the models keep it) is gone
        # before the vectors are made
        pooled = SummaryStats.from_values(self._v,
                                          sorted_err=self._sorted if self.keep_sorted else None)
        vec = error_vectors(f)
        by_point = summarize_by_point(f, self.value, vectors=vec)
        if vec is None:
            return pooled, by_point
        # vectors computed from the positions are scratch (a frame's own dx_m, dy_m are
        # not): the pooled statistics, last, may centre them in place
        own = not {"dx_m", "dy_m"} <= set(f.columns)
        return pooled.with_vectors(*vec, overwrite=own), by_point

    def point_summaries(self) -> dict[str, SummaryStats]:
        """Per GT point statistics [m] (points in order of first sight)."""
        return dict(self._summaries[1])

    def id_summaries(self) -> dict[str, SummaryStats]:
        """Per tag / track id statistics [m] (ids in order of first sight)."""
        f = self.frame
        assert f is not None
        if "id" in f.columns and len(f):
            ids = f["id"]
            first = ids.iloc[0]
            one = (len(ids.cat.categories) == 1 and not ids.isna().any()
                   if isinstance(ids.dtype, pd.CategoricalDtype) else bool((ids == first).all()))
            if one and pd.notna(first):  # one tag: its statistics are the pooled ones
                return {str(first): self.summary()}
        return summarize_by_point(f, self.value, by="id")

    def point_means(self) -> dict[str, tuple[int, float, float, float]]:
        """Per point (count, mean t [s], mean x [m], mean y [m])."""
        assert self.frame is not None
        return {p: (int(v[0]), v[1] / v[0], v[2] / v[0], v[3] / v[0])
                for p, v in point_position_sums(self.frame).items()}

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted magnitudes at 0-based ranks [m] (exact)."""
        return self._sorted[np.asarray(ranks, dtype=np.int64)]

    def percentile(self, levels: Any) -> np.ndarray:
        """Percentiles [m] at ``levels`` [%] (numpy's linear interpolation)."""
        return np.asarray(np.percentile(self._v, levels), dtype="float64")

    def count_above(self, x_m: float) -> int:
        """Values above ``x_m`` [m] (exact)."""
        return int(self.n - np.searchsorted(self._sorted, x_m, side="right"))

    def gamma_stats(self) -> GammaSuffStats:
        """Sufficient statistics of the floored values (FitError naming bad values)."""
        return GammaSuffStats.from_array(self._floored_sorted, name=self.name)

    def gof(self, shape: float, scale: float, *, resolution: float | None = None
            ) -> dict[str, float]:
        """The GOF statistics of the floored values (exact ECDF; ties within the declared
        resolution)."""
        return gof_statistics(self._floored_sorted, shape, scale, resolution=resolution)

    def skewness(self) -> float:
        """Sample skewness of the floored values."""
        return sample_skewness(self._floored_sorted)

    @property
    def variance(self) -> float:
        """Sample variance of the floored values (ddof = 1) [m^2]."""
        return float(np.var(self._floored, ddof=1)) if self.n > 1 else math.nan

    def point_sums(self) -> np.ndarray:
        """(K, 3) count, sum, sum of logs of the floored values per GT point."""
        assert self.frame is not None
        pt = self.frame["point"]
        if isinstance(pt.dtype, pd.CategoricalDtype):
            codes = group_codes(pt)[0]  # the points present, in category order
        else:
            codes = np.unique(pt.astype(str).to_numpy(), return_inverse=True)[1].ravel()
        a = self._floored
        k = int(codes.max()) + 1 if codes.size else 0
        with np.errstate(divide="ignore", invalid="ignore"):
            la = np.log(a)
        return np.stack([np.bincount(codes, minlength=k).astype("float64"),
                         np.bincount(codes, a, minlength=k),
                         np.bincount(codes, la, minlength=k)], axis=1)

    def series(self) -> np.ndarray:
        """The floored values in sample (time) order."""
        return self._floored

    def series_sorted(self) -> np.ndarray:
        """The floored values sorted ascending (the ones the percentiles and the GOF use)."""
        return self._floored_sorted

    def compare_sample(self, max_n: int) -> np.ndarray:
        """Every ``ceil(n / max_n)``-th floored value in sample order."""
        step = max(1, math.ceil(self.n / max_n))
        return self._floored[::step]


@dataclass(frozen=True)
class Reduction:
    """What an engine returns for a plan.

    Attributes
    ----------
    errors
        Per configuration and delta, its :class:`rtls_eval.results.ErrorData`.
    excluded
        Per configuration and delta, the samples not used by reason.
    sources
        Per source, what its reader read and skipped.
    notes
        What the engine could not keep and why (go into the result's warnings).
    ids_seen
        Per source, the ids it holds (for the hint when an ids filter matches nothing).
    detection
        Per detection configuration, its :class:`rtls_eval.detection.DetectionCounts`.
    """

    errors: dict[str, Any]
    excluded: dict[str, dict[str, int]]
    sources: dict[str, ReadMeta]
    notes: tuple[str, ...] = ()
    ids_seen: dict[str, tuple[str, ...]] = field(default_factory=dict)
    detection: dict[str, Any] = field(default_factory=dict)


def read_source(camp: Campaign, name: str, *, fuse: bool = True,
                plan: Plan | None = None) -> tuple[pd.DataFrame, ReadMeta]:
    """Read one source of a campaign: the reader(s), the clock offset, and the camera fusion
    when the source names a calibration (``cameras = "cameras.json"``; ``fuse=False`` keeps
    every camera's detections). Detections fusion leaves out are counted in
    ``meta.skipped`` (``other_camera``; ``best_camera_missing`` frames in the notes)."""

    spec = camp.sources[name]
    reads = [read_positions(spec.format, str(p), system=spec.system, source_name=name,
                            **dict(spec.options)) for p in (spec.paths or (spec.path,))]
    df, meta = reads[0] if len(reads) == 1 else _concat_reads(reads)
    src = plan.sources[name] if plan is not None else source_plan(camp, name)
    if not fuse:
        src = replace(src, calibration=None)
    n_in = len(df)
    df, left, counts = prepare_source(df, src)
    if counts is not None:
        assert spec.cameras is not None
        notes = (*meta.notes, f"camera fusion ({spec.cameras.name}): {counts['frames']} "
                 f"frames, {counts['persons']} persons, {counts['fused']} fused, "
                 f"{counts['best_camera_missing']} persons without a detection of the best "
                 f"camera, {counts['no_candidate']} frames without a candidate")
        meta = replace(meta, rows=len(df), skipped=add_counts(meta.skipped, left),
                       notes=notes)
    assert len(df) + sum(left.values()) == n_in
    return df, meta


def _concat_reads(reads: list[tuple[pd.DataFrame, ReadMeta]]
                  ) -> tuple[pd.DataFrame, ReadMeta]:
    """Several files of one source as one frame (time-sorted) and one meta."""
    df = pd.concat([d for d, _ in reads], ignore_index=True)
    df = as_categories(df).sort_values("t_s", kind="stable").reset_index(drop=True)
    skipped: dict[str, int] = {}
    for _, m in reads:
        skipped = add_counts(skipped, m.skipped)
    metas = [m for _, m in reads]
    meta = ReadMeta(format=metas[0].format, path=", ".join(m.path for m in metas),
                    lines_read=sum(m.lines_read for m in metas), rows=len(df),
                    skipped=skipped, notes=tuple(n for m in metas for n in m.notes))
    return df, meta


class MemoryEngine:
    """Reduce a plan in this process, keeping every sample."""

    name = "memory"

    def reduce(self, plan: Plan, *, keep_series: bool = True,
               progress: Progress = no_progress, on_errors: ErrorsHook | None = None
               ) -> Reduction:
        """Read, align and keep the errors of every configuration and delta.

        This engine always keeps the samples; with ``keep_series`` (the models follow)
        each configuration's statistics keep their sorted values for them (see
        :class:`SampleErrors`). ``on_errors`` is called with each configuration's and
        delta's name and per-sample frame as soon as it exists (the frame its result
        holds), so that its errors file can be written while the rest is evaluated.
        """

        camp = plan.campaign
        cache: dict[str, pd.DataFrame] = {}
        metas: dict[str, ReadMeta] = {}
        seen: dict[str, tuple[str, ...]] = {}
        # a source's positions are dropped after the last configuration that uses it, so
        # the peak holds the aligned errors, not every source beside them
        last_use = {cfg.source: k for k, cfg in enumerate(plan.configurations)}

        def source(name: str) -> tuple[pd.DataFrame, ReadMeta]:
            if name not in cache:
                progress(f"reading {camp.sources[name].path.name}")
                df, metas[name] = read_source(camp, name, plan=plan)
                if "id" in df.columns:
                    seen[name] = tuple(str(i) for i in pd.unique(df["id"]))[:20]
                cache[name] = df
            return cache[name], metas[name]

        errors: dict[str, Any] = {}
        excluded: dict[str, dict[str, int]] = {}
        detection: dict[str, Any] = {}
        for k, cfg in enumerate(plan.configurations):
            progress(f"aligning {cfg.name}")
            df, meta = source(cfg.source)
            last = last_use[cfg.source] == k
            if last:  # handed over: nothing else holds the source's columns
                del cache[cfg.source]
            if cfg.kind == "detection":
                aligned, excl, detection[cfg.name] = align_detection(
                    df, cfg, plan.sources[cfg.source])
            else:
                aligned, excl = align_configuration(df, cfg, plan.sources[cfg.source],
                                                    consume=last)
            del df
            errors[cfg.name] = SampleErrors(aligned, "error_m", cfg.min_error_m,
                                            keep_sorted=keep_series,
                                            name=f"errors of {cfg.name!r}")
            excluded[cfg.name] = add_counts(meta.skipped, excl)
            if on_errors is not None:
                on_errors(cfg.name, aligned)
        for de in plan.deltas:
            progress(f"computing delta {de.name}")
            df, excl = self._delta(de, errors)
            errors[de.name] = SampleErrors(df, "delta_m", de.min_error_m,
                                           keep_sorted=keep_series,
                                           name=f"errors of {de.name!r}")
            excluded[de.name] = excl
            if on_errors is not None:
                on_errors(de.name, df)
        return Reduction(errors, excluded, metas, ids_seen=seen, detection=detection)

    @staticmethod
    def _delta(de: DeltaPlan, errors: dict[str, Any]
               ) -> tuple[pd.DataFrame, dict[str, int]]:
        a = de.a_side(pick_id(errors[de.a].frame, de.a_id, de.name, "a"))
        b = pick_id(errors[de.b].frame, de.b_id, de.name, "b")
        if de.scenario == "static":
            return static_delta_from_sums(point_position_sums(a), point_position_sums(b))
        return mobile_delta(a, b, de.max_gap_s)
