"""Twin JSON documents (``rtls-eval/twin/1``): every configuration of a campaign.

:class:`TwinSet` (defined with :class:`~rtls_eval.twin.model.TwinModel`, which writes
one-twin documents) reads and writes them; :func:`fit_twins` fits one for a campaign.

A document holds the twins of a campaign's configurations and, for each configuration
without one, the reason (a delta, a detector, too few samples)::

    {"schema": "rtls-eval/twin/1", "units": {...}, "campaign": "...",
     "twins": [{...TwinModel.to_dict()...}], "skipped": {"static case": "a delta ..."}}
"""

from __future__ import annotations

from rtls_eval.config import DeltaConfiguration, TargetConfiguration
from rtls_eval.exceptions import RtlsEvalError
from rtls_eval.results import CampaignResult
from rtls_eval.twin.model import UNITS, TwinModel, TwinSet

__all__ = ["UNITS", "TwinSet", "fit_twins"]

def fit_twins(result: CampaignResult, *, seed: int = 0) -> TwinSet:
    """Fit the twin of every static and mobile configuration; the others (deltas,
    detectors) and those the data cannot support are skipped with the reason."""
    twins: dict[str, TwinModel] = {}
    skipped: dict[str, str] = {}
    for c in result.configurations:
        if not isinstance(c.configuration, TargetConfiguration):
            skipped[c.name] = (f"a {c.kind}: " + ("derived from two configurations' twins"
                                                  if isinstance(c.configuration,
                                                                DeltaConfiguration) else
                                                  "a detector's misses and false tracks are "
                                                  "not part of a position-error twin"))
            continue
        try:
            twins[c.name] = TwinModel.fit(result, c.name, seed=seed)
        except RtlsEvalError as exc:
            skipped[c.name] = str(getattr(exc, "detail", exc))
    return TwinSet(twins, skipped, result.campaign.name)
