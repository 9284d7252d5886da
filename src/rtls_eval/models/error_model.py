"""Exportable error models: sample error magnitudes, perturb ground truth (digital twin).

An :class:`ErrorModel` is a distribution of 2D error magnitudes [m]. ``perturb`` adds errors
with that magnitude law and a uniformly distributed direction to ground-truth positions,
which is how a digital twin or a system-level simulator uses the paper's models.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from rtls_eval.exceptions import InputError
from rtls_eval.models.compare import ModelFit
from rtls_eval.models.families import Distribution, check_params


@dataclass(frozen=True)
class ErrorModel(Distribution):
    """A distribution of 2D error magnitudes [m] to export and sample (a digital twin).

    Attributes
    ----------
    family
        One of :data:`rtls_eval.models.families.FAMILIES` ("gamma", "rayleigh", "weibull",
        "lognormal", "gauss+gamma").
    params
        Parameters by name; lengths in metres (``scale_m``, ``sigma_m``, ``mu_m``,
        ``mu_log_m``), as the fitted :class:`~rtls_eval.models.compare.ModelFit`.
    name
        Configuration the model describes.
    n
        Number of samples it was fitted on (0 if not fitted).
    provenance
        Free-form: source campaign, paper table, fit method, version.
    """

    family: str
    params: Mapping[str, float]
    name: str = ""
    n: int = 0
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", check_params(self.family, self.params))

    def __repr__(self) -> str:
        """One line: the family and its parameters (lengths in metres)."""
        params = ", ".join(f"{k}={v:.4g}" for k, v in self.params.items())
        return f"ErrorModel({self.family}, {params}" + (f", name={self.name!r})" if self.name
                                                        else ")")

    @classmethod
    def gamma(cls, shape: float, scale_m: float, **kw: Any) -> ErrorModel:
        """A Gamma model with location 0 (paper Eq. 4): shape alpha, scale beta [m]."""
        return cls("gamma", {"shape": float(shape), "scale_m": float(scale_m)}, **kw)

    @classmethod
    def from_fit(cls, fit: ModelFit, **kw: Any) -> ErrorModel:
        """The exportable model of a fitted family (same parameters)."""
        return cls(fit.family, dict(fit.params), n=kw.pop("n", fit.n), **kw)

    @property
    def mean_m(self) -> float:
        """Mean error [m] (closed form for every family)."""
        p = self.params
        if self.family == "gamma":
            return p["shape"] * p["scale_m"]
        if self.family == "rayleigh":
            return p["sigma_m"] * math.sqrt(math.pi / 2)
        if self.family == "weibull":
            return p["scale_m"] * math.gamma(1 + 1 / p["shape"])
        if self.family == "lognormal":
            return math.exp(p["mu_log_m"] + p["sigma_log"] ** 2 / 2)
        w = p["weight_gauss"]  # gauss+gamma
        return w * p["mu_m"] + (1 - w) * p["shape"] * p["scale_m"]

    def perturb(self, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Add 2D errors to positions ``xy`` (N, 2) [m].

        Magnitudes follow the model; directions are uniform on the circle.
        """
        xy = np.asarray(xy, dtype="float64")
        n = xy.shape[0]
        r = self.sample(n, rng)
        th = rng.uniform(0.0, 2.0 * np.pi, size=n)
        return xy + np.column_stack([r * np.cos(th), r * np.sin(th)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the per-configuration entry of models.json)."""
        return {"name": self.name, "family": self.family, "params": dict(self.params),
                "units": {k: ("m" if k.endswith("_m") else "1") for k in self.params},
                "n": self.n, "provenance": dict(self.provenance)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ErrorModel:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(family=str(d["family"]), params={k: float(v) for k, v in
                                                         d["params"].items()},
                       name=str(d.get("name", "")), n=int(d.get("n", 0)),
                       provenance=dict(d.get("provenance", {})))
        except KeyError as exc:
            raise InputError(f"model entry lacks key {exc.args[0]!r}", field=str(exc.args[0]))\
                from None

    @classmethod
    def from_json(cls, src: str | Path | Mapping[str, Any], name: str | None = None
                  ) -> ErrorModel:
        """Load a model from models.json (a path, JSON text or parsed dict).

        ``name`` picks a configuration when the document holds several.
        """
        doc: Any
        if isinstance(src, Mapping):
            doc = src
        else:
            p = Path(str(src))
            text = p.read_bytes() if p.suffix == ".json" or p.is_file() else str(src).encode()
            doc = orjson.loads(text)
        if "models" in doc:
            models = doc["models"]
            if name is None:
                if len(models) != 1:
                    raise InputError(f"several models ({', '.join(m['name'] for m in models)}):"
                                     " pass name=", field="name")
                return cls.from_dict(models[0])
            for m in models:
                if m.get("name") == name:
                    return cls.from_dict(m)
            raise InputError(f"no model named {name!r}", field="name")
        return cls.from_dict(doc)
