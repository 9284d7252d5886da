"""Honest models (issue 18): a failed fit does not lose the run; statistics that cannot be
computed say why."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import run_cli
from rtls_eval.output.results_json import configuration_entry

MANIFEST = """
[sources.good]
system = "uwb"
format = "csv"
path = "good.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[sources.exact]
system = "uwb"
format = "csv"
path = "exact.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[[mobile]]
name = "good"
source = "good"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }

[[mobile]]
name = "exact"
source = "exact"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }
"""


def campaign(tmp_path):
    t = np.arange(0.0, 60.0, 0.1)
    pd.DataFrame({"t": t, "x": t, "y": 0.0}).to_csv(tmp_path / "ref.csv", index=False)
    rng = np.random.default_rng(3)
    e = rng.gamma(2.4, 0.04, t.size)
    ang = rng.uniform(0, 2 * np.pi, t.size)
    pd.DataFrame({"t": t, "x": t + e * np.cos(ang), "y": e * np.sin(ang)}).to_csv(
        tmp_path / "good.csv", index=False)
    pd.DataFrame({"t": t, "x": t, "y": 0.0}).to_csv(tmp_path / "exact.csv", index=False)
    (tmp_path / "campaign.toml").write_text(MANIFEST)
    return tmp_path / "campaign.toml"


def test_one_failed_fit_keeps_the_others_table3_and_the_files(tmp_path, capsys):
    m = campaign(tmp_path)
    res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    assert res["good"].gamma is not None and res["exact"].gamma is None
    assert "zero" in (res["exact"].fit_error or "")
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "--bootstrap", "0",
                    "--no-compare", "--no-figures", "-q"]) == 1
    cap = capsys.readouterr()
    assert "note: no model: configuration 'exact'" in cap.out  # printed under the tables
    last = cap.err.strip().splitlines()[-1]
    assert last.startswith("error: 1 configuration(s) without a model: exact")
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    by = {c["name"]: c for c in doc["configurations"]}
    assert "gamma" in by["good"] and "zero" in by["exact"]["fit_error"]
    assert (tmp_path / "o" / "tables" / "table3.csv").is_file()
    assert "exact" in (tmp_path / "o" / "tables" / "table3.csv").read_text()


def test_percentile_levels_the_data_cannot_support_are_flagged(tmp_path):
    """n = 600 iid errors and no interval (n_eff = n): 99.9% has 0.6 expected samples
    beyond it, 90% has 60; the first is flagged in results.json and under Table 5."""
    m = campaign(tmp_path)
    m.write_text(m.read_text().replace(
        '[[mobile]]\nname = "exact"\nsource = "exact"\n'
        'reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }\n',
        ""))
    res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    c = res["good"]
    assert c.n == 600 and c.n_effective == 600
    assert c.tail_count(99.9) == pytest.approx(0.6) and not c.level_reliable(99.9)
    assert c.tail_count(90) == pytest.approx(60.0) and c.level_reliable(90)
    d = configuration_entry(c)["percentiles"]
    assert d["99.9"]["reliable"] is False and d["90"]["reliable"] is True
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "--bootstrap", "0",
                    "--no-compare", "--no-figures", "-q"]) == 0
    md = (tmp_path / "o" / "tables" / "table5.md").read_text()
    assert "† good: 99.9% not supported by the data (n_eff = 600; n_eff (1 - p) = 0.6 < 10)" \
        in md


def lattice_errors(n=20000, seed=1, alpha=2.8, beta=0.044, step=0.025):
    """2D errors of a system on a 2.5 cm grid: Gamma magnitudes, uniform directions, both
    coordinates quantised (x - x_gt on a lattice: many floats for one true distance)."""
    rng = np.random.default_rng(seed)
    r, th = rng.gamma(alpha, beta, n), rng.uniform(0, 2 * np.pi, n)
    gx = rng.uniform(0, 20, n)
    gy = rng.uniform(0, 20, n)
    x = np.round((gx + r * np.cos(th)) / step) * step
    y = np.round((gy + r * np.sin(th)) / step) * step
    qx, qy = np.round(gx / step) * step, np.round(gy / step) * step
    return np.hypot(x - qx, y - qy)


def test_left_censored_mle_equals_scipy_and_recovers_the_generating_model():
    from scipy import stats

    from rtls_eval.models.gamma import fit_gamma, fit_gamma_censored

    e = lattice_errors()
    c = 0.0125
    fit = fit_gamma_censored(e, c, resolution=0.025)
    low = e < c
    ref = stats.gamma.fit(stats.CensoredData(uncensored=e[~low], left=np.full(low.sum(), c)),
                          floc=0)
    assert fit.n_censored == int(low.sum()) > 0
    # the same maximum (a flat one: scipy's optimiser stops 1e-6 below ours)
    assert fit.shape == pytest.approx(ref[0], rel=1e-4)
    assert fit.scale == pytest.approx(ref[2], rel=1e-4)
    obs = e[~low]

    def loglik(a, b):
        return float(stats.gamma.logpdf(obs, a, scale=b).sum()
                     + low.sum() * stats.gamma.logcdf(c, a, scale=b))

    assert fit.loglik == pytest.approx(loglik(fit.shape, fit.scale), rel=1e-12)
    assert fit.loglik >= loglik(ref[0], ref[2]) - 1e-9
    # the generating model within 3 standard errors; the floors are biased beyond that
    assert abs(fit.shape - 2.8) < 3 * fit.se_shape and abs(fit.scale - 0.044) < 3 * fit.se_scale
    for floor in (0.001, 0.025):
        f = fit_gamma(e, min_error=floor)
        assert abs(f.shape - 2.8) > 3 * fit.se_shape


def test_quantised_gof_does_not_depend_on_float_noise():
    """The GOF of lattice errors equals the GOF of the same values with the float noise
    removed (exact ties), once ties are grouped within the declared resolution."""
    from rtls_eval.models.gamma import fit_gamma, gof_statistics

    e = np.sort(lattice_errors(n=5000, seed=2))
    e = e[e > 0]
    clean = np.sort(np.round(e, 9))  # the true distances, exactly tied
    assert np.unique(e).size > np.unique(clean).size  # float noise splits the ties
    f = fit_gamma(clean)
    with_res = gof_statistics(e, f.shape, f.scale, resolution=0.025)
    exact = gof_statistics(clean, f.shape, f.scale)
    assert with_res["gof_mse"] == pytest.approx(exact["gof_mse"], rel=1e-6)
    assert with_res["ks"] == pytest.approx(exact["ks"], rel=1e-6)


def test_zeros_censor_in_a_campaign(tmp_path):
    m = campaign(tmp_path)
    t = np.arange(0.0, 60.0, 0.1)
    e = lattice_errors(n=t.size, seed=5)
    pd.DataFrame({"t": t, "x": t + e, "y": 0.0}).to_csv(tmp_path / "exact.csv", index=False)
    m.write_text(m.read_text().replace('name = "exact"\nsource = "exact"\n',
                                       'name = "exact"\nsource = "exact"\nresolution_m = 0.025\n'
                                       'zeros = "censor"\n'))
    res = rtls_eval.evaluate(m)  # the comparison and the intervals on, as `fit` runs
    g = res["exact"].gamma
    assert g is not None and g.censored_below == pytest.approx(0.0125)
    assert g.n_censored == int((e < 0.0125).sum()) > 0
    assert res["exact"].ci is not None and "censored" in res["exact"].ci.interval
    assert res["exact"].models[0].n == e.size  # every family on the censored likelihood
    d = configuration_entry(res["exact"])["gamma"]
    assert d["censored_below"] == pytest.approx(0.0125) and d["resolution"] == 0.025
    m.write_text(m.read_text().replace('zeros = "censor"\n', 'zeros = "censor"\n'
                                       'min_error_m = 0.01\n'))
    from rtls_eval.campaign import load_campaign
    from rtls_eval.exceptions import InputError

    with pytest.raises(InputError, match="choose one: min_error_m"):
        load_campaign(m)


STATIC = """
[ground_truth]
points = "points.csv"

