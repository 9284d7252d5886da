"""Regression of results against reference tables (the papers', or a frozen run).

A reference file (``rtls-eval/reference/1``, JSON) lists cells: a published or frozen value
with its provenance (paper, table, row, column, unit, printed precision), where to find the
measured value in a results document (``path``) and how close it must be (``tolerance``):

- ``{"abs": a}``: ``|measured - reference| <= a``;
- ``{"rel": r}``: ``|measured - reference| <= r * |reference|``;
- ``{"printed": p}``: within the printed precision, ``|measured - reference| <= p``;
- ``{"sign": true}``: same sign (for the papers' comparative claims).

Cells without a path are provenance only (the paper's raw data are not public): they are
listed, not compared. A cell marked ``known_inconsistency`` is expected to differ (the paper
contradicts itself there); it is reported, and it does not fail the regression.

The papers' references are regressed against :func:`reproduce`, which recomputes every cell
that can be derived from other published numbers (Table 5's model percentiles from Table 4,
Table 6 from Tables 3 and 5, Table 2 from the derived site layout, the LGV paper's
comparisons from the simulation).
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from scipy import special

from rtls_eval._version import __version__
from rtls_eval.data import reference_path
from rtls_eval.engine import evaluate
from rtls_eval.exceptions import InputError, quote
from rtls_eval.fileio import read_bytes
from rtls_eval.lgv.evaluate import default_positions, evaluate_rounds
from rtls_eval.lgv.simulate import simulate_rounds
from rtls_eval.output.writers import results_document
from rtls_eval.results import RESULTS_SCHEMA
from rtls_eval.safety import safety_margins
from rtls_eval.schema import Progress, no_progress
from rtls_eval.site import derive_layout

SCHEMA = "rtls-eval/reference/1"


def load_reference(path: str | Path) -> dict[str, Any]:
    """Read and check a reference: a file, or a bundled name (``ieee-access-2024``,
    ``lgv-aisy-2020``, ``sample-campaign``; see :data:`rtls_eval.data.BUNDLED_REFERENCES`)."""
    p = Path(path)
    if not p.is_file():
        if p.parent != Path(".") or p.suffix not in ("", ".json"):
            raise InputError("reference file not found", path=p)
        p = reference_path(p.name)
    try:
        doc = orjson.loads(read_bytes(p))
    except orjson.JSONDecodeError as exc:
        raise InputError(f"not JSON: {exc}", path=p) from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA or "cells" not in doc:
        raise InputError(f"not a reference file (schema {quote(SCHEMA)} with cells)", path=p)
    if not doc["cells"]:
        raise InputError("the reference has no cells: nothing would be checked", path=p,
                         field="cells")
    for i, c in enumerate(doc["cells"]):
        if not isinstance(c, dict) or "id" not in c or "value" not in c:
            raise InputError(f"cell {i} lacks id or value", path=p, field=f"cells[{i}]")
        v = c["value"]
        if v is None or not isinstance(v, int | float | str | bool):
            raise InputError(f"cell {quote(c['id'])}: the reference value {quote(v)} is neither a "
                             "number nor a text", path=p, field=f"cells[{i}].value")
        tol = c.get("tolerance")
        if c.get("path") is not None and (not isinstance(tol, dict) or not set(tol) & {
                "abs", "rel", "printed", "sign"}):
            raise InputError(f"cell {quote(c['id'])} has a path but no tolerance (abs, rel, "
                             "printed or sign)", path=p, field=f"cells[{i}].tolerance")
    return doc


def resolve(doc: Any, path: Sequence[Any]) -> Any:
    """Follow ``path`` in a results document; a dict element selects the list item whose
    fields match it (``{"name": "UWB (human)"}``). Raises KeyError when absent."""
    cur = doc
    for step in path:
        if isinstance(step, Mapping):
            if not isinstance(cur, list):
                raise KeyError(str(step))
            for item in cur:
                if all(item.get(k) == v for k, v in step.items()):
                    cur = item
                    break
            else:
                raise KeyError(str(step))
        elif isinstance(cur, Mapping):
            cur = cur[step]
        elif isinstance(cur, list) and isinstance(step, int):
            cur = cur[step]
        else:
            raise KeyError(str(step))
    return cur


def parse_tolerance(text: str) -> dict[str, float]:
    """``"rel=1e-6"``, ``"abs=0.005"`` or ``"printed=1"`` -> tolerance dict."""
    try:
        kind, value = text.split("=", 1)
        kind = kind.strip()
        if kind not in ("abs", "rel", "printed"):
            raise ValueError
        return {kind: float(value)}
    except ValueError:
        raise InputError(f"tolerance {quote(text)}: expected abs=X, rel=X or printed=X",
                         field="--tolerance") from None


def within(measured: float, ref: float, tol: Mapping[str, Any]) -> bool:
    """Does ``measured`` match ``ref`` under ``tol``?"""
    if not (isinstance(measured, int | float) and math.isfinite(measured)):
        return False
    if tol.get("sign"):
        return bool(np.sign(measured) == np.sign(ref))
    diff = abs(measured - ref)
    lim = 0.0
    if "abs" in tol:
        lim = max(lim, float(tol["abs"]))
    if "printed" in tol:
        lim = max(lim, float(tol["printed"]))
    if "rel" in tol:
        lim = max(lim, float(tol["rel"]) * abs(ref))
    return diff <= lim + 1e-12 * max(abs(ref), 1.0)


def describe(tol: Mapping[str, Any] | None) -> str:
    """Short text of a tolerance."""
    if not tol:
        return ""
    if tol.get("sign"):
        return "same sign"
    return ", ".join(f"{k} {v:g}" for k, v in tol.items())


@dataclass(frozen=True)
class CellResult:
    """One compared (or listed) cell."""

    id: str
    reference: Any
    measured: Any
    status: str  # pass, FAIL, missing, known, not compared
    tolerance: str
    unit: str = ""
    note: str = ""

    @property
    def difference(self) -> float | None:
        """Measured - reference, for numbers; None otherwise."""
        if isinstance(self.measured, int | float) and isinstance(self.reference, int | float):
            return float(self.measured) - float(self.reference)
        return None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready cell (``rtls-eval regress --json``)."""
        return {"id": self.id, "status": self.status, "reference": self.reference,
                "measured": self.measured, "difference": self.difference,
                "tolerance": self.tolerance, "unit": self.unit, "note": self.note}


