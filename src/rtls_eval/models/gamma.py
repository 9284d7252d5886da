"""Gamma error models (paper Eq. 4-5): maximum likelihood on sufficient statistics.

The location is fixed at 0 (errors are distances). The MLE depends on the data only through
``(n, sum x, sum log x)``: with ``s = log(mean x) - mean(log x)`` the shape solves
``log(a) - digamma(a) = s`` and the scale is ``mean x / a``. :class:`GammaSuffStats` holds
those sums and merges with ``+``, so files, chunks, live streams and Dask partitions fit the
same way and give the same answer as one pass over all the data.

A free location is deliberately not offered: scipy's three-parameter fit is ill-posed for
large samples and returns wrong answers there.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import FitError

#: Newton stops when the relative change of the shape is below this.
RTOL = 1e-12
#: Iteration cap (Minka's start converges in 3-5 steps; the cap is never reached in practice).
MAX_ITER = 50


@dataclass(frozen=True)
class GammaSuffStats:
    """Sufficient statistics of a Gamma sample with location 0.

    Attributes
    ----------
    n
        Number of values.
    sum_x
        Sum of the values [input unit].
    sum_log_x
        Sum of their natural logarithms [log of input unit].

    Merge with ``a + b`` (associative and commutative, exact up to floating-point
    summation order).
    """

    n: int = 0
    sum_x: float = 0.0
    sum_log_x: float = 0.0

    def __add__(self, other: GammaSuffStats) -> GammaSuffStats:
        if not isinstance(other, GammaSuffStats):
            return NotImplemented
        return GammaSuffStats(self.n + other.n, self.sum_x + other.sum_x,
                              self.sum_log_x + other.sum_log_x)

    def __radd__(self, other: Any) -> GammaSuffStats:
        if other == 0:  # sum() starts from 0
            return self
        return self.__add__(other)

    @classmethod
    def from_array(cls, x: Any, *, min_error: float | None = None,
                   name: str = "values") -> GammaSuffStats:
        """Statistics of the values ``x`` (one pass for the sums, one for the logs).

        Parameters
        ----------
        x
            Positive, finite values.
        min_error
            Optional floor: values below it are raised to it (the caller chooses it, e.g.
            the quantisation step of a camera; see :func:`fit_gamma`).
        name
            What the values are, for error messages.

        Raises
        ------
        FitError
            Empty input, NaN or inf, negative values, or exact zeros without ``min_error``
            (with the count of each).
        """
        a = np.asarray(x, dtype="float64").ravel()
        if min_error is not None:
            if not min_error > 0:
                raise FitError(f"min_error must be positive, got {min_error!r}")
            a = np.maximum(a, min_error)
        if a.size == 0:
            raise FitError(f"cannot fit a Gamma model: no {name}")
        # One pass for the sum, one for the logs; invalid values (NaN, inf, <= 0) make a sum
        # non-finite, and only then are they located and counted.
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = float(a.sum())
            sl = float(np.log(a).sum())
        if math.isfinite(sx) and math.isfinite(sl):
            return cls(int(a.size), sx, sl)
        raise FitError(describe_bad_values(a, name))

    @classmethod
    def from_chunks(cls, chunks: Iterable[Any], *, min_error: float | None = None
                    ) -> GammaSuffStats:
        """Statistics of a stream of arrays (files, chunks, messages)."""
        total = cls()
        for c in chunks:
            if np.size(c):
                total = total + cls.from_array(c, min_error=min_error)
        return total

    @property
    def mean(self) -> float:
        """Sample mean [input unit]."""
        return self.sum_x / self.n if self.n else math.nan

    @property
    def s(self) -> float:
        """``log(mean x) - mean(log x)`` (>= 0 by Jensen; 0 only if all values are equal)."""
        return math.log(self.mean) - self.sum_log_x / self.n


#: Bernoulli-number coefficients of log(a) - digamma(a) - 1/(2a) = sum c_k / a^(2k).
_ASYM = (1 / 12, -1 / 120, 1 / 252, -1 / 240, 1 / 132, -691 / 32760)


def log_minus_digamma(a: Any) -> Any:
    """``log(a) - digamma(a)`` without cancellation for large ``a``.

    For a >= 20 the asymptotic series (to a^-12, relative error below 1e-16) replaces the
    difference of two nearly equal numbers; scalars and arrays.
    """
    a = np.asarray(a, dtype="float64")
    big = a >= 20.0
    out = np.empty_like(a)
    small = ~big
    out[small] = np.log(a[small]) - scipy.special.digamma(a[small])
    ab = a[big]
    inv2 = 1.0 / (ab * ab)
    series = np.zeros_like(ab)
    for c in reversed(_ASYM):
        series = (series + c) * inv2
    out[big] = 0.5 / ab + series
    return out if out.ndim else float(out)


def _lmd(a: float) -> float:
    """Scalar :func:`log_minus_digamma` (no array overhead)."""
    if a >= 20.0:
        inv2 = 1.0 / (a * a)
        series = 0.0
        for c in reversed(_ASYM):
            series = (series + c) * inv2
        return 0.5 / a + series
    return math.log(a) - float(scipy.special.digamma(a))


def _trigamma(a: float) -> float:
    """psi'(a) = zeta(2, a) (Hurwitz zeta; cheaper than ``polygamma``)."""
    return float(scipy.special.zeta(2.0, a))


