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
from scipy import optimize, special, stats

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
    """

    shape: float
    scale_m: float
    outlier_fraction: float
    x_max_m: float
    loglik: float
    q999_m: float
    iterations: int

    def cdf(self, x: Any) -> np.ndarray:
        """Mixture CDF at ``x`` [m]."""
        x = np.asarray(x, dtype="float64")
        g = special.gammainc(self.shape, x / self.scale_m)
        return np.asarray((1 - self.outlier_fraction) * g + self.outlier_fraction
                          * np.clip(x / self.x_max_m, 0.0, 1.0))

    def ppf(self, q: float) -> float:
        """Mixture quantile [m] (Brent on the CDF)."""
        hi = max(self.x_max_m, float(special.gammaincinv(self.shape, q) * self.scale_m))
        lo = float(special.gammaincinv(self.shape, min(q, 1e-12)) * self.scale_m) or 1e-300
        # on log x: the bracket may span from micrometres to an impossible 1e27 m
        lv = optimize.brentq(lambda v: float(self.cdf(math.exp(v))) - q, math.log(lo),
                             math.log(hi), xtol=1e-12, rtol=1e-12, maxiter=500)
        return float(math.exp(lv))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"shape": self.shape, "scale_m": self.scale_m,
                "outlier_fraction": self.outlier_fraction, "x_max_m": self.x_max_m,
                "loglik": self.loglik, "q999_m": self.q999_m, "iterations": self.iterations}


def fit_tail_model(x: Any) -> TailModel:
    """EM fit of :class:`TailModel` to positive errors ``x`` [m].

    Raises
    ------
    FitError
        Fewer than 10 values, or values that are not positive and finite.
    """
    a = np.asarray(x, dtype="float64").ravel()
    if a.size < 10 or not np.all(np.isfinite(a)) or float(a.min()) <= 0:
        raise FitError("a tail model needs at least 10 positive, finite values")
    la = np.log(a)
    xmax = float(a.max())
    w = 0.01
    s = math.log(a.mean()) - la.mean()
    alpha, _ = gamma_shape_mle(max(s, 1e-12))
    beta = float(a.mean()) / alpha
    ll_old = -math.inf
    iterations = 0
    for _ in range(EM_ITERATIONS):
        iterations += 1
        lg = stats.gamma.logpdf(a, alpha, scale=beta) + math.log1p(-w)
        lu = math.log(w) - math.log(xmax) if w > 0 else -math.inf
        top = np.logaddexp(lg, lu)
        ll = float(top.sum())
        r = np.exp(lg - top)  # responsibility of the bulk
        w = float(np.clip(1.0 - r.mean(), 1e-12, 0.5))
        rs = float(r.sum())
        mean_w = float((r * a).sum() / rs)
        s = math.log(mean_w) - float((r * la).sum() / rs)
        alpha, _ = gamma_shape_mle(max(s, 1e-12))
        beta = mean_w / alpha
        if abs(ll - ll_old) <= EM_TOL * abs(ll):
            break
        ll_old = ll
    model = TailModel(shape=alpha, scale_m=beta, outlier_fraction=w, x_max_m=xmax,
                      loglik=ll, q999_m=math.nan, iterations=iterations)
    return dataclasses.replace(model, q999_m=model.ppf(0.999))
