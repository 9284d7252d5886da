"""rtls_eval: evaluate and model the accuracy of real-time locating systems.

The public API is re-exported here::

    import rtls_eval
    result = rtls_eval.evaluate("campaign.toml")
"""

from __future__ import annotations

from rtls_eval._version import __version__
from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.data import sample_manifest
from rtls_eval.engine import evaluate, evaluate_cameras
from rtls_eval.exceptions import (
    AlignmentError,
    FitError,
    InputError,
    InputWarning,
    RtlsEvalError,
)
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.models.gamma import GammaFit, GammaSuffStats, fit_gamma
from rtls_eval.results import CampaignResult, ConfigurationResult, ErrorData

__all__ = [
    "AlignmentError",
    "Campaign",
    "CampaignResult",
    "ConfigurationResult",
    "ErrorData",
    "ErrorModel",
    "FitError",
    "GammaFit",
    "GammaSuffStats",
    "InputError",
    "InputWarning",
    "RtlsEvalError",
    "__version__",
    "evaluate",
    "evaluate_cameras",
    "fit_gamma",
    "load_campaign",
    "sample_manifest",
]
