"""The typed configuration: one frozen dataclass per configuration kind.

A campaign manifest's ``[[static]]``, ``[[mobile]]``, ``[[detection]]`` and ``[[delta]]``
tables become :class:`StaticConfiguration`, :class:`MobileConfiguration`,
:class:`DetectionConfiguration` and :class:`DeltaConfiguration`, built once by the manifest
loader (:mod:`rtls_eval.campaign`). The fields they share live on :class:`Configuration`
(and :class:`SourceConfiguration` for the three that read a source).

Every manifest key is declared on the field it fills (:class:`ManifestKey` in the field's
metadata): the loader reads the keys, applies their defaults and checks from these
declarations, and :func:`rtls_eval.campaign.manifest_schema` derives the JSON Schema from
them, so the keys, defaults, checks and schema cannot drift.

Downstream code asks a configuration what it is (:attr:`Configuration.stationary`,
:attr:`Configuration.value_column`, an ``isinstance`` test such as
:class:`TargetConfiguration`), never compares a kind string.
The small-values policy (:class:`rtls_eval.models.small_values.SmallValues`) is one field of
the configuration, read by every model step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from rtls_eval.io.dialect import TableOptions
from rtls_eval.models.small_values import SmallValues
from rtls_eval.schema import Unit

#: Frame registrations of a configuration (``align = ...``).
ALIGN_KINDS: tuple[str, ...] = ("none", "se2", "sim2")
#: Default largest reference/CV gap bridged by interpolation [s].
DEFAULT_MAX_GAP_S = 1.0
#: Default association gate of a detection configuration [m] (the MOT / WILDTRACK usage).
DEFAULT_GATE_M = 0.5
#: Models of Table 5's "Estimated" column (``model = ...``).
TABLE5_MODELS: tuple[str, ...] = ("gamma", "best")
#: Small-values rules a manifest names (``zeros = ...``; no floor and no censoring refuses).
ZEROS_RULES: tuple[str, ...] = ("floor", "censor")


@dataclass(frozen=True)
class ManifestKey:
    """How the manifest fills one configuration field.

    Attributes
    ----------
    parse
        The loader's check and conversion (a method name of the loader: ``"positive"``,
        ``"ids"``, ``"window"``, ...).
    schema
        JSON Schema of the key's value (per key for a field read from several keys).
    required
        The key must be given (no default).
    keys
        The manifest keys the field reads, when not its own name (the small-values policy
        reads ``min_error_m``, ``zeros`` and ``resolution_m``); the parser then gets the
        whole table.
    """

    parse: str
    schema: Mapping[str, Any] = field(default_factory=dict)
    required: bool = False
    keys: tuple[str, ...] = ()


def key(parse: str, schema: Mapping[str, Any] | None = None, *, required: bool = False,
        keys: tuple[str, ...] = ()) -> dict[str, ManifestKey]:
    """The metadata of a dataclass field the manifest fills (see :class:`ManifestKey`)."""
    return {"manifest": ManifestKey(parse, dict(schema or {}), required, keys)}


_NUMBER_POSITIVE = {"type": "number", "exclusiveMinimum": 0}
_IDS = {"type": ["array", "string", "integer"], "items": {"type": ["string", "integer"]}}
_WINDOW = {"type": "object", "required": ["t_start_s", "t_end_s"],
           "additionalProperties": False,
           "properties": {"t_start_s": {"type": "number"}, "t_end_s": {"type": "number"}}}
_ID = {"type": ["string", "integer"]}
_MATCH = {"type": "object", "additionalProperties": {
    "oneOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"},
                                   "minItems": 1}]}}
_SMALL_VALUES_SCHEMA = {
    "min_error_m": _NUMBER_POSITIVE,
    "resolution_m": _NUMBER_POSITIVE,
    "zeros": {"enum": list(ZEROS_RULES), "default": "floor"},
}


@dataclass(frozen=True)
class RouteSpec:
    """A walked route: a file of passage times, or points with a start and end time."""

    path: Path | None
    points: tuple[str, ...] | None
    t_start_s: float | None
    t_end_s: float | None
    time_unit: Unit = "s"


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference trajectory file (ISO/IEC 18305's second kind of ground truth)."""

    path: Path
    columns: Mapping[str, str] | None
    time_unit: Unit = "s"
    length_unit: Unit = "m"
    offset_s: float = 0.0
    format: str = "csv"
    options: TableOptions = field(default_factory=TableOptions)
    bag: Mapping[str, str] = field(default_factory=dict)
    origin_m: tuple[float, ...] | None = None
    lever_arm_m: Mapping[str, tuple[float, ...]] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Configuration:
    """What every configuration has: a name, a heading and how its errors are modelled.

    Attributes
    ----------
    name, label
        Unique name and table heading (default: the name).
    small_values
        How values at or near zero enter every model (``min_error_m``: a floor;
        ``zeros = "censor"`` with ``resolution_m``: a censored likelihood; neither: zeros
        are refused). ``resolution_m`` also groups ties in the GOF statistics.
    model
        The model of Table 5's "Estimated" column: "gamma" (as the paper) or "best" (the
        family the model comparison ranks first).
    """

    #: The manifest table (``[[static]]`` ...) and the ``kind`` of results.json.
    kind: ClassVar[str] = ""
    #: The table heading's scenario group (Tables 3-5).
    heading: ClassVar[str] = ""
    #: The column of the per-sample magnitudes [m].
    value_column: ClassVar[str] = "error_m"
    #: A person stands on GT points during windows: errors per point, heterogeneity,
    #: per-point interval blocks, the static ISO/IEC 18305 metrics.
    stationary: ClassVar[bool] = False

    name: str = field(metadata=key("str", {"type": "string", "minLength": 1},
                                   required=True))
    label: str = field(default="", metadata=key("label", {"type": "string"}))
    small_values: SmallValues = field(
        default_factory=SmallValues,
        metadata=key("small_values", _SMALL_VALUES_SCHEMA,
                     keys=("min_error_m", "resolution_m", "zeros")))
    model: str = field(default="gamma", metadata=key("choice", {"enum": list(TABLE5_MODELS)}))

    @property
    def min_error_m(self) -> float | None:
        """The floor of the Gamma fit [m] (the floor rule), or None."""
        return self.small_values.floor_m

    @property
    def resolution_m(self) -> float | None:
        """The declared resolution of the errors [m], or None."""
        return self.small_values.resolution_m


