"""Tables of the reference paper, built from results and rendered as csv, markdown, latex.

Tables for people are in centimetres, as the paper prints them. Builders return a
:class:`pandas.DataFrame` whose columns are a (scenario, label) MultiIndex in the paper's
order: static, mobile, then the run-time-safety (CV vs. UWB) deltas.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from rtls_eval.pipeline import CampaignResult, ConfigurationResult

#: Table heading of each configuration kind.
SCENARIOS: dict[str, str] = {
    "static": "Static Scenario",
    "mobile": "Mobile Scenario",
    "delta": "Run-time Safety (CV vs. UWB)",
}

#: Rows of Table 3: (row label, SummaryStats attribute).
TABLE3_ROWS: tuple[tuple[str, str], ...] = (
    ("Average [cm]", "mean"),
    ("Std. Dev. [cm]", "std"),
    ("Median [cm]", "median"),
    ("Maximum [cm]", "max"),
)


def ordered(configs: Sequence[ConfigurationResult]) -> list[ConfigurationResult]:
    """Configurations in the paper's column order (static, mobile, delta; stable)."""
    rank = {k: i for i, k in enumerate(SCENARIOS)}
    return sorted(configs, key=lambda c: rank.get(c.kind, 99))


def columns_of(configs: Sequence[ConfigurationResult]) -> pd.MultiIndex:
    """(scenario, label) column index of the configurations."""
    return pd.MultiIndex.from_tuples([(SCENARIOS.get(c.kind, c.kind), c.label) for c in configs],
                                     names=["scenario", "configuration"])


def table3(result: CampaignResult) -> pd.DataFrame:
    """Paper Table 3: average, std, median and maximum of each configuration [cm]."""
    cfgs = ordered(result.configurations)
    data = np.array([[getattr(c.stats, attr) * 100.0 for c in cfgs] for _, attr in TABLE3_ROWS])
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
    rows = [[str(idx)] + [_fmt(v, decimals) for v in row] for idx, row in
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
        lines.append(_tex(str(idx)) + " & " + " & ".join(_fmt(v, decimals) for v in row)
                     + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def _tex(s: str) -> str:
    for a, b in (("\\", "\\textbackslash{}"), ("%", "\\%"), ("&", "\\&"), ("_", "\\_"),
                 ("#", "\\#")):
        s = s.replace(a, b)
    return s


def _fmt(v: object, decimals: int) -> str:
    if isinstance(v, str):
        return v
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(f):
        return "–"
    if f != 0 and abs(f) < 10 ** (-decimals):
        return f"{f:.1e}"
    return f"{f:.{decimals}f}"
