"""Tables of the reference paper, built from results and rendered as csv, markdown, latex.

Tables for people are in centimetres, as the paper prints them. Builders return a
:class:`pandas.DataFrame` whose columns are a (scenario, label) MultiIndex in the paper's
order: static, mobile, then the run-time-safety (CV vs. UWB) deltas.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.results import MIN_TAIL_COUNT, CampaignResult

#: Table heading of each configuration kind.
SCENARIOS: dict[str, str] = {
    "static": "Static Scenario",
    "mobile": "Mobile Scenario",
    "detection": "Detection (CLEAR-MOD)",
    "delta": "Run-time Safety (CV vs. UWB)",
}

#: Rows of Table 3: (row label, SummaryStats attribute).
TABLE3_ROWS: tuple[tuple[str, str], ...] = (
    ("Average [cm]", "mean"),
    ("Std. Dev. [cm]", "std"),
    ("Median [cm]", "median"),
    ("Maximum [cm]", "max"),
)


#: What a table is built from: a campaign result, or its results.json document (parsed;
#: what ``rtls-eval report DIR`` reads). Both give the same table, since a result's tables
#: are built from its document.
TableSource = CampaignResult | Mapping[str, Any]


def document(source: TableSource) -> Mapping[str, Any]:
    """The results.json document of a table source (a result's is built, a few ms)."""
    if isinstance(source, CampaignResult):
        from rtls_eval.output.results_json import campaign_document

        return campaign_document(source)
    return source


def json_number(v: Any) -> float:
    """A results.json number (null where the value is NaN) as a float."""
    return float("nan") if v is None else float(v)


def ordered(entries: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Configuration entries in the paper's column order (static, mobile, delta; stable)."""
    rank = {k: i for i, k in enumerate(SCENARIOS)}
    return sorted(entries, key=lambda c: rank.get(c["kind"], len(rank)))


def columns_of(entries: Sequence[Mapping[str, Any]]) -> pd.MultiIndex:
    """(scenario, label) column index of configuration entries."""
    return pd.MultiIndex.from_tuples(
        [(SCENARIOS.get(c["kind"], c["kind"]), c["label"]) for c in entries],
        names=["scenario", "configuration"])


def table3(source: TableSource) -> pd.DataFrame:
    """Paper Table 3: average, std, median and maximum of each configuration [cm]."""
    cfgs = ordered(document(source)["configurations"])
    data = np.array([[json_number(c["stats_m"][attr]) * 100.0 for c in cfgs]
                     for _, attr in TABLE3_ROWS]).reshape(len(TABLE3_ROWS), len(cfgs))
    return pd.DataFrame(data, index=[r for r, _ in TABLE3_ROWS], columns=columns_of(cfgs))


def to_markdown(df: pd.DataFrame, *, decimals: int = 0, title: str | None = None) -> str:
    """Render a table as GitHub markdown, numbers rounded to ``decimals``."""
    cols = df.columns
    if isinstance(cols, pd.MultiIndex):
        head1 = [""] + [str(c[0]) for c in cols]
        head2 = [""] + [str(c[1]) for c in cols]
        # Blank repeated scenario names, as the paper's spanning headings.
        for i in range(len(head1) - 1, 1, -1):
            if head1[i] == head1[i - 1]:
                head1[i] = ""
        header = [head1, head2]
    else:
        header = [[""] + [str(c) for c in cols]]
    rows = [[str(idx)] + [fmt_cell(v, decimals) for v in row] for idx, row in
            zip(df.index, df.to_numpy(), strict=True)]
    lines = []
    if title:
        lines += [f"**{title}**", ""]
    lines.append("| " + " | ".join(header[0]) + " |")
    lines.append("|" + "|".join(["---"] + ["---:"] * (len(header[0]) - 1)) + "|")
    for h in header[1:]:
        lines.append("| " + " | ".join(h) + " |")
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def to_csv(df: pd.DataFrame, *, decimals: int = 3) -> str:
    """Render a table as CSV with the two header rows flattened to ``scenario / label``."""
    out = df.copy()
    if isinstance(out.columns, pd.MultiIndex):
        out.columns = [f"{a} / {b}" for a, b in out.columns]
    return out.round(decimals).to_csv(index_label="")


def to_latex(df: pd.DataFrame, *, decimals: int = 0) -> str:
    """Render a table as a LaTeX tabular (booktabs)."""
    cols = df.columns
    n = len(cols)
    lines = [f"\\begin{{tabular}}{{l{'r' * n}}}", "\\toprule"]
    if isinstance(cols, pd.MultiIndex):
        groups: list[tuple[str, int]] = []
        for a, _ in cols:
            if groups and groups[-1][0] == a:
                groups[-1] = (a, groups[-1][1] + 1)
            else:
                groups.append((a, 1))
        lines.append(" & " + " & ".join(f"\\multicolumn{{{k}}}{{c}}{{{_tex(a)}}}"
                                         for a, k in groups) + " \\\\")
        lines.append(" & " + " & ".join(_tex(str(b)) for _, b in cols) + " \\\\")
    else:
        lines.append(" & " + " & ".join(_tex(str(c)) for c in cols) + " \\\\")
    lines.append("\\midrule")
    for idx, row in zip(df.index, df.to_numpy(), strict=True):
        lines.append(_tex(str(idx)) + " & " + " & ".join(fmt_cell(v, decimals) for v in row)
                     + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def _tex(s: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("%", "\\%"), ("&", "\\&"), ("_", "\\_"),
                 ("#", "\\#")):
        s = s.replace(a, b)
    return s


def to_html(df: pd.DataFrame, decimals: int | dict[str, int] = 0) -> str:
    """A table as HTML, numbers as the terminal tables print them (``decimals`` per row
    label, 2 for a row it does not name); every label (manifest names and labels) escaped
    here, so only the ``<br>`` this function puts between heading levels is markup."""
    df = flat_index(df)
    out = df.astype(object).copy()
    for r in df.index:
        d = decimals if isinstance(decimals, int) else decimals.get(str(r), 2)
        out.loc[r] = [html.escape(fmt_cell(v, d)) for v in df.loc[r]]
    if isinstance(out.columns, pd.MultiIndex):
        out.columns = [f"{html.escape(str(a))}<br>{html.escape(str(b))}" if b
                       else html.escape(str(a)) for a, b in out.columns]
    else:
        out.columns = [html.escape(str(c)) for c in out.columns]
    out.index = [html.escape(str(i)) for i in out.index]
    return out.to_html(escape=False, border=0)


def fmt_cell(v: object, decimals: int) -> str:
    """One table cell as text: ``decimals`` places (-1: scientific), "–" for missing."""
    if isinstance(v, str):
        return v
    if v is None:
        return "–"
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(f):
        return "–"
    if decimals < 0:
        return f"{f:.1e}"
    out = f"{f:.{decimals}f}"
    return "0" if out in ("-0", "+0") else out


def _fitted(doc: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    return [c for c in ordered(doc["configurations"]) if c.get("gamma")]


def _levels(c: Mapping[str, Any]) -> list[float]:
    """A fitted entry's Table 5 levels [%] (the ``percentiles`` keys, as numbers)."""
    return [float(k) for k in c.get("percentiles", {})]


def _percentile(c: Mapping[str, Any], level: float) -> Mapping[str, Any] | None:
    for k, v in c.get("percentiles", {}).items():
        if float(k) == level:
            return v
    return None


def table4(source: TableSource) -> pd.DataFrame:
    """Paper Table 4: alpha, beta [cm], S and GOF per configuration.

    ``S`` is Eq. 5 on the data (sample skewness); the model's 2/sqrt(alpha), the 95%
    interval bounds of alpha and beta (when bootstrapped) and n follow as extra rows.
    """
    cfgs = _fitted(document(source))
    rows: dict[str, list[float]] = {
        "α": [], "β [cm]": [], "S": [], "GOF": [], "S model (2/√α)": [],
        "α 95% low": [], "α 95% high": [], "β 95% low [cm]": [], "β 95% high [cm]": [],
        "n": [],
    }
    nan = float("nan")
    for c in cfgs:
        g = c["gamma"]
        rows["α"].append(json_number(g["shape"]))
        rows["β [cm]"].append(json_number(g["scale_m"]) * 100)
        rows["S"].append(json_number(g.get("skewness_sample")))
        rows["GOF"].append(json_number(g.get("gof_mse")))
        rows["S model (2/√α)"].append(json_number(g.get("skewness_model")))
        ci = g.get("ci")
        rows["α 95% low"].append(json_number(ci["shape"][0]) if ci else nan)
        rows["α 95% high"].append(json_number(ci["shape"][1]) if ci else nan)
        rows["β 95% low [cm]"].append(json_number(ci["scale"][0]) * 100 if ci else nan)
        rows["β 95% high [cm]"].append(json_number(ci["scale"][1]) * 100 if ci else nan)
        rows["n"].append(float(g["n"]))
    return pd.DataFrame(rows, index=columns_of(cfgs)).T


def table5(source: TableSource) -> pd.DataFrame:
    """Paper Table 5: experimental vs estimated (Gamma model) percentiles [cm].

    Rows are (level, quantity) with quantity Experimental, Estimated and Deviation
    (= Estimated - Experimental, the paper's sign).
    """
    cfgs = _fitted(document(source))
    levels = sorted({lv for c in cfgs for lv in _levels(c)}, reverse=True)
    idx = []
    data = []
    nan = float("nan")
    for lv in levels:
        pairs = [(json_number(p["experimental_m"]), json_number(p["estimated_m"])) if p
                 else (nan, nan) for p in (_percentile(c, lv) for c in cfgs)]
        for q, f in (("Experimental [cm]", lambda e, m: e), ("Estimated [cm]", lambda e, m: m),
                     ("Deviation [cm]", lambda e, m: m - e)):
            idx.append((f"{lv:g}%", q))
            data.append([f(e, m) * 100 for e, m in pairs])
    return pd.DataFrame(data, index=pd.MultiIndex.from_tuples(idx, names=["level", ""]),
                        columns=columns_of(cfgs))


def _tail_count(c: Mapping[str, Any], level: float) -> float:
    """Expected effective samples beyond a level (``ConfigurationResult.tail_count``)."""
    p = level / 100.0
    return json_number(c.get("n_effective", c["n"])) * min(p, 1.0 - p)


def table5_notes(source: TableSource) -> list[str]:
    """The Table 5 cells the data cannot support: a percentile level with fewer than
    ``MIN_TAIL_COUNT`` effective samples beyond it (n_eff (1 - p)); their experimental value
    is an extrapolation of a handful of samples, and the model's is untested there."""
    out = []
    for c in _fitted(document(source)):
        weak = [lv for lv in _levels(c) if not (_percentile(c, lv) or {}).get("reliable")]
        if weak:
            out.append(f"{c['label']}: {', '.join(f'{lv:g}%' for lv in weak)} not supported "
                       f"by the data (n_eff = {json_number(c['n_effective']):.0f}; n_eff (1 - p) = "
                       + ", ".join(f"{_tail_count(c, lv):.2g}" for lv in weak)
                       + f" < {MIN_TAIL_COUNT:g})")
    return out


def table6_notes(source: TableSource) -> list[str]:
    """Table 6 rows whose source percentile the data cannot support (see
    :func:`table5_notes`)."""
    doc = document(source)
    s = doc.get("safety_margins")
    if not s:
        return []
    out = []
    names = {c["name"]: c for c in doc["configurations"]}
    for role, name in sorted(s["sources"].items()):
        c = names.get(name)
        if c is not None and c.get("gamma") and _tail_count(c, 99.9) < MIN_TAIL_COUNT:
            out.append(f"{role} ({c['label']}): its 99.9% rests on n_eff (1 - p) = "
                       f"{_tail_count(c, 99.9):.2g} < {MIN_TAIL_COUNT:g} effective samples")
    return out


def table6(source: TableSource) -> pd.DataFrame | None:
    """Paper Table 6: safety margins [m] (None if the campaign lacks a source of the rule)."""
    s = document(source).get("safety_margins")
    if not s:
        return None
    cols = pd.MultiIndex.from_tuples(
        [("Nominal Safety", "Static Human Worker"), ("Nominal Safety", "Mobile Human Worker"),
         ("Hazard Situation", "Static Human Worker"),
         ("Hazard Situation", "Mobile Human Worker")])

    def at(block: Mapping[str, Any], level: float) -> float:
        return next(json_number(v) for k, v in block.items() if float(k) == level)

    rows = []
    for lv in (99.9, 90.0, 50.0):
        rows.append([at(s["nominal"]["static"], lv), at(s["nominal"]["mobile"], lv),
                     at(s["hazard"]["static"], lv), at(s["hazard"]["mobile"], lv)])
    return pd.DataFrame(rows, index=["99.9% [m]", "90% [m]", "50% [m]"], columns=cols)


def flat_index(df: pd.DataFrame) -> pd.DataFrame:
    """Join a MultiIndex row index into strings (for rendering)."""
    if isinstance(df.index, pd.MultiIndex):
        df = df.copy()
        df.index = [" ".join(str(p) for p in t if p) for t in df.index]
    return df


def to_markdown_any(df: pd.DataFrame, *, decimals: int | dict[str, int] = 0,
                    title: str | None = None) -> str:
    """Markdown with per-row decimals (``{"GOF": -1}`` renders in scientific notation)."""
    df = flat_index(df)
    if isinstance(decimals, int):
        return to_markdown(df, decimals=decimals, title=title)
    text = df.astype(object).copy()
    for r in df.index:
        d = decimals.get(str(r), 2)
        text.loc[r] = [fmt_cell(v, d) for v in df.loc[r]]
    return to_markdown(text, title=title)


#: Display decimals of Table 4's rows.
TABLE4_DECIMALS: dict[str, int] = {"α": 2, "β [cm]": 2, "S": 2, "GOF": -1,
                                   "S model (2/√α)": 2, "α 95% low": 2, "α 95% high": 2,
                                   "β 95% low [cm]": 2, "β 95% high [cm]": 2, "n": 0}


#: Rows of the ISO/IEC 18305 table: (label, block, key, factor to the shown unit).
ISO18305_ROWS: tuple[tuple[str, str, str, float], ...] = (
    ("n", "horizontal", "n", 1.0),
    ("CE50 [cm]", "horizontal", "ce50_m", 100.0),
    ("CE95 [cm]", "horizontal", "ce95_m", 100.0),
    ("RMSE [cm]", "horizontal", "rmse_m", 100.0),
    ("VE50 [cm]", "vertical", "ve50_m", 100.0),
    ("VE95 [cm]", "vertical", "ve95_m", 100.0),
    ("vertical bias [cm]", "vertical", "bias_m", 100.0),
    ("SE95 (3D) [cm]", "spatial", "se95_m", 100.0),
    ("latency mean [ms]", "latency", "mean_s", 1000.0),
    ("latency p95 [ms]", "latency", "p95_s", 1000.0),
    ("latency max [ms]", "latency", "max_s", 1000.0),
    ("availability [%]", "availability", "availability", 100.0),
    ("update rate [Hz]", "availability", "rate_hz", 1.0),
    ("longest outage [s]", "availability", "longest_outage_s", 1.0),
    ("floor level correct [%]", "floor_level", "fraction_correct", 100.0),
)

#: Display decimals of the ISO/IEC 18305 table's rows.
ISO18305_DECIMALS: dict[str, int] = {
    "n": 0, "update rate [Hz]": 1, "longest outage [s]": 2,
    **{r: 1 for r, *_ in ISO18305_ROWS if "[cm]" in r or "[ms]" in r or "[%]" in r}}


def iso18305_table(source: TableSource) -> pd.DataFrame | None:
    """The ISO/IEC 18305 metrics of every static and mobile configuration that has them
    (horizontal, vertical and 3D errors [cm], latency [ms], availability), or None. A
    block the data cannot give is empty ("–"; results.json's ``missing`` says why)."""
    cfgs = [c for c in ordered(document(source)["configurations"]) if c.get("iso18305")]
    if not cfgs:
        return None
    cols = []
    for c in cfgs:
        iso = c["iso18305"]
        col = []
        for _, block, key, factor in ISO18305_ROWS:
            b = iso.get(block)
            v = None if b is None else b.get(key)
            col.append(np.nan if v is None else float(v) * factor)
        cols.append(col)
    return pd.DataFrame(np.array(cols).T, index=[r for r, *_ in ISO18305_ROWS],
                        columns=columns_of(cfgs))


#: Rows of the detection table (CLI, report, :meth:`rtls_eval.output.views.Tables.detection`):
#: label, key of the ``detection`` block of results.json, decimals printed.
DETECTION_ROWS: tuple[tuple[str, str, int], ...] = (
    ("TP", "tp", 0), ("FP", "fp", 0), ("FN", "fn", 0), ("people (N_gt)", "n_gt", 0),
    ("detections", "n_det", 0), ("precision", "precision", 3), ("recall", "recall", 3),
    ("MODA", "moda", 3), ("MODP", "modp", 3), ("ID switches", "id_switches", 0),
    ("gate [m]", "gate_m", 2), ("frames", "frames", 0))
#: Rows of the tracking metrics (keys of the block's ``tracking``).
TRACKING_ROWS: tuple[tuple[str, str, int], ...] = (
    ("MOTA", "mota", 3), ("MOTP [m]", "motp_m", 3), ("IDF1", "idf1", 3), ("IDP", "idp", 3),
    ("IDR", "idr", 3), ("HOTA", "hota", 3), ("DetA", "deta", 3), ("AssA", "assa", 3),
    ("LocA", "loca", 3), ("mostly tracked", "mostly_tracked", 0),
    ("partially tracked", "partially_tracked", 0), ("mostly lost", "mostly_lost", 0),
    ("fragmentations", "fragmentations", 0))
#: Display decimals of the detection table's rows.
DETECTION_DECIMALS: dict[str, int] = {label: d for label, _, d in
                                      (*DETECTION_ROWS, *TRACKING_ROWS)}
#: Columns of a detection configuration's table per gate: label, key, decimals.
GATE_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("gate [m]", "gate_m", 2), ("TP", "tp", 0), ("FP", "fp", 0), ("FN", "fn", 0),
    ("precision", "precision", 3), ("recall", "recall", 3), ("MODA", "moda", 3),
    ("MODP", "modp", 3), ("MOTA", "tracking.mota", 3), ("IDF1", "tracking.idf1", 3),
    ("HOTA", "tracking.hota", 3))
#: Display decimals of those columns.
GATE_DECIMALS: dict[str, int] = {label: d for label, _, d in GATE_COLUMNS}


def detection_columns(source: TableSource) -> list[tuple[str, Mapping[str, Any]]]:
    """The detection blocks of a campaign, by column label: each ``[[detection]]``
    configuration, then each pool ("OVERALL (pooled: a, b)")."""
    doc = document(source)
    cols: list[tuple[str, Mapping[str, Any]]] = [
        (c["label"], c["detection"]) for c in doc["configurations"] if c.get("detection")]
    cols += [(f"{k} (pooled: {', '.join(v['configurations'])})", v)
             for k, v in doc.get("detection_pools", {}).items()]
    return cols


def detection_table(columns: Sequence[tuple[str, Mapping[str, Any]]]) -> pd.DataFrame:
    """A row per metric (CLEAR-MOD, and the tracking metrics where any column has them;
    NaN where a metric is not computable), a column per detection block."""
    rows: dict[str, list[float]] = {
        label: [json_number(d.get(key)) for _, d in columns] for label, key, _ in DETECTION_ROWS}
    if any(d.get("tracking") for _, d in columns):
        for label, key, _ in TRACKING_ROWS:
            rows[label] = [json_number((d.get("tracking") or {}).get(key)) for _, d in columns]
    return pd.DataFrame(rows, index=[label for label, _ in columns], dtype=float).T


def gate_table(block: Mapping[str, Any]) -> pd.DataFrame | None:
    """A detection block's metrics at each gate of its ``gate_m`` list (the first gate
    first), or None when it was evaluated at one gate."""
    gates = block.get("gates")
    if not gates:
        return None

    def get(g: Mapping[str, Any], key: str) -> float:
        for part in key.split("."):
            g = (g or {}).get(part)  # type: ignore[assignment]
        return json_number(g)

    return pd.DataFrame([[get(g, key) for _, key, _ in GATE_COLUMNS] for g in gates],
                        columns=[label for label, _, _ in GATE_COLUMNS], dtype=float)


def not_computable_notes(label: str, block: Mapping[str, Any]) -> list[str]:
    """Which metrics of a detection block are not computable, grouped by why."""
    why: dict[str, list[str]] = {}
    for metric, reason in (block.get("not_computable") or {}).items():
        why.setdefault(reason, []).append(metric)
    return [f"{label}: not computable: {', '.join(m)} ({r})" for r, m in why.items()]


def registration_lines(registration: Mapping[str, Any]) -> list[tuple[str, list[str]]]:
    """What was estimated before evaluating (the ``registration`` block of results.json:
    clock offsets, frame transforms), one sentence each with its † flags."""
    out = []
    for source, o in registration.get("offsets", {}).items():
        lo, hi = o["ci95_s"]
        out.append((
            f"clock offset of {source} (against {o['configuration']}): "
            f"{o['offset_s']:+.4f} s (95% {lo:+.4f} … {hi:+.4f} s; searched "
            f"{o['bracket_s'][0]:g} … {o['bracket_s'][1]:g} s); {o['measure']} error "
            f"{100 * o['error_before_m']:.2f} cm at 0 → {100 * o['error_after_m']:.2f} cm"
            + (f" with the {o['frame']} frame estimated jointly" if o.get("frame", "none")
               != "none" else "") + ", applied", list(o.get("flags", []))))
    for cfg, f in registration.get("frames", {}).items():
        tx, ty = f["translation_m"]
        out.append((
            f"frame of {cfg} ({f['kind']}, axes {f['axes']}): rotation "
            f"{f['rotation_deg']:+.3f}°, translation ({tx:+.3f}, {ty:+.3f}) m, scale "
            f"{f['scale']:.5f}; RMS residual {100 * f['rms_residual_m']:.2f} cm over "
            f"{f['n']} pairs" + (" (jointly with the clock offset)" if f.get("with_offset")
                                  else "") + ", applied", list(f.get("flags", []))))
    return out
