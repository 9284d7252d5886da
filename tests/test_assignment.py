"""The linear sum assignment solved by hand for a run's small problems (issue 44): the very
answer of scipy.optimize.linear_sum_assignment (ties, forbidden pairs, rectangles, both
directions, its errors), the tracking metrics and the association equal with either
solver and either way of finding the gated pairs, and the switch to scipy past the budget
in a fresh process."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import linear_sum_assignment as scipy_lsa

from rtls_eval import assignment, tracking
from rtls_eval.assignment import solve
from rtls_eval.association import match
from test_tracking import scene


def answer(cost: np.ndarray, maximize: bool, how) -> tuple[np.ndarray, np.ndarray] | str:
    try:
        rows, cols = how(cost, maximize=maximize)
    except ValueError as e:
        return str(e)
    return np.asarray(rows), np.asarray(cols)


def fresh_python(code: str) -> str:
    """What ``code`` prints in a new interpreter (nothing imported before it)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout


def same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


SHAPES = hnp.array_shapes(min_dims=2, max_dims=2, min_side=0, max_side=7)


@settings(max_examples=400, deadline=None)
@given(st.data())
def test_by_hand_is_scipys_assignment_on_ties_forbidden_pairs_and_rectangles(data):
    """Small integers (many ties: which of the equal optima is returned), reals, +inf for
    forbidden pairs (infeasible matrices included), NaN and -inf (scipy's errors), both
    directions: the same rows, columns and error as scipy, element for element."""
    shape = data.draw(SHAPES)
    values = data.draw(st.sampled_from(["ties", "reals", "forbidden", "invalid"]))
    if values == "ties":
        elements = st.integers(-2, 2).map(float)
    elif values == "reals":
        elements = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
    elif values == "forbidden":
        elements = st.sampled_from([0.0, 1.0, 2.0, 3.5, np.inf])
    else:
        elements = st.sampled_from([0.0, 1.0, np.nan, -np.inf, np.inf])
    cost = data.draw(hnp.arrays(np.float64, shape, elements=elements))
    maximize = data.draw(st.booleans())
    assert same(answer(cost, maximize, solve), answer(cost, maximize, scipy_lsa))


def test_by_hand_is_scipys_assignment_on_larger_matrices():
    """Up to 60 x 60, square and rectangular, continuous and tied costs."""
    rng = np.random.default_rng(44)
    for k in range(60):
        n, m = rng.integers(8, 61, 2)
        cost = rng.random((n, m)) if k % 2 else rng.integers(0, 4, (n, m)).astype(float)
        assert same(answer(cost, k % 3 == 0, solve), answer(cost, k % 3 == 0, scipy_lsa))
    # a constant matrix: scipy's identity (its reverse scan of the columns)
    assert same(answer(np.ones((5, 5)), False, solve), (np.arange(5), np.arange(5)))


def tracked(scenes):
    return [asdict(tracking.tracking_metrics(gt[:, 0], gt[:, 1], gt[:, 2:], det[:, 0],
                                             det[:, 1], det[:, 2:], gate))
            for gt, det, gate in scenes]


@pytest.mark.parametrize(("solver", "pairs"), [("by hand", "all pairs"),
                                               ("by hand", "k-d tree"),
                                               ("scipy", "all pairs")])
