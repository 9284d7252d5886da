"""Range logs as they come (issue 40): a fix at each new range of a round-robin system,
one fix per row of a trolley that logs every anchor at once, wide tables with a column per
anchor-tag pair, and anchor positions carried in the range rows of a mixed-record robot
log. Each fix is checked against an independent scipy.optimize.least_squares solve of the
ranges it should hold, chosen here by a plain loop over the log."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares

from conftest import run_cli
from rtls_eval.exceptions import InputError, InputWarning
from rtls_eval.io.ranges import read_ranges

DATA = Path(__file__).parent / "data"
ANCHORS = pd.DataFrame({"anchor": ["A1", "A2", "A3", "A4"], "x_m": [0.0, 20.0, 20.0, 0.0],
                        "y_m": [0.0, 0.0, 15.0, 15.0], "z_m": [2.5, 2.5, 2.5, 2.5]})
XYZ = ANCHORS[["x_m", "y_m", "z_m"]].to_numpy()


def position(t: float) -> np.ndarray:
    """The tag's true position at ``t``: a slow walk (0.3 m/s) at 1 m height."""
    return np.array([4.0 + 0.3 * (t - 100.0), 5.0 + 0.1 * (t - 100.0), 1.0])


def distance(p: np.ndarray, a: int) -> float:
    return float(np.linalg.norm(p - XYZ[a]))


def ls_fix(ranges: dict[int, float], z: float = 1.0) -> np.ndarray:
    """The 2D least-squares position (tag height known) of ``ranges`` (anchor -> m)."""
    idx = sorted(ranges)
    r = np.array([ranges[a] for a in idx])

    def residual(xy: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.c_[np.tile(xy, (len(idx), 1)), np.full(len(idx), z)]
                              - XYZ[idx], axis=1) - r

    return least_squares(residual, x0=XYZ[idx, :2].mean(axis=0), xtol=1e-12,
                         ftol=1e-12).x


def round_robin(tmp_path: Path, n: int = 233, noise_m: float = 0.02) -> Path:
    """One anchor per update at 7.8 Hz, in turn: the layout of a system that ranges one
    anchor at a time."""
    rng = np.random.default_rng(11)
    ANCHORS.to_csv(tmp_path / "anchors.csv", index=False)
    t = 100.0 + np.arange(n) / 7.8
    a = np.arange(n) % 4
    r = [distance(position(ti), ai) + rng.normal(0, noise_m) for ti, ai in zip(t, a, strict=True)]
    pd.DataFrame({"t": t, "tag": "T1", "anchor": ANCHORS["anchor"].to_numpy()[a],
                  "range": r}).to_csv(tmp_path / "ranges.csv", index=False)
    return tmp_path / "ranges.csv"


def test_a_round_robin_log_gets_a_fix_at_each_new_range(tmp_path):
    log = round_robin(tmp_path)
    raw = pd.read_csv(log)
    window, _ = read_ranges(log, anchors=tmp_path / "anchors.csv", tag_z_m=1.0,
                            huber_m="none", window_s=0.4)
    sliding, meta = read_ranges(log, anchors=tmp_path / "anchors.csv", tag_z_m=1.0,
                                huber_m="none", window_s=0.6, fix="sliding")
    assert len(window) < 70  # disjoint windows: about one fix in four ranges
    # the first two ranges cannot make a 2D fix; every later range makes one
    assert len(sliding) == len(raw) - 2 and meta.skipped == {"not_estimable": 2}
    assert meta.details["fix"] == "sliding"
    code = {a: i for i, a in enumerate(ANCHORS["anchor"])}
    expected, times = [], []
    for k in range(len(raw)):  # the latest range of each anchor within 0.6 s
        latest: dict[int, tuple[float, float]] = {}
        for j in range(k + 1):
            if raw["t"][k] - raw["t"][j] <= 0.6:
                latest[code[raw["anchor"][j]]] = (raw["t"][j], raw["range"][j])
        if len(latest) >= 3:
            expected.append(ls_fix({a: r for a, (_, r) in latest.items()}))
            times.append(np.mean([tj for tj, _ in latest.values()]))
    np.testing.assert_allclose(sliding["t_s"], times, atol=1e-9)
    np.testing.assert_allclose(sliding[["x_m", "y_m"]], expected, atol=1e-6)
    truth = np.array([position(t)[:2] for t in sliding["t_s"]])
    assert np.median(np.hypot(*(sliding[["x_m", "y_m"]].to_numpy() - truth).T)) < 0.1


