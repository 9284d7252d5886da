"""Figures of an accuracy study (the reference paper's Figs. 9-16), with matplotlib.

matplotlib is imported lazily (``import rtls_eval`` stays light). Every function takes an
optional Axes and returns the Axes it drew on; lengths are shown in centimetres as the paper
does.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import math
import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd

from rtls_eval.config import (
    Configuration,
    DeltaConfiguration,
    MobileConfiguration,
    StaticConfiguration,
)
from rtls_eval.engine.plan import read_reference, route_of
from rtls_eval.exceptions import OutputError
from rtls_eval.results import CampaignResult, ConfigurationResult, ErrorData

#: Colour of each system in scatter plots.
SYSTEM_COLOURS = {"uwb": "tab:blue", "cv": "tab:orange", "cv-uwb": "tab:purple"}
#: Colour cycle of the configurations in CDF plots.
CYCLE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _plt() -> Any:
    import matplotlib.pyplot as plt  # headless machines fall back to Agg by themselves

    return plt


def _ax(ax: Any, size: tuple[float, float] = (6.5, 4.5)) -> Any:
    if ax is None:
        _, ax = _plt().subplots(figsize=size)
    return ax


def colours(n: int) -> list[Any]:
    """n distinct colours: the usual cycle up to six, then evenly spaced on a qualitative
    20-colour map, then on a continuous one (no colour repeats)."""
    if n <= len(CYCLE):
        return list(CYCLE[:n])
    plt = _plt()
    if n <= 20:
        cmap = plt.get_cmap("tab20")
        return [cmap(i) for i in range(n)]
    cmap = plt.get_cmap("turbo")
    return [cmap(v) for v in np.linspace(0.05, 0.95, n)]


#: A position's dot in the scatters: diameter and edge width [pt] (matplotlib's scatter
#: with an area of 2 pt^2 and its default edge of the face's colour).
SCATTER_MARKER_PT = math.sqrt(2.0)
SCATTER_EDGE_PT = 1.5

#: GT points labelled in a scatter at most (the rest are in the per-point tables).
MAX_POINT_LABELS = 30

#: Height of the titles of :func:`save_figures`' panels, in axes fraction
#: (``axes.titley``). Fixed, it spares matplotlib's search of every x tick label for one
#: above the axes (a quarter of a panel's drawing); none is.
TITLE_Y = 1.0

#: zlib level of the PNG files: 3 encodes a quarter faster than the default 6, and the
#: files are at most a tenth larger.
PNG_COMPRESSION = 3

#: Beyond this many decades a CCDF's minor grid is at 2 and 5 of each decade, not at 2-9
#: (eight lines a decade over seven decades are a blur, and a tenth of the figure's time).
MINOR_125_DECADES = 4.0

#: Ticks of the PP plots' probability axes.
PROBABILITY_TICKS = (0.0, 0.25, 0.5, 0.75, 1.0)

#: Beyond this multiple of the 99 % the CDF axis stops; the points beyond are marked (a
#: Gamma's largest of 10^6 values lies within 3 times its 99 %).
ROBUST_LIMIT = 4.0


#: Rows of a configuration's positions (scatters) and of a walk's error series (error
#: against time) drawn at most: an even sample beyond (every value was used for the
#: numbers).
MAX_DRAWN_POINTS = 20_000

#: Points of a QQ or PP plot at most (evenly spaced ranks).
QQ_POINTS = 2000

#: Ranks of the ECDF drawn at most: evenly spaced (a step of the CDF's linear axis) ...
ECDF_LINEAR_RANKS = 4000
#: ... and geometrically spaced towards the largest value (a step of the CCDF's log axis).
ECDF_TAIL_RANKS = 2000


def model_colour(colour: Any) -> tuple[float, float, float]:
    """The colour of a model's curve: its data's colour, darkened to half (so each model
    keeps its configuration's hue and still stands out above the data)."""
    from matplotlib.colors import to_rgb

    r, g, b = to_rgb(colour)
    return (0.5 * r, 0.5 * g, 0.5 * b)


def ecdf_ranks(n: int) -> np.ndarray:
    """The 0-based ranks of ``n`` sorted values that an ECDF or CCDF figure draws.

    All of them up to ``ECDF_LINEAR_RANKS + ECDF_TAIL_RANKS``; beyond, evenly spaced ranks
    (consecutive ones at most n / 3999 apart: a tenth of a pixel of a linear probability
    axis) joined with ranks whose count of larger values, n - k, is geometrically spaced
    (consecutive ones at most 2 % apart up to 10^9 values, under a pixel of a log axis; the
    last hundred or so values are all drawn). Evenly spaced ranks alone drew the CCDF's
    tail as a false plateau: at 4.85 x 10^6 values the last step spanned 1,213 values,
    from 2.5e-4 to 1e-5.
    """
    if n <= ECDF_LINEAR_RANKS + ECDF_TAIL_RANKS:
        return np.arange(n)
    linear = np.linspace(0, n - 1, ECDF_LINEAR_RANKS).astype(np.int64)
    larger = np.rint(np.geomspace(1, n, ECDF_TAIL_RANKS)).astype(np.int64)
    return np.unique(np.concatenate([linear, n - larger]))


def _p99_rank(n: int) -> int:
    """The rank of the 99 % of ``n`` sorted values (the CDF axis's limit)."""
    return int(0.99 * (n - 1))


def _top_ranks(n: int) -> np.ndarray:
    """The ranks of the largest thousand values (counted beyond the CDF axis)."""
    return np.arange(max(0, n - 1000), n)


def _qq_ranks(n: int, n_max: int) -> np.ndarray:
    """Evenly spaced ranks of a QQ or PP plot, at most ``n_max``."""
    return np.unique(np.linspace(0, n - 1, min(n_max, n)).astype(int))


def _even_sample(size: int, max_points: int) -> np.ndarray | None:
    """Evenly spaced indices of ``max_points`` of ``size`` rows to draw, or None (all)."""
    return np.linspace(0, size - 1, max_points).astype(int) if size > max_points else None


def _title(c: ConfigurationResult) -> str:
    return f"{c.label} ({c.configuration.heading.lower()})"


def cdf_plot(configs: Sequence[ConfigurationResult], ax: Any = None, *, ccdf: bool = False,
             logx: bool = False, model: bool = True) -> Any:
    """Empirical CDF (or CCDF) of each configuration's errors with its Gamma model dashed
    (paper Figs. 13, 14, 16)."""
    ax = _ax(ax)
    cols = colours(len(configs))
    n_max = max((c.n for c in configs), default=1)
    robust = 0.0  # the CDF axis: the bulk, with gross errors marked at the edge
    beyond: list[tuple[Any, int]] = []
    for i, c in enumerate(configs):
        col = cols[i]
        n = c.n
        k = ecdf_ranks(n)
        x = c.order_stats(k) * 100
        # CCDF as P(error >= x_(k)) = (n - k) / n: the largest error sits at 1/n, not at 0
        y = (n - k) / n if ccdf else (k + 1) / n
        ax.step(x, y, where="post", color=col, lw=1.6, label=f"{_title(c)}, n = {c.n}")
        p99 = float(c.order_stats(np.array([_p99_rank(n)]))[0]) * 100
        lim = ROBUST_LIMIT * p99
        robust = max(robust, min(float(x[-1]), lim) if lim > 0 else float(x[-1]))
        if x[-1] > lim > 0:
            beyond.append((col, int(np.count_nonzero(c.order_stats(_top_ranks(n)) * 100
                                                     > lim))))
        if model and c.gamma is not None:
            grid = np.linspace(max(x[0] * 0.5, 1e-3) if logx else 0, x[-1] * 1.05, 400)
            fm = c.gamma.cdf(grid / 100)
            ym = 1 - fm if ccdf else fm
            if ccdf:  # the model below 1/n says nothing the data can check
                ym = np.where(ym >= 0.5 / n, ym, np.nan)
            # above the data, darker and with a white halo: a misfit shows where the two
            # part, not only in the far tail
            from matplotlib import patheffects

            ax.plot(grid, ym, "--", color=model_colour(col), lw=1.3, zorder=3,
                    path_effects=[patheffects.withStroke(linewidth=2.6, foreground="white")],
                    label=f"Gamma α = {c.gamma.shape:.2f}, β = {c.gamma.scale * 100:.2f} cm")
    if logx:
        ax.set_xscale("log")
    if ccdf:
        ax.set_yscale("log")
        ax.set_ylim(0.5 / max(n_max, 1), 1.5)  # each curve stops at its own 1/n
        if math.log10(3 * max(n_max, 1)) > MINOR_125_DECADES:  # a readable minor grid
            from matplotlib.ticker import LogLocator

            ax.yaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.set_ylabel("P(error ≥ x)")
    else:
        ax.set_ylabel("P(error ≤ x)")
        ax.set_ylim(0, 1.01)
        if beyond and not logx:
            ax.set_xlim(0, robust * 1.05)
            for j, (col, cnt) in enumerate(beyond):  # above the bulk's plateau
                ax.annotate(f"{cnt} beyond ▶", xy=(robust * 1.04, 0.93 - 0.055 * j),
                            color=col, fontsize=7, ha="right", va="top",
                            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                                  "alpha": 0.8})
    delta = all(isinstance(c.configuration, DeltaConfiguration) for c in configs)
    ax.set_xlabel("CV–UWB difference Δ [cm]" if delta else "error x [cm]")
    ax.grid(alpha=0.3, which="both")
    if len(configs) > 6:  # many curves: the legend beside the axes, not over them
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        # where no curve goes: a CDF rises from the lower left, a CCDF falls from the upper left
        ax.legend(fontsize=7, loc="upper right" if ccdf else "lower right")
    return ax


