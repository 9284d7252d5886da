"""Checks of a twin against its recording (the validation of docs/twin.md).

Every check compares a statistic of the recording with the same statistic of a simulation
(or of many) and says whether it passes and by which rule:

- ``table3.<stat>``: the simulated statistic inside the recording's 95 % interval, a
  moving-block bootstrap within segments (blocks of three integrated autocorrelation
  times, so that the interval has the recording's dependence; the per-point biases are
  features of the site and are not resampled);
- ``table4.shape`` / ``table4.scale_m``: the simulated Gamma fit inside the recording's
  Table 4 interval (:attr:`ConfigurationResult.ci`);
- ``tau_int``: the integrated autocorrelation time of the magnitudes (an AR estimate,
  :func:`ar_integrated_time`; mean over segments, weighted by length) within 20 % of the
  recording's;
- ``point <name>`` (static configurations): the mean error magnitude at each point within
  two standard errors of the difference, ``2 sqrt(se_rec^2 + se_sim^2)``, each
  ``sd sqrt(tau / n)``. A walk passes a point for a second or two, a few effective
  samples, so mobile configurations are checked out of sample instead
  (:func:`out_of_sample`);
- ``gaps``: the gap lengths (missing update slots between consecutive samples) equal in
  distribution by a two-sample Kolmogorov-Smirnov test at 1 %.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps
from scipy.spatial import cKDTree

from rtls_eval.models.bootstrap import fit_ar, normal_scores
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.models.gamma import fit_gamma, fit_gamma_censored
from rtls_eval.results import CampaignResult, ConfigurationResult
from rtls_eval.twin.model import SEGMENT_GAP_S, TwinModel
from rtls_eval.twin.scene import recorded_tracks

#: Table 3 statistics checked.
TABLE3_STATS: tuple[str, ...] = ("mean", "std", "median", "p90", "p95", "rmse")

#: Largest relative difference of tau_int.
TAU_TOLERANCE = 0.20

#: Highest AR order of the autocorrelation-time estimate.
AR_ORDER = 20

#: Significance level of the gap-length test.
GAP_ALPHA = 0.01


@dataclass(frozen=True)
class Check:
    """One validation check.

    Attributes
    ----------
    configuration, check
        What is checked (``table3.mean``, ``tau_int``, ``point GT3``, ...).
    recorded, simulated
        The statistic of the recording and of the simulation [m, slots or 1].
    low, high
        The acceptance band of ``simulated`` (for ``gaps``: the p-value and the level).
    passed
        Whether the check passes.
    rule
        The rule, in words.
    """

    configuration: str
    check: str
    recorded: float
    simulated: float
    low: float
    high: float
    passed: bool
    rule: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {k: getattr(self, k) for k in ("configuration", "check", "recorded",
                                               "simulated", "low", "high", "passed", "rule")}


def _stat(x: np.ndarray, name: str, axis: int = -1) -> np.ndarray:
    if name == "mean":
        return np.asarray(np.mean(x, axis=axis))
    if name == "std":
        return np.asarray(np.std(x, axis=axis, ddof=1))
    if name == "rmse":
        return np.asarray(np.sqrt(np.mean(x * x, axis=axis)))
    q = {"median": 50.0, "p90": 90.0, "p95": 95.0}[name]
    return np.asarray(np.percentile(x, q, axis=axis))


def segments(frame: pd.DataFrame, stationary: bool) -> list[np.ndarray]:
    """Row indices of each segment in time order: an id (and, static, a point), split at
    gaps longer than :data:`rtls_eval.twin.model.SEGMENT_GAP_S`."""
    t = frame["t_s"].to_numpy(dtype="float64")
    key = np.zeros(len(frame), np.int64)
    if "id" in frame:
        key = pd.Categorical(frame["id"].astype(str)).codes.astype(np.int64)
    if stationary and "point" in frame:
        pc = pd.Categorical(frame["point"].astype(str)).codes.astype(np.int64)
        key = key * (pc.max() + 1) + pc
    order = np.lexsort((t, key))
    new = np.r_[True, (np.diff(key[order]) != 0) | (np.diff(t[order]) > SEGMENT_GAP_S)]
    starts = np.flatnonzero(new)
    return [order[a:b] for a, b in zip(starts, np.r_[starts[1:], len(order)], strict=True)]


def ar_integrated_time(x: np.ndarray, max_order: int = AR_ORDER) -> float:
    """Integrated autocorrelation time [samples] of the normal scores of ``x`` from an
    AR(p) fit (order by AIC): ``S(0) / gamma_0 = sigma_e^2 / (gamma_0 (1 - sum phi)^2)``.

    Far less variable than a windowed sum of autocorrelations on the few-thousand-sample
    segments of a campaign (a 40 s walk at 50 Hz with tau near 45 has about 45 effective
    samples), so a twin's dependence can be compared with a recording's."""
    coef, var_ratio = fit_ar(normal_scores(np.asarray(x, dtype="float64")), max_order)
    return float(1.0 / (var_ratio * (1.0 - coef.sum()) ** 2))


def tau_int(frame: pd.DataFrame, stationary: bool) -> float:
    """Integrated autocorrelation time of the error magnitudes [samples]
    (:func:`ar_integrated_time`): the mean over segments of at least 50 samples, weighted
    by their length."""
    e = frame["error_m"].to_numpy(dtype="float64")
    taus, ns = [], []
    for s in segments(frame, stationary):  # loop over segments
        if len(s) >= 50:
            taus.append(ar_integrated_time(e[s]))
            ns.append(len(s))
    return float(np.average(taus, weights=ns)) if taus else math.nan


def table3_intervals(frame: pd.DataFrame, stationary: bool, *, n_resamples: int = 400,
                     level: float = 0.95, rng: np.random.Generator | int = 0
                     ) -> dict[str, tuple[float, float]]:
    """Moving-block bootstrap intervals of :data:`TABLE3_STATS` [m] (see the module
    notes)."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    e = frame["error_m"].to_numpy(dtype="float64")
    segs = segments(frame, stationary)
    block = max(1, math.ceil(3.0 * tau_int(frame, stationary)))
    parts = []
    for s in segs:  # loop over segments: blocks drawn within each
        n = len(s)
        length = min(block, n)
        k = math.ceil(n / length)
        starts = gen.integers(0, n - length + 1, size=(n_resamples, k))
        idx = (starts[..., None] + np.arange(length)).reshape(n_resamples, -1)[:, :n]
        parts.append(e[s][idx])
    boot = np.concatenate(parts, axis=1)
    a = (1.0 - level) / 2.0 * 100.0
    out = {}
    for name in TABLE3_STATS:
        v = _stat(boot, name, axis=1)
        out[name] = (float(np.percentile(v, a)), float(np.percentile(v, 100.0 - a)))
    return out


