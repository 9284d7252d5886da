"""End to end on the README's manifest example: every figure against plain numpy."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import POINTS, ROUTE, WINDOWS
from rtls_eval.exceptions import AlignmentError, InputError, InputWarning
from rtls_eval.output.results_json import campaign_document


def _stats_ok(stats: dict, err: np.ndarray) -> None:
    assert stats["mean"] == pytest.approx(err.mean(), rel=1e-12)
    assert stats["std"] == pytest.approx(err.std(ddof=1), rel=1e-12)
    assert stats["median"] == pytest.approx(np.median(err), rel=1e-12)
    assert stats["max"] == pytest.approx(err.max(), rel=1e-12)
    assert stats["rmse"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-9)
    assert stats["p999"] == pytest.approx(np.percentile(err, 99.9), rel=1e-12)


def test_example_manifest_runs_and_matches_numpy(example):
    manifest, frames = example
    res = rtls_eval.evaluate(manifest)
    doc = campaign_document(res)
    assert [c["name"] for c in doc["configurations"]] == [
        "UWB (tripod)", "UWB", "CV", "UWB vs reference trajectory", "mobile case"]

    # Static: samples in half-open windows against the window's point (mm -> m).
    u = frames["uwb_static_tripod"]
    t, x, y = u["timestamp"].to_numpy(), u["x"].to_numpy() / 1000, u["y"].to_numpy() / 1000
    err, inside = [], np.zeros(t.size, bool)
    for _, w in WINDOWS.iterrows():
        m = (t >= w.t_start_s) & (t < w.t_end_s)
        inside |= m
        p = POINTS.set_index("point").loc[w.point]
        err.append(np.hypot(x[m] - p.x_m, y[m] - p.y_m))
    err_s = np.concatenate(err)
    c = res["UWB (tripod)"]
    assert c.n == err_s.size
    assert c.excluded == {"outside_static_windows": int((~inside).sum())}
    _stats_ok(doc["configurations"][0]["stats_m"], err_s)
    gt2 = POINTS.set_index("point").loc["P2"]
    m2 = (t >= WINDOWS.t_start_s[1]) & (t < WINDOWS.t_end_s[1])
    assert c.points["P2"].mean == pytest.approx(np.hypot(x[m2] - gt2.x_m, y[m2] - gt2.y_m).mean())
    assert c.stats.bias_x == pytest.approx(np.mean(np.concatenate(
        [x[(t >= w.t_start_s) & (t < w.t_end_s)] - POINTS.set_index("point").loc[w.point].x_m
         for _, w in WINDOWS.iterrows()])))

    # Mobile along the route: GT linear in time between passage times.
    rxy = POINTS.set_index("point").loc[ROUTE.point, ["x_m", "y_m"]].to_numpy()
    mob = {}
    for name, key, scale, tcol in (("UWB", "uwb_mobile", 1000, "timestamp"),
                                   ("CV", "cv_mobile", 1, "t")):
        f = frames[key]
        tt = f[tcol].to_numpy()
        on = (tt >= ROUTE.t_s.iloc[0]) & (tt <= ROUTE.t_s.iloc[-1])
        gx = np.interp(tt[on], ROUTE.t_s, rxy[:, 0])
        gy = np.interp(tt[on], ROUTE.t_s, rxy[:, 1])
        e = np.hypot(f.x.to_numpy()[on] / scale - gx, f.y.to_numpy()[on] / scale - gy)
        c = res[name]
        assert c.n == e.size
        assert c.excluded == {"outside_route": int((~on).sum())}
        np.testing.assert_allclose(c.values_m, e, rtol=1e-12)
        mob[name] = (tt[on], f.x.to_numpy()[on] / scale, f.y.to_numpy()[on] / scale)

    # Mobile delta: CV interpolated at UWB times, not across CV gaps > 0.5 s.
    tu, xu, yu = mob["UWB"]
    tc, xc, yc = mob["CV"]
    j = np.searchsorted(tc, tu, side="right")
    ok = (j > 0) & (j < tc.size) | (tu == tc[-1])
    jj = np.clip(j, 1, tc.size - 1)
    ok &= (tc[jj] - tc[jj - 1]) <= 0.5
    d = np.hypot(np.interp(tu, tc, xc) - xu, np.interp(tu, tc, yc) - yu)[ok]
    c = res["mobile case"]
    np.testing.assert_allclose(c.values_m, d, rtol=1e-12)
    assert sum(c.excluded.values()) == int((~ok).sum())
    assert c.excluded["a_gap"] > 0

    # Reference trajectory (ns), evaluation window, no interpolation across the 3 s gap.
    tr = frames["trajectory"]
    ls = frames["ls"]
    tref = tr.timestamp.to_numpy() / 1e9
    tl = ls.timestamp.to_numpy() / 1e9
    win = (tl >= 1734501537.125) & (tl <= 1734501676.875)
    k = np.searchsorted(tref, tl, side="right")
    kk = np.clip(k, 1, tref.size - 1)
    usable = win & (k > 0) & (k < tref.size) & ((tref[kk] - tref[kk - 1]) <= 1.0)
    e = np.hypot(ls.x.to_numpy() - np.interp(tl, tref, tr.x.to_numpy()),
                 ls.y.to_numpy() - np.interp(tl, tref, tr.y.to_numpy()))[usable]
    c = res["UWB vs reference trajectory"]
    assert c.n == e.size
    assert c.stats.rmse == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
    assert c.excluded["outside_window"] == int((~win).sum())
    assert c.excluded["reference_gap"] == int((win & ~usable).sum())


def test_static_delta_is_distance_of_point_means(tmp_path):
    pts = pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 5.0], "y_m": [0.0, 0.0]})
    pts.to_csv(tmp_path / "p.csv", index=False)
    pd.DataFrame({"point": ["A", "B"], "t_start_s": [0.0, 10.0], "t_end_s": [5.0, 15.0]}).to_csv(
        tmp_path / "w.csv", index=False)
    t = np.array([1.0, 2.0, 3.0, 11.0, 12.0])
    pd.DataFrame({"t_s": t, "x_m": [0.1, 0.3, 0.2, 5.0, 5.0], "y_m": [0, 0, 0, 0.4, 0.2]}).to_csv(
        tmp_path / "u.csv", index=False)
    pd.DataFrame({"t_s": t, "x_m": [0.0, 0.0, 0.0, 5.3, 5.3], "y_m": [0, 0, 0, 0.7, 0.7]}).to_csv(
        tmp_path / "c.csv", index=False)
    (tmp_path / "m.toml").write_text('''
[ground_truth]
points = "p.csv"
[sources.u]
system = "uwb"
format = "csv"
path = "u.csv"
[sources.c]
system = "cv"
format = "csv"
path = "c.csv"
[[static]]
name = "U"
source = "u"
windows = "w.csv"
[[static]]
name = "C"
source = "c"
windows = "w.csv"
[[delta]]
name = "static case"
a = "C"
b = "U"
''')
    res = rtls_eval.evaluate(tmp_path / "m.toml", models=False)
    c = res["static case"]
    np.testing.assert_allclose(c.values_m, [0.2, np.hypot(0.3, 0.4)], rtol=1e-12)
    assert c.n == 2


def test_zero_usable_samples_names_configuration(example):
    manifest, _ = example
    text = manifest.read_text().replace('route = "route.csv"                      #',
                                        'route = "late.csv" #')
    manifest.write_text(text)
    pd.DataFrame({"point": ["P1", "P2"], "t_s": [1.0e9, 1.0e9 + 5]}).to_csv(
        manifest.parent / "late.csv", index=False)
    with pytest.raises(AlignmentError, match=r"'UWB' has no usable sample.*outside_route"):
        rtls_eval.evaluate(manifest)


def test_mm_declared_as_m_warns(example):
    manifest, _ = example
    text = manifest.read_text()
    text = text.replace('path = "uwb_static_tripod.csv"\ncolumns = { t_s = "timestamp", id = '
                        '"tag", x_m = "x", y_m = "y" }\nlength_unit = "mm"',
                        'path = "uwb_static_tripod.csv"\ncolumns = { t_s = "timestamp", id = '
                        '"tag", x_m = "x", y_m = "y" }\nlength_unit = "m"')
    manifest.write_text(text)
    with pytest.warns(InputWarning, match="mm data declared as m"):
        res = rtls_eval.evaluate(manifest)
    assert any("exceeds the site's extent" in w for w in res.warnings)


def test_nan_positions_counted_in_excluded(example):
    manifest, frames = example
    f = frames["uwb_static_tripod"].astype({"x": "float64"})
    f.loc[[3, 4, 200], "x"] = np.nan
    f.to_csv(Path(manifest).parent / "uwb_static_tripod.csv", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        res = rtls_eval.evaluate(manifest)
    assert res["UWB (tripod)"].excluded["nan_position"] == 3
    assert res.sources["uwb_tripod"].skipped == {"nan_position": 3}


def test_delta_mixing_static_and_mobile_is_an_error(example):
    manifest, _ = example
    manifest.write_text(manifest.read_text().replace('a = "CV"', 'a = "UWB (tripod)"'))
    with pytest.raises(InputError, match="both must be static or both mobile"):
        rtls_eval.evaluate(manifest)


def test_source_clock_offset_shifts_alignment(example):
    manifest, frames = example
    base = rtls_eval.evaluate(manifest, models=False)
    text = manifest.read_text().replace('path = "uwb_static_tripod.csv"\n',
                                        'path = "uwb_static_tripod.csv"\noffset_s = 11.0\n')
    manifest.write_text(text)
    shifted = rtls_eval.evaluate(manifest, models=False)
    b, s = base["UWB (tripod)"], shifted["UWB (tripod)"]
    # +11 s moves samples of t in [T0+1, T0+9) into the P2 window [T0+12, T0+20).
    t = frames["uwb_static_tripod"]["timestamp"].to_numpy() + 11.0
    in_p2 = (t >= WINDOWS.t_start_s[1]) & (t < WINDOWS.t_end_s[1])
    assert s.points["P2"].n == int(in_p2.sum())
    assert s.n != b.n or s.stats.mean != b.stats.mean


def test_one_progress_callback_for_steps_and_bootstrap_counts(example):
    calls: list[tuple] = []
    res = rtls_eval.evaluate(example[0], bootstrap=60, compare=False,
                             progress=lambda *a: calls.append(a))
    steps = [c[0] for c in calls if len(c) == 1]
    assert steps[0] == "reading ground truth" and any(s.startswith("fitting") for s in steps)
    walks = [c.name for c in res.configurations if c.scenario == "mobile"]
    assert walks
    for name in walks:  # the calibrated walk interval counts its simulated series to the end
        counts = [c[1:] for c in calls if len(c) == 3 and c[0] == f"bootstrap {name}"]
        assert counts[0] == (0, 60) and counts[-1] == (60, 60)


def test_engine_and_options_are_checked_by_the_library(example):
    with pytest.raises(InputError, match="unknown engine 'spark'; allowed: memory, dask"):
        rtls_eval.evaluate(example[0], engine="spark")
    with pytest.raises(InputError, match="unknown bootstrap method 'jack'"):
        rtls_eval.evaluate(example[0], bootstrap_method="jack")
    with pytest.raises(InputError, match="level 100 is not a percentage"):
        rtls_eval.evaluate(example[0], levels=(100.0,))
    with pytest.raises(InputError, match="takes no option workers"):
        rtls_eval.evaluate(example[0], workers=3)


def test_errors_are_the_euclidean_norm_of_each_row_across_blocks():
    """add_errors computes the differences block by block (ERROR_BLOCK_ROWS rows): the
    same numbers as np.hypot of the whole difference columns, bit for bit, for lengths
    around a block's edge."""
    from rtls_eval.metrics import ERROR_BLOCK_ROWS, add_errors

    rng = np.random.default_rng(7)
    for n in (0, 1, ERROR_BLOCK_ROWS - 1, ERROR_BLOCK_ROWS, 2 * ERROR_BLOCK_ROWS + 3):
        df = pd.DataFrame({c: rng.normal(scale=5.0, size=n)
                           for c in ("x_m", "y_m", "x_gt_m", "y_gt_m")})
        out = add_errors(df)
        want = np.hypot(df["x_m"] - df["x_gt_m"], df["y_m"] - df["y_gt_m"]).to_numpy()
        assert np.array_equal(out["error_m"].to_numpy(), want)
        assert list(out.columns) == [*df.columns, "error_m"]


