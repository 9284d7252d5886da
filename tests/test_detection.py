"""CLEAR-MOD detection evaluation on a hand-built scene with known assignments."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

import rtls_eval
from conftest import run_cli
from rtls_eval.detection import evaluate_detections, evaluate_frames
from rtls_eval.exceptions import InputError

GATE = 0.5
#: Frames: people (id, x, y) and detections (x, y). Expected per frame in comments.
TRUTH = [
    (1.0, "A", 0.0, 0.0), (1.0, "B", 2.0, 0.0),           # both found
    (2.0, "A", 0.0, 0.0), (2.0, "B", 2.0, 0.0),           # A found, B missed (FN)
    (3.0, "A", 0.0, 0.0),                                  # A found, one false positive
    (4.0, "A", 0.0, 0.0), (4.0, "B", 0.5, 0.0),           # near-tie at the gate
    (5.0, "A", 0.0, 0.0), (5.0, "B", 2.0, 0.0),           # frame with only misses
]
DETS = [
    (1.0, 0.1, 0.0), (1.0, 2.0, 0.2),
    (2.0, 0.0, 0.3),
    (3.0, 0.0, 0.1), (3.0, 5.0, 5.0),
    # frame 4: one detection at x = 0.25 is 0.25 from A and from B (a tie); a second at
    # x = 1.0 is 0.5 from B (exactly the gate: a match) and 1.0 from A (beyond it): only
    # (x=0.25, A) with (x=1.0, B) matches both, and the assignment finds it.
    (4.0, 0.25, 0.0), (4.0, 1.0, 0.0),
    (6.0, 9.0, 9.0),                                       # frame with only a false positive
]


def frames():
    truth = pd.DataFrame(TRUTH, columns=["t_s", "id", "x_m", "y_m"])
    det = pd.DataFrame(DETS, columns=["t_s", "x_m", "y_m"])
    return det, truth


def test_counts_moda_modp_and_matched_errors_are_exact():
    det, truth = frames()
    matched, c = evaluate_detections(det, truth, GATE)
    d = sorted(np.hypot(matched["x_m"] - matched["x_gt_m"], matched["y_m"] - matched["y_gt_m"]))
    want = sorted([0.1, 0.2, 0.3, 0.1, 0.25, 0.5])
    np.testing.assert_allclose(d, want, atol=1e-12)
    assert (c.tp, c.fp, c.fn, c.n_gt, c.n_det) == (6, 2, 3, 9, 8)
    assert c.precision == pytest.approx(6 / 8) and c.recall == pytest.approx(6 / 9)
    assert c.moda == pytest.approx(1 - (3 + 2) / 9)
    assert c.modp == pytest.approx(sum(1 - x / GATE for x in want) / 6)
    assert (c.frames, c.frames_truth_only, c.frames_detections_only) == (6, 1, 1)
    f4 = matched[matched["t_s"] == 4.0].sort_values("x_m")
    assert list(f4["id_gt"]) == ["A", "B"]


def test_assignment_equals_scipy_on_random_frames():
    rng = np.random.default_rng(5)
    truth = pd.DataFrame({"t_s": np.repeat(np.arange(50.0), 8), "id": list("abcdefgh") * 50,
                          "x_m": rng.uniform(0, 5, 400), "y_m": rng.uniform(0, 5, 400)})
    det = pd.DataFrame({"t_s": np.repeat(np.arange(50.0), 7), "x_m": rng.uniform(0, 5, 350),
                        "y_m": rng.uniform(0, 5, 350)})
    matched, c = evaluate_detections(det, truth, 1.0)
    tp, total = 0, 0.0
    for f in range(50):
        a = det[det.t_s == f][["x_m", "y_m"]].to_numpy()
        b = truth[truth.t_s == f][["x_m", "y_m"]].to_numpy()
        dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        r, k = linear_sum_assignment(np.where(dist <= 1.0, dist, 1e9))
        good = dist[r, k] <= 1.0
        tp += int(good.sum())
        total += float(dist[r, k][good].sum())
    assert c.tp == tp and c.fp == 350 - tp and c.fn == 400 - tp
    d = np.hypot(matched["x_m"] - matched["x_gt_m"], matched["y_m"] - matched["y_gt_m"])
    assert float(d.sum()) == pytest.approx(total, rel=1e-12)  # the same optimum
    assert not matched.duplicated(["t_s", "id_gt"]).any()  # a person matched once


def test_a_star_takes_its_nearest_candidate():
    """One detection between two people with no other candidate: it matches the nearer."""
    truth = pd.DataFrame({"t_s": [1.0, 1.0], "id": ["A", "B"], "x_m": [0.0, 0.6],
                          "y_m": [0.0, 0.0]})
    det = pd.DataFrame({"t_s": [1.0], "x_m": [0.35], "y_m": [0.0]})
    matched, c = evaluate_detections(det, truth, 0.5)
    assert (c.tp, c.fp, c.fn) == (1, 0, 1) and list(matched["id_gt"]) == ["B"]
    person = pd.DataFrame({"t_s": [1.0], "id": ["A"], "x_m": [0.0], "y_m": [0.0]})
    two = pd.DataFrame({"t_s": [1.0, 1.0], "x_m": [0.3, -0.1], "y_m": [0.0, 0.0]})
    matched, c = evaluate_detections(two, person, 0.5)
    assert (c.tp, c.fp) == (1, 1) and matched["x_m"].tolist() == [-0.1]


def test_bad_input(tmp_path):
    det, truth = frames()
    with pytest.raises(InputError, match="gate_m must be a positive"):
        evaluate_detections(det, truth, 0.0)
    twice = pd.concat([truth, truth.iloc[[0]]], ignore_index=True)
    with pytest.raises(InputError, match=r"person 'A' appears twice in the frame at t = 1\.000"):
        evaluate_detections(det, twice, GATE)


def test_a_crowded_frame_stays_fast():
    rng = np.random.default_rng(1)
    n = 3000
    truth = pd.DataFrame({"t_s": 1.0, "id": [f"p{i}" for i in range(n)],
                          "x_m": rng.uniform(0, 100, n), "y_m": rng.uniform(0, 100, n)})
    det = truth[["t_s", "x_m", "y_m"]] + [0.0, 0.05, 0.0]
    _, c = evaluate_detections(det, truth, 0.5)
    assert c.tp >= n - 5  # near neighbours may swap; the count is what matters


MANIFEST = '''\
[ground_truth]
points = "points.csv"

[sources.det]
system = "cv"
format = "csv"
path = "detections.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[[detection]]
name = "CV detector"
source = "det"
truth = { path = "people.csv", columns = { t_s = "t", id = "person", x_m = "x", y_m = "y" } }
gate_m = 0.5
'''


def test_a_detection_configuration_end_to_end(tmp_path, capsys):
    det, truth = frames()
    pd.DataFrame({"point": ["P"], "x_m": [0.0], "y_m": [0.0]}).to_csv(tmp_path / "points.csv",
                                                                      index=False)
    det.rename(columns={"t_s": "t", "x_m": "x", "y_m": "y"}).to_csv(
        tmp_path / "detections.csv", index=False)
    truth.rename(columns={"t_s": "t", "id": "person", "x_m": "x", "y_m": "y"}).to_csv(
        tmp_path / "people.csv", index=False)
    (tmp_path / "campaign.toml").write_text(MANIFEST)
    res = rtls_eval.evaluate(tmp_path / "campaign.toml", bootstrap=0, compare=False)
    c = res["CV detector"]
    assert c.kind == "detection" and c.n == 6 and c.excluded == {"false_positive": 2}
    assert c.detection is not None and c.detection.tp == 6
    assert c.stats.mean == pytest.approx(np.mean([0.1, 0.2, 0.3, 0.1, 0.25, 0.5]))
    assert run_cli(["fit", str(tmp_path / "campaign.toml"), "--out", str(tmp_path / "o"),
                    "--no-figures", "--bootstrap", "0"]) == 0
    out = capsys.readouterr().out
    assert "CLEAR-MOD" in out and "MODA" in out
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    dd = doc["configurations"][0]["detection"]
    assert dd["fn"] == 3 and math.isclose(dd["moda"], 1 - 5 / 9)
    per = pd.read_csv(tmp_path / "o" / doc["configurations"][0]["detection_frames_file"])
    assert per.columns.tolist() == ["t_s", "n_gt", "n_det", "tp", "fp", "fn"]
    assert per["t_s"].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert per[["tp", "fp", "fn"]].to_numpy().tolist() == [
        [2, 0, 0], [1, 0, 1], [1, 1, 0], [2, 0, 0], [0, 0, 2], [0, 1, 0]]
    m = tmp_path / "campaign.toml"
    m.write_text(MANIFEST.replace("gate_m = 0.5", "gate_m = -1"))
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o2"), "-q"]) == 1
    assert "gate_m must be positive" in capsys.readouterr().err


def test_identity_switches_when_tracks_carry_ids():
    t = np.repeat([1.0, 2.0, 3.0, 4.0], 2)
    truth = pd.DataFrame({"t_s": t, "id": ["A", "B"] * 4, "x_m": [0.0, 5.0] * 4,
                          "y_m": 0.0})
    # A is tracked as 7, 7, 9 (switch), 9; B as 8, 8, 8, 7 (switch to A's old id)
    det = pd.DataFrame({"t_s": t, "id": ["7", "8", "7", "8", "9", "8", "9", "7"],
                        "x_m": [0.1, 5.1] * 4, "y_m": 0.0})
    _, c = evaluate_detections(det, truth, 0.5)
    assert c.tp == 8 and c.id_switches == 2
    _, c = evaluate_detections(det.drop(columns="id"), truth, 0.5)
    assert c.id_switches is None


def test_detections_with_nan_are_counted_not_matched(tmp_path):
    from rtls_eval.io import read_positions

    p = tmp_path / "d.csv"
    p.write_text("t,x,y\n1,0.1,0\n1,nan,0\n2,,1\n")
    with pytest.warns(Warning, match="without a usable time or position"):
        det, meta = read_positions("csv", str(p), system="cv",
                                   columns={"t_s": "t", "x_m": "x", "y_m": "y"})
    assert meta.skipped == {"nan_position": 2} and len(det) == 1


def test_two_by_two_components_equal_scipy_and_the_per_frame_series():
    """Pairs of people close together (contested 2 x 2 components, three or four pairs
    within the gate), solved in closed form, against linear_sum_assignment per frame."""
    rng = np.random.default_rng(11)
    n = 400
    t = np.repeat(np.arange(n) * 0.1, 2)
    gx = np.repeat(rng.uniform(0, 50, n), 2) + np.tile([0.0, 0.4], n)
    gy = np.repeat(rng.uniform(0, 50, n), 2)
    truth = pd.DataFrame({"t_s": t, "id": np.tile(["a", "b"], n), "x_m": gx, "y_m": gy})
    det = pd.DataFrame({"t_s": t, "x_m": gx + rng.normal(0, 0.25, 2 * n),
                        "y_m": gy + rng.normal(0, 0.25, 2 * n)})
    matched, c, per = evaluate_frames(det, truth, 0.5)
    tp, total, tp_frame = 0, 0.0, []
    for k in range(n):
        a = det.iloc[2 * k:2 * k + 2][["x_m", "y_m"]].to_numpy()
        b = truth.iloc[2 * k:2 * k + 2][["x_m", "y_m"]].to_numpy()
        dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        r, q = linear_sum_assignment(np.where(dist <= 0.5, dist, 1e9))
        good = dist[r, q] <= 0.5
        tp_frame.append(int(good.sum()))
        total += float(dist[r, q][good].sum())
    tp = sum(tp_frame)
    assert c.tp == tp and c.fp == 2 * n - tp
    d = np.hypot(matched["x_m"] - matched["x_gt_m"], matched["y_m"] - matched["y_gt_m"])
    assert float(d.sum()) == pytest.approx(total, rel=1e-12)
    np.testing.assert_allclose(per["t_s"], np.arange(n) * 0.1, atol=1e-9)
    assert per["tp"].tolist() == tp_frame
    assert (per["n_gt"] == 2).all() and (per["fp"] == 2 - per["tp"]).all()
    assert (per["fn"] == per["fp"]).all()


@pytest.mark.parametrize("seed", range(30))
def test_component_labels_are_scipys_connected_components(seed):
    """The candidate graph's components: scipy.sparse.csgraph's labels exactly (numbered
    by their smallest node; isolated nodes, repeated edges, loops, long chains)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from rtls_eval.detection import component_labels

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    e = int(rng.integers(0, 2 * n))
    u, v = rng.integers(0, n, e), rng.integers(0, n, e)
    if seed % 5 == 0:  # a chain through the nodes in a random order: many passes' worth
        walk = rng.permutation(n)
        u, v = walk[:-1], walk[1:]
    graph = coo_matrix((np.ones(u.size, np.int8), (u, v)), shape=(n, n))
    want = connected_components(graph, directed=False)[1]
    got = component_labels(u, v, n)
    assert np.array_equal(got, want) and got.dtype == want.dtype


