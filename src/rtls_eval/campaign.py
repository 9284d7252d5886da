"""Campaign manifests (TOML, read with the standard library's :mod:`tomllib`).

A manifest names the ground-truth points, the recorded sources and the configurations to
evaluate: ``[[static]]`` (a person standing on points during windows), ``[[mobile]]`` (a
walk along a route, or against a reference trajectory) and ``[[delta]]`` (the CV-UWB
difference of two configurations, paper Eq. 3). Paths are relative to the manifest.

Unknown keys, missing files, unknown units and formats raise :class:`InputError` naming the
key, the file and what is allowed.
"""

from __future__ import annotations

import glob
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rtls_eval.camera import FUSION_GATE_M, Region, Thresholds
from rtls_eval.config import (
    CONFIGURATION_TYPES,
    ZEROS_RULES,
    Configuration,
    DeltaConfiguration,
    DetectionConfiguration,
    ManifestKey,
    MobileConfiguration,
    ReferenceSpec,
    RouteSpec,
    StaticConfiguration,
    key_schemas,
    manifest_fields,
    manifest_keys,
    required_keys,
)
from rtls_eval.exceptions import InputError, quote, shown_path
from rtls_eval.fileio import reading
from rtls_eval.io import COMMON_OPTIONS, READERS, get_reader
from rtls_eval.io.dialect import TABLE_OPTIONS, TableOptions
from rtls_eval.models.small_values import SmallValues
from rtls_eval.schema import CV_FRAME_PERIOD_S, LENGTH_UNITS, TIME_UNITS, Unit

_TOP_KEYS = {"campaign", "ground_truth", "sources", "static", "mobile", "delta", "safety",
             "cameras", "detection"}
_CAMERAS_KEYS = {"declared", "regions", "thresholds", "frame_s"}
_THRESHOLD_KEYS = {"avg_ratio", "sd_ratio", "var_ratio", "numel_ratio", "rule"}
_SAFETY_KEYS = {"static", "mobile", "static_delta", "mobile_delta"}
_CAMPAIGN_KEYS = {"name", "description", "site_extent_m"}
_GT_KEYS = {"points", "columns", "length_unit", "origin_m", *TABLE_OPTIONS}
_SOURCE_KEYS = {"system", "format", "path", "offset_s", "ids", "cameras", "calibration",
                "fusion_gate_m", "offset_bracket_s", "offset_measure", "offset_against",
                "update_rate_hz", "origin_m", *COMMON_OPTIONS} - {"source_name"}
_ROUTE_KEYS = {"path", "points", "t_start_s", "t_end_s", "time_unit"}
_REFERENCE_KEYS = {"path", "format", "columns", "time_unit", "length_unit", "offset_s",
                   "origin_m", "lever_arm_m", *TABLE_OPTIONS}
#: Keys of a ``format = "rosbag"`` reference (the topic to read and how to time it).
_BAG_KEYS = {"topic", "stamp", "child_frame"}
_WINDOW_KEYS = {"t_start_s", "t_end_s"}


@dataclass(frozen=True)
class SourceSpec:
    """A recorded source: one file of one system.

    Attributes
    ----------
    name, system, format
        Manifest table name, system ("uwb", "cv", ...) and reader name.
    path
        Absolute file path.
    options
        Reader options (``columns``, ``time_unit``, ``length_unit`` and format options).
    offset_s
        Constant clock offset added to the source's times [s].
    ids
        Tag/track ids to keep (None: all).
    cameras
        Camera calibration of the best-camera fusion, if any.
    fusion_gate_m
        Largest distance between two cameras' detections of one person [m] (fusion of
        frames with several people).
    estimate_offset, offset_bracket_s, offset_measure, offset_against
        ``offset_s = "estimate"``: estimate the clock offset against the source's first
        mobile configuration's ground truth (or, with ``offset_against = "<delta>"``,
        against the other system of that mobile delta), within the bracket [s], minimising
        the RMS (default) or the median error (:mod:`rtls_eval.engine.registration`).
    paths
        Every file of the source: ``path`` may be a glob (``captures/uwb-*.jsonl.gz``),
        whose matches are read in name order as one source; ``path`` is the first.
    update_rate_hz
        The system's declared update rate per tag [Hz] (ISO/IEC 18305 availability), or
        None to estimate it from the median update interval.
    """

    name: str
    system: str
    format: str
    path: Path
    options: Mapping[str, Any] = field(default_factory=dict)
    offset_s: float = 0.0
    ids: tuple[str, ...] | None = None
    cameras: Path | None = None
    fusion_gate_m: float = FUSION_GATE_M
    paths: tuple[Path, ...] = ()
    estimate_offset: bool = False
    offset_bracket_s: tuple[float, float] = (-2.0, 2.0)
    offset_measure: str = "rms"
    offset_against: str | None = None
    update_rate_hz: float | None = None


