"""Tables as other people's tools write them (issue 40): files without a header, numbered
or named columns, whitespace between the fields, logs of several record types, units
given as numbers and an origin, a detection truth without identities, and a reference of
many bodies read in one pass. Expected values are computed here from the file's text."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

from rtls_eval.campaign import load_campaign, manifest_schema
from rtls_eval.detection import evaluate_detections
from rtls_eval.engine.evaluate import evaluate
from rtls_eval.exceptions import InputError, InputWarning
from rtls_eval.io import read_positions
from rtls_eval.io.dialect import TableOptions
from rtls_eval.io.groundtruth import read_points, read_trajectory
from rtls_eval.io.tabular import read_csv, read_table
from rtls_eval.io.tum import read_tum_table

DATA = Path(__file__).parent / "data"
GRID = {"length_unit": 0.025, "origin_m": [-3.0, -9.0], "time_unit": 0.1}


def grid_text(path: Path) -> np.ndarray:
    """The ``frame gx gy`` lines of a grid file, parsed with the standard library."""
    return np.array([[float(v) for v in ln.split()] for ln in path.read_text().splitlines()
                     if ln.strip()])


def test_a_headerless_grid_file_is_read_with_names_units_as_numbers_and_an_origin():
    p = DATA / "grid_detections_excerpt.txt"
    g = grid_text(p)
    df, meta = read_positions("csv", str(p), header=False, names=["frame", "gx", "gy"],
                              columns={"t_s": "frame", "x_m": "gx", "y_m": "gy"},
                              time_unit=0.1, length_unit=0.025, origin_m=[-3.0, -9.0])
    assert meta.rows == len(g) and meta.details["dialect"]["delimiter"] == "whitespace"
    assert meta.details["dialect"]["header"] is False
    np.testing.assert_allclose(df["t_s"], g[:, 0] * 0.1)
    np.testing.assert_allclose(df["x_m"], -3.0 + 0.025 * g[:, 1])
    np.testing.assert_allclose(df["y_m"], -9.0 + 0.025 * g[:, 2])
    # without names the fields are numbered as awk numbers them
    raw = read_table(p, TableOptions(header=False))
    assert list(raw.columns) == ["1", "2", "3"] and len(raw) == len(g)


def test_a_headerless_file_read_as_if_it_had_a_header_says_so():
    p = DATA / "grid_detections_excerpt.txt"
    with pytest.raises(InputError, match="header = false") as ei:
        read_csv(p, columns={"t_s": "frame", "x_m": "gx", "y_m": "gy"})
    assert "file columns: 0, 346, 951" in str(ei.value)


def test_a_header_naming_a_used_column_twice_is_refused_with_its_fields(tmp_path):
    p = tmp_path / "twice.csv"
    p.write_text("t,x,x,y\n1,0.5,0.6,1\n2,0.5,0.7,1\n")
    with pytest.raises(InputError, match=r"named 2 times in the header \(fields 2, 3\)"):
        read_csv(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"})
    with pytest.raises(InputError) as ei:
        read_csv(p, columns={"t_s": "t", "x_m": "z", "y_m": "y"})
    assert "file columns: t, x, x, y" in str(ei.value)  # as written, not pandas' "x.1"


def test_a_mixed_record_log_keeps_one_record_type_and_counts_the_others():
    p = DATA / "mixed_record_log_excerpt.txt"
    text = [ln for ln in p.read_text().splitlines() if ln and not ln.startswith("#")]
    ranges = [ln.split() for ln in text if ln.startswith("range2 ")]
    names = ["kind", "t", "r", "cov", "ax", "ay", "anchor"]
    with pytest.warns(InputWarning, match=r"2 line\(s\) .*other_record, first on line 3"):
        raw = read_table(p, TableOptions(header=False, names=tuple(names), comment="#",
                                         rows=(("kind", "range2"),)))
    assert len(raw) == len(ranges) and raw.attrs["skipped"] == {"other_record": 2}
    np.testing.assert_allclose(raw["r"], [float(r[2]) for r in ranges])
    assert raw["anchor"].tolist() == [r[6] for r in ranges]


def test_longer_lines_are_skipped_and_counted_not_a_tokenizer_error(tmp_path):
    p = tmp_path / "ragged.csv"
    p.write_text("t,x,y\n1,0.5,1\n2,0.6,1,9,9\n3,0.7,1\n")
    with pytest.warns(InputWarning, match="other_record, first on line 3"):
        df, meta = read_csv(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"})
    assert df["t_s"].tolist() == [1.0, 3.0]
    assert meta.skipped == {"other_record": 1} and meta.lines_read == 3
    # the line numbers of later rows stay the file's own
    p.write_text("t,x,y\n1,0.5,1\n2,0.6,1,9,9\n3,abc,1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        with pytest.raises(InputError, match="non-numeric") as ei:
            read_csv(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"})
    assert ei.value.line == 4


def test_rows_filter_names_a_missing_column_and_a_bad_line_after_skipped_records(tmp_path):
    p = tmp_path / "log.txt"
    p.write_text("pos 1 0.5 1\nodo 1 2 3 4 5\npos 2 x 1\n")
    opts = TableOptions(header=False, names=("k", "t", "x", "y"), rows=(("k", "pos"),))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        with pytest.raises(InputError) as ei:
            read_csv(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"}, header=False,
                     names=["k", "t", "x", "y"], rows={"k": "pos"})
    assert ei.value.line == 3 and ei.value.field == "x"
    with pytest.raises(InputError, match="rows names column 'kind'"):
        read_table(p, TableOptions(header=False, names=("k", "t", "x", "y"),
                                   rows=(("kind", "pos"),)))
    assert opts.rows == (("k", "pos"),)
    with pytest.raises(InputError, match="names are for a file without a header"):
        TableOptions.from_options({"names": ["a"]})


def test_units_as_numbers_are_checked_and_in_the_manifest_schema(tmp_path):
    import jsonschema

    schema = manifest_schema()
    src = schema["properties"]["sources"]["additionalProperties"]
    jsonschema.validate(0.025, src["properties"]["length_unit"])
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(-1, src["properties"]["length_unit"])
    (tmp_path / "d.txt").write_text("0 1 2\n")
    (tmp_path / "t.txt").write_text("0 1 2\n")
    base = ('[sources.cv]\nsystem = "cv"\nformat = "csv"\npath = "d.txt"\nheader = false\n'
            'length_unit = {unit}\n[[detection]]\nname = "d"\nsource = "cv"\n'
            'truth = {{ path = "t.txt", header = false, columns = {{ t_s = "1", x_m = "2", '
            'y_m = "3" }} }}\n')
    (tmp_path / "c.toml").write_text(base.format(unit="-0.5"))
    with pytest.raises(InputError, match="must be positive") as ei:
        load_campaign(tmp_path / "c.toml")
    assert ei.value.field == "sources.cv.length_unit"
    (tmp_path / "c.toml").write_text(base.format(unit="\"furlong\""))
    with pytest.raises(InputError, match="or a positive number"):
        load_campaign(tmp_path / "c.toml")


def test_ground_truth_points_with_a_number_unit_and_an_origin(tmp_path):
    p = tmp_path / "points.txt"
    p.write_text("P1 100 200\nP2 140 260\n")
    pts = read_points(p, columns={"point": "1", "x_m": "2", "y_m": "3"}, length_unit=0.025,
                      origin_m=[-3.0, -9.0], options=TableOptions(header=False))
    np.testing.assert_allclose(pts["x_m"], [-3.0 + 2.5, -3.0 + 3.5])
    np.testing.assert_allclose(pts["y_m"], [-9.0 + 5.0, -9.0 + 6.5])


def independent_clear_mod(det: np.ndarray, truth: np.ndarray, gate_m: float) -> dict:
    """CLEAR-MOD by a per-frame Hungarian assignment with scipy (rows: frame, x, y)."""
    tp = fp = fn = 0
    overlap = 0.0
    for f in np.union1d(det[:, 0], truth[:, 0]):
        d, g = det[det[:, 0] == f, 1:], truth[truth[:, 0] == f, 1:]
        cost = np.hypot(d[:, None, 0] - g[None, :, 0], d[:, None, 1] - g[None, :, 1])
        big = np.where(cost <= gate_m, cost, 1e9)
        r, c = linear_sum_assignment(big) if big.size else (np.empty(0, int),
                                                              np.empty(0, int))
        ok = big[r, c] <= gate_m
        tp += int(ok.sum())
        overlap += float(np.sum(1 - cost[r, c][ok] / gate_m))
        fp += len(d) - int(ok.sum())
        fn += len(g) - int(ok.sum())
    n_gt = len(truth)
    return {"tp": tp, "fp": fp, "fn": fn, "moda": 1 - (fn + fp) / n_gt,
            "modp": overlap / tp}


def test_a_grid_detection_campaign_with_a_truth_without_ids(tmp_path):
    """The multi-camera detector's grid output against a truth that names nobody: the
    counts equal a scipy Hungarian evaluation, identity switches are not computable."""
    for name in ("grid_detections_excerpt.txt", "grid_truth_excerpt.txt"):
        (tmp_path / name).write_text((DATA / name).read_text())
    (tmp_path / "campaign.toml").write_text(
        '[sources.detector]\nsystem = "cv"\nformat = "csv"\n'
        'path = "grid_detections_excerpt.txt"\nheader = false\n'
        'names = ["frame", "gx", "gy"]\n'
        'columns = { t_s = "frame", x_m = "gx", y_m = "gy" }\n'
        'length_unit = 0.025\norigin_m = [-3.0, -9.0]\ntime_unit = 0.1\n'
        '[[detection]]\nname = "grid"\nsource = "detector"\ngate_m = 0.5\n'
        'min_error_m = 0.001\n'
        'truth = { path = "grid_truth_excerpt.txt", header = false, '
        'names = ["frame", "gx", "gy"], columns = { t_s = "frame", x_m = "gx", '
        'y_m = "gy" }, length_unit = 0.025, origin_m = [-3.0, -9.0], time_unit = 0.1 }\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = evaluate(tmp_path / "campaign.toml", models=False)
    c = result["grid"].detection
    assert c is not None

    def metres(name: str) -> np.ndarray:
        g = grid_text(DATA / name)
        return np.column_stack([g[:, 0] * 0.1, -3 + 0.025 * g[:, 1], -9 + 0.025 * g[:, 2]])

    ref = independent_clear_mod(metres("grid_detections_excerpt.txt"),
                                metres("grid_truth_excerpt.txt"), 0.5)
    assert (c.tp, c.fp, c.fn) == (ref["tp"], ref["fp"], ref["fn"])
    assert c.moda == pytest.approx(ref["moda"]) and c.modp == pytest.approx(ref["modp"])
    assert c.id_switches is None
    why = dict(c.not_computable)
    assert why["id_switches"] == "the truth does not name its people (no id column)"
    assert why["mota"] == why["idf1"] == why["hota"] == why["id_switches"]
    assert c.tracking is None
    doc = c.to_dict()
    assert doc["not_computable"]["id_switches"].startswith("the truth does not name")
    json.dumps(doc)


def test_evaluate_detections_without_truth_ids_matches_scipy():
    rng = np.random.default_rng(4)
    frames = np.repeat(np.arange(30), 3)
    truth = pd.DataFrame({"t_s": frames * 0.1, "x_m": rng.uniform(0, 10, frames.size),
                          "y_m": rng.uniform(0, 10, frames.size)})
    keep = rng.random(frames.size) < 0.8
    det = truth[keep].assign(x_m=lambda d: d["x_m"] + rng.normal(0, 0.2, len(d)))
    _, c = evaluate_detections(det.reset_index(drop=True), truth, 0.5)
    ref = independent_clear_mod(det[["t_s", "x_m", "y_m"]].to_numpy(),
                                truth[["t_s", "x_m", "y_m"]].to_numpy(), 0.5)
    assert (c.tp, c.fp, c.fn) == (ref["tp"], ref["fp"], ref["fn"])
    assert c.modp == pytest.approx(ref["modp"])


def test_a_reference_of_many_bodies_is_each_body_sorted_by_time(tmp_path):
    """40 000 bodies of one row and a few interleaved bodies: the one-pass reader equals a
    pandas groupby of the same table."""
    rng = np.random.default_rng(5)
    n = 40_000
    df = pd.DataFrame({"t": rng.permutation(n) * 0.01, "id": rng.integers(0, 9000, n),
                       "x": rng.normal(size=n), "y": rng.normal(size=n)})
    df = df.drop_duplicates(["id", "t"])
    p = tmp_path / "bodies.csv"
    df.to_csv(p, index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        tr = read_trajectory(p, columns={"t_s": "t", "id": "id", "x_m": "x", "y_m": "y"},
                             min_positions=1)
    ref = df.assign(id=df["id"].astype(str)).sort_values(["id", "t"], kind="stable")
    ref_order = pd.unique(df["id"].astype(str))  # bodies in order of appearance
    ref = pd.concat([ref[ref["id"] == b] for b in ref_order[:50]])
    got = tr[tr["id"].isin(ref_order[:50])]
    got = pd.concat([got[got["id"] == b] for b in ref_order[:50]])
    np.testing.assert_array_equal(got["t_s"], ref["t"])
    np.testing.assert_array_equal(got["x_m"], ref["x"])
    assert list(tr["id"].cat.categories) == list(ref_order)  # as the file first names them
    assert len(tr) == len(df)
    # a body twice at one time names the body and both lines
    p.write_text("t,id,x,y\n1,a,0,0\n1,b,0,0\n2,a,1,1\n2,a,2,2\n")
    with pytest.raises(InputError, match=r"body 'a' at one time .*lines 4 and 5"):
        read_trajectory(p, columns={"t_s": "t", "id": "id", "x_m": "x", "y_m": "y"})
    with pytest.raises(InputError, match=r"at least 2 position\(s\) \(body 'b'\)"), \
            pytest.warns(InputWarning, match="1 reference row"):
        read_trajectory(p, columns={"t_s": "t", "id": "id", "x_m": "x", "y_m": "y"},
                        options=TableOptions(duplicates="first"))


def test_tum_files_with_commas_and_comments_keep_their_line_numbers(tmp_path):
    p = tmp_path / "c.tum"
    p.write_text("# t x y z qx qy qz qw\n1.0, 1, 2, 3, 0, 0, 0, 1\n\n2.0, 1, 2, 3, 0, 0, 0, 1\n")
    raw = read_tum_table(p)
    assert raw["t_s"].tolist() == [1.0, 2.0] and raw["qw"].tolist() == [1.0, 1.0]
    q = tmp_path / "long.tum"
    q.write_text("# c\n1 0 0 0 0 0 0 1\n# c\n2 0 0 0 0 0 0 1 9\n")
    with pytest.raises(InputError, match="got 9") as ei:
        read_tum_table(q)
    assert ei.value.line == 4
    q.write_text("1 0 0 0\n2 0 zero 0\n")
    with pytest.raises(InputError, match="non-numeric value 'zero'") as ei:
        read_tum_table(q)
    assert ei.value.line == 2 and ei.value.field == "y_m"