def gap_lengths(frame: pd.DataFrame, stationary: bool, rate_hz: float) -> np.ndarray:
    """Missing update slots between consecutive samples of each segment (gaps of at least
    one slot) [count]."""
    t = frame["t_s"].to_numpy(dtype="float64")
    out = []
    for s in segments(frame, stationary):  # loop over segments
        k = np.rint(np.diff(t[s]) * rate_hz).astype(np.int64) - 1
        out.append(k[k >= 1])
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def point_means(frame: pd.DataFrame, stationary: bool) -> dict[str, tuple[float, float]]:
    """Per point: the mean error magnitude and its standard error ``sd sqrt(tau / n)`` [m]
    (the segments of each point pooled)."""
    if "point" not in frame:
        return {}
    e = frame["error_m"].to_numpy(dtype="float64")
    pts = frame["point"].astype(str).to_numpy()
    out = {}
    for p in pd.unique(pts):  # loop over points
        s = pts == p
        n = int(s.sum())
        if n < 10:
            continue
        sub = frame[s]
        tau = tau_int(sub, stationary)
        tau = 1.0 if math.isnan(tau) else tau
        out[str(p)] = (float(e[s].mean()), float(e[s].std(ddof=1) * math.sqrt(tau / n)))
    return out


def compare(original: ConfigurationResult, simulated: pd.DataFrame | Sequence[pd.DataFrame],
            *, rate_hz: float, rng: np.random.Generator | int = 0) -> list[Check]:
    """Every check of simulated error frames (``t_s, id, point, error_m``: one, or
    replicates of the same ground truth) against the configuration they should reproduce.

    With replicates, a check's simulated statistic is their mean (the twin's expectation on
    the recorded ground truth); the per-point tolerance uses the standard error of that
    mean, and the gap test pools the replicates' gaps."""
    f = original.errors.frame
    if f is None:
        raise ValueError(f"{original.name}: no per-sample rows to validate against")
    frames = [simulated] if isinstance(simulated, pd.DataFrame) else list(simulated)
    stationary, name = original.configuration.stationary, original.name
    r = len(frames)
    errs = [s["error_m"].to_numpy(dtype="float64") for s in frames]
    out: list[Check] = []
    iv = table3_intervals(f, stationary, rng=rng)
    rec = f["error_m"].to_numpy(dtype="float64")
    mean_of = f"mean of {r} simulations" if r > 1 else "one simulation"
    for st in TABLE3_STATS:
        lo, hi = iv[st]
        v = float(np.mean([_stat(e, st) for e in errs]))
        out.append(Check(name, f"table3.{st}", float(_stat(rec, st)), v, lo, hi,
                         lo <= v <= hi, f"{mean_of} inside the recording's 95 % "
                                        "block-bootstrap interval"))
    if original.ci is not None and original.gamma is not None:
        rule = original.small_values  # the simulations under the recording's policy
        fits = [fit_gamma_censored(e, rule.threshold_m) if rule.threshold_m is not None
                else fit_gamma(rule.apply(e).observed) for e in errs]
        # results.json's names: the scale in metres is ``scale_m``
        for key, field, rv in (("shape", "shape", original.gamma.shape),
                               ("scale_m", "scale", original.gamma.scale)):
            sv = float(np.mean([getattr(g, field) for g in fits]))
            lo, hi = getattr(original.ci, field)
            out.append(Check(name, f"table4.{key}", rv, sv, lo, hi, lo <= sv <= hi,
                             f"{mean_of} inside the recording's Table 4 95 % interval"))
    tr = tau_int(f, stationary)
    ts = float(np.mean([tau_int(s, stationary) for s in frames]))
    out.append(Check(name, "tau_int", tr, ts, tr * (1 - TAU_TOLERANCE),
                     tr * (1 + TAU_TOLERANCE), abs(ts - tr) <= TAU_TOLERANCE * tr,
                     f"{mean_of} within 20 % of the recording's"))
    if stationary:
        pr = point_means(f, stationary)
        ps = [point_means(s, stationary) for s in frames]
        for p, (mr, ser) in pr.items():
            got = [x[p] for x in ps if p in x]
            if not got:
                continue
            ms = float(np.mean([g[0] for g in got]))
            ses = float(np.mean([g[1] for g in got])) / math.sqrt(len(got))
            tol = 2.0 * math.hypot(ser, ses)
            out.append(Check(name, f"point {p}", mr, ms, mr - tol, mr + tol,
                             abs(ms - mr) <= tol,
                             f"{mean_of} within two standard errors of the difference"))
    gr = gap_lengths(f, stationary, rate_hz)
    gs = np.concatenate([gap_lengths(s, stationary, rate_hz) for s in frames])
    if gr.size >= 5 and gs.size >= 5:
        pv = float(sps.ks_2samp(gr, gs).pvalue)
        out.append(Check(name, "gaps", float(gr.mean()), float(gs.mean()), pv, GAP_ALPHA,
                         pv >= GAP_ALPHA, "two-sample KS p-value at least 0.01 (recorded "
                                          "and simulated: mean gap [slots]; low: p-value)"))
    return out


