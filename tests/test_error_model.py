"""Exportable error models: JSON round trip, sampling, perturbation of ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from rtls_eval.exceptions import InputError
from rtls_eval.models.error_model import ErrorModel


def test_round_trip_and_from_models_json(tmp_path):
    m = ErrorModel.gamma(2.2, 0.088, name="UWB (human)", n=100, provenance={"table": "4"})
    doc = {"models": [m.to_dict(), ErrorModel.gamma(8.88, 0.0145, name="CV").to_dict()]}
    p = tmp_path / "models.json"
    p.write_text(json.dumps(doc))
    back = ErrorModel.from_json(p, "UWB (human)")
    assert back == m
    assert ErrorModel.from_json(m.to_dict()) == m
    with pytest.raises(InputError, match="several models"):
        ErrorModel.from_json(p)
    with pytest.raises(InputError, match="no model named"):
        ErrorModel.from_json(p, "nope")
    with pytest.raises(InputError, match="unknown model family"):
        ErrorModel("pareto", {"b": 1.0})


def test_perturb_adds_model_distributed_errors_in_uniform_directions():
    m = ErrorModel.gamma(2.46, 0.1034)
    rng = np.random.default_rng(0)
    gt = np.tile([[3.0, 4.0]], (50_000, 1))
    p = m.perturb(gt, rng)
    d = p - gt
    r = np.hypot(d[:, 0], d[:, 1])
    assert stats.kstest(r, m.cdf).pvalue > 0.01
    ang = np.arctan2(d[:, 1], d[:, 0])
    assert stats.kstest((ang + np.pi) / (2 * np.pi), "uniform").pvalue > 0.01
    assert m.mean_m == pytest.approx(2.46 * 0.1034)


@pytest.mark.parametrize(("family", "params"), [("rayleigh", {"sigma_m": 0.1}),
                                                ("weibull", {"shape": 1.5, "scale_m": 0.2}),
                                                ("lognormal", {"mu_log_m": -2.0,
                                                               "sigma_log": 0.5})])
def test_other_families_sample(family, params):
    m = ErrorModel(family, params)
    s = m.sample(20_000, np.random.default_rng(1))
    assert stats.kstest(s, m.cdf).pvalue > 0.01