def test_a_detection_evaluation_of_pairs_and_stars_does_not_import_scipy_sparse():
    """The detection configuration of the sample (one and two people per frame) needs no
    scipy.sparse: its import was 0.25-0.35 s of a Table 3 fit."""
    import subprocess
    import sys

    code = ("import sys\n"
            "import pandas as pd\n"
            "from rtls_eval.detection import evaluate_detections\n"
            f"truth = pd.DataFrame({TRUTH!r}, columns=['t_s', 'id', 'x_m', 'y_m'])\n"
            f"det = pd.DataFrame({DETS!r}, columns=['t_s', 'x_m', 'y_m'])\n"
            f"_, c = evaluate_detections(det, truth, {GATE!r})\n"
            "print(c.tp, c.fp, c.fn)\n"
            "print(sorted(m for m in sys.modules if m.startswith('scipy.sparse')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out == ["6 2 3", "[]"]


def _spans_campaign(tmp_path, truth_frames, det_frames, det_offset_s=0.0):
    """Two people walking; the truth over ``truth_frames`` and the detections (the people
    2 cm off) over ``det_frames`` frames of 0.1 s, shifted by ``det_offset_s``."""
    pd.DataFrame({"point": ["P"], "x_m": [0.0], "y_m": [0.0]}).to_csv(tmp_path / "points.csv",
                                                                      index=False)
    t = np.round(np.arange(truth_frames) * 0.1 + 1000.0, 6)
    rows = [(tt, pid, 1.0 + 0.01 * k + 3 * j, 2.0) for k, tt in enumerate(t)
            for j, pid in enumerate("AB")]
    truth = pd.DataFrame(rows, columns=["t", "person", "x", "y"])
    truth.to_csv(tmp_path / "people.csv", index=False)
    det = truth[truth["t"] < t[det_frames - 1] + 1e-9].rename(columns={"person": "track"})
    det = det.assign(t=det["t"] + det_offset_s, x=det["x"] + 0.02).drop(columns="track")
    det.to_csv(tmp_path / "detections.csv", index=False)
    (tmp_path / "campaign.toml").write_text(MANIFEST)
    return tmp_path / "campaign.toml"


def test_mismatched_spans_are_named_with_the_window_that_aligns_them(tmp_path):
    """Truth over 400 frames, detections over 40: the run warns, naming both spans and
    the window where both are, instead of reporting a recall of 0.1 as the detector's."""
    import warnings

    m = _spans_campaign(tmp_path, 400, 40)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    c = res["CV detector"].detection
    assert c.recall == pytest.approx(0.1) and c.frames_truth_only == 360
    text = next(str(w.message) for w in caught if "evaluated frames" in str(w.message))
    assert "90 %" in text and "only truth (360)" in text
    assert "[1000.000, 1039.900] s" in text and "[1000.000, 1003.900] s" in text
    assert "window = { t_start_s = 1000.000, t_end_s = 1003.900 }" in text
    assert any("evaluated frames" in n for n in res.warnings)


def test_frame_times_that_never_meet_are_named_not_the_reader(tmp_path):
    """Detections 5 ms off the truth's frames: every record is read and none pairs; the
    error says the frame times do not meet and how far apart they are."""
    from rtls_eval.exceptions import AlignmentError

    m = _spans_campaign(tmp_path, 100, 100, det_offset_s=0.005)
    with pytest.raises(AlignmentError) as info:
        rtls_eval.evaluate(m, bootstrap=0, compare=False)
    text = str(info.value)
    assert "do not meet" in text and "0.005 s away" in text
    assert "column mapping" not in text