def error_frame(original: ConfigurationResult, twin: TwinModel, rng: np.random.Generator
                ) -> pd.DataFrame:
    """``t_s, id, point, error_m`` of one simulation of the twin on the configuration's
    recorded ground truth (points: the recording's GT point of the nearest ground truth)."""
    f = original.errors.frame
    assert f is not None
    pts = f["point"].astype(str).to_numpy() if "point" in f else None
    gxy = f[["x_gt_m", "y_gt_m"]].to_numpy(dtype="float64")
    rows = []
    for tag, t, xy in recorded_tracks(original):  # loop over ids
        s = twin.simulate(t, xy, rng, id=tag)
        txy = s.truth[["x_gt_m", "y_gt_m"]].to_numpy()
        e = np.hypot(*(s.positions[["x_m", "y_m"]].to_numpy() - txy).T)
        d = {"t_s": s.positions["t_s"].to_numpy(), "id": tag, "error_m": e}
        if pts is not None:
            d["point"] = pts[cKDTree(gxy).query(txy)[1]]
        rows.append(pd.DataFrame(d))
    return pd.concat(rows, ignore_index=True)


def round_trip(original: CampaignResult, simulated: CampaignResult,
               twins: Mapping[str, TwinModel], *, replicates: int = 20, seed: int = 0
               ) -> list[Check]:
    """:func:`compare` for every configuration of ``simulated`` (a campaign written by
    :func:`rtls_eval.simulate.simulate_campaign` and evaluated through the readers) that
    has a twin: the simulated campaign is the first replicate, ``replicates - 1`` more are
    simulated on the same recorded ground truth."""
    out: list[Check] = []
    rng = np.random.default_rng([seed, 31])
    for c in simulated.configurations:
        if c.name not in twins or c.errors.rows is None:
            continue
        o = next(x for x in original.configurations if x.name == c.name)
        frames = [c.errors.frame] + [error_frame(o, twins[c.name], rng)
                                     for _ in range(replicates - 1)]
        out += compare(o, frames, rate_hz=twins[c.name].rate_hz, rng=seed)
    return out


