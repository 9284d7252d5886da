"""Model comparison: each family's MLE against scipy or closed forms; EM on a mixture."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize
from scipy import stats

from rtls_eval.exceptions import FitError
from rtls_eval.models.compare import (
    MIXTURE_MAX_STEPS,
    compare_models,
    comparison_table,
    fit_gauss_gamma,
    fit_lognormal,
    fit_rayleigh,
    fit_weibull,
    rank_models,
)


@pytest.fixture(scope="module")
def x():
    return np.sort(np.random.default_rng(5).gamma(2.2, 0.088, 20_000))


def test_rayleigh(x):
    m = fit_rayleigh(x)
    _, scale = stats.rayleigh.fit(x, floc=0)
    assert m.params["sigma_m"] == pytest.approx(scale, rel=1e-6)
    assert m.loglik == pytest.approx(stats.rayleigh.logpdf(x, scale=m.params["sigma_m"]).sum(),
                                     rel=1e-10)


def test_weibull(x):
    m = fit_weibull(x)
    c, _, scale = stats.weibull_min.fit(x, floc=0)
    # scipy's generic optimiser stops a little short of the maximum; ours solves the
    # likelihood equation, so it is at least as likely and close to scipy's answer.
    assert m.loglik >= stats.weibull_min.logpdf(x, c, scale=scale).sum() - 1e-9
    assert m.params["shape"] == pytest.approx(c, rel=1e-4)
    assert m.params["scale_m"] == pytest.approx(scale, rel=1e-4)
    assert m.loglik == pytest.approx(stats.weibull_min.logpdf(
        x, m.params["shape"], scale=m.params["scale_m"]).sum(), rel=1e-10)


def test_lognormal(x):
    m = fit_lognormal(x)
    s, _, scale = stats.lognorm.fit(x, floc=0)
    assert m.params["sigma_log"] == pytest.approx(s, rel=1e-6)
    assert np.exp(m.params["mu_log_m"]) == pytest.approx(scale, rel=1e-6)
    assert m.loglik == pytest.approx(stats.lognorm.logpdf(
        x, m.params["sigma_log"], scale=np.exp(m.params["mu_log_m"])).sum(), rel=1e-10)


def test_gamma_wins_on_gamma_data_and_ranking(x):
    fits = compare_models(x)
    assert fits[0].family in ("gamma", "gauss+gamma")
    aics = [f.aic for f in fits]
    assert aics == sorted(aics)
    g = next(f for f in fits if f.family == "gamma")
    assert g.aic == pytest.approx(2 * 2 - 2 * g.loglik)
    assert g.bic == pytest.approx(2 * np.log(x.size) - 2 * g.loglik)
    t = comparison_table(fits, unit_scale=100)
    assert list(t["rank"]) == list(range(1, 6)) and t["delta_aic"].min() == 0


def test_em_recovers_a_los_nlos_mixture():
    rng = np.random.default_rng(6)
    n = 40_000
    los = rng.normal(0.10, 0.02, int(n * 0.6))
    nlos = rng.gamma(3.0, 0.15, n - los.size)
    xs = np.sort(np.abs(np.concatenate([los, nlos])))
    m = fit_gauss_gamma(xs)
    p = m.params
    assert p["weight_gauss"] == pytest.approx(0.6, abs=0.02)
    assert p["mu_m"] == pytest.approx(0.10, abs=0.005)
    assert p["sigma_m"] == pytest.approx(0.02, rel=0.1)
    assert p["shape"] == pytest.approx(3.0, rel=0.15)
    assert fit_gauss_gamma(xs).loglik > compare_models(xs, ("gamma",))[0].loglik


def _mixture_loglik(xs, w, mu, sd, a, b):
    """The Gauss+Gamma log-likelihood from scipy.stats' densities."""
    return float(np.logaddexp(math.log(w) + stats.norm.logpdf(xs, mu, sd),
                              math.log1p(-w) + stats.gamma.logpdf(xs, a, scale=b)).sum())


def _best_nearby(xs, p):
    """scipy's Nelder-Mead on scipy.stats' log-likelihood, started at the fit ``p``
    (logit weight, mean, log sd, log shape, log scale): the best log-likelihood near it."""
    def neg(t):
        w = 1 / (1 + math.exp(-t[0]))
        return -_mixture_loglik(xs, w, t[1], math.exp(t[2]), math.exp(t[3]), math.exp(t[4]))

    w = p["weight_gauss"]
    t0 = [math.log(w / (1 - w)), p["mu_m"], math.log(p["sigma_m"]), math.log(p["shape"]),
          math.log(p["scale_m"])]
    res = scipy.optimize.minimize(neg, t0, method="Nelder-Mead",
                                  options={"xatol": 1e-9, "fatol": 1e-9, "maxiter": 4000})
    return -float(res.fun)


