"""A static configuration keeps its ground truth once per GT point, not once per sample
(issue 44's memory lever, 186 MB at 10^7 samples): the documented frame comes back column
for column, and every statistic and file made from the kept rows equals the one made from
the whole frame."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import SAMPLE
from rtls_eval import metrics
from rtls_eval.align import align_static
from rtls_eval.engine.sample_errors import SampleErrors
from rtls_eval.metrics import (
    POINT_COLUMNS,
    add_errors,
    error_vectors,
    split_point_columns,
)
from rtls_eval.output.writers import write_errors_file


def _static_frame(n: int = 3000, *, seed: int = 3, shuffle: bool = False) -> pd.DataFrame:
    """Two tags at three surveyed points (one without a height), in time order, aligned by
    the library's own static alignment."""
    rng = np.random.default_rng(seed)
    points = pd.DataFrame({"point": ["P1", "P2", "P3", "P4"], "x_m": [1.0, 4.5, -2.0, 9.0],
                           "y_m": [0.5, 3.0, 7.25, 1.0], "z_m": [1.2, np.nan, 0.9, 1.0]})
    windows = pd.DataFrame({"point": ["P1", "P2", "P3"], "t_start_s": [0.0, 20.0, 40.0],
                            "t_end_s": [18.0, 38.0, 58.0]})
    t = np.sort(rng.uniform(0.0, 60.0, n))
    pos = pd.DataFrame({"t_s": t, "system": "uwb",
                        "id": np.where(t % 10 < 5, "7", "9"),
                        "x_m": rng.normal(3.0, 2.0, n), "y_m": rng.normal(3.0, 2.0, n),
                        "z_m": rng.normal(1.0, 0.1, n)}).astype({"system": "category",
                                                                  "id": "category"})
    if shuffle:  # not in time order: the points come back in many runs
        pos = pos.sample(frac=1.0, random_state=seed).reset_index(drop=True)
    frame, _ = align_static(pos, windows, points)
    return add_errors(frame)


@pytest.fixture(params=["runs", "blocks"])
def check(request, monkeypatch):
    """Each way of checking that a column is one value per point: run by run (few runs)
    and block by block (the limit of runs set below the frames' count)."""
    if request.param == "blocks":
        monkeypatch.setattr(metrics, "POINT_CHECK_RUNS", 0)
    return request.param


@pytest.mark.parametrize("shuffle", [False, True])
def test_the_rows_and_their_point_columns_give_the_frame_back(shuffle, check, tmp_path):
    frame = _static_frame(shuffle=shuffle)
    assert shuffle == (np.count_nonzero(np.diff(frame["point"].cat.codes)) > 2)
    rows, kept = split_point_columns(frame)
    assert kept is not None and set(kept.values) == set(POINT_COLUMNS)
    assert not set(POINT_COLUMNS) & set(rows.columns)
    assert list(rows.columns) == [c for c in frame.columns if c not in POINT_COLUMNS]
    # the surveyed values, once per point in category order (P4 has no samples)
    assert np.array_equal(kept.values["x_gt_m"], [1.0, 4.5, -2.0, np.nan], equal_nan=True)
    assert np.array_equal(kept.values["z_gt_m"], [1.2, np.nan, 0.9, np.nan], equal_nan=True)
    pd.testing.assert_frame_equal(kept.join(rows), frame)
    only = kept.join(rows, ["z_gt_m"])
    assert list(only.columns) == [c for c in frame.columns if c not in ("x_gt_m", "y_gt_m")]
    pd.testing.assert_series_equal(only["z_gt_m"], frame["z_gt_m"])
    # 8 bytes a sample for each column kept once per point
    assert (frame.memory_usage(index=False).sum() - rows.memory_usage(index=False).sum()
            == 8 * len(frame) * len(POINT_COLUMNS))
    # the errors file of the rows is the errors file of the frame, byte for byte
    write_errors_file(frame, tmp_path / "frame.parquet")
    write_errors_file(rows, tmp_path / "rows.parquet", point_columns=kept)
    assert (tmp_path / "rows.parquet").read_bytes() == (tmp_path / "frame.parquet").read_bytes()