def spatial_scatter(result: CampaignResult, configs: Sequence[ConfigurationResult],
                    ax: Any = None, *, route: bool = True,
                    max_points: int = MAX_DRAWN_POINTS) -> Any:
    """Raw positions around the GT points, one colour per system, GT labels and the walked
    route (paper Figs. 9, 10, 12, 15)."""
    from matplotlib.lines import Line2D  # matplotlib: only when drawing

    ax = _ax(ax, (6.5, 7.5))
    handles = []
    palette = colours(len(configs))
    for i, c in enumerate(configs):
        d = c.errors.positions
        rows = _even_sample(len(d), max_points)
        if rows is not None:  # thin for the picture only (every value was used)
            d = d.iloc[rows]
        unique_systems = len({x.system for x in configs}) == len(configs)
        col = (SYSTEM_COLOURS.get(c.system, palette[i]) if unique_systems else palette[i])
        # one marker line, not a scatter collection: the same dots, drawn faster
        ax.plot(d["x_m"].to_numpy(), d["y_m"].to_numpy(), "o", ms=SCATTER_MARKER_PT,
                mew=SCATTER_EDGE_PT, alpha=0.25, color=col, rasterized=True)
        handles.append(Line2D([], [], ls="", marker="o", ms=5, color=col,
                              label=f"{_title(c)}, n = {c.n}"))
        if route and _draw_reference(result, c, ax, col, max_points):
            handles.append(Line2D([], [], color=col, lw=1.0, ls="--",
                                  label=f"reference of {c.label}"))
    pts = result.points
    if route:
        for mo in result.campaign.mobile:
            if mo.route is not None and any(c.name == mo.name for c in configs):
                r = route_of(mo, pts)
                ax.plot(r.xy_m[:, 0], r.xy_m[:, 1], "-", color="k", lw=0.8, alpha=0.7)
                handles.append(Line2D([], [], color="k", lw=0.8, label="GT route"))
                break
    many = len(pts) > MAX_POINT_LABELS
    step = -(-len(pts) // MAX_POINT_LABELS) if many else 1
    if len(pts):  # a legend entry only for what is drawn
        ax.plot(pts["x_m"], pts["y_m"], "o", mfc="none", mec="k", ms=4 if many else 7)
        handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="k", ms=7,
                              label="GT points" + (f" (1 in {step} labelled; all in the "
                                                   "per-point table)" if many else "")))
    for _, p in pts.iloc[::step].iterrows():  # readable: at most MAX_POINT_LABELS labels
        ax.annotate(p["point"], (p["x_m"], p["y_m"]), xytext=(6, -3),
                    textcoords="offset points", fontsize=8 if not many else 6)
    anchors = source_anchors(result, configs)
    if anchors is not None:
        ax.plot(anchors["x_m"], anchors["y_m"], "^", color="0.25", ms=7, mfc="gold",
                zorder=4)
        handles.append(Line2D([], [], ls="", marker="^", color="0.25", mfc="gold", ms=7,
                              label=f"anchors ({len(anchors)})"))
        for _, a in anchors.iterrows():
            ax.annotate(str(a["anchor"]), (a["x_m"], a["y_m"]), xytext=(5, 4),
                        textcoords="offset points", fontsize=7, color="0.25")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(handles=handles, fontsize=7, loc="upper left")
    return ax