def test_tracking_metrics_are_the_same_whichever_solver_and_pair_search(monkeypatch, solver,
                                                                        pairs):
    """Every field of the tracking metrics (CLEAR-MOT, identity, HOTA at each alpha) of
    crowded scenes with swaps and clutter, and of a scene on a grid of whole metres (equal
    distances: the ties), is the one scipy's solver and the k-d tree give (the code before
    the solver by hand), with the solver by hand or scipy's and with the gated pairs from
    all same-frame pairs or from the k-d tree."""
    scenes = [(*scene(s, frames=120, people=8, crowd=c), 0.5) for s, c in ((1, 1.0), (2, 0.3))]
    grid = np.array([(f, p, float(p % 3), float(f % 2)) for f in range(30) for p in range(6)])
    moved = grid.copy()
    moved[:, 1] = (moved[:, 1] + moved[:, 0] // 10) % 6 + 100  # the tracks change hands
    moved[::7, 2] += 1.0
    scenes.append((grid, moved, 1.0))
    with monkeypatch.context() as m:
        m.setattr(assignment, "_by_hand", lambda work: False)
        m.setattr(tracking, "ALL_PAIRS_MAX", -1)
        reference = tracked(scenes)
    monkeypatch.setattr(assignment, "_by_hand", lambda work: solver == "by hand")
    if pairs == "k-d tree":
        monkeypatch.setattr(tracking, "ALL_PAIRS_MAX", -1)
    calls = {"hand": 0}
    real_solve = assignment.solve

    def counted(cost, maximize=False):
        calls["hand"] += 1
        return real_solve(cost, maximize=maximize)

    monkeypatch.setattr(assignment, "solve", counted)
    assert tracked(scenes) == reference
    assert (calls["hand"] > 10) == (solver == "by hand")  # the solver under test ran


@pytest.mark.parametrize("pairs", ["all pairs", "k-d tree"])
def test_a_position_that_is_not_finite_is_within_no_gate(monkeypatch, pairs):
    """A NaN or infinite position (a library caller's; the readers drop them) neither
    fails the tracking metrics nor matches: every metric is the one of the same scene with
    those rows far beyond every gate, whichever way the pairs are found (the k-d tree
    raised on them before)."""
    if pairs == "k-d tree":
        monkeypatch.setattr(tracking, "ALL_PAIRS_MAX", -1)
    gt, det = scene(3, frames=60, people=6)
    bad_gt, bad_det = gt.copy(), det.copy()
    bad_gt[5, 2] = np.nan
    bad_gt[17, 2:] = np.inf
    bad_det[9, 3] = -np.inf
    bad_det[30, 2:] = np.nan
    far_gt, far_det = gt.copy(), det.copy()
    far_gt[[5, 17], 2:] = 1e6
    far_det[[9, 30], 2:] = -1e6
    got = tracking.tracking_metrics(bad_gt[:, 0], bad_gt[:, 1], bad_gt[:, 2:], bad_det[:, 0],
                                    bad_det[:, 1], bad_det[:, 2:], 0.5)
    far = tracking.tracking_metrics(far_gt[:, 0], far_gt[:, 1], far_gt[:, 2:], far_det[:, 0],
                                    far_det[:, 1], far_det[:, 2:], 0.5)
    assert asdict(got) == asdict(far)
    assert got.n_gt == len(gt) and got.n_det == len(det)


def test_the_association_is_the_same_whichever_solver(monkeypatch):
    """The CV-to-UWB association of random crowds (gated per row) with either solver."""
    rng = np.random.default_rng(7)
    cases = [(rng.uniform(0, 4, (rng.integers(1, 9), 2)),
              rng.uniform(0, 4, (rng.integers(1, 9), 2)), rng.uniform(0.3, 1.5))
             for _ in range(200)]
    results = {}
    for how in ("by hand", "scipy"):
        monkeypatch.setattr(assignment, "_by_hand", lambda work, how=how: how == "by hand")
        results[how] = [match(cv, uwb, gate) for cv, uwb, gate in cases]
    for (a_idx, a_d), (b_idx, b_d) in zip(results["by hand"], results["scipy"], strict=True):
        assert np.array_equal(a_idx, b_idx) and np.array_equal(a_d, b_d)


def test_a_fresh_process_solves_small_problems_by_hand_and_hands_large_ones_to_scipy():
    """Without scipy.optimize imported, small problems never import it (nor scipy.spatial
    for the gated pairs); a problem whose worst case does not fit in the budget goes to
    scipy at once, and from then on scipy solves every problem."""
    code = (
        "import sys, numpy as np\n"
        "from rtls_eval import assignment\n"
        "from rtls_eval.tracking import tracking_metrics\n"
        "rng = np.random.default_rng(0)\n"
        "assignment.linear_sum_assignment(rng.random((20, 40)))\n"
        "f = np.repeat(np.arange(40), 5); i = np.tile(np.arange(5), 40)\n"
        "xy = rng.uniform(0, 3, (200, 2))\n"
        "tracking_metrics(f, i, xy, f, i + 10, xy + 0.05, 0.5)\n"
        "print('scipy.optimize' in sys.modules, 'scipy.spatial' in sys.modules)\n"
        "spent = assignment._spent\n"
        "assignment.linear_sum_assignment(rng.random((200, 200)))\n"
        "print('scipy.optimize' in sys.modules, assignment._spent == spent)\n")
    out = fresh_python(code).split()
    assert out == ["False", "False", "True", "True"]


def test_the_time_spent_by_hand_stays_within_the_budget_then_scipy_takes_over():
    """Many small problems: solved by hand while the measured time fits the budget (here
    0.05 s), then scipy's import; the time spent by hand is within the budget, and more
    than the budget less the worst case of one problem."""
    code = (
        "import sys, numpy as np\n"
        "from rtls_eval import assignment\n"
        "assignment.BY_HAND_SECONDS = 0.05\n"
        "rng = np.random.default_rng(1)\n"
        "k = 0\n"
        "while 'scipy.optimize' not in sys.modules and k < 100000:\n"
        "    assignment.linear_sum_assignment(rng.random((12, 15)))\n"
        "    k += 1\n"
        "print(k, assignment._spent, assignment._worst_seconds(12, 15))\n")
    out = fresh_python(code).split()
    k, spent, worst = int(out[0]), float(out[1]), float(out[2])
    assert 10 < k < 100000
    assert 0.05 - worst < spent <= 0.05 + worst  # the last one may run a little over


def test_a_long_running_matcher_imports_the_solver_before_its_stream():
    """``use_library`` (the live monitor calls it when it starts): from then on even a
    1 x 1 problem goes to scipy, so no import lands in the middle of a stream."""
    code = ("import sys\n"
            "from rtls_eval import assignment\n"
            "assignment.use_library()\n"
            "assignment.solve = None\n"
            "print(assignment.linear_sum_assignment([[1.0]]), 'scipy.optimize' in sys.modules)\n")
    out = fresh_python(code)
    assert out.split()[-1] == "True" and "array([0])" in out