def gamma_parameter_draws(twin: TwinModel, n_eff: float, size: int,
                          rng: np.random.Generator) -> list[tuple[float, float]]:
    """Gamma (shape, scale [m]) draws from the asymptotic sampling distribution of the
    twin's marginal fitted on ``n_eff`` effective samples (the inverse Fisher information
    ``[[psi'(a), 1/b], [1/b, a/b^2]]^-1 / n_eff``); non-positive draws are redrawn."""
    from scipy.special import polygamma

    a, b = twin.marginal.params["shape"], twin.marginal.params["scale_m"]
    info = np.array([[float(polygamma(1, a)), 1.0 / b], [1.0 / b, a / (b * b)]])
    cov = np.linalg.inv(info) / max(n_eff, 2.0)
    out: list[tuple[float, float]] = []
    while len(out) < size:
        d = rng.multivariate_normal([a, b], cov, size=size)
        out += [(float(x), float(y)) for x, y in d if x > 0 and y > 0]
    return out[:size]


def out_of_sample(result: CampaignResult, configuration: str, *, split: float = 0.5,
                  n_simulations: int = 200, level: float = 0.95, seed: int = 0,
                  statistics: Sequence[str] = TABLE3_STATS,
                  parameter_uncertainty: bool = True) -> list[Check]:
    """Fit on the samples before ``split`` of the time span, simulate the rest's ground
    truth ``n_simulations`` times, and check that each recorded statistic of the rest is in
    the central ``level`` band of the simulated ones.

    With ``parameter_uncertainty`` (Gamma marginals), each simulation draws its Gamma
    parameters from their sampling distribution on the fitted part's effective sample size
    ``n / tau_int``: the band is then a predictive band, not only the simulation noise
    around the fitted values."""
    c = next(x for x in result.configurations if x.name == configuration)
    f = c.errors.frame
    if f is None:
        raise ValueError(f"{configuration}: no per-sample rows")
    t = f["t_s"].to_numpy(dtype="float64")
    t_cut = float(t.min() + split * (t.max() - t.min()))
    twin = TwinModel.fit(result, configuration, window=(-math.inf, t_cut), seed=seed)
    rest = f[t >= t_cut].sort_values("t_s", kind="stable")
    tt = rest["t_s"].to_numpy(dtype="float64")
    gxy = rest[["x_gt_m", "y_gt_m"]].to_numpy(dtype="float64")
    rng = np.random.default_rng(seed)
    sims = np.empty((n_simulations, len(statistics)))
    draws: list[tuple[float, float]] = []
    if parameter_uncertainty and twin.marginal.family == "gamma":
        head = f[t < t_cut]
        n_eff = len(head) / max(tau_int(head, c.configuration.stationary), 1.0)
        draws = gamma_parameter_draws(twin, n_eff, n_simulations, rng)
    for k in range(n_simulations):  # the band: many simulated second halves
        tw = twin.with_marginal(ErrorModel.gamma(*draws[k])) if draws else twin
        s = tw.simulate(tt, gxy, rng)
        err = np.hypot(s.positions["x_m"].to_numpy() - s.truth["x_gt_m"].to_numpy(),
                       s.positions["y_m"].to_numpy() - s.truth["y_gt_m"].to_numpy())
        sims[k] = [float(_stat(err, st)) for st in statistics]
    a = (1.0 - level) / 2.0 * 100.0
    rec = rest["error_m"].to_numpy(dtype="float64")
    out = []
    for j, st in enumerate(statistics):
        lo, hi = np.percentile(sims[:, j], [a, 100.0 - a])
        v = float(_stat(rec, st))
        out.append(Check(configuration, f"out_of_sample.{st}", v, float(np.median(sims[:, j])),
                         float(lo), float(hi), bool(lo <= v <= hi),
                         f"the recorded second part inside the central {level:.0%} of "
                         f"{n_simulations} simulated ones"))
    return out
