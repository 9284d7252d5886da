"""The Dask engine: ``rtls-eval fit STORE/campaign.toml --engine dask``.

The same pipeline as :func:`rtls_eval.pipeline.evaluate`, on a Parquet store
(:mod:`rtls_eval.store`) read with ``dask.dataframe``, one partition per Parquet part:

- every partition is prepared (clock offset, camera fusion, id filter, evaluation window)
  and aligned where it is — static windows and routes are small and travel with the task;
  samples need no neighbours for either. A mobile CV–UWB delta interpolates ``a`` at the
  times of a partition of ``b`` from the rows of ``a`` in that partition's time span
  widened on both sides (read with a Parquet filter), and classifies gaps against ``a``'s
  global span, so no sample loses its neighbours at a partition boundary;
- each partition returns an :class:`~rtls_eval.models.summary.ErrorSummary` (exact sums
  and a sparse 1 µm histogram, overall and per GT point), merged by a tree reduction;
- the client fits the Gamma models from the merged sufficient statistics (exact), the
  GT-point block bootstrap from per-point sufficient statistics (exact, the same random
  draws as in memory), and the percentiles, GOF and model comparison from the histogram
  (bounds in :mod:`rtls_eval.models.summary`). The time-block bootstrap of a mobile
  configuration needs its series in time order: up to ``series_limit`` samples (16 bytes
  each) it comes to the client and the interval equals the in-memory one; above, there is
  no interval and a warning says so.

Not written: the per-sample errors files (the samples stay on the workers); ``tau_int`` of
the static intervals is not computed. The figures are drawn from the histograms and a
sample of positions. Memory per worker is one partition and its summary.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.exceptions import AlignmentError, InputError, RtlsEvalError
from rtls_eval.models.summary import (
    DEFAULT_WIDTH_M,
    ErrorSummary,
    Histogram,
    gof_from_histogram,
    skewness,
    summarize,
    summary_stats,
)
from rtls_eval.pipeline import (
    COMPARE_MAX_N,
    DEFAULT_LEVELS,
    CampaignResult,
    ConfigurationResult,
    config_rng,
    safety_from,
)

Progress = Callable[..., None]

#: Positions kept per partition for the scatter figures (every sample is in the statistics).
SAMPLE_PER_PART = 2000
#: Largest mobile configuration whose error series comes to the client [samples].
SERIES_LIMIT = 50_000_000


@dataclass(frozen=True)
class DistributedConfigurationResult(ConfigurationResult):
    """A configuration evaluated by the Dask engine: its summary instead of its samples."""

    summary: ErrorSummary | None = field(default=None, repr=False)

    @property
    def values_m(self) -> np.ndarray:
        """Not kept by the distributed engine."""
        raise RtlsEvalError(f"{self.name}: per-sample values are not kept by the Dask engine "
                            "(use the in-memory engine, or the summary's histogram)")

    @property
    def sorted_m(self) -> np.ndarray:
        """Not kept by the distributed engine."""
        return self.values_m

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted values at ``ranks`` from the histogram (bin centres, within 1 bin)."""
        assert self.summary is not None
        return self.summary.hist.order_statistic(np.asarray(ranks, dtype=np.int64))

    def experimental_percentile(self, level: float) -> float:
        """Percentile from the merged histogram (within its bin width)."""
        assert self.summary is not None
        return float(self.summary.hist.percentile([level])[0])


def _client(scheduler: str | None, workers: int) -> tuple[Any, Any]:
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None)
    return Client(cluster), cluster


# ---------------------------------------------------------------- partition work (workers)


