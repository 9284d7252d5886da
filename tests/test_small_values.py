"""The small-values policy (floor, censor, refuse) seen by every model step together: the
Gamma fit, its interval, the model comparison, the per-point fits and results.json."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import rtls_eval
from conftest import run_cli
from rtls_eval.exceptions import FitError
from rtls_eval.models.bootstrap import censored_jackknife, jackknife_blocks
from rtls_eval.models.compare import fit_censored, rank_models
from rtls_eval.models.gamma import fit_gamma, fit_gamma_censored
from rtls_eval.models.small_values import SmallValues

GRID_M = 0.025

DETECTOR = """
[sources.grid]
system = "cv"
format = "cv-csv"
path = "detections.csv"

[[detection]]
name = "grid detector"
source = "grid"
truth = { path = "people.csv", columns = { t_s = "t", id = "person", x_m = "x", y_m = "y" } }
gate_m = 0.5
resolution_m = 0.025
zeros = "censor"
"""


def grid_detector(folder, *, frames=900, seed=4):
    """Two people on a 2.5 cm grid at 10 Hz and a detector that reports them on the same
    grid (Gamma-like offsets, both coordinates quantised): exact zeros where the detection
    falls on the person's own grid cell, as a WILDTRACK-style grid detector gives."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) * 0.1
    rows, dets = [], []
    for person, y0 in (("A", 2.0), ("B", 4.0)):
        gx = np.round((1.0 + 0.3 * t) / GRID_M) * GRID_M
        gy = np.full(frames, y0)
        rows.append(pd.DataFrame({"t": t, "person": person, "x": gx, "y": gy}))
        r, th = rng.gamma(1.6, 0.02, frames), rng.uniform(0, 2 * np.pi, frames)
        dets.append(pd.DataFrame({
            "t_s": t, "camera": "c1", "id": person,
            "x_m": np.round((gx + r * np.cos(th)) / GRID_M) * GRID_M,
            "y_m": np.round((gy + r * np.sin(th)) / GRID_M) * GRID_M, "confidence": 0.9}))
    pd.concat(rows).sort_values("t", kind="stable").to_csv(folder / "people.csv", index=False)
    det = pd.concat(dets).sort_values("t_s", kind="stable")
    det.to_csv(folder / "detections.csv", index=False)
    (folder / "campaign.toml").write_text(DETECTOR)
    return folder / "campaign.toml"


def test_censored_detector_keeps_its_model_interval_and_comparison(tmp_path):
    """The issue's reproduction: a grid detector with exact zeros, zeros = "censor", and
    `rtls-eval fit` with its defaults (the comparison and the intervals on)."""
    m = grid_detector(tmp_path)
    out = tmp_path / "res"
    assert run_cli(["fit", str(m), "--out", str(out), "--no-figures", "-q"]) == 0
    doc = json.loads((out / "results.json").read_text())
    (cfg,) = doc["configurations"]
    g = cfg["gamma"]
    res = rtls_eval.evaluate(m)
    c = res["grid detector"]
    e = c.values_m
    assert e is not None and int((e == 0).sum()) > 10  # exact zeros, as the 14
    written = pd.read_parquet(out / cfg["errors_file"])["error_m"].to_numpy()
    np.testing.assert_allclose(np.sort(written), np.sort(e))
    ref = fit_gamma_censored(e, GRID_M / 2, resolution=GRID_M)
    assert g["shape"] == pytest.approx(ref.shape, rel=1e-9)
    assert g["n_censored"] == ref.n_censored == int((e < GRID_M / 2).sum())
    assert g["small_values"] == {"rule": "censor", "resolution_m": GRID_M,
                                 "censored_below_m": GRID_M / 2}
    # the interval: the censored likelihood's jackknife-t, and it holds the estimate
    ci = g["ci"]
    assert ci["interval"].startswith("jackknife-t (censored likelihood")
    assert ci["shape"][0] < g["shape"] < ci["shape"][1]
    assert ci["scale"][0] < g["scale_m"] < ci["scale"][1]
    # the comparison: every family on the same censored likelihood; Gamma's equals the fit
    mc = cfg["model_comparison"]
    fams = {r["family"]: r for r in mc["ranking"]}
    assert {"gamma", "rayleigh", "weibull", "lognormal"} <= set(fams)
    assert fams["gamma"]["loglik"] == pytest.approx(ref.loglik, rel=1e-9)
    assert "censored" in mc["left_out"]["gauss+gamma"]
    assert not any("no model" in n for n in doc.get("notes", []))


@pytest.mark.parametrize("family,scipy_dist", [("rayleigh", stats.rayleigh),
                                                ("weibull", stats.weibull_min),
                                                ("lognormal", stats.lognorm)])
