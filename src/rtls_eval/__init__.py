"""rtls_eval: evaluate and model the accuracy of real-time locating systems.

The public API is re-exported here::

    import rtls_eval
    result = rtls_eval.evaluate("campaign.toml")

Names are loaded on first use (PEP 562), so ``import rtls_eval`` and ``rtls-eval
--version`` do not pay for scipy, pandas or matplotlib.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rtls_eval._version import __version__
from rtls_eval.exceptions import (
    AlignmentError,
    FitError,
    InputError,
    InputWarning,
    RtlsEvalError,
)

if TYPE_CHECKING:  # the names below, for type checkers and editors
    from rtls_eval.campaign import Campaign, load_campaign
    from rtls_eval.config import (
        DeltaConfiguration,
        DetectionConfiguration,
        MobileConfiguration,
        StaticConfiguration,
    )
    from rtls_eval.data import sample_manifest
    from rtls_eval.detection import evaluate_detections
    from rtls_eval.engine import evaluate, evaluate_cameras
    from rtls_eval.engine.registration import umeyama
    from rtls_eval.engine.trajectories import compare, detect
    from rtls_eval.models.error_model import ErrorModel
    from rtls_eval.models.gamma import GammaFit, GammaSuffStats, fit_gamma
    from rtls_eval.results import CampaignResult, ConfigurationResult, ErrorData

#: Public name -> the module that defines it.
_LAZY: dict[str, str] = {
    "Campaign": "rtls_eval.campaign",
    "load_campaign": "rtls_eval.campaign",
    "sample_manifest": "rtls_eval.data",
    "StaticConfiguration": "rtls_eval.config",
    "MobileConfiguration": "rtls_eval.config",
    "DetectionConfiguration": "rtls_eval.config",
    "DeltaConfiguration": "rtls_eval.config",
    "evaluate_detections": "rtls_eval.detection",
    "umeyama": "rtls_eval.engine.registration",
    "compare": "rtls_eval.engine.trajectories",
    "detect": "rtls_eval.engine.trajectories",
    "evaluate": "rtls_eval.engine",
    "evaluate_cameras": "rtls_eval.engine",
    "ErrorModel": "rtls_eval.models.error_model",
    "GammaFit": "rtls_eval.models.gamma",
    "GammaSuffStats": "rtls_eval.models.gamma",
    "fit_gamma": "rtls_eval.models.gamma",
    "CampaignResult": "rtls_eval.results",
    "ConfigurationResult": "rtls_eval.results",
    "ErrorData": "rtls_eval.results",
}


def __getattr__(name: str) -> Any:
    """Load a public name on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'rtls_eval' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "AlignmentError",
    "Campaign",
    "CampaignResult",
    "ConfigurationResult",
    "DeltaConfiguration",
    "DetectionConfiguration",
    "ErrorData",
    "ErrorModel",
    "FitError",
    "GammaFit",
    "GammaSuffStats",
    "InputError",
    "InputWarning",
    "MobileConfiguration",
    "RtlsEvalError",
    "StaticConfiguration",
    "__version__",
    "compare",
    "detect",
    "evaluate",
    "evaluate_cameras",
    "evaluate_detections",
    "fit_gamma",
    "load_campaign",
    "sample_manifest",
    "umeyama",
]
