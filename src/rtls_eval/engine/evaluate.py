"""The one evaluation driver: plan -> reduce (an engine) -> finish -> fit.

:func:`evaluate` is what the CLI, the notebooks and the report call. Only the reduction
depends on the engine; the plan (:mod:`rtls_eval.engine.plan`) and the finish and fit
(:mod:`rtls_eval.engine.fit`) are written once.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.align import OK, resample_positions
from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.choices import EngineName
from rtls_eval.config import MobileConfiguration
from rtls_eval.engine.base import Engine, Reduction
from rtls_eval.engine.fit import (
    BootstrapMethod,
    config_rng,
    finish,
    fit_configuration,
    safety_from,
    table5_levels,
)
from rtls_eval.engine.fit import bootstrap_method as parse_bootstrap_method
from rtls_eval.engine.memory import MemoryEngine, read_source
from rtls_eval.engine.plan import ConfigurationPlan, DeltaPlan, Plan, make_plan
from rtls_eval.engine.registration import (
    FrameTransform,
    estimate_frame,
    estimate_registration,
)
from rtls_eval.engine.steps import (
    align_configuration,
    check_one_target,
    pick_id,
    target_positions,
)
from rtls_eval.exceptions import FitError, InputError, InputWarning, quote
from rtls_eval.memory import release_free_memory
from rtls_eval.metrics import point_position_sums
from rtls_eval.models.bootstrap import MC_ERROR_NOTE
from rtls_eval.results import DEFAULT_LEVELS, CampaignResult, ConfigurationResult, ErrorsHook
from rtls_eval.schema import Progress, no_progress


def get_engine(name: str | EngineName | Engine, **options: Any) -> Engine:
    """The engine called ``name``, configured with ``options``.

    Parameters
    ----------
    name
        "memory" (no options) or "dask" (``scheduler``, ``workers``, ``client``,
        ``width_m``, ``series_limit``; see :class:`rtls_eval.engine.dask.DaskEngine`), or an
        engine object (anything with ``name`` and ``reduce``; no options).

    Raises
    ------
    InputError
        Unknown engine, or options the engine does not take.
    RtlsEvalError
        The Dask engine without dask installed.
    """
    if not isinstance(name, str):
        bad = [k for k, v in options.items() if v is not None]
        if bad:
            raise InputError(f"options {', '.join(bad)} are for a named engine; configure "
                             "the engine object instead", field=bad[0])
        return name
    try:
        which = EngineName(name)
    except ValueError:
        raise InputError(f"unknown engine {name!r}; allowed: "
                         f"{', '.join(e.value for e in EngineName)}", field="engine") from None
    if which is EngineName.memory:
        bad = [k for k, v in options.items() if v is not None]
        if bad:
            raise InputError(f"the memory engine takes no option {', '.join(bad)} (those are "
                             "the Dask engine's)", field=bad[0])
        return MemoryEngine()
    from rtls_eval.engine.dask import DaskEngine  # dask is an optional, heavy extra

    return DaskEngine(**{k: v for k, v in options.items() if v is not None})


def evaluate(
    campaign: Campaign | str | Path,
    *,
    engine: str | EngineName | Engine = EngineName.memory,
    models: bool = True,
    levels: tuple[float, ...] = DEFAULT_LEVELS,
    bootstrap: int = 1000,
    bootstrap_method: str | BootstrapMethod = BootstrapMethod.block,
    compare: bool = True,
    seed: int = 0,
    progress: Progress | None = None,
    on_errors: ErrorsHook | None = None,
    **engine_options: Any,
) -> CampaignResult:
    """Evaluate every configuration of a campaign.

    Parameters
    ----------
    campaign
        A :class:`~rtls_eval.campaign.Campaign` or the path of its manifest.
    engine
        "memory" (every sample kept, exact), "dask" (a Parquet store from ``rtls-eval
        ingest`` on a Dask cluster; mergeable summaries), or an :class:`Engine` object.
    models
        Fit the Gamma models (Tables 4-6). False: errors and statistics only (Table 3).
    levels
        Percentile levels of Table 5 [%]; 99.9 and 90 are always included.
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
    on_errors
        Called with each configuration's (and delta's) name and :class:`ErrorData` as soon
        as the engine has it (engines that keep per-sample rows); it is the one the result
        holds. :class:`rtls_eval.output.writers.RunWriter` writes the errors
        files this way while the rest is evaluated.
    **engine_options
        Passed to the engine (:func:`get_engine`).

    Returns
    -------
    CampaignResult

    Raises
    ------
    InputError
        Bad files, manifest or options.
    AlignmentError
        A configuration has no usable sample.

    A configuration whose errors cannot be modelled (e.g. exact zeros without
    ``min_error_m``) has no model and says why in ``fit_error``; the others are fitted.
    """
    meth = parse_bootstrap_method(bootstrap_method)
    lv = table5_levels(levels)
    if bootstrap < 0:
        raise InputError(f"bootstrap must be >= 0, got {bootstrap}", field="bootstrap")
    say = progress or no_progress
    eng = get_engine(engine, **engine_options)
    camp = campaign if isinstance(campaign, Campaign) else load_campaign(campaign)
    failure: Exception | None = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", InputWarning)
        try:
            say("reading ground truth")
            plan = make_plan(camp)
            plan, registration = register(plan, progress=say)
            hook = {} if on_errors is None else {"on_errors": on_errors}
            red = eng.reduce(plan, keep_series=models and bootstrap > 0, progress=say, **hook)
            configs = _finish_all(plan, red)
        except Exception as exc:
            failure = exc
    if failure is not None:  # what was read before the failure often says why it failed
        for w in caught:  # (naive times read as UTC, skipped rows): shown, not dropped
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        raise failure
    collected = [str(w.message) for w in caught]
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    safety = None
    if models:
        fitted = []
        for c in configs:
            # what the errors and the last fit freed goes back before the next fit (its
            # temporaries are not the same sizes): the run's peak is a fit's, not a heap's
            release_free_memory()
            fitted.append(_fit_or_record(c, levels=lv, bootstrap=bootstrap, method=meth,
                                         compare=compare, rng=config_rng(seed, c.name),
                                         progress=say))
        configs = tuple(fitted)
        safety = safety_from(configs, camp.safety)
    notes = [*collected, *red.notes]
    for c in configs:  # what a configuration lacks, once, in the campaign's warnings too
        notes.extend(n for n in c.notes if n not in notes)
    mc = mc_error_note(configs)
    if mc:
        notes.append(mc)
    return CampaignResult(campaign=camp, points=plan.points, configurations=configs,
                          sources=red.sources, warnings=tuple(notes), safety=safety,
                          engine=eng.name, registration=registration)


def mc_error_note(configs: tuple[ConfigurationResult, ...]) -> str:
    """One line naming the configurations whose simulated 95% intervals carry a Monte Carlo
    error above :data:`~rtls_eval.models.bootstrap.MC_ERROR_NOTE` of their width (empty
    when none does), with the simulated series that would bring it under."""
    worst = []
    for c in configs:
        ci = c.ci
        if ci is None or not ci.mc_error:
            continue
        err = max(ci.mc_error.values())
        if err > MC_ERROR_NOTE:
            need = ci.n_resamples * (err / MC_ERROR_NOTE) ** 2
            worst.append((c.name, err, ci.n_resamples, need))
    if not worst:
        return ""
    need = max(w[3] for w in worst)
    return ("Monte Carlo error of the simulated 95% intervals, as a share of their width "
            "(it falls as 1/sqrt(series)): "
            + ", ".join(f"{quote(n)} {e:.1%} ({m:,} series)" for n, e, m, _ in worst)
            + f"; under {MC_ERROR_NOTE:.0%} takes about {math.ceil(need / 1000) * 1000:,} "
            "(--bootstrap)")


def _fit_or_record(c: ConfigurationResult, **kw: Any) -> ConfigurationResult:
    """The fitted configuration, or, when its errors cannot be modelled, the configuration
    without a model and with the reason (``fit_error``): one failed fit does not lose the
    others, Table 3 or the files."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fitted = fit_configuration(c, **kw)
    except FitError as exc:
        msg = str(exc)
        return dataclasses.replace(c, fit_error=msg, notes=(*c.notes, f"no model: {msg}"))
    numerical = []
    for w in caught:  # numpy's warnings say nothing of the configuration: they now do
        if issubclass(w.category, RuntimeWarning):
            if str(w.message) not in numerical:
                numerical.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    for text in numerical:
        warnings.warn(f"configuration {quote(c.name)}: numerical warning while fitting: "
                      f"{text}", InputWarning, stacklevel=2)
    return fitted


