"""One self-contained HTML report of a campaign: tables, figures, manifest, exclusions.

Figures are embedded as base64 PNG and the style is inline, so the file opens anywhere,
offline, and can be attached to a ticket or an audit.
"""

from __future__ import annotations

import base64
import html
import platform
import tempfile
from collections.abc import Mapping
from importlib.metadata import version
from pathlib import Path
from typing import Any

import orjson
import pandas as pd

from rtls_eval._version import __version__
from rtls_eval.exceptions import InputError
from rtls_eval.models.compare import comparison_table
from rtls_eval.output.plotting import save_figures
from rtls_eval.output.results_json import campaign_document, configuration_entry
from rtls_eval.output.tables import (
    TABLE4_DECIMALS,
    fmt_cell,
    table3,
    table4,
    table5,
    table5_notes,
    table6,
    table6_notes,
    to_html,
)
from rtls_eval.output.views import DETECTION_ROWS, TRACKING_ROWS
from rtls_eval.results import CampaignResult

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .6em 0 1.4em; font-size: .85em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: right; }
th { background: #f2f4f7; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: .4em 0; }
pre { background: #f6f8fa; padding: .8em; overflow-x: auto; font-size: .8em; }
.warn { color: #8a5300; } .muted { color: #666; font-size: .85em; }
figure { margin: 0 0 1.2em; } figcaption { color: #555; font-size: .85em; }
"""


def _notes_html(notes: list[str]) -> str:
    return ("<ul class='muted'>" + "".join(f"<li>† {html.escape(n)}</li>" for n in notes)
            + "</ul>") if notes else ""


def _left_out_html(left_out: Mapping[str, str]) -> str:
    """The families a model comparison has no fit for, and why."""
    return ("<ul class='muted'>" + "".join(
        f"<li>{html.escape(f)} left out: {html.escape(why)}</li>"
        for f, why in left_out.items()) + "</ul>") if left_out else ""


def _comparison_html(result: CampaignResult) -> str:
    """Each configuration's model comparison (criterion, Δ, the parameters)."""
    parts = []
    for c in result.configurations:
        if not c.models:
            continue
        t = comparison_table(list(c.models), unit_scale=100.0)
        keep = [k for k in ("rank", "family", "k", "loglik", "delta_aic", "n_eff",
                            "delta_aic_eff", "gof_mse", "ks", "params") if k in t.columns]
        def cell(v: object) -> str:
            text = fmt_cell(v, 2) if isinstance(v, float) else str(v)
            return f"<td>{html.escape(text)}</td>"

        rows = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>"
                       for r in t[keep].itertuples(index=False))
        crit = ("AIC with the log-likelihood scaled to n_eff" if "delta_aic_eff" in keep
                else "AIC (iid samples assumed)")
        parts.append(f"<h3>{html.escape(c.label)}</h3><p class='muted'>ranked by {crit}; "
                     f"{c.models_n} of {c.n} values; lengths in cm</p><table><tr>"
                     + "".join(f"<th>{k}</th>" for k in keep) + "</tr>" + rows + "</table>"
                     + _left_out_html(c.models_left_out))
    return ("<h2>Model comparison</h2>" + "".join(parts)) if parts else ""


def _figures_html(paths: list[Path]) -> str:
    """PNG figures embedded as base64 (nothing when there are none)."""
    if not paths:
        return ""
    parts = ["<h2>Figures</h2>"]
    for p in paths:
        data = base64.b64encode(Path(p).read_bytes()).decode()
        parts.append(f"<figure><img alt='{html.escape(p.stem)}' "
                     f"src='data:image/png;base64,{data}'><figcaption>"
                     f"{html.escape(p.stem.replace('_', ' '))}</figcaption></figure>")
    return "".join(parts)


def _used_html(configs: list[dict[str, Any]]) -> str:
    """Samples used and excluded by reason, per configuration (results.json entries)."""
    rows = []
    for c in configs:
        excl = ", ".join(f"{k}: {v}" for k, v in c.get("excluded", {}).items()) or "none"
        rows.append(f"<tr><td>{html.escape(c['name'])}</td><td>{html.escape(c['kind'])}</td>"
                    f"<td>{c['n']}</td><td style='text-align:left'>{html.escape(excl)}</td>"
                    "</tr>")
    return ("<h2>What was used and what was excluded</h2><table><tr><th>configuration"
            "</th><th>kind</th><th>samples used</th><th>not used, by reason</th></tr>"
            + "".join(rows) + "</table>")


def _bias_html(configs: list[dict[str, Any]]) -> str:
    """RMSE, bias and covariance of each configuration (results.json entries) [cm, cm^2]."""
    rows = []
    for c in configs:
        b, cov = c.get("bias_m"), c.get("cov_m2")
        if not b or not cov or None in b or None in cov[0] or None in cov[1]:
            continue  # a delta, or an engine that keeps no positions
        cells = (c["label"], c["n"], fmt_cell(100 * c["stats_m"]["rmse"], 1),
                 fmt_cell(100 * b[0], 1), fmt_cell(100 * b[1], 1),
                 fmt_cell(1e4 * cov[0][0], 1), fmt_cell(1e4 * cov[0][1], 1),
                 fmt_cell(1e4 * cov[1][1], 1))
        rows.append("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in cells)
                    + "</tr>")
    if not rows:
        return ""
    return ("<h2>RMSE, bias and covariance (ISO/IEC 18305)</h2><table><tr><th>configuration"
            "</th><th>n</th><th>RMSE [cm]</th><th>bias x [cm]</th><th>bias y [cm]</th>"
            "<th>cov xx [cm²]</th><th>cov xy [cm²]</th><th>cov yy [cm²]</th></tr>"
            + "".join(rows) + "</table>")


def _points_html(result: CampaignResult) -> str:
    """Per-point statistics, bias and RMSE of every configuration with GT points."""
    rows = []
    for c in result.configurations:
        for p, st in c.points.items():
            if not st.n:
                continue
            rows.append("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in (
                c.label, p, st.n, fmt_cell(100 * st.mean, 1), fmt_cell(100 * st.std, 1),
                fmt_cell(100 * st.rmse, 1), fmt_cell(100 * st.bias_x, 1),
                fmt_cell(100 * st.bias_y, 1))) + "</tr>")
    if not rows:
        return ""
    return ("<h2>Per-point statistics [cm]</h2><table><tr><th>configuration</th><th>point"
            "</th><th>n</th><th>mean</th><th>SD</th><th>RMSE</th><th>bias x</th>"
            "<th>bias y</th></tr>" + "".join(rows) + "</table>")


def _detection_html(doc: Mapping[str, Any]) -> str:
    """The detection configurations and pooled rows of a results.json document: CLEAR-MOD
    and the tracking metrics (one column each), a table per gate list, and what is not
    computable, with why."""
    cols = [(c["label"] if "label" in c else c["name"], c["detection"])
            for c in doc["configurations"] if c.get("detection")]
    cols += [(f"{k} (pooled: {', '.join(v['configurations'])})", v)
             for k, v in doc.get("detection_pools", {}).items()]
    if not cols:
        return ""

    def cell(v: Any, dec: int) -> str:
        if v is None:
            return "–"
        return f"{v:.{dec}f}" if dec else f"{int(v)}"

    rows = [(label, [cell(d.get(key), dec) for _, d in cols])
            for label, key, dec in DETECTION_ROWS]
    if any(d.get("tracking") for _, d in cols):
        rows += [(label, [cell(d["tracking"].get(key), dec) if d.get("tracking") else "–"
                          for _, d in cols]) for label, key, dec in TRACKING_ROWS]
    head = "".join(f"<th>{html.escape(str(n))}</th>" for n, _ in cols)
    body = "".join(f"<tr><td>{html.escape(label)}</td>"
                   + "".join(f"<td>{html.escape(v)}</td>" for v in vals) + "</tr>"
                   for label, vals in rows)
    out = [f"<h2>Detection and tracking</h2><table><tr><th></th>{head}</tr>{body}</table>"]
    for name, d in cols:
        if d.get("gates"):
            g_head = "".join(f"<th>{html.escape(h)}</th>" for h in (
                "gate [m]", "TP", "FP", "FN", "MODA", "MODP", "MOTA", "IDF1", "HOTA"))
            g_rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in (
                    cell(g["gate_m"], 2), cell(g["tp"], 0), cell(g["fp"], 0),
                    cell(g["fn"], 0), cell(g["moda"], 3), cell(g["modp"], 3),
                    *(cell((g.get("tracking") or {}).get(k), 3)
                      for k in ("mota", "idf1", "hota")))) + "</tr>"
                for g in d["gates"])
            out.append(f"<h3>{html.escape(str(name))} at each gate</h3><table><tr>{g_head}"
                       f"</tr>{g_rows}</table>")
        why: dict[str, list[str]] = {}
        for metric, reason in (d.get("not_computable") or {}).items():
            why.setdefault(reason, []).append(metric)
        out.append(_notes_html([f"{name}: not computable: {', '.join(m)} ({r})"
                                for r, m in why.items()]))
    return "".join(out)


