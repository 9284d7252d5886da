"""Range logs to positions (issue 17): the reader groups round-robin ranges into fixes,
multilaterates them, counts every range, and refuses bad logs by line."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.io.ranges import read_ranges

ANCHORS = pd.DataFrame({"anchor": ["A1", "A2", "A3", "A4"], "x_m": [0.0, 20.0, 20.0, 0.0],
                        "y_m": [0.0, 0.0, 15.0, 15.0], "z_m": [2.5, 2.5, 2.5, 2.5]})


def walk(tmp_path, sigma=0.0, drop=()):
    """A tag walking along y = 5 at 1 m/s, ranging the 4 anchors 10 ms apart every 0.1 s."""
    ANCHORS.to_csv(tmp_path / "anchors.csv", index=False)
    rows = []
    rng = np.random.default_rng(4)
    for k in range(100):
        for j, a in ANCHORS.iterrows():
            t = 100.0 + 0.1 * k + 0.01 * j
            if (k, a["anchor"]) in drop:
                continue
            p = np.array([2.0 + (t - 100.0), 5.0, 1.0])
            d = float(np.linalg.norm(p - a[["x_m", "y_m", "z_m"]].to_numpy(float)))
            rows.append((t, "tag7", a["anchor"], 1000 * (d + rng.normal(0, sigma))))
    log = pd.DataFrame(rows, columns=["t", "tag", "anchor", "range_mm"])
    log.to_csv(tmp_path / "ranges.csv", index=False)
    return tmp_path / "ranges.csv", tmp_path / "anchors.csv"


COLS = {"t_s": "t", "id": "tag", "anchor": "anchor", "range_m": "range_mm"}


def test_fixes_are_exact_without_noise_and_every_range_is_counted(tmp_path):
    log, anc = walk(tmp_path, drop={(3, "A2"), (3, "A3"), (7, "A1")})
    df, meta = read_ranges(log, anchors=anc, columns=COLS, length_unit="mm", window_s=0.05,
                           tag_z_m=1.0)
    # fix 3 kept 2 ranges: not estimable (its 2 ranges counted); fix 7 has 3: estimated
    assert meta.rows == 99 and meta.details["fixes"] == 100
    assert meta.skipped == {"not_estimable": 2, "combined_into_fix": 99 * 3 - 1}
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())
    t_mean = df["t_s"].to_numpy()
    np.testing.assert_allclose(df["x_m"], 2.0 + (t_mean - 100.0), atol=0.04)  # tag moves
    np.testing.assert_allclose(df["y_m"], 5.0, atol=0.01)  # it moves 3 cm during a fix
    assert (df["id"] == "tag7").all() and (df["quality"] > 0).all()


def test_a_ranges_source_against_a_reference(tmp_path):
    walk(tmp_path, sigma=0.03)
    t = np.arange(99.0, 111.0, 0.01)
    pd.DataFrame({"t": t, "x": 2.0 + (t - 100.0), "y": 5.0}).to_csv(tmp_path / "ref.csv",
                                                                 index=False)
    (tmp_path / "campaign.toml").write_text('''
[sources.uwb]
system = "uwb"
format = "ranges"
path = "ranges.csv"
anchors = "anchors.csv"
columns = { t_s = "t", id = "tag", anchor = "anchor", range_m = "range_mm" }
length_unit = "mm"
window_s = 0.05
tag_z_m = 1.0

[[mobile]]
name = "UWB from ranges"
source = "uwb"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }
''')
    res = rtls_eval.evaluate(tmp_path / "campaign.toml", models=False)
    c = res["UWB from ranges"]
    assert c.n == 100 and 0.005 < c.stats.mean < 0.08  # a few cm from 3 cm range noise
    assert res.sources["uwb"].skipped == {"combined_into_fix": 300}


def test_bad_range_logs(tmp_path):
    log, anc = walk(tmp_path)
    text = log.read_text().splitlines()
    text[5] = text[5].rsplit(",", 1)[0] + ",-12.0"
    log.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match="negative range -12") as ei:
        read_ranges(log, anchors=anc, columns=COLS, length_unit="mm")
    assert ei.value.line == 6
    log, anc = walk(tmp_path)
    text = log.read_text().replace(",A4,", ",A9,", 1)
    log.write_text(text)
    with pytest.raises(InputError, match=r"anchor 'A9' is not in the anchors file anchors\.csv") \
            as ei:
        read_ranges(log, anchors=anc, columns=COLS, length_unit="mm")
    assert ei.value.line == 5
    with pytest.raises(InputError, match="window_s must be a positive"):
        read_ranges(log, anchors=anc, columns=COLS, window_s=0)


def test_cli_locate(tmp_path, capsys):
    log, anc = walk(tmp_path)
    out = tmp_path / "positions.csv"
    assert run_cli(["locate", str(log), "--anchors", str(anc), "-o", str(out), "--column",
                    "t_s=t", "--column", "id=tag", "--column", "range_m=range_mm",
                    "--length-unit", "mm", "--window-s", "0.05", "--tag-z-m", "1.0"]) == 0
    df = pd.read_csv(out)
    assert list(df.columns) == ["t_s", "id", "x_m", "y_m", "z_m", "quality"] and len(df) == 100
    np.testing.assert_allclose(df["y_m"], 5.0, atol=0.01)  # it moves 3 cm during a fix
    assert "100 positions from 400 ranges" in capsys.readouterr().out


@pytest.mark.parametrize("seed", [1, 3])
def test_the_default_solver_does_not_move_the_answer(tmp_path, seed):
    """Simulated range logs with known truth (per-anchor biases of sd 0.2 m): without
    outliers the default solver (least squares after rejecting outlying ranges) is within
    5 % of plain least squares in mean error; with 2 % NLOS ranges (+1-3 m) it is better.
    The solver, its threshold and the rejected ranges are in results.json and the notes,
    and a difference of more than 10 % from least squares is said."""
    import warnings

    import rtls_eval
    from rtls_eval.output.results_json import campaign_document
    from rtls_eval.simulate import range_log_campaign

    means = {}
    for nlos in (0.0, 0.02):
        for loss in (None, "none"):
            m = range_log_campaign(tmp_path / f"{nlos}-{loss}", nlos_fraction=nlos,
                                   huber_m=loss, seed=seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = rtls_eval.evaluate(m, models=False)
            means[nlos, loss] = res["tag0"].stats.mean
            solver = campaign_document(res)["sources"]["tag"]["details"]["solver"]
            assert solver["rule"] == ("reject" if loss is None else "none")
            assert any(n.startswith("solver: ") for n in res.sources["tag"].notes)
            if loss is None and nlos:
                assert solver["rejected_ranges"] > 0
                assert any("differs by" in n for n in res["tag0"].notes)
    assert abs(means[0.0, None] / means[0.0, "none"] - 1) < 0.05
    assert means[0.02, None] < means[0.02, "none"]


def test_a_bad_solver_option_names_the_file(tmp_path):
    from rtls_eval.exceptions import InputError
    from rtls_eval.io.ranges import read_ranges
    from rtls_eval.simulate import range_log_campaign

    range_log_campaign(tmp_path, seconds=5.0)
    with pytest.raises(InputError, match="reject") as info:
        read_ranges(tmp_path / "ranges.csv", anchors=tmp_path / "anchors.csv",
                    columns={"t_s": "t", "id": "tag", "anchor": "anchor", "range_m": "range"},
                    window_s=0.001, huber_m="auto")
    assert info.value.path is not None and info.value.field == "huber_m"
