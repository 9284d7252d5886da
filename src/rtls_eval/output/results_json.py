"""results.json: the document and its entries, written here from the result types.

The result types (:mod:`rtls_eval.results`) hold values with their Python names; this
module gives them results.json's names (unit suffixes such as ``scale_m``) and shape (see
docs/results-json.md and the schema ``rtls_eval/data/schemas/results.schema.json``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import orjson

from rtls_eval._version import __version__
from rtls_eval.config import SourceConfiguration
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import read_bytes
from rtls_eval.models.bootstrap import BootstrapCI
from rtls_eval.models.gamma import GammaFit
from rtls_eval.models.small_values import SmallValues
from rtls_eval.results import RESULTS_SCHEMA, CampaignResult, ConfigurationResult
from rtls_eval.safety import SafetyMargins, margins_from_document

#: GammaFit field -> results.json name (lengths in metres carry the unit).
GAMMA_NAMES: dict[str, str] = {"scale": "scale_m", "se_scale": "se_scale_m",
                               "mean": "mean_m", "var": "var_m2"}


def gamma_entry(gamma: GammaFit, ci: BootstrapCI | None, policy: SmallValues
                ) -> dict[str, Any]:
    """A configuration's ``gamma`` block: the fit under results.json's names, its 95 %
    intervals and the small-values policy it was fitted under."""
    g = {GAMMA_NAMES.get(k, k): v for k, v in gamma.to_dict().items()}
    if "missing" in g:  # why a field is missing, under the field's own name
        g["missing"] = {GAMMA_NAMES.get(k, k): v for k, v in g["missing"].items()}
    if ci is not None:
        g["ci"] = ci.to_dict()
    g["small_values"] = policy.to_dict()
    return g


def configuration_entry(c: ConfigurationResult) -> dict[str, Any]:
    """A configuration's entry of results.json."""
    s = c.stats
    d: dict[str, Any] = {
        "name": c.name,
        "label": c.label,
        "kind": c.kind,
        "system": c.system,
        "n": c.n,
        "excluded": dict(c.excluded),
        "stats_m": s.stats_dict(),
        "points": {p: {"n": v.n, **v.stats_dict()} for p, v in c.points.items()},
    }
    if not math.isnan(s.bias_x):
        d["bias_m"] = [s.bias_x, s.bias_y]
        d["cov_m2"] = [[s.cov_xx, s.cov_xy], [s.cov_xy, s.cov_yy]]
    d["scenario"] = c.scenario
    if isinstance(c.configuration, SourceConfiguration):
        d["ids"] = {i: {"n": v.n, **v.stats_dict()} for i, v in c.ids.items()}
        d["pool_ids"] = c.pool_ids
    if c.fit_error is not None:
        d["fit_error"] = c.fit_error
    if c.gamma is not None:
        g = gamma_entry(c.gamma, c.ci, c.small_values)
        d["gamma"] = g
        d["table5_model"] = (c.table5_model.family if c.table5_model is not None
                             else "gamma")
        d["percentiles"] = {
            f"{lv:g}": {"experimental_m": e, "estimated_m": m, "deviation_m": m - e,
                        "n_tail": c.tail_count(lv),
                        "reliable": c.level_reliable(lv)}
            for lv, (e, m) in c.percentile_pairs().items()
        }
        d["n_effective"] = c.n_effective
    if c.models:
        eff = math.isfinite(c.models[0].n_eff)
        d["model_comparison"] = {
            "n_used": c.models_n,
            "subsample": c.models_n < c.n,
            "criterion": ("aic_eff: AIC with the log-likelihood scaled to n_eff / n "
                          f"(n_eff = {c.models[0].n_eff:.0f} of {c.models_n})"
                          if eff else "aic (iid samples assumed)"),
            "ranking": [m.to_dict() for m in c.models],
        }
        if c.models_left_out:
            d["model_comparison"]["left_out"] = dict(c.models_left_out)
    if c.heterogeneity is not None:
        d["heterogeneity"] = c.heterogeneity.to_dict()
    if c.tail is not None:
        d["tail"] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                     for k, v in c.tail.items()}
    if c.detection is not None:
        d["detection"] = c.detection.to_dict()
    if c.iso18305 is not None:
        d["iso18305"] = c.iso18305.to_dict()
    if c.notes:
        d["notes"] = list(c.notes)
    return d


def campaign_document(result: CampaignResult) -> dict[str, Any]:
    """The results.json document of a campaign (without the per-sample file names, which
    :func:`rtls_eval.output.writers.results_document` adds)."""
    return {
        "schema": RESULTS_SCHEMA,
        "rtls_eval_version": __version__,
        "campaign": result.campaign.name,
        "manifest": result.campaign.path.name,
        "configurations": [configuration_entry(c) for c in result.configurations],
        "sources": {k: v.to_dict() for k, v in result.sources.items()},
        "warnings": list(result.warnings),
        "safety_margins": None if result.safety is None else result.safety.to_dict(),
        **({"registration": dict(result.registration)} if result.registration else {}),
        **({"detection_pools": {name: {"configurations": list(names), **counts.to_dict()}
                                for name, (names, counts) in pools.items()}}
           if (pools := result.detection_pools) else {}),
    }


def read_document(path: str | Path) -> dict[str, Any]:
    """A results.json file, parsed.

    Raises
    ------
    InputError
        The file is missing or not JSON.
    """
    try:
        return orjson.loads(read_bytes(path))
    except FileNotFoundError:
        raise InputError("results file not found", path=str(path)) from None
    except orjson.JSONDecodeError as exc:
        raise InputError(f"not JSON: {exc}", path=str(path)) from None


def read_margins(path: str | Path) -> SafetyMargins:
    """The Table 6 margins of a fitted campaign's results.json file (what the run-time
    monitor and the drill take; :func:`rtls_eval.safety.margins_from_document` checks
    them).

    Raises
    ------
    InputError
        The file is missing, not JSON, or holds no usable ``safety_margins``.
    """
    return margins_from_document(read_document(path), str(path))