@dataclass(frozen=True, kw_only=True)
class SourceConfiguration(Configuration):
    """A configuration that evaluates one recorded source.

    Attributes
    ----------
    source
        The ``[sources.<name>]`` it reads.
    window
        Evaluation window ``(t0, t1)`` [s], or None.
    ids
        Tag / track ids of the source to evaluate (None: all).
    """

    source: str = field(metadata=key("source", {"type": "string"}, required=True))
    window: tuple[float, float] | None = field(default=None, metadata=key("window", _WINDOW))
    ids: tuple[str, ...] | None = field(default=None, metadata=key("ids", _IDS))


@dataclass(frozen=True, kw_only=True)
class TargetConfiguration(SourceConfiguration):
    """Static and mobile: the positions of one target against its ground truth, in a
    registered frame (the ISO/IEC 18305 set and the frame registration apply).

    Attributes
    ----------
    pool_ids
        Whether ids seen at the same time may be pooled on purpose against the one ground
        truth.
    match
        Source id -> ground-truth id, for a ground truth with an ``id`` column; or a tuple
        of ground-truth ids joined in time order into one body (a track that restarted).
    align, axes
        The frame registration ("none", "se2", "sim2") and the system's axis order.
    """

    pool_ids: bool = field(default=False, metadata=key("flag", {"type": "boolean"}))
    match: Mapping[str, str | tuple[str, ...]] | None = field(default=None,
                                                              metadata=key("match", _MATCH))
    align: str = field(default="none", metadata=key("choice", {"enum": list(ALIGN_KINDS)}))
    axes: str = field(default="xy", metadata=key("choice", {"enum": ["xy", "yx"]}))


@dataclass(frozen=True, kw_only=True)
class StaticConfiguration(TargetConfiguration):
    """A static configuration: samples inside windows are compared with the window's point.

    Attributes
    ----------
    windows, time_unit
        The file of static windows (``point, t_start_s, t_end_s``) and its time unit.
    """

    kind: ClassVar[str] = "static"
    heading: ClassVar[str] = "Static"
    stationary: ClassVar[bool] = True

    windows: Path = field(metadata=key("file", {"type": "string"}, required=True))
    time_unit: Unit = field(default="s", metadata=key("time_unit"))


@dataclass(frozen=True, kw_only=True)
class MobileConfiguration(TargetConfiguration):
    """A mobile configuration: GT from a route or a reference trajectory.

    Attributes
    ----------
    route, reference
        Exactly one: a walked route or a reference trajectory.
    max_gap_s
        Largest reference gap bridged by interpolation [s].
    """

    kind: ClassVar[str] = "mobile"
    heading: ClassVar[str] = "Mobile"

    route: RouteSpec | None = field(default=None, metadata=key("route"))
    reference: ReferenceSpec | None = field(default=None, metadata=key("reference"))
    max_gap_s: float = field(default=DEFAULT_MAX_GAP_S,
                             metadata=key("positive", _NUMBER_POSITIVE))


