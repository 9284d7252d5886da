"""TDoA logs (issue 40): hyperbolic multilateration against an independent
scipy.optimize.least_squares solve started at the truth, simulated logs with known
geometry in the reader's fix modes, the loss rules on NLOS outliers, and the hand-written
excerpt in seconds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares

from rtls_eval.engine.evaluate import evaluate
from rtls_eval.exceptions import InputError
from rtls_eval.io.ranges import read_tdoa
from rtls_eval.tdoa import SPEED_OF_LIGHT_M_S, hyperbolic, solve_tdoa_fixes

DATA = Path(__file__).parent / "data"
ANCHORS = np.array([[0, 0, 2.5], [20, 0, 2.5], [20, 15, 2.5], [0, 15, 2.5], [10, 0, 3.0],
                    [10, 15, 3.0]])
PAIRS = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [0, 5], [1, 2]])


def differences(p: np.ndarray, pairs: np.ndarray = PAIRS) -> np.ndarray:
    """|p - b| - |p - a| of positions p (n, 3) for each pair."""
    return (np.linalg.norm(p[:, None] - ANCHORS[pairs[:, 1]][None], axis=2)
            - np.linalg.norm(p[:, None] - ANCHORS[pairs[:, 0]][None], axis=2))


def scipy_fix(d: np.ndarray, start: np.ndarray, z: float = 1.0) -> np.ndarray:
    keep = ~np.isnan(d)

    def f(q: np.ndarray) -> np.ndarray:
        return differences(np.r_[q, z][None], PAIRS[keep])[0] - d[keep]

    return least_squares(f, start, xtol=1e-13, ftol=1e-13, gtol=1e-13).x


def test_hyperbolic_fixes_equal_scipy_least_squares():
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(1, 19, 300), rng.uniform(1, 14, 300), np.ones(300)]
    d = differences(p) + rng.normal(0, 0.05, (300, len(PAIRS)))
    d[rng.random(d.shape) < 0.15] = np.nan  # some pairs missing in some fixes
    f = hyperbolic(d, PAIRS, ANCHORS, tag_z_m=1.0)
    ok = f.estimable
    assert ok.mean() > 0.9 and set(f.reason[~ok]) <= {"too_few_tdoas"}
    ref = np.array([scipy_fix(d[i], p[i, :2]) for i in np.flatnonzero(ok)])
    np.testing.assert_allclose(f.position_m[ok], ref, atol=1e-6)
    assert np.all(np.isfinite(f.gdop[ok])) and np.all(f.gdop[ok] > 0)
    # 3D: z estimated too
    p3 = np.c_[p[:50, :2], rng.uniform(0.5, 2.0, 50)]
    f3 = hyperbolic(differences(p3), PAIRS, ANCHORS, dims=3)
    np.testing.assert_allclose(f3.position_m, p3, atol=1e-5)


def test_reject_drops_nlos_differences():
    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(2, 18, 400), rng.uniform(2, 13, 400), np.ones(400)]
    d = differences(p) + rng.normal(0, 0.03, (400, len(PAIRS)))
    nlos = rng.random(d.shape) < 0.05
    d[nlos] += rng.uniform(1.0, 3.0, int(nlos.sum()))
    robust, plain, solver = solve_tdoa_fixes(d, PAIRS, ANCHORS, tag_z_m=1.0)
    e_r = np.linalg.norm(robust.position_m - p[:, :2], axis=1)
    e_p = np.linalg.norm(plain.position_m - p[:, :2], axis=1)
    assert solver.rule == "reject" and solver.rejected_ranges > 0.6 * nlos.sum()
    assert np.percentile(e_r, 95) < 0.5 * np.percentile(e_p, 95)
    with pytest.raises(InputError, match="huber_m"):
        solve_tdoa_fixes(d, PAIRS, ANCHORS, huber_m="median")


def write_log(tmp_path: Path, *, sequential: bool) -> tuple[Path, np.ndarray]:
    """A tag walking a line, its pairs measured all at once (10 Hz) or one per 20 ms."""
    pd.DataFrame({"anchor": [f"A{i}" for i in range(len(ANCHORS))], "x_m": ANCHORS[:, 0],
                  "y_m": ANCHORS[:, 1], "z_m": ANCHORS[:, 2]}).to_csv(
        tmp_path / "anchors.csv", index=False)
    rows = []
    rng = np.random.default_rng(2)
    for k in range(200):
        for j, (a, b) in enumerate(PAIRS):
            t = 100 + 0.1 * k + (0.02 * j if sequential else 0.0)
            p = np.array([[3 + 0.5 * (t - 100), 5 + 0.2 * (t - 100), 1.0]])
            d = differences(p, PAIRS[j:j + 1])[0, 0] + rng.normal(0, 0.02)
            rows.append((t, "T1", f"A{a}", f"A{b}", d / SPEED_OF_LIGHT_M_S))
    log = pd.DataFrame(rows, columns=["t", "tag", "a", "b", "dt"])
    log.to_csv(tmp_path / "tdoa.csv", index=False)
    return tmp_path / "tdoa.csv", log["t"].to_numpy()


COLS = {"t_s": "t", "id": "tag", "anchor_a": "a", "anchor_b": "b", "tdoa_s": "dt"}


def test_the_reader_groups_differences_like_ranges(tmp_path):
    log, _ = write_log(tmp_path, sequential=False)
    df, meta = read_tdoa(log, anchors=tmp_path / "anchors.csv", columns=COLS, tag_z_m=1.0,
                         fix="row")
    assert len(df) == 200 and meta.details["fix"] == "row"
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())
    truth = np.c_[3 + 0.5 * (df["t_s"] - 100), 5 + 0.2 * (df["t_s"] - 100)]
    assert np.median(np.hypot(*(df[["x_m", "y_m"]].to_numpy() - truth).T)) < 0.05
    log, t = write_log(tmp_path, sequential=True)
    sliding, m2 = read_tdoa(log, anchors=tmp_path / "anchors.csv", columns=COLS,
                            tag_z_m=1.0, fix="sliding", window_s=0.12, huber_m="none")
    assert len(sliding) == len(t) - 2 and m2.skipped == {"not_estimable": 2}
    raw = pd.read_csv(log)
    # the last fix: the latest difference of each pair, solved by scipy
    last = {}
    for _, r in raw.iterrows():
        if raw["t"].iloc[-1] - r["t"] <= 0.12:
            last[(r["a"], r["b"])] = r["dt"] * SPEED_OF_LIGHT_M_S
    d = np.array([last.get((f"A{a}", f"A{b}"), np.nan) for a, b in PAIRS])
    expected = scipy_fix(d, sliding[["x_m", "y_m"]].iloc[-1].to_numpy())
    np.testing.assert_allclose(sliding[["x_m", "y_m"]].iloc[-1], expected, atol=1e-6)


def test_the_hand_written_excerpt_and_a_campaign(tmp_path):
    df, meta = read_tdoa(DATA / "tdoa_excerpt.csv", anchors=DATA / "tdoa_anchors_excerpt.csv",
                         columns={"t_s": "t", "id": "tag", "anchor_a": "anchor_a",
                                  "anchor_b": "anchor_b", "tdoa_s": "tdoa_s"},
                         tag_z_m=1.0, fix="row", huber_m="none")
    np.testing.assert_allclose(df[["x_m", "y_m"]], [[3.0, 2.0], [3.01, 2.0]], atol=1e-4)
    assert "3 anchor pairs of 4 anchors" in " ".join(meta.notes)
    with pytest.raises(InputError, match="exactly one of tdoa_m"):
        read_tdoa(DATA / "tdoa_excerpt.csv", anchors=DATA / "tdoa_anchors_excerpt.csv",
                  columns={"t_s": "t", "anchor_a": "anchor_a", "anchor_b": "anchor_b"})
    write_log(tmp_path, sequential=False)
    tr = np.arange(99.0, 121.0, 0.01)
    pd.DataFrame({"t": tr, "x": 3 + 0.5 * (tr - 100), "y": 5 + 0.2 * (tr - 100)}).to_csv(
        tmp_path / "ref.csv", index=False)
    (tmp_path / "campaign.toml").write_text(
        '[sources.uwb]\nsystem = "uwb"\nformat = "tdoa"\npath = "tdoa.csv"\n'
        'anchors = "anchors.csv"\ntag_z_m = 1.0\nfix = "row"\n'
        'columns = { t_s = "t", id = "tag", anchor_a = "a", anchor_b = "b", tdoa_s = "dt" }\n'
        '[[mobile]]\nname = "tdoa walk"\nsource = "uwb"\n'
        'reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }\n')
    r = evaluate(tmp_path / "campaign.toml", bootstrap=0, compare=False)["tdoa walk"]
    assert r.n == 200 and r.stats.mean < 0.05 and r.gamma is not None