@dataclass(frozen=True)
class RegressionReport:
    """The outcome of :func:`regress`."""

    title: str
    cells: tuple[CellResult, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (``rtls-eval regress --json``)."""
        return {"schema": "rtls-eval/regression/1", "title": self.title,
                "passed": self.passed, "counts": self.counts(),
                "cells": [c.to_dict() for c in self.cells]}

    def junit_xml(self, name: str = "rtls-eval regress") -> bytes:
        """JUnit XML, one testcase per cell: FAIL and missing are failures, cells that are
        not compared are skipped, known inconsistencies pass with their note."""
        suite = ET.Element("testsuite", name=name, tests=str(len(self.cells)),
                           failures=str(len(self.failed)),
                           skipped=str(sum(c.status == "not compared" for c in self.cells)))
        for c in self.cells:
            case = ET.SubElement(suite, "testcase", classname=self.title or name, name=c.id)
            detail = (f"reference {quote(c.reference)} {c.unit}, measured {quote(c.measured)}, "
                      f"tolerance {c.tolerance}" + (f"; {c.note}" if c.note else ""))
            if c.status in ("FAIL", "missing"):
                ET.SubElement(case, "failure", message=c.status, type=c.status).text = detail
            elif c.status == "not compared":
                ET.SubElement(case, "skipped", message=c.note or "not compared")
            elif c.note:
                ET.SubElement(case, "system-out").text = detail
        root = ET.Element("testsuites", name=name)
        root.append(suite)
        return ET.tostring(root, encoding="utf-8", xml_declaration=True)

    @property
    def failed(self) -> tuple[CellResult, ...]:
        return tuple(c for c in self.cells if c.status in ("FAIL", "missing"))

    @property
    def passed(self) -> bool:
        return not self.failed

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.cells:
            out[c.status] = out.get(c.status, 0) + 1
        return out


def regress(
    results: Mapping[str, Any], reference: Mapping[str, Any],
    *, tolerance: Mapping[str, Any] | None = None,
) -> RegressionReport:
    """Compare a results document with a reference.

    Parameters
    ----------
    results
        results.json (or a :func:`reproduce` document).
    reference
        A loaded reference file.
    tolerance
        Overrides every cell's tolerance except ``sign`` (e.g. ``{"rel": 1e-3}``).
    """
    out = []
    for c in reference["cells"]:
        path = c.get("path")
        unit = str(c.get("unit", ""))
        if path is None:
            out.append(CellResult(c["id"], c["value"], None, "not compared", "", unit,
                                  str(c.get("note", ""))))
            continue
        tol = dict(c["tolerance"])
        if tolerance and not tol.get("sign"):
            tol = dict(tolerance)
        try:
            m = resolve(results, path)
        except (KeyError, IndexError, TypeError):
            out.append(CellResult(c["id"], c["value"], None, "missing", describe(tol), unit,
                                  f"no value at {path}"))
            continue
        ref = c["value"]
        number = isinstance(m, int | float) and not isinstance(m, bool)
        if number and isinstance(ref, int | float) and not isinstance(ref, bool):
            ok = within(m, ref, tol)
        else:  # text, flags: equal or not
            ok = m == ref
        known = c.get("known_inconsistency")
        status = "pass" if ok else ("known" if known else "FAIL")
        out.append(CellResult(c["id"], c["value"], m, status, describe(tol), unit,
                              str(known or "")))
    return RegressionReport(str(reference.get("title", "")), tuple(out))


def write_reference(
    results: Mapping[str, Any], *, tolerance: Mapping[str, float] | None = None,
    title: str | None = None,
) -> dict[str, Any]:
    """Freeze a results document as a reference (every statistic, model and margin).

    Default tolerance ``rel 1e-6`` (deterministic pipelines, with room for floating-point
    differences between machines).
    """
    tol = dict(tolerance or {"rel": 1e-6, "abs": 1e-12})
    cells: list[dict[str, Any]] = []

    def add(cid: str, path: list[Any], value: Any, unit: str) -> None:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return
        if isinstance(value, float) and not math.isfinite(value):
            return
        t = {"abs": 0} if isinstance(value, int) and not isinstance(value, bool) else tol
        cells.append({"id": cid, "value": value, "unit": unit, "path": path, "tolerance": t})

    for cfg in results.get("configurations", []):
        sel = {"name": cfg["name"]}
        base = ["configurations", sel]
        add(f"{cfg['name']}/n", [*base, "n"], cfg.get("n"), "samples")
        for k, v in cfg.get("stats_m", {}).items():
            add(f"{cfg['name']}/stats/{k}", [*base, "stats_m", k], v, "m")
        g = cfg.get("gamma") or {}
        for k in ("shape", "scale_m", "loglik", "gof_mse", "ks", "skewness_sample"):
            if k in g:
                add(f"{cfg['name']}/gamma/{k}", [*base, "gamma", k], g[k],
                    "m" if k.endswith("_m") else "1")
        for lv, pv in (cfg.get("percentiles") or {}).items():
            for k in ("experimental_m", "estimated_m"):
                add(f"{cfg['name']}/p{lv}/{k}", [*base, "percentiles", lv, k], pv[k], "m")
    sm = results.get("safety_margins") or {}
    for kind in ("nominal", "hazard"):
        for sc, levels in (sm.get(kind) or {}).items():
            for lv, v in levels.items():
                add(f"safety/{kind}/{sc}/{lv}", ["safety_margins", kind, sc, lv], v, "m")
    return {"schema": SCHEMA,
            "title": title or f"frozen run of {results.get('campaign', 'a campaign')}",
            "source": {"campaign": results.get("campaign"),
                       "rtls_eval_version": results.get("rtls_eval_version", __version__)},
            "results_kind": "results", "cells": cells}


# ---------------------------------------------------------------------------------------
# Reproduction of the papers' derivable numbers


def load_results(path: str | Path, *, progress: Progress = no_progress) -> dict[str, Any]:
    """The results document to regress: a results.json or reproduction.json, or a campaign
    manifest (``.toml``), evaluated first with the default settings.

    Raises
    ------
    InputError
        A missing file, or one that is not JSON.
    """
    p = Path(path)
    if p.suffix == ".toml":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return results_document(evaluate(p, progress=progress))
    if not p.is_file():
        raise InputError("results file not found", path=p)
    try:
        doc: dict[str, Any] = orjson.loads(read_bytes(p))
    except orjson.JSONDecodeError as exc:
        raise InputError(f"not JSON: {exc}", path=p) from None
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema not in REGRESSABLE or (schema == RESULTS_SCHEMA
                                     and not isinstance(doc.get("configurations"), list)):
        what = (f"a {KNOWN_DOCUMENTS[schema]} (schema {quote(schema)})"
                if schema in KNOWN_DOCUMENTS else
                f"a document of schema {quote(schema)}" if schema is not None else
                f"JSON without a schema (a {type(doc).__name__})")
        if schema == RESULTS_SCHEMA:
            what = "a results.json without configurations"
        raise InputError(f"not a results.json or reproduction.json: {what}; give the "
                         "results.json of rtls-eval fit (or a campaign manifest)", path=p)
    return doc


#: Documents regress compares with a reference.
REGRESSABLE = (RESULTS_SCHEMA, "rtls-eval/reproduction/1")
#: Other rtls-eval documents, named when given where results are expected.
KNOWN_DOCUMENTS = {"rtls-eval/models/1": "models.json", SCHEMA: "reference file",
                   "rtls-eval/regression/1": "regression report",
                   "rtls-eval/twin/1": "twin.json"}


def _cells(ref: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    return {c["id"]: c["value"] for c in ref["cells"] if c["id"].startswith(prefix)}


def reproduce(
    ieee: Mapping[str, Any] | None = None,
    *, seed: int = 0, rounds: int = 100,
) -> dict[str, Any]:
    """Recompute the papers' derivable numbers.

    - Table 2: distance, elevation and azimuth from the site layout derived from Table 2
      itself (:func:`rtls_eval.site.derive_layout`): checks its self-consistency;
    - Table 5 "Estimated": the Table 4 Gamma models' 90% / 99.9% quantiles [cm];
    - Table 5 "Deviation": printed Estimated - printed Experimental [cm];
    - Table 6: the rule of :mod:`rtls_eval.safety` on Tables 3 and 5 [m];
    - section IV-D: the association thresholds (Table 3's maximum CV-UWB differences) [m];
    - the LGV paper's comparisons, on the simulation (seed ``seed``, ``rounds`` per position).
    """
    ieee = ieee or load_reference("ieee-access-2024")
    out: dict[str, Any] = {"schema": "rtls-eval/reproduction/1", "rtls_eval_version": __version__}
    lay = derive_layout()
    cams = lay.cameras.set_index("camera")
    t2: dict[str, Any] = {}
    for _, p in lay.points.iterrows():
        row = {}
        for c in ("cam1", "cam2", "cam3"):
            dx = p["x_m"] - cams.loc[c, "x_m"]
            dy = p["y_m"] - cams.loc[c, "y_m"]
            h = cams.loc[c, "z_m"]
            r = math.hypot(dx, dy)
            row[c] = {"distance": math.hypot(r, h), "elevation": math.degrees(math.atan2(h, r)),
                      "azimuth": math.degrees(math.atan2(dy, dx)) % 360.0}
        t2[p["point"]] = row
    out["table2"] = t2
    t4 = _cells(ieee, "table4/")
    t5 = _cells(ieee, "table5/")
    cols = sorted({cid.split("/", 1)[1].rsplit("/", 1)[0] for cid in t4})
    tab5: dict[str, Any] = {}
    for lv, q in (("99.9", 0.999), ("90", 0.9)):
        est = {}
        dev = {}
        for col in cols:
            a, b = t4[f"table4/{col}/alpha"], t4[f"table4/{col}/beta"]
            est[col] = float(special.gammaincinv(a, q) * b)
            dev[col] = (t5[f"table5/{lv}/{col}/Estimated"]
                        - t5[f"table5/{lv}/{col}/Experimental"])
        tab5[lv] = {"estimated": est, "deviation": dev}
    out["table5"] = tab5
    t3 = _cells(ieee, "table3/")
    def pct(col: str) -> dict[float, float]:
        return {99.9: t5[f"table5/99.9/{col}/Experimental"],
                90.0: t5[f"table5/90/{col}/Experimental"],
                50.0: t3[f"table3/{col}/Median"]}

    sm = safety_margins(pct("static/UWB (human)"), pct("mobile/UWB"),
                        t3["table3/delta/static case/Maximum"],
                        t3["table3/delta/mobile case/Maximum"])
    out["table6"] = {kind: {sc: {f"{lv:g}": v / 100.0 for lv, v in m.items()}
                            for sc, m in getattr(sm, kind).items()}
                     for kind in ("nominal", "hazard")}
    out["section4d"] = {"static_threshold": sm.thresholds["static"] / 100.0,
                        "mobile_threshold": sm.thresholds["mobile"] / 100.0}
    ev = evaluate_rounds(simulate_rounds(default_positions(), rounds, rng=seed))
    cnt: dict[str, Any] = ev.counts
    lg: dict[str, Any] = {k: {"vpeak_minus_distance": cnt["vpeak"][k] - cnt["distance"][k],
                              "distance": cnt["distance"][k], "vpeak": cnt["vpeak"][k]}
                          for k in ("below_20cm", "below_40cm", "above_1m")}
    cmp_ = cnt["vpeak_vs_distance"]
    lg["comparison"] = {"better_minus_worse": cmp_["better"] - cmp_["worse"], **{
        k: cmp_[k] for k in ("better", "worse", "similar")}}
    for x, y in ((-3, 8), (-1, -3)):
        r = ev.at(x, y)
        lg[f"[{x}, {y}]"] = {q: {"vpeak_minus_distance": float(r[f"{q}_vpeak_m"]
                                                               - r[f"{q}_distance_m"])}
                             for q in ("d_avg", "d_max")}
    lg["settings"] = {"seed": seed, "rounds": rounds}
    out["lgv"] = lg
    return out


# ---------------------------------------------------------------------------------------
# The paper's internal consistency


@dataclass(frozen=True)
class Finding:
    """An inconsistency between two places of a paper."""

    what: str
    printed: float
    derived: float
    unit: str

    @property
    def size(self) -> float:
        return self.derived - self.printed


def paper_consistency(ieee: Mapping[str, Any] | None = None) -> list[Finding]:
    """Every inconsistency among the IEEE Access paper's own numbers, with its size.

    Checks: Table 4's alpha x beta (the MLE's mean equals the sample mean) against Table 3's
    average; Table 4's S against the model's 2/sqrt(alpha) (differences above 0.02);
    Table 5's Deviation against Estimated - Experimental; section IV-A's and IV-B's text
    against Table 3.
    """
    ieee = ieee or load_reference("ieee-access-2024")
    t3 = _cells(ieee, "table3/")
    t4 = _cells(ieee, "table4/")
    t5 = _cells(ieee, "table5/")
    txt = {c["id"]: c["value"] for c in ieee["cells"] if c["id"].startswith("section")}
    cols = sorted({cid.split("/", 1)[1].rsplit("/", 1)[0] for cid in t4})
    out: list[Finding] = []
    for col in cols:
        a, b = t4[f"table4/{col}/alpha"], t4[f"table4/{col}/beta"]
        mean = t3[f"table3/{col}/Average"]
        if abs(a * b - mean) > 1.0:  # beyond Table 3's printed precision (1 cm)
            out.append(Finding(f"Table 3 average vs Table 4 alpha*beta, {col}", mean, a * b,
                               "cm"))
        s_model = 2 / math.sqrt(a)
        s = t4[f"table4/{col}/S"]
        if abs(s - s_model) > 0.02:
            out.append(Finding(f"Table 4 S vs 2/sqrt(alpha), {col}", s, s_model, ""))
    for lv in ("99.9", "90"):
        for col in cols:
            d = t5[f"table5/{lv}/{col}/Deviation"]
            e = t5[f"table5/{lv}/{col}/Estimated"] - t5[f"table5/{lv}/{col}/Experimental"]
            if d != e:
                out.append(Finding(f"Table 5 {lv}% Deviation vs Estimated - Experimental, {col}",
                                   d, e, "cm"))
    for q, key in (("median", "Median"), ("std", "Std. Dev.")):
        v = txt[f"section4a/tripod/{q}"]
        t = t3[f"table3/static/UWB (tripod)/{key}"]
        if v != t:
            out.append(Finding(f"section IV-A text vs Table 3, UWB (tripod) {q}", v, t, "cm"))
    for q, key in (("average", "Average"), ("median", "Median"), ("maximum", "Maximum")):
        v = txt[f"section4b/selection/{q}"]
        t = t3[f"table3/static/CV/{key}"]
        if v != t:
            out.append(Finding(f"section IV-B best-camera {q} vs Table 3 CV (static)", v, t,
                               "cm"))
    return out
