"""``evaluate(campaign) -> CampaignResult``: the one path for the CLI and notebooks.

read -> align -> errors -> statistics (-> models, tables, plots downstream). Pure: no
printing; warnings go through :mod:`warnings` and are also collected in the result.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval import __version__
from rtls_eval.align import align_route, align_static, align_trajectory, apply_window, filter_ids
from rtls_eval.campaign import Campaign, DeltaSpec, MobileSpec, StaticSpec, load_campaign
from rtls_eval.exceptions import AlignmentError, InputError, InputWarning
from rtls_eval.io import ReadMeta, read_positions
from rtls_eval.io.groundtruth import (
    Route,
    check_points_known,
    read_points,
    read_route,
    read_trajectory,
    read_windows,
)
from rtls_eval.metrics import (
    SummaryStats,
    add_errors,
    mobile_delta,
    static_delta,
    summarize_by_point,
)

Progress = Callable[[str], None]


@dataclass(frozen=True)
class ConfigurationResult:
    """Evaluation of one configuration (a column of the paper's Table 3).

    Attributes
    ----------
    name, label
        Unique name and table heading.
    kind
        "static", "mobile" or "delta".
    system
        System evaluated ("uwb", "cv", ...; "cv-uwb" for a delta).
    n
        Samples used.
    excluded
        Samples not used, by reason.
    stats
        Statistics of the error magnitudes [m].
    points
        Location-specific statistics per GT point [m].
    data
        Per-sample frame: positions with ``point, x_gt_m, y_gt_m, dx_m, dy_m, error_m``;
        for a delta ``t_s, point, delta_m``.
    """

    name: str
    label: str
    kind: str
    system: str
    n: int
    excluded: Mapping[str, int]
    stats: SummaryStats
    points: Mapping[str, SummaryStats]
    data: pd.DataFrame = field(repr=False)

    @property
    def values_m(self) -> np.ndarray:
        """Error (or delta) magnitudes [m], in sample order."""
        col = "delta_m" if self.kind == "delta" else "error_m"
        return self.data[col].to_numpy(dtype="float64")

    def to_dict(self) -> dict[str, Any]:
        """The configuration's entry of results.json."""
        s = self.stats
        d: dict[str, Any] = {
            "name": self.name,
            "label": self.label,
            "kind": self.kind,
            "system": self.system,
            "n": self.n,
            "excluded": dict(self.excluded),
            "stats_m": s.stats_dict(),
            "points": {p: {"n": v.n, **v.stats_dict()} for p, v in self.points.items()},
        }
        if not math.isnan(s.bias_x):
            d["bias_m"] = [s.bias_x, s.bias_y]
            d["cov_m2"] = [[s.cov_xx, s.cov_xy], [s.cov_xy, s.cov_yy]]
        return d


@dataclass(frozen=True)
class CampaignResult:
    """Everything :func:`evaluate` computed for a campaign."""

    campaign: Campaign
    points: pd.DataFrame = field(repr=False)
    configurations: tuple[ConfigurationResult, ...]
    sources: Mapping[str, ReadMeta]
    warnings: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> ConfigurationResult:
        for c in self.configurations:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The results.json document (see docs/results-json.md)."""
        return {
            "schema": "rtls-eval/results/1",
            "rtls_eval_version": __version__,
            "campaign": self.campaign.name,
            "manifest": self.campaign.path.name,
            "configurations": [c.to_dict() for c in self.configurations],
            "sources": {k: v.to_dict() for k, v in self.sources.items()},
            "warnings": list(self.warnings),
        }


def _site_extent(campaign: Campaign, points: pd.DataFrame) -> float:
    if campaign.site_extent_m is not None:
        return campaign.site_extent_m
    span = float(np.hypot(np.ptp(points["x_m"]), np.ptp(points["y_m"])))
    return max(span, 10.0)


def evaluate(
    campaign: Campaign | str | Path, *, progress: Progress | None = None
) -> CampaignResult:
    """Evaluate every configuration of a campaign.

    Parameters
    ----------
    campaign
        A :class:`~rtls_eval.campaign.Campaign` or the path of its manifest.
    progress
        Called with a short message before each step (for progress displays).

    Returns
    -------
    CampaignResult

    Raises
    ------
    InputError
        Bad files or manifest.
    AlignmentError
        A configuration has no usable sample.
    """
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    say = progress or (lambda _msg: None)
    collected: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", InputWarning)
        result = _evaluate(camp, say)
    for w in caught:
        collected.append(str(w.message))
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return CampaignResult(
        campaign=camp, points=result[0], configurations=result[1], sources=result[2],
        warnings=tuple(collected),
    )


def _evaluate(
    camp: Campaign, say: Progress
) -> tuple[pd.DataFrame, tuple[ConfigurationResult, ...], dict[str, ReadMeta]]:
    say("reading ground truth")
    points = read_points(camp.points_path, columns=camp.points_columns,
                         length_unit=camp.points_length_unit)
    extent = _site_extent(camp, points)
    cache: dict[str, tuple[pd.DataFrame, ReadMeta]] = {}

    def source(name: str) -> tuple[pd.DataFrame, ReadMeta]:
        if name not in cache:
            spec = camp.sources[name]
            say(f"reading {spec.path.name}")
            df, meta = read_positions(spec.format, str(spec.path), system=spec.system,
                                      source_name=name, **dict(spec.options))
            if spec.offset_s:
                df["t_s"] = df["t_s"] + spec.offset_s
            cache[name] = (df, meta)
        return cache[name]

    results: dict[str, ConfigurationResult] = {}
    aligned: dict[str, pd.DataFrame] = {}
    for st in camp.static:
        say(f"aligning {st.name}")
        df, excl = _prepare(camp, st, source)
        windows = read_windows(st.windows, points, time_unit=st.time_unit)
        df, e2 = align_static(df, windows, points)
        aligned[st.name] = df
        results[st.name] = _finish(st.name, st.label, "static", camp.sources[st.source].system,
                                   add_errors(df), {**excl, **e2}, extent)
    for mo in camp.mobile:
        say(f"aligning {mo.name}")
        df, excl = _prepare(camp, mo, source)
        if mo.route is not None:
            df, e2 = align_route(df, _route(mo, points), points)
        else:
            assert mo.reference is not None
            r = mo.reference
            traj = read_trajectory(r.path, columns=r.columns, time_unit=r.time_unit,
                                   length_unit=r.length_unit, offset_s=r.offset_s)
            df, e2 = align_trajectory(df, traj, mo.max_gap_s, points)
        aligned[mo.name] = df
        results[mo.name] = _finish(mo.name, mo.label, "mobile", camp.sources[mo.source].system,
                                   add_errors(df), {**excl, **e2}, extent)
    kinds = {c.name: "static" for c in camp.static} | {c.name: "mobile" for c in camp.mobile}
    for de in camp.delta:
        say(f"computing delta {de.name}")
        results[de.name] = _delta(camp, de, kinds, aligned)
    order = camp.configuration_names
    return points, tuple(results[n] for n in order), {k: v[1] for k, v in cache.items()}


def _prepare(
    camp: Campaign, spec: StaticSpec | MobileSpec,
    source: Callable[[str], tuple[pd.DataFrame, ReadMeta]],
) -> tuple[pd.DataFrame, dict[str, int]]:
    df, meta = source(spec.source)
    excl: dict[str, int] = dict(meta.skipped)
    df, e = filter_ids(df, camp.sources[spec.source].ids)
    excl.update(e)
    df, e = apply_window(df, spec.window)
    excl.update(e)
    return df, excl


def _route(mo: MobileSpec, points: pd.DataFrame) -> Route:
    r = mo.route
    assert r is not None
    if r.path is not None:
        return read_route(r.path, points, time_unit=r.time_unit, t_start_s=r.t_start_s,
                          t_end_s=r.t_end_s)
    assert r.points is not None and r.t_start_s is not None and r.t_end_s is not None
    check_points_known(list(r.points), points, path="manifest", field=f"{mo.name}.route.points")
    from rtls_eval.schema import time_factor

    f = time_factor(r.time_unit)
    return Route.constant_speed(r.points, points, r.t_start_s * f, r.t_end_s * f)


def _finish(
    name: str, label: str, kind: str, system: str, df: pd.DataFrame,
    excluded: dict[str, int], extent: float,
) -> ConfigurationResult:
    if df.empty:
        why = ", ".join(f"{k}={v}" for k, v in excluded.items()) or "the source has no samples"
        raise AlignmentError(f"configuration {name!r} has no usable sample ({why}); check its "
                             "windows, route or reference times against the source's times "
                             "and the source's offset_s")
    value = "delta_m" if kind == "delta" else "error_m"
    v = df[value].to_numpy()
    if kind != "delta":
        stats = SummaryStats.from_values(v, df["dx_m"].to_numpy(), df["dy_m"].to_numpy())
    else:
        stats = SummaryStats.from_values(v)
    if stats.median > extent:
        warnings.warn(
            f"configuration {name!r}: median error {stats.median:.3g} m exceeds the site's "
            f"extent ({extent:.3g} m); is a length_unit wrong (mm data declared as m?)",
            InputWarning, stacklevel=2,
        )
    return ConfigurationResult(name=name, label=label, kind=kind, system=system, n=len(df),
                               excluded=excluded, stats=stats,
                               points=summarize_by_point(df, value), data=df)


def _pick_id(df: pd.DataFrame, want: str | None, cfg: str, side: str) -> pd.DataFrame:
    if want is not None:
        return df[df["id"] == want]
    if df["id"].nunique() > 1 and bool(df["t_s"].duplicated().any()):
        raise InputError(
            f"configuration {cfg!r} has several ids at the same time; the delta needs one "
            f"person: set {side}_id in the [[delta]] table (ids: "
            f"{', '.join(map(str, df['id'].unique()[:10]))})",
            field=f"delta.{side}_id",
        )
    return df


def _delta(
    camp: Campaign, de: DeltaSpec, kinds: Mapping[str, str], aligned: Mapping[str, pd.DataFrame]
) -> ConfigurationResult:
    ka, kb = kinds[de.a], kinds[de.b]
    if ka != kb:
        raise InputError(f"delta {de.name!r} pairs a {ka} and a {kb} configuration; both must "
                         "be static or both mobile", path=camp.path, field=f"{de.name}.b")
    a = _pick_id(aligned[de.a], de.a_id, de.name, "a")
    b = _pick_id(aligned[de.b], de.b_id, de.name, "b")
    extent = 1e9
    if ka == "static":
        df = static_delta(a, b)
        missing = sorted(set(b["point"]) ^ set(a["point"]))
        excl = {"points_not_in_both": len(missing)} if missing else {}
    else:
        df, excl = mobile_delta(a, b, de.max_gap_s)
    return _finish(de.name, de.label, "delta", "cv-uwb", df, excl, extent)
