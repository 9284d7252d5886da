"""Features tested together: the real driver, with the model comparison and the intervals on,
over configuration kinds x input hazards, and over small-values policies x comparison x
intervals. No cell may lose a model, drop a point or give a wrong count silently.

The hazard cells compare a run on a file with one bad row against a run on the same file
with that row deleted: the validation boundary must make them the same campaign (every
statistic, model, interval and count equal), and say what it dropped, with its line.
"""

from __future__ import annotations

import math
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rtls_eval
from conftest import run_cli
from rtls_eval.io.tabular import read_csv
from rtls_eval.output.results_json import campaign_document, configuration_entry
from rtls_eval.validate import MAX_COORDINATE_M

#: file of each kind's configuration in the small simulated campaign, and its x column
KIND_FILES = {"static": ("uwb_static_tripod.csv", "x"), "mobile": ("uwb_mobile.csv", "x"),
              "detection": ("cv_pair.csv", "x")}
#: a bad value in the source's unit, and the reason it is counted under (None: a row kept)
HAZARDS = {"nan": ("", "nan_position"), "inf": ("inf", "infinite_position"),
           "1e300": ("1e300", "out_of_range_position"),
           "duplicate": (None, "duplicate")}


def small_campaign(d):
    """The small simulated campaign of these cells (CSV sources, two seconds per point)."""
    try:
        run_cli(["simulate", "--out", str(d), "--format", "csv", "--dwell-s", "2", "-q"])
    except SystemExit:
        pass
    m = d / "campaign.toml"
    # two seconds per point: the CV tracks overlap, pooled on purpose
    m.write_text(m.read_text().replace('name = "CV static"\n',
                                       'name = "CV static"\npool_ids = true\n'))
    return d


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return small_campaign(tmp_path_factory.mktemp("small") / "camp")


def put_hazard(bad, ref, kind, hazard):
    """Write ``hazard`` into the ``kind`` configuration's file of ``bad`` (``ref``: the
    same campaign without the bad row, or None); returns (reason counted, line of the bad
    row)."""
    file, column = KIND_FILES[kind]
    value, reason = HAZARDS[hazard]
    lines = (bad / file).read_text().splitlines()
    head = lines[0].split(",")
    row = len(lines) // 2  # a row in use (inside the windows, the route and the frames)
    if value is None:  # the same row twice: counted once
        lines.insert(row + 1, lines[row])
    else:
        cells = lines[row].split(",")
        cells[head.index(column)] = value
        gone = lines.pop(row)
        if ref is not None:
            (ref / file).write_text("\n".join(lines) + "\n")
        lines.insert(row, ",".join(cells))
        assert gone != lines[row]
    (bad / file).write_text("\n".join(lines) + "\n")
    return reason, row + 1


def empty_window(folder):
    """Move one static window of the tripod to a day without samples; returns its point."""
    w = folder / "static_windows_tripod.csv"
    lines = w.read_text().splitlines()
    point, t0, t1 = lines[3].split(",")
    lines[3] = f"{point},{float(t0) - 1e6},{float(t1) - 1e6}"  # a wrong day: no sample
    w.write_text("\n".join(lines) + "\n")
    return point


def _copy(small, tmp_path, name):
    d = tmp_path / name
    shutil.copytree(small, d)
    return d


def _evaluate(folder):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = rtls_eval.evaluate(folder / "campaign.toml", bootstrap=200)
    return res, [str(w.message) for w in caught]


def _configurations(res):
    doc = campaign_document(res)
    return {c["name"]: c for c in doc["configurations"]}, doc


def _assert_every_model_or_reason(configs, notes):
    for name, c in configs.items():
        if "gamma" in c:
            assert "ci" in c["gamma"] or any(f"no 95% interval for {name!r}" in n
                                             for n in notes), name
        else:
            assert c.get("fit_error"), name  # one named reason


@pytest.mark.parametrize("hazard", list(HAZARDS))
@pytest.mark.parametrize("kind", list(KIND_FILES))
def test_one_bad_row_is_the_campaign_without_it(small, tmp_path, kind, hazard):
    file = KIND_FILES[kind][0]
    value = HAZARDS[hazard][0]
    bad = _copy(small, tmp_path, "bad")
    ref = _copy(small, tmp_path, "ref")
    reason, line = put_hazard(bad, ref, kind, hazard)
    got, got_warnings = _evaluate(bad)
    want, _ = _evaluate(ref)
    got_configs, got_doc = _configurations(got)
    want_configs, _ = _configurations(want)
    _assert_every_model_or_reason(got_configs, got_doc.get("warnings", []))
    assert set(got_configs) == set(want_configs)
    for name in want_configs:  # the same campaign: every number equal
        mine, theirs = dict(got_configs[name]), dict(want_configs[name])
        for entry in (mine, theirs):
            entry.pop("errors_file", None)
        # a configuration of the source counts the dropped row among its exclusions
        excluded = dict(mine.pop("excluded"))
        assert excluded.pop(reason, 1) == 1, name
        assert excluded == theirs.pop("excluded"), name
        assert mine == theirs, name
    source = next(key for key, value in got_doc["sources"].items()
                  if value["path"].endswith(file))
    assert got_doc["sources"][source]["skipped"].get(reason) == 1
    if value is not None:  # named with its line (the header is line 1)
        assert any(f"{reason}=1 (first on line {line})" in w for w in got_warnings), \
            got_warnings


