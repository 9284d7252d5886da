"""Per-camera accuracy and best-camera selection on a static campaign (paper IV-B)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pandas as pd

from rtls_eval.camera import Thresholds, baseline_average, calibrate, fuse
from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.engine.memory import read_source
from rtls_eval.engine.plan import campaign_points, configuration_plan, source_plan
from rtls_eval.engine.steps import align_configuration
from rtls_eval.exceptions import InputError
from rtls_eval.metrics import SummaryStats, error_vectors, summarize_by_point
from rtls_eval.results import CameraEvaluation
from rtls_eval.schema import CV_FRAME_PERIOD_S


def evaluate_cameras(
    campaign: Campaign | str | Path, *, configuration: str | None = None
) -> CameraEvaluation:
    """Per-camera accuracy and best-camera selection on a static campaign (paper IV-B).

    Parameters
    ----------
    campaign
        Campaign (or manifest path) with a static configuration whose CV source has a
        ``camera`` column; its ``[cameras]`` table gives regions and thresholds.
    configuration
        Which static configuration (default: the first whose source has cameras).

    Raises
    ------
    InputError
        No static configuration with per-camera detections; undeclared cameras.
    """
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    spec = camp.cameras
    cands = [st for st in camp.static if configuration in (None, st.name)]
    chosen = None
    raw = None
    for st in cands:
        df, _ = read_source(camp, st.source, fuse=False)
        if "camera" in df.columns and df["camera"].nunique() > 1:
            chosen, raw = st, df
            break
    if chosen is None or raw is None:
        raise InputError("no static configuration with detections from several cameras (a "
                         "source with a camera column)" + (f" named {configuration!r}"
                                                           if configuration else ""),
                         path=camp.path, field="static")
    # the configuration's own plan and steps: its ids, window, match and frame, as the
    # evaluation applies them (the source read unfused above: every camera's detections)
    points = campaign_points(camp)
    cfg = configuration_plan(camp, chosen, points)
    src = replace(source_plan(camp, chosen.source), calibration=None, offset_s=0.0)

    def aligned_errors(df: pd.DataFrame) -> pd.DataFrame:
        # several cameras' tracks of one person at a time: pooled on purpose
        return align_configuration(df, cfg, src, pooled=True)[0]

    aligned = aligned_errors(raw)
    th = Thresholds(**dict(spec.thresholds)) if spec is not None else Thresholds()
    regions = spec.regions if spec is not None else ()
    declared = (spec.declared or None) if spec is not None else None
    cal = calibrate(aligned, points, regions=regions, thresholds=th, cameras=declared)
    frame_s = spec.frame_s if spec is not None else CV_FRAME_PERIOD_S
    fused_raw, counts = fuse(raw, cal, frame_s=frame_s,
                             gate_m=camp.sources[chosen.source].fusion_gate_m)
    fused = aligned_errors(fused_raw)
    base = aligned_errors(baseline_average(raw, frame_s=frame_s))

    def stats_of(df: pd.DataFrame) -> SummaryStats:
        vec = error_vectors(df)
        assert vec is not None
        return SummaryStats.from_values(df["error_m"].to_numpy(), *vec)

    return CameraEvaluation(configuration=chosen.name, calibration=cal, errors=aligned,
                            fused=stats_of(fused), baseline=stats_of(base),
                            fusion_counts=counts, fused_points=summarize_by_point(fused),
                            baseline_points=summarize_by_point(base))
