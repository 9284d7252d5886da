"""Ground truth readers: points, windows, routes, reference trajectories."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rtls_eval.align import Route
from rtls_eval.exceptions import InputError
from rtls_eval.io.groundtruth import read_points, read_route, read_trajectory, read_windows


@pytest.fixture()
def points(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("point,x_m,y_m\nA,0,0\nB,3,0\nC,3,4\n")
    return read_points(p)


def test_points(points, tmp_path):
    assert points["point"].tolist() == ["A", "B", "C"]
    assert np.isnan(points["z_m"]).all()
    p = tmp_path / "mm.csv"
    p.write_text("point,x_m,y_m,z_m\nA,1000,2000,500\n")
    q = read_points(p, length_unit="mm")
    assert (q.x_m.iloc[0], q.y_m.iloc[0], q.z_m.iloc[0]) == (1.0, 2.0, 0.5)


def test_duplicate_point(tmp_path):
    p = tmp_path / "gt.csv"
    p.write_text("point,x_m,y_m\nA,0,0\nA,1,1\n")
    with pytest.raises(InputError, match="'A' defined twice") as ei:
        read_points(p)
    assert ei.value.line == 3


def test_windows_sorted_and_checked(points, tmp_path):
    p = tmp_path / "w.csv"
    p.write_text("point,t_start_s,t_end_s\nB,20,30\nA,0,10\n")
    w = read_windows(p, points)
    assert w["point"].tolist() == ["A", "B"]
    p.write_text("point,t_start_s,t_end_s\nA,0,10\nB,5,30\n")
    with pytest.raises(InputError, match="windows overlap: line 2 \\(A\\) and line 3 \\(B\\)"):
        read_windows(p, points)
    p.write_text("point,t_start_s,t_end_s\nA,0,10\nZ,20,30\n")
    with pytest.raises(InputError, match="'Z' is not in the ground-truth points") as ei:
        read_windows(p, points)
    assert ei.value.line == 3
    p.write_text("point,t_start_s,t_end_s\nA,10,10\n")
    with pytest.raises(InputError, match="ends before it starts"):
        read_windows(p, points)


def test_route_passage_times(points, tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("point,t_s\nA,100\nB,103\nC,107\n")
    r = read_route(p, points)
    x, y, inside = r.position_at(np.array([99.0, 100.0, 101.5, 105.0, 107.0, 108.0]))
    np.testing.assert_allclose(x[inside], [0.0, 1.5, 3.0, 3.0])
    np.testing.assert_allclose(y[inside], [0.0, 0.0, 2.0, 4.0])
    assert inside.tolist() == [False, True, True, True, True, False]
    assert r.length_m == pytest.approx(7.0)
    p.write_text("point,t_s\nA,100\nB,99\n")
    with pytest.raises(InputError, match="strictly increasing") as ei:
        read_route(p, points)
    assert ei.value.line == 3
    p.write_text("point,t_s\nA,100\nQ,101\n")
    with pytest.raises(InputError, match="'Q' is not in the ground-truth points"):
        read_route(p, points)


def test_route_constant_speed(points, tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("point\nA\nB\nC\n")
    r = read_route(p, points, t_start_s=0.0, t_end_s=14.0)
    np.testing.assert_allclose(r.t_s, [0.0, 6.0, 14.0])  # 3 m then 4 m at 0.5 m/s
    with pytest.raises(InputError, match="give t_start_s and t_end_s"):
        read_route(p, points)
    r2 = Route.constant_speed(["A", "B"], points, 10.0, 13.0)
    assert r2.position_at(np.array([11.0]))[0][0] == pytest.approx(1.0)


def test_trajectory(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("t,x,y\n2,1,1\n1,0,0\n3,2,2\n")
    with pytest.warns(UserWarning, match="not monotonic"):
        t = read_trajectory(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"})
    assert t["t_s"].tolist() == [1.0, 2.0, 3.0]
    p.write_text("t,x,y\n1,0,0\n2,1,1\n2,1.5,1\n")
    with pytest.raises(InputError, match=r"two reference positions at one time.*lines 3 and 4"):
        read_trajectory(p, columns={"t_s": "t", "x_m": "x", "y_m": "y"})


def test_windows_with_non_numeric_time(points, tmp_path):
    p = tmp_path / "w.csv"
    pd.DataFrame({"point": ["A"], "t_start_s": ["noon"], "t_end_s": [5]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="'noon' is neither a number nor an ISO 8601") as ei:
        read_windows(p, points)
    assert (ei.value.line, ei.value.field) == (2, "t_start_s")
