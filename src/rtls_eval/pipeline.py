"""``evaluate(campaign) -> CampaignResult``: the one path for the CLI and notebooks.

read -> align -> errors -> statistics (-> models, tables, plots downstream). Pure: no
printing; warnings go through :mod:`warnings` and are also collected in the result.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval import __version__
from rtls_eval.align import align_route, align_static, align_trajectory, apply_window, filter_ids
from rtls_eval.campaign import Campaign, DeltaSpec, MobileSpec, StaticSpec, load_campaign
from rtls_eval.exceptions import AlignmentError, FitError, InputError, InputWarning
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
from rtls_eval.models.bootstrap import BootstrapCI, bootstrap_gamma
from rtls_eval.models.compare import ModelFit, compare_models
from rtls_eval.models.gamma import GammaFit, fit_gamma
from rtls_eval.safety import SafetyMargins, safety_margins

#: Progress callback: ``progress(message)`` before a step, or
#: ``progress(message, done, total)`` during a long one.
Progress = Callable[..., None]

#: Percentile levels of Table 5 [%] (more can be asked for).
DEFAULT_LEVELS: tuple[float, ...] = (99.9, 90.0)
#: Largest sample used for the model-comparison table (an evenly spaced subsample).
COMPARE_MAX_N = 50_000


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
    scenario: str = ""
    min_error_m: float | None = None
    gamma: GammaFit | None = None
    ci: BootstrapCI | None = None
    models: tuple[ModelFit, ...] = ()
    models_n: int = 0
    levels: tuple[float, ...] = DEFAULT_LEVELS

    @property
    def values_m(self) -> np.ndarray:
        """Error (or delta) magnitudes [m], in sample order."""
        col = "delta_m" if self.kind == "delta" else "error_m"
        return self.data[col].to_numpy(dtype="float64")

    @functools.cached_property
    def sorted_m(self) -> np.ndarray:
        """Error magnitudes sorted ascending [m] (computed once; for CDFs and QQ plots)."""
        return np.sort(self.values_m)

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted error magnitudes at 0-based ``ranks`` [m] (what the figures draw; the
        Dask engine answers from its histogram)."""
        return self.sorted_m[np.asarray(ranks, dtype=np.int64)]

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
        d["scenario"] = self.scenario
        if self.gamma is not None:
            g = self.gamma.to_dict()
            g["scale_m"] = g.pop("scale")
            g["se_scale_m"] = g.pop("se_scale")
            g["mean_m"] = g.pop("mean")
            g["var_m2"] = g.pop("var")
            if self.ci is not None:
                g["ci"] = self.ci.to_dict()
            d["gamma"] = g
            d["percentiles"] = {
                f"{lv:g}": {"experimental_m": e, "estimated_m": m, "deviation_m": m - e}
                for lv, (e, m) in self.percentile_pairs().items()
            }
        if self.models:
            d["model_comparison"] = {
                "n_used": self.models_n,
                "ranking": [{"family": m.family, "params": m.params, "k": m.k,
                             "loglik": m.loglik, "aic": m.aic, "bic": m.bic,
                             "gof_mse": m.gof_mse, "ks": m.ks} for m in self.models],
            }
        return d

    def experimental_percentile(self, level: float) -> float:
        """Empirical percentile of the errors [m] (linear interpolation; 50 is the median)."""
        key = {50.0: "p50", 75.0: "p75", 90.0: "p90", 95.0: "p95", 99.0: "p99",
               99.9: "p999"}.get(float(level))
        if key is not None:
            return float(getattr(self.stats, key))
        return float(np.percentile(self.values_m, level))

    def percentile_pairs(self) -> dict[float, tuple[float, float]]:
        """Table 5: level [%] -> (experimental [m], estimated by the Gamma model [m])."""
        if self.gamma is None:
            return {}
        return {lv: (self.experimental_percentile(lv), float(self.gamma.ppf(lv / 100.0)))
                for lv in self.levels}


