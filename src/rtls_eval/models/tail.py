"""Gross failures: a Gamma bulk plus a broad outlier component, and the heavy-tail checks.

UWB multilateration fails now and then by metres (NLOS, a wrong anchor): a few such errors
among thousands of centimetre-level ones leave the Gamma bulk almost unchanged but make its
tail wrong (the sample skewness many times the model's, the 99.9 % off by decimetres). The
mixture here says how many there are:

    f(x) = (1 - w) Gamma(x; alpha, beta) + w / x_max       (0 <= x <= x_max)

with the outlier component uniform up to the largest error, fitted by EM (the Gamma step a
weighted MLE: ``log(mean_w) - mean_w(log x) = log(alpha) - digamma(alpha)``). Its 99.9 %
is the mixture's quantile.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import FitError
from rtls_eval.models.gamma import gamma_shape_mle

#: EM iterations at most, and the relative log-likelihood change that stops it.
EM_ITERATIONS = 500
EM_TOL = 1e-10


@dataclass(frozen=True)
class TailModel:
    """Gamma bulk plus a uniform outlier component on [0, x_max].

    Attributes
    ----------
    shape, scale_m
        The bulk's alpha [-] and beta [m].
    outlier_fraction
        w: the share of gross failures.
    x_max_m
        Upper end of the outlier component (the largest error) [m].
    loglik
        Log-likelihood of the mixture.
    q999_m
        The mixture's 99.9 % quantile [m].
    iterations
        EM iterations.
    n_fitted
        Values EM ran on: all of them up to :data:`TAIL_MAX_N`, else the size of the
        weighted stratified sample (``loglik`` is always that of all values).
    """

    shape: float
    scale_m: float
    outlier_fraction: float
    x_max_m: float
    loglik: float
    q999_m: float
    iterations: int
    n_fitted: int

    def cdf(self, x: Any) -> np.ndarray:
        """Mixture CDF at ``x`` [m]."""
        x = np.asarray(x, dtype="float64")
        g = scipy.special.gammainc(self.shape, x / self.scale_m)
        return np.asarray((1 - self.outlier_fraction) * g + self.outlier_fraction
                          * np.clip(x / self.x_max_m, 0.0, 1.0))

    def ppf(self, q: float) -> float:
        """Mixture quantile [m] (Brent on the CDF)."""
        hi = max(self.x_max_m, float(scipy.special.gammaincinv(self.shape, q) * self.scale_m))
        lo = float(scipy.special.gammaincinv(self.shape, min(q, 1e-12)) * self.scale_m) or 1e-300
        # on log x: the bracket may span from micrometres to an impossible 1e27 m
        lv = scipy.optimize.brentq(lambda v: float(self.cdf(math.exp(v))) - q, math.log(lo),
                                   math.log(hi), xtol=1e-12, rtol=1e-12, maxiter=500)
        return float(math.exp(lv))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"shape": self.shape, "scale_m": self.scale_m,
                "outlier_fraction": self.outlier_fraction, "x_max_m": self.x_max_m,
                "loglik": self.loglik, "q999_m": self.q999_m, "iterations": self.iterations,
                "n_fitted": self.n_fitted}


#: Values the EM iterates on at most; beyond, a stratified systematic sample (see
#: :func:`fit_tail_model`).
TAIL_MAX_N = 200_000

#: Bulk quantile (of the starting Gamma) above which every value enters the EM sample.
TAIL_STRATUM_Q = 0.999


def _gamma_logpdf(la: np.ndarray, a: np.ndarray, shape: float, scale: float) -> np.ndarray:
    """Gamma log density from ``la = log(a)`` (the closed form; scipy's ``gamma.logpdf``
    validates and broadcasts on every call, a cost EM pays hundreds of times)."""
    out = la * (shape - 1.0)
    out -= a * (1.0 / scale)
    out -= math.lgamma(shape) + shape * math.log(scale)
    return out


def _em_sample(a: np.ndarray, shape: float, scale: float, max_n: int
               ) -> tuple[np.ndarray, np.ndarray | None]:
    """The values EM iterates on and their weights (None: all of ``a``, weight 1).

    Beyond ``max_n`` values: two strata split at the starting Gamma's
    :data:`TAIL_STRATUM_Q` quantile, each thinned to every k-th value in sample order
    (the tail stratum usually kept whole) and weighted by its thinning, so the weighted
    log-likelihood is the full one's estimate and no gross failure is dropped.
    """
    if a.size <= max_n:
        return a, None
    cut = float(scipy.special.gammaincinv(shape, TAIL_STRATUM_Q) * scale)
    upper = a > cut
    parts, weights = [], []
    for stratum in (a[~upper], a[upper]):
        if stratum.size == 0:
            continue
        step = max(1, math.ceil(stratum.size / (max_n // 2)))
        kept = stratum[::step]
        parts.append(kept)
        weights.append(np.full(kept.size, stratum.size / kept.size))
    return np.concatenate(parts), np.concatenate(weights)


def fit_tail_model(x: Any, *, max_n: int = TAIL_MAX_N) -> TailModel:
    """EM fit of :class:`TailModel` to positive errors ``x`` [m].

    Up to ``max_n`` values EM runs on all of them. Beyond, it runs on a weighted stratified
    sample (:func:`_em_sample`: every value above the starting Gamma's 99.9 % and a
    systematic sample of the bulk), and the returned ``loglik`` is the full data's at the
    fitted parameters, so likelihood ratios against the Gamma stay those of all values.

    Raises
    ------
    FitError
        Fewer than 10 values, or values that are not positive and finite.
    """
    a = np.asarray(x, dtype="float64").ravel()
    if a.size < 10 or not np.all(np.isfinite(a)) or float(a.min()) <= 0:
        raise FitError("a tail model needs at least 10 positive, finite values")
    la_full = np.log(a)
    xmax = float(a.max())
    w = 0.01
    s = math.log(a.mean()) - float(la_full.mean())
    alpha, _ = gamma_shape_mle(max(s, 1e-12))
    beta = float(a.mean()) / alpha
    v, wt = _em_sample(a, alpha, beta, max_n)
    la = la_full if wt is None else np.log(v)
    total = float(v.size) if wt is None else float(wt.sum())
    log_u = -math.log(xmax)
    ll_old = -math.inf
    ll = -math.inf
    iterations = 0
    for _ in range(EM_ITERATIONS):
        iterations += 1
        lg = _gamma_logpdf(la, v, alpha, beta)
        lg += math.log1p(-w)
        top = np.logaddexp(lg, math.log(w) + log_u)
        ll = float(top.sum() if wt is None else top @ wt)
        r = np.exp(lg - top)  # responsibility of the bulk
        if wt is not None:
            r *= wt
        rs = float(r.sum())
        w = float(np.clip(1.0 - rs / total, 1e-12, 0.5))
        mean_w = float(r @ v) / rs
        s = math.log(mean_w) - float(r @ la) / rs
        alpha, _ = gamma_shape_mle(max(s, 1e-12))
        beta = mean_w / alpha
        if abs(ll - ll_old) <= EM_TOL * abs(ll):
            break
        ll_old = ll
    if wt is not None:  # the full data's log-likelihood at the fitted parameters
        lg = _gamma_logpdf(la_full, a, alpha, beta)
        lg += math.log1p(-w)
        ll = float(np.logaddexp(lg, math.log(w) + log_u).sum())
    model = TailModel(shape=alpha, scale_m=beta, outlier_fraction=w, x_max_m=xmax,
                      loglik=ll, q999_m=math.nan, iterations=iterations, n_fitted=v.size)
    return dataclasses.replace(model, q999_m=model.ppf(0.999))
