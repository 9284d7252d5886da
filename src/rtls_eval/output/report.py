"""One self-contained HTML report of a campaign: tables, figures, manifest, exclusions.

The report is built from the campaign's results.json document: the one a result gives
(:func:`build_report`) or the one a finished run wrote (:func:`build_report_from_dir`),
so both show the same tables, rounded as the terminal prints them. The page is rendered
by an autoescaped jinja2 template (``rtls_eval/data/templates/report.html.j2``): every
manifest name, label and note is text. Figures are embedded as base64 PNG and the style
is inline, so the file opens anywhere, offline, and can be attached to a ticket or audit.
"""

from __future__ import annotations

import base64
import platform
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pandas as pd

from rtls_eval._version import __version__
from rtls_eval.exceptions import InputError
from rtls_eval.models.compare import comparison_table
from rtls_eval.output.results_json import campaign_document, read_document
from rtls_eval.output.tables import (
    DETECTION_DECIMALS,
    GATE_DECIMALS,
    ISO18305_DECIMALS,
    TABLE4_DECIMALS,
    detection_columns,
    detection_table,
    flat_index,
    fmt_cell,
    gate_table,
    iso18305_table,
    json_number,
    not_computable_notes,
    registration_lines,
    table3,
    table4,
    table5,
    table5_notes,
    table6,
    table6_notes,
)
from rtls_eval.results import CampaignResult

#: The page's style: tables wrap their cells and never grow wider than the page; a table
#: that still cannot fit (a very long unbroken word) scrolls inside its own box.
CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1150px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
h3 { font-size: 1.05em; margin-bottom: .2em; }
nav ul { columns: 3; font-size: .85em; padding-left: 1.2em; }
.wrap { max-width: 100%; overflow-x: auto; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .85em; max-width: 100%; }
th, td { border: 1px solid #ccc; padding: .25em .5em; text-align: right;
         white-space: nowrap; vertical-align: top; }
