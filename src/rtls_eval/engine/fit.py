"""Finish and fit, for every engine: ErrorData -> ConfigurationResult -> models, Table 6.

Everything here reads the :class:`rtls_eval.results.ErrorData` protocol only, so the
Gamma fit, its intervals, the model comparison and the safety margins are the same code
whichever engine reduced the samples.
"""

from __future__ import annotations

import math
import warnings
import zlib
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.choices import BootstrapMethod
from rtls_eval.config import (
    Configuration,
    DeltaConfiguration,
    SourceConfiguration,
    TargetConfiguration,
)
from rtls_eval.detection import DetectionCounts
from rtls_eval.engine.steps import (
    frames_do_not_meet,
    no_sample_error,
    solver_note,
    warn_detection_spans,
    warn_extent,
)
from rtls_eval.exceptions import FitError, InputError, InputWarning
from rtls_eval.metrics import SummaryStats, group_codes, group_spans, iso18305
from rtls_eval.models.bootstrap import (
    BootstrapCI,
    bootstrap_gamma,
    censored_jackknife,
    integrated_autocorrelation_time,
    jackknife_blocks,
)
from rtls_eval.models.compare import ModelFit, rank_models
from rtls_eval.models.gamma import GammaFit, fit_from_stats, fit_gamma, fit_gamma_censored
from rtls_eval.models.small_values import SmallValues
from rtls_eval.models.tail import fit_tail_model
from rtls_eval.results import (
    DEFAULT_LEVELS,
    MIN_TAIL_COUNT,
    ConfigurationModel,
    ConfigurationResult,
    ErrorData,
    Heterogeneity,
)
from rtls_eval.safety import SafetyMargins, safety_margins
from rtls_eval.schema import Progress, no_progress

#: Largest sample used for the model-comparison table (evenly spaced values).
COMPARE_MAX_N = 50_000


def bootstrap_method(value: str | BootstrapMethod) -> BootstrapMethod:
    """The :class:`BootstrapMethod` named ``value``.

    Raises
    ------
    InputError
        Naming the allowed methods.
    """
    try:
        return BootstrapMethod(value)
    except ValueError:
        raise InputError(f"unknown bootstrap method {value!r}; allowed: "
                         f"{', '.join(m.value for m in BootstrapMethod)}",
                         field="bootstrap_method") from None


def table5_levels(extra: tuple[float, ...] | list[float] | None = None) -> tuple[float, ...]:
    """Table 5's levels [%]: 99.9 and 90 and the ``extra`` ones, descending.

    Raises
    ------
    InputError
        A level outside (0, 100).
    """
    lv = tuple(sorted({*DEFAULT_LEVELS, *(extra or ())}, reverse=True))
    for x in lv:
        if not 0 < x < 100:
            raise InputError(f"level {x:g} is not a percentage in (0, 100)", field="levels")
    return lv


def finish(configuration: Configuration, system: str, errors: ErrorData,
           excluded: Mapping[str, int], *, scenario: str, extent_m: float | None,
           source: str | None = None, ids: tuple[str, ...] | None = None,
           ids_seen: tuple[str, ...] = (), pool_ids: bool = False,
           detection: DetectionCounts | None = None,
           update_rate_hz: float | None = None,
           windows: pd.DataFrame | None = None,
           deltas: tuple[str, ...] = ()) -> ConfigurationResult:
    """A configuration's result from its reduced errors (statistics, per-point, checks).

    ``windows`` (a static configuration's ``point, t_start_s, t_end_s``): a GT point whose
    windows hold no sample is not silently lost: an :class:`InputWarning` names the point
    and its windows, and the point is in ``points`` with n 0.

    Raises
    ------
    AlignmentError
        No usable sample (the exclusions say why; ``source``, ``ids`` and ``ids_seen``
        make the hint).
    """
    name = configuration.name
    frames = detection.per_frame if detection is not None else None
    if frames is not None and errors.n == 0:
        unmet = frames_do_not_meet(name, frames)
        if unmet is not None:
            raise unmet
    if frames is not None:
        warn_detection_spans(name, frames)
    if errors.n == 0:
        raise no_sample_error(name, excluded, source=source, ids=ids, ids_seen=ids_seen)
    stats = errors.summary()
    if extent_m is not None:
        warn_extent(name, stats, extent_m,
                    errors.count_above(extent_m) if stats.max > extent_m else 0, deltas)
    notes: tuple[str, ...] = (errors.note,) if errors.note else ()
    # the columns kept once per GT point that the notes and metrics below read (the ISO
    # heights; the fixes' ground truth where a range log's least-squares fixes are kept)
    frame, per_point = errors.rows, errors.point_columns
    if frame is not None and per_point is not None:
        frame = per_point.join(frame, ("z_gt_m", *(("x_gt_m", "y_gt_m")
                                                  if "x_ls_m" in frame.columns else ())))
    solver = solver_note(name, frame, stats.mean)
    if solver is not None:
        warnings.warn(solver, InputWarning, stacklevel=2)
        notes += (solver,)
    iso = None
    if isinstance(configuration, TargetConfiguration):
        if frame is not None:
            iso = iso18305(frame, stats, update_rate_hz=update_rate_hz,
                           static=configuration.stationary)
        else:
            notes += ("iso18305: not computed, the engine keeps no per-sample rows "
                      "(heights, receive times and update intervals)",)
    points = errors.point_summaries()
    if windows is not None:
        points = _with_empty_points(name, points, windows)
    return ConfigurationResult(configuration=configuration, system=system, n=errors.n,
                               excluded=dict(excluded), stats=stats,
                               points=points, errors=errors,
                               scenario=scenario, notes=notes,
                               ids=(errors.id_summaries()
                                    if isinstance(configuration, SourceConfiguration) else {}),
                               pool_ids=pool_ids, detection=detection, iso18305=iso)