@dataclass(frozen=True)
class CamerasSpec:
    """The ``[cameras]`` table: declared cameras, confidence regions, Algorithm 1 settings."""

    declared: tuple[str, ...] = ()
    regions: tuple[Any, ...] = ()
    thresholds: Mapping[str, Any] = field(default_factory=dict)
    frame_s: float = CV_FRAME_PERIOD_S


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign manifest."""

    name: str
    path: Path
    points_path: Path | None
    points_columns: Mapping[str, str] | None
    points_length_unit: Unit
    sources: Mapping[str, SourceSpec]
    static: tuple[StaticConfiguration, ...]
    mobile: tuple[MobileConfiguration, ...]
    delta: tuple[DeltaConfiguration, ...]
    site_extent_m: float | None = None
    safety: Mapping[str, str] = field(default_factory=dict)
    cameras: CamerasSpec | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False)
    detection: tuple[DetectionConfiguration, ...] = ()
    points_origin_m: tuple[float, ...] | None = None
    points_options: TableOptions = field(default_factory=TableOptions)

    @property
    def configurations(self) -> tuple[Configuration, ...]:
        """All configurations in manifest order (static, mobile, detection, delta)."""
        return (*self.static, *self.mobile, *self.detection, *self.delta)

    @property
    def configuration_names(self) -> tuple[str, ...]:
        """Names of all configurations in manifest order (static, mobile, detection,
        delta)."""
        return tuple(c.name for c in self.configurations)

    def configuration(self, name: str) -> Configuration:
        """The configuration called ``name``.

        Raises
        ------
        KeyError
            No configuration of that name.
        """
        for c in self.configurations:
            if c.name == name:
                return c
        raise KeyError(name)


class _Ctx:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.base = path.parent
        self.layout = False
        self.sources: Mapping[str, SourceSpec] = {}
        self.configurations: tuple[str, ...] = ()

    def err(self, msg: str, key: str) -> InputError:
        return InputError(msg, path=self.path, field=key)

    def keys(self, table: Any, allowed: set[str], key: str) -> Mapping[str, Any]:
        if not isinstance(table, Mapping):
            raise self.err(f"expected a table, got {type(table).__name__}", key)
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.err(
                f"unknown key {quote(unknown[0])} in [{key}]; allowed: "
                f"{', '.join(sorted(allowed))}",
                f"{key}.{unknown[0]}",
            )
        return table

    def need(self, table: Mapping[str, Any], name: str, key: str) -> Any:
        if name not in table:
            raise self.err(f"missing required key {quote(name)} in [{key}]", f"{key}.{name}")
        return table[name]

    def str_(self, v: Any, key: str) -> str:
        if not isinstance(v, str) or not v:
            raise self.err(f"expected a non-empty string, got {quote(v)}", key)
        return v

    def num(self, v: Any, key: str) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.err(f"expected a number, got {quote(v)}", key)
        if not math.isfinite(v):  # TOML has nan and inf; no manifest number means them
            raise self.err(f"expected a finite number, got {v}", key)
        return float(v)

    def file(self, v: Any, key: str) -> Path:
        p = (self.base / self.str_(v, key)).resolve()
        if not p.is_file():
            raise self.err(f"file not found: {shown_path(p)}", key)
        return p

    def file_or_dir(self, v: Any, key: str) -> Path:
        p = (self.base / self.str_(v, key)).resolve()
        if not p.exists():
            raise self.err(f"file or folder not found: {shown_path(p)}", key)
        return p

    def unit(self, v: Any, allowed: Mapping[str, float], key: str) -> Unit:
        """A unit: a name of ``allowed``, or a positive number (seconds or metres per
        unit: ``length_unit = 0.025`` for a 2.5 cm grid)."""
        if isinstance(v, int | float) and not isinstance(v, bool):
            g = self.num(v, key)
            if not g > 0:
                raise self.err(f"a unit given as a number is the size of one unit and must "
                               f"be positive, got {g:g}", key)
            return g
        if v not in allowed:
            raise self.err(f"unknown unit {quote(v)}; allowed: {', '.join(allowed)}, or a "
                           "positive number (the size of one unit)", key)
        return str(v)

    def lever_arms(self, v: Any, key: str) -> dict[str, tuple[float, ...]]:
        """``lever_arm_m = { TAG = [dx, dy, dz] }``: each tag's offset in the body frame of
        the reference [m] ([dx, dy] for a tag at the body's height)."""
        if v is None:
            return {}
        if not isinstance(v, Mapping) or not v:
            raise self.err("expected a table of tag = [dx, dy, dz] in metres", key)
        out = {}
        for tag, d in v.items():
            if not isinstance(d, list) or len(d) not in (2, 3):
                raise self.err(f"expected [dx, dy] or [dx, dy, dz] in metres for "
                               f"{quote(tag)}, got {quote(d)}", f"{key}.{tag}")
            out[str(tag)] = tuple(self.num(x, f"{key}.{tag}") for x in d)
        return out

    def origin(self, v: Any, key: str) -> tuple[float, ...] | None:
        """``origin_m = [x, y]`` or ``[x, y, z]``: added to the coordinates after their
        unit [m]."""
        if v is None:
            return None
        if not isinstance(v, list) or len(v) not in (2, 3):
            raise self.err(f"expected [x, y] or [x, y, z] in metres, got {quote(v)}", key)
        return tuple(self.num(x, key) for x in v)

    def columns(self, v: Any, key: str) -> dict[str, str] | None:
        if v is None:
            return None
        if not isinstance(v, Mapping) or not all(isinstance(x, str) for x in v.values()):
            raise self.err("expected a table of canonical name = \"file column\"", key)
        return dict(v)

    def window(self, v: Any, key: str) -> tuple[float, float] | None:
        if v is None:
            return None
        w = self.keys(v, _WINDOW_KEYS, key)
        t0 = self.num(self.need(w, "t_start_s", key), f"{key}.t_start_s")
        t1 = self.num(self.need(w, "t_end_s", key), f"{key}.t_end_s")
        if not t1 > t0:
            raise self.err("window t_end_s must be after t_start_s", f"{key}.t_end_s")
        return (t0, t1)

    def floor(self, v: Any, key: str) -> float | None:
        if v is None:
            return None
        f = self.num(v, key)
        if not f > 0:
            raise self.err(f"min_error_m must be positive, got {f}", key)
        return f

    def ids(self, v: Any, key: str) -> tuple[str, ...] | None:
        """An ids list (``ids = ["27196", "27197"]``; one id alone is accepted)."""
        if v is None:
            return None
        if isinstance(v, str | int) and not isinstance(v, bool):
            v = [v]
        if not isinstance(v, list) or not v or not all(
                isinstance(i, str | int) and not isinstance(i, bool) for i in v):
            raise self.err(f"expected a non-empty list of ids, got {quote(v)}", key)
        return tuple(str(i) for i in v)

    def match(self, v: Any, key: str) -> Mapping[str, str | tuple[str, ...]] | None:
        """Source id -> reference id (``match = { tag0 = "body0" }``), or a list of
        reference ids joined in time order (a camera track that restarted:
        ``match = { "0x6733" = ["27966", "27984"] }``)."""
        if v is None:
            return None
        if not isinstance(v, Mapping) or not v:
            raise self.err("expected a table of source id = reference id", key)
        out: dict[str, str | tuple[str, ...]] = {}
        for k, x in v.items():
            if isinstance(x, list):
                if not x or not all(isinstance(i, str | int) and not isinstance(i, bool)
                                    for i in x):
                    raise self.err(f"expected a non-empty list of reference ids for "
                                   f"{quote(k)}", f"{key}.{k}")
                out[str(k)] = str(x[0]) if len(x) == 1 else tuple(str(i) for i in x)
            else:
                out[str(k)] = str(x)
        return out

    def flag(self, v: Any, key: str) -> bool:
        """A true/false value."""
        if not isinstance(v, bool):
            raise self.err(f"expected true or false, got {quote(v)}", key)
        return v

    def table_options(self, v: Mapping[str, Any], key: str) -> TableOptions:
        """The CSV dialect / date-time / duplicates options of a table, checked here so a
        bad one names the manifest key."""
        try:
            return TableOptions.from_options(dict(v))
        except InputError as exc:
            raise self.err(exc.detail, f"{key}.{exc.field}") from None

    def bracket(self, v: Any, key: str) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            raise self.err("expected [low, high] in seconds", key)
        lo, hi = self.num(v[0], key), self.num(v[1], key)
        if not hi > lo:
            raise self.err(f"expected low < high, got [{lo:g}, {hi:g}]", key)
        return lo, hi

    def choice(self, v: Any, allowed: tuple[str, ...], key: str) -> str:
        if v not in allowed:
            raise self.err(f"expected one of {', '.join(map(repr, allowed))}, got {quote(v)}",
                           key)
        return str(v)

    def small_values(self, t: Mapping[str, Any], key: str) -> SmallValues:
        """The small-values policy of a configuration table (``min_error_m``, ``zeros``,
        ``resolution_m``)."""
        res = t.get("resolution_m")
        res_m = None if res is None else self.positive(res, f"{key}.resolution_m")
        zeros = self.choice(t.get("zeros", "floor"), ZEROS_RULES, f"{key}.zeros")
        floor = self.floor(t.get("min_error_m"), f"{key}.min_error_m")
        if zeros == "censor" and res_m is None:
            raise self.err("zeros = \"censor\" needs resolution_m (values below half of it "
                           "are censored)", f"{key}.zeros")
        if zeros == "censor" and floor is not None:
            raise self.err("choose one: min_error_m (a floor) or zeros = \"censor\"",
                           f"{key}.zeros")
        return SmallValues.of(min_error_m=floor, zeros=zeros, resolution_m=res_m)

    def parse(self, how: ManifestKey, name: str, v: Any, key: str) -> Any:
        """A configuration key's value, checked as its field declares (:mod:`rtls_eval.config`)."""
        parse = how.parse
        if parse == "str":
            return self.str_(v, key)
        if parse == "label" or parse == "id":
            return str(v)
        if parse == "choice":
            return self.choice(v, tuple(how.schema["enum"]), key)
        if parse == "positive":
            g = self.num(v, key)
            if not g > 0 or not math.isfinite(g):
                raise self.err(f"{name} must be positive, got {g:g}", key)
            return g
        if parse == "source":
            sname = self.str_(v, key)
            if sname not in self.sources:
                raise self.err(f"unknown source {quote(sname)}; defined: "
                               f"{', '.join(self.sources)}", key)
            return sname
        if parse == "configuration":
            other = self.str_(v, key)
            if other not in self.configurations:
                raise self.err(f"unknown configuration {quote(other)}; static/mobile "
                               f"configurations: {', '.join(self.configurations)}", key)
            return other
        if parse == "time_unit":
            return self.unit(v, TIME_UNITS, key)
        if parse == "gates":
            values = v if isinstance(v, list) else [v]
            if not values:
                raise self.err("gate_m lists no gate", key)
            gates = tuple(self.num(g, key) for g in values)
            bad = [g for g in gates if not g > 0]
            if bad:
                raise self.err(f"{name} must be positive, got {bad[0]:g}", key)
            if len(set(gates)) != len(gates):
                raise self.err(f"gate_m lists a gate twice: {list(gates)}", key)
            return gates
        if parse == "route":
            return _route(self, v, key)
        if parse == "reference":
            return _reference(self, v, key)
        method = {"window": self.window, "ids": self.ids, "flag": self.flag,
                  "match": self.match, "file": self.file}[parse]
        return method(v, key)

    def positive(self, v: Any, key: str) -> float:
        g = self.num(v, key)
        if not g > 0 or not math.isfinite(g):
            raise self.err(f"expected a positive number, got {g}", key)
        return g

    def gap(self, v: Any, key: str) -> float:
        g = self.num(v, key)
        if not g > 0:
            raise self.err(f"max_gap_s must be positive, got {g}", key)
        return g


def load_campaign(path: str | Path, *, layout: bool = False) -> Campaign:
    """Parse and check a campaign manifest.

    Parameters
    ----------
    path
        TOML manifest.
    layout
        Read the manifest as the layout of a campaign still to be recorded or simulated
        (:func:`rtls_eval.simulate.simulate_campaign`): the sources' data files need not
        exist yet; every other file (GT points, windows, routes, references) must.

    Returns
    -------
    Campaign
        With absolute paths; every referenced file exists (``layout``: but the sources').

    Raises
    ------
    InputError
        Unreadable TOML, unknown or missing keys, missing files, unknown units or formats,
        duplicate configuration names, references to unknown sources or configurations.
    """
    p = Path(path).resolve()
    if not p.is_file():
        raise InputError("campaign manifest not found", path=p)
    try:
        with reading(p), p.open("rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", path=p) from None
    return parse_campaign(doc, p, layout=layout)


def parse_campaign(doc: Mapping[str, Any], path: Path, *, layout: bool = False) -> Campaign:
    """Check a manifest already parsed into ``doc``; paths are relative to ``path``'s folder
    (``layout``: see :func:`load_campaign`)."""
    c = _Ctx(path)
    c.layout = layout
    c.keys(doc, _TOP_KEYS, "manifest")
    camp = c.keys(doc.get("campaign", {}), _CAMPAIGN_KEYS, "campaign")
    name = c.str_(camp.get("name", path.stem), "campaign.name")
    extent = camp.get("site_extent_m")
    gt = c.keys(doc.get("ground_truth", {}), _GT_KEYS, "ground_truth")
    points_path = (c.file(c.need(gt, "points", "ground_truth"), "ground_truth.points")
                   if "ground_truth" in doc else None)
    gt_lu = c.unit(gt.get("length_unit", "m"), LENGTH_UNITS, "ground_truth.length_unit")

    sources: dict[str, SourceSpec] = {}
    raw_sources = doc.get("sources", {})
    if not isinstance(raw_sources, Mapping) or not raw_sources:
        raise c.err("no [sources.<name>] table", "sources")
    for sname, s in raw_sources.items():
        key = f"sources.{sname}"
        fmt = c.str_(c.need(c.keys(s, _SOURCE_KEYS | _all_reader_options(), key), "format", key),
                     f"{key}.format")
        spec = get_reader(fmt, path=str(path), key=f"{key}.format")
        c.keys(s, _SOURCE_KEYS | spec.options, key)
        opts: dict[str, Any] = {k: v for k, v in s.items()
                                if k in spec.options or k in ("columns",)}
        c.table_options({k: v for k, v in opts.items() if k in TABLE_OPTIONS}, key)
        if "anchors" in opts:  # a file beside the manifest (range logs)
            opts["anchors"] = str(c.file(opts["anchors"], f"{key}.anchors"))
        if "window_s" in opts:
            opts["window_s"] = c.positive(opts["window_s"], f"{key}.window_s")
        # ``cameras``: a calibration file (a string) or, for readers that filter cameras,
        # a list of camera names; ``calibration`` names the file unambiguously.
        cal_key, cal = ("calibration", s["calibration"]) if "calibration" in s else ("", None)
        cams = s.get("cameras")
        if isinstance(cams, str):
            if cal is not None:
                raise c.err("give the calibration once: 'calibration' or 'cameras'",
                            f"{key}.cameras")
            cal_key, cal = "cameras", cams
            opts.pop("cameras", None)
        elif cams is not None and "cameras" not in spec.options:
            raise c.err(f"format {quote(fmt)} does not filter cameras: 'cameras' must name a "
                        "calibration file", f"{key}.cameras")
        for k in ("tags", "cameras", "topics"):
            if k in opts:
                v = opts[k]
                if isinstance(v, str | int):
                    v = [v]
                if not isinstance(v, list) or not all(isinstance(i, str | int) for i in v):
                    raise c.err("expected a list of names", f"{key}.{k}")
                opts[k] = [str(i) for i in v]
        for k in ("strict",):
            if k in opts and not isinstance(opts[k], bool):
                raise c.err("expected true or false", f"{key}.{k}")
        if "container" in opts:
            opts["container"] = c.str_(opts["container"], f"{key}.container")
        if "columns" in opts:
            opts["columns"] = c.columns(opts["columns"], f"{key}.columns")
        for k, allowed in (("time_unit", TIME_UNITS), ("length_unit", LENGTH_UNITS)):
            if k in s:
                opts[k] = c.unit(s[k], allowed, f"{key}.{k}")
        if "origin_m" in s:  # applied by io.read_positions to every reader's output
            opts["origin_m"] = c.origin(s["origin_m"], f"{key}.origin_m")
        ids = c.ids(s.get("ids"), f"{key}.ids")
        paths = _source_paths(c, c.need(s, "path", key), f"{key}.path", fmt)
        sources[sname] = SourceSpec(
            name=sname,
            system=c.str_(c.need(s, "system", key), f"{key}.system"),
            format=fmt,
            path=paths[0],
            paths=paths,
            options=opts,
            offset_s=(0.0 if s.get("offset_s") == "estimate"
                      else c.num(s.get("offset_s", 0.0), f"{key}.offset_s")),
            estimate_offset=s.get("offset_s") == "estimate",
            offset_bracket_s=c.bracket(s.get("offset_bracket_s", [-2.0, 2.0]),
                                       f"{key}.offset_bracket_s"),
            offset_measure=c.choice(s.get("offset_measure", "rms"), ("rms", "median"),
                                    f"{key}.offset_measure"),
            offset_against=(None if s.get("offset_against") is None
                            else c.str_(s["offset_against"], f"{key}.offset_against")),
            ids=ids,
            cameras=c.file(cal, f"{key}.{cal_key}") if cal is not None else None,
            fusion_gate_m=c.positive(s.get("fusion_gate_m", FUSION_GATE_M),
                                     f"{key}.fusion_gate_m"),
            update_rate_hz=(None if s.get("update_rate_hz") is None
                            else c.positive(s["update_rate_hz"], f"{key}.update_rate_hz")),
        )

    def items(kind: str) -> list[Mapping[str, Any]]:
        v = doc.get(kind, [])
        if isinstance(v, Mapping):
            v = [v]
        if not isinstance(v, list):
            raise c.err(f"expected [[{kind}]] tables", kind)
        return v

    c.sources = sources
    built: dict[str, list[Any]] = {}
    for kind, cls in CONFIGURATION_TYPES.items():
        if issubclass(cls, DeltaConfiguration):  # a and b name static/mobile configurations
            names_so_far = [x.name for k in ("static", "mobile") for x in built[k]]
            _unique(c, names_so_far)
            c.configurations = tuple(names_so_far)
        built[kind] = [_configuration(c, cls, t, f"{kind}[{i}]")
                       for i, t in enumerate(items(kind))]
    static = built["static"]
    mobile = built["mobile"]
    detection = built["detection"]
    delta = built["delta"]
    seen = _unique(c, [*names_so_far, *(d.name for d in detection), *(d.name for d in delta)])
    if not seen:
        raise c.err("no configuration: add [[static]], [[mobile]], [[detection]] or "
                    "[[delta]] tables",
                    "manifest")
    if points_path is None:
        needs = ([f"[[static]] {quote(st.name)}" for st in static]
                 + [f"[[mobile]] {quote(mo.name)} (a route)" for mo in mobile
                    if mo.route is not None])
        if needs:
            raise c.err(f"{needs[0]} needs the GT points: add [ground_truth] points = "
                        "\"points.csv\" (only configurations with a reference or truth of "
                        "their own can do without)", "ground_truth")
    safety = dict(c.keys(doc.get("safety", {}), _SAFETY_KEYS, "safety"))
    for k, v in safety.items():
        if c.str_(v, f"safety.{k}") not in seen:
            raise c.err(f"unknown configuration {quote(v)}", f"safety.{k}")
    return Campaign(
        name=name, path=path, points_path=points_path,
        points_columns=c.columns(gt.get("columns"), "ground_truth.columns"),
        points_length_unit=gt_lu, points_origin_m=c.origin(gt.get("origin_m"),
                                                            "ground_truth.origin_m"),
        points_options=c.table_options({k: gt[k] for k in TABLE_OPTIONS if k in gt},
                                       "ground_truth"),
        sources=sources, static=tuple(static),
        mobile=tuple(mobile), delta=tuple(delta),
        site_extent_m=None if extent is None else c.num(extent, "campaign.site_extent_m"),
        safety=safety, cameras=_cameras(c, doc.get("cameras")), raw=doc,
        detection=tuple(detection),
    )


def _configuration(c: _Ctx, cls: type[Configuration], table: Any, key: str) -> Any:
    """One configuration table, read field by field as :mod:`rtls_eval.config` declares."""
    t = c.keys(table, set(manifest_keys(cls)), key)
    values: dict[str, Any] = {}
    for f, how in manifest_fields(cls):
        if how.keys:  # a field read from several keys gets the table
            values[f.name] = getattr(c, how.parse)(t, key)
        elif f.name in t:
            values[f.name] = c.parse(how, f.name, t[f.name], f"{key}.{f.name}")
        elif how.required:
            raise c.err(f"missing required key {quote(f.name)} in [{key}]", f"{key}.{f.name}")
    values["label"] = values.get("label") or values["name"]
    if issubclass(cls, MobileConfiguration) and (
            values.get("route") is None) == (values.get("reference") is None):
        raise c.err("a mobile configuration needs exactly one of 'route' or 'reference'", key)
    return cls(**values)


def _unique(c: _Ctx, names: list[str]) -> set[str]:
    seen: set[str] = set()
    for nm in names:
        if nm in seen:
            raise c.err(f"configuration name {quote(nm)} used twice; names must be unique "
                        "(use 'label' for the table heading)", "name")
        seen.add(nm)
    return seen


def _cameras(c: _Ctx, v: Any) -> CamerasSpec | None:
    if v is None:
        return None

    t = c.keys(v, _CAMERAS_KEYS, "cameras")
    regs = t.get("regions", [])
    if not isinstance(regs, list):
        raise c.err("expected [[cameras.regions]] tables", "cameras.regions")
    try:
        regions = tuple(Region.from_table(r, key=f"cameras.regions[{i}]")
                        for i, r in enumerate(regs))
    except InputError as exc:
        raise c.err(exc.detail, exc.field or "cameras.regions") from None
    raw_declared = t.get("declared", sorted({r.camera for r in regions}))
    if not isinstance(raw_declared, list):
        raise c.err("expected a list of camera names", "cameras.declared")
    declared = tuple(str(x) for x in raw_declared)
    for r in regions:
        if declared and r.camera not in declared:
            raise c.err(f"region of camera {quote(r.camera)}, which is not declared "
                        f"({', '.join(declared)})", "cameras.regions")
    th = dict(c.keys(t.get("thresholds", {}), _THRESHOLD_KEYS, "cameras.thresholds"))
    try:
        Thresholds(**th)
    except (InputError, TypeError) as exc:
        raise c.err(str(exc), "cameras.thresholds") from None
    frame_s = c.gap(t.get("frame_s", CV_FRAME_PERIOD_S), "cameras.frame_s")
    return CamerasSpec(declared=declared, regions=regions, thresholds=th, frame_s=frame_s)


def _source_paths(c: _Ctx, v: Any, key: str, fmt: str) -> tuple[Path, ...]:
    """The file(s) of a source: one file, the matches of a glob, or a store folder (a
    layout's: the path, whether or not it exists)."""
    raw = c.str_(v, key)
    if c.layout:
        return ((c.base / raw).resolve(),)
    if fmt == "store":
        p = (c.base / raw).resolve()
        if not p.is_dir():
            raise c.err(f"store source folder not found: {p} (run rtls-eval ingest)", key)
        return (p,)
    if fmt == "rosbag":  # a ROS 2 bag is a folder
        return (c.file_or_dir(raw, key),)
    if any(ch in raw for ch in "*?["):
        pattern = raw if Path(raw).is_absolute() else str(c.base / raw)
        matches = sorted(Path(p).resolve() for p in glob.glob(pattern, recursive=True)
                         if Path(p).is_file())
        if not matches:
            raise c.err(f"no file matches {quote(raw)} (relative to {c.base})", key)
        return tuple(matches)
    return (c.file(raw, key),)


def _all_reader_options() -> set[str]:
    out: set[str] = set()
    for spec in READERS.values():
        out |= spec.options
    return out


def _route(c: _Ctx, v: Any, key: str) -> RouteSpec:
    if isinstance(v, str):
        return RouteSpec(path=c.file(v, key), points=None, t_start_s=None, t_end_s=None)
    t = c.keys(v, _ROUTE_KEYS, key)
    path = c.file(t["path"], f"{key}.path") if "path" in t else None
    pts = t.get("points")
    if (path is None) == (pts is None):
        raise c.err("a route table needs exactly one of 'path' or 'points'", key)
    if pts is not None and (not isinstance(pts, list) or len(pts) < 2):
        raise c.err("route points must be a list of at least two point names", f"{key}.points")
    t0 = c.num(t["t_start_s"], f"{key}.t_start_s") if "t_start_s" in t else None
    t1 = c.num(t["t_end_s"], f"{key}.t_end_s") if "t_end_s" in t else None
    if pts is not None and (t0 is None or t1 is None):
        raise c.err("a route given by points needs t_start_s and t_end_s", key)
    return RouteSpec(path=path, points=None if pts is None else tuple(map(str, pts)),
                     t_start_s=t0, t_end_s=t1,
                     time_unit=c.unit(t.get("time_unit", "s"), TIME_UNITS, f"{key}.time_unit"))


def _reference(c: _Ctx, v: Any, key: str) -> ReferenceSpec:
    if isinstance(v, str):
        return ReferenceSpec(path=c.file(v, key), columns=None)
    t = c.keys(v, _REFERENCE_KEYS | _BAG_KEYS, key)
    fmt = t.get("format", "csv")
    if fmt not in REFERENCE_FORMATS:
        raise c.err(f"unknown reference format {quote(fmt)}; allowed: "
                    f"{', '.join(REFERENCE_FORMATS)}", f"{key}.format")
    bag = {k: c.str_(t[k], f"{key}.{k}") for k in sorted(_BAG_KEYS) if k in t}
    if fmt == "rosbag" and "topic" not in bag:
        raise c.err("a rosbag reference needs 'topic'", f"{key}.topic")
    if fmt != "rosbag" and bag:
        raise c.err(f"{', '.join(bag)} apply to format = \"rosbag\"", key)
    return ReferenceSpec(
        path=(c.file_or_dir if fmt == "rosbag" else c.file)(c.need(t, "path", key),
                                                              f"{key}.path"),
        bag=bag,
        columns=c.columns(t.get("columns"), f"{key}.columns"),
        time_unit=c.unit(t.get("time_unit", "s"), TIME_UNITS, f"{key}.time_unit"),
        length_unit=c.unit(t.get("length_unit", "m"), LENGTH_UNITS, f"{key}.length_unit"),
        offset_s=c.num(t.get("offset_s", 0.0), f"{key}.offset_s"),
        origin_m=c.origin(t.get("origin_m"), f"{key}.origin_m"),
        lever_arm_m=c.lever_arms(t.get("lever_arm_m"), f"{key}.lever_arm_m"),
        format=fmt,
        options=c.table_options({k: t[k] for k in TABLE_OPTIONS if k in t}, key),
    )


#: Formats of a reference trajectory file.
REFERENCE_FORMATS: tuple[str, ...] = ("csv", "parquet", "tum", "kitti", "euroc", "motchallenge",
                                      "rosbag")


def manifest_schema() -> dict[str, Any]:
    """JSON Schema of a campaign manifest (TOML, as parsed), built from the keys this
    loader accepts, so the two cannot drift. The loader checks more than the schema can
    (files exist, names are known, units): the schema is for editors and CI."""
    formats = sorted(READERS)
    def unit_schema(names: Mapping[str, float]) -> dict[str, Any]:
        return {"oneOf": [{"enum": sorted(names)},
                          {"type": "number", "exclusiveMinimum": 0}]}

    units = {"time_unit": unit_schema(TIME_UNITS), "length_unit": unit_schema(LENGTH_UNITS),
             "origin_m": {"type": "array", "items": {"type": "number"}, "minItems": 2,
                          "maxItems": 3}}

    def obj(keys: set[str] | frozenset[str], required: tuple[str, ...] = (),
            props: Mapping[str, Any] | None = None) -> dict[str, Any]:
        p = {k: (props or {}).get(k, {}) for k in sorted(keys)}
        for k, v in units.items():
            if k in p and not p[k]:
                p[k] = v
        return {"type": "object", "properties": p, "required": list(required),
                "additionalProperties": False}

    source = {"type": "object", "required": ["system", "format", "path"],
              "properties": {"system": {"type": "string"}, "format": {"enum": formats},
                             "path": {"type": "string"},
                             "offset_s": {"oneOf": [{"type": "number"},
                                                    {"const": "estimate"}]},
                             "ids": {"type": "array", "items": {"type": "string"}},
                             **units},
              "propertyNames": {"enum": sorted(_SOURCE_KEYS | _all_reader_options())}}
    route = {"oneOf": [{"type": "string"}, obj(_ROUTE_KEYS)]}
    reference = {"oneOf": [{"type": "string"}, obj(_REFERENCE_KEYS | _BAG_KEYS, ("path",))]}

    def configuration(cls: type[Configuration]) -> dict[str, Any]:
        """A configuration table's schema, from its fields (:mod:`rtls_eval.config`)."""
        props = key_schemas(cls)
        for k in ("route", "reference", "truth"):
            if k in props:
                props[k] = route if k == "route" else reference
        if "time_unit" in props:
            props["time_unit"] = {**units["time_unit"], **props["time_unit"]}
        return {"type": "array", "items": obj(manifest_keys(cls), required_keys(cls), props)}

    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://rtls-eval.example/schemas/campaign-1.json",
        "title": "rtls-eval campaign manifest (campaign.toml)",
        "type": "object",
        "required": ["sources"],
        "additionalProperties": False,
        "properties": {
            "campaign": obj(_CAMPAIGN_KEYS, (), {"name": {"type": "string"},
                                                 "site_extent_m": {"type": "number"}}),
            "ground_truth": obj(_GT_KEYS, ("points",), {"points": {"type": "string"}}),
            "sources": {"type": "object", "minProperties": 1,
                        "additionalProperties": source},
            **{kind: configuration(cls) for kind, cls in CONFIGURATION_TYPES.items()},
            "safety": obj(_SAFETY_KEYS, (), {k: {"type": "string"} for k in _SAFETY_KEYS}),
            "cameras": obj(_CAMERAS_KEYS, (), {
                "declared": {"type": "array", "items": {"type": "string"}},
                "regions": {"type": "array", "items": {"type": "object"}},
                "thresholds": obj(_THRESHOLD_KEYS), "frame_s": {"type": "number"}}),
        },
    }
