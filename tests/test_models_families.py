"""One distribution type for every family: fitted (ModelFit) and exported (ErrorModel)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rtls_eval.exceptions import InputError
from rtls_eval.models.compare import compare_models
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.models.families import FAMILIES, scaled

#: Each family's parameters and the scipy distribution with the same law (the reference).
CASES = {
    "gamma": ({"shape": 2.5, "scale_m": 0.04}, stats.gamma(2.5, scale=0.04)),
    "rayleigh": ({"sigma_m": 0.1}, stats.rayleigh(scale=0.1)),
    "weibull": ({"shape": 1.7, "scale_m": 0.2}, stats.weibull_min(1.7, scale=0.2)),
    "lognormal": ({"mu_log_m": -2.0, "sigma_log": 0.5}, stats.lognorm(0.5,
                                                                    scale=np.exp(-2.0))),
}


@pytest.mark.parametrize("name", list(CASES))
def test_cdf_ppf_mean_agree_with_scipy(name):
    params, ref = CASES[name]
    m = ErrorModel(name, params)
    x = np.linspace(0.001, 1.0, 50)
    np.testing.assert_allclose(m.cdf(x), ref.cdf(x), rtol=1e-12, atol=1e-15)
    q = np.array([0.01, 0.5, 0.9, 0.999])
    np.testing.assert_allclose(m.ppf(q), ref.ppf(q), rtol=1e-10)
    assert m.mean_m == pytest.approx(float(ref.mean()), rel=1e-12)


@pytest.mark.parametrize("name", [*CASES, "gauss+gamma"])
def test_samples_follow_the_cdf(name):
    params = CASES[name][0] if name in CASES else {
        "weight_gauss": 0.6, "mu_m": 0.1, "sigma_m": 0.02, "shape": 3.0, "scale_m": 0.15}
    m = ErrorModel(name, params)
    x = m.sample(20_000, np.random.default_rng(4))
    assert stats.kstest(x, m.cdf).pvalue > 1e-3
    np.testing.assert_allclose(m.cdf(m.ppf([0.05, 0.5, 0.95])), [0.05, 0.5, 0.95],
                               atol=1e-9)
    assert np.mean(x) == pytest.approx(m.mean_m, rel=0.02)


def test_a_fit_exports_with_the_same_parameter_names():
    rng = np.random.default_rng(2)
    x = np.abs(np.concatenate([rng.normal(0.1, 0.02, 6000), rng.gamma(3.0, 0.15, 4000)]))
    for fit in compare_models(x):
        assert set(fit.params) == set(FAMILIES[fit.family].params)
        exported = ErrorModel.from_fit(fit, name="c")
        assert exported.n == x.size and dict(exported.params) == fit.params
        again = ErrorModel.from_dict(exported.to_dict())
        np.testing.assert_array_equal(again.cdf(x[:100]), fit.cdf(x[:100]))


def test_parameters_are_checked_by_name():
    with pytest.raises(InputError, match="unknown scale"):
        ErrorModel("gamma", {"shape": 2.0, "scale": 0.1})  # the unit suffix forgotten
    with pytest.raises(InputError, match="unknown model family"):
        ErrorModel("cauchy", {})
    assert scaled("lognormal", {"mu_log_m": 0.0, "sigma_log": 1.0}, 100.0)["mu_log"] == \
        pytest.approx(np.log(100.0))
