"""The ISO/IEC 18305 block (issue 22): a simulated 3D campaign with a known bias, a fixed
120 ms latency and 5 % dropouts gives those numbers back, in results.json and the table."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import run_cli

RATE_HZ = 10.0
N = 2000
BIAS = np.array([0.10, -0.05, 0.20])
LATENCY_S = 0.120


def campaign(tmp_path, *, rate=True, t_rx=True, z_gt=True, seed=3):
    """A tag walking a circle at 1.5 m height, 10 Hz for 200 s, 5 % of updates lost."""
    rng = np.random.default_rng(seed)
    t = 1_700_000_000.0 + np.arange(N) / RATE_HZ
    ang = 2 * np.pi * (t - t[0]) / 100.0
    truth = np.column_stack([10 + 5 * np.cos(ang), 8 + 5 * np.sin(ang),
                             1.5 + 0.3 * np.sin(3 * ang)])
    drop = rng.choice(np.arange(1, N - 1), size=N // 20, replace=False)  # ends kept
    keep = np.setdiff1d(np.arange(N), drop)
    est = truth + BIAS + rng.normal(0, 0.02, truth.shape)
    pos = pd.DataFrame({"t_s": t, "id": "tag1", "x_m": est[:, 0], "y_m": est[:, 1],
                        "z_m": est[:, 2]}).iloc[keep]
    if t_rx:
        pos = pos.assign(t_rx_s=pos["t_s"] + LATENCY_S)
    pos.to_csv(tmp_path / "pos.csv", index=False, float_format="%.9f")
    tr = np.arange(t[0] - 1, t[-1] + 1, 0.01)
    a2 = 2 * np.pi * (tr - t[0]) / 100.0
    ref = pd.DataFrame({"t_s": tr, "x_m": 10 + 5 * np.cos(a2), "y_m": 8 + 5 * np.sin(a2)})
    if z_gt:
        ref["z_m"] = 1.5 + 0.3 * np.sin(3 * a2)
    ref.to_csv(tmp_path / "ref.csv", index=False, float_format="%.9f")
    (tmp_path / "campaign.toml").write_text(f'''
[sources.uwb]
system = "uwb"
format = "csv"
path = "pos.csv"
{"update_rate_hz = 10" if rate else ""}

[[mobile]]
name = "walk"
source = "uwb"
reference = "ref.csv"
''')
    return tmp_path / "campaign.toml", keep


def test_known_bias_latency_and_dropouts_come_back(tmp_path):
    manifest, keep = campaign(tmp_path)
    res = rtls_eval.evaluate(manifest, models=False)
    c = res["walk"]
    iso = c.iso18305
    assert iso is not None and c.n == keep.size
    se = 0.02 / math.sqrt(c.n) * 4  # four standard errors of a mean of N(0, 2 cm)
    np.testing.assert_allclose(iso.horizontal["bias_m"], BIAS[:2], atol=se)
    assert iso.vertical["bias_m"] == pytest.approx(BIAS[2], abs=se)
    assert iso.vertical["std_m"] == pytest.approx(0.02, rel=0.1)
    for k in ("mean_s", "p50_s", "p95_s", "max_s"):
        assert iso.latency[k] == pytest.approx(LATENCY_S, abs=1e-6)
    av = iso.availability
    assert av["rate_source"] == "declared" and av["rate_hz"] == RATE_HZ
    assert av["availability"] == pytest.approx(keep.size / N, abs=1e-12)  # 0.95
    runs = np.diff(keep)
    assert av["longest_outage_s"] == pytest.approx(runs.max() / RATE_HZ, abs=1e-6)
    # CE/VE/SE are percentiles of the errors themselves (numpy's, type 7)
    d = c.data
    dz = d["z_m"] - d["z_gt_m"]
    assert iso.horizontal["ce95_m"] == pytest.approx(np.percentile(d["error_m"], 95))
    assert iso.vertical["ve95_m"] == pytest.approx(np.percentile(np.abs(dz), 95))
    e3 = np.sqrt(d["error_m"] ** 2 + dz ** 2)
    assert iso.spatial["se50_m"] == pytest.approx(np.percentile(e3, 50))
    assert iso.missing == {"floor_level": "no level column in the positions and the reference"}


def test_estimated_rate_and_missing_blocks_say_why(tmp_path):
    manifest, keep = campaign(tmp_path, rate=False, t_rx=False, z_gt=False)
    iso = rtls_eval.evaluate(manifest, models=False)["walk"].iso18305
    assert iso is not None
    av = iso.availability
    assert av["rate_source"] == "median update interval"
    assert av["rate_hz"] == pytest.approx(RATE_HZ, rel=1e-6)
    assert av["availability"] == pytest.approx(keep.size / N, abs=1e-9)
    assert iso.vertical is None and iso.spatial is None and iso.latency is None
    assert iso.missing["vertical"] == "no height in the ground truth"
    assert iso.missing["latency"] == "the source has no receive times (t_rx_s)"


def test_static_windows_are_separate_spans(tmp_path):
    """Two 60 s static windows 100 s apart at 10 Hz, 3 updates lost: the time between the
    windows is no outage, and each window's expected count is its own."""
    t = np.r_[np.arange(0, 60, 0.1), np.arange(160, 220, 0.1)] + 1_700_000_000.0
    keep = np.ones(t.size, bool)
    keep[[100, 101, 900]] = False
    pts = np.where(t < t[0] + 100, 0, 1)
    xy = np.array([[2.0, 3.0], [7.0, 1.0]])[pts]
    pd.DataFrame({"t_s": t[keep], "id": "T", "x_m": xy[keep, 0] + 0.05,
                  "y_m": xy[keep, 1], "z_m": 1.2}).to_csv(tmp_path / "p.csv", index=False)
    pd.DataFrame({"point": ["P1", "P2"], "x_m": [2.0, 7.0], "y_m": [3.0, 1.0],
                  "z_m": [1.0, 1.0]}).to_csv(tmp_path / "gt.csv", index=False)
    t0 = t[0]
    pd.DataFrame({"point": ["P1", "P2"], "t_start_s": [t0 - 0.05, t0 + 159.95],
                  "t_end_s": [t0 + 59.95, t0 + 219.95]}).to_csv(tmp_path / "w.csv",
                                                                 index=False)
    (tmp_path / "c.toml").write_text('''
[ground_truth]
points = "gt.csv"

[sources.u]
system = "uwb"
format = "csv"
path = "p.csv"
update_rate_hz = 10

[[static]]
name = "s"
source = "u"
windows = "w.csv"
''')
    iso = rtls_eval.evaluate(tmp_path / "c.toml", models=False)["s"].iso18305
    av = iso.availability
    assert av["per_id"]["T"]["expected"] == 1200.0
    assert av["availability"] == pytest.approx(1197 / 1200)
    assert av["longest_outage_s"] == pytest.approx(0.3, abs=1e-6)
    assert iso.vertical["bias_m"] == pytest.approx(0.2, abs=1e-9)


