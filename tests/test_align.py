"""Alignment primitives against closed-form cases and np.interp."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rtls_eval.align import (
    GAP,
    OK,
    OUTSIDE,
    _code_type,
    align_static,
    interp_at,
    nearest_point,
    take_rows,
)
from rtls_eval.io.tabular import missing_column


def test_interp_at_matches_numpy_inside_and_flags_outside_and_gaps():
    rng = np.random.default_rng(1)
    tr = np.cumsum(rng.uniform(0.01, 0.2, 1000))
    tr[500:] += 2.0  # one 2 s gap
    v = rng.normal(size=(tr.size, 2))
    t = rng.uniform(tr[0] - 1, tr[-1] + 1, 20000)
    out, code = interp_at(tr, v, t, max_gap_s=1.0)
    ok = code == OK
    np.testing.assert_allclose(out[ok, 0], np.interp(t[ok], tr, v[:, 0]), rtol=1e-12, atol=1e-14)
    assert ((t < tr[0]) | (t > tr[-1])).sum() == (code == OUTSIDE).sum()
    gap = (t > tr[499]) & (t < tr[500])
    assert np.array_equal(gap, code == GAP)
    assert np.isnan(out[~ok]).all()


def test_interp_at_end_points_are_inside():
    out, code = interp_at(np.array([0.0, 1.0]), np.array([[0.0], [2.0]]), np.array([0.0, 1.0]),
                          0.5 + 1)
    assert code.tolist() == [OK, OK] and out[:, 0].tolist() == [0.0, 2.0]


def test_static_half_open_windows():
    pts = pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 1.0], "y_m": [0.0, 0.0]})
    win = pd.DataFrame({"point": ["A", "B"], "t_start_s": [0.0, 10.0], "t_end_s": [10.0, 20.0]})
    pos = pd.DataFrame({"t_s": [-1.0, 0.0, 9.99, 10.0, 19.99, 20.0], "x_m": 0.0, "y_m": 0.0})
    out, excl = align_static(pos, win, pts)
    assert out["point"].tolist() == ["A", "A", "B", "B"]
    assert out["x_gt_m"].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert excl == {"outside_static_windows": 2}


def test_nearest_point():
    pts = pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 10.0], "y_m": [0.0, 0.0]})
    assert nearest_point(np.array([1.0, 6.0]), np.array([0.0, 0.0]), pts).tolist() == ["A", "B"]


@pytest.mark.parametrize("max_gap", [0.05, 10.0])
def test_interp_at_exact_reference_times(max_gap):
    tr = np.arange(10.0)
    _, code = interp_at(tr, tr[:, None] * 2, tr, max_gap)
    expected_ok = max_gap >= 1.0
    assert (code == OK).all() == expected_ok


def test_interp_at_of_sorted_queries_equals_the_general_path():
    """Time-sorted queries take np.interp and a search of the few gaps; the codes are those
    of the per-sample search (gaps at both ends, queries on reference times, the last
    reference time after a gap) and the values agree to rounding."""
    rng = np.random.default_rng(8)
    for _ in range(300):
        m = int(rng.integers(2, 40))
        tr = np.cumsum(rng.choice([0.1, 0.1, 0.5, 2.0], m))
        v = rng.normal(size=(m, 2))
        t = np.sort(np.r_[rng.uniform(tr[0] - 1, tr[-1] + 1, int(rng.integers(1, 80))),
                          rng.choice(tr, 5), tr[-1]])
        fast, code = interp_at(tr, v, t, 0.3)
        slow, code_slow = interp_at(tr, v, t[::-1], 0.3)  # unsorted: the general path
        assert np.array_equal(code, code_slow[::-1])
        ok = code == OK
        np.testing.assert_allclose(fast[ok], slow[::-1][ok], rtol=0, atol=1e-12)
        assert np.isnan(fast[~ok]).all()


def test_sorted_fast_paths_equal_general_paths():
    from rtls_eval.align import Route, align_route, window_index

    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 100, 5000))
    t[100:110] = t[100]  # ties
    t0 = np.array([5.0, 20.0, 40.0, 70.0])
    t1 = np.array([15.0, 40.0, 60.0, 95.0])
    k_sorted, in_sorted = window_index(t, t0, t1)
    perm = rng.permutation(t.size)
    k_gen, in_gen = window_index(t[perm], t0, t1)
    assert np.array_equal(in_sorted[perm], in_gen)
    ks = np.full(t.size, -1)
    ks[in_sorted] = k_sorted
    kg = np.full(t.size, -1)
    kg[in_gen] = k_gen
    assert np.array_equal(ks[perm], kg)
    # Brute force
    brute = np.full(t.size, -1)
    for i, (a, b) in enumerate(zip(t0, t1, strict=True)):
        brute[(t >= a) & (t < b)] = i
    assert np.array_equal(ks, brute)

    pts = pd.DataFrame({"point": ["A", "B", "C"], "x_m": [0.0, 10.0, 10.0],
                        "y_m": [0.0, 0.0, 10.0]})
    route = Route(("A", "B", "C", "B"), pts.set_index("point").loc[["A", "B", "C", "B"],
                                                                   ["x_m", "y_m"]].to_numpy(),
                  np.array([10.0, 30.0, 50.0, 90.0]))
    pos = pd.DataFrame({"t_s": t, "x_m": 0.0, "y_m": 0.0})
    a, ea = align_route(pos, route, pts)
    b, eb = align_route(pos.iloc[perm].reset_index(drop=True), route, pts)
    assert ea == eb
    b = b.sort_values("t_s", kind="stable").reset_index(drop=True)
    np.testing.assert_array_equal(a["x_gt_m"], b["x_gt_m"])
    np.testing.assert_array_equal(a["point"].astype(str), b["point"].astype(str))
    # Nearer end of the segment in time: t=19.9 -> A, 20.1 -> B, 70.1 -> B (C->B leg).
    c, _ = align_route(pd.DataFrame({"t_s": [19.9, 20.1, 69.9, 70.1], "x_m": 0.0, "y_m": 0.0}),
                       route, pts)
    assert c["point"].astype(str).tolist() == ["A", "B", "C", "B"]


@pytest.mark.parametrize("order", ["sorted", "ties", "shuffled", "all-inside"])
def test_static_alignment_matches_a_sample_by_sample_reference(order):
    """Each sample inside a window [t0, t1) gets that window's point, its GT x, y, z and
    level, in sample order, and the rest are counted: the same whether the samples are
    time-sorted (windows as runs of rows), have equal times, or are shuffled."""
    rng = np.random.default_rng(len(order))
    pts = pd.DataFrame({"point": ["P1", "P2", "P3"], "x_m": [1.0, 2.0, 3.5],
                        "y_m": [0.5, 1.5, 2.5], "z_m": [np.nan, 1.2, 0.4],
                        "level": ["A", "B", "A"]})
    n = 2000
    t = rng.uniform(0, 100, n)
    t = {"sorted": np.sort(t), "ties": np.sort(np.round(t)), "shuffled": t,
         "all-inside": np.sort(t)}[order]
    edges = ([-1.0, 50.0, 50.0, 101.0] if order == "all-inside"
             else [5.0, 20.0, 20.0, 35.0, 50.0, 80.0, 90.0, 95.0])
    w = pd.DataFrame({"point": ["P2", "P1", "P3", "P2"][:len(edges) // 2],
                      "t_start_s": edges[0::2], "t_end_s": edges[1::2]})
    pos = pd.DataFrame({"t_s": t, "id": pd.Categorical(rng.choice(["a", "b"], n)),
                        "x_m": rng.normal(size=n), "y_m": rng.normal(size=n),
                        "z_m": rng.normal(size=n), "level": rng.choice(["A", "B"], n)})
    out, excl = align_static(pos, w, pts)
    handed = pos.copy()  # consumed: the same rows, and the source's columns are gone
    out2, excl2 = align_static(handed, w, pts, consume=True)
    assert excl2 == excl
    pd.testing.assert_frame_equal(out2, out)
    assert list(handed.columns) == ([] if excl else list(pos.columns))
    rows, names = [], []
    for i, ti in enumerate(t):  # the reference: one sample at a time
        hit = [k for k in range(len(w)) if w.t_start_s[k] <= ti < w.t_end_s[k]]
        if hit:
            rows.append(i)
            names.append(w.point[hit[0]])
    want = pts.set_index("point").loc[names]
    assert excl == ({"outside_static_windows": n - len(rows)} if len(rows) < n else {})
    assert np.array_equal(out["t_s"].to_numpy(), t[rows])
    assert np.array_equal(out["x_m"].to_numpy(), pos["x_m"].to_numpy()[rows])
    assert list(out["point"]) == names and len(names) > 500
    for col, ref in (("x_gt_m", "x_m"), ("y_gt_m", "y_m"), ("z_gt_m", "z_m")):
        assert np.array_equal(out[col].to_numpy(), want[ref].to_numpy(), equal_nan=True)
    assert list(out["level_gt"]) == list(want["level"])


@pytest.mark.parametrize("order", ["sorted", "shuffled"])
def test_a_missing_z_stays_a_view_through_the_selections(order):
    """A 2D system's z (the reader's memory-free NaN column) is still a broadcast view after
    the static alignment (runs of rows when sorted, a mask when not) and after
    ``take_rows`` (the fusion's selection): no memory per row, the right length, all NaN.
    An ordinary column is copied, with its values."""
    rng = np.random.default_rng(7)
    n = 500
    t = np.sort(rng.uniform(0, 30, n)) if order == "sorted" else rng.uniform(0, 30, n)
    pts = pd.DataFrame({"point": ["A", "B"], "x_m": [0.0, 1.0], "y_m": [0.0, 0.0]})
    win = pd.DataFrame({"point": ["A", "B"], "t_start_s": [2.0, 15.0],
                        "t_end_s": [10.0, 25.0]})
    pos = pd.DataFrame({"t_s": t, "x_m": rng.normal(size=n), "y_m": rng.normal(size=n),
                        "z_m": missing_column(n)}, copy=False)
    out, excl = align_static(pos, win, pts)
    inside = ((t >= 2) & (t < 10)) | ((t >= 15) & (t < 25))
    assert len(out) == int(inside.sum()) and excl == {"outside_static_windows": n - len(out)}
    z = out["z_m"].to_numpy()
    assert z.strides == (0,) and z.size == len(out) and np.isnan(z).all()
    # a real column is copied, with the values of the rows inside the windows
    assert out["x_m"].to_numpy().strides == (8,)
    assert np.array_equal(out["x_m"].to_numpy(), pos["x_m"].to_numpy()[inside])
    rows = np.flatnonzero(inside)[::3]
    taken = take_rows(pos, rows)
    assert taken["z_m"].to_numpy().strides == (0,) and len(taken) == rows.size
    assert np.isnan(taken["z_m"].to_numpy()).all()
    assert np.array_equal(taken["y_m"].to_numpy(), pos["y_m"].to_numpy()[rows])


@pytest.mark.parametrize("k", [1, 126, 127, 32766, 32767, 40_000])
def test_point_codes_are_made_in_the_type_pandas_keeps(k):
    """The static alignment makes the points' codes in the integer type a Categorical of
    ``k`` categories keeps (no wider temporary per sample, no conversion)."""
    kept = pd.Categorical.from_codes(np.zeros(1, dtype=np.int64), categories=range(k))
    assert kept.codes.dtype == np.dtype(_code_type(k))
