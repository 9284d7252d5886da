"""Operational safety margins (paper Table 6) and the rule behind them.

Table 6 of the paper combines, for each confidence level, the *experimental* UWB error
percentile with the *maximum* CV-UWB difference:

- nominal margin (a tagged worker, seen by both systems) = the UWB error percentile of the
  configuration (static: UWB tag on a human; mobile: the walking UWB configuration) —
  the 50% level is Table 3's median, 90% and 99.9% are Table 5's experimental values;
- hazard margin (a worker seen by CV with no matching tag) = nominal margin + the maximum
  CV-UWB difference of that scenario (Table 3, "Maximum", run-time safety columns), which
  is also the association threshold (0.52 m static, 0.97 m mobile in the paper).

All 12 cells of the paper's Table 6 follow from Tables 3 and 5 by this rule exactly
(e.g. static hazard 99.9% = 0.93 + 0.52 = 1.45 m; mobile hazard 50% = 0.23 + 0.97 = 1.20 m).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

#: Confidence levels of Table 6 [%].
LEVELS: tuple[float, ...] = (99.9, 90.0, 50.0)


@dataclass(frozen=True)
class SafetyMargins:
    """Safety radii around a worker [m], by scenario and confidence level.

    Attributes
    ----------
    nominal, hazard
        ``{"static": {level: radius}, "mobile": {level: radius}}`` [m].
    thresholds
        Maximum CV-UWB difference by scenario [m]: CV and UWB positions closer than this
        are the same (tagged) person.
    sources
        Configuration names the margins were taken from.
    """

    nominal: Mapping[str, Mapping[float, float]]
    hazard: Mapping[str, Mapping[float, float]]
    thresholds: Mapping[str, float]
    sources: Mapping[str, str]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: levels as strings ("99.9"), radii in metres."""
        def lv(d: Mapping[str, Mapping[float, float]]) -> dict[str, dict[str, float]]:
            return {sc: {_key(k): v for k, v in m.items()} for sc, m in d.items()}

        return {"unit": "m", "nominal": lv(self.nominal), "hazard": lv(self.hazard),
                "thresholds_m": dict(self.thresholds), "sources": dict(self.sources),
                "rule": "nominal = UWB error percentile (50%: median); hazard = nominal + "
                        "maximum CV-UWB difference of the scenario"}


def _key(level: float) -> str:
    return f"{level:g}"


def safety_margins(
    uwb_static: Mapping[float, float],
    uwb_mobile: Mapping[float, float],
    max_delta_static: float,
    max_delta_mobile: float,
    *,
    sources: Mapping[str, str] | None = None,
) -> SafetyMargins:
    """Apply the Table 6 rule.

    Parameters
    ----------
    uwb_static, uwb_mobile
        UWB error percentiles by level [%] -> [m] (experimental; 50 is the median).
    max_delta_static, max_delta_mobile
        Maximum CV-UWB difference in each scenario [m].
    """
    nominal = {"static": dict(uwb_static), "mobile": dict(uwb_mobile)}
    hazard = {"static": {k: v + max_delta_static for k, v in uwb_static.items()},
              "mobile": {k: v + max_delta_mobile for k, v in uwb_mobile.items()}}
    return SafetyMargins(nominal=nominal, hazard=hazard,
                         thresholds={"static": max_delta_static, "mobile": max_delta_mobile},
                         sources=dict(sources or {}))
