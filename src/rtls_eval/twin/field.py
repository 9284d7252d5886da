"""Spatial fields of a twin: the mean error (bias) and the error scale over the floor.

A field is fitted to values measured at *support* locations (the GT points of a static
configuration, or the stretches of a walk nearest each GT point), each with its sampling
variance. It is a Gaussian radial-basis interpolant with a constant mean
(:class:`scipy.interpolate.RBFInterpolator`, ``kernel="gaussian"``, ``degree=0``), the
posterior mean of a Gaussian process whose kernel is ``s2 * exp(-(r / length)^2)``:

- the smoothing of each support value is its own sampling variance over the field's
  variance ``s2`` (the noise of a measured mean is estimated from the data, with the
  autocorrelation taken into account, not tuned);
- the length scale is chosen by leave-one-out cross-validation among multiples of the
  median spacing of the support: the largest leave-one-out log predictive density of the
  Gaussian process (closed form, Rasmussen & Williams 2006, section 5.4.2). Unlike the
  squared prediction error, it penalises a long length that predicts a held-out point
  confidently and wrongly, so spatially unrelated point biases get a short length and are
  kept at their points instead of being averaged with their neighbours';
- the uncertainty is the Gaussian-process posterior standard deviation (the constant mean
  taken as known).

Where the support ends the field is not extrapolated: a query farther than
``support_radius_m`` from every support location is *flagged* and gets the value of the
nearest support location.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

#: Length-scale candidates of the cross-validation, in median support spacings.
LENGTH_FACTORS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)

#: Smallest support radius [m] (a single point or points closer than this).
MIN_SUPPORT_RADIUS_M = 0.5


@dataclass(frozen=True)
class FieldQuery:
    """A field evaluated at query locations.

    Attributes
    ----------
    value
        (N, d) field values [unit of the field].
    sd
        (N,) posterior standard deviation [unit of the field].
    extrapolated
        (N,) True where the query is outside the support (value clamped to the nearest
        support location's).
    """

    value: np.ndarray
    sd: np.ndarray
    extrapolated: np.ndarray


@dataclass(frozen=True)
class SpatialField:
    """A vector field over the floor fitted to noisy values at support locations.

    Attributes
    ----------
    support_m
        (K, 2) support locations [m].
    values
        (K, d) measured values [unit].
    variance
        (K,) sampling variance of each measured value (per component) [unit^2].
    signal_variance
        Field variance ``s2`` [unit^2] (between-location variance net of the noise).
    length_m
        Kernel length scale [m] (NaN with a single support location).
    support_radius_m
        Queries farther than this from every support location are extrapolations [m].
    cv
        Leave-one-out log predictive density by candidate length (``{length: logp}``).
    unit
        Unit of the values ("m" or "1").
    """

    support_m: np.ndarray
    values: np.ndarray
    variance: np.ndarray
    signal_variance: float
    length_m: float
    support_radius_m: float
    cv: Mapping[float, float] = field(default_factory=dict)
    unit: str = "m"

    @classmethod
    def fit(cls, support_m: np.ndarray, values: np.ndarray, variance: np.ndarray, *,
            unit: str = "m") -> SpatialField:
        """Fit the field (see the module notes).

        Parameters
        ----------
        support_m
            (K, 2) locations [m].
        values
            (K,) or (K, d) measured values [unit].
        variance
            (K,) sampling variance of each value [unit^2].
        unit
            Unit of the values.
        """
        xy = np.asarray(support_m, dtype="float64").reshape(-1, 2)
        v = np.asarray(values, dtype="float64")
        v = v.reshape(len(xy), -1)
        var = np.asarray(variance, dtype="float64").reshape(len(xy))
        k = len(xy)
        if k < 2:
            return cls(xy, v, var, 0.0, math.nan, MIN_SUPPORT_RADIUS_M, {}, unit)
        spacing = float(np.median(cKDTree(xy).query(xy, k=2)[0][:, 1]))
        spacing = max(spacing, 1e-3)
        spread = float(np.mean(np.var(v, axis=0, ddof=1)))
        s2 = max(spread - float(np.mean(var)), 0.05 * spread, 1e-12)
        cv: dict[float, float] = {}
        if k >= 3:
            yc = v - v.mean(axis=0)
            for f in LENGTH_FACTORS:  # closed-form leave-one-out of the Gaussian process
                length = f * spacing
                a = np.linalg.inv(s2 * _kernel(xy, xy, length) + np.diag(var))
                dia = np.diag(a)[:, None]
                resid = (a @ yc) / dia  # y_i - mu_(-i)
                var_loo = 1.0 / dia
                cv[float(length)] = float(np.sum(-0.5 * np.log(2 * np.pi * var_loo)
                                                    - 0.5 * resid**2 / var_loo))
            length = max(cv, key=lambda key: cv[key])
        else:
            length = spacing
        return cls(xy, v, var, s2, float(length), max(spacing, MIN_SUPPORT_RADIUS_M), cv,
                   unit)

    def at(self, xy_m: np.ndarray, *, sd: bool = True) -> FieldQuery:
        """The field at (N, 2) locations [m] (clamped outside the support); ``sd=False``
        skips the posterior standard deviation (NaN)."""
        q = np.asarray(xy_m, dtype="float64").reshape(-1, 2)
        dist, nearest = cKDTree(self.support_m).query(q)
        out = dist > self.support_radius_m
        if len(self.support_m) < 2:
            value = np.broadcast_to(self.values[0], (len(q), self.values.shape[1])).copy()
            return FieldQuery(value, np.zeros(len(q)), out)
        qq = q.copy()
        qq[out] = self.support_m[nearest[out]]  # clamped to the nearest support value
        value = self._interp(qq)
        return FieldQuery(value, self._sd(qq) if sd else np.full(len(q), np.nan), out)

    # internals ------------------------------------------------------------------------
    def _interp(self, q: np.ndarray) -> np.ndarray:
        cache = self.__dict__.get("_rbf")
        if cache is None:
            cache = _interpolator(self.support_m, self.values, self.variance,
                                  self.signal_variance, self.length_m)
            object.__setattr__(self, "_rbf", cache)
        return np.asarray(cache(q))

    def _sd(self, q: np.ndarray) -> np.ndarray:
        ainv = self.__dict__.get("_ainv")
        if ainv is None:
            kern = _kernel(self.support_m, self.support_m, self.length_m)
            ainv = np.linalg.inv(kern + np.diag(self.variance / self.signal_variance))
            object.__setattr__(self, "_ainv", ainv)
        kq = _kernel(q, self.support_m, self.length_m)
        var = self.signal_variance * (1.0 - np.einsum("ij,ij->i", kq @ ainv, kq))
        return np.sqrt(np.clip(var, 0.0, None))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lengths in metres)."""
        return {"unit": self.unit, "support_m": self.support_m.tolist(),
                "values": self.values.tolist(), "variance": self.variance.tolist(),
                "signal_variance": self.signal_variance,
                "length_m": None if math.isnan(self.length_m) else self.length_m,
                "support_radius_m": self.support_radius_m,
                "cross_validation": [{"length_m": k, "loo_log_density": v}
                                     for k, v in self.cv.items()]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SpatialField:
        """Inverse of :meth:`to_dict`."""
        xy = np.asarray(d["support_m"], dtype="float64").reshape(-1, 2)
        length = d.get("length_m")
        return cls(xy, np.asarray(d["values"], dtype="float64").reshape(len(xy), -1),
                   np.asarray(d["variance"], dtype="float64").reshape(len(xy)),
                   float(d["signal_variance"]),
                   math.nan if length is None else float(length),
                   float(d["support_radius_m"]),
                   {float(c["length_m"]): float(c["loo_log_density"])
                    for c in d.get("cross_validation", [])},
                   str(d.get("unit", "m")))


def _kernel(a: np.ndarray, b: np.ndarray, length: float) -> np.ndarray:
    return np.exp(-cdist(a, b, "sqeuclidean") / (length * length))


def _interpolator(xy: np.ndarray, v: np.ndarray, var: np.ndarray, s2: float, length: float
                  ) -> RBFInterpolator:
    return RBFInterpolator(xy, v, kernel="gaussian", epsilon=1.0 / length,
                           smoothing=var / s2, degree=0)