@dataclass(frozen=True)
class CampaignResult:
    """Everything :func:`evaluate` computed for a campaign."""

    campaign: Campaign
    points: pd.DataFrame = field(repr=False)
    configurations: tuple[ConfigurationResult, ...]
    sources: Mapping[str, ReadMeta]
    warnings: tuple[str, ...] = ()
    safety: SafetyMargins | None = None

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
            "safety_margins": None if self.safety is None else self.safety.to_dict(),
        }


def _site_extent(campaign: Campaign, points: pd.DataFrame) -> float:
    if campaign.site_extent_m is not None:
        return campaign.site_extent_m
    span = float(np.hypot(np.ptp(points["x_m"]), np.ptp(points["y_m"])))
    return max(span, 10.0)


def evaluate(
    campaign: Campaign | str | Path,
    *,
    models: bool = True,
    levels: tuple[float, ...] = DEFAULT_LEVELS,
    bootstrap: int = 1000,
    bootstrap_method: str = "block",
    compare: bool = True,
    seed: int = 0,
    progress: Progress | None = None,
) -> CampaignResult:
    """Evaluate every configuration of a campaign.

    Parameters
    ----------
    campaign
        A :class:`~rtls_eval.campaign.Campaign` or the path of its manifest.
    models
        Fit the Gamma models (Tables 4-6). False: errors and statistics only (Table 3).
    levels
        Percentile levels of Table 5 [%].
    bootstrap
        Simulated series (the calibrated time-batch intervals of walks) or resamples (the
        iid bootstrap) of the 95% intervals (0: no intervals).
    bootstrap_method
        "block" (GT-point jackknife-t for static configurations, calibrated time-batch
        jackknife-t for mobile ones; see :mod:`rtls_eval.models.bootstrap`) or "iid".
    compare
        Also fit the alternative families of :mod:`rtls_eval.models.compare`.
    seed
        Seed of the intervals' random draws.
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
    FitError
        A configuration's errors cannot be modelled (e.g. exact zeros without min_error_m).
    """
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    say = progress or (lambda *_a: None)
    collected: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", InputWarning)
        points, configs, sources = _evaluate(camp, say)
    for w in caught:
        collected.append(str(w.message))
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    safety = None
    if models:
        configs = tuple(
            fit_configuration(c, levels=levels, bootstrap=bootstrap, method=bootstrap_method,
                              compare=compare, rng=config_rng(seed, c.name), progress=say)
            for c in configs)
        safety = safety_from(configs, camp.safety)
    return CampaignResult(campaign=camp, points=points, configurations=configs,
                          sources=sources, warnings=tuple(collected), safety=safety)


def config_rng(seed: int, name: str) -> np.random.Generator:
    """The bootstrap generator of one configuration: from the seed and the configuration's
    name, so that its intervals do not depend on the other configurations (or their
    order, or the engine)."""
    import zlib

    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def fit_configuration(
    cfg: ConfigurationResult,
    *,
    levels: tuple[float, ...] = DEFAULT_LEVELS,
    bootstrap: int = 1000,
    method: str = "block",
    compare: bool = True,
    rng: np.random.Generator | None = None,
    progress: Progress | None = None,
) -> ConfigurationResult:
    """Add the Gamma fit, 95% intervals and model comparison to a configuration."""
    say = progress or (lambda *_a: None)
    gen = rng if rng is not None else np.random.default_rng(0)
    v = cfg.values_m
    say(f"fitting {cfg.name}")
    try:
        # Order does not matter to the fit; the sorted copy is shared with the GOF and plots.
        g = fit_gamma(cfg.sorted_m, min_error=cfg.min_error_m, name=f"errors of {cfg.name!r}")
    except FitError as exc:
        hint = " (set min_error_m in its manifest table)" if "min_error" in str(exc) else ""
        raise FitError(f"configuration {cfg.name!r}: {exc}{hint}") from None
    vv = np.maximum(v, cfg.min_error_m) if cfg.min_error_m else v
    ci = None
    if bootstrap > 0:
        blocks = None
        if cfg.kind == "static" or (cfg.kind == "delta" and cfg.scenario == "static"):
            pt = cfg.data["point"]
            blocks = (pt.cat.codes.to_numpy() if isinstance(pt.dtype, pd.CategoricalDtype)
                      else pt.astype(str).to_numpy())
        msg = f"bootstrap {cfg.name}"
        say(msg, 0, bootstrap)
        try:
            ci = bootstrap_gamma(vv, blocks=blocks, method=method, n_resamples=bootstrap,
                                 rng=gen, progress=lambda d, t: say(msg, d, t))
        except FitError:
            ci = None  # fewer than 2 blocks: no interval
    fits: tuple[ModelFit, ...] = ()
    n_used = 0
    if compare:
        say(f"comparing models for {cfg.name}")
        step = max(1, math.ceil(vv.size / COMPARE_MAX_N))
        sub = vv[::step]
        n_used = int(sub.size)
        fits = tuple(compare_models(sub))
    new = replace(cfg, gamma=g, ci=ci, models=fits, models_n=n_used, levels=tuple(levels))
    new.__dict__["sorted_m"] = cfg.sorted_m  # carry the cached sort over (same data)
    return new