def _prepare_part(df: pd.DataFrame, spec: dict[str, Any]) -> tuple[pd.DataFrame,
                                                                  dict[str, int]]:
    """What read_source and _prepare do to a source, on one partition."""
    from rtls_eval.pipeline import select_samples

    excl: dict[str, int] = {}
    df = df.reset_index(drop=True)
    for c in ("system", "id", "camera"):
        if c in df.columns and not isinstance(df[c].dtype, pd.CategoricalDtype):
            df[c] = df[c].astype(str).astype("category")
    if spec["offset_s"]:
        df["t_s"] = df["t_s"] + spec["offset_s"]
    if spec["calibration"] is not None and len(df):
        from rtls_eval.camera import Calibration, fuse

        fused, _ = fuse(df, Calibration.from_json(spec["calibration"]),
                        frame_s=spec["frame_s"])
        if len(df) - len(fused):
            excl["other_camera"] = len(df) - len(fused)
        df = fused
    df, e = select_samples(df, spec["ids"], spec["window"])
    return df, {**excl, **e}


def _align_part(df: pd.DataFrame, cfg: dict[str, Any]) -> tuple[pd.DataFrame,
                                                               dict[str, int]]:
    from rtls_eval.align import align_route, align_static, align_trajectory
    from rtls_eval.metrics import add_errors

    df, excl = _prepare_part(df, cfg["source"])
    if cfg["kind"] == "static":
        df, e = align_static(df, cfg["windows"], cfg["points"])
    elif cfg["route"] is not None:
        df, e = align_route(df, cfg["route"], cfg["points"])
    else:
        df, e = align_trajectory(df, cfg["trajectory"], cfg["max_gap_s"], cfg["points"])
    for k, v in e.items():
        excl[k] = excl.get(k, 0) + v
    return add_errors(df), excl


def _config_part(df: pd.DataFrame, cfg: dict[str, Any]) -> ErrorSummary:
    df, excl = _align_part(df, cfg)
    k = np.linspace(0, len(df) - 1, min(len(df), SAMPLE_PER_PART)).astype(np.int64)
    out = replace(_summarize_part(df, cfg, excl),
                  sample=df[["t_s", "x_m", "y_m"]].iloc[k].reset_index(drop=True))
    if cfg["kind"] == "mobile" and cfg["series_limit"]:
        out = _with_series(out, df["t_s"].to_numpy(), df["error_m"].to_numpy(),
                           cfg["series_limit"])
    return out


def _with_series(s: ErrorSummary, t: np.ndarray, e: np.ndarray, limit: int) -> ErrorSummary:
    return replace(s, series=(t, e) if e.size <= limit else None, series_limit=limit)


def _summarize_part(df: pd.DataFrame, cfg: dict[str, Any], excl: dict[str, int]
                    ) -> ErrorSummary:
    return summarize(df["error_m"].to_numpy(), df["point"].array,
                     dx=df["dx_m"].to_numpy(), dy=df["dy_m"].to_numpy(),
                     px=df["x_m"].to_numpy(), py=df["y_m"].to_numpy(),
                     t=df["t_s"].to_numpy(), width=cfg["width"], floor=cfg["min_error_m"],
                     excluded=excl)


