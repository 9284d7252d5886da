"""Multi-camera fusion: Algorithm 1 branches, regions, calibration, fusion, the sample."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from conftest import SAMPLE, run_cli
from rtls_eval.camera import (
    Calibration,
    CameraStats,
    Region,
    Thresholds,
    baseline_average,
    calibrate,
    fuse,
    select_best,
)
from rtls_eval.engine import evaluate_cameras
from rtls_eval.exceptions import InputError, InputWarning


def cs(cam, avg, sd, n):
    return CameraStats(cam, avg, sd, sd * sd, n)


def test_algorithm1_every_branch():
    assert select_best([]) == (None, "none")
    assert select_best([cs("a", 0.1, 0.02, 0)]) == (None, "none")  # numel 0: not a candidate
    assert select_best([cs("a", 0.3, 0.1, 10)]) == ("a", "single")
    # s1 clearly better: keep it.
    assert select_best([cs("a", 0.10, 0.02, 500), cs("b", 0.30, 0.08, 500)]) == ("a", "s1")
    # Condition 1: s2 less than 30% worse on average and steadier.
    assert select_best([cs("a", 0.10, 0.04, 500), cs("b", 0.12, 0.03, 500)]) == (
        "b", "s2:condition1")
    # Same averages but s2 not steadier: condition 1 fails.
    assert select_best([cs("a", 0.10, 0.03, 500), cs("b", 0.12, 0.04, 500)])[0] == "a"
    # Condition 2: s1 is a few lucky detections; s2 has 20x the samples, similar variance.
    assert select_best([cs("a", 0.10, 0.030, 20), cs("b", 0.12, 0.035, 400)]) == (
        "b", "s2:condition2")
    # ... but not with only 4x the samples.
    assert select_best([cs("a", 0.10, 0.030, 100), cs("b", 0.12, 0.035, 400)])[0] == "a"
    # The two best of three are compared; order of input does not matter.
    three = [cs("c", 0.5, 0.1, 900), cs("b", 0.12, 0.03, 500), cs("a", 0.10, 0.04, 500)]
    assert select_best(three)[0] == "b"


def test_pseudocode_and_prose_readings_differ():
    # var ratio (0.05/0.02)^2 = 6.25 >= 1.7, mean ratio 1.5 < 1.7, 10x the samples.
    c = [cs("a", 0.10, 0.02, 50), cs("b", 0.15, 0.05, 500)]
    assert select_best(c, Thresholds(rule="pseudocode"))[0] == "a"
    assert select_best(c, Thresholds(rule="prose")) == ("b", "s2:condition2")
    with pytest.raises(InputError, match="unknown Algorithm 1 rule"):
        Thresholds(rule="vote")
    # Thresholds are configurable.
    assert select_best([cs("a", 0.10, 0.04, 500), cs("b", 0.12, 0.03, 500)],
                       Thresholds(avg_ratio=1.1))[0] == "a"


def test_regions():
    sq = Region("c", polygon=np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]))
    np.testing.assert_array_equal(
        sq.contains(np.array([[1.0, 0.5], [2.0, 0.5], [2.1, 0.5], [0.0, 0.0]])),
        [True, True, False, True])
    el = Region("c", centre=(0.0, 0.0), semi_axes=(2.0, 0.5), angle_deg=90.0)
    np.testing.assert_array_equal(el.contains(np.array([[0.0, 1.9], [1.9, 0.0], [0.4, 0.0]])),
                                  [True, False, True])
    r = Region.from_table({"camera": "cam1", "ellipse": {"centre": [1, 2], "semi_axes": [3, 1]}})
    assert r.semi_axes == (3.0, 1.0) and Region.from_table(r.to_dict()) == r
    with pytest.raises(InputError, match="exactly one of polygon or ellipse"):
        Region.from_table({"camera": "c"})
    with pytest.raises(InputError, match="unknown key 'circle'"):
        Region.from_table({"camera": "c", "circle": 1})


def _errors():
    rows = []
    rng = np.random.default_rng(0)
    for point, cams in (("A", {"c1": 0.1, "c2": 0.3}), ("B", {"c2": 0.12}), ("C", {})):
        for cam, scale in cams.items():
            e = rng.gamma(8.0, scale / 8.0, 50)
            rows.append(pd.DataFrame({"camera": cam, "point": point, "error_m": e}))
    return pd.concat(rows, ignore_index=True)


def test_calibrate_warnings_and_errors():
    pts = pd.DataFrame({"point": ["A", "B", "C"], "x_m": [0.0, 5.0, 9.0], "y_m": 0.0})
    regions = [Region("c1", polygon=np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)),
               Region("c2", polygon=np.array([[-1, -1], [6, -1], [6, 1], [-1, 1]], float)),
               Region("c9", polygon=np.array([[8, -1], [10, -1], [10, 1], [8, 1]], float))]
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cal = calibrate(_errors(), pts, regions=regions)
    msgs = " ".join(str(x.message) for x in w)
    assert "camera 'c9', which has no samples" in msgs
    best = cal.best()
    assert best["A"] == "c1" and best["B"] == "c2"  # B: one candidate only -> use it
    assert best["C"] == ""  # no candidate
    reasons = dict(zip(cal.points["point"], cal.points["reason"], strict=True))
    assert reasons == {"A": "s1", "B": "single", "C": "none"}
    with pytest.warns(InputWarning, match=r"GT point\(s\) C lie in no confidence region"):
        calibrate(_errors(), pts, regions=regions[:2])
    with pytest.raises(InputError, match="camera 'c2', which is not declared"):
        calibrate(_errors(), pts, cameras=["c1"])


def test_fuse_and_baseline_counts(tmp_path):
    pts = pd.DataFrame({"point": ["A"], "x_m": [0.0], "y_m": [0.0]})
    cal = Calibration(points=pd.DataFrame({"point": ["A"], "x_m": [0.0], "y_m": [0.0],
                                           "c_best": ["c1"], "reason": ["s1"],
                                           "candidates": ["c1;c2"]}),
                      stats=pd.DataFrame(columns=["camera", "point"]), cameras=("c1", "c2"))
    det = pd.DataFrame({"t_s": [0.00, 0.001, 0.04, 0.08], "camera": ["c1", "c2", "c2", "c1"],
                        "x_m": [0.1, 0.5, 0.4, 0.2], "y_m": 0.0})
    out, counts = fuse(det, cal)
    assert out["camera"].tolist() == ["c1", "c1"]
    assert counts == {"frames": 3, "persons": 3, "fused": 2, "best_camera_missing": 1,
                      "no_candidate": 0}
    base = baseline_average(det)
    np.testing.assert_allclose(base["x_m"], [0.3, 0.4, 0.2])
    none, zero = fuse(det.iloc[:0], cal)  # no detection at all: nothing fused, no error
    assert none.empty and list(none.columns) == list(det.columns)
    assert zero == dict.fromkeys(counts, 0)
    with pytest.raises(InputError, match="camera 'c7', which the calibration"):
        fuse(det.assign(camera="c7"), cal)
    p = tmp_path / "cal.json"
    p.write_bytes(cal.to_json())
    back = Calibration.from_json(p)
    assert back.best() == {"A": "c1"} and back.cameras == ("c1", "c2")
    with pytest.raises(InputError, match="not a camera calibration"):
        (tmp_path / "bad.json").write_text("{}")
        Calibration.from_json(tmp_path / "bad.json")
    assert pts.shape == (1, 3)


def test_fusion_of_several_people_applies_algorithm_1_per_person():
    """Two people in one frame, seen by two cameras: each camera's detections are associated
    with persons across cameras first, then each person keeps its own point's best camera."""
    cal = Calibration(points=pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 4.0],
                                           "y_m": [0.0, 0.0], "c_best": ["c1", "c2"],
                                           "reason": ["s1", "s1"],
                                           "candidates": ["c1;c2", "c1;c2"]}),
                      stats=pd.DataFrame(columns=["camera", "point"]), cameras=("c1", "c2"))
    det = pd.DataFrame({
        "t_s": [0.0, 0.0, 0.001, 0.001, 0.04, 0.04, 0.041, 0.08],
        "camera": ["c1", "c1", "c2", "c2", "c1", "c1", "c2", "c1"],
        # frame 0: person near A (c1 0.1, c2 0.3) and near B (c1 3.8, c2 4.1)
        # frame 1: both people by c1, only the one near A by c2: B's c2 missing
        # frame 2: one person by c1 only (the one-person path)
        "x_m": [0.1, 3.8, 4.1, 0.3, 0.2, 3.9, 0.25, 0.15], "y_m": 0.0})
    out, counts = fuse(det, cal)
    assert list(zip(out["t_s"], out["camera"], out["x_m"], strict=True)) == [
        (0.0, "c1", 0.1), (0.001, "c2", 4.1), (0.04, "c1", 0.2), (0.08, "c1", 0.15)]
    assert counts == {"frames": 3, "persons": 5, "fused": 4, "best_camera_missing": 1,
                      "no_candidate": 0}
    # a 0.1 m gate: in frame 0 no c2 detection is near a c1 one (4 persons); in frame 1
    # c2's 0.25 joins c1's 0.2 (2 persons); frame 2 is one person
    out, counts = fuse(det, cal, gate_m=0.1)
    assert counts["persons"] == 4 + 2 + 1
    with pytest.raises(InputError, match="fusion gate must be a positive"):
        fuse(det, cal, gate_m=0.0)
    # one camera reporting one person twice within a frame (0.2 m apart) is one person
    twice = pd.DataFrame({"t_s": [0.0, 0.01], "camera": ["c1", "c1"], "x_m": [0.1, 0.3],
                          "y_m": 0.0})
    out, counts = fuse(twice, cal)
    assert out["x_m"].tolist() == [0.1] and counts["persons"] == 1


