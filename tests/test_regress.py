"""Regression against the papers' tables and frozen runs; the papers' own consistency."""

from __future__ import annotations

import json
import math

import pytest

from conftest import REPO, SAMPLE, run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.regress import (
    load_reference,
    paper_consistency,
    regress,
    reproduce,
    within,
    write_reference,
)
from rtls_eval.site import TABLE2, derive_layout

REF = REPO / "src" / "rtls_eval" / "data" / "reference"




@pytest.fixture(scope="module")
def reproduction():
    return reproduce()


def test_every_reference_file_has_provenance():
    for p in sorted(REF.glob("*.json")):
        doc = load_reference(p)
        assert doc["cells"], p
        for c in doc["cells"]:
            assert {"id", "value", "unit"} <= set(c), (p, c)
            if c.get("path") is None and doc["results_kind"] == "reproduction":
                assert c.get("note"), c  # why it cannot be compared
        if doc["results_kind"] == "reproduction":
            assert all({"table", "row", "column", "printed_precision"} <= set(c)
                       for c in doc["cells"])


@pytest.mark.parametrize("name", ["ieee-access-2024", "lgv-aisy-2020"])
def test_papers_regress_against_the_reproduction(tmp_path, capsys, name):
    assert run_cli(["reproduce", "-o", str(tmp_path / "r.json")]) == 0
    assert run_cli(["regress", str(tmp_path / "r.json"), "-r", str(REF / f"{name}.json")]) == 0
    out = capsys.readouterr().out
    assert "pass:" in out


def test_table5_estimated_from_table4_within_printed_precision(reproduction):
    ref = load_reference(REF / "ieee-access-2024.json")
    cells = [c for c in ref["cells"] if c["id"].endswith("/Estimated")]
    assert len(cells) == 14
    rep = regress(reproduction, {**ref, "cells": cells})
    assert rep.passed and rep.counts() == {"pass": 14}


def test_table6_from_tables_3_and_5_exactly(reproduction):
    ref = load_reference(REF / "ieee-access-2024.json")
    cells = [c for c in ref["cells"] if c["id"].startswith("table6/")]
    assert len(cells) == 12
    for c in cells:
        kind, sc, lv = c["id"].split("/")[1:]
        assert reproduction["table6"][kind][sc][lv] == c["value"]  # exact


def test_table2_layout_consistent_and_matches_reference(reproduction):
    ref = load_reference(REF / "ieee-access-2024.json")
    t2 = {c["id"]: c["value"] for c in ref["cells"] if c["id"].startswith("table2/")}
    for gt, vals in TABLE2.items():
        for i, v in enumerate(vals):
            assert t2[f"table2/{gt}/cam{i + 1}/distance"] == v[0]
    lay = derive_layout()
    assert lay.inter_point_distance_spread_m() < 0.05
    rep = regress(reproduction, {**ref, "cells": [c for c in ref["cells"]
                                                 if c["id"].startswith("table2/")]})
    assert rep.passed and len(rep.cells) == 99


def test_paper_inconsistencies_are_reported_with_their_size():
    found = {f.what: f for f in paper_consistency()}
    tri = found["Table 3 average vs Table 4 alpha*beta, static/UWB (tripod)"]
    hum = found["Table 3 average vs Table 4 alpha*beta, static/UWB (human)"]
    assert (tri.printed, round(tri.derived, 1)) == (14, 12.0)
    assert (hum.printed, round(hum.derived, 1)) == (22, 19.4)
    s = found["Table 4 S vs 2/sqrt(alpha), static/UWB (tripod)"]
    assert s.derived == pytest.approx(2 / math.sqrt(2.44)) and abs(s.size) > 0.06
    dev = found["Table 5 90% Deviation vs Estimated - Experimental, mobile/UWB"]
    assert (dev.printed, dev.derived) == (-1, 1)
    assert "section IV-A text vs Table 3, UWB (tripod) std" in found
    assert len(found) == 10


def test_lgv_claims_direction(reproduction):
    lg = reproduction["lgv"]
    assert lg["below_20cm"]["vpeak_minus_distance"] > 0
    assert lg["below_40cm"]["vpeak_minus_distance"] > 0
    assert lg["above_1m"]["vpeak_minus_distance"] < 0
    assert lg["comparison"]["better_minus_worse"] > 0
    for u in ("[-3, 8]", "[-1, -3]"):
        assert lg[u]["d_avg"]["vpeak_minus_distance"] < 0
        assert lg[u]["d_max"]["vpeak_minus_distance"] < 0