def _with_empty_points(name: str, points: dict[str, SummaryStats], windows: pd.DataFrame
                       ) -> dict[str, SummaryStats]:
    """``points`` with an n-0 entry (and a warning naming its windows) for every point of
    the static ``windows`` that no sample fell in."""
    empty = [p for p in dict.fromkeys(windows["point"].astype(str)) if p not in points]
    if not empty:
        return points
    out = dict(points)
    none = SummaryStats.from_values(np.empty(0))
    for p in empty:
        mine = windows[windows["point"].astype(str) == p]
        spans = ", ".join(f"[{a:.3f}, {b:.3f}) s" for a, b in
                          zip(mine["t_start_s"], mine["t_end_s"], strict=True))
        warnings.warn(f"configuration {name!r}: no sample in the static window(s) of point "
                      f"{p!r} ({spans}); the point is reported with n 0 (check the windows' "
                      "times and the source's clock)", InputWarning, stacklevel=3)
        out[p] = none
    return out


def config_rng(seed: int, name: str) -> np.random.Generator:
    """The bootstrap generator of one configuration: from the seed and the configuration's
    name, so that its intervals do not depend on the other configurations (or their
    order, or the engine)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def fit_configuration(
    cfg: ConfigurationResult,
    *,
    levels: tuple[float, ...] = DEFAULT_LEVELS,
    bootstrap: int = 1000,
    method: str | BootstrapMethod = BootstrapMethod.block,
    compare: bool = True,
    rng: np.random.Generator | None = None,
    progress: Progress = no_progress,
) -> ConfigurationResult:
    """The configuration with its model (:func:`fit_model`) and Table 5's ``levels`` [%];
    the model's notes join the configuration's.

    Raises
    ------
    FitError
        The errors cannot be modelled (zeros without ``min_error_m``; no spread).
    """
    model = fit_model(cfg, bootstrap=bootstrap, method=method, compare=compare, rng=rng,
                      progress=progress)
    return replace(cfg, model=model, levels=tuple(levels), notes=(*cfg.notes, *model.notes))


def fit_model(
    cfg: ConfigurationResult,
    *,
    bootstrap: int = 1000,
    method: str | BootstrapMethod = BootstrapMethod.block,
    compare: bool = True,
    rng: np.random.Generator | None = None,
    progress: Progress = no_progress,
) -> ConfigurationModel:
    """The Gamma fit, 95% intervals and model comparison of a configuration, as one value.

    Every model step reads the configuration's small-values policy
    (``cfg.configuration.small_values``): the declared ``resolution_m`` groups ties in the
    GOF statistics; ``zeros = "censor"`` fits the left-censored MLE of
    :func:`rtls_eval.models.gamma.fit_gamma_censored` (needs the per-sample values), and
    the intervals and the model comparison use the same censored likelihood.

    Intervals: a static configuration (or static delta) uses its GT points as independent
    blocks (delete-one-point jackknife-t); a walk the calibrated time-batch jackknife-t of
    its series; ``method="iid"`` the iid percentile bootstrap. When the engine does not
    keep what an interval needs, there is no interval and ``notes`` says why.

    Raises
    ------
    FitError
        The errors cannot be modelled (zeros without ``min_error_m``; no spread).
    """
    meth = bootstrap_method(method)
    gen = rng if rng is not None else np.random.default_rng(0)
    e = cfg.errors
    progress(f"fitting {cfg.name}")
    policy = cfg.small_values
    values = cfg.values_m
    if policy.rule == "censor":
        assert policy.threshold_m is not None
        if values is None:
            raise FitError(f"configuration {cfg.name!r}: zeros = \"censor\" needs the "
                           "per-sample values, which this engine does not keep")
        try:
            g = fit_gamma_censored(values, policy.threshold_m, resolution=policy.resolution_m)
        except FitError as exc:
            raise FitError(f"configuration {cfg.name!r}: {exc}") from None
    else:
        try:
            g = fit_from_stats(e.gamma_stats())
        except FitError as exc:
            hint = (" (set min_error_m, or resolution_m with zeros = \"censor\", in its "
                    "manifest table)" if "min_error" in str(exc) else "")
            raise FitError(f"configuration {cfg.name!r}: {exc}{hint}") from None
        gof = e.gof(g.shape, g.scale, resolution=policy.resolution_m)
        g = replace(g, gof_mse=gof["gof_mse"], ks=gof["ks"], cvm=gof["cvm"], ad=gof["ad"],
                    skewness_sample=e.skewness(), n_floored=e.n_floored,
                    min_error=e.min_error_m, resolution=policy.resolution_m)
    notes: list[str] = []
    ci = None
    if bootstrap > 0 and policy.rule == "censor":
        ci, why = _censored_interval(cfg, policy)
        if why:
            notes.append(f"no 95% interval for {cfg.name!r}: {why}")
        elif meth is not BootstrapMethod.block:
            notes.append(f"{cfg.name!r}: the {meth.value} bootstrap has no censored form; "
                         "its interval is the censored likelihood's block jackknife-t")
    elif bootstrap > 0:
        ci, why = _interval(cfg, meth, bootstrap, gen, progress)
        if why:
            notes.append(f"no 95% interval for {cfg.name!r}: {why}")
    fits: tuple[ModelFit, ...] = ()
    left_out: dict[str, str] = {}
    n_used = 0
    if compare:
        progress(f"comparing models for {cfg.name}")
        sub = e.compare_sample(COMPARE_MAX_N)
        n_used = int(sub.size)
        n_eff = None
        if ci is not None and math.isfinite(ci.n_eff) and ci.n_eff > 0:
            n_eff = n_used * min(ci.n_eff, cfg.n) / cfg.n  # the subsample's share
        # the same small-values policy as the Gamma fit: under censoring every family is
        # fitted with the censored likelihood (the engines' sample is already floored)
        seen = policy.apply(sub) if policy.rule == "censor" else None
        comparison = (rank_models(seen.observed, n_eff=n_eff, n_censored=seen.n_censored,
                                  threshold=seen.threshold_m,
                                  resolution=policy.resolution_m) if seen is not None
                      else rank_models(sub, n_eff=n_eff, resolution=policy.resolution_m))
        fits, left_out = comparison.fits, comparison.left_out
        if n_used < cfg.n:
            notes.append(f"model comparison of {cfg.name!r} on an even subsample of "
                         f"{n_used:,} of {cfg.n:,} values (Table 4's Gamma uses all)")
        for fam, why in left_out.items():
            notes.append(f"model comparison of {cfg.name!r}: {fam} left out: {why}")
    tail = tail_check(cfg, g, ci)
    for flag in tail.get("flags", []):
        notes.append(f"{cfg.name!r}: {flag}")
    het = heterogeneity(cfg) if cfg.configuration.stationary else None
    if het is not None and het.ratio > HETEROGENEITY_RATIO:
        notes.append(
            f"{cfg.name!r}: the variance between its GT points' mean errors is "
            f"{het.ratio:.1f} times the variance within them: the pooled model describes "
            "between-point bias more than noise (see the per-point fits)")
    best = None
    if cfg.configuration.model == "best":
        if fits and fits[0].family != "gamma":
            best = fits[0]
            notes.append(f"{cfg.name!r}: Table 5's estimated column uses {best.family} (ranked "
                         "first; model = \"best\"), Table 4 stays the Gamma")
        elif not fits:
            notes.append(f"{cfg.name!r}: model = \"best\" needs the model comparison; Table 5 "
                         "uses the Gamma")
    return ConfigurationModel(gamma=g, ci=ci, models=fits, models_n=n_used,
                              models_left_out=left_out, heterogeneity=het, tail=tail,
                              table5_model=best, notes=tuple(notes))


def _censored_interval(cfg: ConfigurationResult, policy: SmallValues
                       ) -> tuple[BootstrapCI | None, str]:
    """The censored likelihood's jackknife-t interval: GT points as blocks for a static
    configuration, time batches otherwise."""
    values = cfg.values_m
    assert values is not None and policy.threshold_m is not None
    blocks = None
    frame = cfg.errors.rows
    if cfg.scenario == "static" and frame is not None and "point" in frame.columns:
        point = frame["point"]
        blocks = (np.asarray(point.cat.codes) if isinstance(point.dtype, pd.CategoricalDtype)
                  else pd.factorize(point)[0])
    try:
        return censored_jackknife(values, policy.threshold_m, blocks=blocks), ""
    except FitError as exc:
        return None, str(exc)


#: Likelihood ratio (mixture vs Gamma) above which gross failures are flagged (chi^2 with
#: one degree of freedom at 0.1 %).
GROSS_LR = 10.83

#: Sample skewness above this multiple of the model's flags a heavy tail.
SKEWNESS_RATIO = 2.0


def tail_check(cfg: ConfigurationResult, g: GammaFit, ci: BootstrapCI | None
               ) -> dict[str, Any]:
    """Heavy-tail checks of a fitted configuration: the sample skewness against the model's,
    the model's 99.9 % against the experimental one and its 95 % interval, and (when the
    engine keeps the samples) the Gamma-plus-outliers model of :mod:`rtls_eval.models.tail`
    with its outlier fraction. ``flags`` lists what the user should know."""
    out: dict[str, Any] = {}
    flags: list[str] = []
    ratio = g.skewness_sample / g.skewness_model if g.skewness_model else math.nan
    out["skewness_ratio"] = ratio
    if math.isfinite(ratio) and ratio > SKEWNESS_RATIO:
        flags.append(f"heavy tail: the sample skewness {g.skewness_sample:.2f} is "
                     f"{ratio:.1f} times the Gamma model's {g.skewness_model:.2f}")
    exp999 = cfg.experimental_percentile(99.9)
    mod999 = float(g.ppf(0.999))
    out["q999_experimental_m"], out["q999_gamma_m"] = exp999, mod999
    if ci is not None:
        lo, hi = ci.q999
        outside = not (lo <= exp999 <= hi)
        out["q999_outside_ci"] = outside
        n_eff = min(ci.n_eff, cfg.n) if math.isfinite(ci.n_eff) else cfg.n
        # only where the data support the experimental 99.9 % (else its † note says so)
        if outside and n_eff * 0.001 >= MIN_TAIL_COUNT:
            flags.append(f"the Gamma 99.9% ({100 * mod999:.1f} cm) misses the experimental "
                         f"one ({100 * exp999:.1f} cm) beyond its 95% interval "
                         f"({100 * lo:.1f}-{100 * hi:.1f} cm)")
    values = cfg.values_m
    if values is not None and values.size >= 10:
        try:
            # the configuration's small-values policy: floored, or the censored ones left
            # out (the mixture has no censored form; its bulk is the Gamma's above them)
            v = cfg.small_values.apply(values).observed
            pos = v > 0
            if not pos.all():  # a copy only when there is a zero to drop
                v = v[pos]
            tm = fit_tail_model(v)
            beyond = int(np.count_nonzero(v > float(g.ppf(1.0 - 0.01 / v.size))))
            # the Gamma's log-likelihood of the same values: its own (from the sufficient
            # statistics of the floored values) unless it was fitted otherwise
            ll_gamma = (g.loglik if g.censored_below is None and v.size == g.n
                        else _gamma_loglik(v, g.shape, g.scale))
            lr = 2.0 * (tm.loglik - ll_gamma)
            # the mixture nests the Gamma (w -> 0), so its maximum is at least the Gamma's:
            # a fit on a sample (n_fitted < n) or stopped at the cap is a lower bound
            lr = max(lr, 0.0)
            out["gamma_plus_outliers"] = {**tm.to_dict(), "likelihood_ratio": lr,
                                          "beyond_gamma": beyond}
            # gross failures: values the Gamma gives a 1 % chance of seeing one of, and a
            # mixture that the likelihood ratio prefers at the 0.1 % level
            if beyond >= 1 and lr > GROSS_LR:
                flags.append(f"gross failures: a Gamma bulk plus {100 * tm.outlier_fraction:.2f}"
                             f"% outliers (up to {tm.x_max_m:.2f} m) fits; its 99.9% is "
                             f"{100 * tm.q999_m:.1f} cm (Tables 5 and 6 use the Gamma)")
        except (FitError, ValueError, RuntimeError, FloatingPointError) as exc:
            out["gamma_plus_outliers"] = None
            flags.append(f"no Gamma-plus-outliers model: {exc}")
    out["flags"] = flags
    return out


#: Between / within variance ratio above which a static pool is flagged as heterogeneous.
HETEROGENEITY_RATIO = 1.0


def _gamma_loglik(v: np.ndarray, shape: float, scale: float) -> float:
    """Gamma log-likelihood of the values ``v`` [m] by scipy (a fit that is not the
    values' own: censored, or of other values); scipy.stats is imported here, where it is
    used, so that a run without models does not pay its 0.5 s import."""
    from scipy import stats

    return float(np.sum(stats.gamma.logpdf(v, shape, scale=scale)))


def heterogeneity(cfg: ConfigurationResult) -> Heterogeneity | None:
    """Between-point and within-point variance of a static configuration's errors, and a
    Gamma fit per GT point (from the per-sample values when the engine keeps them).

    The between-point variance is the n-weighted variance of the per-point means, the
    within-point variance the n-weighted mean of the per-point variances (their sum is the
    pooled variance, ddof 0).
    """
    pts = {p: s for p, s in cfg.points.items() if s.n > 0}
    if len(pts) < 2:
        return None
    n = np.array([s.n for s in pts.values()], dtype="float64")
    mu = np.array([s.mean for s in pts.values()])
    # per-point variances with ddof 0 (SummaryStats.std has ddof 1), so the two add up
    var = np.array([s.std ** 2 * (s.n - 1) / s.n if s.n > 1 else 0.0 for s in pts.values()])
    grand = float(np.sum(n * mu) / n.sum())
    between = float(np.sum(n * (mu - grand) ** 2) / n.sum())
    within = float(np.sum(n * var) / n.sum())
    fits: dict[str, GammaFit] = {}
    frame = cfg.errors.rows
    if frame is not None and "point" in frame.columns:
        rule = cfg.small_values
        for p, v in _values_by_point(frame):
            try:  # each point under the configuration's small-values policy
                if rule.threshold_m is not None:
                    fits[str(p)] = fit_gamma_censored(v, rule.threshold_m)
                else:
                    fits[str(p)] = fit_gamma(rule.apply(v).observed, full=False)
            except FitError:
                continue
    return Heterogeneity(between_var_m2=between, within_var_m2=within,
                         ratio=between / within if within > 0 else math.inf, points=fits)


def _values_by_point(frame: pd.DataFrame) -> list[tuple[Any, np.ndarray]]:
    """Each observed GT point's ``error_m`` values [m], in row order, points in the order
    of ``frame.groupby("point", observed=True)`` (slices of one column: no copies of the
    frame's other columns)."""
    point = frame["point"]
    if not isinstance(point.dtype, pd.CategoricalDtype):
        return [(p, g.to_numpy(dtype="float64"))
                for p, g in frame.groupby("point", observed=True)["error_m"]]
    codes, names = group_codes(point)  # the categories present, in category order
    values = frame["error_m"].to_numpy(dtype="float64")
    return [(p, values[s]) for p, s in zip(names, group_spans(codes, len(names)), strict=True)]


def _interval(cfg: ConfigurationResult, method: BootstrapMethod, n: int,
              gen: np.random.Generator, progress: Progress) -> tuple[BootstrapCI | None, str]:
    e = cfg.errors
    series = e.series()
    msg = f"bootstrap {cfg.name}"
    progress(msg, 0, n)
    try:
        if method is BootstrapMethod.block and cfg.scenario == "static":
            tau = (integrated_autocorrelation_time(series, sorted_x=e.series_sorted())
                   if series is not None and series.size > 1 else math.nan)
            return jackknife_blocks(e.point_sums(), e.n, e.variance, kind="point",
                                    tau=tau), ""
        if series is None:
            return None, e.note or "the engine keeps no series"
        return bootstrap_gamma(series, blocks=None, method=method.value, n_resamples=n,
                               rng=gen, progress=progress, label=msg), ""
    except FitError as exc:
        return None, str(exc)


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

    def uwb(stationary: bool) -> Callable[[ConfigurationResult], bool]:
        return lambda c: (isinstance(c.configuration, TargetConfiguration)
                          and c.configuration.stationary is stationary
                          and c.system.lower() == "uwb")

    def delta(sc: str) -> Callable[[ConfigurationResult], bool]:
        return lambda c: isinstance(c.configuration, DeltaConfiguration) and c.scenario == sc

    us = _pick(configs, named.get("static"), uwb(True), lambda c: c.stats.p999)
    um = _pick(configs, named.get("mobile"), uwb(False), lambda c: c.stats.p999)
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
