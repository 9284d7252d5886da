"""The error-magnitude distribution families, parameterised once, with unit suffixes.

Every fitted or exported model of rtls_eval is a :class:`Distribution`: a family name and
its parameters, lengths in metres (``scale_m``, ``sigma_m``, ``mu_m``; ``mu_log_m`` is the
mean of log(x / 1 m)). The model comparison (:class:`rtls_eval.models.compare.ModelFit`)
and the exported :class:`rtls_eval.models.error_model.ErrorModel` both are one, so a fit
can be exported, sampled and compared without renaming a parameter.

======================  ==================================================  ==========
family                  parameters                                          CDF
======================  ==================================================  ==========
``gamma``               shape, scale_m                                      P(a, x/b)
``rayleigh``            sigma_m                                             1 - exp(-x²/2σ²)
``weibull``             shape, scale_m                                      1 - exp(-(x/λ)^k)
``lognormal``           mu_log_m, sigma_log                                 Φ((ln x - μ)/σ)
``gauss+gamma``         weight_gauss, mu_m, sigma_m, shape, scale_m         w Φ + (1-w) P
======================  ==================================================  ==========

The Gauss+Gamma mixture (a Gaussian for LOS, a Gamma for NLOS) is defined on the real
line: its Gaussian part puts the mass w Φ(-μ/σ) below 0 (negligible when μ ≫ σ), and
:meth:`Distribution.sample` draws from the mixture as fitted.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy  # its submodules (special, stats, optimize, ...) load on first use

from rtls_eval.exceptions import InputError

Cdf = Callable[[Mapping[str, float], np.ndarray], np.ndarray]
Ppf = Callable[[Mapping[str, float], np.ndarray], np.ndarray]
Sampler = Callable[[Mapping[str, float], int, np.random.Generator], np.ndarray]


def _gamma_cdf(p: Mapping[str, float], x: np.ndarray) -> np.ndarray:
    return np.asarray(scipy.special.gammainc(p["shape"], np.maximum(x, 0.0) / p["scale_m"]))


def _gamma_ppf(p: Mapping[str, float], q: np.ndarray) -> np.ndarray:
    return np.asarray(scipy.special.gammaincinv(p["shape"], q) * p["scale_m"])


def _rayleigh_cdf(p: Mapping[str, float], x: np.ndarray) -> np.ndarray:
    x = np.maximum(x, 0.0)
    return np.asarray(-np.expm1(-(x * x) / (2 * p["sigma_m"] ** 2)))


def _rayleigh_ppf(p: Mapping[str, float], q: np.ndarray) -> np.ndarray:
    return np.asarray(p["sigma_m"] * np.sqrt(-2.0 * np.log1p(-q)))


def _weibull_cdf(p: Mapping[str, float], x: np.ndarray) -> np.ndarray:
    return np.asarray(-np.expm1(-((np.maximum(x, 0.0) / p["scale_m"]) ** p["shape"])))


def _weibull_ppf(p: Mapping[str, float], q: np.ndarray) -> np.ndarray:
    return np.asarray(p["scale_m"] * (-np.log1p(-q)) ** (1.0 / p["shape"]))


def _lognormal_cdf(p: Mapping[str, float], x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        z = (np.log(np.maximum(x, 0.0)) - p["mu_log_m"]) / p["sigma_log"]
    return np.asarray(scipy.special.ndtr(z))


def _lognormal_ppf(p: Mapping[str, float], q: np.ndarray) -> np.ndarray:
    return np.asarray(np.exp(p["mu_log_m"] + p["sigma_log"] * scipy.special.ndtri(q)))


def _mixture_cdf(p: Mapping[str, float], x: np.ndarray) -> np.ndarray:
    w = p["weight_gauss"]
    return np.asarray(w * scipy.special.ndtr((x - p["mu_m"]) / p["sigma_m"])
                      + (1 - w) * scipy.special.gammainc(p["shape"],
                                                   np.maximum(x, 0.0) / p["scale_m"]))


def _mixture_ppf(p: Mapping[str, float], q: np.ndarray) -> np.ndarray:
    """Quantiles by bisection on the CDF (monotone), to 1e-12 relative of the bracket."""
    lo = np.full(q.shape, min(0.0, p["mu_m"] - 40 * p["sigma_m"]))
    hi = np.maximum(_gamma_ppf(p, np.minimum(q, 1 - 1e-16)), p["mu_m"] + 40 * p["sigma_m"])
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        below = _mixture_cdf(p, mid) < q
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
        if np.all(hi - lo <= 1e-12 * np.maximum(np.abs(hi), 1e-300)):
            break
    return np.asarray(0.5 * (lo + hi))


def _by_ppf(ppf: Ppf) -> Sampler:
    return lambda p, n, rng: ppf(p, rng.random(n))


def _gamma_sample(p: Mapping[str, float], n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.gamma(p["shape"], p["scale_m"], size=n)


def _mixture_sample(p: Mapping[str, float], n: int, rng: np.random.Generator) -> np.ndarray:
    los = rng.random(n) < p["weight_gauss"]
    out = rng.gamma(p["shape"], p["scale_m"], size=n)
    out[los] = rng.normal(p["mu_m"], p["sigma_m"], size=int(los.sum()))
    return out


@dataclass(frozen=True)
class Family:
    """One distribution family.

    Attributes
    ----------
    name
        Family name.
    params
        Parameter names; ``_m`` marks a length [m].
    cdf, ppf, sample
        ``cdf(params, x [m])``, ``ppf(params, q) [m]``, ``sample(params, n, rng) [m]``.
    """

    name: str
    params: tuple[str, ...]
    cdf: Cdf = field(repr=False)
    ppf: Ppf = field(repr=False)
    sample: Sampler = field(repr=False)

    @property
    def k(self) -> int:
        """Number of free parameters."""
        return len(self.params)


FAMILIES: Mapping[str, Family] = {f.name: f for f in (
    Family("gamma", ("shape", "scale_m"), _gamma_cdf, _gamma_ppf, _gamma_sample),
    Family("rayleigh", ("sigma_m",), _rayleigh_cdf, _rayleigh_ppf, _by_ppf(_rayleigh_ppf)),
    Family("weibull", ("shape", "scale_m"), _weibull_cdf, _weibull_ppf,
           _by_ppf(_weibull_ppf)),
    Family("lognormal", ("mu_log_m", "sigma_log"), _lognormal_cdf, _lognormal_ppf,
           _by_ppf(_lognormal_ppf)),
    Family("gauss+gamma", ("weight_gauss", "mu_m", "sigma_m", "shape", "scale_m"),
           _mixture_cdf, _mixture_ppf, _mixture_sample),
)}


def family(name: str) -> Family:
    """The family called ``name``.

    Raises
    ------
    InputError
        Unknown family (the known ones are listed).
    """
    try:
        return FAMILIES[name]
    except KeyError:
        raise InputError(f"unknown model family {name!r}; allowed: {', '.join(FAMILIES)}",
                         field="family") from None


def check_params(name: str, params: Mapping[str, float]) -> dict[str, float]:
    """The parameters of family ``name`` as floats, in the family's order.

    Raises
    ------
    InputError
        Unknown family, a missing parameter, or an unknown one (a unit suffix forgotten).
    """
    fam = family(name)
    missing = [k for k in fam.params if k not in params]
    extra = [k for k in params if k not in fam.params]
    if missing or extra:
        raise InputError(f"{name} model needs parameter(s) {', '.join(fam.params)}"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(extra)}" if extra else ""), field="params")
    return {k: float(params[k]) for k in fam.params}


def scaled(name: str, params: Mapping[str, float], unit_scale: float) -> dict[str, float]:
    """Parameters with lengths in another unit (``unit_scale`` = 100: cm): ``*_m`` lengths
    multiplied, ``mu_log_m`` shifted by log(unit_scale). Names keep the ``_m`` suffix
    stripped of its unit: the caller states the unit."""
    out = {}
    for k, v in params.items():
        if k == "mu_log_m":
            out["mu_log"] = v + math.log(unit_scale)
        elif k.endswith("_m"):
            out[k[:-2]] = v * unit_scale
        else:
            out[k] = v
    return out


class Distribution:
    """Methods of a distribution of error magnitudes [m] given ``family`` and ``params``
    (mixed into the fitted and exported model types)."""

    family: str
    params: Mapping[str, float]

    @property
    def spec(self) -> Family:
        """The :class:`Family`."""
        return family(self.family)

    def cdf(self, x: Any) -> np.ndarray:
        """CDF at ``x`` [m]."""
        return self.spec.cdf(self.params, np.asarray(x, dtype="float64"))

    def ppf(self, q: Any) -> np.ndarray:
        """Quantiles [m] at probabilities ``q``."""
        return self.spec.ppf(self.params, np.asarray(q, dtype="float64"))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` error magnitudes [m] drawn with the generator ``rng``."""
        return np.asarray(self.spec.sample(self.params, n, rng), dtype="float64")