#: Bias arrows of the floor map are drawn this many times their length.
BIAS_ARROW_SCALE = 5.0


def floor_map(result: CampaignResult, c: ConfigurationResult, ax: Any = None) -> Any:
    """The floor plan of one static configuration: each GT point with a circle of its CE95
    (the 95th percentile of its errors, to scale) coloured by its mean error, its bias as an
    arrow (:data:`BIAS_ARROW_SCALE` times its length), the camera regions and the best
    camera of each point (Algorithm 1, from the source's calibration), the walked routes and
    the anchors."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Ellipse, Polygon

    ax = _ax(ax, (6.5, 7.5))
    pts = result.points.set_index("point")
    stats = {p: st for p, st in c.points.items() if st.n and p in pts.index}
    means = np.array([100 * st.mean for st in stats.values()]) if stats else np.zeros(1)
    norm = Normalize(vmin=0.0, vmax=max(float(means.max()), 1e-9))
    cmap = colormaps["viridis"]
    handles: list[Any] = []
    cams = result.campaign.cameras
    region_colours = dict(zip(sorted({r.camera for r in (cams.regions if cams else ())}),
                              colours(len(cams.regions) if cams else 0), strict=False))
    for reg in cams.regions if cams else ():
        col = region_colours[reg.camera]
        patch: Any
        if reg.polygon is not None:
            patch = Polygon(reg.polygon, closed=True, fc=col, ec=col, alpha=0.12)
        else:
            assert reg.centre is not None and reg.semi_axes is not None
            patch = Ellipse(reg.centre, 2 * reg.semi_axes[0], 2 * reg.semi_axes[1],
                            angle=reg.angle_deg, fc=col, ec=col, alpha=0.12)
        ax.add_patch(patch)
    for cam, col in region_colours.items():
        handles.append(Line2D([], [], ls="", marker="s", ms=8, color=col, alpha=0.4,
                              label=f"region of camera {cam}"))
    for p, st in stats.items():
        x, y = float(pts.at[p, "x_m"]), float(pts.at[p, "y_m"])
        col = cmap(norm(100 * st.mean))
        ax.add_patch(Circle((x, y), st.p95, fc=col, ec="k", lw=0.6, alpha=0.45))
        if math.isfinite(st.bias_x) and math.isfinite(st.bias_y):
            ax.annotate("", xy=(x + BIAS_ARROW_SCALE * st.bias_x,
                                y + BIAS_ARROW_SCALE * st.bias_y), xytext=(x, y),
                        arrowprops={"arrowstyle": "->", "color": "crimson", "lw": 1.1})
    if stats:
        handles.append(Line2D([], [], ls="", marker="o", ms=10, mfc=cmap(0.6), mec="k",
                              alpha=0.5, label="CE95 of a point (to scale)"))
        handles.append(Line2D([], [], color="crimson", lw=1.1,
                              label=f"bias (x {BIAS_ARROW_SCALE:g})"))
    best = _best_cameras(result, c)
    for p in pts.index:
        x, y = float(pts.at[p, "x_m"]), float(pts.at[p, "y_m"])
        text = p + (f"\n{best[p]}" if best.get(p) else "")
        ax.plot([x], [y], "k+", ms=6)
        ax.annotate(text, (x, y), xytext=(5, -10), textcoords="offset points", fontsize=7)
    if best:
        handles.append(Line2D([], [], ls="", marker="", label="point name / best camera"))
    for mo in result.campaign.mobile:
        if mo.route is not None:
            r = route_of(mo, result.points)
            ax.plot(r.xy_m[:, 0], r.xy_m[:, 1], "-", color="0.4", lw=0.8)
            handles.append(Line2D([], [], color="0.4", lw=0.8, label="GT route"))
            break
    anchors = source_anchors(result, result.configurations)
    if anchors is not None:
        ax.plot(anchors["x_m"], anchors["y_m"], "^", color="0.25", ms=7, mfc="gold")
        handles.append(Line2D([], [], ls="", marker="^", color="0.25", mfc="gold", ms=7,
                              label=f"anchors ({len(anchors)})"))
    sm = __import__("matplotlib.cm", fromlist=["ScalarMappable"]).ScalarMappable(
        norm=norm, cmap=cmap)
    ax.figure.colorbar(sm, ax=ax, shrink=0.45, pad=0.02, label="mean error of the point [cm]")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Floor map: {_title(c)}", fontsize=10)
    ax.grid(alpha=0.3)
    if handles:  # beside the plan (left of it; the colour bar on its right): the plan stays clear
        ax.legend(handles=handles, fontsize=7, loc="upper right", bbox_to_anchor=(-0.22, 1.0))
    return ax


def _best_cameras(result: CampaignResult, c: ConfigurationResult) -> dict[str, str]:
    """Point -> the best camera of Algorithm 1, from the calibration of ``c``'s source (or
    of the campaign's first source with one)."""
    from rtls_eval.camera import Calibration

    name = str(getattr(c.configuration, "source", ""))
    specs = [result.campaign.sources[name]] if name in result.campaign.sources else []
    specs += list(result.campaign.sources.values())
    for spec in specs:
        if spec.cameras is not None and spec.cameras.is_file():
            return {str(k): str(v) for k, v in Calibration.from_json(spec.cameras).best().items()
                    if v}
    return {}


def source_anchors(result: CampaignResult, configs: Sequence[ConfigurationResult]
                   ) -> pd.DataFrame | None:
    """The anchors of the range or TDoA sources (an ``anchors`` file) of ``configs``, or
    None when they have none."""
    from rtls_eval.engine.plan import campaign_anchors

    names = [n for c in configs if (n := getattr(c.configuration, "source", None))]
    return campaign_anchors(result.campaign, names)


