"""Result types of an evaluation, and the protocol every engine fills.

An engine (:mod:`rtls_eval.engine`) reduces each configuration's error (or CV–UWB delta)
magnitudes to an object of the :class:`ErrorData` protocol: the in-memory engine keeps the
samples (:class:`rtls_eval.engine.memory.SampleErrors`), the Dask engine mergeable summaries
(:class:`rtls_eval.engine.summary.SummaryErrors`). Tables, figures, writers and the model
fit read only this protocol, never an engine's own type, so adding an engine changes
nothing downstream.

The layer rule: this module imports the domain (metrics, models, safety) and the campaign,
and is imported by the engines and everything above them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
import pandas as pd

from rtls_eval.camera import Calibration
from rtls_eval.campaign import Campaign
from rtls_eval.config import Configuration
from rtls_eval.detection import DetectionCounts
from rtls_eval.io.meta import ReadMeta
from rtls_eval.metrics import PERCENTILES, Iso18305, PointColumns, SummaryStats
from rtls_eval.models.bootstrap import BootstrapCI
from rtls_eval.models.compare import ModelFit
from rtls_eval.models.gamma import GammaFit, GammaSuffStats
from rtls_eval.models.small_values import SmallValues
from rtls_eval.safety import SafetyMargins

#: How results are shown and tabulated (Tables 3-6 as DataFrames, figures, HTML,
#: results.json), by name: filled by :mod:`rtls_eval.output.views`, which sits above this
#: layer (it draws with matplotlib and builds the paper's tables), and loaded on first use
#: so that ``import rtls_eval`` stays light.
_VIEWS: dict[str, Any] = {}
#: The module that registers the views.
VIEW_PROVIDER = "rtls_eval.output.views"


def register_view(name: str) -> Any:
    """Register a view of results under ``name`` (decorator; :mod:`rtls_eval.output.views`)."""

    def deco(fn: Any) -> Any:
        _VIEWS[name] = fn
        return fn

    return deco


def view(name: str) -> Any:
    """The view registered as ``name``, loading its provider on first use."""
    if name not in _VIEWS:
        import importlib

        importlib.import_module(VIEW_PROVIDER)
    return _VIEWS[name]

#: Percentile levels of Table 5 [%] (more can be asked for).
DEFAULT_LEVELS: tuple[float, ...] = (99.9, 90.0)

#: results.json schema identifier.
RESULTS_SCHEMA = "rtls-eval/results/1"


@runtime_checkable
class ErrorData(Protocol):
    """What an engine keeps of one configuration's magnitudes (errors or deltas) [m].

    Gamma-related answers (:meth:`gamma_stats`, :meth:`gof`, :meth:`skewness`,
    :meth:`point_sums`, :meth:`series`, :attr:`variance`) are of the values raised to the
    configuration's floor ``min_error_m`` (when set); order statistics, percentiles and the
    summaries are of the values as measured.

    Attributes
    ----------
    n
        Number of values.
    min_error_m
        The floor applied for the Gamma answers [m], or None.
    n_floored
        Values below the floor.
    bin_width_m
        0 when order statistics are exact; otherwise the width [m] within which they are
        known (the Dask engine's histogram bin; not the declared ``resolution_m`` of the
        errors, which is the configuration's small-values policy).
    frame
        Per-sample rows (positions, ``point``, ``x_gt_m``, ``y_gt_m``, ``error_m``; the
        error vector is :func:`rtls_eval.metrics.error_vectors`; for a delta ``t_s, point,
        delta_m``), or None when the engine keeps no per-sample rows (:attr:`note` says
        so). Where the engine keeps a static configuration's ground-truth columns once
        per GT point (:attr:`point_columns`), the frame is made on each access.
    rows
        The per-sample rows as the engine keeps them: :attr:`frame` without the columns
        in :attr:`point_columns` (the same frame when there are none); None with
        :attr:`frame`.
    point_columns
        The columns kept once per GT point (:class:`rtls_eval.metrics.PointColumns`:
        ``x_gt_m``, ``y_gt_m`` and ``z_gt_m`` of a static configuration), or None.
    positions
        Measured positions ``t_s, x_m, y_m`` to draw (every sample, or an even sample).
    note
        What the engine does not keep and why ("" when it keeps everything).
    """

    n: int
    min_error_m: float | None
    n_floored: int
    bin_width_m: float
    note: str

    @property
    def frame(self) -> pd.DataFrame | None:
        """Per-sample rows with every documented column, or None (see above)."""
        ...

    @property
    def rows(self) -> pd.DataFrame | None:
        """Per-sample rows as kept, or None (see above)."""
        ...

    @property
    def point_columns(self) -> PointColumns | None:
        """The columns kept once per GT point, or None (see above)."""
        ...

    @property
    def positions(self) -> pd.DataFrame:
        """Measured positions ``t_s, x_m, y_m`` to draw."""
        ...

    def summary(self) -> SummaryStats:
        """Statistics of the magnitudes (Table 3) [m]."""
        ...

    def point_summaries(self) -> dict[str, SummaryStats]:
        """Location-specific statistics per GT point [m]."""
        ...

    def id_summaries(self) -> dict[str, SummaryStats]:
        """Statistics per tag / track id [m] ({} when the engine keeps none: see
        :attr:`note`)."""
        ...

    def point_means(self) -> dict[str, tuple[int, float, float, float]]:
        """Per GT point: (count, mean time [s], mean x [m], mean y [m]) of the measured
        positions (the static CV–UWB delta)."""
        ...

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted magnitudes at 0-based ``ranks`` [m]."""
        ...

    def percentile(self, levels: Any) -> np.ndarray:
        """Percentiles at ``levels`` [%] (linear interpolation) [m]."""
        ...

    def count_above(self, x_m: float) -> int:
        """Values above ``x_m`` [m] (within ``bin_width_m``)."""
        ...

    def gamma_stats(self) -> GammaSuffStats:
        """Gamma sufficient statistics of the floored values (FitError when a value is not
        positive)."""
        ...

    def gof(self, shape: float, scale: float, *, resolution: float | None = None
            ) -> dict[str, float]:
        """``gof_mse``, ``ks``, ``cvm``, ``ad`` of the floored values against
        Gamma(shape, scale [m]) (values within a thousandth of ``resolution`` [m] tie)."""
        ...

    def skewness(self) -> float:
        """Sample skewness g1 of the floored values."""
        ...

    @property
    def variance(self) -> float:
        """Sample variance (ddof = 1) of the floored values [m^2]."""
        ...

    def point_sums(self) -> np.ndarray:
        """(K, 3) count, sum and sum of logs of the floored values per GT point."""
        ...

    def series(self) -> np.ndarray | None:
        """The floored values in time order, or None when not kept (see :attr:`note`)."""
        ...

    def series_sorted(self) -> np.ndarray | None:
        """:meth:`series` sorted ascending, when the engine has it at no cost (the ranks of
        the integrated autocorrelation time then need no sort), else None."""
        ...

    def compare_sample(self, max_n: int) -> np.ndarray:
        """At most ``max_n`` evenly spaced floored values for the model comparison."""
        ...


#: Called by an engine that keeps per-sample rows with a configuration's (or delta's) name
#: and its :class:`ErrorData` as soon as it exists: ``on_errors(name, errors)`` (the CLI
#: starts writing the errors file of ``errors.frame`` while the rest is evaluated).
ErrorsHook = Callable[[str, ErrorData], None]


@dataclass(frozen=True)
class Heterogeneity:
    """How different a static configuration's GT points are.

    Attributes
    ----------
    between_var_m2, within_var_m2
        n-weighted variance of the per-point mean errors, and mean of the per-point
        variances [m^2] (they add up to the pooled variance).
    ratio
        between / within: above 1 the pooled model is dominated by between-point bias.
    points
        A Gamma fit per GT point (when the engine keeps the samples).
    """

    between_var_m2: float
    within_var_m2: float
    ratio: float
    points: Mapping[str, GammaFit] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"between_var_m2": self.between_var_m2, "within_var_m2": self.within_var_m2,
                "ratio": self.ratio if math.isfinite(self.ratio) else None,
                "points": {p: {"shape": g.shape, "scale_m": g.scale, "n": g.n}
                           for p, g in self.points.items()}}


