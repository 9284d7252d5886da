"""The typed configuration (rtls_eval.config): the manifest keys, defaults, checks and the
campaign JSON Schema are derived from the configuration classes' fields, and no code
outside the loader compares a configuration kind string."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import jsonschema
import pytest

import rtls_eval
from rtls_eval.campaign import load_campaign, manifest_schema, parse_campaign
from rtls_eval.config import (
    CONFIGURATION_TYPES,
    DeltaConfiguration,
    DetectionConfiguration,
    MobileConfiguration,
    StaticConfiguration,
    TargetConfiguration,
    configuration_type,
    manifest_fields,
    manifest_keys,
    required_keys,
)
from rtls_eval.exceptions import InputError
from rtls_eval.models.small_values import SmallValues

SOURCE = Path(rtls_eval.__file__).parent

#: A comparison of a configuration kind with one of the four kind names.
_KINDS = "static|mobile|detection|delta"
KIND_TEST = re.compile(
    rf"""kind\s*(==|!=)\s*["']({_KINDS})["']|["']({_KINDS})["']\s*(==|!=)\s*[\w.]*kind"""
    rf"""|(?<!for )\bkind\s+(not\s+)?in\s*[(\[{{][^)\]}}]*["']({_KINDS})["']""")


def test_no_kind_string_is_compared_outside_the_loader():
    """Code asks a configuration what it is (its class, stationary, value_column), never
    compares its kind string; only the manifest loader reads the table names."""
    found = []
    for path in sorted(SOURCE.rglob("*.py")):
        if path.name in ("campaign.py", "config.py"):
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if KIND_TEST.search(line):
                found.append(f"{path.relative_to(SOURCE)}:{number}: {line.strip()}")
    assert found == []


@pytest.mark.parametrize("line", [
    'if c.kind == "static":', "x = cfg.kind != 'delta'", 'if kind in ("static", "mobile"):',
    'if c.kind not in ["detection"]:', 'if "delta" == c.kind:'])
def test_the_kind_grep_finds_a_kind_comparison(line):
    """The grep above is not one that cannot fail."""
    assert KIND_TEST.search(line)


@pytest.mark.parametrize("line", [
    'for kind in ("static", "mobile"):', 'if kind == "hazard":', 'np.argsort(x, kind="stable")'])
def test_the_kind_grep_leaves_other_kinds_alone(line):
    assert not KIND_TEST.search(line)


def _schema_item(kind: str) -> dict:
    return manifest_schema()["properties"][kind]["items"]


@pytest.mark.parametrize("kind", list(CONFIGURATION_TYPES))
def test_the_schema_is_derived_from_the_fields(kind):
    """Keys, required keys and defaults of the schema are the configuration class's."""
    cls = configuration_type(kind)
    item = _schema_item(kind)
    assert set(item["properties"]) == set(manifest_keys(cls))
    assert set(item["required"]) == set(required_keys(cls))
    for field, how in manifest_fields(cls):
        if how.keys or field.default in (dataclasses.MISSING, None, ""):
            continue
        if isinstance(field.default, str | int | float | bool):
            assert item["properties"][field.name]["default"] == field.default, field.name


def test_the_loader_accepts_exactly_the_derived_keys(tmp_path):
    """An unknown key is refused and the message lists the class's own keys."""
    doc = tomllib.loads(rtls_eval.sample_manifest().read_text())
    doc["static"][0]["not_a_key"] = 1
    with pytest.raises(InputError) as err:
        parse_campaign(doc, rtls_eval.sample_manifest())
    listed = str(err.value).split("allowed: ")[1].split()
    assert {k.strip(",") for k in listed} == set(manifest_keys(StaticConfiguration))


def test_the_sample_is_typed_and_valid_against_the_schema():
    manifest = rtls_eval.sample_manifest()
    camp = load_campaign(manifest)
    jsonschema.validate(tomllib.loads(manifest.read_text()), manifest_schema())
    kinds = {type(c) for c in camp.configurations}
    assert kinds == {StaticConfiguration, MobileConfiguration, DetectionConfiguration,
                     DeltaConfiguration}
    assert [c.name for c in camp.configurations] == list(camp.configuration_names)
    for c in camp.configurations:
        assert CONFIGURATION_TYPES[c.kind] is type(c)
        assert c.label  # the name when the manifest gives none
        assert isinstance(c.small_values, SmallValues)
    static = camp.static[0]
    assert isinstance(static, TargetConfiguration) and static.stationary
    assert not camp.mobile[0].stationary
    assert camp.delta[0].value_column == "delta_m" and static.value_column == "error_m"


def test_defaults_come_from_the_fields(tmp_path):
    """A configuration table without its optional keys gets the class's field defaults."""
    doc = tomllib.loads(rtls_eval.sample_manifest().read_text())
    table = doc["mobile"][0]
    for k in ("max_gap_s", "align", "axes", "pool_ids", "model", "label"):
        table.pop(k, None)
    camp = parse_campaign(doc, rtls_eval.sample_manifest())
    got = camp.mobile[0]
    defaults = {f.name: f.default for f in dataclasses.fields(MobileConfiguration)}
    for k in ("max_gap_s", "align", "axes", "pool_ids", "model"):
        assert getattr(got, k) == defaults[k], k
    assert got.label == got.name


@pytest.mark.parametrize(("keys", "rule"), [
    ({}, "refuse"), ({"min_error_m": 0.001}, "floor"),
    ({"zeros": "censor", "resolution_m": 0.025}, "censor")])
def test_the_small_values_policy_is_one_field(keys, rule):
    doc = tomllib.loads(rtls_eval.sample_manifest().read_text())
    doc["static"][0].pop("min_error_m", None)
    doc["static"][0].update(keys)
    camp = parse_campaign(doc, rtls_eval.sample_manifest())
    policy = camp.static[0].small_values
    assert policy.rule == rule
    assert camp.static[0].min_error_m == keys.get("min_error_m")


@pytest.mark.parametrize(("key", "value", "message"), [
    ("gate_m", 0, "gate_m must be positive"), ("align", "affine", "expected one of"),
    ("zeros", "censor", "needs resolution_m"), ("model", "worst", "expected one of")])
def test_a_bad_key_names_its_field(key, value, message):
    doc = tomllib.loads(rtls_eval.sample_manifest().read_text())
    table = doc["detection"][0] if key == "gate_m" else doc["static"][0]
    if key == "zeros":
        table.pop("min_error_m", None)
    table[key] = value
    with pytest.raises(InputError, match=message) as err:
        parse_campaign(doc, rtls_eval.sample_manifest())
    assert err.value.field is not None and err.value.field.endswith(key)


def test_no_side_dictionary_of_fit_options_remains():
    """The small-values policy and the Table 5 model travel on the configuration only."""
    text = "\n".join(p.read_text() for p in SOURCE.rglob("*.py"))
    assert "FitOptions" not in text and "fit_options" not in text