[sources.uwb]
system = "uwb"
format = "csv"
path = "uwb.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[[static]]
name = "poses"
source = "uwb"
windows = "windows.csv"
"""


def poses(tmp_path, bias_m):
    """30 poses of 20 s at 10 Hz; pose k reports its point + a constant bias + 2.8 cm
    noise per axis."""
    rng = np.random.default_rng(6)
    k = len(bias_m)
    pts = pd.DataFrame({"point": [f"P{i}" for i in range(k)], "x_m": np.arange(k) * 2.0,
                        "y_m": 0.0})
    pts.to_csv(tmp_path / "points.csv", index=False)
    rows, win = [], []
    for i, b in enumerate(bias_m):
        t = 100.0 + 30 * i + np.arange(0, 20, 0.1)
        ang = rng.uniform(0, 2 * np.pi)
        x = pts["x_m"][i] + b * np.cos(ang) + rng.normal(0, 0.028, t.size)
        y = b * np.sin(ang) + rng.normal(0, 0.028, t.size)
        rows.append(pd.DataFrame({"t": t, "x": x, "y": y}))
        win.append((f"P{i}", t[0], t[-1] + 0.05))
    pd.concat(rows).to_csv(tmp_path / "uwb.csv", index=False)
    pd.DataFrame(win, columns=["point", "t_start_s", "t_end_s"]).to_csv(
        tmp_path / "windows.csv", index=False)
    (tmp_path / "campaign.toml").write_text(STATIC)
    return tmp_path / "campaign.toml"


def test_heterogeneous_static_pool_is_flagged_with_per_point_fits(tmp_path):
    m = poses(tmp_path, np.linspace(0.049, 0.315, 30))
    c = rtls_eval.evaluate(m, bootstrap=0, compare=False)["poses"]
    h = c.heterogeneity
    # between: the means spread uniformly over 26.6 cm, var = 0.266^2 / 12; within: the
    # noise, var ~ 0.028^2 (a magnitude's spread when the bias dominates)
    assert h is not None and len(h.points) == 30
    assert h.ratio == pytest.approx((0.266 ** 2 / 12) / 0.028 ** 2, rel=0.15)
    frame = c.errors.frame
    means = frame.groupby("point", observed=True)["error_m"].mean()
    between = np.average((means - frame["error_m"].mean()) ** 2,
                         weights=frame.groupby("point", observed=True).size())
    assert h.between_var_m2 == pytest.approx(between, rel=1e-9)
    assert h.between_var_m2 + h.within_var_m2 == pytest.approx(frame["error_m"].var(ddof=0),
                                                               rel=1e-9)
    assert any("between-point bias" in n for n in c.notes)
    g = h.points["P29"]
    assert g.shape * g.scale == pytest.approx(means["P29"], rel=1e-9)  # the MLE's mean
    assert "heterogeneity" in configuration_entry(c)


def test_a_homogeneous_pool_is_not_flagged(tmp_path):
    m = poses(tmp_path, np.zeros(30))
    c = rtls_eval.evaluate(m, bootstrap=0, compare=False)["poses"]
    assert c.heterogeneity is not None and c.heterogeneity.ratio < 0.2
    assert not any("between-point bias" in n for n in c.notes)


def test_gross_failures_are_flagged_and_counted(tmp_path):
    """0.1 % gross multilateration failures of 1.5-3.9 m: the Gamma's tail is flagged and the
    Gamma-plus-outliers model counts them; a clean walk has no flag."""
    from rtls_eval.models.tail import fit_tail_model

    rng = np.random.default_rng(12)
    bulk = rng.gamma(2.4, 0.04, 20_000)
    bad = rng.uniform(1.5, 3.9, 20)
    tm = fit_tail_model(np.r_[bulk, bad])
    assert tm.outlier_fraction == pytest.approx(20 / 20_020, rel=0.3)
    assert tm.shape == pytest.approx(2.4, rel=0.05) and tm.scale_m == pytest.approx(0.04,
                                                                                   rel=0.05)
    m = campaign(tmp_path)
    res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    assert res["good"].tail is not None and res["good"].tail["flags"] == []
    good = pd.read_csv(tmp_path / "good.csv")
    k = rng.choice(len(good), 3, replace=False)
    good.loc[k, "y"] = rng.uniform(1.5, 3.9, 3)
    good.to_csv(tmp_path / "good.csv", index=False)
    t = rtls_eval.evaluate(m, bootstrap=0, compare=False)["good"].tail
    assert t is not None and t["skewness_ratio"] > 2
    assert any(f.startswith("heavy tail") for f in t["flags"])
    assert any(f.startswith("gross failures") for f in t["flags"])
    assert t["gamma_plus_outliers"]["outlier_fraction"] == pytest.approx(3 / 600, rel=0.5)


def test_the_tail_model_of_many_values_fits_a_stratified_sample():
    """Beyond TAIL_MAX_N values EM runs on a weighted stratified sample: every gross failure
    stays in it, the fit is that of all values within its sampling error, and the reported
    log-likelihood is the full data's (at most the full EM's maximum, and close to it)."""
    from scipy import stats

    from rtls_eval.models.tail import TAIL_MAX_N, _gamma_logpdf, fit_tail_model

    rng = np.random.default_rng(5)
    x = np.r_[rng.gamma(2.4, 0.04, 3 * TAIL_MAX_N), rng.uniform(1.5, 3.9, 300)]
    rng.shuffle(x)
    assert np.allclose(_gamma_logpdf(np.log(x[:1000]), x[:1000], 2.4, 0.04),
                       stats.gamma.logpdf(x[:1000], 2.4, scale=0.04), rtol=1e-13)
    full = fit_tail_model(x, max_n=x.size)
    sub = fit_tail_model(x)
    assert full.n_fitted == x.size and sub.n_fitted < 0.6 * x.size
    assert sub.shape == pytest.approx(full.shape, rel=0.02)
    assert sub.scale_m == pytest.approx(full.scale_m, rel=0.02)
    assert sub.outlier_fraction == pytest.approx(full.outlier_fraction, rel=0.05)
    assert sub.q999_m == pytest.approx(full.q999_m, rel=0.02)
    assert full.loglik - 50 < sub.loglik <= full.loglik + 1e-6 * abs(full.loglik)
    small = x[:5000]
    a, b = fit_tail_model(small), fit_tail_model(small, max_n=100)
    assert a.n_fitted == 5000 and b.n_fitted <= 100 + 2


def test_a_crowded_scatter_labels_a_subset(tmp_path):
    import matplotlib.pyplot as plt

    from rtls_eval.output.plotting import MAX_POINT_LABELS, spatial_scatter

    m = poses(tmp_path, np.full(90, 0.05))
    res = rtls_eval.evaluate(m, models=False)
    ax = spatial_scatter(res, [res["poses"]])
    assert 0 < len(ax.texts) <= MAX_POINT_LABELS
    assert any("1 in 3 labelled" in t.get_text() for t in ax.get_legend().get_texts())
    plt.close("all")


def test_model_best_puts_the_top_ranked_family_in_table5(tmp_path):
    """Errors from a Weibull of shape 4 (a light tail): the comparison ranks the Weibull
    first, and with model = "best" Table 5's estimated column is its quantiles (Table 4
    stays the Gamma)."""
    m = campaign(tmp_path)
    t = np.arange(0.0, 60.0, 0.1)
    rng = np.random.default_rng(9)
    e = 0.1 * rng.weibull(4.0, t.size)
    pd.DataFrame({"t": t, "x": t + e, "y": 0.0}).to_csv(tmp_path / "exact.csv", index=False)
    m.write_text(m.read_text().replace('name = "exact"\nsource = "exact"\n',
                                       'name = "exact"\nsource = "exact"\nmodel = "best"\n'))
    c = rtls_eval.evaluate(m, bootstrap=0)["exact"]
    assert c.models[0].family == "weibull" and c.table5_model is not None
    pairs = c.percentile_pairs()
    assert pairs[99.9][1] == pytest.approx(float(c.models[0].ppf(0.999)), rel=1e-12)
    assert c.gamma is not None and pairs[99.9][1] != pytest.approx(float(c.gamma.ppf(0.999)))
    assert configuration_entry(c)["table5_model"] == "weibull"
    assert any("Table 5's estimated column uses weibull" in n for n in c.notes)


def test_n_200_walk_flags_99_9_and_keeps_90(tmp_path):
    """The issue's n = 200: with no interval n_eff = 200, so 99.9% (0.2 expected samples
    beyond) is flagged and 90% (20) is not; with the block interval n_eff can only be
    smaller."""
    m = campaign(tmp_path)
    m.write_text(m.read_text().replace(
        'name = "good"\nsource = "good"\n',
        'name = "good"\nsource = "good"\nwindow = { t_start_s = 0.0, t_end_s = 19.95 }\n'))
    c = rtls_eval.evaluate(m, bootstrap=0, compare=False)["good"]
    assert c.n == 200 and not c.level_reliable(99.9) and c.level_reliable(90)
    c = rtls_eval.evaluate(m, bootstrap=200, compare=False)["good"]
    assert c.n_effective <= 200 and not c.level_reliable(99.9)


@pytest.mark.parametrize("layout", ["runs", "interleaved", "unused-and-nan", "text"])
def test_values_by_point_are_the_groupby_groups(layout):
    """The per-point values behind the heterogeneity fits are pandas' groupby groups of
    ``error_m`` (same points, same order, same values in row order), for points in runs,
    interleaved, with unused categories and NaN points, and as plain text."""
    from rtls_eval.engine.fit import _values_by_point

    rng = np.random.default_rng(len(layout))
    n = 5000
    names = ["P3", "P1", "P2", "P0"]
    if layout == "runs":
        point = np.repeat(["P2", "P0", "P3"], [1000, 2500, 1500])
    else:
        point = rng.choice(names, n).astype(object)
    if layout == "unused-and-nan":
        point[rng.random(n) < 0.1] = None
    col = (pd.Series(point, dtype=object) if layout == "text"
           else pd.Categorical(point, categories=[*names, "P9"]))
    frame = pd.DataFrame({"point": col, "error_m": rng.gamma(2.0, 0.1, n),
                          "x_m": rng.normal(size=n)})
    got = _values_by_point(frame)
    want = [(p, g.to_numpy()) for p, g in frame.groupby("point", observed=True)["error_m"]]
    assert [p for p, _ in got] == [p for p, _ in want] and len(got) >= 3
    for (_, a), (_, b) in zip(got, want, strict=True):
        assert np.array_equal(a, b)
