"""The in-memory engine: every sample is kept, every statistic exact.

It reads each source once (all the files of a glob, in name order), prepares it
(:func:`rtls_eval.engine.steps.prepare_source`), aligns each configuration
(:func:`rtls_eval.engine.steps.align_step`) and keeps the per-sample frames as
:class:`~rtls_eval.engine.sample_errors.SampleErrors`, the
:class:`rtls_eval.results.ErrorData` of this engine.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pandas as pd

from rtls_eval.campaign import Campaign
from rtls_eval.engine.base import Reduction
from rtls_eval.engine.plan import DeltaPlan, Plan, source_plan
from rtls_eval.engine.sample_errors import SampleErrors
from rtls_eval.engine.steps import (
    add_counts,
    align_step,
    as_categories,
    pick_id,
    prepare_source,
)
from rtls_eval.io import ReadMeta, read_positions
from rtls_eval.metrics import (
    mobile_delta,
    point_position_sums,
    split_point_columns,
    static_delta_from_sums,
)
from rtls_eval.results import ErrorsHook
from rtls_eval.schema import Progress, no_progress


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
        :class:`SampleErrors`), a static configuration's ground truth once per GT point
        (:func:`rtls_eval.metrics.split_point_columns`). ``on_errors`` is called with each
        configuration's and delta's name and :class:`SampleErrors` as soon as it exists
        (the one its result holds), so that its errors file can be written while the rest
        is evaluated.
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
            aligned, excl, counts = align_step(df, cfg, plan.sources[cfg.source],
                                               consume=last)
            if counts is not None:
                detection[cfg.name] = counts
            del df
            # a static configuration's ground truth once per GT point, not per sample
            rows, point_columns = (split_point_columns(aligned) if cfg.stationary
                                   else (aligned, None))
            del aligned
            errors[cfg.name] = SampleErrors(rows, "error_m", cfg.min_error_m,
                                            keep_sorted=keep_series,
                                            name=f"errors of {cfg.name!r}",
                                            point_columns=point_columns)
            excluded[cfg.name] = add_counts(meta.skipped, excl)
            if on_errors is not None:
                on_errors(cfg.name, errors[cfg.name])
        for de in plan.deltas:
            progress(f"computing delta {de.name}")
            df, excl = self._delta(de, errors)
            errors[de.name] = SampleErrors(df, "delta_m", de.min_error_m,
                                           keep_sorted=keep_series,
                                           name=f"errors of {de.name!r}")
            excluded[de.name] = excl
            if on_errors is not None:
                on_errors(de.name, errors[de.name])
        return Reduction(errors, excluded, metas, ids_seen=seen, detection=detection)

    @staticmethod
    def _delta(de: DeltaPlan, errors: dict[str, Any]
               ) -> tuple[pd.DataFrame, dict[str, int]]:
        a = de.a_side(pick_id(errors[de.a].rows, de.a_id, de.name, "a"))
        b = pick_id(errors[de.b].rows, de.b_id, de.name, "b")
        if de.scenario == "static":
            return static_delta_from_sums(point_position_sums(a), point_position_sums(b))
        return mobile_delta(a, b, de.max_gap_s)