def _pick(
    configs: tuple[ConfigurationResult, ...],
    named: str | None,
    ok: Callable[[ConfigurationResult], bool],
    key: Callable[[ConfigurationResult], float],
) -> ConfigurationResult | None:
    if named is not None:
        return next(c for c in configs if c.name == named)
    cands = [c for c in configs if ok(c)]
    return max(cands, key=key) if cands else None


def safety_from(
    configs: tuple[ConfigurationResult, ...], named: Mapping[str, str]
) -> SafetyMargins | None:
    """Table 6 from a campaign's configurations (the rule: :mod:`rtls_eval.safety`).

    Unless the manifest's ``[safety]`` table names them, the sources are the worst cases:
    the static / mobile UWB configuration with the largest 99.9% error, and the static /
    mobile delta with the largest maximum. None if one of the four is missing.
    """

    def uwb(kind: str) -> Callable[[ConfigurationResult], bool]:
        return lambda c: c.kind == kind and c.system.lower() == "uwb"

    def delta(sc: str) -> Callable[[ConfigurationResult], bool]:
        return lambda c: c.kind == "delta" and c.scenario == sc

    us = _pick(configs, named.get("static"), uwb("static"), lambda c: c.stats.p999)
    um = _pick(configs, named.get("mobile"), uwb("mobile"), lambda c: c.stats.p999)
    ds = _pick(configs, named.get("static_delta"), delta("static"), lambda c: c.stats.max)
    dm = _pick(configs, named.get("mobile_delta"), delta("mobile"), lambda c: c.stats.max)
    if us is None or um is None or ds is None or dm is None:
        return None
    lv = (99.9, 90.0, 50.0)
    return safety_margins({x: us.experimental_percentile(x) for x in lv},
                          {x: um.experimental_percentile(x) for x in lv},
                          ds.stats.max, dm.stats.max,
                          sources={"static": us.name, "mobile": um.name,
                                   "static_delta": ds.name, "mobile_delta": dm.name})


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
            say(f"reading {camp.sources[name].path.name}")
            cache[name] = read_source(camp, name)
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
                                   add_errors(df), {**excl, **e2}, extent, st.min_error_m)
    for mo in camp.mobile:
        say(f"aligning {mo.name}")
        df, excl = _prepare(camp, mo, source)
        if mo.route is not None:
            df, e2 = align_route(df, route_of(mo, points), points)
        else:
            assert mo.reference is not None
            r = mo.reference
            traj = read_trajectory(r.path, columns=r.columns, time_unit=r.time_unit,
                                   length_unit=r.length_unit, offset_s=r.offset_s)
            df, e2 = align_trajectory(df, traj, mo.max_gap_s, points)
        aligned[mo.name] = df
        results[mo.name] = _finish(mo.name, mo.label, "mobile", camp.sources[mo.source].system,
                                   add_errors(df), {**excl, **e2}, extent, mo.min_error_m)
    kinds = {c.name: "static" for c in camp.static} | {c.name: "mobile" for c in camp.mobile}
    for de in camp.delta:
        say(f"computing delta {de.name}")
        results[de.name] = _delta(camp, de, kinds, aligned)
    order = camp.configuration_names
    return points, tuple(results[n] for n in order), {k: v[1] for k, v in cache.items()}