def gamma_shape_mle(s: float) -> tuple[float, int]:
    """Solve ``log(a) - digamma(a) = s`` for the shape ``a`` (Newton in log a).

    Starts from Minka's approximation ``(3 - s + sqrt((s - 3)^2 + 24 s)) / (12 s)``.

    Returns
    -------
    (shape, iterations)

    Raises
    ------
    FitError
        If ``s <= 0`` (all values equal: the MLE shape diverges) or not finite.
    """
    if not math.isfinite(s):
        raise FitError(f"cannot fit a Gamma model: log(mean) - mean(log) is {s}")
    if s <= 0.0:
        raise FitError("cannot fit a Gamma model: all values are equal (log(mean) - mean(log) "
                       f"= {s:.3g}), so the maximum-likelihood shape diverges")
    a = (3.0 - s + math.sqrt((s - 3.0) ** 2 + 24.0 * s)) / (12.0 * s)
    for it in range(1, MAX_ITER + 1):
        g = _lmd(a) - s
        dg = 1.0 - a * _trigamma(a)  # d g / d log(a)
        step = g / dg
        a_new = a * math.exp(-step)
        if abs(a_new - a) <= RTOL * a:
            return a_new, it
        a = a_new
    return a, MAX_ITER


def gamma_shape_mle_vec(s: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Vectorised :func:`gamma_shape_mle` over an array of ``s`` > 0 (fixed iterations)."""
    s = np.asarray(s, dtype="float64")
    a = (3.0 - s + np.sqrt((s - 3.0) ** 2 + 24.0 * s)) / (12.0 * s)
    for _ in range(iterations):
        g = log_minus_digamma(a) - s
        a = a * np.exp(-g / (1.0 - a * scipy.special.zeta(2.0, a)))
    return a


def describe_bad_values(a: np.ndarray, name: str = "values") -> str:
    """Say how many NaN, inf, negative and zero values ``a`` has (for FitError)."""
    parts = []
    for label, mask in (("NaN", np.isnan(a)), ("infinite", np.isinf(a)),
                        ("negative", a < 0), ("zero", a == 0)):
        k = int(mask.sum())
        if k:
            first = int(np.flatnonzero(mask)[0])
            parts.append(f"{k} {label} (first at index {first})")
    msg = f"cannot fit a Gamma model: {name} contain " + ", ".join(parts)
    if np.any(a == 0):
        msg += ("; log(0) is undefined. Exact zeros are real (e.g. camera outputs quantised to "
                "a grid): pass min_error=<floor> (e.g. the quantisation step) to raise them to "
                "an explicit floor")
    else:
        msg += "; a Gamma model needs positive, finite values"
    return msg


@dataclass(frozen=True)
class GammaFit:
    """A fitted Gamma model (location 0) with its goodness of fit.

    Attributes
    ----------
    shape
        alpha [-].
    scale
        beta [unit of the input].
    n
        Values fitted.
    loglik
        Log-likelihood at the MLE.
    mean, var
        Model mean alpha*beta [unit] and variance alpha*beta^2 [unit^2].
    skewness_sample
        Eq. 5 on the data: ``E[(x - mu)^3] / sigma^3`` with population moments (g1).
    skewness_model
        2 / sqrt(alpha).
    gof_mse
        The paper's GOF: mean over the sample points of (ECDF - model CDF)^2, with the
        empirical CDF taken right-continuous, ``F_n(x_(i)) = i / n`` at the i-th order
        statistic (ties get the ECDF value after the tie). 0 is a perfect fit.
    ks
        Kolmogorov-Smirnov statistic ``sup |F_n - F|`` (as :func:`scipy.stats.kstest`).
    cvm
        Cramér-von Mises statistic W^2 (as :func:`scipy.stats.cramervonmises`).
    ad
        Anderson-Darling statistic A^2 against the fitted model.
    se_shape, se_scale
        Standard errors from the observed Fisher information (asymptotic, iid).
    n_floored
        Values raised to ``min_error`` (0 if no floor was set).
    min_error
        The floor used, or None.
    iterations
        Newton iterations used.
    censored_below, n_censored
        A left-censored fit (``zeros = "censor"``): values below ``censored_below`` [unit]
        enter the likelihood as ``F(censored_below)`` (below the resolution, their value
        is unknown), and how many did; None and 0 otherwise.
    resolution
        The declared quantisation of the values [unit] (ties within a thousandth of it
        are one value in the GOF statistics), or None.
    """

    shape: float
    scale: float
    n: int
    loglik: float
    mean: float
    var: float
    skewness_sample: float
    skewness_model: float
    gof_mse: float
    ks: float
    cvm: float
    ad: float
    se_shape: float
    se_scale: float
    n_floored: int = 0
    min_error: float | None = None
    iterations: int = 0
    censored_below: float | None = None
    n_censored: int = 0
    resolution: float | None = None

    @property
    def dist(self) -> Any:
        """The frozen :data:`scipy.stats.gamma` distribution."""
        return scipy.stats.gamma(self.shape, scale=self.scale)

    def ppf(self, q: Any) -> np.ndarray:
        """Quantiles at probabilities ``q`` [unit]."""
        return np.asarray(scipy.special.gammaincinv(self.shape, np.asarray(q, dtype="float64"))
                          * self.scale)

    def cdf(self, x: Any) -> np.ndarray:
        """CDF at ``x`` [unit]."""
        return np.asarray(scipy.special.gammainc(self.shape, np.asarray(x, dtype="float64")
                                           / self.scale))

    def pdf(self, x: Any) -> np.ndarray:
        """Density at ``x`` [1/unit]."""

        return np.asarray(scipy.stats.gamma.pdf(x, self.shape, scale=self.scale))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` draws from the model with the generator ``rng`` [unit]."""
        return rng.gamma(self.shape, self.scale, size=n)

    def __repr__(self) -> str:
        """One line: the parameters, n, the fit and the skewness (``to_dict`` has all)."""
        censored = f", {self.n_censored} censored" if getattr(self, "n_censored", 0) else ""
        return (f"GammaFit(shape={self.shape:.4g}, scale={self.scale:.4g} m, n={self.n:,}"
                f"{censored}, loglik={self.loglik:.6g}, gof_mse={self.gof_mse:.3g}, "
                f"skewness {self.skewness_sample:.3g} sample / {self.skewness_model:.3g} "
                "model)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite values as None, and ``missing`` says why each None
        is one)."""
        d = asdict(self)
        out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in d.items()}
        why = {k: missing_reason(k, d[k], self.n) for k, v in out.items()
               if v is None and k in MISSING_REASONS}
        if why:
            out["missing"] = why
        return out

    def to_series(self) -> pd.Series:
        """The fields as a pandas Series."""
        return pd.Series(asdict(self))


#: Why a statistic of a fit is not a number, by field.
MISSING_REASONS: dict[str, str] = {
    "gof_mse": "the engine kept no values (fitted from sufficient statistics)",
    "ks": "the engine kept no values (fitted from sufficient statistics)",
    "cvm": "the engine kept no values (fitted from sufficient statistics)",
    "ad": "the engine kept no values (fitted from sufficient statistics)",
    "skewness_sample": "the engine kept no values, or all values are equal",
    "se_shape": "the observed information is singular",
    "se_scale": "the observed information is singular",
}


def missing_reason(field: str, value: Any, n: int) -> str:
    """Why ``field`` of a fit is not finite (for results.json)."""
    if isinstance(value, float) and math.isinf(value):
        return "infinite: the model gives a probability of 0 or 1 to an observed value"
    return MISSING_REASONS.get(field, "not computed")


def fit_from_stats(st: GammaSuffStats) -> GammaFit:
    """Fit from sufficient statistics alone: shape, scale, loglik and standard errors.

    The GOF statistics and the sample skewness need the values; they are NaN here.

    Raises
    ------
    FitError
        Fewer than 2 values, or all values equal.
    """
    if st.n < 2:
        raise FitError(f"cannot fit a Gamma model to {st.n} value(s): at least 2 are needed")
    a, it = gamma_shape_mle(st.s)
    b = st.mean / a
    n = st.n
    loglik = (-n * (float(scipy.special.gammaln(a)) + a * math.log(b))
              + (a - 1.0) * st.sum_log_x - st.sum_x / b)
    # Observed Fisher information at the MLE: n [[psi1(a), 1/b], [1/b, a/b^2]].
    psi1 = _trigamma(a)
    det = psi1 * a / b**2 - 1.0 / b**2
    se_a = math.sqrt((a / b**2) / det / n)
    se_b = math.sqrt(psi1 / det / n)
    nan = math.nan
    return GammaFit(shape=a, scale=b, n=n, loglik=loglik, mean=a * b, var=a * b * b,
                    skewness_sample=nan, skewness_model=2.0 / math.sqrt(a), gof_mse=nan, ks=nan,
                    cvm=nan, ad=nan, se_shape=se_a, se_scale=se_b, iterations=it)


def fit_gamma_censored(x: Any, censored_below: float, *,
                       resolution: float | None = None) -> GammaFit:
    """Left-censored Gamma MLE (location 0): values below ``censored_below`` [unit] are
    known only to lie below it (``zeros = "censor"``: a quantised output's zeros and
    sub-resolution values), the others are observed.

    The log-likelihood ``sum_obs log f(x) + n_c log F(c)`` depends on the observed values
    through their count, sum and sum of logs only; it is maximised over (log alpha,
    log beta) by scipy.optimize.minimize (L-BFGS-B) from the moment estimates, with
    standard errors from the numerical Hessian. The GOF statistics compare the model with
    all values, the censored ones at ``censored_below`` (one tie).

    Raises
    ------
    FitError
        Fewer than 2 observed values, no spread, a threshold that is not positive.
    """
    a = np.asarray(x, dtype="float64").ravel()
    c = float(censored_below)
    if not c > 0 or not math.isfinite(c):
        raise FitError(f"the censoring threshold must be positive, got {censored_below!r}")
    if a.size and (not np.all(np.isfinite(a)) or float(np.min(a)) < 0):
        raise FitError("values must be finite and non-negative")
    obs = a[a >= c]
    n_c = int(a.size - obs.size)
    if obs.size < 2 or float(np.ptp(obs)) == 0:
        raise FitError(f"a censored fit needs at least 2 distinct values at or above "
                       f"{c:g}; got {obs.size}")
    s1, sl, n_o = float(obs.sum()), float(np.log(obs).sum()), int(obs.size)
    m, v = float(a.mean()), float(a.var())
    a0 = max(m * m / v, 0.05) if v > 0 else 1.0
    res, nll = censored_gamma_mle(n_o, s1, sl, n_c, c, start=(a0, m / a0))
    al, be = (float(v) for v in np.exp(res.x))
    h = _numeric_hessian(nll, res.x)
    try:
        cov = np.linalg.inv(h)  # in (log a, log b): delta method to (a, b)
        se_a, se_b = al * math.sqrt(max(cov[0, 0], 0.0)), be * math.sqrt(max(cov[1, 1], 0.0))
    except np.linalg.LinAlgError:
        se_a = se_b = math.nan
    xs = np.sort(np.where(a < c, c, a))
    g = gof_statistics(xs, al, be, resolution=resolution)
    return GammaFit(shape=al, scale=be, n=int(a.size), loglik=-float(res.fun), mean=al * be,
                    var=al * be * be, skewness_sample=sample_skewness(a),
                    skewness_model=2.0 / math.sqrt(al), se_shape=se_a, se_scale=se_b,
                    iterations=int(res.nit), censored_below=c, n_censored=n_c,
                    resolution=resolution, gof_mse=g["gof_mse"], ks=g["ks"], cvm=g["cvm"],
                    ad=g["ad"])


def censored_gamma_mle(n_obs: float, sum_x: float, sum_log_x: float, n_censored: float,
                       threshold: float, *, start: tuple[float, float]
                       ) -> tuple[Any, Callable[[np.ndarray], float]]:
    """The left-censored Gamma MLE from its sufficient statistics: the observed values'
    count, sum and sum of logs, and the count below ``threshold`` (mergeable across
    blocks, so an interval refits it per block without the values).

    Returns
    -------
    (scipy.optimize.OptimizeResult, callable)
        The minimisation over (log alpha, log beta) from ``start`` = (alpha, beta), and the
        negative log-likelihood it minimised.
    """
    n_o, s1, sl, n_c, c = (float(n_obs), float(sum_x), float(sum_log_x), float(n_censored),
                           float(threshold))

    def nll(p: np.ndarray) -> float:
        al, be = math.exp(p[0]), math.exp(p[1])
        ll = (-n_o * (float(scipy.special.gammaln(al)) + al * math.log(be)) + (al - 1) * sl
              - s1 / be)
        if n_c:
            fc = float(scipy.special.gammainc(al, c / be))
            ll += n_c * (math.log(fc) if fc > 0 else -745.0)
        return -ll

    res = scipy.optimize.minimize(nll, np.log(np.asarray(start, dtype="float64")),
                                  method="L-BFGS-B",
                                  options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 500})
    return res, nll


def _numeric_hessian(f: Any, p: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """Central-difference Hessian of ``f`` at ``p``."""
    k = p.size
    out = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            e_i, e_j = np.eye(k)[i] * h, np.eye(k)[j] * h
            out[i, j] = (f(p + e_i + e_j) - f(p + e_i - e_j) - f(p - e_i + e_j)
                         + f(p - e_i - e_j)) / (4 * h * h)
    return out


def fit_gamma(x: Any, *, min_error: float | None = None, full: bool = True,
              name: str = "values") -> GammaFit:
    """Fit a Gamma model with location 0 by maximum likelihood.

    Parameters
    ----------
    x
        Error magnitudes (any unit; the scale comes back in the same unit). Must be
        positive and finite.
    min_error
        Optional explicit floor [unit of x]: values below it (exact zeros of a quantised
        output) are raised to it and counted in ``n_floored``. There is no default: zeros
        are an error unless the user chooses a floor.
    full
        Also compute the sample skewness and the GOF statistics (needs a sort of ``x``).
        With ``full=False`` only the MLE, log-likelihood and standard errors are computed
        (one pass for the sums, one for the logs).
    name
        What the values are, for error messages.

    Returns
    -------
    GammaFit

    Raises
    ------
    FitError
        Empty input, one value, NaN/inf/negative values, zeros without ``min_error``, or all
        values equal.
    """
    a = np.asarray(x, dtype="float64").ravel()
    n_floored = 0
    if min_error is not None:
        if not min_error > 0:
            raise FitError(f"min_error must be positive, got {min_error!r}")
        n_floored = int(np.count_nonzero(a < min_error))
        a = np.maximum(a, min_error)  # floored once; the statistics and the GOF use it
    st = GammaSuffStats.from_array(a, name=name)
    fit = fit_from_stats(st)
    if not full and min_error is None:
        return fit
    extra: dict[str, Any] = {"n_floored": n_floored, "min_error": min_error}
    if full:
        # The pipeline passes sorted values (shared with its plots): no second sort then.
        xs = a if a.size < 2 or bool(np.all(a[1:] >= a[:-1])) else np.sort(a)
        extra.update(gof_statistics(xs, fit.shape, fit.scale))
        extra["skewness_sample"] = sample_skewness(a)
    return _replace(fit, **extra)


def _replace(fit: GammaFit, **kw: Any) -> GammaFit:
    return dataclasses.replace(fit, **kw)


def sample_skewness(x: np.ndarray) -> float:
    """Eq. 5 on the data: ``mean((x - mean)^3) / mean((x - mean)^2)^1.5`` (population g1).

    Summed over blocks of :data:`GOF_BLOCK` values, so no temporary is larger than a block
    (three whole-array temporaries cost more than the arithmetic at 10^7 values).
    """
    n = x.size
    mean = float(x.mean())
    m2 = m3 = 0.0
    for s in range(0, n, GOF_BLOCK):
        d = x[s:s + GOF_BLOCK] - mean
        dd = d * d
        m2 += float(dd.sum())
        m3 += float(dd @ d)
    if m2 == 0:
        return math.nan
    return (m3 / n) / (m2 / n) ** 1.5


def gof_statistics(xs: np.ndarray, shape: float, scale: float, *,
                   resolution: float | None = None) -> dict[str, float]:
    """GOF statistics of sorted values ``xs`` against Gamma(shape, scale).

    Ties are values within :func:`tie_tolerance` of each other: with a declared
    ``resolution``, float noise (``x - x_gt`` on a lattice gives many floats for one true
    distance) never decides the result.

    Returns
    -------
    dict
        ``gof_mse`` (the paper's: mean of (i/n - F(x_(i)))^2, right-continuous ECDF, ties
        taking the ECDF value after the tie), ``ks``, ``cvm`` and ``ad``.
    """
    n = xs.size
    tol = tie_tolerance(xs, resolution)
    starts = range(0, n, GOF_BLOCK)
    workers = min(os.cpu_count() or 1, 4) if n >= 500_000 else 1

    def block(s: int) -> tuple[float, float, float, float]:
        return _gof_block(xs, tol, shape, scale, s)

    if workers > 1:  # the ufuncs release the GIL: the threads take the blocks in turn
        with ThreadPoolExecutor(workers) as ex:
            blocks = list(ex.map(block, starts))
    else:
        blocks = [block(s) for s in starts]
    # the blocks' sums added in block order: the same bits whatever the number of threads
    sq = cv = ad_sum = 0.0
    ks = -math.inf
    for b_sq, b_ks, b_cv, b_ad in blocks:
        sq += b_sq
        ks = max(ks, b_ks)
        cv += b_cv
        ad_sum += b_ad
    return {"gof_mse": sq / n, "ks": ks, "cvm": 1.0 / (12 * n) + cv, "ad": -n - ad_sum / n}


#: Values per block of :func:`gof_statistics` (large enough that two threads seldom wait
#: for each other at the GIL between the ufunc calls; the temporaries are 8 MB).
GOF_BLOCK = 1 << 20


#: A block whose distinct values are fewer than this share of its values (a millimetre-
#: quantised UWB series has one in six) takes F, log F and log(1 - F) once per distinct
#: value and repeats them: the same values, bit for bit, without their cost per sample.
GOF_DISTINCT_MAX = 0.5


def _gof_block(xs: np.ndarray, tol: float, shape: float, scale: float,
               s: int) -> tuple[float, float, float, float]:
    """Over the block of :data:`GOF_BLOCK` values starting at ``s`` (1-based ranks i,
    0-based index j): sum (ECDF - F)^2, max of i/n - F and F - (i-1)/n, sum ((2i-1)/(2n) -
    F)^2, and the Anderson-Darling sum of (2i-1) log F(x_i) + (2(n-j)-1) log(1 - F(x_j))
    (the second term is ``(2i-1) log(1 - F(x_(n+1-i)))`` with the sum re-indexed, so each
    block needs only its own values)."""
    n = xs.size
    e = min(s + GOF_BLOCK, n)
    x = xs[s:e]
    runs = np.flatnonzero(x[1:] != x[:-1])
    if runs.size < GOF_DISTINCT_MAX * x.size:  # quantised values: F once per value
        first = np.concatenate(([0], runs + 1))
        counts = np.diff(first, append=x.size)
        u = x[first]
        fu = scipy.special.gammainc(shape, u / scale)
        lfu, l1fu = gamma_log_cdf_sf(shape, scale, u, fu)
        f, lf, l1f = np.repeat(fu, counts), np.repeat(lfu, counts), np.repeat(l1fu, counts)
        del fu, lfu, l1fu
    else:
        f = scipy.special.gammainc(shape, x / scale)
        lf, l1f = gamma_log_cdf_sf(shape, scale, x, f)
    del runs
    i = np.arange(s + 1, e + 1, dtype="float64")
    d = ecdf_block(xs, s, e, tol=tol) - f
    sq = float(d @ d)
    ks = max(float(np.max(i / n - f)), float(np.max(f - (i - 1) / n)))
    c = (2 * i - 1) / (2 * n) - f
    cv = float(c @ c)
    ad = float((2 * i - 1) @ lf) + float((2 * (n - i) + 1) @ l1f)
    return sq, ks, cv, ad


#: F above which log(1 - F) is taken from the upper incomplete gamma function, not from
#: log1p(-F). Below it log1p(-F) is within 1e-13 of scipy's logsf (shapes 0.3 to 50;
#: tested); at 0.9 a tenth of the values were recomputed, 0.1 s of a 10^7-value fit.
SF_DIRECT_ABOVE = 0.9999


def gamma_log_cdf_sf(shape: float, scale: float, x: np.ndarray, f: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """log F and log(1 - F) of Gamma(shape, scale) at ``x`` (``f`` = F(x)), finite where
    F rounds to 0 or 1: the upper tail from the regularised upper incomplete gamma
    function (not 1 - F, which is 0 beyond ~1e-16), and beyond its underflow from the
    leading term of its asymptotic series; the lower tail from the series' first term.
    Only the few values in the tails are recomputed (one log pass otherwise): above
    ``SF_DIRECT_ABOVE``, where log1p(-F) would lose digits to the rounding of F."""
    with np.errstate(divide="ignore"):
        lf = np.log(f)
        l1f = np.log1p(-f)
    tail = np.flatnonzero(f > SF_DIRECT_ABOVE)
    if tail.size:
        z = x[tail] / scale
        sf = scipy.special.gammaincc(shape, z)
        with np.errstate(divide="ignore"):
            l1f[tail] = np.log(sf)
        far = sf == 0
        if far.any():  # log Gamma(a, z) / Gamma(a) ~ (a - 1) log z - z - log Gamma(a)
            zf = z[far]
            l1f[tail[far]] = ((shape - 1) * np.log(zf) - zf - scipy.special.gammaln(shape)
                              + np.log1p((shape - 1) / zf))
    low = np.flatnonzero(~np.isfinite(lf) & (x > 0))
    if low.size:  # P(a, z) ~ z^a e^-z / Gamma(a + 1) for small z
        zl = x[low] / scale
        lf[low] = shape * np.log(zl) - zl - scipy.special.gammaln(shape + 1)
    return lf, l1f


#: Values closer than this fraction of the declared resolution are one value.
TIE_FRACTION = 1e-3


def tie_tolerance(xs: np.ndarray, resolution: float | None) -> float:
    """Largest gap between two sorted values that are one value: a thousandth of the
    declared resolution (a quantised output's float noise), else 0 (exact ties, as the
    paper's values)."""
    return TIE_FRACTION * float(resolution) if resolution else 0.0


def _new_values(xs: np.ndarray, tol: float) -> np.ndarray:
    """Where each next sorted value starts a new value (not a tie): its gap to the one
    before is above ``tol``, or, with ``tol`` 0, it differs."""
    return (xs[1:] - xs[:-1]) > tol if tol > 0 else xs[1:] != xs[:-1]


def ecdf_block(xs: np.ndarray, start: int, stop: int, *, tol: float = 0.0) -> np.ndarray:
    """``ecdf_at_sorted(xs, tol=tol)[start:stop]``, from the block and the values after it
    as far as its last tie reaches (the GOF pass holds a block of the ECDF, not all of it).
    """
    n = xs.size
    stop = min(stop, n)
    if stop <= start:
        return np.empty(0)
    # the block and one value more: a tie is seen at its last gap
    x = xs[start:min(stop + 1, n)]
    new = _new_values(x, tol)
    m = stop - start
    if m < 2 or bool(new[:m - 1].all()):  # no tie inside the block
        ends = np.arange(start, stop, dtype=np.int64)
    else:
        ends = start + np.append(np.flatnonzero(new[:m - 1]), m - 1)
        ends = np.repeat(ends, np.diff(ends, prepend=start - 1))
    last = stop - 1  # where the tie of the block's last value ends
    look = 1 << 12
    while last < n - 1:
        x = xs[last:min(last + look + 1, n)]
        new = _new_values(x, tol)
        hit = np.flatnonzero(new)
        if hit.size:
            last += int(hit[0])
            break
        last += x.size - 1
        look *= 2
    if last != stop - 1:  # the block's last run goes on past the block
        ends[ends == stop - 1] = last
    return (ends + 1) / n


def ecdf_at_sorted(xs: np.ndarray, *, tol: float = 0.0) -> np.ndarray:
    """Right-continuous empirical CDF at each value of the sorted array ``xs``.

    ``F_n(x_(i)) = i / n``; tied values (consecutive gaps of at most ``tol``) all get the
    ECDF value after the tie (the count of values <= x divided by n). O(n).
    """
    n = xs.size
    new = _new_values(xs, tol)
    if bool(new.all()):
        return np.arange(1, n + 1, dtype="float64") / n
    ends = np.append(np.flatnonzero(new), n - 1)  # last index of each run of equal values
    return np.repeat((ends + 1) / n, np.diff(ends, prepend=-1))