@pytest.fixture(scope="module")
def sample_eval():
    return evaluate_cameras(SAMPLE / "campaign.toml")


def test_sample_selection_matches_the_paper(sample_eval):
    best = sample_eval.calibration.best()
    want = {**{f"GT{i}": "cam2" for i in (1, 2)}, **{f"GT{i}": "cam1" for i in range(3, 7)},
            **{f"GT{i}": "cam3" for i in range(7, 12)}}
    assert best == want
    reasons = set(sample_eval.calibration.points["reason"])
    assert {"s1", "single", "s2:condition1", "s2:condition2"} <= reasons


def test_sample_fused_beats_baseline(sample_eval):
    f, b = sample_eval.fused, sample_eval.baseline
    assert f.mean < b.mean and f.max < b.max
    assert b.max > 3 * f.max


def test_sample_calibration_is_the_bundled_one(sample_eval):
    assert Calibration.from_json(SAMPLE / "cameras.json").best() == \
        sample_eval.calibration.best()


def test_manifest_camera_errors(example):
    manifest, _ = example
    text = manifest.read_text()
    manifest.write_text(text + '\n[cameras]\ndeclared = ["cam1"]\n[[cameras.regions]]\n'
                               'camera = "cam2"\npolygon = [[0, 0], [1, 0], [1, 1]]\n')
    from rtls_eval.campaign import load_campaign

    with pytest.raises(InputError, match="region of camera 'cam2', which is not declared"):
        load_campaign(manifest)
    manifest.write_text(text.replace('path = "cv_mobile.csv"',
                                     'path = "cv_mobile.csv"\ncameras = "nope.json"'))
    with pytest.raises(InputError, match=r"sources.cv_walk.cameras.*not found"):
        load_campaign(manifest)