def read_source(camp: Campaign, name: str, *, fuse: bool = True
                ) -> tuple[pd.DataFrame, ReadMeta]:
    """Read one source of a campaign: the reader, the clock offset, and the camera fusion
    when the source names a calibration (``cameras = "cameras.json"``; ``fuse=False`` keeps
    every camera's detections). Detections fusion leaves out are counted in
    ``meta.skipped`` (``other_camera``; ``best_camera_missing`` frames in the notes)."""
    spec = camp.sources[name]
    df, meta = read_positions(spec.format, str(spec.path), system=spec.system,
                              source_name=name, **dict(spec.options))
    if len(spec.paths) > 1:  # a glob: the files in name order, as one source
        more = [read_positions(spec.format, str(p), system=spec.system, source_name=name,
                               **dict(spec.options)) for p in spec.paths[1:]]
        df, meta = _concat_reads([(df, meta), *more])
    if spec.offset_s:
        df["t_s"] = df["t_s"] + spec.offset_s
    if fuse and spec.cameras is not None:
        from rtls_eval.camera import Calibration
        from rtls_eval.camera import fuse as fuse_cameras

        cal = Calibration.from_json(spec.cameras)
        frame_s = camp.cameras.frame_s if camp.cameras is not None else 0.04
        fused, counts = fuse_cameras(df, cal, frame_s=frame_s)
        skipped = dict(meta.skipped)
        if len(df) - len(fused):
            skipped["other_camera"] = len(df) - len(fused)
        notes = (*meta.notes, f"camera fusion ({spec.cameras.name}): {counts['frames']} "
                 f"frames, {counts['fused']} fused, {counts['best_camera_missing']} without "
                 f"a detection of the best camera, {counts['no_candidate']} without a "
                 "candidate")
        meta = replace(meta, rows=len(fused), skipped=skipped, notes=notes)
        df = fused
    return df, meta


def _concat_reads(reads: list[tuple[pd.DataFrame, ReadMeta]]
                  ) -> tuple[pd.DataFrame, ReadMeta]:
    """Several files of one source as one frame (time-sorted) and one meta."""
    from rtls_eval.io.tabular import labels

    frames = [d for d, _ in reads]
    df = pd.concat(frames, ignore_index=True)
    for c in ("system", "id", "camera"):
        if c in df.columns and not isinstance(df[c].dtype, pd.CategoricalDtype):
            df[c] = labels(df[c].astype(str))
    df = df.sort_values("t_s", kind="stable").reset_index(drop=True)
    skipped: dict[str, int] = {}
    for _, m in reads:
        for k, v in m.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
    metas = [m for _, m in reads]
    meta = ReadMeta(format=metas[0].format, path=", ".join(m.path for m in metas),
                    lines_read=sum(m.lines_read for m in metas), rows=len(df),
                    skipped=skipped, notes=tuple(n for m in metas for n in m.notes))
    return df, meta


def _prepare(
    camp: Campaign, spec: StaticSpec | MobileSpec,
    source: Callable[[str], tuple[pd.DataFrame, ReadMeta]],
) -> tuple[pd.DataFrame, dict[str, int]]:
    df, meta = source(spec.source)
    df, e = select_samples(df, camp.sources[spec.source].ids, spec.window)
    return df, {**meta.skipped, **e}