def _draw_reference(result: CampaignResult, c: ConfigurationResult, ax: Any, colour: str,
                    max_points: int) -> bool:
    """Draw the reference trajectory a mobile configuration was compared with (the bodies
    its ids were matched to); False when it has none."""
    spec = c.configuration
    if not isinstance(spec, MobileConfiguration) or spec.reference is None:
        return False
    traj = read_reference(spec.reference)
    if "id" in traj.columns:
        used = {(spec.match or {}).get(i, i) for i in c.ids}
        groups = [g for b, g in traj.groupby("id", observed=True) if str(b) in used]
    else:
        groups = [traj]
    for g in groups:
        rows = _even_sample(len(g), max_points)
        if rows is not None:  # thinned for the picture only
            g = g.iloc[rows]
        ax.plot(g["x_m"], g["y_m"], "--", color=colour, lw=1.0, alpha=0.9)
    return bool(groups)


def qq_plot(c: ConfigurationResult, ax: Any = None, *, n_max: int = QQ_POINTS) -> Any:
    """Empirical quantiles against the fitted Gamma model's quantiles."""
    ax = _ax(ax, (4.5, 4.5))
    assert c.gamma is not None, "fit the configuration first"
    n = c.n
    idx = _qq_ranks(n, n_max)
    x = c.order_stats(idx)
    mq = c.gamma.ppf((idx + 0.5) / n) * 100
    # the values the model was fitted to, under the configuration's small-values policy:
    # raised to the floor, or the censored ones (the lowest ranks) not drawn
    rule = c.small_values
    label = "data"
    if rule.floor_m:
        x = np.maximum(x, rule.floor_m)
    elif rule.threshold_m is not None:
        seen = x >= rule.threshold_m
        if not seen.all():
            label = (f"data ({int(np.count_nonzero(~seen))} of {idx.size} drawn below "
                     f"{100 * rule.threshold_m:g} cm censored)")
            x, mq = x[seen], mq[seen]
    ax.plot(mq, x * 100, ".", ms=3, label=label)
    lim = [0, max(mq.max(), x[-1] * 100) * 1.05]
    ax.plot(lim, lim, "k--", lw=1, label="y = x")
    ax.set_xlabel("Gamma model quantile [cm]")
    ax.set_ylabel("empirical quantile [cm]")
    ax.set_title(f"QQ: {_title(c)}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def pp_plot(c: ConfigurationResult, ax: Any = None, *, n_max: int = QQ_POINTS) -> Any:
    """Empirical CDF against the model CDF at the sample points (the paper's GOF is the
    mean squared vertical distance of this plot from the diagonal)."""
    ax = _ax(ax, (4.5, 4.5))
    assert c.gamma is not None, "fit the configuration first"
    n = c.n
    idx = _qq_ranks(n, n_max)
    ax.plot(c.gamma.cdf(c.order_stats(idx)), (idx + 1) / n, ".", ms=3,
            label=f"data (GOF {c.gamma.gof_mse:.1e})")
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="y = x")
    ax.set_xticks(PROBABILITY_TICKS)  # fixed: no locator search, no ticks beyond [0, 1]
    ax.set_yticks(PROBABILITY_TICKS)
    ax.set_xlabel("Gamma model CDF")
    ax.set_ylabel("empirical CDF")
    ax.set_title(f"PP: {_title(c)}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def percentiles_plot(result: CampaignResult, ax: Any = None) -> Any:
    """Table 5 as a plot: experimental vs model percentiles per configuration [cm]."""
    ax = _ax(ax, (8, 4.5))
    cfgs = [c for c in result.configurations if c.gamma is not None]
    levels = sorted({lv for c in cfgs for lv in c.levels})
    x = np.arange(len(cfgs))
    w = 0.8 / (2 * len(levels))
    for j, lv in enumerate(levels):
        e = [c.percentile_pairs()[lv][0] * 100 for c in cfgs]
        m = [c.percentile_pairs()[lv][1] * 100 for c in cfgs]
        off = (2 * j - len(levels)) * w
        ax.bar(x + off, e, w, color=CYCLE[j % 6], label=f"{lv:g}% experimental")
        ax.bar(x + off + w, m, w, color=CYCLE[j % 6], alpha=0.45, hatch="//",
               label=f"{lv:g}% Gamma model")
    ax.set_xticks(x, [_title(c) for c in cfgs], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("percentile of the error [cm]")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=2)
    return ax


def error_time_plot(configs: Sequence[ConfigurationResult], axes: Any = None, *,
                    max_points: int = MAX_DRAWN_POINTS) -> Any:
    """Error against time of walks, one panel each (the first diagnostic of a walk: drift,
    dropouts, bursts of NLOS); thinned to ``max_points`` for the picture."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(len(configs), 1, figsize=(8, 1.9 * len(configs) + 0.6),
                               squeeze=False, sharex=False)
        axes = axes[:, 0]
    cols = colours(len(configs))
    for ax, c, col in zip(axes, configs, cols, strict=True):
        d = c.errors.rows
        if d is None or "t_s" not in d.columns:
            ax.set_axis_off()
            continue
        t, e = d["t_s"].to_numpy(), d[c.value_column].to_numpy() * 100
        k = _even_sample(t.size, max_points)
        if k is not None:
            t, e = t[k], e[k]
        ax.plot(t - t[0], e, ".", ms=1.5, color=col, rasterized=True)
        ax.set_ylabel("error [cm]")
        ax.set_title(_title(c), fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since the first sample [s]")
    return axes


def _y_label_room_in(ax: Any) -> float:
    """Room left of ``ax`` for its y tick labels and y label [in], from the labels its
    locator and formatter give now (no tick artists are made, no layout pass is run)."""
    import matplotlib as mpl
    from matplotlib.font_manager import FontProperties

    fig = ax.figure
    canvas = fig.canvas  # Agg and its kin measure text; any other has the figure's
    renderer = canvas.get_renderer() if hasattr(canvas, "get_renderer") else fig._get_renderer()
    lo, hi = sorted(ax.get_ylim())
    ticks = [t for t in ax.yaxis.get_major_locator()() if lo <= t <= hi]
    labels = ax.yaxis.get_major_formatter().format_ticks(ticks)
    prop = FontProperties(size=mpl.rcParams["ytick.labelsize"])
    widest = max((renderer.get_text_width_height_descent(t, prop, ismath=False)[0]
                  for t in labels), default=0.0) / fig.dpi
    label = ax.yaxis.label
    _, height, _ = renderer.get_text_width_height_descent(
        label.get_text() or "x", label.get_fontproperties(), ismath=False)
    points = (mpl.rcParams["ytick.major.size"] + mpl.rcParams["ytick.major.pad"]
              + mpl.rcParams["axes.labelpad"])
    return widest + height / fig.dpi + points / 72 + 0.08


def _row_margins(fig: Any, axes: list[Any], *, right_in: float = 0.1,
                 bottom_in: float = 0.6, top_in: float = 0.35) -> None:
    """Margins of a row of panels with x and y labels and a title, set once from their y
    tick labels' widths: a layout engine would measure every artist of every panel in
    a draw of its own (a third of the static scatter's time)."""
    width, height = fig.get_size_inches()
    rooms = [_y_label_room_in(ax) for ax in axes]
    gap = max(rooms[1:], default=0.0) + 0.15
    panel = (width - rooms[0] - right_in - gap * (len(axes) - 1)) / len(axes)
    fig.subplots_adjust(left=rooms[0] / width, right=1 - right_in / width,
                        bottom=bottom_in / height, top=1 - top_in / height,
                        wspace=gap / panel)


@contextlib.contextmanager
def _old_objects_frozen() -> Iterator[None]:
    """Keep the objects that exist now out of the garbage collector's full passes while
    figures are drawn.

    matplotlib allocates tens of thousands of objects per figure, so full collections run
    often, and each one walks every object the process holds (the result, pandas, the
    modules): a tenth of the drawing time. The objects are unfrozen afterwards; nothing is
    done when the caller has frozen objects of its own.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


#: Figures below which :func:`save_figures` draws everything itself (a second process
#: takes a second or so to start: the cost of about three figures, here).
WORKER_MIN_FIGURES = 6
#: Figures the second process's start costs (its imports and first figure, here): it takes
#: that many fewer than this one.
WORKER_START_FIGURES = 4
#: The second process is a fork of this one (Linux): it starts in milliseconds with
#: everything imported and the result in memory (shared, copy on write), so it takes half
#: of the figures, and two figures are enough to share. Elsewhere (macOS, where a fork may
#: not use the system's frameworks, and Windows) it is a new interpreter,
#: ``python -m rtls_eval.output.figure_worker``, sent :func:`figure_data`'s copy.
FORK_WORKER = sys.platform.startswith("linux") and hasattr(os, "fork")


def save_figures(result: CampaignResult, out_dir: str | Path, *, svg: bool = False,
                 processes: int = 1, room: Callable[[bool], bool] | None = None
                 ) -> list[Path]:
    """Write the study's figures (PNG, and SVG with ``svg``) into ``out_dir``.

    Files: ``cdf_<kind>.png`` per configuration kind, ``ccdf_<kind>.png``, ``scatter_<kind>``
    for static and mobile, ``error_time_mobile.png`` (error against time of each walk),
    ``model_checks_<kind>.png`` (QQ over PP of each fitted configuration of a kind) and
    ``percentiles.png``.

    Parameters
    ----------
    result
        The evaluated campaign.
    out_dir
        Folder of the figures (made if missing).
    svg
        SVG files too.
    processes
        2: a second process draws some of the figures while this one draws the rest
        (matplotlib draws on one core): a fork of this one where :data:`FORK_WORKER`, else
        ``python -m rtls_eval.output.figure_worker`` with :func:`figure_data`'s copy of
        the result. The files are byte for byte those one process writes. 1 (or too few
        figures to share): all here.
    room
        Asked, once what the figures draw is made and just before the second process
        starts, whether one may start (its argument: whether it is a fork); False: all
        drawn here. None: it starts.

    Returns
    -------
    list of Path
        The files, in drawing order.

    Raises
    ------
    OutputError
        The second process failed (its last line of error says why).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [name for name, _ in _figure_jobs(result)]
    theirs = _worker_share(names, forked=FORK_WORKER) if processes > 1 else []
    worker: _ForkedWorker | _FigureWorker | None = None
    # what the second process draws, made once here whichever kind starts: a fork then
    # computes nothing of the samples (a sorted copy of each configuration's errors in
    # both processes was 0.18 GB at 10^7 without models), and the room is judged with it
    data = figure_data(result) if theirs else result
    if theirs and FORK_WORKER:
        worker = _ForkedWorker.start(data, out, svg, theirs, room)
    if theirs and worker is None:  # no fork here, or it had no room (then neither has
        worker = _FigureWorker.start(data, out, svg, theirs, room)  # this larger one)
    if worker is None:  # none asked for, or none could start: all drawn here
        theirs = []
    try:
        skip = set(theirs)
        mine = draw_figures(result, out, svg=svg, names=[n for n in names if n not in skip])
        drawn = {p: p for p in mine}
        if worker is not None:
            theirs_written = worker.wait()
            want = {out / f"{n}.{ext}" for n in theirs for ext in
                    (("png", "svg") if svg else ("png",))}
            if set(theirs_written) != want:
                raise OutputError(f"the figure worker wrote {len(set(theirs_written) & want)} "
                                  f"of its {len(want)} figure files")
            drawn.update({p: p for p in theirs_written})
    except BaseException:
        if worker is not None:
            worker.kill()
        raise
    order = {n: k for k, n in enumerate(names)}
    return sorted(drawn, key=lambda p: (order[p.stem], p.suffix != ".png"))


def draw_figures(result: CampaignResult, out: Path, *, svg: bool = False,
                 names: Sequence[str] | None = None) -> list[Path]:
    """Draw the figures of :func:`save_figures` named ``names`` (all: None) into ``out``,
    in one process; returns the files written."""
    import matplotlib as mpl

    plt = _plt()
    wanted = None if names is None else set(names)
    written: list[Path] = []
    with _old_objects_frozen(), mpl.rc_context({"axes.titley": TITLE_Y}):
        for name, job in _figure_jobs(result):
            if wanted is not None and name not in wanted:
                continue
            fig, fixed = job()
            if not fixed:  # laid out in the one draw of savefig
                fig.set_layout_engine("constrained")
            for ext in ("png", "svg") if svg else ("png",):
                p = out / f"{name}.{ext}"
                fig.savefig(p, dpi=110, **({"pil_kwargs": {"compress_level": PNG_COMPRESSION}}
                                           if ext == "png" else {}))
                written.append(p)
            plt.close(fig)
    return written


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0)) or 1
    return os.cpu_count() or 1