def _mobile_delta_part(b_df: pd.DataFrame, a_parts: Sequence[str], cfg_a: dict[str, Any],
                       cfg_b: dict[str, Any], de: dict[str, Any]) -> ErrorSummary:
    """The mobile delta at the samples of one partition of b."""
    import pyarrow.parquet as pq

    from rtls_eval.align import OK, resample_positions

    b, _ = _align_part(b_df, cfg_b)  # b's own exclusions belong to its configuration
    if b.empty:
        return summarize(np.empty(0), None, width=de["width"])
    lo, hi = float(b["t_s"].min()), float(b["t_s"].max())
    pad = max(10.0, 2 * de["max_gap_s"])
    off = cfg_a["source"]["offset_s"]
    flt = [("t_s", ">=", lo - pad - off), ("t_s", "<=", hi + pad + off)]
    tabs = [pq.read_table(p, filters=flt) for p in a_parts]
    a_raw = pd.concat([t.to_pandas() for t in tabs], ignore_index=True)
    a_raw = a_raw.sort_values("t_s", kind="stable")
    a, _ = _align_part(a_raw, cfg_a)
    if de["a_id"] is not None:
        a = a[a["id"] == de["a_id"]]
    if de["b_id"] is not None:
        b = b[b["id"] == de["b_id"]]
    tb = b["t_s"].to_numpy()
    if len(a):
        xy, code = resample_positions(a, tb, de["max_gap_s"])
    else:
        xy, code = np.full((tb.size, 2), np.nan), np.ones(tb.size, dtype=np.int8)
    # outside a's local rows but inside its global span: a gap, as in memory
    a_lo, a_hi = de["a_span"]
    code = np.where((code == 1) & (tb >= a_lo) & (tb <= a_hi), 2, code)
    ok = code == OK
    d = np.hypot(xy[ok, 0] - b["x_m"].to_numpy()[ok], xy[ok, 1] - b["y_m"].to_numpy()[ok])
    excl: dict[str, int] = {}
    for reason, c in (("outside_a", 1), ("a_gap", 2)):
        n = int((code == c).sum())
        if n:
            excl[reason] = n
    out = summarize(d, b["point"].to_numpy()[ok], t=tb[ok], width=de["width"],
                    floor=de["min_error_m"], excluded=excl)
    if de["series_limit"]:
        out = _with_series(out, tb[ok], d, de["series_limit"])
    return out


def _tree_sum(items: list[Any]) -> Any:
    from dask import delayed

    while len(items) > 1:
        items = [delayed(operator.add)(items[i], items[i + 1]) if i + 1 < len(items)
                 else items[i] for i in range(0, len(items), 2)]
    return items[0]


# ---------------------------------------------------------------- driver (client)


