"""Figures that show a misfit (issue 42): the Gamma model drawn above the data in a
darker shade of its colour, legends only for what is drawn, the anchors of a range-log
campaign, on a campaign whose errors the Gamma model cannot fit (two modes)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import to_rgb

import rtls_eval
from rtls_eval.io.ranges import read_anchors
from rtls_eval.simulate import range_log_campaign


def bimodal_walk(tmp_path: Path) -> Path:
    """A walk whose errors are 2 cm or 40 cm: no Gamma law fits them."""
    rng = np.random.default_rng(0)
    t = 1000 + np.arange(0, 200, 0.1)
    x, y = 5 + 3 * np.cos(t / 20), 5 + 3 * np.sin(t / 20)
    pd.DataFrame({"t": t, "x": x, "y": y}).to_csv(tmp_path / "ref.csv", index=False)
    te = t[5:-5] + 0.05
    big = rng.random(te.size) < 0.3
    r = np.where(big, 0.4, 0.02) * rng.uniform(0.8, 1.2, te.size)
    a = rng.uniform(0, 2 * np.pi, te.size)
    ex, ey = 5 + 3 * np.cos(te / 20), 5 + 3 * np.sin(te / 20)
    pd.DataFrame({"t": te, "x": ex + r * np.cos(a), "y": ey + r * np.sin(a)}).to_csv(
        tmp_path / "uwb.csv", index=False)
    (tmp_path / "campaign.toml").write_text(
        '[sources.uwb]\nsystem = "uwb"\nformat = "csv"\npath = "uwb.csv"\n'
        'columns = { t_s = "t", x_m = "x", y_m = "y" }\n'
        '[[mobile]]\nname = "walk"\nsource = "uwb"\n'
        'reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }\n')
    return tmp_path / "campaign.toml"


def test_the_model_is_drawn_above_the_data_and_differs_where_it_misfits(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = rtls_eval.evaluate(bimodal_walk(tmp_path), bootstrap=0, compare=False)
    fig = r.plot.cdf("mobile")
    ax = fig.axes[0]
    data = next(ln for ln in ax.lines if ln.get_drawstyle().startswith("steps"))
    model = next(ln for ln in ax.lines if ln.get_linestyle() == "--")
    assert model.get_zorder() > data.get_zorder()
    dc, mc = np.array(to_rgb(data.get_color())), np.array(to_rgb(model.get_color()))
    assert np.allclose(mc, dc / 2)  # the same hue, darker
    assert model.get_path_effects()  # a white halo
    # the misfit is visible: the model's CDF departs from the data's by more than 0.15
    x, y = data.get_data()
    fm = r["walk"].gamma.cdf(np.asarray(x) / 100)
    assert np.max(np.abs(fm - np.asarray(y))) > 0.15
    labels = [t.get_text() for t in r.plot.scatter("mobile").axes[0].get_legend().get_texts()]
    assert not any("GT points" in t for t in labels)  # this campaign has none


def test_a_range_log_campaign_draws_its_anchors(tmp_path):
    manifest = range_log_campaign(tmp_path / "c", seconds=30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = rtls_eval.evaluate(manifest, bootstrap=0, compare=False)
    ax = r.plot.scatter("mobile").axes[0]
    anchors = read_anchors(next(iter(r.campaign.sources.values())).options["anchors"])
    drawn = next(ln for ln in ax.lines if ln.get_marker() == "^")
    np.testing.assert_allclose(drawn.get_xdata(), anchors["x_m"])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert f"anchors ({len(anchors)})" in labels


def test_the_floor_map_draws_each_points_ce95_bias_and_best_camera():
    from matplotlib.patches import Circle

    from rtls_eval.camera import Calibration

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = rtls_eval.evaluate(rtls_eval.sample_manifest(), bootstrap=0, compare=False)
    assert "floor_map" in r.plot.names()
    ax = r.plot.figure("floor_map").axes[0]
    static = next(c for c in r.configurations if c.kind == "static")
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    radii = sorted(c.get_radius() for c in circles)
    assert radii == sorted(st.p95 for st in static.points.values() if st.n)  # CE95, to scale
    arrows = [t for t in ax.texts if getattr(t, "arrow_patch", None) is not None]
    assert len(arrows) == len(circles)  # one bias arrow per point
    cal = next(s.cameras for s in r.campaign.sources.values() if s.cameras is not None)
    best = Calibration.from_json(cal).best()
    labels = {t.get_text() for t in ax.texts}
    assert any(f"GT1\n{best['GT1']}" == t for t in labels)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "CE95 of a point (to scale)" in legend and any("region of camera" in t
                                                         for t in legend)