def _worker_share(names: list[str], *, forked: bool = False) -> list[str]:
    """The figures the second process draws: every other one from the last (the model
    checks, among the costliest); half of them when it is a fork (:data:`FORK_WORKER`),
    fewer otherwise, as a new interpreter starts later."""
    if forked:
        return names[::-1][::2][:len(names) // 2]
    if len(names) < WORKER_MIN_FIGURES:
        return []
    count = (len(names) - WORKER_START_FIGURES) // 2
    return names[::-1][::2][:count]


Job = Callable[[], tuple[Any, bool]]


def _figure_jobs(result: CampaignResult) -> list[tuple[str, Job]]:
    """The figures of :func:`save_figures`, by file name, in drawing order: each job draws
    its figure and returns it with whether its layout is fixed (else constrained)."""
    plt = _plt
    jobs: list[tuple[str, Job]] = []
    by_type: dict[type[Configuration], list[ConfigurationResult]] = {}
    for c in result.configurations:
        by_type.setdefault(type(c.configuration), []).append(c)

    def cdf(kind: type[Configuration], cfgs: list[ConfigurationResult], cc: bool
            ) -> tuple[Any, bool]:
        fig, ax = plt().subplots(figsize=(6.5, 4.5))
        cdf_plot(cfgs, ax, ccdf=cc)
        what = ("CV–UWB differences" if issubclass(kind, DeltaConfiguration)
                else f"{kind.kind} errors")
        ax.set_title(f"{'CCDF' if cc else 'CDF'} of the {what} with Gamma models", fontsize=10)
        return fig, False

    def scatter_static(cfgs: list[ConfigurationResult]) -> tuple[Any, bool]:
        # one panel per configuration (paper Figs. 9, 10, 12)
        fig, axes = plt().subplots(1, len(cfgs), figsize=(4.2 * len(cfgs), 7.5),
                                   squeeze=False)
        for ax, c in zip(axes[0], cfgs, strict=True):
            spatial_scatter(result, [c], ax)
            ax.set_title(_title(c), fontsize=10)
        _row_margins(fig, list(axes[0]))
        return fig, True

    def scatter_mobile(cfgs: list[ConfigurationResult]) -> tuple[Any, bool]:
        # all systems over the route (paper Fig. 15)
        fig, ax = plt().subplots(figsize=(5.5, 7.5))
        spatial_scatter(result, cfgs, ax)
        ax.set_title("Mobile positions, the GT route and the references", fontsize=10)
        return fig, False

    def error_time(walks: list[ConfigurationResult]) -> tuple[Any, bool]:
        return error_time_plot(walks)[0].figure, False

    def model_checks(checked: list[ConfigurationResult]) -> tuple[Any, bool]:
        # QQ over PP, one column per configuration
        fig, axes = plt().subplots(2, len(checked), figsize=(3.2 * len(checked), 6.4),
                                   squeeze=False)
        for j, c in enumerate(checked):
            qq_plot(c, axes[0, j])
            pp_plot(c, axes[1, j])
        # a grid of like panels: fixed margins (a layout engine measures every tick label
        # of every panel, most of the figure's cost)
        fig.subplots_adjust(left=0.9 / fig.get_figwidth(), right=0.99, bottom=0.09, top=0.95,
                            wspace=0.32, hspace=0.38)
        return fig, True

    def floor(c: ConfigurationResult) -> tuple[Any, bool]:
        fig, ax = plt().subplots(figsize=(8.5, 7.5))
        floor_map(result, c, ax)
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=0.95)
        return fig, True

    def percentiles() -> tuple[Any, bool]:
        fig, ax = plt().subplots(figsize=(8, 4.5))
        percentiles_plot(result, ax)
        ax.set_title("Experimental vs Gamma-model percentiles (Table 5)", fontsize=10)
        return fig, False

    for kind, cfgs in by_type.items():
        for cc in (False, True):
            jobs.append((f"{'ccdf' if cc else 'cdf'}_{kind.kind}",
                         functools.partial(cdf, kind, cfgs, cc)))
        if issubclass(kind, StaticConfiguration):
            jobs.append(("scatter_static", functools.partial(scatter_static, cfgs)))
        elif issubclass(kind, MobileConfiguration):
            jobs.append(("scatter_mobile", functools.partial(scatter_mobile, cfgs)))
            walks = [c for c in cfgs if c.errors.rows is not None]
            if walks:
                jobs.append(("error_time_mobile", functools.partial(error_time, walks)))
    for kind, cfgs in by_type.items():
        checked = [c for c in cfgs if c.gamma is not None]
        if checked:
            jobs.append((f"model_checks_{kind.kind}",
                         functools.partial(model_checks, checked)))
    if any(c.gamma is not None for c in result.configurations):
        jobs.append(("percentiles", percentiles))
    mapped = [c for c in by_type.get(StaticConfiguration, []) if c.points]
    if mapped and len(result.points):  # the floor map of the first static configuration
        jobs.append(("floor_map", functools.partial(floor, mapped[0])))
    return jobs


