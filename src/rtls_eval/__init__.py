"""rtls_eval: evaluate and model the accuracy of real-time locating systems.

The public API is re-exported here::

    import rtls_eval
    result = rtls_eval.evaluate("campaign.toml")
"""

from __future__ import annotations

__version__ = "0.1.0"

from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.exceptions import (
    AlignmentError,
    FitError,
    InputError,
    InputWarning,
    RtlsEvalError,
)
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.models.gamma import GammaFit, GammaSuffStats, fit_gamma
from rtls_eval.pipeline import CampaignResult, ConfigurationResult, evaluate

__all__ = [
    "AlignmentError",
    "Campaign",
    "CampaignResult",
    "ConfigurationResult",
    "ErrorModel",
    "FitError",
    "GammaFit",
    "GammaSuffStats",
    "InputError",
    "InputWarning",
    "RtlsEvalError",
    "__version__",
    "evaluate",
    "fit_gamma",
    "load_campaign",
]