@pytest.mark.parametrize("weight", [0.6, 0.01])
def test_em_converges_to_a_maximum(weight):
    """EM (SQUAREM) ends at a maximum of the likelihood: scipy's optimiser, started there,
    gains less than 1e-3. The small-weight mixture is the slow case: EM's old fixed 300
    iterations stopped decimetres of sigma away from it (as on the benchmark's CV and UWB
    samples)."""
    rng = np.random.default_rng(11)
    n = 10_000
    k = int(n * weight)
    xs = np.sort(np.concatenate([rng.normal(0.12, 0.03, k), rng.gamma(2.4, 0.05, n - k)]))
    m = fit_gauss_gamma(xs)
    p = m.params
    assert m.iterations < MIXTURE_MAX_STEPS
    assert m.loglik == pytest.approx(_mixture_loglik(xs, *p.values()), rel=1e-12)
    assert _best_nearby(xs, p) - m.loglik < 1e-3
    assert m.aic == pytest.approx(2 * 5 - 2 * m.loglik)
    with pytest.raises(FitError, match="did not converge in 6 steps"):
        fit_gauss_gamma(xs, max_steps=5)


def test_a_degenerate_mixture_is_left_out_and_says_why():
    """The mixture's likelihood grows without bound on a Gaussian that shrinks onto a few
    values (a tied cluster; one value of a small sample): no fit to rank, and the
    comparison says why."""
    rng = np.random.default_rng(3)
    tied = np.sort(np.concatenate([rng.gamma(2.4, 0.05, 3000), np.full(60, 0.1)]))
    with pytest.raises(FitError, match=r"degenerate: the Gaussian collapsed onto 6\d\.\d of "
                                       r"the 3060 values \(its sd at the floor"):
        fit_gauss_gamma(tied)
    small = np.sort(rng.gamma(4.0, 0.035, 11))
    c = rank_models(small)
    assert [f.family for f in c.fits if f.family == "gauss+gamma"] == []
    assert set(c.left_out) == {"gauss+gamma"}
    assert c.left_out["gauss+gamma"].startswith("degenerate: the Gaussian carries")
    assert [f.family for f in compare_models(small)] == [f.family for f in c.fits]
    assert len(c.fits) == 4
    # Where it is a component, it is ranked, and nothing is left out.
    ok = rank_models(np.sort(rng.gamma(2.2, 0.088, 5000)))
    assert ok.left_out == {} and len(ok.fits) == 5


def test_bad_input_is_raised():
    with pytest.raises(FitError, match="zero"):
        compare_models(np.array([0.0, 0.1, 0.2]))


def test_ranking_with_the_effective_sample_size():
    """With n_eff = n / 100 (a walk whose samples are 100 times redundant), the criterion is
    2k - 2 loglik / 100: the iid AIC differences shrink a hundredfold (plus the k term)."""
    import math

    rng = np.random.default_rng(8)
    x = rng.gamma(2.4, 0.05, 20_000)
    iid = {m.family: m for m in compare_models(x)}
    eff = compare_models(x, n_eff=200.0)
    assert [m.aic_eff for m in eff] == sorted(m.aic_eff for m in eff)
    for m in eff:
        assert m.n_eff == 200.0
        assert m.aic_eff == pytest.approx(2 * m.k - 2 * m.loglik / 100, rel=1e-12)
        assert m.loglik == pytest.approx(iid[m.family].loglik, rel=1e-12)
    w = iid["weibull"].aic - iid["gamma"].aic
    we = {m.family: m for m in eff}
    assert we["weibull"].aic_eff - we["gamma"].aic_eff == pytest.approx(w / 100, abs=1e-9)
    assert all(math.isnan(m.aic_eff) for m in iid.values())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_iid_gamma_values_rank_the_gamma_first(seed):
    """On iid Gamma values (no mixture at all) the mixture's best maximum is a spike of
    near-ties: it is left out as degenerate, or ranks within 2 AIC of the Gamma."""
    from rtls_eval.models.compare import rank_models

    x = np.random.default_rng(seed).gamma(2.5, 0.05, 60_000)
    comparison = rank_models(x)
    by = {m.family: m for m in comparison.fits}
    best = comparison.fits[0]
    assert best.family == "gamma" or by["gamma"].aic - best.aic <= 2.0
    if "gauss+gamma" in comparison.left_out:
        assert "degenerate" in comparison.left_out["gauss+gamma"]


def test_a_lattice_spike_is_no_mixture_component():
    """The rule on the issue's lattice case (a 2.5 cm grid detector: the Gaussian at
    15.91 cm with sd 0.98 mm and weight 2.9 % of 904), on a spike of near-ties, and on a
    component with too few effective values; a real two-component sample keeps its
    mixture."""
    import dataclasses

    from rtls_eval.models.compare import mixture_degenerate, rank_models

    rng = np.random.default_rng(3)
    real = np.sort(np.r_[rng.normal(0.05, 0.01, 1500).clip(1e-4), rng.gamma(3.0, 0.1, 3500)])
    kept = rank_models(real, resolution=0.001)
    mixture = next(m for m in kept.fits if m.family == "gauss+gamma")
    assert mixture_degenerate(mixture, real, resolution=0.001) is None
    spike = dataclasses.replace(mixture, params={**mixture.params, "mu_m": 0.1591,
                                                 "sigma_m": 0.00098, "weight_gauss": 0.029})
    lattice = np.sort(rng.gamma(3.0, 0.05, 904))
    assert "declared resolution" in mixture_degenerate(spike, lattice, resolution=0.025)
    assert "near-ties" in mixture_degenerate(spike, lattice)  # 0.98 mm < 5 % of the sd
    few = dataclasses.replace(mixture, params={**mixture.params, "weight_gauss": 0.02})
    assert mixture_degenerate(few, real, n_eff=5000) is None  # 100 effective values
    assert "effective values" in mixture_degenerate(few, real, n_eff=300)  # 6
