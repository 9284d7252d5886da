"""Model comparison for error magnitudes: Gamma against the usual alternatives.

Families fitted by maximum likelihood (location 0 for all):

- ``gamma`` — the paper's model (Eq. 4), from sufficient statistics;
- ``rayleigh`` — the exact law of the error norm of an isotropic 2D Gaussian error;
- ``weibull`` — shape by Newton/Brent on its profile-likelihood equation;
- ``lognormal`` — closed form on log x;
- ``gauss+gamma`` — the literature's two-component model (a Gaussian for LOS plus a Gamma
  for NLOS, e.g. Otim et al. 2019), fitted by EM.

They are ranked by AIC, or, when the samples are autocorrelated (a walk) or clustered (GT
points), by AIC with the log-likelihood scaled to the effective sample size (``aic_eff``):
an iid AIC difference of hundreds on 10^4 correlated samples can be a few units of real
evidence. The table also gives log-likelihood, BIC, the paper's GOF and the
Kolmogorov-Smirnov statistic.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import FitError
from rtls_eval.models.families import Distribution, check_params, family, scaled
from rtls_eval.models.gamma import ecdf_at_sorted, fit_gamma, gamma_shape_mle

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


@dataclass(frozen=True)
class ModelFit(Distribution):
    """One family fitted to one sample: a :class:`~rtls_eval.models.families.Distribution`
    with its fit statistics.

    Attributes
    ----------
    family
        Family name (:data:`rtls_eval.models.families.FAMILIES`).
    params
        Parameters by name, lengths in metres (``scale_m``, ``sigma_m``, ``mu_m``,
        ``mu_log_m``).
    k
        Number of free parameters.
    loglik, aic, bic
        Log-likelihood (of the values in metres), Akaike and Bayesian information criteria.
    gof_mse, ks
        The paper's GOF (right-continuous ECDF vs model CDF, squared, mean) and the KS
        statistic.
    n
        Values fitted.
    iterations
        EM iterations (mixture only).
    """

    family: str
    params: dict[str, float]
    k: int
    loglik: float
    aic: float
    bic: float
    gof_mse: float
    ks: float
    n: int = 0
    iterations: int = 0
    n_eff: float = math.nan

    @property
    def aic_eff(self) -> float:
        """AIC with the log-likelihood scaled to the effective sample size,
        ``2k - 2 loglik n_eff / n``: on autocorrelated samples the iid log-likelihood
        counts each piece of information n / n_eff times (NaN without n_eff)."""
        if not (self.n_eff > 0) or not self.n:
            return math.nan
        return 2 * self.k - 2 * self.loglik * self.n_eff / self.n

    def to_dict(self) -> dict[str, Any]:
        """The ranking entry of results.json."""
        d = {"family": self.family, "params": self.params, "k": self.k,
             "loglik": self.loglik, "aic": self.aic, "bic": self.bic,
             "gof_mse": self.gof_mse, "ks": self.ks}
        if math.isfinite(self.aic_eff):
            d["aic_eff"] = self.aic_eff
        return d


def _finish(fam: str, params: dict[str, float], loglik: float, xs: np.ndarray,
            iterations: int = 0) -> ModelFit:
    n = xs.size
    spec = family(fam)
    p = check_params(fam, params)
    f = spec.cdf(p, xs)
    gof = float(np.mean((ecdf_at_sorted(xs) - f) ** 2))
    i = np.arange(1, n + 1)
    ks = float(max(np.max(i / n - f), np.max(f - (i - 1) / n)))
    k = spec.k
    return ModelFit(fam, p, k, float(loglik), 2 * k - 2 * loglik,
                    k * math.log(n) - 2 * loglik, gof, ks, n, iterations)


def fit_rayleigh(xs: np.ndarray) -> ModelFit:
    """Rayleigh MLE: sigma^2 = sum(x^2) / (2n)."""
    n = xs.size
    s2 = float(np.dot(xs, xs)) / (2 * n)
    ll = float(np.sum(np.log(xs))) - n * math.log(s2) - n
    sig = math.sqrt(s2)
    return _finish("rayleigh", {"sigma_m": sig}, ll, xs)


def fit_lognormal(xs: np.ndarray) -> ModelFit:
    """Lognormal MLE: mu and sigma of log x (ddof = 0)."""
    lx = np.log(xs)
    mu = float(lx.mean())
    sig = float(lx.std())
    if sig == 0:
        raise FitError("lognormal: all values equal")
    n = xs.size
    ll = -float(lx.sum()) - n * (math.log(sig) + _LOG_SQRT_2PI) - n / 2
    return _finish("lognormal", {"mu_log_m": mu, "sigma_log": sig}, ll, xs)


def fit_weibull(xs: np.ndarray) -> ModelFit:
    """Weibull MLE (location 0): the shape solves the profile equation, by Brent."""
    lx = np.log(xs)
    mlx = float(lx.mean())
    z = lx - lx.max()  # x^k / max^k, for overflow safety

    def eq(k: float) -> float:
        w = np.exp(k * z)
        return float(np.dot(w, lx) / w.sum()) - 1.0 / k - mlx

    lo, hi = 1e-3, 1.0
    while eq(hi) < 0 and hi < 1e4:
        hi *= 2
    k = scipy.optimize.brentq(eq, lo, hi, xtol=1e-14, rtol=1e-13)
    lam = math.exp(lx.max()) * float(np.mean(np.exp(k * z))) ** (1 / k)
    n = xs.size
    ll = n * (math.log(k) - k * math.log(lam)) + (k - 1) * float(lx.sum()) - n
    return _finish("weibull", {"shape": k, "scale_m": lam}, ll, xs)


def fit_gamma_model(xs: np.ndarray) -> ModelFit:
    """The paper's Gamma model (location 0)."""
    g = fit_gamma(xs, full=False)
    return _finish("gamma", {"shape": g.shape, "scale_m": g.scale}, g.loglik, xs)