def register(plan: Plan, *, progress: Progress = no_progress) -> tuple[Plan, dict[str, Any]]:
    """Estimate what the manifest asks to estimate before evaluating: clock offsets of
    sources (``offset_s = "estimate"``) and frame transforms of configurations
    (``align = "se2" | "sim2"``); see :mod:`rtls_eval.engine.registration`.

    Returns
    -------
    (Plan, dict)
        The plan with the offsets and transforms applied, and what was estimated (for
        results.json; empty when nothing was asked).

    Raises
    ------
    InputError
        A source to estimate with no mobile configuration of one target against a
        reference or route, a reference that does not move, no overlap in the bracket.
    """
    camp = plan.campaign
    offsets: dict[str, Any] = {}
    frames: dict[str, Any] = {}
    joint: dict[str, FrameTransform] = {}  # frames estimated with their source's offset
    sources = dict(plan.sources)
    for name, spec in camp.sources.items():
        if not spec.estimate_offset:
            continue
        ref: pd.DataFrame | None = None
        if spec.offset_against is not None:  # the other system of a mobile delta
            cfg, ref, against = _delta_reference(plan, name, camp.sources,
                                                 spec.offset_against)
        else:
            found = next((c for c in plan.configurations if c.source == name
                          and isinstance(c.configuration, MobileConfiguration)), None)
            if found is None:
                raise InputError(f"source {quote(name)}: offset_s = \"estimate\" needs a "
                                 "[[mobile]] configuration of this source with a reference "
                                 "or a route (or offset_against = \"<mobile delta>\")",
                                 path=camp.path, field=f"sources.{name}.offset_s")
            cfg, against = found, found.name
        progress(f"estimating the clock offset of {name}")
        df, _ = read_source(camp, name, plan=plan)
        # in the system's own axes: a frame asked for is estimated with the offset
        df, _ = target_positions(df, dataclasses.replace(cfg, frame=None), plan.sources[name])
        if cfg.trajectory is not None and "id" in cfg.trajectory.columns:
            bodies = cfg.trajectory["id"].nunique()
            raise InputError(f"source {quote(name)}: its reference holds {bodies} bodies (an "
                             "id column mapped in its columns), and the clock offset can be "
                             "estimated against a reference of one body only; estimate it "
                             "on a configuration whose reference has one body, or give "
                             "offset_s as a number", path=camp.path,
                             field=f"sources.{name}.offset_s")
        check_one_target(df, cfg)
        if ref is None:
            ref = (cfg.trajectory if cfg.trajectory is not None else pd.DataFrame(
                {"t_s": cfg.route.t_s, "x_m": cfg.route.xy_m[:, 0],
                 "y_m": cfg.route.xy_m[:, 1]}) if cfg.route is not None else None)
        assert ref is not None
        # a route's points are vertices, interpolated across as the alignment does
        gap = math.inf if cfg.route is not None and cfg.trajectory is None else (
            cfg.max_gap_s or 1.0)
        jointly = cfg.align if spec.offset_against is None else "none"
        est, frame = estimate_registration(
            df, ref, source=name, configuration=against, bracket_s=spec.offset_bracket_s,
            measure=spec.offset_measure, max_gap_s=gap, frame=jointly, axes=cfg.axes)
        if frame is not None:
            joint[cfg.name] = frame
        for flag in est.flags:
            warnings.warn(f"source {quote(name)}: clock offset: {flag}", InputWarning,
                          stacklevel=2)
        offsets[name] = est.to_dict()
        sources[name] = dataclasses.replace(sources[name],
                                            offset_s=sources[name].offset_s + est.offset_s)
    plan = dataclasses.replace(plan, sources=sources)
    reads: dict[str, pd.DataFrame] = {}  # each source read once for the frames
    configs = []
    for cfg in plan.configurations:
        if cfg.align != "none":  # static and mobile (a detection has no frame of its own)
            progress(f"registering the frame of {cfg.name}")
            tr = joint.get(cfg.name)
            if tr is None:  # from the system's own axes (estimate_frame applies ``axes``)
                own = _aligned(plan, reads, dataclasses.replace(cfg, frame=None))
                tr = estimate_frame(own, cfg.align, cfg.axes)
            for flag in tr.flags:
                warnings.warn(f"configuration {quote(cfg.name)}: frame: {flag}", InputWarning,
                              stacklevel=2)
            frames[cfg.name] = {**tr.to_dict(), "with_offset": cfg.name in joint}
            cfg = dataclasses.replace(cfg, frame=tr)
        configs.append(cfg)
    plan = dataclasses.replace(plan, configurations=tuple(configs))
    deltas = []
    for de in plan.deltas:
        if de.align != "none":
            progress(f"registering the frame of {de.a} to {de.b}")
            tr = _delta_frame(plan, de, reads)
            for flag in tr.flags:
                warnings.warn(f"delta {quote(de.name)}: frame: {flag}", InputWarning,
                              stacklevel=2)
            frames[de.name] = tr.to_dict()
            de = dataclasses.replace(de, frame=tr)
        deltas.append(de)
    plan = dataclasses.replace(plan, deltas=tuple(deltas))
    out: dict[str, Any] = {}
    if offsets:
        out["offsets"] = offsets
    if frames:
        out["frames"] = frames
    return plan, out


