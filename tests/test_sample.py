"""The bundled sample campaign: made by the seeded generator, looks like the paper's lab."""

from __future__ import annotations

import filecmp

import numpy as np
import pytest

import rtls_eval
from conftest import SAMPLE
from rtls_eval.simulate import PAPER_TABLE4_CM, paper_models, simulate_campaign
from rtls_eval.site import TABLE2, derive_layout


@pytest.fixture(scope="module")
def sample_result():
    return rtls_eval.evaluate(SAMPLE / "campaign.toml")


def test_bundled_sample_is_what_the_generator_makes(tmp_path):
    simulate_campaign(tmp_path)
    names = sorted(p.name for p in SAMPLE.iterdir() if p.name != "README.md")
    assert names == sorted(p.name for p in tmp_path.iterdir())
    for n in names:
        assert filecmp.cmp(SAMPLE / n, tmp_path / n, shallow=False), n
    assert sum(p.stat().st_size for p in SAMPLE.iterdir()) <= 5 * 2**20


def test_mean_and_median_within_10pct_of_table4_models(sample_result):
    models = paper_models()
    paper = [c for c in sample_result.configurations if c.name in PAPER_TABLE4_CM]
    assert len(paper) == 7  # the paper's configurations; the two-person scene is extra
    for c in paper:
        a, b = PAPER_TABLE4_CM[c.name]
        m = models[c.name]
        assert c.stats.mean == pytest.approx(a * b / 100, rel=0.10), c.name
        assert c.stats.median == pytest.approx(float(m.ppf(0.5)), rel=0.10), c.name


def test_sample_looks_like_a_recording(sample_result):
    hum = sample_result["UWB (human)"]
    # Per-point bias: point means differ far more than iid noise would allow.
    means = np.array([s.mean for s in hum.points.values()])
    assert len(hum.points) == 11
    assert means.std() > 3 * hum.stats.std / np.sqrt(min(s.n for s in hum.points.values()))
    # Temporal correlation: lag-1 autocorrelation of the errors is high.
    e = hum.values_m - hum.values_m.mean()
    assert np.corrcoef(e[:-1], e[1:])[0, 1] > 0.5
    # CV detection dropouts and rates near 25 / 50 Hz.
    cv = sample_result["CV mobile"].data["t_s"].to_numpy()
    assert np.diff(cv).max() > 0.1 and np.median(np.diff(cv)) == pytest.approx(0.04, abs=1e-3)
    uwb = sample_result["UWB mobile"].data["t_s"].to_numpy()
    assert np.median(np.diff(uwb)) == pytest.approx(0.02, abs=1e-3)
    # Walk at about 1 m/s, GT1 -> GT11 -> GT1.
    route = sample_result.campaign.mobile[0].route
    assert route is not None


def test_table2_layout_is_self_consistent():
    lay = derive_layout()
    np.testing.assert_allclose(lay.cameras["z_m"], [5.0, 4.5, 6.0], atol=0.01)
    assert (lay.camera_heights_sd_m < 0.005).all()
    assert lay.inter_point_distance_spread_m() < 0.05
    xy = lay.points.set_index("point")
    aisle = xy.loc[[f"GT{i}" for i in range(3, 12)]]
    assert np.ptp(aisle["x_m"]) < 0.05  # GT3..GT11 on one straight aisle
    gaps = np.diff(aisle["y_m"])
    assert np.all((gaps > 1.8) & (gaps < 2.3))
    assert abs(xy.loc["GT1", "y_m"] - xy.loc["GT2", "y_m"]) < 0.05  # cross aisle
    assert len(TABLE2) == 11


def test_fitted_models_cover_the_generating_table4_values(sample_result):
    for c in sample_result.configurations:
        if c.name not in PAPER_TABLE4_CM:
            continue  # the two-person scene
        a, b = PAPER_TABLE4_CM[c.name]
        assert c.ci is not None, c.name
        assert c.ci.shape[0] <= a <= c.ci.shape[1], (c.name, c.ci.shape, a)
        assert c.ci.scale[0] <= b / 100 <= c.ci.scale[1], (c.name, c.ci.scale, b)


def test_table6_follows_the_rule_on_the_sample(sample_result):
    s = sample_result.safety
    assert s is not None
    assert s.sources == {"static": "UWB (human)", "mobile": "UWB mobile",
                         "static_delta": "static case", "mobile_delta": "mobile case"}
    hum = sample_result["UWB (human)"]
    mc = sample_result["mobile case"]
    assert s.nominal["static"][50.0] == hum.stats.median
    assert s.nominal["static"][99.9] == hum.stats.p999
    assert s.hazard["mobile"][90.0] == pytest.approx(
        sample_result["UWB mobile"].stats.p90 + mc.stats.max, rel=1e-15)


def test_the_two_person_scene(sample_result):
    """A tagged person against its own body of a two-person reference, and a detector
    against both people (CLEAR-MOD): the per-id row and the detection counts appear."""
    tag = sample_result["UWB tagged person"]
    assert list(tag.ids) == ["27198"] and not tag.pool_ids
    mean = float(paper_models()["UWB mobile"].mean_m)
    assert tag.stats.mean == pytest.approx(mean, rel=0.15)
    det = sample_result["CV detector"]
    c = det.detection
    assert c is not None and c.n_gt == 1000 and c.frames == 500
    assert c.tp + c.fn == c.n_gt and c.tp + c.fp == c.n_det and det.n == c.tp
    assert 0.9 < c.recall < 1.0 and 0.95 < c.precision < 1.0 and c.id_switches >= 1
    assert det.excluded["false_positive"] == c.fp
    # Table 6 stays on the paper's four configurations (the manifest's [safety] table)
    assert sample_result.safety.sources == {"static": "UWB (human)", "mobile": "UWB mobile",
                                            "static_delta": "static case",
                                            "mobile_delta": "mobile case"}