thead th { background: #f2f4f7; text-align: center; white-space: normal; }
tbody th { background: #fafbfc; text-align: left; font-weight: normal; }
td.text { text-align: left; }
td.long { text-align: left; white-space: normal; overflow-wrap: anywhere; min-width: 12em; }
img { max-width: 100%; border: 1px solid #eee; margin: .4em 0; }
pre { background: #f6f8fa; padding: .8em; overflow-x: auto; font-size: .8em;
      white-space: pre-wrap; overflow-wrap: anywhere; }
.warn { color: #8a5300; } .muted { color: #666; font-size: .85em; }
ul.notes { color: #555; font-size: .85em; }
figure { margin: 0 0 1.2em; } figcaption { color: #555; font-size: .85em; }
"""


@dataclass(frozen=True)
class Cell:
    """A header cell: its text and how many columns it spans."""

    text: str
    span: int = 1


@dataclass
class HtmlTable:
    """A table as the template draws it: header rows of :class:`Cell`, body rows of text
    (the first cell a row label when ``labelled``), the columns whose cells are text."""

    head: list[list[Cell]]
    body: list[list[str]]
    caption: str = ""
    labelled: bool = True
    text_columns: frozenset[int] = frozenset()
    long_columns: frozenset[int] = frozenset()  # text that wraps (notes, parameters)
    notes: list[str] = field(default_factory=list)  # † flags
    remarks: list[str] = field(default_factory=list)  # how to read it


@dataclass
class Section:
    """A section of the report (one entry of its table of contents)."""

    id: str
    title: str
    tables: list[HtmlTable] = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    figures: list[dict[str, str]] = field(default_factory=list)
    pre: str = ""


def _cm(v: Any, factor: float = 100.0) -> float:
    """A results.json length in another unit (cm by default)."""
    return factor * json_number(v)


def frame_table(df: pd.DataFrame, decimals: int | Mapping[str, int] = 0, *,
                caption: str = "", notes: Sequence[str] = ()) -> HtmlTable:
    """A table of the paper's shape (a row label per row; columns (scenario, label) or
    plain) with its numbers as the terminal prints them: ``decimals`` per row label
    (2 for a label it does not name)."""
    df = flat_index(df)
    cols = df.columns
    if isinstance(cols, pd.MultiIndex):
        top: list[Cell] = [Cell("")]
        for a, _ in cols:
            if len(top) > 1 and top[-1].text == str(a):
                top[-1] = Cell(top[-1].text, top[-1].span + 1)
            else:
                top.append(Cell(str(a)))
        head = [top, [Cell(""), *[Cell(str(b)) for _, b in cols]]]
    else:
        head = [[Cell(""), *[Cell(str(c)) for c in cols]]]
    body = []
    for idx, row in zip(df.index, df.to_numpy(), strict=True):
        d = decimals if isinstance(decimals, int) else decimals.get(str(idx), 2)
        body.append([str(idx), *[fmt_cell(v, d) for v in row]])
    return HtmlTable(head, body, caption=caption, notes=list(notes))


def records_table(header: Sequence[str], rows: Sequence[Sequence[Any]], *,
                  decimals: Mapping[str, int] | int = 2, caption: str = "",
                  text_columns: Sequence[int] = (), long_columns: Sequence[int] = (),
                  notes: Sequence[str] = (),
                  remarks: Sequence[str] = ()) -> HtmlTable:
    """A table of records (no row labels): ``decimals`` by column name."""
    body = []
    for r in rows:
        body.append([fmt_cell(v, decimals if isinstance(decimals, int)
                              else decimals.get(h, 2)) for h, v in zip(header, r, strict=True)])
    return HtmlTable([[Cell(h) for h in header]], body, caption=caption, labelled=False,
                     text_columns=frozenset(text_columns),
                     long_columns=frozenset(long_columns), notes=list(notes),
                     remarks=list(remarks))


def _comparison(doc: Mapping[str, Any]) -> Section | None:
    """Each configuration's model comparison (criterion, Δ, the parameters in cm)."""
    s = Section("models", "Model comparison")
    decimals = {"rank": 0, "k": 0, "n_eff": 0, "loglik": 1, "aic": 1, "bic": 1,
                "delta_aic": 1, "aic_eff": 2, "delta_aic_eff": 2, "gof_mse": -1, "ks": 4}
    for c in doc["configurations"]:
        mc = c.get("model_comparison")
        if not mc:
            continue
        t = comparison_table(mc["ranking"], unit_scale=100.0)
        keep = [k for k in ("rank", "family", "k", "loglik", "delta_aic", "n_eff",
                            "delta_aic_eff", "gof_mse", "ks", "params") if k in t.columns]
        left = [f"{f} left out: {why}" for f, why in mc.get("left_out", {}).items()]
        s.tables.append(records_table(
            keep, t[keep].itertuples(index=False), decimals=decimals,
            caption=c["label"] if c["label"] == c["name"] else f"{c['label']} ({c['name']})",
            text_columns=[keep.index("family")], long_columns=[keep.index("params")],
            remarks=[f"ranked by {mc.get('criterion', 'AIC')}; {mc['n_used']} of {c['n']} "
                     "values; lengths in cm", *left]))
    return s if s.tables else None


def _detection(doc: Mapping[str, Any]) -> Section | None:
    """CLEAR-MOD and the tracking metrics (a column per configuration and pool), a table
    per gate list, and what is not computable, with why."""
    cols = detection_columns(doc)
    if not cols:
        return None
    s = Section("detection", "Detection and tracking")
    s.tables.append(frame_table(detection_table(cols), DETECTION_DECIMALS))
    for label, block in cols:
        g = gate_table(block)
        if g is not None:
            s.tables.append(records_table(list(g.columns), g.itertuples(index=False),
                                          decimals=GATE_DECIMALS, caption=f"{label} at each gate"))
        s.notes += not_computable_notes(label, block)
    return s


def _iso(doc: Mapping[str, Any]) -> Section | None:
    """The ISO/IEC 18305 metric set, with why a block is missing."""
    t = iso18305_table(doc)
    if t is None:
        return None
    missing = [f"{c['name']}: {block}: {why}" for c in doc["configurations"]
               for block, why in (c.get("iso18305") or {}).get("missing", {}).items()]
    table = frame_table(t, ISO18305_DECIMALS)
    table.remarks = [f"empty: {m}" for m in missing]
    return Section("iso18305", "ISO/IEC 18305 metrics", tables=[table])


def _bias(doc: Mapping[str, Any]) -> Section | None:
    """RMSE, bias and covariance of each configuration [cm, cm²]."""
    rows = []
    for c in doc["configurations"]:
        b, cov = c.get("bias_m"), c.get("cov_m2")
        if not b or not cov or None in b or None in cov[0] or None in cov[1]:
            continue  # a delta, or an engine that keeps no positions
        rows.append((c["name"], c["n"], _cm(c["stats_m"]["rmse"]), _cm(b[0]), _cm(b[1]),
                     _cm(cov[0][0], 1e4), _cm(cov[0][1], 1e4), _cm(cov[1][1], 1e4)))
    if not rows:
        return None
    header = ["configuration", "n", "RMSE [cm]", "bias x [cm]", "bias y [cm]",
              "cov xx [cm²]", "cov xy [cm²]", "cov yy [cm²]"]
    return Section("bias", "RMSE, bias and covariance (ISO/IEC 18305)", tables=[
        records_table(header, rows, decimals={"n": 0, **{h: 1 for h in header[2:]}},
                      text_columns=[0])])


def _points(doc: Mapping[str, Any]) -> Section | None:
    """Per-point statistics and the between/within-point variance of each configuration."""
    rows = []
    for c in doc["configurations"]:
        for p, st in c.get("points", {}).items():
            if st.get("n"):
                rows.append((c["name"], p, st["n"], _cm(st["mean"]), _cm(st["std"]),
                             _cm(st["rmse"]), _cm(st["p90"])))
    if not rows:
        return None
    header = ["configuration", "point", "n", "mean", "SD", "RMSE", "p90"]
    s = Section("points", "Per-point statistics [cm]", tables=[records_table(
        header, rows, decimals={"n": 0, "mean": 1, "SD": 1, "RMSE": 1, "p90": 1},
        text_columns=[0, 1])])
    het = [(c["name"], len(h["points"]), _cm(h["between_var_m2"], 1e4),
            _cm(h["within_var_m2"], 1e4), h["ratio"])
           for c in doc["configurations"] if (h := c.get("heterogeneity"))]
    if het:
        s.tables.append(records_table(
            ["configuration", "points", "between-point variance [cm²]",
             "within-point variance [cm²]", "ratio"], het,
            decimals={"points": 0, "between-point variance [cm²]": 1,
                      "within-point variance [cm²]": 1, "ratio": 3},
            caption="Heterogeneity of the points", text_columns=[0],
            remarks=["ratio = between / within: well above 0 means the points differ more "
                   "than one pooled model says"]))
    return s


def _used(doc: Mapping[str, Any]) -> Section:
    """Samples used and excluded by reason, per configuration, and each source's lines."""
    rows = [(c["name"], c["kind"], c["n"],
             ", ".join(f"{k}: {v}" for k, v in c.get("excluded", {}).items()) or "none")
            for c in doc["configurations"]]
    s = Section("used", "What was used and what was excluded", tables=[records_table(
        ["configuration", "kind", "samples used", "not used, by reason"], rows,
        decimals={"samples used": 0}, text_columns=[0, 1], long_columns=[3])])
    src = [(k, m.get("format", ""), m.get("lines_read"), m.get("rows"),
            ", ".join(f"{a}: {b}" for a, b in m.get("skipped", {}).items()) or "none",
            "; ".join(m.get("notes", [])))
           for k, m in doc.get("sources", {}).items()]
    if src:
        s.tables.append(records_table(
            ["source", "format", "lines read", "rows", "skipped", "notes"], src,
            decimals={"lines read": 0, "rows": 0}, caption="Sources",
            text_columns=[0, 1], long_columns=[4, 5]))
    return s


def _figures(figures: Sequence[tuple[str, bytes]]) -> Section | None:
    if not figures:
        return None
    return Section("figures", "Figures", figures=[
        {"name": name, "caption": name.replace("_", " "),
         "data": base64.b64encode(data).decode()} for name, data in figures])


def _versions() -> dict[str, str]:
    return {"rtls_eval": __version__, "python": platform.python_version(),
            "numpy": version("numpy"), "scipy": version("scipy"),
            "pandas": version("pandas"), "matplotlib": version("matplotlib"),
            "platform": platform.platform()}


def sections(doc: Mapping[str, Any], *, figures: Sequence[tuple[str, bytes]] = (),
             manifest: str | None = None) -> list[Section]:
    """The report's sections, in order, from a results.json document."""
    out: list[Section | None] = [Section("table3", "Table 3 — accuracy statistics [cm]",
                                         tables=[frame_table(table3(doc), 0)])]
    if any(c.get("gamma") for c in doc["configurations"]):
        out.append(Section("table4", "Table 4 — Gamma error models",
                           tables=[frame_table(table4(doc), TABLE4_DECIMALS)]))
        out.append(Section("table5", "Table 5 — experimental vs model percentiles [cm]",
                           tables=[frame_table(table5(doc), 0, notes=table5_notes(doc))]))
        t6 = table6(doc)
        if t6 is not None:
            src = doc["safety_margins"].get("sources", {})
            out.append(Section(
                "table6", "Table 6 — operational safety margins [m]",
                tables=[frame_table(t6, 2, notes=table6_notes(doc))],
                paragraphs=["Nominal = UWB error percentile (50%: median); hazard = nominal "
                            "+ the scenario's maximum CV–UWB difference. From: "
                            + ", ".join(f"{k}: {v}" for k, v in src.items())]))
    no_model = [f"{c['name']}: no model ({c['fit_error']})" for c in doc["configurations"]
                if c.get("fit_error")]
    if no_model:
        out.append(Section("no-model", "Configurations without a model", notes=no_model))
    out += [_comparison(doc), _detection(doc), _iso(doc), _bias(doc), _points(doc)]
    reg = registration_lines(doc.get("registration", {}))
    if reg:
        out.append(Section("registration", "Registration (estimated before evaluating)",
                           notes=[line for line, _ in reg],
                           warnings=[flag for _, flags in reg for flag in flags]))
    out.append(_figures(figures))
    out.append(_used(doc))
    notes = [f"{c['name']}: {n}" for c in doc["configurations"] for n in c.get("notes", [])]
    warns = [str(w) for w in doc.get("warnings", [])]
    if notes or warns:
        out.append(Section("warnings", "Warnings and notes", notes=notes, warnings=warns))
    out.append(Section("manifest", "Manifest", pre=manifest) if manifest is not None else
               Section("manifest", "Manifest", paragraphs=[
                   "The manifest is not part of an output folder; render the campaign "
                   "(rtls-eval report CAMPAIGN) to include it."]))
    v = _versions()
    out.append(Section("versions", "Versions", tables=[records_table(
        ["package", "version"], [("rtls_eval (the run)", doc.get("rtls_eval_version", "?")),
                                 *(("rendered with " + k if k == "rtls_eval" else k, x)
                                   for k, x in v.items())],
        text_columns=[0], long_columns=[1])]))
    return [s for s in out if s is not None]


def render(doc: Mapping[str, Any], *, summary: str,
           figures: Sequence[tuple[str, bytes]] = (), manifest: str | None = None) -> str:
    """The report page of a results.json document (one HTML string)."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader("rtls_eval", "data/templates"),
                             autoescape=True, trim_blocks=True, lstrip_blocks=True,
                             undefined=jinja2.StrictUndefined)
    return env.get_template("report.html.j2").render(
        campaign=str(doc.get("campaign", "")), summary=summary, css=CSS,
        sections=sections(doc, figures=figures, manifest=manifest))


def _summary(doc: Mapping[str, Any]) -> str:
    return (f"{sum(c['n'] for c in doc['configurations'])} samples in "
            f"{len(doc['configurations'])} configurations.")


def build_report(result: CampaignResult, *, figures: bool = True) -> str:
    """The report of an evaluated campaign, as one HTML string (its figures drawn)."""
    from rtls_eval.output.plotting import save_figures

    doc = campaign_document(result)
    pngs: list[tuple[str, bytes]] = []
    if figures:
        with tempfile.TemporaryDirectory() as d:
            pngs = [(p.stem, p.read_bytes()) for p in save_figures(result, d)]
    return render(doc, figures=pngs, manifest=result.campaign.path.read_text(),
                  summary=f"rtls-eval {__version__}; manifest {result.campaign.path.name}; "
                          + _summary(doc))


def build_report_from_dir(out_dir: str | Path) -> str:
    """The report of a finished run, from its output folder (``rtls-eval fit --out DIR``):
    its results.json and figures as written. Nothing is evaluated again.

    Raises
    ------
    InputError
        The folder holds no results.json, or it is not one.
    """
    d = Path(out_dir)
    path = d / "results.json"
    if not path.is_file():
        raise InputError("not an output folder of rtls-eval fit (no results.json)", path=d)
    doc = read_document(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("configurations"), list):
        raise InputError("not a results.json of rtls-eval fit (no configurations)", path=path)
    pngs = [(p.stem, p.read_bytes()) for p in sorted((d / "figures").glob("*.png"))]
    return render(doc, figures=pngs, summary=(
        f"rendered from {d.name}/ (results of rtls-eval "
        f"{doc.get('rtls_eval_version', '?')}, manifest {doc.get('manifest', '?')}); "
        + _summary(doc)))