def _delta_reference(plan: Plan, name: str, specs: Any, delta: str
                     ) -> tuple[ConfigurationPlan, pd.DataFrame, str]:
    """``offset_against = delta``: the source's configuration in that mobile delta, and
    the other system's aligned positions (``t_s, x_m, y_m``) as the reference (the clock
    of one system relative to the other's, what the CV-UWB difference depends on).

    Raises
    ------
    InputError
        No such mobile delta with this source, or the other system's offset is itself to
        be estimated.
    """
    by_name = {c.name: c for c in plan.configurations}
    for de in plan.deltas:
        if de.scenario != "mobile" or de.name != delta:
            continue
        for mine, other, other_id in ((de.a, de.b, de.b_id), (de.b, de.a, de.a_id)):
            if by_name[mine].source != name:
                continue
            oc = by_name[other]
            if specs[oc.source].estimate_offset:
                raise InputError(f"sources {quote(name)} and {quote(oc.source)}: both clock "
                                 "offsets are to be estimated against each other; give one "
                                 "of them as a number", field=f"sources.{name}.offset_s")
            ref = pick_id(_aligned(plan, {}, oc), other_id, de.name,
                          "a" if other == de.a else "b")
            ref = ref.sort_values("t_s", kind="stable").drop_duplicates("t_s")
            return by_name[mine], ref[["t_s", "x_m", "y_m"]].reset_index(drop=True), de.name
    raise InputError(f"source {quote(name)}: offset_against names {quote(delta)}, which is "
                     "not a mobile [[delta]] with a configuration of this source",
                     path=plan.campaign.path, field=f"sources.{name}.offset_against")


