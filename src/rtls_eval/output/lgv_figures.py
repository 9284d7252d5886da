"""Figures of the LGV experiment (paper Figs. 4, 7, 8) and the CRB map; matplotlib, lazy.

Every function takes an optional Axes (or array of two) and returns what it drew on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rtls_eval.lgv.evaluate import CLASS_LABELS, LGVEvaluation, crb_map
from rtls_eval.lgv.geometry import LGVGeometry
from rtls_eval.lgv.simulate import FORKS, MAST

#: Fig. 4 markers and colours, one per class of :data:`CLASS_LABELS`.
STYLES: tuple[tuple[str, str], ...] = (("s", "#006400"), ("^", "#2e8b57"), ("^", "#90ee90"),
                                       ("D", "#ffd700"), ("*", "#ff8c00"), ("P", "#d62728"))
TITLES = {"distance": "distance-based (Listing 1)", "vpeak": "distance + vPeak (Listing 2)",
          "nlls": "robust least squares"}


def _plt() -> Any:
    import matplotlib.pyplot as plt  # headless machines fall back to Agg by themselves

    return plt


def draw_vehicle(ax: Any, geometry: LGVGeometry | None = None) -> Any:
    """The anchors, mast and forks in the vehicle frame."""
    from matplotlib.patches import Rectangle  # matplotlib: only when drawing

    g = geometry or LGVGeometry()
    for x0, x1, y0, y1 in (MAST, *FORKS):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.3", alpha=0.6))
    a = g.anchors
    ax.plot(a[:, 0], a[:, 1], "*", color="tab:blue", ms=12)
    for i, (x, y) in enumerate(a):
        ax.annotate(f"AN{i}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    return ax


def fig4_map(ev: LGVEvaluation, axes: Any = None,
             algorithms: tuple[str, ...] = ("distance", "vpeak")) -> Any:
    """Paper Fig. 4: d_avg class of every position, one panel per algorithm."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, len(algorithms), figsize=(5 * len(algorithms), 6),
                               sharey=True)
    axes = np.atleast_1d(axes)
    p = ev.positions
    for ax, alg in zip(axes, algorithms, strict=True):
        for k, (label, (marker, colour)) in enumerate(zip(CLASS_LABELS, STYLES, strict=True)):
            m = p[f"class_{alg}"] == k
            ax.scatter(p.loc[m, "x_m"], p.loc[m, "y_m"], marker=marker, c=colour, s=70,
                       label=f"{label} ({int(m.sum())})", edgecolors="k", linewidths=0.3)
        draw_vehicle(ax)
        ax.set_title(TITLES.get(alg, alg))
        ax.set_xlabel("x [m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, title="d_avg", loc="upper center", ncol=3,
                  bbox_to_anchor=(0.5, -0.09))
    axes[0].set_ylabel("y [m]")
    return axes


def fig7_iterations(ev: LGVEvaluation, x: float, y: float, ax: Any = None) -> Any:
    """Paper Fig. 7: d(j) over the rounds at one position, both algorithms."""
    plt = _plt()
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 3.5))
    pid = ev.at(x, y)["position"]
    e = ev.errors[ev.errors["position"] == pid]
    ax.plot(np.arange(1, len(e) + 1), e["d_distance_m"], "-", color="tab:blue",
            label="distance-based")
    ax.plot(np.arange(1, len(e) + 1), e["d_vpeak_m"], "--", color="tab:red",
            label="distance + vPeak")
    ax.set_xlabel("iteration j")
    ax.set_ylabel("d(j) [m]")
    ax.set_title(f"u = [{x:g}, {y:g}]")
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


def fig8_histograms(ev: LGVEvaluation, x: float, y: float, axes: Any = None) -> Any:
    """Paper Fig. 8: distribution of d(j) at one position for both algorithms."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    pid = ev.at(x, y)["position"]
    e = ev.errors[ev.errors["position"] == pid]
    top = np.nanmax(e[["d_distance_m", "d_vpeak_m"]].to_numpy())
    bins = np.linspace(0, max(top, 0.5), 30)
    for ax, col, title in ((axes[0], "d_distance_m", "distance-based"),
                           (axes[1], "d_vpeak_m", "distance + vPeak")):
        ax.hist(e[col].dropna(), bins=bins, color="tab:blue", edgecolor="k")
        ax.set_title(f"{title}, u = [{x:g}, {y:g}]")
        ax.set_ylabel("estimates")
    axes[1].set_xlabel("d(j) [m]")
    return axes


def crb_figure(ax: Any = None, *, sigma_m: float = 0.02, extent: float = 8.0) -> Any:
    """CRB map (GDOP x range sigma) around the vehicle, log colour scale."""
    plt = _plt()
    from matplotlib.colors import LogNorm  # matplotlib: only when drawing

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6))
    xs = np.linspace(-extent, extent, 161)
    ys = np.linspace(-extent + 1, extent + 1, 161)
    z = crb_map(xs, ys, sigma_m=sigma_m)
    im = ax.pcolormesh(xs, ys, np.clip(z, 1e-3, 10), norm=LogNorm(vmin=0.01, vmax=2),
                       shading="auto", cmap="viridis")
    plt.colorbar(im, ax=ax, label=f"CRB of position error [m] (σ_r = {sigma_m} m)")
    draw_vehicle(ax)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Cramér–Rao bound, three anchors in LOS")
    return ax


def save_all(ev: LGVEvaluation, out_dir: Any, *, svg: bool = False) -> list[str]:
    """Write fig4 (two algorithms and all three), fig7 and fig8 at [-3, 8], [-1, -3] and
    [-3, 7], and the CRB map as PNG (and SVG) into ``out_dir``; return the file names."""

    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        for ext in ("png", "svg") if svg else ("png",):
            fig.savefig(out / f"{name}.{ext}", dpi=120)
            names.append(f"{name}.{ext}")
        plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 7.5), sharey=True)
    fig4_map(ev, axes)
    save(fig, "fig4_map")
    fig, axes = plt.subplots(1, 3, figsize=(15, 7.5), sharey=True)
    fig4_map(ev, axes, algorithms=("distance", "vpeak", "nlls"))
    save(fig, "fig4_map_with_nlls")
    for x, y in ((-3.0, 8.0), (-1.0, -3.0)):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        fig7_iterations(ev, x, y, ax)
        save(fig, f"fig7_iterations_{x:g}_{y:g}")
    fig, axes = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    fig8_histograms(ev, -3.0, 7.0, axes)
    save(fig, "fig8_histograms_-3_7")
    fig, ax = plt.subplots(figsize=(6.5, 6))
    crb_figure(ax)
    save(fig, "crb_map")
    return names