def select_samples(df: pd.DataFrame, ids: tuple[str, ...] | None, window: Any
                   ) -> tuple[pd.DataFrame, dict[str, int]]:
    """A source's id filter and a configuration's evaluation window, with the counts of
    the samples they leave out (``other_id``, ``outside_window``)."""
    excl: dict[str, int] = {}
    df, e = filter_ids(df, ids)
    excl.update(e)
    df, e = apply_window(df, window)
    excl.update(e)
    return df, excl


def route_of(mo: MobileSpec, points: pd.DataFrame) -> Route:
    """The GT route of a mobile configuration (file of passage times or constant speed)."""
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
    excluded: dict[str, int], extent: float, min_error_m: float | None = None,
    scenario: str | None = None,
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
                               points=summarize_by_point(df, value), data=df,
                               scenario=scenario or kind, min_error_m=min_error_m)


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
        missing = set(map(str, pd.unique(b["point"]))) ^ set(map(str, pd.unique(a["point"])))
        excl = {"points_not_in_both": len(missing)} if missing else {}
    else:
        df, excl = mobile_delta(a, b, de.max_gap_s)
    return _finish(de.name, de.label, "delta", "cv-uwb", df, excl, extent, de.min_error_m, ka)


@dataclass(frozen=True)
class CameraEvaluation:
    """Per-camera accuracy, Algorithm 1 per GT point, fused CV vs the averaging baseline.

    Attributes
    ----------
    configuration
        The static configuration evaluated.
    calibration
        Per-point statistics, candidates and c_best (:class:`rtls_eval.camera.Calibration`).
    errors
        Aligned raw detections of every camera (``camera, point, error_m`` ...).
    fused, baseline
        Error statistics [m] of the fused stream and of per-frame averaging.
    fusion_counts
        Frames, fused detections, frames without the best camera or without a candidate.
    """

    configuration: str
    calibration: Any
    errors: pd.DataFrame = field(repr=False)
    fused: SummaryStats
    baseline: SummaryStats
    fusion_counts: Mapping[str, int]
    fused_points: Mapping[str, SummaryStats] = field(default_factory=dict)
    baseline_points: Mapping[str, SummaryStats] = field(default_factory=dict)

    def table(self) -> pd.DataFrame:
        """Per point: each camera's d_avg / SD [cm] and numel, candidates and c_best."""
        st = self.calibration.stats
        wide = st.pivot(index="point", columns="camera",
                        values=["d_avg_m", "d_sd_m", "numel"])
        out = pd.DataFrame(index=self.calibration.points["point"])
        for cam in sorted(st["camera"].unique()):
            out[f"{cam} d_avg [cm]"] = wide["d_avg_m"].get(cam) * 100
            out[f"{cam} SD [cm]"] = wide["d_sd_m"].get(cam) * 100
            out[f"{cam} n"] = wide["numel"].get(cam)
        pts = self.calibration.points.set_index("point")
        out["candidates"] = pts["candidates"].str.replace(";", ", ")
        out["c_best"] = pts["c_best"]
        out["reason"] = pts["reason"]
        return out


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
    from rtls_eval.camera import Thresholds, baseline_average, calibrate, fuse

    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    points = read_points(camp.points_path, columns=camp.points_columns,
                         length_unit=camp.points_length_unit)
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
    frame_s = spec.frame_s if spec is not None else 0.04
    fused_raw, counts = fuse(raw, cal, frame_s=frame_s)
    fused, _ = align_static(fused_raw, windows, points)
    base = baseline_average(raw, frame_s=frame_s)
    base, _ = align_static(base, windows, points)

    def stats_of(df: pd.DataFrame) -> SummaryStats:
        return SummaryStats.from_values(df["error_m"].to_numpy(), df["dx_m"].to_numpy(),
                                        df["dy_m"].to_numpy())

    fused, base = add_errors(fused), add_errors(base)
    return CameraEvaluation(configuration=chosen.name, calibration=cal, errors=aligned,
                            fused=stats_of(fused), baseline=stats_of(base),
                            fusion_counts=counts, fused_points=summarize_by_point(fused),
                            baseline_points=summarize_by_point(base))
