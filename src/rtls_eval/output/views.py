"""Results as a notebook shows them: tables as DataFrames, figures as matplotlib Figures,
rich HTML displays and results.json as a dict.

:class:`rtls_eval.results.CampaignResult` and :class:`~rtls_eval.results.ConfigurationResult`
sit below this layer; their ``tables``, ``plot``, ``to_dict()`` and ``_repr_html_`` reach
these functions through the small registry of :mod:`rtls_eval.results`
(:func:`~rtls_eval.results.register_view`), which imports this module on first use. So the
results stay free of pandas styling and matplotlib, and ``import rtls_eval`` stays fast.

Every table is the one ``rtls-eval fit`` writes (the same builders: ``tables/table3.csv``
holds ``Tables.table3()`` to 6 decimals), every figure one of its ``figures/*.png``.
"""

from __future__ import annotations

import html
from typing import Any

import pandas as pd

from rtls_eval.models.compare import comparison_table
from rtls_eval.output.plotting import _figure_jobs, _plt
from rtls_eval.output.results_json import campaign_document, configuration_entry
from rtls_eval.output.tables import (
    TABLE4_DECIMALS,
    detection_columns,
    detection_table,
    document,
    fmt_cell,
    iso18305_table,
    table3,
    table4,
    table5,
    table5_notes,
    table6,
    table6_notes,
    to_html,
    to_markdown,
)
from rtls_eval.results import CampaignResult, ConfigurationResult, register_view


class Tables:
    """The tables of a campaign result as DataFrames (``result.tables``).

    Each is built by the function ``rtls-eval fit`` writes it with: lengths in cm as in the
    paper (Table 6 in m), the configurations as columns under their scenario.
    """

    def __init__(self, result: CampaignResult) -> None:
        self._r = result

    def __repr__(self) -> str:
        return ("Tables: table3(), table4(), table5(), table6(), iso18305(), detection(), "
                "models(name), points(), errors(name)")

    def table3(self) -> pd.DataFrame:
        """Table 3: accuracy statistics [cm] (``tables/table3.csv``)."""
        return table3(self._r)

    def table4(self) -> pd.DataFrame:
        """Table 4: the Gamma models (``tables/table4.csv``)."""
        return table4(self._r)

    def table5(self) -> pd.DataFrame:
        """Table 5 at the run's ``levels``: experimental vs model percentiles [cm]
        (``tables/table5.csv``; the † notes are :meth:`notes`)."""
        return table5(self._r)

    def table6(self) -> pd.DataFrame | None:
        """Table 6: the safety margins [m] (``tables/table6.csv``), or None."""
        return table6(self._r)

    def iso18305(self) -> pd.DataFrame | None:
        """The ISO/IEC 18305 metric set (``tables/iso18305.csv``), or None."""
        return iso18305_table(self._r)

    def notes(self) -> list[str]:
        """The † notes under Tables 5 and 6."""
        doc = document(self._r)
        return [*table5_notes(doc), *table6_notes(doc)]

    def models(self, name: str) -> pd.DataFrame:
        """The model comparison of configuration ``name``, best first
        (``tables/models_<name>.csv``: lengths in cm).

        Raises
        ------
        KeyError
            No configuration of that name, or it has no model comparison.
        """
        c = self._r[name]
        if not c.models:
            raise KeyError(f"{name!r} has no model comparison")
        return comparison_table(list(c.models), unit_scale=100.0).assign(
            n_used=c.models_n, length_unit="cm")

    def detection(self) -> pd.DataFrame:
        """The detection table: a row per metric (CLEAR-MOD, and MOTA, IDF1, HOTA where
        computable; NaN where not), a column per detection configuration and pool."""
        return detection_table(detection_columns(self._r))

    def points(self) -> pd.DataFrame:
        """Per-point statistics of every configuration with GT points [cm]: n, mean,
        median, SD, RMSE, p90 and the bias (one row per configuration and point)."""
        rows = []
        for c in self._r.configurations:
            for p, st in c.points.items():
                if not st.n:
                    continue
                rows.append({"configuration": c.name, "point": p, "n": st.n,
                             "mean_cm": 100 * st.mean, "median_cm": 100 * st.median,
                             "sd_cm": 100 * st.std, "rmse_cm": 100 * st.rmse,
                             "p90_cm": 100 * st.p90, "bias_x_cm": 100 * st.bias_x,
                             "bias_y_cm": 100 * st.bias_y})
        return pd.DataFrame(rows, columns=["configuration", "point", "n", "mean_cm",
                                           "median_cm", "sd_cm", "rmse_cm", "p90_cm",
                                           "bias_x_cm", "bias_y_cm"])

    def errors(self, name: str) -> pd.DataFrame:
        """Configuration ``name``'s per-sample errors: the columns ``errors/<name>.parquet``
        holds (metres, seconds).

        Raises
        ------
        KeyError
            No configuration of that name, or its engine kept no per-sample rows.
        """
        from rtls_eval.output.writers import ERROR_FILE_COLUMNS

        frame = self._r[name].errors.frame
        if frame is None:
            raise KeyError(f"{name!r} kept no per-sample rows (the Dask engine)")
        return frame[[c for c in ERROR_FILE_COLUMNS if c in frame.columns]].reset_index(
            drop=True)