@dataclass(frozen=True)
class DrawnErrors:
    """What the figures draw of a configuration's errors: the order statistics at the
    ranks they draw, the percentiles of its levels, and an even sample of its positions
    and of its walk series (as many rows as the figures draw). :func:`figure_data` makes
    it; it answers the figures' questions and no other (a figure asking for a rank that
    is not kept raises KeyError, so the copy can never draw something else)."""

    n: int
    min_error_m: float | None
    n_floored: int
    bin_width_m: float
    frame: pd.DataFrame | None
    positions: pd.DataFrame
    note: str
    ranks: np.ndarray
    values: np.ndarray
    percentiles: Mapping[float, float]

    def order_stats(self, ranks: Any) -> np.ndarray:
        """Sorted magnitudes at 0-based ``ranks`` [m] (those the figures draw)."""
        r = np.asarray(ranks, dtype=np.int64)
        at = np.minimum(np.searchsorted(self.ranks, r), max(self.ranks.size - 1, 0))
        if r.size and (self.ranks.size == 0 or np.any(self.ranks[at] != r)):
            raise KeyError("the figures' copy of the errors keeps only the ranks they draw")
        return self.values[at]

    @property
    def rows(self) -> pd.DataFrame | None:
        """The drawn walk series (:attr:`frame`: nothing is kept once per GT point)."""
        return self.frame

    point_columns = None

    def percentile(self, levels: Any) -> np.ndarray:
        """Percentiles at the configuration's levels [%] [m]."""
        return np.array([self.percentiles[float(lv)] for lv in np.atleast_1d(levels)])