def test_cli_cameras(tmp_path, capsys):
    run = run_cli
    assert run(["cameras", str(SAMPLE / "campaign.toml"), "-o", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "best-camera selection" in out and "averaging baseline" in out
    assert (tmp_path / "c" / "fig11_cameras.png").stat().st_size > 10_000
    assert run(["cameras", "calibrate", str(SAMPLE / "campaign.toml"), "-o",
                str(tmp_path / "cal.json")]) == 0
    assert (tmp_path / "cal.json").read_bytes() == (SAMPLE / "cameras.json").read_bytes()
    assert run(["cameras"]) == 2


@pytest.mark.parametrize("seed", range(10))
def test_points_in_polygon_matches_matplotlib_and_counts_edges_inside(seed):
    """Away from the edges the even-odd answer is matplotlib's Path.contains_points (the
    reference implementation); points on an edge or a vertex (within eps) are inside."""
    from matplotlib.path import Path as MplPath

    from rtls_eval.camera import points_in_polygon

    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 9))
    centre = rng.uniform(3, 7, 2)
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    poly = centre + rng.uniform(1, 3, (k, 1)) * np.column_stack([np.cos(ang), np.sin(ang)])
    pts = rng.uniform(-1, 11, (5000, 2))
    got = points_in_polygon(pts, poly)
    want = MplPath(poly).contains_points(pts)
    # matplotlib's boundary convention differs; compare where no edge is within 1 um
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    tpar = np.clip(np.einsum("nkj,kj->nk", pts[:, None, :] - a, d) / (d * d).sum(1), 0, 1)
    dist = np.hypot(*(pts[:, None, :] - (a + tpar[..., None] * d)).transpose(2, 0, 1)).min(1)
    far = dist > 1e-6
    assert far.sum() > 4900 and np.array_equal(got[far], want[far])
    assert got.sum() > 20  # the test sees inside points
    t = rng.uniform(0, 1, (200, 1))
    i = rng.integers(0, k, 200)
    on = a[i] + t * d[i]
    assert points_in_polygon(np.vstack([on, poly]), poly).all()
    assert not points_in_polygon(np.array([[np.nan, 5.0], [-50.0, -50.0]]), poly).any()