def fit_gauss_gamma(xs: np.ndarray, *, max_iter: int = 300, tol: float = 1e-9) -> ModelFit:
    """Two-component mixture: weight*Normal(mu, sigma) + (1-weight)*Gamma(shape, scale), EM.

    Starts with the Gaussian on the lower half of the sample and the Gamma on all of it;
    stops when the log-likelihood changes by less than ``tol`` (relative).
    """
    n = xs.size
    lx = np.log(xs)
    half = xs[: max(2, n // 2)]
    w, mu, sd = 0.5, float(half.mean()), float(half.std()) or float(xs.std())
    g = fit_gamma(xs, full=False)
    a, b = g.shape, g.scale
    ll_old = -np.inf
    it = 0
    while it < max_iter:  # EM iterations, each vectorised over the sample
        it += 1
        lp1 = math.log(w) - 0.5 * ((xs - mu) / sd) ** 2 - math.log(sd) - _LOG_SQRT_2PI
        lp2 = (math.log1p(-w) - scipy.special.gammaln(a) - a * math.log(b) + (a - 1) * lx - xs / b)
        m = np.maximum(lp1, lp2)
        tot = m + np.log(np.exp(lp1 - m) + np.exp(lp2 - m))
        ll = float(tot.sum())
        r = np.exp(lp1 - tot)
        sr = float(r.sum())
        if abs(ll - ll_old) <= tol * abs(ll) or sr < 1e-9 or sr > n - 1e-9:
            break
        ll_old = ll
        w = min(max(sr / n, 1e-9), 1 - 1e-9)
        mu = float(np.dot(r, xs) / sr)
        sd = max(math.sqrt(float(np.dot(r, (xs - mu) ** 2)) / sr), 1e-12)
        q = 1.0 - r
        sq = n - sr
        mean_q = float(np.dot(q, xs)) / sq
        s = math.log(mean_q) - float(np.dot(q, lx)) / sq
        if s > 0:
            a, _ = gamma_shape_mle(s)
            b = mean_q / a
    params = {"weight_gauss": w, "mu_m": mu, "sigma_m": sd, "shape": a, "scale_m": b}
    return _finish("gauss+gamma", params, ll, xs, iterations=it)


FITTERS: dict[str, Callable[[np.ndarray], ModelFit]] = {
    "gamma": fit_gamma_model,
    "rayleigh": fit_rayleigh,
    "weibull": fit_weibull,
    "lognormal": fit_lognormal,
    "gauss+gamma": fit_gauss_gamma,
}


def compare_models(x: Any, families: tuple[str, ...] = tuple(FITTERS), *,
                   n_eff: float | None = None) -> list[ModelFit]:
    """Fit each family to the positive values ``x``; return the fits ranked by AIC, or,
    given the values' effective sample size ``n_eff`` (autocorrelated or clustered
    samples), by :attr:`ModelFit.aic_eff`.

    A family that cannot be fitted is left out of the list (never silently: its failure is
    raised if it is the only one asked for).
    """
    xs = np.sort(np.asarray(x, dtype="float64").ravel())
    if xs.size < 2 or not np.all(np.isfinite(xs)) or xs[0] <= 0:
        fit_gamma(xs)  # raises the specific FitError
    out = []
    errors = []
    for f in families:
        try:
            out.append(FITTERS[f](xs))
        except (FitError, ValueError, RuntimeError) as exc:
            errors.append(f"{f}: {exc}")
    if not out:
        raise FitError("no model could be fitted: " + "; ".join(errors))
    if n_eff is not None and n_eff > 0:
        ne = float(min(n_eff, xs.size))
        return sorted((dataclasses.replace(m, n_eff=ne) for m in out),
                      key=lambda m: m.aic_eff)
    return sorted(out, key=lambda m: m.aic)


def comparison_table(fits: list[ModelFit], *, unit_scale: float = 1.0) -> pd.DataFrame:
    """One row per family: rank, k, loglik, AIC, BIC, delta AIC, GOF, KS, parameters.

    ``unit_scale`` converts length parameters from metres (e.g. 100 for cm; the ``_m``
    suffix is then dropped from their names and the caller states the unit).
    """
    best = min(m.aic for m in fits)
    eff = [m.aic_eff for m in fits if math.isfinite(m.aic_eff)]
    best_eff = min(eff) if eff else math.nan
    rows = []
    for rank, m in enumerate(fits, start=1):
        p = scaled(m.family, m.params, unit_scale)
        row = {"rank": rank, "family": m.family, "k": m.k, "loglik": m.loglik,
               "aic": m.aic, "bic": m.bic, "delta_aic": m.aic - best}
        if eff:
            row.update({"n_eff": m.n_eff, "aic_eff": m.aic_eff,
                        "delta_aic_eff": m.aic_eff - best_eff})
        row.update({"gof_mse": m.gof_mse, "ks": m.ks,
                    "params": "; ".join(f"{k}={v:.6g}" for k, v in p.items())})
        rows.append(row)
    return pd.DataFrame(rows)


__all__ = ["FITTERS", "ModelFit", "compare_models", "comparison_table"]