def evaluate_dask(
    campaign: Campaign | str | Path,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    client: Any = None,
    models: bool = True,
    levels: tuple[float, ...] = DEFAULT_LEVELS,
    bootstrap: int = 1000,
    bootstrap_method: str = "block",
    compare: bool = True,
    seed: int = 0,
    width_m: float = DEFAULT_WIDTH_M,
    series_limit: int = SERIES_LIMIT,
    progress: Progress | None = None,
) -> CampaignResult:
    """Evaluate a store campaign on a Dask cluster (see the module notes).

    Parameters
    ----------
    campaign
        Manifest of a store (``rtls-eval ingest``): every source has ``format = "store"``.
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:8786``); None starts a
        ``LocalCluster`` of ``workers`` processes on 127.0.0.1.
    client
        An existing ``distributed.Client`` (takes precedence).
    models, levels, bootstrap, bootstrap_method, compare, seed
        As :func:`rtls_eval.pipeline.evaluate`.
    width_m
        Histogram bin width [m] (percentiles within it; GOF bound in
        :func:`rtls_eval.models.summary.gof_error_bound`).
    series_limit
        A mobile configuration (or mobile delta) of at most this many samples brings its
        error series (16 bytes a sample) to the client for the time-block bootstrap, which
        then equals the in-memory one; above it, no interval (a warning says so).

    Returns
    -------
    CampaignResult
        With :class:`DistributedConfigurationResult` configurations: the same results.json
        and tables as the in-memory engine (exact fields equal to rounding; approximate
        ones within their bound).
    """
    try:
        import dask.dataframe as dd
        import distributed  # noqa: F401
        from dask import delayed
    except ImportError as exc:
        raise RtlsEvalError(f"the Dask engine needs dask and distributed ({exc}): "
                            "pip install 'rtls-eval[dask]'") from None

    from rtls_eval.io.groundtruth import read_points, read_trajectory, read_windows
    from rtls_eval.pipeline import route_of
    from rtls_eval.store import read_store, source_parts

    say = progress or (lambda *_a: None)
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    bad = [n for n, s in camp.sources.items() if s.format != "store"]
    if bad:
        raise InputError(f"the Dask engine reads a Parquet store; source(s) {', '.join(bad)} "
                         "are not: run rtls-eval ingest CAMPAIGN --store DIR and fit "
                         "DIR/campaign.toml", path=camp.path, field=f"sources.{bad[0]}.format")
    points = read_points(camp.points_path, columns=camp.points_columns,
                         length_unit=camp.points_length_unit)
    frame_s = camp.cameras.frame_s if camp.cameras is not None else 0.04
    parts = {n: [str(p) for p in source_parts(s.path)] for n, s in camp.sources.items()}

    def src_spec(name: str, window: Any) -> dict[str, Any]:
        s = camp.sources[name]
        return {"offset_s": s.offset_s, "ids": s.ids, "window": window,
                "calibration": None if s.cameras is None else str(s.cameras),
                "frame_s": frame_s}

    cfgs: dict[str, dict[str, Any]] = {}
    for st in camp.static:
        cfgs[st.name] = {"kind": "static", "source": src_spec(st.source, st.window),
                         "windows": read_windows(st.windows, points, time_unit=st.time_unit),
                         "points": points, "width": width_m, "min_error_m": st.min_error_m,
                         "spec": st}
    for mo in camp.mobile:
        traj = None
        if mo.reference is not None:
            r = mo.reference
            traj = read_trajectory(r.path, columns=r.columns, time_unit=r.time_unit,
                                   length_unit=r.length_unit, offset_s=r.offset_s)
        cfgs[mo.name] = {"kind": "mobile", "source": src_spec(mo.source, mo.window),
                         "route": route_of(mo, points) if mo.route is not None else None,
                         "trajectory": traj, "max_gap_s": mo.max_gap_s, "points": points,
                         "width": width_m, "min_error_m": mo.min_error_m,
                         "series_limit": series_limit if bootstrap and models else 0,
                         "spec": mo}

    own = None
    if client is None:
        client, own = _client(scheduler, workers)
    try:
        say("computing on the Dask cluster")
        # what the tasks need of each configuration (its spec stays on the client)
        work = {n: {k: v for k, v in cfg.items() if k != "spec"} for n, cfg in cfgs.items()}

        def compute(graphs: dict[str, Any]) -> dict[str, ErrorSummary]:
            if not graphs:
                return {}
            keys = list(graphs)
            futures = client.compute([graphs[k] for k in keys])
            return dict(zip(keys, client.gather(futures), strict=True))

        summaries = compute({
            name: _tree_sum([delayed(_config_part)(p, work[name]) for p in dd.read_parquet(
                parts[cfg["spec"].source], split_row_groups=False).to_delayed()])
            for name, cfg in cfgs.items()})
        kinds = {c.name: "static" for c in camp.static} | {c.name: "mobile"
                                                           for c in camp.mobile}
        # Mobile deltas second: a's time span comes from its configuration's summary.
        deltas: dict[str, Any] = {}
        for de in camp.delta:
            if kinds[de.a] != "mobile":
                continue
            a_tot = summaries[de.a].total
            d = {"max_gap_s": de.max_gap_s, "a_id": de.a_id, "b_id": de.b_id,
                 "a_span": (a_tot.tmin, a_tot.tmax), "width": width_m,
                 "min_error_m": de.min_error_m,
                 "series_limit": series_limit if bootstrap and models else 0}
            a_parts = parts[cfgs[de.a]["spec"].source]
            ddf = dd.read_parquet(parts[cfgs[de.b]["spec"].source], split_row_groups=False)
            deltas[de.name] = _tree_sum([delayed(_mobile_delta_part)(
                p, a_parts, work[de.a], work[de.b], d) for p in ddf.to_delayed()])
        summaries.update(compute(deltas))
    finally:
        if own is not None:
            client.close()
            own.close()

    say("building the results")
    metas = {n: read_store(s.path, system=s.system, source_name=n)[1]
             for n, s in camp.sources.items()}
    extent = camp.site_extent_m or max(float(np.hypot(np.ptp(points["x_m"]),
                                                      np.ptp(points["y_m"]))), 10.0)
    results: dict[str, ConfigurationResult] = {}
    order_pts = [str(p) for p in points["point"]]
    for name, cfg in cfgs.items():
        spec = cfg["spec"]
        s = summaries[name]
        skipped = dict(metas[spec.source].skipped)
        results[name] = _result(name, spec.label, cfg["kind"],
                                camp.sources[spec.source].system, s, skipped, extent,
                                spec.min_error_m, None, order_pts)
    for de in camp.delta:
        if kinds[de.a] == "static":
            results[de.name] = _static_delta(de, summaries[de.a], summaries[de.b], order_pts)
        else:
            results[de.name] = _result(de.name, de.label, "delta", "cv-uwb",
                                       summaries[de.name], {}, 1e9, de.min_error_m, "mobile",
                                       order_pts)
    configs = tuple(results[n] for n in camp.configuration_names)
    safety = None
    if models:
        configs = tuple(_fit(c, levels=levels, bootstrap=bootstrap, method=bootstrap_method,
                             compare=compare, rng=config_rng(seed, c.name), say=say)
                        for c in configs)
        safety = safety_from(configs, camp.safety)
    notes = ["Dask engine: no per-sample errors files (the samples stay on the workers); "
             "figures drawn from the histograms and a sample of positions"]
    if bootstrap and models:
        for c in configs:
            if c.scenario == "mobile" and c.ci is None:
                notes.append(f"Dask engine: no time-block bootstrap interval for {c.name!r} "
                             f"({c.n:,} samples; the series comes to the client up to "
                             f"series_limit = {series_limit:,})")
    return CampaignResult(campaign=camp, points=points, configurations=configs,
                          sources=metas, warnings=tuple(notes), safety=safety)