def _aligned(plan: Plan, reads: dict[str, pd.DataFrame], cfg: ConfigurationPlan
             ) -> pd.DataFrame:
    """A configuration's aligned samples, its source read once per ``reads``."""
    if cfg.source not in reads:
        reads[cfg.source] = read_source(plan.campaign, cfg.source, plan=plan)[0]
    return align_configuration(reads[cfg.source], cfg, plan.sources[cfg.source])[0]


def _delta_frame(plan: Plan, de: DeltaPlan, reads: dict[str, pd.DataFrame]
                 ) -> FrameTransform:
    """The transform of a delta's ``a`` into ``b``'s frame: from a resampled at b's times
    (mobile) or from the per-point mean positions (static)."""
    by_name = {c.name: c for c in plan.configurations}
    a = pick_id(_aligned(plan, reads, by_name[de.a]), de.a_id, de.name, "a")
    b = pick_id(_aligned(plan, reads, by_name[de.b]), de.b_id, de.name, "b")
    if de.scenario == "static":  # the per-point mean positions ([n, t, x, y] sums)
        sa, sb = point_position_sums(a), point_position_sums(b)
        common = [p for p in sb if p in sa]
        ma = np.array([sa[p][2:4] / sa[p][0] for p in common]).reshape(-1, 2)
        mb = np.array([sb[p][2:4] / sb[p][0] for p in common]).reshape(-1, 2)
        pairs = pd.DataFrame({"x_m": ma[:, 0], "y_m": ma[:, 1], "x_gt_m": mb[:, 0],
                              "y_gt_m": mb[:, 1]})
    else:
        t = b["t_s"].to_numpy()
        xy, code = resample_positions(a, t, de.max_gap_s)
        ok = code == OK
        pairs = pd.DataFrame({"x_m": xy[ok, 0], "y_m": xy[ok, 1],
                              "x_gt_m": b["x_m"].to_numpy()[ok],
                              "y_gt_m": b["y_m"].to_numpy()[ok]})
    return estimate_frame(pairs, de.align)


def _windows_in(windows: pd.DataFrame | None, window: tuple[float, float] | None
                ) -> pd.DataFrame | None:
    """The static ``windows`` that overlap the evaluation ``window`` (all without one)."""
    if windows is None or window is None:
        return windows
    keep = (windows["t_end_s"] > window[0]) & (windows["t_start_s"] < window[1])
    return windows[keep.to_numpy()]


def _finish_all(plan: Plan, red: Reduction) -> tuple[ConfigurationResult, ...]:
    results: dict[str, ConfigurationResult] = {}
    for cfg in plan.configurations:
        src = plan.campaign.sources[cfg.source]
        results[cfg.name] = finish(cfg.configuration, cfg.system,
                                   red.errors[cfg.name], red.excluded[cfg.name],
                                   scenario=cfg.configuration.kind, extent_m=plan.extent_m,
                                   source=src.path.name, ids=cfg.ids or src.ids,
                                   ids_seen=red.ids_seen.get(cfg.source, ()),
                                   pool_ids=cfg.pool_ids,
                                   detection=red.detection.get(cfg.name),
                                   update_rate_hz=src.update_rate_hz,
                                   windows=_windows_in(cfg.windows, cfg.window),
                                   deltas=tuple(de.name for de in plan.deltas
                                                if cfg.name in (de.a, de.b)))
    for de in plan.deltas:
        results[de.name] = finish(de.configuration, "cv-uwb", red.errors[de.name],
                                  red.excluded[de.name], scenario=de.scenario, extent_m=None)
    return tuple(results[n] for n in plan.order)