@pytest.mark.parametrize("shuffle", [False, True])
def test_a_column_that_varies_within_a_point_stays_per_sample(shuffle, check):
    frame = _static_frame(shuffle=shuffle)
    wobble = frame["y_gt_m"].to_numpy().copy()
    wobble[len(wobble) // 2] += 1e-9  # one sample differs from its point
    rows, kept = split_point_columns(frame.assign(y_gt_m=wobble))
    assert kept is not None and set(kept.values) == {"x_gt_m", "z_gt_m"}
    assert "y_gt_m" in rows.columns
    # the error vectors take each axis from where it is
    full = error_vectors(frame.assign(y_gt_m=wobble))
    split = error_vectors(rows, kept)
    assert full is not None and split is not None
    for a, b in zip(full, split, strict=True):
        assert np.array_equal(a, b)
    # a NaN where the point has a value is a difference too (and NaN at a point without
    # a height is not: z_gt_m of P2)
    w = frame["x_gt_m"].to_numpy().copy()
    w[len(w) // 3] = np.nan
    rows, kept = split_point_columns(frame.assign(x_gt_m=w))
    assert kept is not None and set(kept.values) == {"y_gt_m", "z_gt_m"}


def test_nothing_is_split_without_a_point_for_every_row():
    frame = _static_frame()
    assert split_point_columns(frame.assign(point=frame["point"].astype(str)))[1] is None
    gap = frame["point"].copy()
    gap.iloc[5] = np.nan
    assert split_point_columns(frame.assign(point=gap))[1] is None
    assert split_point_columns(frame.iloc[:0])[1] is None
    bare = frame.drop(columns=list(POINT_COLUMNS))
    assert split_point_columns(bare)[1] is None


def test_statistics_of_the_kept_rows_are_those_of_the_frame():
    frame = _static_frame(5000, seed=11)
    rows, kept = split_point_columns(frame)
    whole = SampleErrors(frame, "error_m", None, keep_sorted=True)
    split = SampleErrors(rows, "error_m", None, keep_sorted=True, point_columns=kept)
    assert whole.summary().to_dict() == split.summary().to_dict()
    assert np.isfinite(split.summary().cov_xy)  # the vectors were made
    assert ({p: s.to_dict() for p, s in whole.point_summaries().items()}
            == {p: s.to_dict() for p, s in split.point_summaries().items()})
    ids = split.id_summaries()
    assert sorted(ids) == ["7", "9"] and all(np.isfinite(s.bias_x) for s in ids.values())
    assert ({p: s.to_dict() for p, s in whole.id_summaries().items()}
            == {p: s.to_dict() for p, s in ids.items()})
    assert whole.point_means() == split.point_means()
    assert np.array_equal(whole.point_sums(), split.point_sums())
    pd.testing.assert_frame_equal(whole.positions, split.positions)
    pd.testing.assert_frame_equal(split.frame, frame)
    assert split.rows is rows and whole.rows is frame and whole.frame is frame


def test_the_engine_keeps_a_static_configurations_ground_truth_once_per_point():
    result = rtls_eval.evaluate(SAMPLE / "campaign.toml", models=False)
    points = result.points.set_index("point")
    static = [c for c in result.configurations if c.kind == "static"]
    assert static
    for c in result.configurations:
        e = c.errors
        if c.kind != "static":
            assert e.point_columns is None and e.frame is e.rows
            continue
        assert e.point_columns is not None
        assert not {"x_gt_m", "y_gt_m"} & set(e.rows.columns)
        f = e.frame
        assert list(f.columns) == list(e.point_columns.order)
        assert list(f.columns).index("x_gt_m") == list(f.columns).index("point") + 1
        names = f["point"].astype(str)
        assert np.array_equal(f["x_gt_m"].to_numpy(), points.loc[names, "x_m"].to_numpy())
        assert np.array_equal(f["y_gt_m"].to_numpy(), points.loc[names, "y_m"].to_numpy())
        dx, dy = error_vectors(f)
        assert np.allclose(np.hypot(dx, dy), f["error_m"].to_numpy(), rtol=0, atol=1e-12)
        assert c.data is not None and list(c.data.columns) == list(f.columns)
