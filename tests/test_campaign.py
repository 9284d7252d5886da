"""Manifest parsing: the example as written, and every kind of bad manifest."""

from __future__ import annotations

import pytest

from rtls_eval.campaign import load_campaign
from rtls_eval.exceptions import InputError


def test_example_parses(example):
    manifest, _ = example
    c = load_campaign(manifest)
    assert c.name == "AAU 5G Smart Production Lab"
    assert c.configuration_names == ("UWB (tripod)", "UWB", "CV",
                                     "UWB vs reference trajectory", "mobile case")
    assert c.sources["uwb_tripod"].options["length_unit"] == "mm"
    assert c.sources["rtk_walk"].options["time_unit"] == "ns"
    ref = c.mobile[2].reference
    assert ref is not None and ref.time_unit == "ns"
    assert c.mobile[2].window == (1734501537.125, 1734501676.875)
    assert c.delta[0].max_gap_s == 0.5
    assert c.sources["cv_walk"].path.is_absolute()


@pytest.mark.parametrize(("old", "new", "match"), [
    ('length_unit = "mm"', 'length_unit = "mm"\ncolour = "red"',
     r"unknown key 'colour' in \[sources.uwb_tripod\]"),
    ('path = "ls.csv"', 'path = "missing.csv"', r"field 'sources.rtk_walk.path'.*not found"),
    ('format = "csv"\npath = "ls.csv"', 'format = "xlsx"\npath = "ls.csv"',
     r"unknown format 'xlsx'; allowed: .*csv"),
    ('time_unit = "ns"\n\n[[static]]', 'time_unit = "minutes"\n\n[[static]]',
     r"unknown unit 'minutes'; allowed: s, ms, us, ns"),
    ('source = "uwb_walk"', 'source = "uwb_run"', r"unknown source 'uwb_run'"),
    ('a = "CV"', 'a = "CCTV"', r"unknown configuration 'CCTV'"),
    ('name = "CV"\n', 'name = "UWB"\n', r"'UWB' used twice"),
    ('route = "route.csv"                      #', 'rout = "route.csv" #',
     r"unknown key 'rout' in \[mobile\[0\]\]"),
    ('max_gap_s = 0.5', 'max_gap_s = -1', r"max_gap_s must be positive"),
    ('length_unit = "mm"', 'length_unit = "mm"\nfusion_gate_m = 0',
     r"field 'sources.uwb_tripod.fusion_gate_m': expected a positive number, got 0"),
    ('window = { t_start_s = 1734501537.125, t_end_s = 1734501676.875 }',
     'window = { t_start_s = 2, t_end_s = 1 }', r"t_end_s must be after t_start_s"),
])
def test_bad_manifests(example, old, new, match):
    manifest, _ = example
    text = manifest.read_text()
    assert old in text
    manifest.write_text(text.replace(old, new, 1))
    with pytest.raises(InputError, match=match) as ei:
        load_campaign(manifest)
    assert ei.value.path == str(manifest)


def test_not_toml(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("[campaign\nname=")
    with pytest.raises(InputError, match="not valid TOML"):
        load_campaign(p)
    with pytest.raises(InputError, match="manifest not found"):
        load_campaign(tmp_path / "none.toml")


def test_route_table_forms(example):
    manifest, _ = example
    text = manifest.read_text().replace(
        'route = "route.csv"                      #',
        'route = { points = ["P1", "P2", "P3"], t_start_s = 1734501540, t_end_s = 1734501545 }\n#')
    manifest.write_text(text)
    c = load_campaign(manifest)
    r = c.mobile[0].route
    assert r is not None and r.points == ("P1", "P2", "P3") and r.t_end_s == 1734501545
    import rtls_eval

    res = rtls_eval.evaluate(manifest)
    assert res["UWB"].n > 0