def test_percentiles_of_sorted_values_are_numpys_bit_for_bit():
    """metrics.sorted_percentiles (the summaries' percentiles, from a sort) against
    np.percentile's default method: ties, tiny and large n, the ends, any level."""
    from rtls_eval.metrics import PERCENTILES, sorted_percentiles

    rng = np.random.default_rng(3)
    for trial in range(400):
        n = int(rng.integers(1, 60)) if trial % 4 else int(rng.integers(1, 50_000))
        v = rng.gamma(2.0, 0.1, n)
        if trial % 3 == 0:
            v = np.round(v, 2)  # ties
        levels = np.r_[list(PERCENTILES.values()), 0.0, 100.0, rng.uniform(0, 100, 4)]
        assert np.array_equal(sorted_percentiles(np.sort(v), levels),
                              np.percentile(v, levels))
    assert np.isnan(sorted_percentiles(np.sort(np.array([1.0, np.nan])), [50.0])).all()
    assert np.isnan(sorted_percentiles(np.empty(0), [50.0])).all()


@pytest.mark.parametrize("layout", ["runs", "interleaved", "one point", "negative zeros"])
def test_point_sums_and_per_point_statistics_match_a_bincount_and_factorize_reference(layout):
    """point_position_sums and summarize_by_point take one run per point from the codes
    (first_sight_runs) when the points are in windows: the same numbers, bit for bit, as
    bincount sums and factorize groups, in the same order of first sight."""
    from rtls_eval.metrics import (
        SummaryStats,
        first_sight_runs,
        point_position_sums,
        summarize_by_point,
    )

    rng = np.random.default_rng(len(layout))
    n = 5000
    names = ["P3", "P1", "P2", "P0"]
    lengths = rng.multinomial(n, [0.1, 0.4, 0.3, 0.2])
    pts = np.repeat(names, lengths) if layout != "one point" else np.repeat("P1", n)
    if layout == "interleaved":
        pts = rng.permutation(pts)
    df = pd.DataFrame({"t_s": np.cumsum(rng.exponential(0.02, n)),
                       "x_m": rng.normal(3.0, 1.0, n), "y_m": rng.normal(-2.0, 1.0, n),
                       "point": pd.Categorical(pts, categories=sorted(names))})
    if layout == "negative zeros":
        df.loc[df["point"] == "P1", "x_m"] = -0.0
    df["x_gt_m"], df["y_gt_m"] = 3.0, -2.0
    df["error_m"] = np.hypot(df["x_m"] - 3.0, df["y_m"] + 2.0)
    assert (first_sight_runs(df["point"]) is None) == (layout == "interleaved")
    codes, uniq = pd.factorize(df["point"], sort=False)
    want = {str(p): np.r_[np.bincount(codes)[q],
                          [np.bincount(codes, df[c].to_numpy(), minlength=len(uniq))[q]
                           for c in ("t_s", "x_m", "y_m")]]
            for q, p in enumerate(uniq)}
    got = point_position_sums(df)
    assert list(got) == list(want)
    for p in want:
        assert np.array_equal(got[p], want[p]) and np.array_equal(np.signbit(got[p]),
                                                                  np.signbit(want[p]))
    stats = summarize_by_point(df)
    assert list(stats) == [str(p) for p in uniq]
    for q, p in enumerate(uniq):
        rows = codes == q
        assert stats[str(p)] == SummaryStats.from_values(
            df["error_m"].to_numpy()[rows], df["x_m"].to_numpy()[rows] - 3.0,
            df["y_m"].to_numpy()[rows] + 2.0)


