"""A fitted, validated generator of RTLS errors: :class:`TwinModel`.

A twin of one configuration reports, for a ground-truth track, the positions the system
would report: at its own update rate, with its dropouts and blind regions, and with errors
that have the recording's spatial bias, temporal dependence and magnitude distribution.

The error at slot t of the update grid, at ground truth x_t, is

    e_t = b(x_t) + s(x_t) * u_t,     then the magnitude mapped:  e_t <- e_t * g(|e_t|) / |e_t|

- ``b``: the bias field, a 2-vector field fitted to the per-point (static) or per-stretch
  (mobile: the samples nearest each GT point) mean errors (:mod:`rtls_eval.twin.field`);
- ``s``: the error-scale field, fitted to the log RMS of the residuals ``d - b`` per point;
- ``u_t``: the standardised residual, a Gaussian copula with a three-dimensional VAR(p)
  latent (order by AIC, :mod:`rtls_eval.twin.dependence`): the normal scores of its
  magnitude and of its x and y components. Its magnitude is the magnitude quantile
  function of the first; its direction that of the pair (x, y) of the component quantile
  functions of the other two. Magnitudes and directions thus each have their own serial
  dependence (a tag whose error size drifts while its direction jumps, or the reverse),
  and the direction distribution is fitted from dx and dy (bias plus anisotropic,
  cross-correlated residuals), never assumed uniform. Within one slot, magnitude and
  direction are linked only through the latent's correlations;
- ``g``: a monotone map of magnitudes, calibrated at fit time by simulating the twin on the
  fitting campaign's own ground truth, from the generated magnitudes' quantiles to the
  chosen magnitude model's (the Gamma of Table 4, or Table 5's model when the manifest
  chose ``model = "best"``). On the fitting layout the twin's magnitudes follow that model;
  elsewhere they follow it as the bias field changes them;
- availability: the blind regions and the on/off chain of :mod:`rtls_eval.twin.availability`.

The grid of a configuration is rebuilt from its samples: one slot per update period
(the median interval), segments split at a change of point (static) or id, or at a gap
longer than :data:`SEGMENT_GAP_S`; the ground truth of slots without a sample is
interpolated from the aligned ground truth of its neighbours.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd
from scipy import special

from rtls_eval._version import __version__
from rtls_eval.camera import Calibration, Region
from rtls_eval.config import TargetConfiguration, configuration_type
from rtls_eval.exceptions import FitError, InputError
from rtls_eval.fileio import atomic_write, read_bytes
from rtls_eval.metrics import error_vectors
from rtls_eval.models.bootstrap import integrated_autocorrelation_time, normal_scores
from rtls_eval.models.compare import FITTERS, fit_censored
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.results import CampaignResult, ConfigurationResult
from rtls_eval.twin.availability import Availability, blind_mask
from rtls_eval.twin.dependence import VarModel
from rtls_eval.twin.field import SpatialField

#: Schema of a twin JSON document.
TWIN_SCHEMA = "rtls-eval/twin/1"

#: A gap longer than this [s] starts a new segment of the update grid.
SEGMENT_GAP_S = 5.0

#: Fewest samples of a configuration for a twin.
MIN_SAMPLES = 30

#: Magnitudes simulated to calibrate the magnitude map (at most).
CALIBRATION_VALUES = 200_000

#: Normal-score grid of the stored quantile functions.
_Z_LEVELS = np.linspace(-4.0, 4.0, 161)


@dataclass(frozen=True)
class Grid:
    """The update grid of a track.

    Attributes
    ----------
    t_s
        (n,) slot times [s].
    xy_m
        (n, 2) ground truth at each slot [m].
    starts
        Slot index where each segment starts (0 first).
    """

    t_s: np.ndarray
    xy_m: np.ndarray
    starts: np.ndarray


@dataclass(frozen=True)
class TwinSimulation:
    """What a twin reported for a track.

    Attributes
    ----------
    positions
        Canonical position columns: ``t_s, system, id, x_m, y_m, z_m`` (and ``camera`` for
        CV), one row per reported update.
    truth
        Per row of ``positions``: ``x_gt_m, y_gt_m``, ``extrapolated`` (outside the bias
        field's support: bias clamped) and ``bias_sd_m`` (the field's uncertainty there).
    counts
        ``slots`` of the grid, ``reported``, ``dropped`` (the on/off chain), ``blind``
        (outside every camera region), ``extrapolated`` (reported rows outside the support).
    dropped_t_s
        Times of the slots the on/off chain dropped [s] (a Pozyx stream reports them as
        failed updates).
    """

    positions: pd.DataFrame
    truth: pd.DataFrame
    counts: Mapping[str, int]
    dropped_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class TwinModel:
    """A digital twin of one configuration's errors (see the module notes).

    Attributes
    ----------
    name, system, kind
        Configuration, system ("uwb", "cv", ...) and kind ("static" or "mobile").
    ids
        Tag / track ids of the recording; simulations report the first by default.
    rate_hz
        Update rate [Hz].
    marginal
        The magnitude model [m].
    bias
        Mean error field (x, y) [m].
    log_scale
        Field of the log RMS residual magnitude [log m].
    magnitude_level, within_sd
        Field of the mean normal score of the error magnitude, and the standard deviation
        of the normal scores about it (the within-point part, the latent's first
        component).
    residual_levels, residual_quantiles
        (L,) probabilities and (L, 2) quantiles of the standardised residual's x and y
        components (the direction).
    dependence
        The latent's VAR.
    availability
        Dropouts and blind regions.
    magnitude_levels, magnitude_generated_m, magnitude_target_m
        The magnitude map: quantiles of the generated magnitudes and of ``marginal`` at
        the same probabilities [m].
    n
        Samples fitted.
    height_m
        Median reported height [m] (NaN if the system reports none).
    camera
        Camera reported where no region says (CV), else "".
    warnings
        What the data could not support (recorded in the JSON).
    provenance
        Campaign, configuration, software version, fit settings.
    """

    name: str
    system: str
    kind: str
    ids: tuple[str, ...]
    rate_hz: float
    marginal: ErrorModel
    bias: SpatialField
    log_scale: SpatialField
    magnitude_level: SpatialField
    within_sd: float
    residual_levels: np.ndarray
    residual_quantiles: np.ndarray
    dependence: VarModel
    availability: Availability
    magnitude_levels: np.ndarray
    magnitude_generated_m: np.ndarray
    magnitude_target_m: np.ndarray
    n: int
    height_m: float = math.nan
    camera: str = ""
    warnings: tuple[str, ...] = ()
    provenance: Mapping[str, Any] = field(default_factory=dict)

    # fitting ---------------------------------------------------------------------------
    @classmethod
    def fit(cls, result: CampaignResult, configuration: str, *,
            window: tuple[float, float] | None = None, seed: int = 0) -> TwinModel:
        """Fit the twin of ``configuration`` of an evaluated campaign.

        Parameters
        ----------
        result
            The campaign evaluated by an engine that keeps per-sample rows (memory).
        configuration
            Name of a static or mobile configuration.
        window
            Fit only the samples with ``t_s`` in ``[start, end)`` [s] (out-of-sample tests).
        seed
            Seed of the magnitude-map calibration.

        Raises
        ------
        InputError
            Unknown configuration, a delta or detection configuration, no per-sample rows,
            or too few samples.
        """
        c = _configuration(result, configuration)
        if not isinstance(c.configuration, TargetConfiguration):
            raise InputError(f"configuration {configuration!r} is a {c.kind}: a twin models "
                             "a static or mobile configuration's position errors",
                             field="configuration")
        frame = c.errors.frame
        if frame is None:
            raise InputError(f"configuration {configuration!r} has no per-sample rows "
                             f"({c.errors.note or 'engine without them'}): fit with the "
                             "memory engine", field="configuration")
        if c.table5_model is not None:
            marginal = ErrorModel.from_fit(c.table5_model, name=c.name)
        elif c.gamma is not None:
            marginal = ErrorModel.gamma(c.gamma.shape, c.gamma.scale, name=c.name,
                                        n=c.gamma.n)
        else:
            raise InputError(f"configuration {configuration!r} has no fitted model "
                             f"({c.fit_error or 'fitted without models'})",
                             field="configuration")
        if window is not None:  # the marginal of the window's samples only
            t = frame["t_s"].to_numpy()
            x = frame["error_m"].to_numpy(dtype="float64")[(t >= window[0]) & (t < window[1])]
            if x.size < MIN_SAMPLES:
                raise InputError(f"configuration {configuration!r}: {x.size} samples in the "
                                 f"window, a twin needs at least {MIN_SAMPLES}",
                                 field="window")
            # the configuration's small-values policy, as its Table 4 fit
            seen = c.small_values.apply(x)
            fit = (fit_censored(marginal.family, np.sort(seen.observed), seen.n_censored,
                                seen.threshold_m) if seen.threshold_m is not None
                   else FITTERS[marginal.family](seen.observed))
            marginal = ErrorModel.from_fit(fit, name=c.name)
        regions: tuple[Region, ...] = ()
        if c.system == "cv":
            regions = _regions(result, c)
        prov = {"campaign": result.campaign.name, "manifest": result.campaign.path.name,
                "configuration": c.name, "rtls_eval": __version__, "seed": seed,
                "marginal": {"family": marginal.family,
                             "source": "table5_model" if c.table5_model is not None
                             else "table4_gamma"},
                "window_s": None if window is None else list(window)}
        return cls.fit_frame(frame, marginal, name=c.name, system=c.system, kind=c.kind,
                             regions=regions, window=window, seed=seed, provenance=prov)

    @classmethod
    def fit_frame(cls, frame: pd.DataFrame, marginal: ErrorModel, *, name: str,
                  system: str, kind: str, regions: Sequence[Region] = (),
                  window: tuple[float, float] | None = None, seed: int = 0,
                  provenance: Mapping[str, Any] | None = None) -> TwinModel:
        """Fit from per-sample error rows (``t_s, id, point, x_m, y_m, x_gt_m, y_gt_m``, as
        an errors frame or an errors file holds them; see :meth:`fit`)."""
        f = frame
        if window is not None:
            t = f["t_s"].to_numpy()
            f = f[(t >= window[0]) & (t < window[1])]
        if len(f) < MIN_SAMPLES:
            raise InputError(f"configuration {name!r}: {len(f)} samples, a twin needs at "
                             f"least {MIN_SAMPLES}", field="configuration")
        warn: list[str] = []
        rows = _rows(f, configuration_type(kind).stationary)
        dt = _update_period(rows)
        grid, slot = _grid(rows, dt)
        xy_gt = np.column_stack([rows["x_gt"], rows["y_gt"]])
        d = np.column_stack([rows["dx"], rows["dy"]])
        # the bias field from the mean error of each support group
        groups = rows["group"]
        support, means, var, n_g = _group_means(groups, xy_gt, d)
        bias = SpatialField.fit(support, means, var)
        if len(support) < 2:
            warn.append("one support location: the bias field is a constant")
        b = bias.at(xy_gt, sd=False).value
        r = d - b
        rms = np.sqrt(np.bincount(groups, weights=(r * r).sum(axis=1)) /
                      np.maximum(np.bincount(groups), 1))[np.unique(groups)]
        neff = np.maximum(n_g[:, 1], 1.0)
        log_scale = SpatialField.fit(support, np.log(np.maximum(rms, 1e-6)),
                                     1.0 / (2.0 * neff), unit="log m")
        scale = np.exp(log_scale.at(xy_gt, sd=False).value[:, 0])
        u = r / scale[:, None]
        # the magnitude: normal scores of |e|, their level field and the within-point part
        score = normal_scores(np.hypot(d[:, 0], d[:, 1]))
        _, lv_mean, lv_var, _ = _group_means(groups, xy_gt, score[:, None])
        level = SpatialField.fit(support, lv_mean, lv_var, unit="normal score")
        within = score - level.at(xy_gt, sd=False).value[:, 0]
        within_sd = float(np.std(within)) or 1.0
        levels = special.ndtr(_Z_LEVELS)
        quant = np.column_stack([np.quantile(u[:, j], levels) for j in range(2)])
        # the latent on the grid (NaN at slots without a sample): magnitude, x, y
        z = np.full((len(grid.t_s), 3), np.nan)
        own = slot >= 0
        z[slot[own]] = np.column_stack([within / within_sd, normal_scores(u[:, 0]),
                                        normal_scores(u[:, 1])])[own]
        dep = VarModel.fit(z, grid.starts)
        if dep.note:
            warn.append(dep.note)
        present = np.zeros(len(grid.t_s), dtype=bool)
        present[slot[own]] = True
        blind = blind_mask(regions, grid.xy_m)
        avail = Availability.fit(present[~blind], _starts_after_removal(grid.starts, blind),
                                 regions)
        if blind.any():
            warn.append(f"{int(blind.sum())} update slots of the recording are outside every "
                        "camera region (blind): not part of the dropout fit")
        z_col = f["z_m"].to_numpy(dtype="float64") if "z_m" in f else np.full(len(f), np.nan)
        height = float(np.nanmedian(z_col)) if np.isfinite(z_col).any() else math.nan
        cam = ""
        if system == "cv":
            cam = (str(f["camera"].mode().iloc[0]) if "camera" in f and f["camera"].notna().any()
                   else "cam1")
        ids = tuple(str(i) for i in pd.Series(f["id"]).astype(str).value_counts().index) \
            if "id" in f else ("twin",)
        draft = cls(name=name, system=system, kind=kind, ids=ids, rate_hz=1.0 / dt,
                    marginal=marginal, bias=bias, log_scale=log_scale,
                    magnitude_level=level, within_sd=within_sd, residual_levels=levels,
                    residual_quantiles=quant, dependence=dep,
                    availability=avail, magnitude_levels=np.zeros(0),
                    magnitude_generated_m=np.zeros(0), magnitude_target_m=np.zeros(0),
                    n=len(f), height_m=height, camera=cam, warnings=tuple(warn),
                    provenance=dict(provenance or {}))
        # calibrate the magnitude map on this very ground truth
        rng = np.random.default_rng([seed, 7])
        reps = int(np.clip(CALIBRATION_VALUES // max(len(grid.t_s), 1), 1, 50))
        g = np.hypot(*draft.raw_errors(grid, rng, reps).reshape(-1, 2).T)
        m = g.size
        zmax = float(special.ndtri(1.0 - 1.0 / m))
        mz = np.linspace(-zmax, zmax, 121)
        mlev = special.ndtr(mz)
        gen = np.quantile(g, mlev)
        target = np.asarray(marginal.ppf(mlev), dtype="float64")
        return replace(draft, magnitude_levels=mlev, magnitude_generated_m=gen,
                        magnitude_target_m=target)

    def with_marginal(self, marginal: ErrorModel) -> TwinModel:
        """The same twin with another magnitude model (the map's targets recomputed)."""
        target = np.asarray(marginal.ppf(self.magnitude_levels), dtype="float64")
        return replace(self, marginal=marginal, magnitude_target_m=target)

    # simulation ------------------------------------------------------------------------
    def raw_errors(self, grid: Grid, rng: np.random.Generator, reps: int = 1) -> np.ndarray:
        """(reps, n, 2) errors at the grid's slots, before the magnitude map [m]: the
        magnitude ``F^-1(Phi(mu(x) + sd_w w))``, the direction that of ``b(x) + s(x) u``."""
        n = len(grid.t_s)
        z = np.empty((reps, n, self.dependence.dim))
        edges = np.r_[grid.starts, n]
        for a, e in itertools.pairwise(edges):  # loop over segments
            z[:, a:e] = self.dependence.simulate(int(e - a), rng, reps)
        q, lev = self.residual_quantiles, self.residual_levels
        w = np.stack([np.interp(special.ndtr(z[..., 1 + j]), lev, q[:, j]) for j in range(2)],
                     axis=-1)
        mu = self.magnitude_level.at(grid.xy_m, sd=False).value[:, 0]
        pm = np.clip(special.ndtr(mu[None] + self.within_sd * z[..., 0]), 1e-12, 1 - 1e-12)
        mag = np.asarray(self.marginal.ppf(pm.ravel()), dtype="float64").reshape(pm.shape)
        bias = self.bias.at(grid.xy_m, sd=False).value
        scale = np.exp(self.log_scale.at(grid.xy_m, sd=False).value[:, 0])
        v = bias[None] + w * scale[None, :, None]
        norm = np.hypot(v[..., 0], v[..., 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(norm[..., None] > 0, v / norm[..., None], 0.0)
        return np.asarray(unit * mag[..., None])

    def map_magnitudes(self, e: np.ndarray) -> np.ndarray:
        """Errors (..., 2) with their magnitudes mapped to the marginal [m]."""
        m = np.hypot(e[..., 0], e[..., 1])
        g, t = self.magnitude_generated_m, self.magnitude_target_m
        if g.size == 0:
            return e
        new = np.interp(m, g, t)
        lo, hi = m < g[0], m > g[-1]
        new[lo] = m[lo] * (t[0] / g[0])
        new[hi] = m[hi] * (t[-1] / g[-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(m > 0, new / m, 0.0)
        return np.asarray(e * k[..., None])

    def grid(self, t_s: np.ndarray, xy_m: np.ndarray, *, anchor_s: float | None = None,
             max_gap_s: float = SEGMENT_GAP_S) -> Grid:
        """The update grid of a ground-truth track: slots every ``1 / rate_hz`` from
        ``anchor_s`` (default: the first time) within the track's segments (split at
        gaps longer than ``max_gap_s``: a sampled track's holes; ``inf`` for a track given
        by its vertices), positions interpolated [s, m]."""
        t = np.asarray(t_s, dtype="float64")
        xy = np.asarray(xy_m, dtype="float64").reshape(-1, 2)
        if t.ndim != 1 or len(t) != len(xy) or len(t) == 0:
            raise InputError("a track needs matching t_s and (x_m, y_m) rows", field="track")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(xy))):
            raise InputError("a track has a non-finite time or position", field="track")
        if np.any(np.diff(t) < 0):
            raise InputError("track times must not decrease", field="t_s")
        dt = 1.0 / self.rate_hz
        t0 = t[0] if anchor_s is None else anchor_s
        cut = np.flatnonzero(np.diff(t) > max_gap_s) + 1
        ts, xs, starts = [], [], []
        n = 0
        for a, b in zip(np.r_[0, cut], np.r_[cut, len(t)], strict=True):  # track segments
            k0 = math.ceil((t[a] - t0) / dt - 1e-9)
            k1 = math.floor((t[b - 1] - t0) / dt + 1e-9)
            if k1 < k0:
                continue
            tt = t0 + np.arange(k0, k1 + 1) * dt
            starts.append(n)
            n += len(tt)
            ts.append(tt)
            xs.append(np.column_stack([np.interp(tt, t[a:b], xy[a:b, 0]),
                                       np.interp(tt, t[a:b], xy[a:b, 1])]))
        if not ts:
            raise InputError(f"the track is shorter than one update period ({dt:g} s)",
                             field="track")
        return Grid(np.concatenate(ts), np.concatenate(xs), np.asarray(starts, np.int64))

    def simulate(self, t_s: np.ndarray, xy_m: np.ndarray, rng: np.random.Generator, *,
                 id: str | None = None, anchor_s: float | None = None,
                 max_gap_s: float = SEGMENT_GAP_S) -> TwinSimulation:
        """Positions the system would report for a ground-truth track.

        Parameters
        ----------
        t_s
            (N,) times of the track [s], not decreasing.
        xy_m
            (N, 2) ground-truth positions [m] (interpolated linearly between rows).
        rng
            Random generator.
        id
            Tag / track id reported (default: the recording's first).
        anchor_s
            Time of one update slot [s] (default: the track's first time); tracks of one
            scene share it so that camera frames coincide.
        max_gap_s
            Rows farther apart than this [s] are a hole in the track, not simulated
            (``inf``: rows are vertices, interpolate between all).
        """
        g = self.grid(t_s, xy_m, anchor_s=anchor_s, max_gap_s=max_gap_s)
        n = len(g.t_s)
        e = self.map_magnitudes(self.raw_errors(g, rng)[0])
        blind = self.availability.blind(g.xy_m)
        on = np.ones(n, dtype=bool)
        edges = np.r_[g.starts, n]
        for a, b in itertools.pairwise(edges):  # loop over segments
            on[a:b] = self.availability.simulate(int(b - a), rng)
        keep = on & ~blind
        q = self.bias.at(g.xy_m[keep])  # the field's uncertainty where reported
        xy = g.xy_m + e
        pos: dict[str, Any] = {
            "t_s": g.t_s[keep], "system": self.system,
            "id": str(id) if id is not None else self.ids[0],
            "x_m": xy[keep, 0], "y_m": xy[keep, 1],
            "z_m": np.full(int(keep.sum()), self.height_m)}
        if self.system == "cv":
            pos["camera"] = self.availability.camera_at(g.xy_m[keep], self.camera)
        truth = pd.DataFrame({"x_gt_m": g.xy_m[keep, 0], "y_gt_m": g.xy_m[keep, 1],
                              "extrapolated": q.extrapolated, "bias_sd_m": q.sd})
        counts = {"slots": n, "reported": int(keep.sum()), "dropped": int((~on & ~blind).sum()),
                  "blind": int(blind.sum()), "extrapolated": int(q.extrapolated.sum())}
        return TwinSimulation(pd.DataFrame(pos), truth, counts, g.t_s[~on & ~blind])

    # summaries -------------------------------------------------------------------------
    def integrated_time_slots(self) -> float:
        """Integrated autocorrelation time of the latent (mean of x and y) [slots]."""
        return float(np.mean(self.dependence.integrated_time()))

    def __repr__(self) -> str:
        """A few lines: what it models, its marginal, dependence and availability (the
        twin JSON, ``to_dict``, has all)."""
        return (f"TwinModel({self.name!r}, {self.system} {self.kind}, {self.rate_hz:.3g} Hz, "
                f"n={self.n:,})\n  marginal {self.marginal!r}\n"
                f"  dependence VAR({self.dependence.order}); reported "
                f"{self.availability.on_fraction:.1%} of the update slots")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lengths in metres, times in seconds)."""
        return {
            "name": self.name, "system": self.system, "kind": self.kind, "ids": list(self.ids),
            "rate_hz": self.rate_hz, "n": self.n,
            "height_m": None if math.isnan(self.height_m) else self.height_m,
            "camera": self.camera,
            "marginal": self.marginal.to_dict(),
            "bias_field": self.bias.to_dict(), "log_scale_field": self.log_scale.to_dict(),
            "magnitude_level_field": self.magnitude_level.to_dict(),
            "within_sd": self.within_sd,
            "residual": {"model": "Gaussian copula of the standardised residual (x, y): "
                                  "the direction",
                         "levels": self.residual_levels.tolist(),
                         "quantiles": self.residual_quantiles.tolist(), "unit": "1"},
            "dependence": {**self.dependence.to_dict(),
                           "integrated_time_slots": self.integrated_time_slots()},
            "availability": self.availability.to_dict(),
            "magnitude_map": {"levels": self.magnitude_levels.tolist(),
                              "generated_m": self.magnitude_generated_m.tolist(),
                              "target_m": self.magnitude_target_m.tolist()},
            "warnings": list(self.warnings), "provenance": dict(self.provenance)}

    def to_json(self) -> bytes:
        """A twin JSON document (``rtls-eval/twin/1``) holding this twin alone."""
        return TwinSet({self.name: self}, campaign=str(self.provenance.get("campaign", "")
                                                       )).to_json()

    @classmethod
    def from_json(cls, src: str | Path | bytes, name: str | None = None) -> TwinModel:
        """The twin of a twin JSON document (a path or the JSON bytes); ``name`` picks a
        configuration when the document holds several.

        Raises
        ------
        InputError
            Not a twin JSON, another schema version, several twins and no ``name``, or
            no twin of that name.
        """
        ts = (TwinSet.from_dict(orjson.loads(src)) if isinstance(src, bytes)
              else TwinSet.load(src))
        if name is None:
            if len(ts.twins) != 1:
                raise InputError(f"several twins ({', '.join(ts.twins)}): pass name=",
                                 field="name")
            return next(iter(ts.twins.values()))
        return ts[name]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TwinModel:
        """Inverse of :meth:`to_dict`.

        Raises
        ------
        InputError
            A key is missing or malformed.
        """
        try:
            res, mm = d["residual"], d["magnitude_map"]
            h = d.get("height_m")
            return cls(
                name=str(d["name"]), system=str(d["system"]), kind=str(d["kind"]),
                ids=tuple(str(i) for i in d["ids"]), rate_hz=float(d["rate_hz"]),
                marginal=ErrorModel.from_dict(d["marginal"]),
                bias=SpatialField.from_dict(d["bias_field"]),
                log_scale=SpatialField.from_dict(d["log_scale_field"]),
                magnitude_level=SpatialField.from_dict(d["magnitude_level_field"]),
                within_sd=float(d["within_sd"]),
                residual_levels=np.asarray(res["levels"], dtype="float64"),
                residual_quantiles=np.asarray(res["quantiles"], dtype="float64"),
                dependence=VarModel.from_dict(d["dependence"]),
                availability=Availability.from_dict(d["availability"]),
                magnitude_levels=np.asarray(mm["levels"], dtype="float64"),
                magnitude_generated_m=np.asarray(mm["generated_m"], dtype="float64"),
                magnitude_target_m=np.asarray(mm["target_m"], dtype="float64"),
                n=int(d["n"]), height_m=math.nan if h is None else float(h),
                camera=str(d.get("camera", "")), warnings=tuple(d.get("warnings", ())),
                provenance=dict(d.get("provenance", {})))
        except KeyError as exc:
            raise InputError(f"twin entry lacks key {exc.args[0]!r}",
                             field=str(exc.args[0])) from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"twin entry is malformed: {exc}") from None


# documents ------------------------------------------------------------------------------

#: Units of a twin document's numbers (one place).
UNITS: Mapping[str, str] = {
    "length": "m", "time": "s", "rate": "Hz", "bias_field": "m",
    "log_scale_field": "log m", "dependence": "update slots"}


@dataclass(frozen=True)
class TwinSet:
    """The twins of a campaign.

    Attributes
    ----------
    twins
        Twin by configuration name.
    skipped
        Configurations without a twin, with the reason.
    campaign
        Campaign name.
    """

    twins: Mapping[str, TwinModel]
    skipped: Mapping[str, str] = field(default_factory=dict)
    campaign: str = ""

    def __repr__(self) -> str:
        """One line per twin (at most a screen), and the skipped configurations."""
        rows = [f"TwinSet({self.campaign!r}, {len(self.twins)} twin(s), "
                f"{len(self.skipped)} skipped)"]
        rows += [f"  {name}: {t.system} {t.kind}, {t.rate_hz:.3g} Hz, {t.marginal!r}"
                 for name, t in list(self.twins.items())[:15]]
        if len(self.twins) > 15:
            rows.append(f"  ... and {len(self.twins) - 15} more")
        return "\n".join(rows)

    def __getitem__(self, name: str) -> TwinModel:
        try:
            return self.twins[name]
        except KeyError:
            why = self.skipped.get(name)
            raise InputError(f"no twin of {name!r}" + (f" ({why})" if why else "") +
                             f"; twins: {', '.join(self.twins) or 'none'}",
                             field="configuration") from None

    def to_json(self) -> bytes:
        """The document (indented, stable)."""
        return orjson.dumps({"schema": TWIN_SCHEMA, "rtls_eval": __version__,
                             "units": dict(UNITS), "campaign": self.campaign,
                             "twins": [t.to_dict() for t in self.twins.values()],
                             "skipped": dict(self.skipped)},
                            option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY)

    def save(self, path: str | Path) -> Path:
        """Write the document atomically."""
        return atomic_write(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> TwinSet:
        """Read a document.

        Raises
        ------
        InputError
            Not JSON, another schema (version), or a malformed twin (naming the file).
        """
        raw = read_bytes(path)
        try:
            doc = orjson.loads(raw)
        except orjson.JSONDecodeError as exc:
            raise InputError(f"not JSON ({exc})", path=path) from None
        return cls.from_dict(doc, path=path)

    @classmethod
    def from_dict(cls, doc: Any, *, path: str | Path | None = None) -> TwinSet:
        """From a parsed document (see :meth:`load`)."""
        schema = doc.get("schema") if isinstance(doc, Mapping) else None
        if schema != TWIN_SCHEMA:
            raise InputError(f"schema {schema!r} is not {TWIN_SCHEMA!r}: a twin JSON of "
                             "another version (refit it with `rtls-eval twin fit`)"
                             if isinstance(schema, str) and schema.startswith("rtls-eval/twin/")
                             else f"not a twin JSON (schema {schema!r}, expected "
                                  f"{TWIN_SCHEMA!r})", path=path, field="schema")
        twins: dict[str, TwinModel] = {}
        for i, t in enumerate(doc.get("twins", [])):
            try:
                m = TwinModel.from_dict(t)
            except InputError as exc:
                raise InputError(exc.detail, path=path,
                                 field=f"twins[{i}]" + (f".{exc.field}" if exc.field
                                                        else "")) from None
            twins[m.name] = m
        return cls(twins, dict(doc.get("skipped", {})), str(doc.get("campaign", "")))



# helpers --------------------------------------------------------------------------------

def _configuration(result: CampaignResult, name: str) -> ConfigurationResult:
    for c in result.configurations:
        if c.name == name:
            return c
    raise InputError(f"no configuration {name!r}; the campaign has: "
                     f"{', '.join(c.name for c in result.configurations)}",
                     field="configuration")


def _regions(result: CampaignResult, c: ConfigurationResult) -> tuple[Region, ...]:
    """Confidence regions of a CV configuration: its source's calibration JSON, else the
    manifest's ``[cameras]``."""
    camp = result.campaign
    source = {s.name: s.source for s in camp.static} | {s.name: s.source for s in camp.mobile}
    src = camp.sources.get(source[c.name]) if c.name in source else None
    if src is not None and src.cameras is not None and src.cameras.is_file():
        regs = Calibration.from_json(src.cameras).regions
        if regs:
            return tuple(regs)
    if camp.cameras is not None:
        return tuple(r for r in camp.cameras.regions if isinstance(r, Region))
    return ()


def _rows(f: pd.DataFrame, stationary: bool) -> dict[str, np.ndarray]:
    """Sorted per-sample arrays with a segment key (id and, static, point)."""
    need = [c for c in ("t_s", "x_m", "y_m", "x_gt_m", "y_gt_m") if c not in f]
    if need:
        raise InputError(f"error rows lack {', '.join(need)}", field=need[0])
    vec = error_vectors(f)
    assert vec is not None
    idc = (pd.Categorical(f["id"].astype(str)).codes.astype(np.int64) if "id" in f
           else np.zeros(len(f), np.int64))
    if "point" in f:
        pt = pd.Series(f["point"]).astype(str)
        pt = pt.where(pd.Series(f["point"]).notna().to_numpy(), "")
        pc = pd.Categorical(pt).codes.astype(np.int64)
    else:
        pc = np.zeros(len(f), np.int64)
    t = f["t_s"].to_numpy(dtype="float64")
    key = idc * (pc.max() + 1) + pc if stationary else idc
    order = np.lexsort((t, key))
    out = {"t": t[order], "key": key[order], "group": pc[order],
           "x_gt": f["x_gt_m"].to_numpy(dtype="float64")[order],
           "y_gt": f["y_gt_m"].to_numpy(dtype="float64")[order],
           "dx": np.asarray(vec[0], dtype="float64")[order],
           "dy": np.asarray(vec[1], dtype="float64")[order]}
    ok = np.isfinite(out["dx"]) & np.isfinite(out["dy"]) & np.isfinite(out["x_gt"])
    return {k: v[ok] for k, v in out.items()}


def _segment_starts(rows: Mapping[str, np.ndarray]) -> np.ndarray:
    t, key = rows["t"], rows["key"]
    new = np.r_[True, (np.diff(key) != 0) | (np.diff(t) > SEGMENT_GAP_S)]
    return np.flatnonzero(new)


def _update_period(rows: Mapping[str, np.ndarray]) -> float:
    t, key = rows["t"], rows["key"]
    dt = np.diff(t)
    same = (np.diff(key) == 0) & (dt > 0)
    if not same.any():
        raise FitError("no two samples of one segment: no update rate")
    return float(np.median(dt[same]))


def _grid(rows: Mapping[str, np.ndarray], dt: float) -> tuple[Grid, np.ndarray]:
    """The recording's update grid and each sample's slot (-1 for a second sample in one
    slot: it is fitted as a residual but is not the latent of a slot)."""
    t = rows["t"]
    starts = _segment_starts(rows)
    edges = np.r_[starts, len(t)]
    slot = np.empty(len(t), np.int64)
    ts, xs, gstarts = [], [], []
    n = 0
    for a, b in itertools.pairwise(edges):  # loop over segments
        k = np.rint((t[a:b] - t[a]) / dt).astype(np.int64)
        k = np.maximum.accumulate(k)
        dup = np.r_[False, np.diff(k) == 0]  # a second sample in a slot (jitter)
        m = int(k[-1]) + 1
        tt = t[a] + np.arange(m) * dt
        gstarts.append(n)
        slot[a:b] = np.where(dup, -1, n + k)
        ts.append(tt)
        xs.append(np.column_stack([np.interp(tt, t[a:b], rows["x_gt"][a:b]),
                                   np.interp(tt, t[a:b], rows["y_gt"][a:b])]))
        n += m
    return Grid(np.concatenate(ts), np.concatenate(xs), np.asarray(gstarts, np.int64)), slot


def _group_means(groups: np.ndarray, xy_gt: np.ndarray, d: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per support group: the mean GT location, the mean of each column of ``d``, the
    sampling variance of those means (per component, autocorrelation-corrected), and
    (n, n_eff)."""
    codes = np.unique(groups)
    sup, mean, var, ns = [], [], [], []
    total_var = float(np.mean(np.var(d, axis=0)))
    for g in codes:  # loop over points (few)
        s = groups == g
        x = d[s]
        n = int(s.sum())
        tau = max(integrated_autocorrelation_time(x[:, j]) for j in range(x.shape[1])) \
            if n >= 10 else float(n)
        neff = max(n / tau, 1.0)
        v = float(np.mean(np.var(x, axis=0, ddof=1))) if n > 1 else total_var
        sup.append(xy_gt[s].mean(axis=0))
        mean.append(x.mean(axis=0))
        var.append(v / neff)
        ns.append((n, neff))
    return (np.asarray(sup), np.asarray(mean), np.asarray(var), np.asarray(ns, dtype=float))


def _starts_after_removal(starts: np.ndarray, removed: np.ndarray) -> np.ndarray:
    """Segment starts of a grid after the ``removed`` slots are taken out."""
    keep_before = np.r_[0, np.cumsum(~removed)]
    return np.unique(keep_before[starts])
