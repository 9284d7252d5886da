"""Results that read well in a notebook (issue 45, first part): reprs of a screen at most,
whose numbers are results.json's."""

from __future__ import annotations

import warnings

import pytest

import rtls_eval
from rtls_eval.output.results_json import campaign_document


@pytest.fixture(scope="module")
def sample():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return rtls_eval.evaluate(rtls_eval.sample_manifest(), bootstrap=200)


def test_a_campaign_result_prints_one_screen(sample):
    text = repr(sample)
    lines = text.splitlines()
    assert len(lines) <= 20 and len(text) < 2500  # was 97,000 characters
    doc = campaign_document(sample)
    for entry in doc["configurations"]:
        row = next(line for line in lines if line.strip().startswith(entry["name"][:24]))
        assert f"{entry['n']:,}" in row
        assert f"{100 * entry['stats_m']['mean']:.2f}" in row
        assert f"{entry['gamma']['shape']:.3g}" in row
    assert f"{len(sample.warnings)} warning(s)" in lines[0]


def test_a_configuration_a_fit_a_model_and_a_twin_print_a_few_lines(sample):
    from rtls_eval.models.error_model import ErrorModel
    from rtls_eval.twin.document import fit_twins

    c = sample["UWB (human)"]
    text = repr(c)
    assert len(text.splitlines()) <= 6 and len(text) < 800  # was 13,600 characters
    entry = next(e for e in campaign_document(sample)["configurations"]
                 if e["name"] == "UWB (human)")
    assert f"n={entry['n']:,}" in text and f"{entry['gamma']['shape']:.3g}" in text
    assert c.ci is not None and f"{c.ci.shape[0]:.3g}" in text
    assert "\n" not in repr(c.gamma) and f"{c.gamma.shape:.4g}" in repr(c.gamma)
    model = ErrorModel.gamma(c.gamma.shape, c.gamma.scale, name="x")
    assert repr(model) == f"ErrorModel(gamma, shape={c.gamma.shape:.4g}, " \
                          f"scale_m={c.gamma.scale:.4g}, name='x')"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        twins = fit_twins(sample)
    assert len(repr(twins["UWB mobile"]).splitlines()) <= 4
    assert len(repr(twins).splitlines()) <= 20
