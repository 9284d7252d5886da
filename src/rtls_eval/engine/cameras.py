"""Per-camera accuracy and best-camera selection on a static campaign (paper IV-B)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from rtls_eval.align import align_static, apply_window
from rtls_eval.camera import Thresholds, baseline_average, calibrate, fuse
from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.engine.memory import read_source
from rtls_eval.engine.plan import campaign_points
from rtls_eval.exceptions import InputError
from rtls_eval.io.groundtruth import read_windows
from rtls_eval.metrics import SummaryStats, add_errors, error_vectors, summarize_by_point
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
    points = campaign_points(camp)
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
    windows = read_windows(chosen.windows, points, time_unit=chosen.time_unit)
    raw, _ = apply_window(raw, chosen.window)
    aligned, _ = align_static(raw, windows, points)
    aligned = add_errors(aligned)
    th = Thresholds(**dict(spec.thresholds)) if spec is not None else Thresholds()
    regions = spec.regions if spec is not None else ()
    declared = (spec.declared or None) if spec is not None else None
    cal = calibrate(aligned, points, regions=regions, thresholds=th, cameras=declared)
    frame_s = spec.frame_s if spec is not None else CV_FRAME_PERIOD_S
    fused_raw, counts = fuse(raw, cal, frame_s=frame_s,
                             gate_m=camp.sources[chosen.source].fusion_gate_m)
    fused, _ = align_static(fused_raw, windows, points)
    base = baseline_average(raw, frame_s=frame_s)
    base, _ = align_static(base, windows, points)

    def stats_of(df: pd.DataFrame) -> SummaryStats:
        vec = error_vectors(df)
        assert vec is not None
        return SummaryStats.from_values(df["error_m"].to_numpy(), *vec)

    fused, base = add_errors(fused), add_errors(base)
    return CameraEvaluation(configuration=chosen.name, calibration=cal, errors=aligned,
                            fused=stats_of(fused), baseline=stats_of(base),
                            fusion_counts=counts, fused_points=summarize_by_point(fused),
                            baseline_points=summarize_by_point(base))