def _versions() -> dict[str, str]:

    return {"rtls_eval": __version__, "python": platform.python_version(),
            "numpy": version("numpy"), "scipy": version("scipy"),
            "pandas": version("pandas"), "matplotlib": version("matplotlib"),
            "platform": platform.platform()}


def build_report(result: CampaignResult, *, figures: bool = True) -> str:
    """The report of an evaluated campaign, as one HTML string."""

    name = html.escape(result.campaign.name)
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>rtls-eval report — {name}</title><style>{_CSS}</style></head><body>",
             f"<h1>Accuracy report — {name}</h1>",
             f"<p class='muted'>rtls-eval {__version__}; manifest "
             f"{html.escape(result.campaign.path.name)}; "
             f"{sum(c.n for c in result.configurations)} samples in "
             f"{len(result.configurations)} configurations.</p>"]
    parts.append("<h2>Table 3 — accuracy statistics [cm]</h2>" + to_html(table3(result)))
    if any(c.gamma is not None for c in result.configurations):
        parts.append("<h2>Table 4 — Gamma error models</h2>"
                     + to_html(table4(result), TABLE4_DECIMALS))
        parts.append("<h2>Table 5 — experimental vs model percentiles [cm]</h2>"
                     + to_html(table5(result)) + _notes_html(table5_notes(result)))
        t6 = table6(result)
        if t6 is not None:
            src = result.safety.sources if result.safety else {}
            parts.append("<h2>Table 6 — operational safety margins [m]</h2>"
                         + to_html(t6, 2)
                         + "<p class='muted'>Nominal = UWB error percentile (50%: median); "
                           "hazard = nominal + the scenario's maximum CV–UWB difference. "
                           "From: " + html.escape(", ".join(f"{k}: {v}" for k, v in
                                                            src.items())) + "</p>"
                         + _notes_html(table6_notes(result)))
        parts.append(_comparison_html(result))
    entries = [configuration_entry(c) for c in result.configurations]
    parts.append(_detection_html(campaign_document(result)))
    parts.append(_bias_html(entries))
    parts.append(_points_html(result))
    if figures:
        with tempfile.TemporaryDirectory() as d:
            parts.append(_figures_html(save_figures(result, d)))
    parts.append(_used_html(entries))
    srows = []
    for k, m in result.sources.items():
        notes = "; ".join(m.notes) or ""
        skipped = ", ".join(f"{a}: {b}" for a, b in m.skipped.items()) or "none"
        srows.append(f"<tr><td>{html.escape(k)}</td><td>{html.escape(m.format)}</td>"
                     f"<td>{m.lines_read}</td><td>{m.rows}</td>"
                     f"<td style='text-align:left'>{html.escape(skipped)}</td>"
                     f"<td style='text-align:left'>{html.escape(notes)}</td></tr>")
    parts.append("<table><tr><th>source</th><th>format</th><th>lines read</th><th>rows</th>"
                 "<th>skipped</th><th>notes</th></tr>" + "".join(srows) + "</table>")
    if result.warnings:
        parts.append("<h2>Warnings</h2><ul>" + "".join(
            f"<li class='warn'>{html.escape(w)}</li>" for w in result.warnings) + "</ul>")
    parts.append("<h2>Manifest</h2><pre>"
                 + html.escape(result.campaign.path.read_text()) + "</pre>")
    parts.append("<h2>Versions</h2><table>" + "".join(
        f"<tr><td>{k}</td><td style='text-align:left'>{html.escape(v)}</td></tr>"
        for k, v in _versions().items()) + "</table></body></html>")
    return "\n".join(parts)