def test_fit_writes_the_iso_table_and_the_results_block(tmp_path):
    manifest, keep = campaign(tmp_path)
    out = tmp_path / "out"
    assert run_cli(["fit", str(manifest), "--out", str(out), "--no-models",
                    "--no-figures"]) == 0
    doc = json.loads((out / "results.json").read_text())
    block = doc["configurations"][0]["iso18305"]
    assert block["latency"]["p95_s"] == pytest.approx(LATENCY_S, abs=1e-6)
    table = pd.read_csv(out / "tables" / "iso18305.csv", index_col=0)
    assert table.loc["availability [%]"].iloc[0] == pytest.approx(100 * keep.size / N)
    assert table.loc["latency mean [ms]"].iloc[0] == pytest.approx(120.0, abs=1e-3)
    assert table.loc["vertical bias [cm]"].iloc[0] == pytest.approx(20.0, abs=0.2)
    md = (out / "tables" / "iso18305.md").read_text()
    assert "CE95 [cm]" in md and "120.0" in md


def test_floor_level_detection_from_a_level_column(tmp_path):
    """Points on two floors; the system reports the wrong floor for 30 of 600 samples."""
    t = 1_700_000_000.0 + np.arange(600) * 0.1
    pt = np.where(np.arange(600) < 300, 0, 1)
    xy = np.array([[2.0, 3.0], [2.0, 3.0]])[pt]
    level = np.where(pt == 0, "L0", "L1").astype(object)
    wrong = np.r_[np.arange(10, 25), np.arange(400, 415)]
    level[wrong] = np.where(pt[wrong] == 0, "L1", "L0")
    pd.DataFrame({"t_s": t, "id": "T", "x_m": xy[:, 0] + 0.1, "y_m": xy[:, 1],
                  "floor": level}).to_csv(tmp_path / "p.csv", index=False)
    pd.DataFrame({"point": ["A0", "A1"], "x_m": [2.0, 2.0], "y_m": [3.0, 3.0],
                  "level": ["L0", "L1"]}).to_csv(tmp_path / "gt.csv", index=False)
    pd.DataFrame({"point": ["A0", "A1"], "t_start_s": [t[0] - 0.05, t[300] - 0.05],
                  "t_end_s": [t[299] + 0.05, t[599] + 0.05]}).to_csv(tmp_path / "w.csv",
                                                                    index=False)
    (tmp_path / "c.toml").write_text('''
[ground_truth]
points = "gt.csv"

[sources.u]
system = "uwb"
format = "csv"
path = "p.csv"
columns = { t_s = "t_s", id = "id", x_m = "x_m", y_m = "y_m", level = "floor" }

[[static]]
name = "s"
source = "u"
windows = "w.csv"
''')
    iso = rtls_eval.evaluate(tmp_path / "c.toml", models=False)["s"].iso18305
    assert iso.floor_level == {"n": 600, "fraction_correct": 570 / 600}
    assert "floor_level" not in iso.missing