def _reference_mask(pts, poly, eps=1e-9):
    """Every point against every edge: the even-odd crossing count (half-open in y) or a
    distance of at most ``eps`` [m] to an edge."""
    x, y = pts[:, 0], pts[:, 1]
    a, b = poly, np.roll(poly, -1, axis=0)
    crossings = np.zeros(len(pts), dtype=int)
    for (x1, y1), (x2, y2) in zip(a, b, strict=True):
        with np.errstate(invalid="ignore", divide="ignore"):
            spans = (np.minimum(y1, y2) <= y) & (y < np.maximum(y1, y2))
            xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        crossings += spans & (x < xint)
    d = b - a
    rel = pts[:, None, :] - a
    tpar = np.clip(np.einsum("nkj,kj->nk", rel, d) / (d * d).sum(1), 0, 1)
    dist = np.hypot(*(rel - tpar[..., None] * d).transpose(2, 0, 1)).min(1)
    return (crossings % 2 == 1) | (dist <= eps)


@pytest.mark.parametrize("seed", range(12))
def test_points_in_polygon_rectangles_and_polygons_against_every_edge(seed):
    """The bounding-box and rectangle shortcuts give the answer of testing every point
    against every edge: rectangles in any vertex order and general polygons, with points
    exactly on edges and vertices, just inside and outside ``eps`` of them, and NaN."""
    from rtls_eval.camera import _is_rectangle, points_in_polygon

    rng = np.random.default_rng(seed)
    if seed % 2 == 0:
        x0, y0 = rng.integers(0, 5, 2) * 0.5
        w, h = rng.integers(1, 6, 2) * 0.5
        poly = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])
        poly = np.roll(poly[::-1] if seed % 4 == 0 else poly, seed % 3, axis=0)
        assert _is_rectangle(poly)
    else:
        k = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        poly = (rng.uniform(3, 7, 2)
                + rng.uniform(1, 3, (k, 1)) * np.column_stack([np.cos(ang), np.sin(ang)]))
        assert not _is_rectangle(poly)
    grid = rng.integers(-2, 24, (3000, 2)) * 0.5  # on a rectangle's edges and corners
    # offsets of 0.5 or 1.5 eps: clearly within or beyond eps (no rounding tie)
    jitter = grid + rng.choice([-1.5e-9, -5e-10, 0.0, 5e-10, 1.5e-9], (3000, 2))
    t = rng.uniform(0, 1, (300, 1))
    i = rng.integers(0, len(poly), 300)
    on = poly[i] + t * (np.roll(poly, -1, axis=0)[i] - poly[i])
    pts = np.vstack([rng.uniform(-1, 11, (3000, 2)), jitter, on, poly])
    got = points_in_polygon(pts, poly)
    assert np.array_equal(got, _reference_mask(pts, poly))
    assert got[-len(poly) - len(on):].all() and got.sum() > 100 and (~got).sum() > 1000
    assert not points_in_polygon(np.array([[np.nan, 5.0], [5.0, np.nan]]), poly).any()
    assert not _is_rectangle(np.array([[0, 0], [1, 0], [1, 1], [0.5, 1.0]]))


