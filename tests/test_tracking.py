"""Tracking metrics (issue 43): CLEAR-MOT, identity and HOTA against py-motmetrics on
simulated sequences (identity swaps, restarted tracks, fragmentation, false positives,
crowds), against an in-test transcription of TrackEval's HOTA loop, and against answers
worked out by hand on small sequences."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import motmetrics as mm
import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

import rtls_eval
from conftest import run_cli
from rtls_eval.engine.evaluate import evaluate
from rtls_eval.exceptions import InputError
from rtls_eval.io.motchallenge import read_motchallenge_table
from rtls_eval.tracking import HOTA_ALPHAS, TrackingMetrics, tracking_metrics

DATA = Path(__file__).parent / "data"


def scene(seed: int, frames: int = 200, people: int = 6, crowd: float = 1.0
          ) -> tuple[np.ndarray, np.ndarray]:
    """Rows (frame, id, x, y) of a truth and of a tracker's detections: misses, noise,
    restarted tracks, identity swaps and clutter."""
    rng = np.random.default_rng(seed)
    gt, det = [], []
    pos = rng.uniform(0, 10, (people, 2))
    vel = rng.normal(0, 0.05, (people, 2))
    track = np.arange(people) + 100
    new = 200
    for f in range(frames):
        pos += vel
        for p in range(people):
            if rng.random() < 0.9:
                gt.append((f, p, *(pos[p] * crowd)))
                if rng.random() < 0.85:
                    if rng.random() < 0.01:
                        track[p] = new
                        new += 1
                    det.append((f, track[p], *(pos[p] * crowd + rng.normal(0, 0.15, 2))))
        if rng.random() < 0.02:
            a, b = rng.choice(people, 2, replace=False)
            track[[a, b]] = track[[b, a]]
        for _ in range(rng.poisson(0.3)):
            det.append((f, new, *(rng.uniform(0, 10, 2) * crowd)))
            new += 1
    return np.array(gt), np.array(det)


def py_motmetrics(gt: np.ndarray, det: np.ndarray, gate: float) -> pd.Series:
    acc = mm.MOTAccumulator(auto_id=False)
    for f in np.union1d(gt[:, 0], det[:, 0]):
        g, d = gt[gt[:, 0] == f], det[det[:, 0] == f]
        dist = np.hypot(g[:, None, 2] - d[None, :, 2], g[:, None, 3] - d[None, :, 3])
        dist[dist > gate] = np.nan
        acc.update(g[:, 1].astype(int), d[:, 1].astype(int), dist, frameid=int(f))
    return mm.metrics.create().compute(acc, metrics=[
        "mota", "motp", "num_switches", "num_fragmentations", "mostly_tracked",
        "partially_tracked", "mostly_lost", "idf1", "idp", "idr", "num_false_positives",
        "num_misses", "num_detections"], name="s").iloc[0]


def ours(gt: np.ndarray, det: np.ndarray, gate: float) -> TrackingMetrics:
    return tracking_metrics(gt[:, 0], gt[:, 1], gt[:, 2:], det[:, 0], det[:, 1], det[:, 2:],
                            gate)


@pytest.mark.parametrize(("seed", "crowd", "gate"), [(0, 1.0, 0.5), (1, 1.0, 1.0),
                                                     (2, 0.15, 0.5), (3, 0.1, 0.3)])
def test_clear_mot_and_identity_equal_py_motmetrics(seed, crowd, gate):
    gt, det = scene(seed, people=6 if crowd == 1.0 else 12, crowd=crowd)
    ref = py_motmetrics(gt, det, gate)
    m = ours(gt, det, gate)
    assert m.mota == pytest.approx(ref["mota"], abs=1e-12)
    assert m.motp_m == pytest.approx(ref["motp"], rel=1e-12)
    assert (m.id_switches, m.fragmentations, m.fp, m.fn, m.tp) == (
        ref["num_switches"], ref["num_fragmentations"], ref["num_false_positives"],
        ref["num_misses"], ref["num_detections"])
    assert (m.mostly_tracked, m.partially_tracked, m.mostly_lost) == (
        ref["mostly_tracked"], ref["partially_tracked"], ref["mostly_lost"])
    for k in ("idf1", "idp", "idr"):
        assert getattr(m, k) == pytest.approx(ref[k], abs=1e-12)
    assert m.id_switches > 0 and m.fragmentations > 0  # the sequences exercise them


def trackeval_hota(gt: np.ndarray, det: np.ndarray, gate: float) -> dict[str, float]:
    """TrackEval's HOTA (``trackeval/metrics/hota.py``), transcribed as a per-frame loop,
    with the similarity max(0, 1 - d / gate)."""
    gi = {v: i for i, v in enumerate(np.unique(gt[:, 1]))}
    ti = {v: i for i, v in enumerate(np.unique(det[:, 1]))}
    frames = np.union1d(gt[:, 0], det[:, 0])
    data = []
    for f in frames:
        g, d = gt[gt[:, 0] == f], det[det[:, 0] == f]
        dist = np.hypot(g[:, None, 2] - d[None, :, 2], g[:, None, 3] - d[None, :, 3])
        data.append((np.array([gi[v] for v in g[:, 1]], int),
                     np.array([ti[v] for v in d[:, 1]], int), np.clip(1 - dist / gate, 0, None)))
    pot = np.zeros((len(gi), len(ti)))
    gc, tc = np.zeros((len(gi), 1)), np.zeros((1, len(ti)))
    for g, t, sim in data:
        denom = sim.sum(0)[None, :] + sim.sum(1)[:, None] - sim
        iou = np.zeros_like(sim)
        ok = denom > np.finfo(float).eps
        iou[ok] = sim[ok] / denom[ok]
        pot[g[:, None], t[None, :]] += iou
        gc[g] += 1
        tc[0, t] += 1
    glob = pot / (gc + tc - pot)
    n_a = len(HOTA_ALPHAS)
    tp, fn, fp, loca = (np.zeros(n_a) for _ in range(4))
    mcs = [np.zeros_like(pot) for _ in range(n_a)]
    for g, t, sim in data:
        if len(g) == 0:
            fp += len(t)
            continue
        if len(t) == 0:
            fn += len(g)
            continue
        r, c = linear_sum_assignment(-(glob[g[:, None], t[None, :]] * sim))
        for a, alpha in enumerate(HOTA_ALPHAS):
            m = sim[r, c] >= alpha - np.finfo(float).eps
            tp[a] += m.sum()
            fn[a] += len(g) - m.sum()
            fp[a] += len(t) - m.sum()
            loca[a] += sim[r[m], c[m]].sum()
            mcs[a][g[r[m]], t[c[m]]] += 1
    assa = np.array([np.sum(mc * mc / np.maximum(1, gc + tc - mc)) for mc in mcs])
    assa = assa / np.maximum(1, tp)
    loca = np.maximum(1e-10, loca) / np.maximum(1e-10, tp)
    deta = tp / np.maximum(1, tp + fn + fp)
    return {"hota": float(np.sqrt(deta * assa).mean()), "deta": float(deta.mean()),
            "assa": float(assa.mean()), "loca": float(loca.mean())}


@pytest.mark.parametrize(("seed", "crowd"), [(0, 1.0), (5, 0.12)])
def test_hota_equals_trackevals_algorithm(seed, crowd):
    gt, det = scene(seed, frames=120, people=8, crowd=crowd)
    ref = trackeval_hota(gt, det, 0.5)
    m = ours(gt, det, 0.5)
    for k, v in ref.items():
        assert getattr(m, k) == pytest.approx(v, abs=1e-12), k


def rows(*items: tuple[int, int, float, float]) -> np.ndarray:
    return np.array(items, dtype=float)


def test_hand_built_sequences_with_known_answers():
    # a perfect track 0.5 m off at gate 1 m: S = 0.5 at every match
    gt = rows(*[(f, 1, f * 0.1, 0.0) for f in range(10)])
    det = rows(*[(f, 7, f * 0.1, 0.5) for f in range(10)])
    m = ours(gt, det, 1.0)
    held = float(np.mean(HOTA_ALPHAS <= 0.5 + 1e-12))  # 10 of the 19 alphas
    assert held == 10 / 19
    assert m.hota == pytest.approx(held) and m.deta == pytest.approx(held)
    assert m.assa == pytest.approx(held) and m.mota == 1.0 and m.idf1 == 1.0
    assert m.loca == pytest.approx((10 * 0.5 + 9 * 1.0) / 19)  # TrackEval: 1 without matches
    # one person, tracked by 7 for 5 frames then by 8 for 5: an identity swap
    det = rows(*[(f, 7 if f < 5 else 8, f * 0.1, 0.0) for f in range(10)])
    m = ours(gt, det, 1.0)
    assert m.id_switches == 1 and m.mota == pytest.approx(1 - 1 / 10)
    assert m.idf1 == pytest.approx(2 * 5 / (10 + 10))
    assert m.assa == pytest.approx(0.5) and m.deta == pytest.approx(1.0)
    assert m.hota == pytest.approx(np.sqrt(0.5))  # S = 1 at every alpha
    # a track that fragments: frames 3 and 4 missed, one track throughout
    det = rows(*[(f, 7, f * 0.1, 0.0) for f in range(10) if f not in (3, 4)])
    m = ours(gt, det, 1.0)
    assert (m.fragmentations, m.id_switches, m.mostly_tracked) == (1, 0, 1)
    assert m.mota == pytest.approx(0.8)
    # plus a frame of only false positives
    det = np.r_[det, rows((20, 9, 5.0, 5.0), (20, 10, 6.0, 6.0))]
    m = ours(gt, det, 1.0)
    assert m.fp == 2 and m.mota == pytest.approx(1 - (2 + 2) / 10)
    assert m.deta == pytest.approx(8 / (8 + 2 + 2))


def test_pooling_follows_each_familys_rule():
    a, b = scene(7, frames=80), scene(8, frames=60)
    ma, mb = ours(*a, 0.5), ours(*b, 0.5)
    p = ma + mb
    tp_a, tp_b = np.array(ma._hota_tp), np.array(mb._hota_tp)
    assa = (np.array(ma._assa) + np.array(mb._assa)) / np.maximum(1, tp_a + tp_b)
    deta = (tp_a + tp_b) / np.maximum(1, tp_a + tp_b + np.array(ma._hota_fn)
                                      + np.array(mb._hota_fn) + np.array(ma._hota_fp)
                                      + np.array(mb._hota_fp))
    assert p.hota == pytest.approx(float(np.sqrt(deta * assa).mean()))
    # TrackEval weights each sequence's AssA by its TP
    per_a = np.array(ma._assa) / np.maximum(1, tp_a)
    per_b = np.array(mb._assa) / np.maximum(1, tp_b)
    w = (per_a * tp_a + per_b * tp_b) / np.maximum(1, tp_a + tp_b)
    np.testing.assert_allclose(w, assa)
    assert p.idf1 == pytest.approx(2 * (ma.idtp + mb.idtp) / (ma.n_gt + mb.n_gt + ma.n_det
                                                                 + mb.n_det))
    assert p.mota == pytest.approx(1 - (ma.fn + mb.fn + ma.fp + mb.fp + ma.id_switches
                                        + mb.id_switches) / (ma.n_gt + mb.n_gt))
    assert p.mostly_tracked == ma.mostly_tracked + mb.mostly_tracked


def write_sequence(path: Path, gt: np.ndarray, det: np.ndarray, name: str) -> tuple[str, str]:
    pd.DataFrame({"t_s": gt[:, 0] * 0.1, "id": gt[:, 1].astype(int), "x_m": gt[:, 2],
                  "y_m": gt[:, 3]}).to_csv(path / f"{name}_gt.csv", index=False)
    pd.DataFrame({"t_s": det[:, 0] * 0.1, "id": det[:, 1].astype(int), "x_m": det[:, 2],
                  "y_m": det[:, 3]}).to_csv(path / f"{name}_det.csv", index=False)
    return f"{name}_gt.csv", f"{name}_det.csv"


def test_a_campaign_with_gate_lists_and_a_pooled_row(tmp_path, capsys):
    seqs = {"s1": scene(11, frames=100), "s2": scene(12, frames=80)}
    text = ""
    for name, (gt, det) in seqs.items():
        g, d = write_sequence(tmp_path, gt, det, name)
        text += (f'[sources.{name}]\nsystem = "cv"\nformat = "csv"\npath = "{d}"\n'
                 'columns = { t_s = "t_s", id = "id", x_m = "x_m", y_m = "y_m" }\n')
        text += (f'[[detection]]\nname = "{name}"\nsource = "{name}"\n'
                 'gate_m = [0.5, 0.25, 1.0]\npool = "OVERALL"\nmin_error_m = 0.001\n'
                 f'truth = {{ path = "{g}", columns = {{ t_s = "t_s", id = "id", '
                 'x_m = "x_m", y_m = "y_m" } }\n')
    (tmp_path / "campaign.toml").write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = evaluate(tmp_path / "campaign.toml", models=False)
    for name, (gt, det) in seqs.items():
        c = r[name].detection
        assert c is not None and c.tracking is not None
        ref = py_motmetrics(gt, det, 0.5)
        assert c.tracking.mota == pytest.approx(ref["mota"]) and c.id_switches == ref[
            "num_switches"]
        assert r[name].n == c.tp  # the first gate drives the errors
        assert [g.gate_m for g in c.other_gates] == [0.25, 1.0]
        for g in c.other_gates:
            assert g.tracking is not None
            assert g.tracking.mota == pytest.approx(py_motmetrics(gt, det, g.gate_m)["mota"])
    names, pooled = r.detection_pools["OVERALL"]
    assert names == ("s1", "s2")
    a, b = r["s1"].detection, r["s2"].detection
    assert pooled.tp == a.tp + b.tp and pooled.moda == pytest.approx(
        1 - (a.fn + b.fn + a.fp + b.fp) / (a.n_gt + b.n_gt))
    assert pooled.tracking.hota == pytest.approx((a.tracking + b.tracking).hota)
    assert run_cli(["fit", str(tmp_path / "campaign.toml"), "--no-models", "--no-figures",
                    "--json", "-o", str(tmp_path / "out")]) == 0
    doc = json.loads(capsys.readouterr().out)
    import jsonschema

    jsonschema.validate(doc, json.loads((Path(rtls_eval.__file__).parent / "data" / "schemas"
                                         / "results.schema.json").read_text()))
    det_block = doc["configurations"][0]["detection"]
    assert [g["gate_m"] for g in det_block["gates"]] == [0.5, 0.25, 1.0]
    assert doc["detection_pools"]["OVERALL"]["tracking"]["hota"] == pytest.approx(
        pooled.tracking.hota)
    assert run_cli(["fit", str(tmp_path / "campaign.toml"), "--no-models", "--no-figures",
                    "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "OVERALL (pooled: s1, s2)" in out and "MOTA" in out and "at each gate" in out
    # the report prints them too, from the folder as written
    from rtls_eval.output.report import build_report_from_dir

    page = build_report_from_dir(tmp_path / "out")
    assert "<h2>Detection and tracking</h2>" in page and "OVERALL (pooled: s1, s2)" in page
    assert f"<td>{pooled.tracking.hota:.3f}</td>" in page and "s1 at each gate" in page


def test_motchallenge_excerpts_and_the_detect_command(tmp_path, capsys):
    gt = read_motchallenge_table(DATA / "motchallenge_3d_gt_excerpt.txt")
    assert gt["x_m"].tolist()[:2] == [2.0, 6.0] and set(gt["id"]) == {1, 2}
    assert run_cli(["detect", str(DATA / "motchallenge_3d_gt_excerpt.txt"),
                    str(DATA / "motchallenge_3d_det_excerpt.txt"), "--format",
                    "motchallenge", "--time-unit", "0.04", "--gate-m", "0.5", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)["configurations"][0]["detection"]
    # by hand: 8 matches, the far detection a false positive, both people switch once
    assert (d["tp"], d["fp"], d["fn"], d["id_switches"]) == (8, 1, 0, 2)
    t = d["tracking"]
    assert t["mota"] == pytest.approx(1 - 3 / 8) and t["idf1"] == pytest.approx(8 / 17)
    assert (t["mostly_tracked"], t["fragmentations"]) == (2, 0)
    assert run_cli(["detect", str(DATA / "motchallenge_3d_gt_excerpt.txt"),
                    str(DATA / "motchallenge_3d_det_excerpt.txt"), "-f", "motchallenge",
                    "--time-unit", "0.04"]) == 0
    assert "IDF1" in capsys.readouterr().out
    flat = tmp_path / "2d.txt"
    flat.write_text("1,1,10,20,30,40,1,-1,-1,-1\n")
    with pytest.raises(InputError, match="no world coordinates"):
        read_motchallenge_table(flat)


def test_without_track_ids_the_tracking_metrics_say_why():
    gt, det = scene(9, frames=50)
    truth = pd.DataFrame({"t_s": gt[:, 0] * 0.1, "id": gt[:, 1].astype(int).astype(str),
                          "x_m": gt[:, 2], "y_m": gt[:, 3]})
    dets = pd.DataFrame({"t_s": det[:, 0] * 0.1, "x_m": det[:, 2], "y_m": det[:, 3]})
    _, c = rtls_eval.evaluate_detections(dets, truth, 0.5)
    assert c.tracking is None and c.id_switches is None
    assert dict(c.not_computable)["mota"] == "the detections carry no track ids"
    r = rtls_eval.detect(truth, dets.assign(id=det[:, 1].astype(int)), gate_m=[0.5, 1.0])
    assert r["detection"].detection.tracking is not None