def test_sample_campaign_against_its_frozen_reference(tmp_path, capsys):
    assert run_cli(["fit", "--out", str(tmp_path / "r"), "-q"]) == 0
    res = tmp_path / "r" / "results.json"
    assert run_cli(["regress", str(res), "-r", str(REF / "sample-campaign.json")]) == 0
    capsys.readouterr()
    # A deliberately perturbed result fails with a readable diff.
    doc = json.loads(res.read_text())
    hum = next(c for c in doc["configurations"] if c["name"] == "UWB (human)")
    hum["stats_m"]["p999"] *= 1.02
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert run_cli(["regress", str(bad), "-r", str(REF / "sample-campaign.json")]) == 1
    out = capsys.readouterr()
    assert "UWB (human)/stats/p999" in out.out and "FAIL" in out.out
    assert "1 cell(s) outside tolerance" in out.err
    # A manifest is evaluated first.
    assert run_cli(["regress", str(SAMPLE / "campaign.toml"), "-r",
                str(REF / "sample-campaign.json")]) == 0


def test_write_reference_and_tolerances(tmp_path):
    doc = {"campaign": "c", "configurations": [{"name": "A", "n": 10,
                                                "stats_m": {"mean": 0.1, "max": None}}]}
    ref = write_reference(doc)
    assert [c["id"] for c in ref["cells"]] == ["A/n", "A/stats/mean"]
    assert regress(doc, ref).passed
    doc["configurations"][0]["stats_m"]["mean"] = 0.100001
    assert not regress(doc, ref).passed
    assert regress(doc, ref, tolerance={"rel": 1e-3}).passed
    assert within(0.5, 1.0, {"printed": 0.5}) and not within(0.4, 1.0, {"printed": 0.5})
    assert within(-3, -8, {"sign": True}) and not within(3, -8, {"sign": True})
    p = tmp_path / "r.json"
    p.write_text("{}")
    with pytest.raises(InputError, match="not a reference file"):
        load_reference(p)
    del doc["configurations"][0]["stats_m"]["mean"]
    rep = regress(doc, ref)
    assert [c.status for c in rep.cells] == ["pass", "missing"]


#: The paper's configurations (alpha, beta [m], GT points, samples) for the coverage test.
COVERAGE_CONFIGURATIONS = {
    "static": [(8.88, 0.0145, 11, 2496), (2.44, 0.0493, 11, 6509), (2.20, 0.0880, 11, 6774)],
    "mobile": [(2.13, 0.1458, 1, 936), (2.46, 0.1034, 1, 2406)],
}


@pytest.mark.slow
@pytest.mark.parametrize("group", ["static", "mobile"])
@pytest.mark.parametrize("correlated,method", [(False, "iid"), (True, "block")])
def test_parameter_recovery_coverage(group, correlated, method):
    """Paper sample counts, 200 seeds: how often the 95% intervals cover the truth.

    Pooled over a group's configurations (600 static, 400 mobile campaigns per check), the
    band is 3 binomial standard deviations either side of 95 % (92.3-97.7 % static,
    91.7-98.3 % mobile; the single test these cells replace pooled all 1000 within 93-97 %
    and floored the groups at 91 % and 90 %): iid draws with the iid interval,
    and correlated draws (AR(1) Gaussian copula per GT point, phi = 0.96 at 50 Hz) with the
    block interval the pipeline reports: the GT-point jackknife-t for the three static
    configurations, the calibrated time-batch jackknife-t for the two walks (only ~20-50
    effective samples each). Per-configuration figures over 1000 seeds are in
    docs/reproduction.md. (The four cells are separate tests, so that parallel workers
    share them; the seeds are those of the single test they replace.)
    """
    from rtls_eval.models.coverage import coverage

    offset = 0 if group == "static" else len(COVERAGE_CONFIGURATIONS["static"])
    hits = [0.0, 0.0]
    runs = 0
    for k, (a, b, pts, n) in enumerate(COVERAGE_CONFIGURATIONS[group], start=offset):
        c = coverage(a, b, pts, n, seeds=200, correlated=correlated, method=method,
                     n_resamples=399, seed=k)
        hits[0] += c.shape * 200
        hits[1] += c.scale * 200
        runs += 200
    sd = (0.95 * 0.05 / runs) ** 0.5
    for j in range(2):  # alpha, beta
        rate = hits[j] / runs
        assert 0.95 - 3 * sd <= rate <= 0.95 + 3 * sd, (group, correlated, j, rate)
