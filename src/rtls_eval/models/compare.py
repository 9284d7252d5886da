"""Model comparison for error magnitudes: Gamma against the usual alternatives.

Families fitted by maximum likelihood (location 0 for all):

- ``gamma`` — the paper's model (Eq. 4), from sufficient statistics;
- ``rayleigh`` — the exact law of the error norm of an isotropic 2D Gaussian error;
- ``weibull`` — shape by Newton/Brent on its profile-likelihood equation;
- ``lognormal`` — closed form on log x;
- ``gauss+gamma`` — the literature's two-component model (a Gaussian for LOS plus a Gamma
  for NLOS, e.g. Otim et al. 2019), fitted by EM (SQUAREM-accelerated) to convergence; left
  out of the ranking, with the reason, when EM does not converge or ends degenerate (a
  Gaussian on a few values, where the likelihood grows without bound).

They are ranked by AIC, or, when the samples are autocorrelated (a walk) or clustered (GT
points), by AIC with the log-likelihood scaled to the effective sample size (``aic_eff``):
an iid AIC difference of hundreds on 10^4 correlated samples can be a few units of real
evidence. The table also gives log-likelihood, BIC, the paper's GOF and the
Kolmogorov-Smirnov statistic.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import FitError
from rtls_eval.models.families import Distribution, check_params, family, scaled
from rtls_eval.models.gamma import (
    ecdf_at_sorted,
    fit_gamma,
    fit_gamma_censored,
    gamma_shape_mle,
)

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
            d["n_eff"] = self.n_eff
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


#: Gauss+Gamma EM (:func:`fit_gauss_gamma`): EM steps at most (each SQUAREM cycle takes
#: three).
MIXTURE_MAX_STEPS = 3000
#: Converged: one EM step changes no working parameter (logit weight, mean / the sample's
#: sd, log sd, log shape, log scale) by more than this ...
MIXTURE_TOL = 1e-8
#: ... or two cycles in turn raise the log-likelihood by at most this (a flat ridge, on
#: which the parameters drift while the likelihood, what the ranking uses, no longer
#: changes: on the benchmark's CV sample it was then 2e-4 below its maximum).
MIXTURE_LL_TOL = 1e-6
#: The Gaussian's sd is kept at or above this share of the sample's sd.
MIXTURE_SIGMA_FLOOR = 1e-3
#: The values the Gaussian must carry (n times its weight) to be a component.
MIXTURE_MIN_COUNT = 2.0
#: A mixture's Gaussian narrower than this share of the sample's sd (or than the declared
#: resolution) is a spike of ties or lattice values, not a component of the errors.
MIXTURE_MIN_SIGMA_SHARE = 0.05
#: ... and one carrying fewer effective values than this (its weight times n_eff) is not
#: supported by the data.
MIXTURE_MIN_EFFECTIVE = 10.0


def mixture_degenerate(fit: ModelFit, xs: np.ndarray, *, resolution: float | None = None,
                       n_eff: float | None = None) -> str | None:
    """Why a fitted Gauss+Gamma mixture is no model of the errors, or None.

    Its Gaussian is degenerate when it is narrower than the declared ``resolution`` [m]
    (quantised errors: the Gaussian sits on one or two lattice values), or, without one,
    than :data:`MIXTURE_MIN_SIGMA_SHARE` of the sample's sd (a spike of near-ties, which
    any continuous sample offers the likelihood); or when it carries fewer than
    :data:`MIXTURE_MIN_EFFECTIVE` effective values (``n_eff`` times its weight; ``n``
    without ``n_eff``).
    """
    w, sigma = float(fit.params["weight_gauss"]), float(fit.params["sigma_m"])
    sd = float(np.std(xs))
    if resolution is not None and sigma < resolution:
        return (f"degenerate: the Gaussian's sd ({1000 * sigma:.3g} mm) is below the declared "
                f"resolution ({1000 * resolution:.3g} mm): it sits on lattice values")
    if resolution is None and sigma < MIXTURE_MIN_SIGMA_SHARE * sd:
        return (f"degenerate: the Gaussian's sd ({1000 * sigma:.3g} mm) is below "
                f"{MIXTURE_MIN_SIGMA_SHARE:g} of the sample's ({1000 * sd:.3g} mm): a spike "
                "of near-ties, not a component")
    effective = w * (n_eff if n_eff is not None and n_eff > 0 else xs.size)
    if effective < MIXTURE_MIN_EFFECTIVE:
        return (f"degenerate: the Gaussian carries {effective:.3g} effective values (fewer "
                f"than {MIXTURE_MIN_EFFECTIVE:g})")
    return None


class _Mixture:
    """The EM map of the Gauss+Gamma mixture on sorted positive values, in working
    parameters ``t = (logit w, mu / s0, log sd, log shape, log scale)`` (``s0`` the
    sample's sd), where SQUAREM's extrapolations stay valid parameters."""

    def __init__(self, xs: np.ndarray) -> None:
        self.xs = xs
        self.lx = np.log(xs)
        self.s0 = float(xs.std()) or 1.0
        self.sd_floor = MIXTURE_SIGMA_FLOOR * self.s0
        self._work = np.empty((4, xs.size))  # the step's buffers, reused
        self._first = np.empty(xs.size, dtype=bool)

    def params(self, t: np.ndarray) -> tuple[float, float, float, float, float]:
        """(weight, mu, sd, shape, scale) of working parameters ``t``.

        Raises
        ------
        FitError
            A parameter beyond floating point (an extrapolation too far).
        """
        try:
            w = 1.0 / (1.0 + math.exp(-t[0])) if t[0] > -700 else 0.0
            return (w, float(t[1]) * self.s0, max(math.exp(t[2]), self.sd_floor),
                    math.exp(t[3]), math.exp(t[4]))
        except OverflowError:
            raise FitError("gauss+gamma: a parameter overflowed") from None

    def working(self, w: float, mu: float, sd: float, a: float, b: float) -> np.ndarray:
        """The working parameters of (weight, mu, sd, shape, scale)."""
        return np.array([math.log(w) - math.log1p(-w), mu / self.s0, math.log(sd),
                         math.log(a), math.log(b)])

    def step(self, t: np.ndarray, *, loglik: bool = True) -> tuple[np.ndarray, float]:
        """One EM step from ``t``: the new working parameters and the log-likelihood at
        ``t`` (NaN with ``loglik=False``, which saves its logarithms).

        The mixture's log density is ``max(l1, l2) + log1p(exp(-|l1 - l2|))`` of the two
        weighted log densities, and the responsibilities ``1 / (1 + e)`` and ``e / (1 +
        e)`` of ``e = exp(-|l1 - l2|)``: one ``exp`` pass (numpy's ``logaddexp`` costs four
        times as much), exact on both sides of ``l1 = l2``.
        """
        w, mu, sd, a, b = self.params(t)
        if not 0.0 < w < 1.0:
            raise FitError("gauss+gamma: the weight left (0, 1)")
        xs, lx = self.xs, self.lx
        l1, l2, r, q = self._work
        np.subtract(xs, mu, out=l1)
        l1 /= sd
        np.square(l1, out=l1)
        l1 *= -0.5
        l1 += math.log(w) - math.log(sd) - _LOG_SQRT_2PI
        np.multiply(lx, a - 1.0, out=l2)
        l2 -= np.divide(xs, b, out=r)
        l2 += math.log1p(-w) - math.lgamma(a) - a * math.log(b)
        first = np.greater(l1, l2, out=self._first)  # where the Gaussian's term is larger
        ll = math.nan
        if loglik:
            ll = float(np.maximum(l1, l2, out=r).sum())
        e = np.subtract(l1, l2, out=l1)
        np.abs(e, out=e)
        np.negative(e, out=e)
        np.exp(e, out=e)
        if loglik:
            ll += float(np.log1p(e, out=r).sum())
        s = np.add(e, 1.0, out=l2)
        np.reciprocal(s, out=s)
        e *= s  # e / (1 + e)
        np.copyto(r, e)
        np.copyto(r, s, where=first)  # the Gaussian's responsibilities
        np.copyto(q, s)
        np.copyto(q, e, where=first)  # the Gamma's
        sr, sq = float(r.sum()), float(q.sum())
        if not (sr > 0.0 and sq > 0.0):
            raise FitError("gauss+gamma: a component lost all values")
        mu = float(r @ xs) / sr
        d = np.subtract(xs, mu, out=l1)
        np.square(d, out=d)
        sd = max(math.sqrt(float(r @ d) / sr), self.sd_floor)
        mean_q = float(q @ xs) / sq
        lq = math.log(mean_q) - float(q @ lx) / sq
        if not lq > 0.0:
            raise FitError("gauss+gamma: the Gamma component's values are all equal")
        a, _ = gamma_shape_mle(lq)
        w = min(max(sr / (sr + sq), 1e-300), 1.0 - 1e-16)
        return self.working(w, mu, sd, a, mean_q / a), ll


def fit_gauss_gamma(xs: np.ndarray, *, max_steps: int = MIXTURE_MAX_STEPS,
                    tol: float = MIXTURE_TOL) -> ModelFit:
    """Two-component mixture ``w Normal(mu, sigma) + (1 - w) Gamma(shape, scale)`` by EM,
    accelerated with SQUAREM (Varadhan and Roland 2008, scheme S3, its step bound grown and
    shrunk by 4; an extrapolation that lowers the likelihood is replaced by the plain EM
    step, so the likelihood never falls).

    EM starts with the Gaussian on the lower half of the sample (weight 1/2) and the Gamma
    of all of it, and ends at the local maximum it reaches from there. It has converged when
    one EM step changes no working parameter by more than ``tol`` (see :class:`_Mixture`),
    or when two cycles in turn raise the log-likelihood by at most
    :data:`MIXTURE_LL_TOL`.

    Parameters
    ----------
    xs
        Positive values, sorted ascending [m].
    max_steps
        EM steps at most (each SQUAREM cycle takes three).
    tol
        Largest working-parameter change of a converged EM step.

    Returns
    -------
    ModelFit
        Family ``gauss+gamma`` with ``weight_gauss``, ``mu_m``, ``sigma_m``, ``shape``,
        ``scale_m``; ``iterations`` counts the EM steps.

    Raises
    ------
    FitError
        Not converged in ``max_steps`` steps; or degenerate: the Gaussian carries fewer
        than :data:`MIXTURE_MIN_COUNT` values, or shrank onto a few values (its sd at the
        floor, :data:`MIXTURE_SIGMA_FLOOR` times the sample's, where the likelihood grows
        without bound). The mixture is then no two-component model to rank.
    """
    n = xs.size
    em = _Mixture(xs)
    half = xs[: max(2, n // 2)]
    g = fit_gamma(xs, full=False)
    sd0 = max(float(half.std()) or float(xs.std()), em.sd_floor)
    t = em.working(0.5, float(half.mean()), sd0, g.shape, g.scale)
    steps = 0
    converged = False
    ll = -math.inf
    change = math.inf
    flat = 0
    step_max = 1.0  # SQUAREM's step bound, grown or shrunk by 4
    while steps < max_steps:
        t1, _ = em.step(t, loglik=False)
        t2, ll_1 = em.step(t1)  # the log-likelihood at t1
        steps += 2
        r = t1 - t
        change = float(np.max(np.abs(r)))
        flat = flat + 1 if ll_1 - ll <= max(MIXTURE_LL_TOL, 1e-13 * abs(ll_1)) else 0
        ll = ll_1
        if change <= tol or flat >= 2:
            t, converged = t1, True
            break
        v = t2 - t1 - r
        vv = float(v @ v)
        alpha = min(math.sqrt(float(r @ r) / vv), step_max) if vv > 0.0 else 1.0
        alpha = max(alpha, 1.0)
        tp = t + 2.0 * alpha * r + alpha * alpha * v
        try:
            t_new, ll_p = em.step(tp)  # the log-likelihood at the extrapolation
            ok = math.isfinite(ll_p) and ll_p >= ll
        except FitError:
            ok = False
        steps += 1
        if ok:
            t = t_new
            if alpha == step_max:
                step_max *= 4.0
        else:
            t = t2
            if alpha == step_max:
                step_max = max(1.0, step_max / 4.0)
        if n * em.params(t)[0] < 1e-3:
            break  # the Gaussian vanished: degenerate, below
    w, mu, sd, a, b = em.params(t)
    if n * w < MIXTURE_MIN_COUNT or sd <= em.sd_floor * (1.0 + 1e-9):
        what = (f"the Gaussian carries {n * w:.3g} of the {n} values"
                if n * w < MIXTURE_MIN_COUNT else
                f"the Gaussian collapsed onto {n * w:.3g} of the {n} values (its sd at the "
                f"floor, {MIXTURE_SIGMA_FLOOR:g} of the sample's), where the likelihood has "
                "no maximum")
        raise FitError(f"degenerate: {what}; the mixture is no two-component model")
    if not converged:
        raise FitError(f"EM did not converge in {steps} steps (a working parameter still "
                       f"changed by {change:.2g} in one step, tolerance {tol:g})")
    params = {"weight_gauss": w, "mu_m": mu, "sigma_m": sd, "shape": a, "scale_m": b}
    return _finish("gauss+gamma", params, ll, xs, iterations=steps)


FITTERS: dict[str, Callable[[np.ndarray], ModelFit]] = {
    "gamma": fit_gamma_model,
    "rayleigh": fit_rayleigh,
    "weibull": fit_weibull,
    "lognormal": fit_lognormal,
    "gauss+gamma": fit_gauss_gamma,
}


def _censored_nll(fam: str, obs: np.ndarray, n_c: int, c: float
                  ) -> tuple[Callable[[np.ndarray], float],
                             Callable[[np.ndarray], dict[str, float]],
                             Callable[[ModelFit], np.ndarray]]:
    """The left-censored negative log-likelihood of family ``fam`` over its working
    parameters (log scales, log shapes, the lognormal's mu), the parameters of a working
    vector, and the working vector of a fit (the start)."""
    lx = np.log(obs)
    n_o = obs.size
    slx = float(lx.sum())
    lc = math.log(c)
    if fam == "rayleigh":
        sx2 = float(np.dot(obs, obs))

        def nll(p: np.ndarray) -> float:
            s2 = math.exp(2 * p[0])
            ll = slx - n_o * math.log(s2) - sx2 / (2 * s2)
            return -(ll + n_c * math.log(-math.expm1(-c * c / (2 * s2))))

        return nll, lambda p: {"sigma_m": math.exp(p[0])}, \
            lambda m: np.array([math.log(m.params["sigma_m"])])
    if fam == "weibull":
        def nll(p: np.ndarray) -> float:
            k, lam = math.exp(p[0]), math.exp(p[1])
            ll = (n_o * (math.log(k) - k * math.log(lam)) + (k - 1) * slx
                  - float(np.sum(np.exp(k * (lx - p[1])))))
            return -(ll + n_c * math.log(-math.expm1(-math.exp(k * (lc - p[1])))))

        return nll, lambda p: {"shape": math.exp(p[0]), "scale_m": math.exp(p[1])}, \
            lambda m: np.log([m.params["shape"], m.params["scale_m"]])
    if fam == "lognormal":
        slx2 = float(np.dot(lx, lx))

        def nll(p: np.ndarray) -> float:
            mu, sig = float(p[0]), math.exp(p[1])
            ss = slx2 - 2 * mu * slx + n_o * mu * mu
            ll = -slx - n_o * (math.log(sig) + _LOG_SQRT_2PI) - ss / (2 * sig * sig)
            return -(ll + n_c * float(scipy.special.log_ndtr((lc - mu) / sig)))

        return nll, lambda p: {"mu_log_m": float(p[0]), "sigma_log": math.exp(p[1])}, \
            lambda m: np.array([m.params["mu_log_m"], math.log(m.params["sigma_log"])])
    raise FitError(f"{fam}: no left-censored likelihood")


def fit_censored(fam: str, obs: np.ndarray, n_censored: int, threshold: float) -> ModelFit:
    """Family ``fam`` fitted by the left-censored likelihood ``sum_obs log f(x) + n_c log
    F(c)``: the observed values ``obs`` (sorted, at or above ``threshold``) and
    ``n_censored`` values known only to lie below ``threshold`` [m]. The GOF statistics
    compare the model with all values, the censored ones at the threshold (as
    :func:`rtls_eval.models.gamma.fit_gamma_censored`, which fits the Gamma).

    Raises
    ------
    FitError
        A family without a censored likelihood here (the Gauss+Gamma mixture, whose EM
        would need one), or a fit that does not converge.
    """
    xs_all = np.concatenate([np.full(n_censored, threshold), obs])
    if fam == "gamma":  # (the censored values as zeros: below the threshold)
        g = fit_gamma_censored(np.concatenate([np.zeros(n_censored), obs]), threshold)
        return _finish("gamma", {"shape": g.shape, "scale_m": g.scale}, g.loglik, xs_all)
    if fam not in ("rayleigh", "weibull", "lognormal"):
        raise FitError(f"no left-censored likelihood for {fam} (its EM is not written for "
                       "censored values); the comparison under zeros = \"censor\" leaves it "
                       "out")
    nll, params, working = _censored_nll(fam, obs, n_censored, threshold)
    start = working(FITTERS[fam](obs))
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        res = scipy.optimize.minimize(nll, start, method="L-BFGS-B",
                                      options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 500})
    if not (np.all(np.isfinite(res.x)) and math.isfinite(float(res.fun))):
        raise FitError(f"{fam}: the censored fit did not converge ({res.message})")
    return _finish(fam, params(res.x), -float(res.fun), xs_all)


@dataclass(frozen=True)
class ModelComparison:
    """The families fitted to one sample, ranked, and those left out.

    Attributes
    ----------
    fits
        The fits, best first (by AIC, or by ``aic_eff`` given the effective sample size).
    left_out
        Family name -> why it has no fit (it could not be fitted, did not converge, or its
        maximum is degenerate), in the order asked for.
    """

    fits: tuple[ModelFit, ...]
    left_out: dict[str, str]


def rank_models(x: Any, families: tuple[str, ...] = tuple(FITTERS), *,
                n_eff: float | None = None, n_censored: int = 0,
                threshold: float | None = None,
                resolution: float | None = None) -> ModelComparison:
    """Fit each family to the positive values ``x`` and rank the fits by AIC, or, given the
    values' effective sample size ``n_eff`` (autocorrelated or clustered samples), by
    :attr:`ModelFit.aic_eff`; say why each family without a fit is left out.

    ``n_censored`` values known only to lie below ``threshold`` [m] (the small-values
    policy ``censor``, :mod:`rtls_eval.models.small_values`): every family is fitted with
    the same left-censored likelihood (:func:`fit_censored`), so their AICs compare; ``x``
    then holds the observed values only.

    A Gauss+Gamma mixture whose Gaussian is narrower than the declared ``resolution`` [m]
    (or a share of the sample's sd) or carries too few effective values is left out as
    degenerate (:func:`mixture_degenerate`).

    Raises
    ------
    FitError
        The values cannot be modelled (fewer than two, not positive and finite), or no
        family could be fitted (with each one's reason).
    """
    xs = np.sort(np.asarray(x, dtype="float64").ravel())
    if xs.size < 2 or not np.all(np.isfinite(xs)) or xs[0] <= 0:
        fit_gamma(xs)  # raises the specific FitError
    out = []
    left_out = {}
    for f in families:
        try:
            fit = (fit_censored(f, xs, n_censored, float(threshold)) if n_censored
                   and threshold is not None else FITTERS[f](xs))
        except (FitError, ValueError, RuntimeError) as exc:
            left_out[f] = str(exc)
            continue
        why = (mixture_degenerate(fit, xs, resolution=resolution, n_eff=n_eff)
               if f == "gauss+gamma" else None)
        if why is not None:
            left_out[f] = why
        else:
            out.append(fit)
    if not out:
        raise FitError("no model could be fitted: " + "; ".join(
            f"{f}: {why}" for f, why in left_out.items()))
    if n_eff is not None and n_eff > 0:
        ne = float(min(n_eff, xs.size))
        fits = sorted((dataclasses.replace(m, n_eff=ne) for m in out), key=lambda m: m.aic_eff)
    else:
        fits = sorted(out, key=lambda m: m.aic)
    return ModelComparison(tuple(fits), left_out)


def compare_models(x: Any, families: tuple[str, ...] = tuple(FITTERS), *,
                   n_eff: float | None = None) -> list[ModelFit]:
    """The ranked fits of :func:`rank_models` (a family that cannot be fitted is left out;
    :func:`rank_models` says why)."""
    return list(rank_models(x, families, n_eff=n_eff).fits)


def comparison_table(fits: Sequence[ModelFit | Mapping[str, Any]], *,
                     unit_scale: float = 1.0) -> pd.DataFrame:
    """One row per family: rank, k, loglik, AIC, BIC, delta AIC, GOF, KS, parameters.

    ``fits`` are the fits, best first, or their ``ranking`` entries of results.json (the
    same table from either). ``unit_scale`` converts length parameters from metres (e.g.
    100 for cm; the ``_m`` suffix is then dropped from their names and the caller states
    the unit).
    """
    entries = [m.to_dict() if isinstance(m, ModelFit) else m for m in fits]
    best = min(m["aic"] for m in entries)
    eff = [float(m["aic_eff"]) for m in entries if m.get("aic_eff") is not None
           and math.isfinite(m["aic_eff"])]
    best_eff = min(eff) if eff else math.nan
    rows = []
    for rank, m in enumerate(entries, start=1):
        p = scaled(m["family"], m["params"], unit_scale)
        row = {"rank": rank, "family": m["family"], "k": m["k"], "loglik": m["loglik"],
               "aic": m["aic"], "bic": m["bic"], "delta_aic": m["aic"] - best}
        if eff:
            aic_eff = m.get("aic_eff")
            row.update({"n_eff": m.get("n_eff", math.nan),
                        "aic_eff": math.nan if aic_eff is None else aic_eff,
                        "delta_aic_eff": math.nan if aic_eff is None else aic_eff - best_eff})
        row.update({"gof_mse": m["gof_mse"], "ks": m["ks"],
                    "params": "; ".join(f"{k}={v:.6g}" for k, v in p.items())})
        rows.append(row)
    return pd.DataFrame(rows)


__all__ = ["FITTERS", "ModelComparison", "ModelFit", "compare_models", "comparison_table",
           "fit_censored", "mixture_degenerate", "rank_models"]
