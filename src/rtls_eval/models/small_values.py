"""The small-values policy: how errors at or near zero enter every model.

A Gamma likelihood (and every family of the comparison) has no room for an exact zero, and
quantised systems (a 2.5 cm detection grid, millimetre UWB output) report some. A
configuration chooses one policy, and every model step takes its values from
:meth:`SmallValues.apply`, so that the Gamma fit, the goodness of fit, the intervals, the
model comparison, the tail and per-point checks see the same values:

- ``refuse`` (no ``min_error_m``, no ``zeros``): the values must be positive; a zero is an
  error that says which option to choose;
- ``floor`` (``min_error_m``, the paper's way): values below the floor are raised to it;
- ``censor`` (``zeros = "censor"`` with ``resolution_m``): values below half the resolution
  are known only to lie below it; they enter a left-censored likelihood.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rtls_eval.exceptions import FitError

#: The rules of :class:`SmallValues`.
RULES: tuple[str, ...] = ("refuse", "floor", "censor")


@dataclass(frozen=True)
class ModelValues:
    """The values a model sees under a :class:`SmallValues` policy.

    Attributes
    ----------
    observed
        The observed values [m] (floored under ``floor``; at or above the threshold under
        ``censor``), in the order given.
    n_censored
        Values known only to lie below ``threshold_m`` (``censor``; 0 otherwise).
    threshold_m
        The censoring threshold [m], or None.
    n_floored
        Values raised to the floor (``floor``; 0 otherwise).
    """

    observed: np.ndarray
    n_censored: int = 0
    threshold_m: float | None = None
    n_floored: int = 0

    @property
    def n(self) -> int:
        """All values, observed and censored."""
        return int(self.observed.size) + self.n_censored

    @property
    def censored(self) -> bool:
        """Whether a censored likelihood is needed (some value lies below the threshold)."""
        return self.threshold_m is not None and self.n_censored > 0

    def with_censored_at_threshold(self) -> np.ndarray:
        """Sorted values with the censored ones at the threshold: the sample the GOF
        statistics compare with the model (one tie)."""
        obs = np.sort(self.observed)
        if not self.n_censored:
            return obs
        assert self.threshold_m is not None
        return np.concatenate([np.full(self.n_censored, self.threshold_m), obs])


@dataclass(frozen=True)
class SmallValues:
    """A configuration's small-values policy (see the module notes).

    Attributes
    ----------
    rule
        "refuse", "floor" or "censor".
    min_error_m
        The floor [m] (``floor``).
    resolution_m
        The declared resolution of the errors [m]: values within a thousandth of it are
        one value in the GOF statistics (any rule); under ``censor`` the threshold is half
        of it.
    """

    rule: str = "refuse"
    min_error_m: float | None = None
    resolution_m: float | None = None

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"unknown small-values rule {self.rule!r}; allowed: "
                             f"{', '.join(RULES)}")
        if self.rule == "floor" and not (self.min_error_m and self.min_error_m > 0):
            raise ValueError("the floor rule needs a positive min_error_m")
        if self.rule == "censor" and not (self.resolution_m and self.resolution_m > 0):
            raise ValueError("the censor rule needs a positive resolution_m")

    @classmethod
    def of(cls, *, min_error_m: float | None = None, zeros: str = "floor",
           resolution_m: float | None = None) -> SmallValues:
        """The policy of a manifest table's ``min_error_m``, ``zeros`` and
        ``resolution_m`` (``zeros = "floor"`` without ``min_error_m`` is ``refuse``)."""
        if zeros == "censor":
            return cls("censor", None, resolution_m)
        if min_error_m:
            return cls("floor", min_error_m, resolution_m)
        return cls("refuse", None, resolution_m)

    @property
    def threshold_m(self) -> float | None:
        """The censoring threshold [m] (half the resolution), or None."""
        return self.resolution_m / 2 if self.rule == "censor" and self.resolution_m else None

    @property
    def floor_m(self) -> float | None:
        """The floor [m] of the sufficient statistics, or None (the engines' reduction)."""
        return self.min_error_m if self.rule == "floor" else None

    def apply(self, values: Any) -> ModelValues:
        """The values the models see.

        Raises
        ------
        FitError
            A value that is not finite or negative; under ``refuse``, a zero (naming the
            options that model it); fewer than two observed values.
        """
        v = np.asarray(values, dtype="float64").ravel()
        if v.size and not (np.all(np.isfinite(v)) and float(v.min()) >= 0):
            raise FitError("the values must be finite and non-negative")
        if self.rule == "floor":
            assert self.min_error_m is not None
            below = v < self.min_error_m
            n_floored = int(np.count_nonzero(below))
            return ModelValues(np.maximum(v, self.min_error_m) if n_floored else v,
                               n_floored=n_floored)
        if self.rule == "censor":
            c = self.threshold_m
            assert c is not None
            keep = v >= c
            n_c = int(v.size - np.count_nonzero(keep))
            return ModelValues(v if not n_c else v[keep], n_censored=n_c, threshold_m=c)
        zeros = int(np.count_nonzero(v == 0))
        if zeros:
            raise FitError(f"{zeros} of {v.size} values are exactly 0, which no Gamma "
                           "likelihood holds: set min_error_m (a floor, as the paper), or "
                           "resolution_m with zeros = \"censor\"")
        return ModelValues(v)

    def to_dict(self) -> dict[str, Any]:
        """The policy as results.json writes it."""
        out: dict[str, Any] = {"rule": self.rule}
        if self.min_error_m is not None:
            out["min_error_m"] = self.min_error_m
        if self.resolution_m is not None:
            out["resolution_m"] = self.resolution_m
        if self.threshold_m is not None:
            out["censored_below_m"] = self.threshold_m
        return out

    def describe(self) -> str:
        """One phrase for notes and tables."""
        if self.rule == "floor":
            return f"values below {self.min_error_m:g} m raised to it (min_error_m)"
        if self.rule == "censor":
            assert self.threshold_m is not None
            return (f"values below {self.threshold_m:g} m left-censored (zeros = \"censor\", "
                    f"resolution_m = {self.resolution_m:g})")
        return "values used as they are (no zero allowed)"


__all__ = ["RULES", "ModelValues", "SmallValues"]
