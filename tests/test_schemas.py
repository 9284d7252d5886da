"""The contracts' JSON Schemas: the sample's outputs and manifests pass, broken copies fail."""

from __future__ import annotations

import copy
import json
import tomllib

import jsonschema
import pytest

from conftest import SAMPLE, run_cli
from rtls_eval.output.schemas import json_schema


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("out") / "r"
    assert run_cli(["fit", str(SAMPLE / "campaign.toml"), "--out", str(d), "-q",
                    "--no-figures", "--bootstrap", "50"]) == 0
    return (json.loads((d / "results.json").read_text()),
            json.loads((d / "models.json").read_text()))


def _validator(name):
    schema = json_schema(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _left_out(doc):
    return next(c["model_comparison"]["left_out"] for c in doc["configurations"]
                if "left_out" in c.get("model_comparison", {}))


def test_the_sample_outputs_pass(outputs):
    results, models = outputs
    # The static delta's 11 values leave the mixture degenerate: left out, with why.
    static = next(c for c in results["configurations"] if c["name"] == "static case")
    why = static["model_comparison"]["left_out"]["gauss+gamma"]
    assert why.startswith("degenerate: the Gaussian carries")
    assert "gauss+gamma" not in {m["family"] for m in static["model_comparison"]["ranking"]}
    assert f"model comparison of 'static case': gauss+gamma left out: {why}" in (
        results["warnings"])
    _validator("results").validate(results)
    _validator("models").validate(models)


@pytest.mark.parametrize("breakage", [
    lambda d: d.pop("configurations"),
    lambda d: d["configurations"][0].update(kind="walking"),
    lambda d: d["configurations"][0].update(n=0),
    lambda d: d["configurations"][0]["gamma"].update(shape=-1.0),
    lambda d: d["configurations"][0]["stats_m"].pop("median"),
    lambda d: d["configurations"][0].update(errors_file="../x.parquet"),
    lambda d: d["safety_margins"].update(unit="cm"),
    lambda d: d["safety_margins"]["hazard"]["static"].update({"99.9": -0.5}),
    lambda d: d.update(schema="rtls-eval/results/2"),
    lambda d: _left_out(d).update(cauchy="not fitted"),
    lambda d: _left_out(d).update({"gauss+gamma": ""}),
])
def test_broken_results_fail(outputs, breakage):
    doc = copy.deepcopy(outputs[0])
    breakage(doc)
    assert not _validator("results").is_valid(doc)


def test_broken_models_fail(outputs):
    doc = copy.deepcopy(outputs[1])
    doc["models"][0]["params"]["shape"] = 0
    assert not _validator("models").is_valid(doc)
    doc = copy.deepcopy(outputs[1])
    doc["models"][0]["family"] = "cauchy"
    assert not _validator("models").is_valid(doc)


def test_manifests_pass_and_typos_fail(tmp_path):
    v = _validator("campaign")
    sample = tomllib.loads((SAMPLE / "campaign.toml").read_text())
    v.validate(sample)
    for sim_fmt in ("csv", "parquet"):
        d = tmp_path / sim_fmt
        assert run_cli(["simulate", "--out", str(d), "--format", sim_fmt, "-q"]) == 0
        v.validate(tomllib.loads((d / "campaign.toml").read_text()))
    typo = copy.deepcopy(sample)
    typo["static"][0]["windws"] = "w.csv"
    assert not v.is_valid(typo)
    bad_fmt = copy.deepcopy(sample)
    next(iter(bad_fmt["sources"].values()))["format"] = "xml"
    assert not v.is_valid(bad_fmt)


def test_schema_command_prints_each(capsys):
    for name in ("results", "models", "campaign"):
        assert run_cli(["schema", name]) == 0
        assert json.loads(capsys.readouterr().out)["$schema"].endswith("2020-12/schema")
    assert run_cli(["schema", "nope"]) == 2
