"""What every engine shares: the :class:`Engine` protocol and the :class:`Reduction` it
returns (see docs/architecture.md, "Adding an engine")."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from rtls_eval.engine.plan import Plan
from rtls_eval.io import ReadMeta
from rtls_eval.schema import Progress, no_progress


@dataclass(frozen=True)
class Reduction:
    """What an engine returns for a plan.

    Attributes
    ----------
    errors
        Per configuration and delta, its :class:`rtls_eval.results.ErrorData`.
    excluded
        Per configuration and delta, the samples not used by reason.
    sources
        Per source, what its reader read and skipped.
    notes
        What the engine could not keep and why (go into the result's warnings).
    ids_seen
        Per source, the ids it holds (for the hint when an ids filter matches nothing).
    detection
        Per detection configuration, its :class:`rtls_eval.detection.DetectionCounts`.
    """

    errors: dict[str, Any]
    excluded: dict[str, dict[str, int]]
    sources: dict[str, ReadMeta]
    notes: tuple[str, ...] = ()
    ids_seen: dict[str, tuple[str, ...]] = field(default_factory=dict)
    detection: dict[str, Any] = field(default_factory=dict)



class Engine(Protocol):
    """A reduction of a :class:`~rtls_eval.engine.plan.Plan` to per-configuration
    :class:`rtls_eval.results.ErrorData` (see docs/architecture.md, "Adding an engine")."""

    name: str

    def reduce(self, plan: Plan, *, keep_series: bool = True,
               progress: Progress = no_progress) -> Reduction:
        """Align every configuration and delta of ``plan`` and reduce their magnitudes.

        An engine that keeps per-sample rows may also take ``on_errors`` (an
        :data:`~rtls_eval.results.ErrorsHook`) and call it with each configuration's
        :class:`~rtls_eval.results.ErrorData` as soon as it exists; :func:`evaluate` passes
        it only when it is given one.
        """
        ...