def drawn_ranks(n: int) -> np.ndarray:
    """The 0-based ranks of ``n`` sorted values that the figures draw: the ECDF's
    (:func:`ecdf_ranks`), the 99 % (the CDF axis's limit), the largest thousand (the count
    beyond it) and the QQ and PP plots' :data:`QQ_POINTS`."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    parts = [ecdf_ranks(n), np.array([_p99_rank(n)]), _top_ranks(n), _qq_ranks(n, QQ_POINTS)]
    return np.unique(np.concatenate(parts).astype(np.int64))


def _even_rows(d: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """``columns`` of ``d`` at the rows the figures draw (all, or an even sample)."""
    d = d[[c for c in columns if c in d.columns]]
    rows = _even_sample(len(d), MAX_DRAWN_POINTS)
    return d if rows is None else d.iloc[rows]


def figure_data(result: CampaignResult) -> CampaignResult:
    """A copy of ``result`` with what its figures draw and no more (each configuration's
    errors as :class:`DrawnErrors`): megabytes where the result holds gigabytes, for the
    process that draws some of the figures. Drawn from it, the figures are the same."""
    configs = []
    for c in result.configurations:
        e = c.errors
        ranks = drawn_ranks(c.n)
        frame = None
        if e.rows is not None:
            frame = _even_rows(e.rows, ["t_s", c.value_column])
        drawn = DrawnErrors(
            n=e.n, min_error_m=e.min_error_m, n_floored=e.n_floored,
            bin_width_m=e.bin_width_m, frame=frame,
            positions=_even_rows(e.positions, ["x_m", "y_m"]), note=e.note, ranks=ranks,
            values=e.order_stats(ranks) if ranks.size else np.zeros(0),
            percentiles=dict(zip((float(lv) for lv in c.levels),
                                 (float(v) for v in e.percentile(list(c.levels))), strict=True))
            if c.levels else {})
        configs.append(dataclasses.replace(c, errors=cast(ErrorData, drawn)))
    return dataclasses.replace(result, configurations=tuple(configs))


def _worker_command() -> list[str]:
    """The command line of :func:`save_figures`' second process."""
    return [sys.executable, "-m", "rtls_eval.output.figure_worker"]


#: Bytes of a forked worker's error message kept (its last line is the one shown).
_FORK_MESSAGE_BYTES = 1 << 16


class _ForkedWorker:
    """The second process of :func:`save_figures` where :data:`FORK_WORKER`: a fork of
    this one that draws its figures from :func:`figure_data`'s copy of the result, made
    before the fork and shared (no pickle, no imports), and reports on a pipe: the files it
    wrote and the warnings it caught, or its error, as JSON. It never returns into this
    process's code: whatever happens it ends with ``os._exit`` (no exit handlers, no
    buffers of this process flushed twice).

    Safe to fork with other threads running (the errors writer, Arrow's pools): the child
    runs only matplotlib and numpy on the main thread, takes no lock another thread may
    hold (no progress display, no logging, no pyarrow; its warnings are recorded, not
    printed), and the objects made before the fork are frozen out of its garbage
    collector, which would otherwise write to, and so copy, every page holding one."""

    def __init__(self, pid: int, reader: int) -> None:
        self.pid = pid
        self.reader = reader

    @classmethod
    def start(cls, drawn: CampaignResult, out: Path, svg: bool, names: list[str],
              room: Callable[[bool], bool] | None = None) -> _ForkedWorker | None:
        """Fork the worker to draw ``names`` from ``drawn`` (:func:`figure_data`'s copy);
        None when ``room(True)`` says no, or the system refuses: the caller then starts
        the other kind, or draws all."""
        import json
        import warnings

        if room is not None and not room(True):
            return None
        reader, writer = os.pipe()
        for stream in (sys.stdout, sys.stderr):  # nothing buffered is written twice
            with contextlib.suppress(Exception):
                stream.flush()
        frozen = not gc.get_freeze_count()
        if frozen:
            gc.freeze()
        try:
            with warnings.catch_warnings():
                # Python 3.12+ warns of any fork with threads running; this child's work
                # is the one described above
                warnings.simplefilter("ignore", DeprecationWarning)
                pid = os.fork()
        except OSError:
            if frozen:
                gc.unfreeze()
            os.close(reader)
            os.close(writer)
            return None
        if pid == 0:  # the child: draw, report, end
            code = 1
            try:
                os.close(reader)
                try:
                    with warnings.catch_warnings(record=True) as caught:
                        warnings.simplefilter("default")
                        files = draw_figures(drawn, out, svg=svg, names=names)
                    report = {"files": [str(p) for p in files],
                              "warnings": [[w.category.__name__, str(w.message)]
                                           for w in caught]}
                    code = 0
                except BaseException as exc:  # reported to the parent
                    report = {"error": f"{type(exc).__name__}: {exc}"[-_FORK_MESSAGE_BYTES:]}
                data = json.dumps(report).encode()
                view = memoryview(data)
                while view:
                    view = view[os.write(writer, view):]
            finally:
                os._exit(code)
        if frozen:
            gc.unfreeze()
        os.close(writer)
        return cls(pid, reader)

    def wait(self) -> list[Path]:
        """The files the worker wrote, once it has finished (its warnings issued here).

        Raises
        ------
        OutputError
            It failed.
        """
        import json
        import warnings

        with open(self.reader, "rb", closefd=True) as fh:  # until the child's end
            data = fh.read()
        _, status = os.waitpid(self.pid, 0)
        code = os.waitstatus_to_exitcode(status)
        try:
            report = json.loads(data or b"{}")
        except ValueError:
            report = {}
        if code != 0 or "files" not in report:
            why = report.get("error") or "no message"
            raise OutputError(f"the figure worker failed (exit code {code}): "
                              f"{why.splitlines()[-1] if why.strip() else 'no message'}")
        for category, message in report.get("warnings", []):
            warnings.warn(message, _warning_class(category), stacklevel=2)
        return [Path(p) for p in report["files"]]

    def kill(self) -> None:
        """Stop the worker (this process failed)."""
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, 9)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self.pid, 0)
        with contextlib.suppress(OSError):
            os.close(self.reader)