def _ordered(points: dict[str, Any], order: list[str]) -> dict[str, Any]:
    rank = {p: i for i, p in enumerate(order)}
    return dict(sorted(points.items(), key=lambda kv: rank.get(kv[0], len(rank))))


def _result(name: str, label: str, kind: str, system: str, s: ErrorSummary,
            skipped: dict[str, int], extent: float, min_error_m: float | None,
            scenario: str | None, order: list[str]) -> DistributedConfigurationResult:
    import warnings

    from rtls_eval.exceptions import InputWarning

    if s.total.n == 0:
        why = ", ".join(f"{k}={v}" for k, v in {**skipped, **s.excluded}.items()) \
            or "the source has no samples"
        raise AlignmentError(f"configuration {name!r} has no usable sample ({why})")
    stats = summary_stats(s.total, s.hist)
    if stats.median > extent:
        warnings.warn(f"configuration {name!r}: median error {stats.median:.3g} m exceeds "
                      f"the site's extent ({extent:.3g} m); is a length_unit wrong?",
                      InputWarning, stacklevel=2)
    pts = {p: summary_stats(m, h) for p, (m, h) in _ordered(s.points, order).items()}
    data = s.sample if s.sample is not None else pd.DataFrame(columns=["t_s", "x_m", "y_m"])
    return DistributedConfigurationResult(
        name=name, label=label, kind=kind, system=system, n=s.total.n,
        excluded={**skipped, **s.excluded}, stats=stats, points=pts,
        data=data, scenario=scenario or kind, min_error_m=min_error_m, summary=s)


def _static_delta(de: Any, a: ErrorSummary, b: ErrorSummary, order: list[str]
                  ) -> ConfigurationResult:
    """Distance between per-point mean positions, from the summaries' exact sums: the
    in-memory computation on the same 11 or so values."""
    from rtls_eval.pipeline import _finish

    rows = []
    for p in [q for q in order if q in b.points and q in a.points]:
        ma, mb = a.points[p][0], b.points[p][0]
        rows.append((mb.t / mb.n, p, math.hypot(ma.x / ma.n - mb.x / mb.n,
                                                ma.y / ma.n - mb.y / mb.n)))
    missing = set(a.points) ^ set(b.points)
    names = [r[1] for r in rows]
    df = pd.DataFrame({"t_s": np.array([r[0] for r in rows], dtype="float64"),
                       "point": pd.Categorical(names, categories=names),
                       "delta_m": np.array([r[2] for r in rows], dtype="float64")})
    excl = {"points_not_in_both": len(missing)} if missing else {}
    return _finish(de.name, de.label, "delta", "cv-uwb", df, excl, 1e9, de.min_error_m,
                   "static")