def test_censored_family_fits_equal_scipy_censored_data(family, scipy_dist):
    rng = np.random.default_rng(11)
    x = np.round(rng.gamma(2.0, 0.03, 4000) / GRID_M) * GRID_M
    c = GRID_M / 2
    obs = np.sort(x[x >= c])
    n_c = int((x < c).sum())
    assert n_c > 50
    fit = fit_censored(family, obs, n_c, c)
    data = stats.CensoredData(uncensored=obs, left=np.full(n_c, c))
    ref = scipy_dist.fit(data, floc=0)

    def loglik(dist):
        return float(dist.logpdf(obs).sum() + n_c * dist.logcdf(c))

    ours = {"rayleigh": lambda p: stats.rayleigh(scale=p["sigma_m"]),
            "weibull": lambda p: stats.weibull_min(p["shape"], scale=p["scale_m"]),
            "lognormal": lambda p: stats.lognorm(p["sigma_log"],
                                                 scale=np.exp(p["mu_log_m"]))}[family]
    assert fit.loglik == pytest.approx(loglik(ours(fit.params)), rel=1e-10)
    # at least as good as scipy's optimum, and the same parameters
    assert fit.loglik >= loglik(scipy_dist(*ref)) - 1e-6
    np.testing.assert_allclose(ours(fit.params).ppf([0.1, 0.5, 0.9]),
                               scipy_dist(*ref).ppf([0.1, 0.5, 0.9]), rtol=1e-3)
    assert fit.n == x.size


def test_censored_ranking_gives_each_family_its_reason():
    rng = np.random.default_rng(2)
    x = np.round(rng.gamma(2.0, 0.03, 3000) / GRID_M) * GRID_M
    mv = SmallValues("censor", resolution_m=GRID_M).apply(x)
    comp = rank_models(mv.observed, n_censored=mv.n_censored, threshold=mv.threshold_m)
    assert {f.family for f in comp.fits} == {"gamma", "rayleigh", "weibull", "lognormal"}
    assert "no left-censored likelihood" in comp.left_out["gauss+gamma"]
    aic = [f.aic for f in comp.fits]
    assert aic == sorted(aic)
    with pytest.raises(FitError, match="zero"):
        rank_models(x)  # the zeros without a policy: the specific error


def test_censored_jackknife_without_censoring_is_the_block_jackknife():
    """With a threshold below every value the censored likelihood is the Gamma's: the
    interval equals :func:`jackknife_blocks` on the same points (independent code)."""
    rng = np.random.default_rng(5)
    blocks = np.repeat(np.arange(8), 300)
    x = rng.gamma(2.5, 0.04, blocks.size) * (1 + 0.1 * blocks)
    ours = censored_jackknife(x, 1e-9, blocks=blocks)
    stats3 = np.stack([np.bincount(blocks).astype(float), np.bincount(blocks, x),
                       np.bincount(blocks, np.log(x))], axis=1)
    ref = jackknife_blocks(stats3, x.size, float(np.var(x, ddof=1)))
    for field in ("shape", "scale", "q90", "q999"):
        np.testing.assert_allclose(getattr(ours, field), getattr(ref, field), rtol=1e-5)
    assert ours.n_blocks == 8 and ours.n_eff == pytest.approx(ref.n_eff, rel=1e-9)


def test_censored_jackknife_covers_the_generating_model():
    """Coverage over 30 campaigns of 8 independent GT points (about 10 % of the values
    censored): the jackknife-t interval of the shape and of the 99.9 % quantile covers the
    generating value in most of them (95 % nominal)."""
    blocks = np.repeat(np.arange(8), 150)
    q999 = stats.gamma.ppf(0.999, 2.0, scale=0.03)
    hits = np.zeros(2, dtype=int)
    for seed in range(30):
        x = np.random.default_rng(100 + seed).gamma(2.0, 0.03, blocks.size)
        ci = censored_jackknife(x, 0.015, blocks=blocks)
        hits += [ci.shape[0] <= 2.0 <= ci.shape[1], ci.q999[0] <= q999 <= ci.q999[1]]
    assert (hits >= 25).all(), hits  # binomial(30, 0.95): P(X <= 24) < 1 %


@pytest.mark.parametrize("rule,kwargs,n_obs,n_c,n_fl", [
    ("floor", {"min_error_m": 0.01}, 5, 0, 2),
    ("censor", {"resolution_m": 0.02}, 3, 2, 0),
])
def test_policy_values(rule, kwargs, n_obs, n_c, n_fl):
    v = np.array([0.0, 0.005, 0.01, 0.2, 0.3])
    mv = SmallValues(rule, **kwargs).apply(v)
    assert (mv.observed.size, mv.n_censored, mv.n_floored) == (n_obs, n_c, n_fl)
    assert mv.n == v.size
    assert float(mv.observed.min()) > 0


def test_refuse_names_the_options():
    with pytest.raises(FitError, match=r"min_error_m.*zeros = \"censor\""):
        SmallValues().apply(np.array([0.0, 0.1, 0.2]))
    with pytest.raises(FitError, match="finite"):
        SmallValues("floor", min_error_m=0.01).apply(np.array([np.inf, 0.1]))
    assert SmallValues.of(min_error_m=0.01).rule == "floor"
    assert SmallValues.of(zeros="censor", resolution_m=0.02).threshold_m == 0.01
    assert fit_gamma(SmallValues("floor", min_error_m=0.01).apply(
        np.array([0.0, 0.1, 0.2])).observed).n == 3