class Plots:
    """The figures of a campaign result (``result.plot``), each a matplotlib Figure that
    is neither saved nor kept open in pyplot (a notebook shows it once).

    ``kind`` is "static", "mobile", "detection" or "delta": the figures ``rtls-eval fit``
    draws for the configurations of that kind.
    """

    def __init__(self, result: CampaignResult) -> None:
        self._r = result
        self._jobs = dict(_figure_jobs(result))

    def __repr__(self) -> str:
        return "Plots: " + ", ".join(sorted(self._jobs))

    def names(self) -> list[str]:
        """The figures this result has, by the file name ``rtls-eval fit`` gives them."""
        return list(self._jobs)

    def figure(self, name: str) -> Any:
        """The figure ``figures/<name>.png`` of ``rtls-eval fit``.

        Raises
        ------
        KeyError
            Naming the figures this result has.
        """
        if name not in self._jobs:
            raise KeyError(f"no figure {name!r}; this result has: {', '.join(self._jobs)}")
        fig, fixed = self._jobs[name]()
        if not fixed:
            fig.set_layout_engine("constrained")
        _plt().close(fig)  # returned, not kept open: shown once where it is returned
        return fig

    def cdf(self, kind: str) -> Any:
        """The CDF of one kind's errors with their Gamma models."""
        return self.figure(f"cdf_{kind}")

    def ccdf(self, kind: str) -> Any:
        """The CCDF of one kind's errors with their Gamma models."""
        return self.figure(f"ccdf_{kind}")

    def scatter(self, kind: str) -> Any:
        """Positions around the GT points ("static") or along the route ("mobile")."""
        return self.figure(f"scatter_{kind}")

    def error_time(self) -> Any:
        """The walks' errors over time."""
        return self.figure("error_time_mobile")

    def model_checks(self, kind: str) -> Any:
        """QQ and PP plots of one kind's Gamma models."""
        return self.figure(f"model_checks_{kind}")

    def percentiles(self) -> Any:
        """Experimental vs model percentiles (Table 5)."""
        return self.figure("percentiles")


@register_view("tables")
def _tables(result: CampaignResult) -> Tables:
    return Tables(result)


@register_view("plots")
def _plots(result: CampaignResult) -> Plots:
    return Plots(result)


@register_view("campaign_dict")
def _campaign_dict(result: CampaignResult) -> dict[str, Any]:
    return campaign_document(result)


@register_view("configuration_dict")
def _configuration_dict(c: ConfigurationResult) -> dict[str, Any]:
    return configuration_entry(c)


@register_view("campaign_html")
def campaign_html(result: CampaignResult) -> str:
    """A campaign result in a notebook: Table 3, Table 4 (with models), the † notes and
    the count of warnings (every string escaped)."""
    name = html.escape(result.campaign.name)
    doc = document(result)
    parts = [f"<div class='rtls-eval'><p><b>{name}</b> — {len(result.configurations)} "
             f"configurations, engine {html.escape(result.engine)}, "
             f"{len(result.warnings)} warning(s)</p>",
             "<p>Table 3 — accuracy statistics [cm]</p>", to_html(table3(doc), 1)]
    if any(c.gamma is not None for c in result.configurations):
        parts += ["<p>Table 4 — Gamma error models</p>",
                  to_html(table4(doc), TABLE4_DECIMALS)]
    notes = [*table5_notes(doc), *table6_notes(doc)]
    notes += [f"{c.name}: no model ({c.fit_error})" for c in result.configurations
              if c.fit_error]
    if notes:
        parts.append("<ul>" + "".join(f"<li>† {html.escape(n)}</li>" for n in notes)
                     + "</ul>")
    parts.append("</div>")
    return "".join(parts)


@register_view("campaign_markdown")
def campaign_markdown(result: CampaignResult) -> str:
    """A campaign result as Markdown: Table 3 and the count of warnings."""
    return (f"**{result.campaign.name}** — {len(result.configurations)} configurations, "
            f"{len(result.warnings)} warning(s)\n\n"
            + to_markdown(table3(result), decimals=1, title="Table 3 — accuracy [cm]"))


@register_view("configuration_html")
def configuration_html(c: ConfigurationResult) -> str:
    """A configuration result in a notebook: its statistics [cm], the Gamma model with
    its 95% intervals, and its notes (escaped)."""
    st = c.stats
    rows = [("n", fmt_cell(c.n, 0)), ("mean [cm]", fmt_cell(100 * st.mean, 2)),
            ("median [cm]", fmt_cell(100 * st.median, 2)),
            ("SD [cm]", fmt_cell(100 * st.std, 2)), ("p90 [cm]", fmt_cell(100 * st.p90, 2)),
            ("max [cm]", fmt_cell(100 * st.max, 2))]
    g, ci = c.gamma, c.ci
    if g is not None:
        rows += [("Gamma shape α", fmt_cell(g.shape, 3)),
                 ("Gamma scale β [cm]", fmt_cell(100 * g.scale, 3))]
        if ci is not None:
            rows += [("α 95%", f"{fmt_cell(ci.shape[0], 3)} … {fmt_cell(ci.shape[1], 3)}"),
                     ("β 95% [cm]", f"{fmt_cell(100 * ci.scale[0], 3)} … "
                                    f"{fmt_cell(100 * ci.scale[1], 3)}")]
    elif c.fit_error:
        rows.append(("model", f"none: {c.fit_error}"))
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                   for k, v in rows)
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in c.notes)
    return (f"<div class='rtls-eval'><p><b>{html.escape(c.label)}</b> "
            f"({html.escape(c.kind)}, {html.escape(c.system)})</p><table>{body}</table>"
            + (f"<ul>{notes}</ul>" if notes else "") + "</div>")