def _availability_by_groupby(df, rate, static):
    """The availability block computed independently with pandas' groupby: segments of
    (id, run of a point), each sorted by time."""
    d = df.reset_index(drop=True).copy()
    d["seg_run"] = 0
    if static and "point" in d.columns:
        p = d["point"].astype(object)
        d["seg_run"] = (p != p.shift()).cumsum()
    d = d[d["id"].notna()]
    out = {}
    for name, rows in d.groupby("id", sort=False, observed=True):
        gaps, spans, counts = [], [], []
        for _, seg in rows.groupby("seg_run"):
            ts = np.sort(seg["t_s"].to_numpy())
            gaps.append(np.diff(ts))
            spans.append(ts[-1] - ts[0])
            counts.append(ts.size)
        g = np.concatenate(gaps)
        if g.size == 0:
            continue
        r = rate or 1.0 / np.median(g)
        big = np.array(counts) >= 2
        out[str(name)] = (int(np.array(counts)[big].sum()),
                          float(np.sum(np.floor(np.array(spans)[big] * r + 1e-9) + 1)), r,
                          float(g.max()))
    return out


@pytest.mark.parametrize("compact", [None, 0])
@pytest.mark.parametrize("seed", range(40))
def test_availability_equals_a_groupby_implementation(seed, compact, monkeypatch):
    """Sorted or shuffled times, several ids (one missing), categorical or plain points;
    the gaps compacted in place segment by segment, or (compact=0) by a mask."""
    from rtls_eval import metrics
    from rtls_eval.metrics import _availability

    if compact is not None:
        monkeypatch.setattr(metrics, "COMPACT_MAX_SEGMENTS", compact)

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 400))
    t = np.round(np.cumsum(rng.exponential(0.1, n)), int(rng.integers(1, 4)))
    if seed % 3 == 0:
        rng.shuffle(t)
    ids = rng.choice(["a", "b", "c", None][: int(rng.integers(1, 5))], n)
    pts = np.repeat(rng.choice(["P1", "P2", "P3"], n // 7 + 1), 7)[:n]
    df = pd.DataFrame({"t_s": t, "id": pd.Categorical(ids) if seed % 2 else ids,
                       "point": pd.Categorical(pts) if seed % 4 < 2 else pts})
    static = seed % 5 != 0
    rate = 10.0 if seed % 7 == 0 else None
    got = _availability(df, rate, static)
    want = _availability_by_groupby(df, rate, static)
    if not want:
        assert got is None
        return
    assert list(got["per_id"]) == sorted(want, key=list(pd.unique(df["id"].dropna())).index)
    for name, (rx, expected, r, outage) in want.items():
        block = got["per_id"][name]
        assert block["received"] == rx
        assert block["expected"] == expected
        assert block["rate_hz"] == pytest.approx(r, rel=1e-12)
        assert block["longest_outage_s"] == pytest.approx(outage, rel=1e-12)


@pytest.mark.parametrize("shuffled", [False, True])
@pytest.mark.parametrize("static", [False, True])
def test_availability_of_one_categorical_tag_in_or_out_of_time_order(shuffled, static):
    """One tag as a categorical (its codes are not needed) in time order or not, against
    the groupby implementation."""
    from rtls_eval.metrics import _availability

    rng = np.random.default_rng(11)
    n = 300
    t = np.round(np.cumsum(rng.exponential(0.1, n)), 2)
    if shuffled:
        rng.shuffle(t)
    pts = np.repeat(["P1", "P2", "P3"], n // 3)
    df = pd.DataFrame({"t_s": t, "id": pd.Categorical(["7"] * n, categories=["3", "7"]),
                       "point": pd.Categorical(pts)})
    got = _availability(df, None, static)
    want = _availability_by_groupby(df, None, static)
    assert list(got["per_id"]) == ["7"] == list(want)
    rx, expected, r, outage = want["7"]
    block = got["per_id"]["7"]
    assert (block["received"], block["expected"]) == (rx, expected)
    assert block["rate_hz"] == pytest.approx(r, rel=1e-12)
    assert block["longest_outage_s"] == pytest.approx(outage, rel=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_first_sight_codes_are_pandas_factorize(seed):
    """The availability's id codes: pandas.factorize's (order of first sight, -1 for a
    missing id), from a categorical's codes; other labels go through factorize itself."""
    from rtls_eval.metrics import FIRST_SIGHT_MAX_CATEGORIES, first_sight_codes

    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, FIRST_SIGHT_MAX_CATEGORIES + 3))  # a few past the scan's limit
    cats = [f"tag{j}" for j in rng.permutation(k)]
    values = rng.choice(cats[: max(1, k - 1)], size=int(rng.integers(0, 300)))  # one unused
    if seed % 2 and values.size:
        values = values.astype(object)
        values[rng.random(values.size) < 0.2] = None  # missing ids
    for labels in (pd.Series(pd.Categorical(values, categories=cats)),
                   pd.Series(values, dtype=object)):
        want_codes, want_names = pd.factorize(labels, sort=False)
        codes, names = first_sight_codes(labels)
        assert np.array_equal(codes, want_codes) and codes.dtype == want_codes.dtype
        assert [str(n) for n in names] == [str(n) for n in want_names]
