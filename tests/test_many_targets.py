"""Several targets (issue 16): several tags against one reference are refused unless chosen
(``ids``) or pooled on purpose (``pool_ids``); per-id statistics are reported."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.output.results_json import configuration_entry

T0 = 1_700_000_000.0
OFFSETS = {"tag0": 0.10, "tag1": 0.20, "tag2": 0.30}  # metres along y: the exact errors

MANIFEST = '''\
[campaign]
name = "trolley"

[ground_truth]
points = "points.csv"

[sources.uwb]
system = "uwb"
format = "csv"
path = "tags.csv"
columns = {{ t_s = "t", id = "tag", x_m = "x", y_m = "y" }}

[[mobile]]
name = "trolley"
source = "uwb"
reference = {{ path = "mocap.csv", columns = {{ t_s = "t", x_m = "x", y_m = "y" }} }}
{extra}
'''


def trolley(tmp_path, extra="", sequential=False):
    t = T0 + np.arange(0, 60.0, 0.1).round(1)
    pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 60.0], "y_m": [0.0, 0.0]}).to_csv(
        tmp_path / "points.csv", index=False)
    pd.DataFrame({"t": t, "x": t - T0, "y": 0.0}).to_csv(tmp_path / "mocap.csv", index=False)
    rows = []
    for k, (tag, off) in enumerate(OFFSETS.items()):
        tt = t[1:-1] if not sequential else t[1 + 19 * 10 * k: 19 * 10 * (k + 1)]
        rows.append(pd.DataFrame({"t": tt, "tag": tag, "x": tt - T0, "y": off}))
    pd.concat(rows).sort_values("t", kind="stable").to_csv(tmp_path / "tags.csv",
                                                          index=False)
    (tmp_path / "campaign.toml").write_text(MANIFEST.format(extra=extra))
    return tmp_path / "campaign.toml"


def test_several_tags_against_one_reference_are_refused(tmp_path):
    with pytest.raises(InputError) as exc:
        rtls_eval.evaluate(trolley(tmp_path), bootstrap=0, compare=False)
    msg = str(exc.value)
    assert "'tag0', 'tag1', 'tag2'" in msg and "at the same time" in msg
    assert "ids = [" in msg and "pool_ids = true" in msg and "trolley" in msg


def test_a_configuration_selects_its_ids(tmp_path):
    res = rtls_eval.evaluate(trolley(tmp_path, 'ids = ["tag1"]'), models=False)
    c = res["trolley"]
    assert c.n == 598 and c.excluded["other_id"] == 2 * 598
    np.testing.assert_allclose(c.values_m, OFFSETS["tag1"], rtol=0, atol=1e-12)
    assert list(c.ids) == ["tag1"]


def test_pooling_on_purpose_is_recorded_with_per_id_rows(tmp_path):
    res = rtls_eval.evaluate(trolley(tmp_path, "pool_ids = true"), bootstrap=0,
                             compare=False)
    c = res["trolley"]
    assert c.n == 3 * 598
    assert c.stats.mean == pytest.approx(np.mean(list(OFFSETS.values())), abs=1e-12)
    doc = configuration_entry(c)
    assert doc["pool_ids"] is True
    for tag, off in OFFSETS.items():
        assert doc["ids"][tag]["n"] == 598
        assert doc["ids"][tag]["mean"] == pytest.approx(off, abs=1e-12)


def test_ids_one_after_another_are_one_target(tmp_path):
    """A tag swapped mid-walk (or a camera track that restarts) is the same person: the
    ids do not overlap in time, so they are evaluated together, and listed."""
    res = rtls_eval.evaluate(trolley(tmp_path, sequential=True), bootstrap=0, compare=False)
    doc = configuration_entry(res["trolley"])
    assert set(doc["ids"]) == set(OFFSETS) and doc["pool_ids"] is False


def test_the_cli_names_the_ways_out(tmp_path, capsys):
    m = trolley(tmp_path)
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "-q", "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert "pool_ids = true" in err and len(err.strip().splitlines()) == 1
    m.write_text(m.read_text().replace('source = "uwb"', 'source = "uwb"\npool_ids = true'))
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "-q", "--no-figures",
                    "--bootstrap", "0"]) == 0
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert doc["configurations"][0]["pool_ids"] is True


def _bodies(tmp_path, match=""):
    """Three tags, each against its own motion-capture body (bodies 0.5 m apart)."""
    m = trolley(tmp_path, match)
    t = T0 + np.arange(0, 60.0, 0.1).round(1)
    rows = [pd.DataFrame({"t": t, "body": f"body{k}", "x": t - T0, "y": 0.5 * k})
            for k in range(3)]
    pd.concat(rows).to_csv(tmp_path / "mocap.csv", index=False)
    tags = pd.read_csv(tmp_path / "tags.csv")
    k = tags["tag"].str[-1].astype(int)
    tags["y"] = tags["y"] + 0.5 * k  # tag k = body k + its offset
    tags.to_csv(tmp_path / "tags.csv", index=False)
    m.write_text(m.read_text().replace('columns = { t_s = "t", x_m = "x", y_m = "y" } }',
                                       'columns = { t_s = "t", id = "body", x_m = "x", '
                                       'y_m = "y" } }'))
    return m


def test_each_tag_against_its_own_reference_body(tmp_path):
    m = _bodies(tmp_path, 'match = { tag0 = "body0", tag1 = "body1", tag2 = "body2" }')
    c = rtls_eval.evaluate(m, models=False)["trolley"]
    assert c.n == 3 * 598 and not c.pool_ids
    for tag, off in OFFSETS.items():
        assert c.ids[tag].n == 598
        assert c.ids[tag].mean == pytest.approx(off, abs=1e-12)
        assert c.ids[tag].max == pytest.approx(off, abs=1e-12)


def test_per_id_references_refuse_unknown_ids(tmp_path):
    m = _bodies(tmp_path)  # no match: tag0 has no body "tag0"
    with pytest.raises(InputError, match="source id 'tag0' has no reference body 'tag0'"):
        rtls_eval.evaluate(m, models=False)
    m.write_text(m.read_text().replace('source = "uwb"', 'source = "uwb"\n'
                                       'match = { tag0 = "body9" }'))
    with pytest.raises(InputError, match="'body9' the reference file does not hold"):
        rtls_eval.evaluate(m, models=False)


def test_two_bodies_at_one_time_need_an_id_column(tmp_path):
    m = _bodies(tmp_path, 'ids = ["tag0"]')
    m.write_text(m.read_text().replace('id = "body", ', ''))
    with pytest.raises(InputError, match="several bodies in one file need an id column"):
        rtls_eval.evaluate(m, models=False)


STATIC = '''\
[ground_truth]
points = "points.csv"

[sources.uwb]
system = "uwb"
format = "csv"
path = "tags.csv"
columns = { t_s = "t", id = "tag", x_m = "x", y_m = "y" }

[[static]]
name = "two people standing"
source = "uwb"
windows = "windows.csv"
'''


def _standing(tmp_path, windows, extra=""):
    """tag0 stands on P1 then P2 while tag1 stands on P3 (overlapping windows of two
    people); each tag is off its point by a known distance."""
    pd.DataFrame({"point": ["P1", "P2", "P3"], "x_m": [0.0, 5.0, 10.0],
                  "y_m": [0.0, 0.0, 0.0]}).to_csv(tmp_path / "points.csv", index=False)
    t = np.arange(0.0, 20.0, 0.5)
    tag0 = pd.DataFrame({"t": t, "tag": "tag0", "x": np.where(t < 10, 0.0, 5.0), "y": 0.1})
    tag1 = pd.DataFrame({"t": t, "tag": "tag1", "x": 10.0, "y": 0.3})
    pd.concat([tag0, tag1]).sort_values("t", kind="stable").to_csv(tmp_path / "tags.csv",
                                                                  index=False)
    pd.DataFrame(windows, columns=["id", "point", "t_start_s", "t_end_s"]).to_csv(
        tmp_path / "windows.csv", index=False)
    (tmp_path / "campaign.toml").write_text(STATIC + extra)
    return tmp_path / "campaign.toml"


def test_per_id_static_windows_overlap_across_people(tmp_path):
    m = _standing(tmp_path, [("tag0", "P1", 0, 10), ("tag0", "P2", 10, 20),
                             ("tag1", "P3", 0, 20)])
    c = rtls_eval.evaluate(m, models=False)["two people standing"]
    assert c.n == 80 and c.excluded == {}
    assert c.ids["tag0"].n == 40 and c.ids["tag0"].mean == pytest.approx(0.1, abs=1e-12)
    assert c.ids["tag1"].n == 40 and c.ids["tag1"].mean == pytest.approx(0.3, abs=1e-12)
    assert {p: s.n for p, s in c.points.items() if s.n} == {"P1": 20, "P2": 20, "P3": 40}
    assert c.points["P3"].mean == pytest.approx(0.3, abs=1e-12)


def test_per_id_static_windows_match_and_refusals(tmp_path):
    w = [("alice", "P1", 0, 10), ("alice", "P2", 10, 20), ("bob", "P3", 0, 20)]
    m = _standing(tmp_path, w, 'match = { tag0 = "alice", tag1 = "bob" }\n')
    c = rtls_eval.evaluate(m, models=False)["two people standing"]
    assert c.ids["tag1"].mean == pytest.approx(0.3, abs=1e-12)
    m = _standing(tmp_path, w)  # no match: tag0 has no windows "tag0"
    with pytest.raises(InputError, match="source id 'tag0' has no windows 'tag0'"):
        rtls_eval.evaluate(m, models=False)
    m = _standing(tmp_path, w, 'match = { tag0 = "carol" }\n')
    with pytest.raises(InputError, match="'carol' the windows file does not hold"):
        rtls_eval.evaluate(m, models=False)
    # one person's own windows still may not overlap (both lines named)
    m = _standing(tmp_path, [("tag0", "P1", 0, 10), ("tag0", "P2", 5, 20),
                             ("tag1", "P3", 0, 20)])
    with pytest.raises(InputError, match=r"windows of id 'tag0' overlap: line 2 \(P1\) and "
                                         r"line 3 \(P2\)"):
        rtls_eval.evaluate(m, models=False)
    # windows without ids and two people at once: the pooling refusal
    m = _standing(tmp_path, [("x", "P1", 0, 10)])
    pd.read_csv(tmp_path / "windows.csv").drop(columns="id").to_csv(tmp_path / "windows.csv",
                                                                   index=False)
    with pytest.raises(InputError, match="sees several ids at the same time"):
        rtls_eval.evaluate(m, models=False)
    m.write_text(STATIC + 'match = { tag0 = "x" }\n')
    with pytest.raises(InputError, match="match needs a windows file with an id column"):
        rtls_eval.evaluate(m, models=False)


@pytest.mark.parametrize("ids", [["t1"], ["t1", "t2"], ["t1", None]])
@pytest.mark.parametrize("categorical", [False, True])
def test_id_summaries_equal_the_grouped_statistics(ids, categorical):
    """One tag's statistics are the pooled ones (not recomputed); several tags, or a
    missing id, are grouped: both equal summarize_by_point by id, field for field."""
    import numpy as np
    import pandas as pd

    from rtls_eval.engine.memory import SampleErrors
    from rtls_eval.metrics import summarize_by_point

    rng = np.random.default_rng(len(ids))
    n = 3000
    col = np.array(ids, dtype=object)[rng.integers(0, len(ids), n)]
    dx, dy = rng.normal(0, 0.1, n), rng.normal(0.02, 0.1, n)
    frame = pd.DataFrame({"t_s": np.arange(n) / 10.0,
                          "id": pd.Categorical(col) if categorical else col,
                          "dx_m": dx, "dy_m": dy, "error_m": np.hypot(dx, dy)})
    got = SampleErrors(frame).id_summaries()
    want = summarize_by_point(frame, "error_m", by="id")
    assert got == want
    assert len(got) == len([i for i in ids if i is not None])


def test_errors_frames_keep_the_magnitude_and_derive_the_vector(tmp_path):
    """An errors frame holds error_m, not the vector columns; error_vectors gives
    x - x_gt, y - y_gt, whose hypot is error_m and whose mean is the reported bias."""
    from conftest import SAMPLE
    from rtls_eval.metrics import error_vectors

    res = rtls_eval.evaluate(SAMPLE / "campaign.toml", models=False)
    c = next(x for x in res.configurations if x.name == "UWB (tripod)")
    f = c.errors.frame
    assert "dx_m" not in f.columns and "dy_m" not in f.columns
    dx, dy = error_vectors(f)
    assert np.array_equal(dx, f["x_m"].to_numpy() - f["x_gt_m"].to_numpy())
    assert np.array_equal(np.hypot(dx, dy), f["error_m"].to_numpy())
    assert c.stats.bias_x == float(np.mean(dx)) and c.stats.bias_y == float(np.mean(dy))
    assert error_vectors(f.assign(dx_m=1.0, dy_m=2.0))[0][0] == 1.0  # an export's columns
    delta = next(x for x in res.configurations if x.kind == "delta")
    assert error_vectors(delta.errors.frame) is None


def test_a_repeated_time_is_found_as_pandas_finds_it():
    """The delta's several-ids check finds a shared time as ``Series.duplicated`` does:
    time-sorted samples by their neighbours, unsorted ones and NaN by the hash."""
    import numpy as np
    import pandas as pd

    from rtls_eval.engine.steps import _repeats_a_time

    rng = np.random.default_rng(0)
    cases = [np.empty(0), np.array([1.0]), np.arange(10.0), np.r_[0.0, 1.0, 1.0, 2.0],
             np.array([3.0, 1.0, 2.0, 1.0]), np.array([3.0, 1.0, 2.0]),
             np.array([0.0, np.nan, np.nan]), np.array([0.0, np.nan, 1.0])]
    cases += [np.sort(rng.integers(0, 50, 40) * 0.02) for _ in range(20)]
    cases += [rng.integers(0, 500, 40) * 0.02 for _ in range(20)]
    got = [_repeats_a_time(t) for t in cases]
    assert got == [bool(pd.Series(t).duplicated().any()) for t in cases]
    assert any(got) and not all(got)