def test_a_window_without_samples_keeps_its_point(small, tmp_path):
    d = _copy(small, tmp_path, "win")
    point = empty_window(d)
    res, caught = _evaluate(d)
    configs, doc = _configurations(res)
    tripod = configs["UWB (tripod)"]
    assert tripod["points"][point]["n"] == 0 and tripod["points"][point]["mean"] is None
    assert len(tripod["points"]) == 11
    assert any(f"point {point!r}" in m and "n 0" in m for m in caught)
    _assert_every_model_or_reason(configs, doc.get("warnings", []))
    assert "gamma" in tripod and "ci" in tripod["gamma"]


@pytest.mark.parametrize("intervals", [True, False])
@pytest.mark.parametrize("compare", [True, False])
@pytest.mark.parametrize("policy", ["floor", "censor", "refuse"])
def test_small_values_policies_with_their_neighbours(tmp_path, policy, compare, intervals):
    """A grid detector with exact zeros under each policy, with and without the comparison
    and the intervals: a model with its interval (and comparison), or, refusing the zeros,
    one reason naming the options."""
    from test_small_values import grid_detector

    m = grid_detector(tmp_path, frames=400)
    text = m.read_text()
    if policy == "floor":
        text = text.replace('zeros = "censor"\n', "min_error_m = 0.001\n")
    elif policy == "refuse":
        text = text.replace('zeros = "censor"\n', "")
    m.write_text(text)
    res = rtls_eval.evaluate(m, bootstrap=200 if intervals else 0, compare=compare)
    c = res["grid detector"]
    if policy == "refuse":
        assert c.gamma is None and "min_error_m" in (c.fit_error or "") \
            and "censor" in (c.fit_error or "")
        return
    assert c.gamma is not None
    d = configuration_entry(c)["gamma"]
    assert d["small_values"]["rule"] == policy
    assert (c.ci is not None) == intervals
    if intervals:
        assert c.ci.shape[0] < c.gamma.shape < c.ci.shape[1]
    assert bool(c.models) == compare
    if compare:
        gamma_fit = next(f for f in c.models if f.family == "gamma")
        assert gamma_fit.loglik == pytest.approx(c.gamma.loglik, rel=1e-9)
        assert gamma_fit.n == c.n


FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([1e300, -1e300, 1e154, MAX_COORDINATE_M,
                                    math.nextafter(MAX_COORDINATE_M, math.inf), 0.0]))


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(FLOATS, FLOATS, FLOATS, FLOATS), min_size=1, max_size=12))
def test_the_boundary_keeps_finite_rows_or_counts_them(tmp_path_factory, rows):
    """Any float in any coordinate column (and the time): a row is either returned, with a
    finite time and usable coordinates, or counted under one reason."""
    path = tmp_path_factory.mktemp("prop") / "p.csv"
    with path.open("w") as f:
        f.write("t_s,x_m,y_m,z_m\n")
        for i, (t, x, y, z) in enumerate(rows):
            t = t if i % 3 else float(i)  # most rows with a plain time
            f.write(",".join("" if math.isnan(v) else repr(v) for v in (t, x, y, z)) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df, meta = rtls_eval.io.read_positions("csv", str(path))
    assert len(df) + sum(meta.skipped.values()) == len(rows)
    for c in ("x_m", "y_m"):
        v = df[c].to_numpy()
        assert np.all(np.isfinite(v)) and np.all(np.abs(v) <= MAX_COORDINATE_M)
    z = df["z_m"].to_numpy()
    assert np.all(np.isnan(z) | (np.abs(z) <= MAX_COORDINATE_M))
    assert np.all(np.isfinite(df["t_s"].to_numpy()))
    # the reader alone (read_csv) already applies the rule: the boundary finds nothing new
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        direct, _ = read_csv(path)
    assert len(direct) == len(df)


def test_an_infinite_detection_in_a_capture_costs_only_itself(tmp_path):
    """The issue's reproduction on the bundled capture: one detection's x written as
    1e999 (what orjson refuses and the standard library reads as inf). The run equals the
    run without that detection (not without its frame), and the skip names its line. (The
    models with their neighbours are the matrix above; here the counts.)"""
    import gzip
    import json

    from rtls_eval.data import sample_dir

    bad = tmp_path / "bad"
    ref = tmp_path / "ref"
    shutil.copytree(sample_dir(), bad)
    shutil.copytree(sample_dir(), ref)
    lines = gzip.decompress((bad / "cv_pair.jsonl.gz").read_bytes()).decode().splitlines()
    line = 9
    msg = json.loads(lines[line])
    first = msg["payload"]["detections"][0]
    broken = lines[line].replace(f'"x":{first["x"]}', '"x":1e999', 1)
    assert broken != lines[line]
    msg["payload"]["detections"] = msg["payload"]["detections"][1:]
    ref_lines = [*lines[:line], json.dumps(msg, separators=(",", ":")), *lines[line + 1:]]
    lines[line] = broken
    (bad / "cv_pair.jsonl.gz").write_bytes(gzip.compress(("\n".join(lines) + "\n").encode()))
    (ref / "cv_pair.jsonl.gz").write_bytes(
        gzip.compress(("\n".join(ref_lines) + "\n").encode()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = rtls_eval.evaluate(bad / "campaign.toml", bootstrap=0, compare=False)
        want = rtls_eval.evaluate(ref / "campaign.toml", bootstrap=0, compare=False)
    g, w = got["CV detector"].detection, want["CV detector"].detection
    assert g is not None and w is not None
    assert (g.tp, g.fp, g.fn, g.n_det, g.frames) == (w.tp, w.fp, w.fn, w.n_det, w.frames)
    assert g.moda == w.moda and g.modp == w.modp
    skipped = campaign_document(got)["sources"]["cv_pair"]
    assert skipped["skipped"].get("infinite_position") == 1
    assert "malformed_line" not in skipped["skipped"]
    assert line + 1 in skipped["details"]["problems"]["infinite_position"]["lines"]


def test_strict_names_the_line_and_the_field(tmp_path):
    from rtls_eval.exceptions import InputError

    path = tmp_path / "p.csv"
    path.write_text("t_s,x_m,y_m\n1734500000.0,1,2\n1734500001.0,1,inf\n")
    with pytest.raises(InputError) as info:
        rtls_eval.io.read_positions("csv", str(path), strict=True)
    assert info.value.line == 3 and info.value.field == "y_m"
    assert "infinite_position" in str(info.value)


@pytest.mark.parametrize("policy", ["floor", "censor"])
def test_every_kind_keeps_its_model_under_a_small_values_policy(small, tmp_path, policy):
    """The policy on every table of the campaign (static, mobile, detection, delta), with
    the model comparison and the intervals on: every configuration keeps its Gamma model,
    fitted under the policy, with its interval or one named reason, and a comparison whose
    Gamma is that same fit (the censored likelihood under ``censor``)."""
    import tomllib

    import tomli_w

    threshold = 0.005  # [m]: the floor, or half the declared 1 cm resolution
    d = _copy(small, tmp_path, policy)
    manifest = d / "campaign.toml"
    doc = tomllib.loads(manifest.read_text())
    for table in ("static", "mobile", "detection", "delta"):
        for entry in doc.get(table, []):
            entry.update({"min_error_m": threshold} if policy == "floor"
                         else {"zeros": "censor", "resolution_m": 2 * threshold})
    manifest.write_text(tomli_w.dumps(doc))
    res, _ = _evaluate(d)
    configs, out = _configurations(res)
    _assert_every_model_or_reason(configs, out.get("warnings", []))
    below_total = 0
    for c in res.configurations:
        assert c.gamma is not None, (c.name, c.fit_error)
        assert c.small_values.rule == policy and configs[c.name]["gamma"]["small_values"][
            "rule"] == policy
        values = c.values_m
        assert values is not None
        below = int(np.count_nonzero(values < threshold))
        below_total += below
        if policy == "censor":
            assert c.gamma.n_censored == below and c.gamma.censored_below == threshold
        else:
            assert c.gamma.n_floored == below
        gamma_fit = next(f for f in c.models if f.family == "gamma")
        assert gamma_fit.loglik == pytest.approx(c.gamma.loglik, rel=1e-9), c.name
        if policy == "censor" and below:  # (no value below it: nothing is censored)
            assert "gauss+gamma" in c.models_left_out, c.name
    assert below_total > 0  # the policy did something