#: The tables of an output folder, in report order, with their headings.
_DIR_TABLES: tuple[tuple[str, str], ...] = (
    ("table3", "Table 3 — accuracy statistics [cm]"),
    ("table4", "Table 4 — Gamma error models"),
    ("table5", "Table 5 — experimental vs model percentiles [cm]"),
    ("table6", "Table 6 — operational safety margins [m]"),
)


def _csv_html(path: Path) -> str:
    """A written table (CSV) as an HTML table, every cell escaped."""
    df = pd.read_csv(path, keep_default_na=False, dtype=str)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<table><tr>{head}</tr>{body}</table>"


def _md_notes(path: Path) -> list[str]:
    """The † notes under a written Markdown table."""
    if not path.is_file():
        return []
    return [ln[4:].strip() for ln in path.read_text(encoding="utf-8").splitlines()
            if ln.startswith("- † ")]


def build_report_from_dir(out_dir: str | Path) -> str:
    """The report of a finished run, from its output folder (``rtls-eval fit --out DIR``):
    its tables, notes, model comparisons and figures as written, and what results.json
    says of exclusions, sources and warnings. Nothing is evaluated again.

    Raises
    ------
    InputError
        The folder holds no results.json.
    """
    d = Path(out_dir)
    if not (d / "results.json").is_file():
        raise InputError("not an output folder of rtls-eval fit (no results.json)", path=d)
    doc = orjson.loads((d / "results.json").read_bytes())
    name = html.escape(str(doc.get("campaign", "")))
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>rtls-eval report — {name}</title><style>{_CSS}</style></head><body>",
             f"<h1>Accuracy report — {name}</h1>",
             f"<p class='muted'>rendered from {html.escape(d.name)}/ (results of rtls-eval "
             f"{html.escape(str(doc.get('rtls_eval_version', '?')))}, manifest "
             f"{html.escape(str(doc.get('manifest', '?')))}); "
             f"{sum(c['n'] for c in doc['configurations'])} samples in "
             f"{len(doc['configurations'])} configurations.</p>"]
    for key, title in _DIR_TABLES:
        csv = d / "tables" / f"{key}.csv"
        if csv.is_file():
            parts.append(f"<h2>{title}</h2>" + _csv_html(csv)
                         + _notes_html(_md_notes(d / "tables" / f"{key}.md")))
    parts.append(_detection_html(doc))
    parts.append(_bias_html(doc["configurations"]))
    models = sorted((d / "tables").glob("models_*.csv"))
    if models:
        parts.append("<h2>Model comparison</h2>")
        criteria = {}
        left_out: dict[str, str] = {}
        for c in doc["configurations"]:
            mc = c.get("model_comparison")
            if mc:
                criteria[c["name"]] = mc.get("criterion", "")
                left_out.update({f"{c['name']}: {f}": why
                                 for f, why in mc.get("left_out", {}).items()})
        for p in models:
            parts.append(f"<h3>{html.escape(p.stem[len('models_'):])}</h3>" + _csv_html(p))
        if criteria:
            parts.append("<ul class='muted'>" + "".join(
                f"<li>{html.escape(k)}: ranked by {html.escape(v)}</li>"
                for k, v in criteria.items()) + "</ul>")
        parts.append(_left_out_html(left_out))
    parts.append(_figures_html(sorted((d / "figures").glob("*.png"))))
    parts.append(_used_html(doc["configurations"]))
    warn = list(doc.get("warnings", []))
    if warn:
        parts.append("<h2>Warnings and notes</h2><ul>" + "".join(
            f"<li class='warn'>{html.escape(str(w))}</li>" for w in warn) + "</ul>")
    parts.append("<p class='muted'>The manifest is not part of an output folder; render "
                 "the campaign (rtls-eval report CAMPAIGN) to include it.</p></body></html>")
    return "\n".join(parts)
