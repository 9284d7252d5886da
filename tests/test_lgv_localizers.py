"""LGV localizers: hand-built cases for every branch, and the scalar reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lgv_reference import locate_one
from rtls_eval.exceptions import InputError
from rtls_eval.lgv import (
    LGVGeometry,
    circle_intersections,
    find_nearer,
    locate,
    locate_nlls,
    project_ranges,
    to_local,
    to_world,
)

S0, S1, S2 = np.array([0.0, 2.0]), np.array([-0.5, 0.0]), np.array([0.5, 0.0])


def true_ranges(u):
    u = np.asarray(u, float)
    return [float(np.linalg.norm(u - s)) for s in (S0, S1, S2)]


def one(r, vp=None, **kw):
    res = locate(np.array([r], float), vpeak=None if vp is None else np.array([vp], float),
                 **kw)
    return res.xy[0], int(res.branch[0]), int(res.case[0]), int(res.vpeak_dropped[0])


def test_circle_intersection_conventions():
    pts, ok = circle_intersections(np.array([0.0, 0.0]), np.array([5.0]),
                                   np.array([6.0, 0.0]), np.array([5.0]))
    assert ok[0]
    np.testing.assert_allclose(pts[0], [[3.0, 4.0], [3.0, -4.0]])  # point 0: +90° side
    pts, ok = circle_intersections(np.zeros(2), np.array([1.0]), np.array([2.0, 0.0]),
                                   np.array([1.0]))
    assert ok[0] and np.array_equal(pts[0, 0], pts[0, 1])  # tangent: one double point
    np.testing.assert_allclose(pts[0, 0], [1.0, 0.0])
    for r2 in (0.5, 3.5):  # apart, and one inside the other
        _, ok = circle_intersections(np.zeros(2), np.array([1.0]), np.array([2.0, 0.0]),
                                     np.array([r2]))
        assert not ok[0]
    a = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    b = np.array([[[9.0, 0.0], [20.0, 0.0]]])
    p, q = find_nearer(a, b)
    assert p[0].tolist() == [10.0, 0.0] and q[0].tolist() == [9.0, 0.0]


def test_exact_ranges_recover_the_position_case1_branch1():
    for u in ([-3.0, 8.0], [-1.0, -3.0], [-2.0, -2.0], [-3.0, 7.0], [-4.0, 1.0]):
        xy, b, case, _ = one(true_ranges(u))
        assert (b, case) == (1, 1)
        np.testing.assert_allclose(xy, u, atol=1e-9)


# Targets on the line R01 (y = 4x + 2) beyond AN1 make C0 and C1 tangent; shortening r1
# then separates them by a known gap along R01. Mirrored for R02 and AN2.
U01 = [-1.0, -2.0]
U02 = [1.0, -2.0]


def test_branch2_I_empty_near():
    r = true_ranges(U01)
    r[1] -= 0.3
    xy, b, _, _ = one(r)
    assert b == 2 and np.linalg.norm(xy - U01) < 0.3


def test_branch3_I_empty_far_takes_max_abscissa_of_J():
    r = true_ranges(U01)
    r[1] -= 1.5
    xy, b, _, _ = one(r)
    pts, _ = circle_intersections(S0, np.array([r[0]]), S2, np.array([r[2]]))
    assert b == 3
    assert xy.tolist() == max(pts[0].tolist(), key=lambda p: p[0])


def test_branch4_and_5_J_empty():
    r = true_ranges(U02)
    r[2] -= 0.3
    xy, b, _, _ = one(r)
    assert b == 4 and np.linalg.norm(xy - U02) < 0.3
    r = true_ranges(U02)
    r[2] -= 1.5
    xy, b, _, _ = one(r)
    pts, _ = circle_intersections(S0, np.array([r[0]]), S1, np.array([r[1]]))
    assert b == 5 and xy.tolist() == min(pts[0].tolist(), key=lambda p: p[0])


def test_branches_6_to_9_both_empty():
    u = [0.0, -2.0]  # behind the vehicle on its axis
    r = true_ranges(u)
    r[0] += 0.3  # C0 now misses C1 and C2 by 0.18 m each
    xy, b, _, _ = one(r)
    assert b == 6 and abs(xy[0]) < 1e-9 and abs(xy[1] - -2.0) < 0.3
    r7 = list(r)
    r7[2] -= 0.5  # C0-C2 gap 0.68 m > d_th
    xy, b, _, _ = one(r7)
    assert b == 7 and xy[0] < 0
    r8 = list(r)
    r8[1] -= 0.5
    xy, b, _, _ = one(r8)
    assert b == 8 and xy[0] > 0
    r9 = list(r)
    r9[1] -= 0.5
    r9[2] -= 0.5
    xy, b, _, _ = one(r9)
    assert b == 9 and np.isnan(xy).all()


def test_nos2_and_nos1():
    u = [-3.0, 1.0]
    r = true_ranges(u)
    xy, b, case, _ = one([r[0], r[1], np.nan])
    assert (b, case) == (10, 2)
    np.testing.assert_allclose(xy, u, atol=1e-9)  # the point with the smaller abscissa
    r = true_ranges(U01)
    xy, b, _, _ = one([r[0], r[1] - 0.3, np.nan])
    assert b == 11 and np.linalg.norm(xy - U01) < 0.3
    xy, b, _, _ = one([r[0], r[1] - 1.5, np.nan])
    assert b == 12 and np.isnan(xy).all()
    v = [3.0, 1.0]
    r = true_ranges(v)
    xy, b, case, _ = one([r[0], np.nan, r[2]])
    assert (b, case) == (13, 3)
    np.testing.assert_allclose(xy, v, atol=1e-9)  # larger abscissa
    r = true_ranges(U02)
    assert one([r[0], np.nan, r[2] - 0.3])[1] == 14
    assert one([r[0], np.nan, r[2] - 1.5])[1] == 15


def test_case4_and_missing_r0():
    xy, b, case, _ = one([3.0, np.nan, np.nan])
    assert (b, case) == (16, 4) and np.isnan(xy).all()
    xy, b, case, _ = one([np.nan, 3.0, 3.0])
    assert (b, case) == (0, 0) and np.isnan(xy).all()


def test_listing2_vpeak():
    u = [-3.0, 8.0]
    r = true_ranges(u)
    r_bad = [r[0], r[1], r[2] - 1.0]  # AN2 in NLOS, wrong by 1 m (paper Fig. 6)
    xy, b, _, dropped = one(r_bad, [9000.0, 9000.0, 3000.0])
    assert (b, dropped) == (10, 2)  # r2 ignored: NoS2
    np.testing.assert_allclose(xy, u, atol=1e-9)
    _, b, _, dropped = one(r_bad, [9000.0, 3000.0, 4000.0])
    assert dropped == 1 and b in (13, 14, 15)  # vPeak2 > vPeak1: NoS1
    _, b2, _, dropped = one(r_bad, [9000.0, 6000.0, 5000.0])
    assert dropped == 0 and b2 == one(r_bad)[1]  # both reliable: Listing 1
    # Cases 2-4 unchanged by vPeak
    assert one([r[0], r[1], np.nan], [1.0, 1.0, np.nan])[1] == 10


def test_vectorised_equals_scalar_reference_exactly():
    rng = np.random.default_rng(11)
    n = 20_000
    u = np.column_stack([rng.uniform(-7, 7, n), rng.uniform(-4, 9, n)])
    r = np.stack([np.linalg.norm(u - s, axis=1) for s in (S0, S1, S2)], axis=1)
    r += rng.normal(0, 0.3, r.shape) * (rng.random(r.shape) < 0.5)
    r = np.abs(r) + 1e-3
    r[rng.random(r.shape) < 0.08] = np.nan
    vp = rng.uniform(1000, 12000, r.shape)
    vp[np.isnan(r)] = np.nan
    for v in (None, vp):
        res = locate(r, vpeak=v)
        for i in range(n):
            xy, b = locate_one(*r[i], vp=None if v is None else tuple(v[i]))
            assert b == res.branch[i], i
            got = res.xy[i]
            if math.isnan(xy[0]):
                assert np.isnan(got).all(), i
            else:
                assert (got[0], got[1]) == xy, i  # bit-for-bit
    counts = res.branch_counts()
    assert sum(counts.values()) == n and len(counts) >= 10


@pytest.mark.parametrize(("ranges", "vp", "match"), [
    ([[1.0, 2.0]], None, r"shape \(N, 3\)"),
    ([[1.0, -2.0, 3.0]], None, r"r1 = -2.0 in row 0 is not a positive"),
    ([[1.0, 2.0, 3.0], [0.0, 1.0, 1.0]], None, r"r0 = 0.0 in row 1"),
    ([[1.0, 2.0, 3.0]], [[1.0, 2.0]], "vpeak must have the shape"),
    ([[1.0, 2.0, 3.0]], [[1.0, np.nan, 3.0]], r"vPeak1 is NaN in row 0"),
])
def test_bad_input(ranges, vp, match):
    with pytest.raises(InputError, match=match):
        locate(np.array(ranges), vpeak=None if vp is None else np.array(vp))


def test_vpeak_without_ranges():
    with pytest.raises(InputError, match="ranges are required"):
        locate(None, vpeak=np.ones((2, 3)))


def test_nan_vpeak_for_missing_range_is_fine():
    r = true_ranges([-2.0, 3.0])
    res = locate(np.array([[r[0], r[1], np.nan]]), vpeak=np.array([[9e3, 9e3, np.nan]]))
    assert res.branch[0] == 10


def test_height_correction_and_frames():
    u = np.array([[-2.0, 3.0]])
    dz = 0.75  # target 0.75 m below the anchors' plane
    slant = np.sqrt(np.array([true_ranges(u[0])]) ** 2 + dz**2)
    res = locate(project_ranges(slant, dz))
    np.testing.assert_allclose(res.xy, u, atol=1e-9)
    assert project_ranges(np.array([0.5]), 1.0)[0] == 0.0
    pose = np.array([10.0, 5.0, np.pi])  # vehicle facing world -x
    w = to_world(np.array([[0.0, 2.0], [1.0, 0.0]]), pose)
    np.testing.assert_allclose(w, [[8.0, 5.0], [10.0, 6.0]], atol=1e-12)
    back = to_local(w, pose)
    np.testing.assert_allclose(back, [[0.0, 2.0], [1.0, 0.0]], atol=1e-12)


def test_nlls_refines_and_uses_all_ranges():
    rng = np.random.default_rng(3)
    u = np.array([-3.0, 5.0])
    r = np.tile(true_ranges(u), (500, 1)) + rng.normal(0, 0.05, (500, 3))
    ci = locate(r).xy
    nl = locate_nlls(r)
    e_ci = np.linalg.norm(ci - u, axis=1).mean()
    e_nl = np.linalg.norm(nl - u, axis=1).mean()
    assert e_nl < e_ci
    assert LGVGeometry().anchors.shape == (3, 2)


def test_locate_errors_name_the_file_line_and_column(tmp_path, capsys):
    from conftest import run_cli

    cases = {"r0_m,r1_m,r2_m,vpeak0,vpeak1,vpeak2\n1,2,3,6000,6000,6000\n1,2\n":
             ("short.csv:3", "vpeak0"),
             "r0_m,r1_m,r2_m\n1,abc,3\n": ("text.csv:2", "r1_m"),
             "r0_m,r1_m\n1,2\n": ("missing.csv", "r2_m")}
    for (text, (where, field)), name in zip(cases.items(), ["short", "text", "missing"],
                                            strict=True):
        p = tmp_path / f"{name}.csv"
        p.write_text(text)
        assert run_cli(["lgv", "locate", str(p), "-o", str(tmp_path / "e.csv")]) == 1
        err = capsys.readouterr().err
        assert where in err and field in err and "Traceback" not in err
    assert not (tmp_path / "e.csv").exists()