#: Fewest effective samples beyond a percentile for it to be estimated from the data.
MIN_TAIL_COUNT = 10.0


@dataclass(frozen=True)
class ConfigurationModel:
    """What the fit computes for a configuration (:func:`rtls_eval.engine.fit.fit_model`).

    Attributes
    ----------
    gamma
        The Gamma model (Table 4), fitted under the configuration's small-values policy.
    ci
        Its 95% intervals, or None (``notes`` says why).
    models, models_n, models_left_out
        The model comparison (best first) on ``models_n`` values, and the families it left
        out (name -> why).
    heterogeneity
        Static configurations: between- and within-point variance and per-point fits.
    tail
        The heavy-tail checks (:func:`rtls_eval.engine.fit.tail_check`).
    table5_model
        The model of Table 5's estimated column when it is not the Gamma, else None.
    notes
        What the fit found that the user should know (intervals, subsamples, flags).
    """

    gamma: GammaFit
    ci: BootstrapCI | None = None
    models: tuple[ModelFit, ...] = ()
    models_n: int = 0
    models_left_out: Mapping[str, str] = field(default_factory=dict)
    heterogeneity: Heterogeneity | None = None
    tail: Mapping[str, Any] | None = None
    table5_model: ModelFit | None = None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ConfigurationResult:
    """Evaluation of one configuration (a column of the paper's Table 3).

    Attributes
    ----------
    configuration
        The typed configuration of the manifest (:mod:`rtls_eval.config`): its ``name``,
        ``label``, ``kind`` ("static", "mobile", "detection" or "delta") and small-values
        policy are the result's.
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
    errors
        The engine's :class:`ErrorData` of the magnitudes.
    scenario
        "static" or "mobile" (a delta's scenario is the kind of its two configurations).
    model
        What the fit computed (:class:`ConfigurationModel`), or None before the fit or
        when the errors cannot be modelled (``fit_error``); ``gamma``, ``ci``, ``models``,
        ``heterogeneity``, ``tail`` and ``table5_model`` read it.
    levels
        Table 5's levels [%].
    notes
        Why something is missing (an interval, the per-sample file).
    ids, pool_ids
        Statistics per tag / track id [m], and whether ids seen at the same time were
        pooled on purpose (``pool_ids = true``).
    detection
        The CLEAR-MOD counts of a detection configuration (kind "detection"), else None.
    fit_error
        Why the configuration has no model (its errors cannot be modelled), or None.
    iso18305
        The ISO/IEC 18305 metric set (static and mobile configurations of an engine that
        keeps per-sample rows), else None (``notes`` says why).
    """

    configuration: Configuration
    system: str
    n: int
    excluded: Mapping[str, int]
    stats: SummaryStats
    points: Mapping[str, SummaryStats]
    errors: ErrorData = field(repr=False)
    scenario: str = ""
    model: ConfigurationModel | None = None
    levels: tuple[float, ...] = DEFAULT_LEVELS
    notes: tuple[str, ...] = ()
    ids: Mapping[str, SummaryStats] = field(default_factory=dict)
    pool_ids: bool = False
    detection: DetectionCounts | None = None
    fit_error: str | None = None
    iso18305: Iso18305 | None = None

    @property
    def gamma(self) -> GammaFit | None:
        """The Gamma model of Table 4, or None (not fitted; ``fit_error`` says why)."""
        return self.model.gamma if self.model is not None else None

    @property
    def ci(self) -> BootstrapCI | None:
        """The Gamma model's 95% intervals, or None (``notes`` says why)."""
        return self.model.ci if self.model is not None else None

    @property
    def models(self) -> tuple[ModelFit, ...]:
        """The model comparison, best first (empty when it did not run)."""
        return self.model.models if self.model is not None else ()

    @property
    def models_n(self) -> int:
        """The values the model comparison used."""
        return self.model.models_n if self.model is not None else 0

    @property
    def models_left_out(self) -> Mapping[str, str]:
        """Families the model comparison left out, with why."""
        return self.model.models_left_out if self.model is not None else {}

    @property
    def heterogeneity(self) -> Heterogeneity | None:
        """Static configurations: between- and within-point variance, per-point fits."""
        return self.model.heterogeneity if self.model is not None else None

    @property
    def tail(self) -> Mapping[str, Any] | None:
        """The heavy-tail checks of the fit (:func:`rtls_eval.engine.fit.tail_check`)."""
        return self.model.tail if self.model is not None else None

    @property
    def table5_model(self) -> ModelFit | None:
        """The model of Table 5's estimated column when it is not the Gamma (``model =
        "best"``), else None."""
        return self.model.table5_model if self.model is not None else None

    def __repr__(self) -> str:
        """A few lines (the full content is in results.json): name, kind, system, n, the
        statistics, the model and its interval, and the counts of notes."""
        s = self.stats
        head = (f"ConfigurationResult({self.name!r}, {self.kind}, {self.system}: n={self.n:,}, "
                f"mean {100 * s.mean:.2f} cm, p90 {100 * s.p90:.2f} cm, max "
                f"{100 * s.max:.2f} cm")
        lines = [head + ")"]
        if self.gamma is not None:
            g = self.gamma
            model = f"  Gamma shape {g.shape:.3g}, scale {100 * g.scale:.3g} cm"
            if self.ci is not None:
                model += (f" (95%: shape {self.ci.shape[0]:.3g}-{self.ci.shape[1]:.3g}, "
                          f"{self.ci.interval})")
            lines.append(model + f"; small values: {self.small_values.rule}")
        elif self.fit_error:
            lines.append(f"  no model: {self.fit_error[:120]}")
        if self.models:
            lines.append(f"  model comparison: {', '.join(m.family for m in self.models)}")
        if self.notes:
            lines.append(f"  {len(self.notes)} note(s); excluded: "
                         + (", ".join(f"{k}={v:,}" for k, v in self.excluded.items()) or "none"))
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """Jupyter's display: the statistics, the model and its intervals (escaped)."""
        return str(view("configuration_html")(self))

    def to_dict(self) -> dict[str, Any]:
        """The configuration's entry of results.json (everything, JSON-ready)."""
        return dict(view("configuration_dict")(self))

    @property
    def name(self) -> str:
        """The configuration's unique name."""
        return self.configuration.name

    @property
    def label(self) -> str:
        """The configuration's table heading."""
        return self.configuration.label

    @property
    def kind(self) -> str:
        """The manifest table: "static", "mobile", "detection" or "delta" (for output;
        ask :attr:`configuration` what it is)."""
        return self.configuration.kind

    @property
    def small_values(self) -> SmallValues:
        """The small-values policy every model of this configuration reads."""
        return self.configuration.small_values

    @property
    def min_error_m(self) -> float | None:
        """Floor of the Gamma fit [m] (the floor rule), or None."""
        return self.configuration.min_error_m

    @property
    def value_column(self) -> str:
        """The column of the per-sample magnitudes [m] ("error_m", "delta_m")."""
        return self.configuration.value_column

    @property
    def data(self) -> pd.DataFrame | None:
        """Per-sample frame (see :attr:`ErrorData.frame`); None when the engine keeps none."""
        return self.errors.frame

    @property
    def values_m(self) -> np.ndarray | None:
        """Magnitudes [m] in sample order; None when the engine keeps no per-sample rows."""
        d = self.errors.rows
        if d is None:
            return None
        return d[self.value_column].to_numpy(dtype="float64")

    @functools.cached_property
    def sorted_m(self) -> np.ndarray:
        """Every magnitude sorted ascending [m] (order statistics; within
        ``errors.bin_width_m`` when the engine bins them)."""
        return self.errors.order_stats(np.arange(self.n))

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted magnitudes at 0-based ``ranks`` [m] (what the figures draw)."""
        return self.errors.order_stats(np.asarray(ranks, dtype=np.int64))

    def experimental_percentile(self, level: float) -> float:
        """Empirical percentile of the errors [m] (linear interpolation; 50 is the median)."""
        for key, lv in PERCENTILES.items():
            if float(level) == lv:
                return float(getattr(self.stats, key))
        return float(self.errors.percentile([level])[0])

    def percentile_pairs(self) -> dict[float, tuple[float, float]]:
        """Table 5: level [%] -> (experimental [m], estimated by the Gamma model [m], or by
        ``table5_model`` when the manifest chose ``model = "best"``)."""
        if self.gamma is None:
            return {}
        model: Any = self.table5_model if self.table5_model is not None else self.gamma
        return {lv: (self.experimental_percentile(lv), float(model.ppf(lv / 100.0)))
                for lv in self.levels}

    @property
    def n_effective(self) -> float:
        """Effective sample size: the interval's ``n_eff`` (autocorrelation and blocks
        counted) when there is one, else n."""
        if self.ci is not None and math.isfinite(self.ci.n_eff) and self.ci.n_eff > 0:
            return float(min(self.ci.n_eff, self.n))
        return float(self.n)

    def tail_count(self, level: float) -> float:
        """Expected effective samples beyond a percentile level [%]:
        ``n_eff * min(p, 1 - p)``."""
        p = level / 100.0
        return self.n_effective * min(p, 1.0 - p)

    def level_reliable(self, level: float) -> bool:
        """Whether the data can support a percentile level: at least
        :data:`MIN_TAIL_COUNT` effective samples beyond it."""
        return self.tail_count(level) >= MIN_TAIL_COUNT


@dataclass(frozen=True)
class CampaignResult:
    """Everything :func:`rtls_eval.evaluate` computed for a campaign.

    Attributes
    ----------
    campaign
        The manifest evaluated.
    points
        GT points (``point, x_m, y_m``).
    configurations
        One result per configuration, in manifest order.
    sources
        What each source's reader read and skipped.
    warnings
        Every warning raised while evaluating.
    safety
        Table 6, or None when a source configuration is missing.
    engine
        The engine that ran ("memory", "dask").
    registration
        What was estimated and applied before evaluating: ``{"offsets": {source: ...},
        "frames": {configuration: ...}}`` (see :mod:`rtls_eval.engine.registration`).
    """

    campaign: Campaign
    points: pd.DataFrame = field(repr=False)
    configurations: tuple[ConfigurationResult, ...]
    sources: Mapping[str, ReadMeta]
    warnings: tuple[str, ...] = ()
    safety: SafetyMargins | None = None
    engine: str = "memory"
    registration: Mapping[str, Any] = field(default_factory=dict)

    @property
    def detection_pools(self) -> dict[str, tuple[tuple[str, ...], DetectionCounts]]:
        """Pooled rows of detection configurations (``pool = "OVERALL"``): pool name ->
        (its configurations, their counts pooled by
        :meth:`rtls_eval.detection.DetectionCounts.pooled`)."""
        members: dict[str, list[ConfigurationResult]] = {}
        for c in self.configurations:
            pool = getattr(c.configuration, "pool", None)
            if pool is not None and c.detection is not None:
                members.setdefault(pool, []).append(c)
        out = {}
        for pool, cs in members.items():
            total = cs[0].detection
            assert total is not None
            for c in cs[1:]:
                assert c.detection is not None
                total = total.pooled(c.detection)
            out[pool] = (tuple(c.name for c in cs), total)
        return out

    def __getitem__(self, name: str) -> ConfigurationResult:
        for c in self.configurations:
            if c.name == name:
                return c
        raise KeyError(name)

    #: Configurations a repr lists before "... and N more".
    REPR_ROWS: ClassVar[int] = 15

    @property
    def tables(self) -> Any:
        """The tables ``rtls-eval fit`` writes, as DataFrames: ``tables.table3()`` ...
        ``table6()``, ``iso18305()``, ``detection()``, ``models(name)``, ``points()``
        (:class:`rtls_eval.output.views.Tables`)."""
        return view("tables")(self)

    @property
    def plot(self) -> Any:
        """The figures of ``rtls-eval fit``, each a matplotlib Figure not saved:
        ``plot.cdf("static")``, ``plot.ccdf(...)``, ``plot.scatter(...)``,
        ``plot.error_time()``, ``plot.model_checks(...)``, ``plot.percentiles()``
        (:class:`rtls_eval.output.views.Plots`)."""
        return view("plots")(self)

    def to_dict(self) -> dict[str, Any]:
        """results.json as a dict (everything, JSON-ready; without the file names of a
        written run)."""
        return dict(view("campaign_dict")(self))

    def _repr_html_(self) -> str:
        """Jupyter's display: Table 3, Table 4, the notes and † flags (escaped)."""
        return str(view("campaign_html")(self))

    def _repr_markdown_(self) -> str:
        """Markdown display: Table 3 and the counts of warnings."""
        return str(view("campaign_markdown")(self))

    def __repr__(self) -> str:
        """One screen (the full content is in results.json): the campaign, the engine, a
        row per configuration (kind, n, mean, the Gamma model) and the counts of warnings."""
        rows = [f"CampaignResult({self.campaign.name!r}, engine={self.engine!r}, "
                f"{len(self.configurations)} configurations, {len(self.warnings)} warning(s))",
                f"  {'configuration':<24} {'kind':<9} {'system':<7} {'n':>8} {'mean cm':>8} "
                f"{'shape':>7} {'scale cm':>8}"]
        for c in self.configurations[:self.REPR_ROWS]:
            g = c.gamma
            model = (f"{g.shape:7.3g} {100 * g.scale:8.3g}" if g is not None
                     else f"{'-':>7} {'-':>8}")
            rows.append(f"  {c.name[:24]:<24} {c.kind:<9} {c.system[:7]:<7} {c.n:>8,} "
                        f"{100 * c.stats.mean:8.2f} {model}")
        more = len(self.configurations) - self.REPR_ROWS
        if more > 0:
            rows.append(f"  ... and {more} more")
        if self.safety is not None:
            rows.append("  Table 6 safety margins: computed")
        return "\n".join(rows)


@dataclass(frozen=True)
class CameraEvaluation:
    """Per-camera accuracy, Algorithm 1 per GT point, fused CV vs the averaging baseline.

    Attributes
    ----------
    configuration
        The static configuration evaluated.
    calibration
        Per-point statistics, candidates and c_best.
    errors
        Aligned raw detections of every camera (``camera, point, error_m`` ...).
    fused, baseline
        Error statistics [m] of the fused stream and of per-frame averaging.
    fusion_counts
        Frames, fused detections, frames without the best camera or without a candidate.
    """

    configuration: str
    calibration: Calibration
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