def _warning_class(name: str) -> type[Warning]:
    """The warning category a forked worker named: a built-in one, rtls_eval's, or
    matplotlib's; UserWarning for any other."""
    import builtins

    from rtls_eval import exceptions

    for where in (builtins, exceptions):
        kind = getattr(where, name, None)
        if isinstance(kind, type) and issubclass(kind, Warning):
            return kind
    if name == "MatplotlibDeprecationWarning":
        from matplotlib import MatplotlibDeprecationWarning

        return MatplotlibDeprecationWarning
    return UserWarning


class _FigureWorker:
    """The second process of :func:`save_figures` elsewhere: ``python -m
    rtls_eval.output.figure_worker`` reads (the figures' data, the folder, svg, the names,
    this process's matplotlib rcParams) as a pickle on its standard input and prints the
    files it wrote, one per line."""

    def __init__(self, proc: subprocess.Popen[bytes], feeder: threading.Thread) -> None:
        self.proc = proc
        self.feeder = feeder

    @classmethod
    def start(cls, drawn: CampaignResult, out: Path, svg: bool, names: list[str],
              room: Callable[[bool], bool] | None = None) -> _FigureWorker | None:
        """Start the worker to draw ``names`` from ``drawn`` (:func:`figure_data`'s copy);
        None when ``room(False)`` says no or no process can be started: the caller draws
        everything."""
        import matplotlib as mpl

        rc = {k: v for k, v in mpl.rcParams.items() if k != "backend"}  # this one's style
        try:
            payload = pickle.dumps((drawn, str(out), svg, list(names), rc),
                                   protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError):
            return None  # a result holding what cannot be pickled (an engine's own objects)
        if room is not None and not room(False):
            return None
        try:
            proc = subprocess.Popen(_worker_command(), stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except (OSError, ValueError):  # no interpreter to start (an embedded Python)
            return None
        assert proc.stdin is not None

        def feed() -> None:  # while this process draws (the worker reads after its imports)
            assert proc.stdin is not None
            with contextlib.suppress(BrokenPipeError), proc.stdin:
                proc.stdin.write(payload)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        return cls(proc, feeder)

    def wait(self) -> list[Path]:
        """The files the worker wrote, once it has finished.

        Raises
        ------
        OutputError
            It failed.
        """
        out, err = self._finish()
        text = err.decode(errors="replace")
        if self.proc.returncode != 0:
            lines = [ln for ln in text.splitlines() if ln.strip()]
            raise OutputError("the figure worker failed (exit code "
                              f"{self.proc.returncode}): {lines[-1] if lines else 'no message'}")
        if text.strip():  # its warnings, as this process would have shown them
            sys.stderr.write(text)
        return [Path(ln) for ln in out.decode().splitlines() if ln]

    def kill(self) -> None:
        """Stop the worker (this process failed)."""
        self.proc.kill()
        self._finish()

    def _finish(self) -> tuple[bytes, bytes]:
        self.feeder.join()  # it has closed the worker's input
        self.proc.stdin = None
        return self.proc.communicate()


#: Colours of Fig. 11 (camera 1 orange, camera 2 blue, camera 3 red).
CAMERA_COLOURS = {"cam1": "tab:orange", "cam2": "tab:blue", "cam3": "tab:red"}


def camera_errors(ev: Any, ax: Any = None) -> Any:
    """Per-camera, per-point error with the selection and the baseline (paper Fig. 11);
    ``ev`` is :func:`rtls_eval.engine.evaluate_cameras`'s result."""

    return fig11(ev, ax)


def fig11(ev: Any, ax: Any = None) -> Any:
    """Paper Fig. 11: per-camera error at each GT point, the selection and the baseline.

    Parameters
    ----------
    ev
        :class:`rtls_eval.results.CameraEvaluation`.
    """
    if ax is None:
        _, ax = _plt().subplots(figsize=(9, 4.5))
    pts = list(ev.calibration.points["point"])
    x = np.arange(len(pts))
    st = ev.calibration.stats
    cams = sorted(st["camera"].unique())
    for j, cam in enumerate(cams):
        s = st[st["camera"] == cam].set_index("point").reindex(pts)
        off = (j - (len(cams) - 1) / 2) * 0.12
        ax.errorbar(x + off, s["d_avg_m"] * 100, yerr=s["d_sd_m"] * 100, fmt="o", ms=5,
                    capsize=2, color=CAMERA_COLOURS.get(cam), label=f"{cam} (mean ± SD)")
    fz = [ev.fused_points[p].mean * 100 if p in ev.fused_points else np.nan for p in pts]
    bl = [ev.baseline_points[p].mean * 100 if p in ev.baseline_points else np.nan for p in pts]
    ax.plot(x, fz, "-", color="tab:green", lw=2,
            label=f"best-camera selection (mean {ev.fused.mean * 100:.0f} cm)")
    ax.plot(x, bl, "--", color="k",
            label=f"averaging baseline (mean {ev.baseline.mean * 100:.0f} cm)")
    for xi, p in zip(x, pts, strict=True):
        best = ev.calibration.best().get(p, "")
        ax.annotate(best, (xi, 0.0), xycoords=("data", "axes fraction"), xytext=(0, 4),
                    textcoords="offset points", ha="center", fontsize=8,
                    color=CAMERA_COLOURS.get(best, "k"))
    ax.set_yscale("log")
    ax.set_xticks(x, pts)
    ax.set_xlabel("GT point (label: selected camera)")
    ax.set_ylabel("CV error d_CV [cm]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return ax