@pytest.mark.parametrize("seed", range(6))
def test_frame_codes_and_nearest_cell_match_their_references(seed):
    """The fusion's frame codes are pandas.factorize's (sorted and unsorted frames), and
    the nearest calibrated point is a strict "nearer" scan over the points in order
    (first of equal distances; a NaN position or point never nearer; 0 if none is)."""
    from rtls_eval.camera import _frame_codes, _nearest_cell

    rng = np.random.default_rng(seed)
    fr = rng.integers(0, 300, 5000)
    for f in (np.sort(fr), fr, fr[:1], fr[:0]):
        codes, n = _frame_codes(f)
        want, uniq = pd.factorize(f)
        assert np.array_equal(codes, want) and n == len(uniq)
    p = int(rng.integers(1, 15))
    points = pd.DataFrame({"x_m": rng.integers(0, 5, p) * 1.0,
                           "y_m": rng.integers(0, 5, p) * 0.5})
    if seed % 2:
        points.loc[0, "x_m"] = np.nan
    x = rng.integers(0, 10, 70_000) * 0.5  # many equal distances; more than one block
    y = rng.integers(0, 10, 70_000) * 0.25
    x[rng.random(x.size) < 0.1] = np.nan
    best = np.full(x.size, np.inf)
    want = np.zeros(x.size, dtype=np.intp)
    for j, (px, py) in enumerate(zip(points["x_m"], points["y_m"], strict=True)):
        d2 = (x - px) ** 2 + (y - py) ** 2
        nearer = d2 < best
        want[nearer] = j
        best[nearer] = d2[nearer]
    assert np.array_equal(_nearest_cell(x, y, points), want)


@pytest.mark.parametrize("seed", range(4))
def test_camera_codes_are_pandas_factorize_of_the_cameras(seed):
    """The fusion's camera codes and names are pandas.factorize's (first appearance;
    -1 for a missing camera), from text or categorical columns with unused categories,
    in the categorical's smallest integer type."""
    from rtls_eval.camera import _camera_codes

    rng = np.random.default_rng(seed)
    names = np.array(["cam3", "cam1", "cam2", "cam10"])
    cams = pd.Series(names[rng.integers(0, 4, 3000)], dtype=object)
    cams[rng.random(cams.size) < 0.05] = None
    for s in (cams, cams.astype("category"),
              cams.astype(pd.CategoricalDtype(["cam0", *sorted(names), "cam9"])),
              cams[:1], cams[:0]):
        codes, got = _camera_codes(s)
        want, uniq = pd.factorize(s.astype("category"), sort=False)
        assert np.array_equal(codes, want) and got == [str(u) for u in uniq]
        assert codes.dtype == np.int8