def test_a_trolley_logging_every_anchor_in_one_row_gets_a_fix_per_row(tmp_path):
    """Rows 1-3 ms apart: the default window merges neighbouring rows, fix = "row" does
    not; the wide table (a column per anchor-tag pair) gives the same fixes."""
    ANCHORS.to_csv(tmp_path / "anchors.csv", index=False)
    t = 100.0 + np.cumsum(np.r_[0.0, np.tile([0.001, 0.003], 30)])
    true = [[distance(position(ti), a) for a in range(4)] for ti in t]
    rows = [(ti, "T1", ANCHORS["anchor"][a], true[k][a]) for k, ti in enumerate(t)
            for a in range(4)]
    pd.DataFrame(rows, columns=["t", "tag", "anchor", "range"]).to_csv(
        tmp_path / "long.csv", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        merged, m0 = read_ranges(tmp_path / "long.csv", anchors=tmp_path / "anchors.csv",
                                 tag_z_m=1.0, huber_m="none")
    per_row, m1 = read_ranges(tmp_path / "long.csv", anchors=tmp_path / "anchors.csv",
                              tag_z_m=1.0, huber_m="none", fix="row")
    assert len(merged) < len(t) and m0.skipped.get("superseded_range", 0) > 0
    assert len(per_row) == len(t) and "superseded_range" not in m1.skipped
    np.testing.assert_allclose(per_row["t_s"], t)
    np.testing.assert_allclose(per_row[["x_m", "y_m"]], [position(ti)[:2] for ti in t],
                               atol=1e-6)
    wide = pd.DataFrame({"time": t, **{f"{a}-T1": [row[k] for row in true]
                                       for k, a in enumerate(ANCHORS["anchor"])}})
    wide.loc[5, "A3-T1"] = np.nan  # one pair not ranged in row 5
    wide.to_csv(tmp_path / "wide.csv", index=False)
    w, mw = read_ranges(tmp_path / "wide.csv", anchors=tmp_path / "anchors.csv",
                        tag_z_m=1.0, huber_m="none", range_columns="{anchor}-{tag}",
                        columns={"t_s": "time"})
    assert len(w) == len(t) and mw.details["fix"] == "row"
    assert any("1 empty cells" in n for n in mw.notes)
    np.testing.assert_allclose(w[["x_m", "y_m"]], per_row[["x_m", "y_m"]], atol=1e-6)
    assert (w["id"] == "T1").all()
    with pytest.raises(InputError, match="no column matches range_columns"):
        read_ranges(tmp_path / "wide.csv", anchors=tmp_path / "anchors.csv",
                    range_columns="{anchor}:{tag}", columns={"t_s": "time"})
    with pytest.raises(InputError, match=r"\{anchor\}"):
        read_ranges(tmp_path / "wide.csv", anchors=tmp_path / "anchors.csv",
                    range_columns="{tag}", columns={"t_s": "time"})


def test_a_mixed_record_log_with_anchor_positions_in_its_rows():
    log = DATA / "mixed_record_log_excerpt.txt"
    names = ["kind", "t", "r", "cov", "ax", "ay", "anchor"]
    with pytest.warns(InputWarning, match="other_record"):
        df, meta = read_ranges(
            log, header=False, names=names, comment="#", rows={"kind": "range2"},
            columns={"t_s": "t", "anchor": "anchor", "range_m": "r"},
            anchor_columns={"x_m": "ax", "y_m": "ay"}, fix="sliding", window_s=0.5,
            huber_m="none")
    lines = [ln.split() for ln in log.read_text().splitlines() if ln.startswith("range2")]
    assert meta.lines_read == 7 and meta.skipped["other_record"] == 2
    assert meta.skipped["not_estimable"] == 2  # the first two ranges: two anchors only
    assert len(df) == len(lines) - 2 and meta.lines_read - meta.rows == sum(
        meta.skipped.values())
    np.testing.assert_allclose(df[["x_m", "y_m"]].iloc[-1], [3.0, 4.0], atol=2e-4)
    assert "anchors from columns ax, ay" in " ".join(meta.notes)


def test_an_anchor_that_moves_in_its_rows_is_refused(tmp_path):
    p = tmp_path / "log.csv"
    p.write_text("t,anchor,r,ax,ay\n1,A0,5,0,0\n2,A1,5,10,0\n3,A0,5,0.5,0\n")
    with pytest.raises(InputError, match=r"anchor 'A0' is at x_m = 0 m on line 2 and "
                                         r"0.5 m on line 4") as ei:
        read_ranges(p, columns={"t_s": "t", "anchor": "anchor", "range_m": "r"},
                    anchor_columns={"x_m": "ax", "y_m": "ay"})
    assert ei.value.line == 4
    with pytest.raises(InputError, match="give the anchors once"):
        read_ranges(p, columns={"t_s": "t", "anchor": "anchor", "range_m": "r"})


def test_locate_reads_a_semicolon_log_with_sliding_fixes(tmp_path, capsys):
    log = round_robin(tmp_path, n=40)
    raw = pd.read_csv(log)
    raw.to_csv(tmp_path / "semi.txt", sep=";", index=False)
    out = tmp_path / "pos.csv"
    r = run_cli(["locate", str(tmp_path / "semi.txt"), "--anchors",
                 str(tmp_path / "anchors.csv"), "-o", str(out), "--delimiter", ";",
                 "--fix", "sliding", "--window-s", "0.6", "--tag-z-m", "1.0"])
    assert r == 0
    assert len(pd.read_csv(out)) == 38 and "fix = 'sliding'" in capsys.readouterr().out