@dataclass(frozen=True, kw_only=True)
class DetectionConfiguration(SourceConfiguration):
    """A detection configuration: unlabelled detections against the people of each frame.

    Attributes
    ----------
    truth
        The people per frame (a reference trajectory; with an ``id`` column its people are
        told apart, which identity switches and the tracking metrics need).
    gate_m
        The association gate(s) [m]: every metric at each, the first for the errors and
        the models (a number is one gate).
    pool
        The name of a pooled row: detection configurations with the same ``pool`` are also
        reported as one (their counts summed, the tracking metrics by their own rules).
    """

    kind: ClassVar[str] = "detection"
    heading: ClassVar[str] = "Detection"

    truth: ReferenceSpec = field(metadata=key("reference", required=True))
    gate_m: tuple[float, ...] = field(default=(DEFAULT_GATE_M,), metadata=key("gates", {
        "oneOf": [_NUMBER_POSITIVE, {"type": "array", "items": _NUMBER_POSITIVE,
                                     "minItems": 1}]}))
    pool: str | None = field(default=None, metadata=key("str", {"type": "string"}))

    def __post_init__(self) -> None:
        if isinstance(self.gate_m, int | float):  # one gate given as a number
            object.__setattr__(self, "gate_m", (float(self.gate_m),))

    @property
    def gate(self) -> float:
        """The first gate [m]: the one of the errors and the models."""
        return self.gate_m[0]


@dataclass(frozen=True, kw_only=True)
class DeltaConfiguration(Configuration):
    """A CV-UWB difference (paper Eq. 3) between configurations ``a`` (CV) and ``b`` (UWB).

    Attributes
    ----------
    a, b
        The static or mobile configurations compared (both of one scenario).
    max_gap_s
        Largest gap of a bridged by interpolation [s] (mobile).
    a_id, b_id
        The one id of a and b to use (None: the configuration's only person).
    align
        Register a's frame onto b's ("none", "se2", "sim2").
    """

    kind: ClassVar[str] = "delta"
    heading: ClassVar[str] = "CV vs UWB"
    value_column: ClassVar[str] = "delta_m"

    a: str = field(metadata=key("configuration", {"type": "string"}, required=True))
    b: str = field(metadata=key("configuration", {"type": "string"}, required=True))
    max_gap_s: float = field(default=DEFAULT_MAX_GAP_S,
                             metadata=key("positive", _NUMBER_POSITIVE))
    a_id: str | None = field(default=None, metadata=key("id", _ID))
    b_id: str | None = field(default=None, metadata=key("id", _ID))
    align: str = field(default="none", metadata=key("choice", {"enum": list(ALIGN_KINDS)}))


#: The configuration types by manifest table, in the manifest's evaluation order.
CONFIGURATION_TYPES: Mapping[str, type[Configuration]] = {
    cls.kind: cls for cls in (StaticConfiguration, MobileConfiguration,
                              DetectionConfiguration, DeltaConfiguration)}


def configuration_type(kind: str) -> type[Configuration]:
    """The configuration class of a results.json ``kind`` (a twin's or a report's).

    Raises
    ------
    ValueError
        An unknown kind.
    """
    try:
        return CONFIGURATION_TYPES[kind]
    except KeyError:
        raise ValueError(f"unknown configuration kind {kind!r}; known: "
                         f"{', '.join(CONFIGURATION_TYPES)}") from None


def manifest_fields(cls: type[Configuration]) -> tuple[tuple[dataclasses.Field[Any],
                                                             ManifestKey], ...]:
    """The fields of a configuration class that the manifest fills, with their keys."""
    return tuple((f, f.metadata["manifest"]) for f in dataclasses.fields(cls)
                 if "manifest" in f.metadata)


def manifest_keys(cls: type[Configuration]) -> frozenset[str]:
    """Every manifest key a configuration table accepts."""
    out: set[str] = set()
    for f, how in manifest_fields(cls):
        out |= set(how.keys or (f.name,))
    return frozenset(out)


def required_keys(cls: type[Configuration]) -> tuple[str, ...]:
    """The keys a configuration table must give."""
    return tuple(f.name for f, how in manifest_fields(cls) if how.required)


def key_schemas(cls: type[Configuration]) -> dict[str, dict[str, Any]]:
    """JSON Schema of each key of a configuration table, with its default where it has
    one (the loader's own, from the field)."""
    out: dict[str, dict[str, Any]] = {}
    for f, how in manifest_fields(cls):
        if how.keys:
            for name in how.keys:
                out[name] = dict(how.schema.get(name, {}))
            continue
        schema = dict(how.schema)
        if (f.default is not dataclasses.MISSING and f.default is not None
                and isinstance(f.default, str | int | float | bool) and f.default != ""):
            schema.setdefault("default", f.default)
        out[f.name] = schema
    return out
