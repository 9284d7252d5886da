"""LGV simulation and the paper's experiment: the direction of every comparative claim."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from conftest import run_cli
from rtls_eval.lgv import locate
from rtls_eval.lgv.evaluate import crb_map, default_positions, evaluate_rounds
from rtls_eval.lgv.simulate import nlos_probability, simulate_rounds


@pytest.fixture(scope="module")
def ev():
    return evaluate_rounds(simulate_rounds(default_positions(), 100, rng=0))


def test_positions_grid():
    p = default_positions()
    assert len(p) == 66 and (p[:, 0] < 0).all()
    for named in ([-3, 8], [-1, -3], [-3, 7], [-2, -2]):
        assert any(np.allclose(q, named) for q in p)


def test_simulated_nlos_follows_the_vehicle():
    pr = nlos_probability(np.array([[-3.0, 8.0], [-1.0, -3.0], [3.0, 8.0], [0.0, 6.0]]))
    assert pr[0, 2] > 0 and pr[0, 0] == 0 and pr[0, 1] == 0  # AN2 shadowed at [-3, 8]
    assert pr[1, 0] > 0  # AN0 shadowed behind the vehicle ([-1, -3], paper Fig. 7b)
    assert pr[2, 1] > 0 and pr[2, 2] == 0  # mirror image on the right
    assert pr[3, 0] == 0  # in front: AN0 in LOS
    df = simulate_rounds(np.array([[-3.0, 8.0]]), 2000, rng=1)
    err2 = (df["r2_m"] - np.hypot(-3.5, 8.0))[df["nlos2"]].abs()
    assert err2.median() > 0.3  # wrong by about a metre in NLOS (paper Fig. 6)
    assert df.loc[df["nlos2"], "vpeak2"].median() < 5000 < df.loc[~df["nlos2"], "vpeak2"].median()
    assert df["r1_m"].isna().mean() < 0.1


def test_improved_algorithm_beats_distance_based_as_the_paper_reports(ev):
    c = ev.counts
    d, v = c["distance"], c["vpeak"]
    assert v["below_20cm"] > d["below_20cm"]
    assert v["below_40cm"] > d["below_40cm"]
    assert v["above_1m"] < d["above_1m"]
    cmp_ = c["vpeak_vs_distance"]
    assert cmp_["better"] > cmp_["worse"]
    assert cmp_["better"] + cmp_["worse"] + cmp_["similar"] == 66
    for pt in ([-3, 8], [-1, -3]):
        row = ev.at(*pt)
        assert row["d_avg_vpeak_m"] < row["d_avg_distance_m"]
        assert row["d_max_vpeak_m"] < row["d_max_distance_m"]


def test_far_off_estimates_at_minus3_8_are_removed():
    df = simulate_rounds(np.array([[-3.0, 8.0]]), 1000, rng=4)
    r = df[["r0_m", "r1_m", "r2_m"]].to_numpy()
    vp = df[["vpeak0", "vpeak1", "vpeak2"]].to_numpy()
    u = np.array([-3.0, 8.0])
    d_dist = np.linalg.norm(locate(r).xy - u, axis=1)
    d_vp = np.linalg.norm(locate(r, vpeak=vp).xy - u, axis=1)
    far = 3.0
    n_far_dist, n_far_vp = np.nansum(d_dist > far), np.nansum(d_vp > far)
    assert n_far_dist >= 20  # AN2 in NLOS throws estimates metres away (paper Fig. 5a)
    assert n_far_vp <= n_far_dist / 5  # the vPeak check discards most of them
    assert np.nanmean(d_vp) < 0.5 * np.nanmean(d_dist)


def test_evaluation_tables(ev):
    p = ev.positions
    assert len(p) == 66
    assert set(p.columns) >= {"x_m", "y_m", "d_avg_distance_m", "d_avg_vpeak_m", "d_avg_nlls_m",
                              "availability_vpeak", "class_distance"}
    e = ev.errors
    row = ev.at(-3, 8)
    sub = e[e["position"] == row["position"]]["d_distance_m"]
    assert row["d_avg_distance_m"] == pytest.approx(sub.mean())  # Eq. 3 over estimable rounds
    assert row["availability_distance"] == pytest.approx(sub.notna().mean())
    assert p["availability_distance"].mean() > 0.9
    # Robust least squares is at least as good as Listing 1 on most positions.
    assert (p["d_avg_nlls_m"] <= p["d_avg_distance_m"] + 0.05).mean() > 0.8


def test_crb_map_closed_form():
    z = crb_map(np.array([0.0, -30.0]), np.array([1.0]), sigma_m=0.1)
    assert np.isfinite(z[0, 0]) and z[0, 1] > 10 * z[0, 0]  # far away: poor geometry
    # Symmetric target at equal distance from three orthogonal-ish anchors: >= sigma.
    assert (z >= 0.1 / np.sqrt(3) * np.sqrt(2) - 1e-12).all()


def test_cli_lgv(tmp_path, capsys):
    run = run_cli
    assert run(["lgv", "simulate", "--out", str(tmp_path / "r.csv"), "--rounds", "20"]) == 0
    assert "wrote 1320 rounds at 66 positions" in capsys.readouterr().out
    assert run(["lgv", "evaluate", str(tmp_path / "r.csv"), "--out", str(tmp_path / "ev"),
                "--no-figures", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    counts = json.loads((tmp_path / "ev" / "counts.json").read_text())
    assert counts == printed and counts["positions"] == 66
    assert run(["lgv", "locate", str(tmp_path / "r.csv"), "--out", str(tmp_path / "e.csv")]) == 0
    est = pd.read_csv(tmp_path / "e.csv")
    assert {"x_m", "y_m", "branch", "case"} <= set(est.columns) and len(est) == 66 * 20


def test_figures(ev, tmp_path):
    from rtls_eval.output.lgv_figures import save_all

    names = save_all(ev, tmp_path)
    assert "fig4_map.png" in names and "crb_map.png" in names
    for n in names:
        assert (tmp_path / n).stat().st_size > 10_000