@pytest.mark.parametrize("n", [1, 2, 7, 5000])
def test_summary_statistics_centring_in_place_change_no_bit(n):
    """SummaryStats.from_values with overwrite_vectors (the pooled statistics centre the
    scratch error vectors in place), and the vectors added later (with_vectors, centred in
    place or in scratch arrays), give the same statistics, bit for bit, as with new
    temporaries, and agree with numpy's (max, mean, covariance with ddof=1); a NaN error
    is the maximum, as np.max says."""
    import dataclasses

    from rtls_eval.metrics import SummaryStats

    rng = np.random.default_rng(n)
    dx, dy = rng.normal(0.1, 0.3, n), rng.normal(-0.2, 0.2, n)
    err = np.hypot(dx, dy)
    dx0, dy0 = dx.copy(), dy.copy()
    keep = SummaryStats.from_values(err, dx, dy)
    sx, sy = dx.copy(), dy.copy()
    mine = SummaryStats.from_values(err, sx, sy, overwrite_vectors=True)
    bits = {k: np.float64(v).tobytes() for k, v in dataclasses.asdict(keep).items()}
    assert {k: np.float64(v).tobytes() for k, v in dataclasses.asdict(mine).items()} == bits
    assert np.array_equal(dx, dx0) and np.array_equal(dy, dy0)  # without: untouched
    assert keep.max == err.max() and keep.mean == pytest.approx(err.mean(), rel=1e-15)
    if n > 1:
        assert np.allclose([[keep.cov_xx, keep.cov_xy], [keep.cov_xy, keep.cov_yy]],
                           np.cov(dx, dy, ddof=1), rtol=1e-12, atol=0)
        assert not np.array_equal(sx, dx)  # with: centred in place
    later = SummaryStats.from_values(err).with_vectors(dx.copy(), dy.copy(), overwrite=True)
    assert {k: np.float64(v).tobytes() for k, v in dataclasses.asdict(later).items()} == bits
    scratch = (np.full(n + 3, np.nan), np.full(n + 3, np.nan))  # longer than the vectors
    lent = SummaryStats.from_values(err).with_vectors(dx, dy, scratch=scratch)
    assert {k: np.float64(v).tobytes() for k, v in dataclasses.asdict(lent).items()} == bits
    assert np.array_equal(dx, dx0) and np.array_equal(dy, dy0)
    nan = err.copy()
    nan[n // 2] = np.nan
    assert math.isnan(SummaryStats.from_values(nan).max) and math.isnan(np.max(nan))


def test_a_source_shared_by_two_static_configurations_serves_both(example):
    """The memory engine hands a source over only at its last use: a static configuration
    before it (here one on the same source and windows) finds every column, and the
    shared source's results equal those of the source alone."""
    manifest, _ = example
    text = manifest.read_text()
    manifest.write_text(text + '''
[[static]]
name = "UWB (tripod) again"
source = "uwb_tripod"
windows = "static_windows_tripod.csv"
''')
    res = rtls_eval.evaluate(manifest, models=False)
    a, b = res["UWB (tripod)"], res["UWB (tripod) again"]
    assert a.n == b.n > 100 and a.stats == b.stats and a.points == b.points
    np.testing.assert_array_equal(a.errors.frame["error_m"], b.errors.frame["error_m"])
    manifest.write_text(text)
    alone = rtls_eval.evaluate(manifest, models=False)["UWB (tripod)"]
    assert alone.stats == a.stats and alone.excluded == a.excluded