def _fit(cfg: ConfigurationResult, *, levels: tuple[float, ...], bootstrap: int, method: str,
         compare: bool, rng: np.random.Generator, say: Progress) -> ConfigurationResult:
    """fit_configuration on a summary."""
    from rtls_eval.exceptions import FitError
    from rtls_eval.models.bootstrap import bootstrap_gamma, jackknife_blocks
    from rtls_eval.models.compare import compare_models
    from rtls_eval.models.gamma import GammaSuffStats, fit_from_stats
    from rtls_eval.pipeline import fit_configuration

    if not isinstance(cfg, DistributedConfigurationResult):  # the static delta: in memory
        return fit_configuration(cfg, levels=levels, bootstrap=bootstrap, method=method,
                                 compare=compare, rng=rng, progress=say)
    s = cfg.summary
    assert s is not None
    m = s.total
    say(f"fitting {cfg.name}")
    if m.vmin <= 0 and not cfg.min_error_m:
        raise FitError(f"configuration {cfg.name!r}: errors of {cfg.name!r} contain zeros; "
                       "set min_error_m in its manifest table")
    g = fit_from_stats(GammaSuffStats(m.n, m.g1, m.glog))
    hist = s.hist
    if cfg.min_error_m:
        hist = _floor_hist(hist, cfg.min_error_m)
    extra: dict[str, Any] = dict(gof_from_histogram(hist, g.shape, g.scale))
    extra.update(skewness_sample=skewness(m), n_floored=m.n_floored, min_error=cfg.min_error_m)
    g = replace(g, **extra)
    ci = None
    if bootstrap > 0 and s.series is not None:
        # the series in the in-memory engine's order (time, stably): the same interval
        order = np.argsort(s.series[0], kind="stable")
        vv = s.series[1][order]
        if cfg.min_error_m:
            vv = np.maximum(vv, cfg.min_error_m)
        try:
            ci = bootstrap_gamma(vv, blocks=None, method=method, n_resamples=bootstrap,
                                 rng=rng)
        except FitError:
            ci = None
    elif bootstrap > 0 and (cfg.kind == "static" or method == "iid"):
        if method == "iid":
            ci = None  # the iid resampling needs the values
        else:
            # blocks in GT-point order, as the in-memory engine's point codes
            st = np.array([[s.points[p][0].n, s.points[p][0].g1, s.points[p][0].glog]
                           for p in cfg.points], dtype=float)
            var = (m.g2 - m.g1 * m.g1 / m.n) / (m.n - 1)
            try:
                ci = jackknife_blocks(st, m.n, var)
            except FitError:
                ci = None
    fits: tuple[Any, ...] = ()
    n_used = 0
    if compare:
        say(f"comparing models for {cfg.name}")
        step = max(1, math.ceil(m.n / COMPARE_MAX_N))
        ranks = np.arange(0, m.n, step)
        sub = hist.order_statistic(ranks)
        n_used = int(sub.size)
        fits = tuple(compare_models(sub))
    return replace(cfg, gamma=g, ci=ci, models=fits, models_n=n_used, levels=tuple(levels))


def _floor_hist(h: Histogram, floor: float) -> Histogram:
    """The histogram of the values raised to ``floor``."""
    fb = int(np.floor(floor / h.width))
    b = np.maximum(h.bins, fb)
    u, inv = np.unique(b, return_inverse=True)
    return Histogram(h.width, u, np.bincount(inv, weights=h.counts).astype(np.int64))
