"""Twin JSON documents (``rtls-eval/twin/1``): every configuration of a campaign.

A document holds the twins of a campaign's configurations and, for each configuration
without one, the reason (a delta, a detector, too few samples)::

    {"schema": "rtls-eval/twin/1", "units": {...}, "campaign": "...",
     "twins": [{...TwinModel.to_dict()...}], "skipped": {"static case": "a delta ..."}}
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson

from rtls_eval._version import __version__
from rtls_eval.exceptions import InputError, RtlsEvalError
from rtls_eval.fileio import atomic_write, read_bytes
from rtls_eval.results import CampaignResult
from rtls_eval.twin.model import TWIN_SCHEMA, TwinModel

#: Units of a document's numbers (one place).
UNITS: Mapping[str, str] = {
    "length": "m", "time": "s", "rate": "Hz", "bias_field": "m",
    "log_scale_field": "log m", "dependence": "update slots"}


@dataclass(frozen=True)
class TwinSet:
    """The twins of a campaign.

    Attributes
    ----------
    twins
        Twin by configuration name.
    skipped
        Configurations without a twin, with the reason.
    campaign
        Campaign name.
    """

    twins: Mapping[str, TwinModel]
    skipped: Mapping[str, str] = field(default_factory=dict)
    campaign: str = ""

    def __getitem__(self, name: str) -> TwinModel:
        try:
            return self.twins[name]
        except KeyError:
            why = self.skipped.get(name)
            raise InputError(f"no twin of {name!r}" + (f" ({why})" if why else "") +
                             f"; twins: {', '.join(self.twins) or 'none'}",
                             field="configuration") from None

    def to_json(self) -> bytes:
        """The document (indented, stable)."""
        return orjson.dumps({"schema": TWIN_SCHEMA, "rtls_eval": __version__,
                             "units": dict(UNITS), "campaign": self.campaign,
                             "twins": [t.to_dict() for t in self.twins.values()],
                             "skipped": dict(self.skipped)},
                            option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY)

    def save(self, path: str | Path) -> Path:
        """Write the document atomically."""
        return atomic_write(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> TwinSet:
        """Read a document.

        Raises
        ------
        InputError
            Not JSON, another schema (version), or a malformed twin (naming the file).
        """
        raw = read_bytes(path)
        try:
            doc = orjson.loads(raw)
        except orjson.JSONDecodeError as exc:
            raise InputError(f"not JSON ({exc})", path=path) from None
        return cls.from_dict(doc, path=path)

    @classmethod
    def from_dict(cls, doc: Any, *, path: str | Path | None = None) -> TwinSet:
        """From a parsed document (see :meth:`load`)."""
        schema = doc.get("schema") if isinstance(doc, Mapping) else None
        if schema != TWIN_SCHEMA:
            raise InputError(f"schema {schema!r} is not {TWIN_SCHEMA!r}: a twin JSON of "
                             "another version (refit it with `rtls-eval twin fit`)"
                             if isinstance(schema, str) and schema.startswith("rtls-eval/twin/")
                             else f"not a twin JSON (schema {schema!r}, expected "
                                  f"{TWIN_SCHEMA!r})", path=path, field="schema")
        twins: dict[str, TwinModel] = {}
        for i, t in enumerate(doc.get("twins", [])):
            try:
                m = TwinModel.from_dict(t)
            except InputError as exc:
                raise InputError(exc.detail, path=path,
                                 field=f"twins[{i}]" + (f".{exc.field}" if exc.field
                                                        else "")) from None
            twins[m.name] = m
        return cls(twins, dict(doc.get("skipped", {})), str(doc.get("campaign", "")))


def fit_twins(result: CampaignResult, *, seed: int = 0) -> TwinSet:
    """Fit the twin of every static and mobile configuration; the others (deltas,
    detectors) and those the data cannot support are skipped with the reason."""
    twins: dict[str, TwinModel] = {}
    skipped: dict[str, str] = {}
    for c in result.configurations:
        if c.kind not in ("static", "mobile"):
            skipped[c.name] = (f"a {c.kind}: " + ("derived from two configurations' twins"
                                                  if c.kind == "delta" else
                                                  "a detector's misses and false tracks are "
                                                  "not part of a position-error twin"))
            continue
        try:
            twins[c.name] = TwinModel.fit(result, c.name, seed=seed)
        except RtlsEvalError as exc:
            skipped[c.name] = str(getattr(exc, "detail", exc))
    return TwinSet(twins, skipped, result.campaign.name)
