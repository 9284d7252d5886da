"""Run-time safety classification (paper section IV-D): batch classify and the engine."""

from __future__ import annotations

import itertools

import numpy as np
import orjson
import pandas as pd
import pytest

from conftest import SAMPLE, run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.io.cv import decode_frame as cv_frame
from rtls_eval.io.pozyx import decode_positions as pozyx_positions
from rtls_eval.live.monitor import SafetyEngine
from rtls_eval.output.results_json import read_margins
from rtls_eval.safety import (
    HAZARD,
    NOMINAL,
    TAG_ONLY,
    MonitorSettings,
    classify,
    margins_from_document,
    match,
    safety_margins,
)

#: Closed-form margins: nominal = UWB percentile, hazard = nominal + max delta.
M = safety_margins({99.9: 0.8, 90.0: 0.4, 50.0: 0.2}, {99.9: 1.0, 90.0: 0.5, 50.0: 0.25},
                   0.5, 1.0)


def walk(t: np.ndarray, x0: float, y0: float, vx: float) -> tuple[np.ndarray, np.ndarray]:
    return x0 + vx * (t - t[0]), np.full(t.size, y0)


def scene() -> tuple[pd.DataFrame, pd.DataFrame]:
    """A: tagged walker; B: untagged walker; C: a tag nobody carries; D: untagged, still."""
    rng = np.random.default_rng(3)
    tu = np.round(np.arange(0, 4, 0.02), 3)
    tc = np.round(np.arange(0, 4, 0.04), 3)
    xa, ya = walk(tu, 1.0, 1.0, 1.0)
    uwb = pd.concat([
        pd.DataFrame({"t_s": tu, "id": "A", "x_m": xa, "y_m": ya}),
        pd.DataFrame({"t_s": tu, "id": "C", "x_m": 20.0, "y_m": 20.0}),
    ])
    xa, ya = walk(tc, 1.0, 1.0, 1.0)
    xb, yb = walk(tc, 1.0, 8.0, 1.2)
    cv = pd.concat([
        pd.DataFrame({"t_s": tc, "id": "17", "x_m": xa + rng.normal(0, 0.05, tc.size),
                      "y_m": ya + rng.normal(0, 0.05, tc.size)}),
        pd.DataFrame({"t_s": tc, "id": "23", "x_m": xb, "y_m": yb}),
        pd.DataFrame({"t_s": tc, "id": "31", "x_m": 5.0, "y_m": 15.0}),
    ]).assign(camera="cam1")
    return uwb, cv


def test_classify_labels_and_radii_follow_table6():
    uwb, cv = scene()
    out = classify(uwb, cv, margins=M, slot_s=0.2)
    late = out[out["t_s"] >= 1.5]  # speeds are estimated once a second of track exists
    by = {p: g for p, g in late.groupby("person")}
    a, b, d, c = by["cam1/17"], by["cam1/23"], by["cam1/31"], by["C"]
    assert set(a["label"]) == {NOMINAL} and set(a["tag"]) == {"A"}
    assert set(a["state"]) == {"mobile"} and np.allclose(a["radius_m"], 1.0)
    assert set(b["label"]) == {HAZARD} and set(b["state"]) == {"mobile"}
    assert np.allclose(b["radius_m"], 1.0 + 1.0)  # mobile hazard = nominal + max delta
    assert set(d["label"]) == {HAZARD} and set(d["state"]) == {"static"}
    assert np.allclose(d["radius_m"], 0.8 + 0.5)
    assert set(c["label"]) == {TAG_ONLY}
    assert "no UWB tag within 1.00 m (mobile threshold)" in b["reason"].iloc[0]
    # the level picks the Table 6 row
    o90 = classify(uwb, cv, margins=M, slot_s=0.5, settings=MonitorSettings(level=90.0))
    assert np.allclose(o90[(o90["person"] == "cam1/23") & (o90["t_s"] >= 1.5)]["radius_m"],
                       0.5 + 1.0)


def test_gate_depends_on_the_scenario():
    # a CV person 0.8 m from the only tag: beyond the static gate (0.5), within the mobile (1.0)
    t = np.round(np.arange(0, 2, 0.04), 3)
    for vx, label in ((0.0, HAZARD), (1.0, NOMINAL)):
        x, y = walk(t, 0.0, 0.0, vx)
        uwb = pd.DataFrame({"t_s": t, "id": "T", "x_m": x + 0.8, "y_m": y})
        cv = pd.DataFrame({"t_s": t, "id": "1", "x_m": x, "y_m": y})
        out = classify(uwb, cv, margins=M, slot_s=0.4)
        last = out[(out["t_s"] >= 1.2) & (out["person"] == "cv/1")]
        assert set(last["label"]) == {label}


def test_match_is_the_optimal_assignment():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n, m = rng.integers(1, 5), rng.integers(1, 5)
        cv, tags = rng.uniform(0, 3, (n, 2)), rng.uniform(0, 3, (m, 2))
        gates = rng.uniform(0.5, 2.0, n)
        idx, nearest = match(cv, tags, gates)
        d = np.hypot(*(cv[:, None, :] - tags[None, :, :]).transpose(2, 0, 1))
        np.testing.assert_allclose(nearest, d.min(axis=1))
        assert all(d[i, j] <= gates[i] for i, j in enumerate(idx) if j >= 0)
        assert len(set(idx[idx >= 0])) == int((idx >= 0).sum())

        # brute force: most matches, then least total distance
        opts = [p for p in itertools.product(range(-1, m), repeat=n)
                if len({j for j in p if j >= 0}) == sum(j >= 0 for j in p)]
        best = min(_score(p, d, gates) for p in opts)
        got = _score(tuple(int(j) for j in idx), d, gates)
        assert got[0] == best[0] and got[1] == pytest.approx(best[1])


def _score(assign: tuple[int, ...], d: np.ndarray, gates: np.ndarray) -> tuple[int, float]:
    pairs = [(i, j) for i, j in enumerate(assign) if j >= 0 and d[i, j] <= gates[i]]
    return -len(pairs), sum(d[i, j] for i, j in pairs)


def feed(engine: SafetyEngine, uwb: pd.DataFrame, cv: pd.DataFrame) -> list[dict]:
    ev = [(t, 0, r) for t, r in zip(uwb["t_s"], uwb.itertuples(), strict=True)]
    ev += [(t, 1, g) for t, g in cv.groupby("t_s")]
    alerts = []
    for t, kind, item in sorted(ev, key=lambda e: (e[0], e[1])):
        if kind == 0:
            engine.on_uwb(item.id, t, item.x_m, item.y_m)
        else:
            for cam, g in item.groupby("camera"):
                alerts += engine.on_cv_frame(str(cam), float(t), list(
                    zip(g["id"], g["x_m"], g["y_m"], strict=True)))
            alerts += engine.expire()
    return alerts


def test_engine_raises_once_confirms_and_clears():
    uwb, cv = scene()
    eng = SafetyEngine(M, confirm_frames=3, repeat_s=0)
    alerts = feed(eng, uwb, cv)
    hz = [a for a in alerts if a["type"] == "hazard" and not a["update"]]
    assert sorted(a["person"] for a in hz) == ["cam1/23", "cam1/31"]  # never the tagged one
    # the walker's radius grows once its speed says mobile: one update, nothing more
    up = [a for a in alerts if a["update"]]
    assert [(a["person"], a["state"], a["radius_m"]) for a in up] == [("cam1/23", "mobile",
                                                                       pytest.approx(2.0))]
    first = {a["person"]: a for a in hz}
    assert first["cam1/23"]["t_detection"] == pytest.approx(0.08)  # the third frame
    assert first["cam1/31"]["radius_m"] == pytest.approx(0.8 + 0.5)
    assert first["cam1/31"]["state"] == "static"
    # the untagged walker gets a tag from t = 2 s: cleared after 3 matched frames
    uwb2 = pd.concat([uwb, pd.DataFrame({"t_s": np.round(np.arange(2, 4, 0.02), 3), "id": "B"})
                      .assign(x_m=lambda d: 1.0 + 1.2 * d["t_s"], y_m=8.0)])
    alerts = feed(SafetyEngine(M, repeat_s=0), uwb2, cv)
    cl = [a for a in alerts if a["type"] == "cleared" and a["person"] == "cam1/23"]
    assert len(cl) == 1 and cl[0]["t_detection"] == pytest.approx(2.08)
    # a track that disappears is cleared after lost_s
    alerts = feed(SafetyEngine(M, repeat_s=0, lost_s=0.5), uwb,
                  pd.concat([cv[cv["id"] != "31"], cv[(cv["id"] == "31") & (cv["t_s"] < 1)]]))
    lost = [a for a in alerts if a["type"] == "cleared" and a["person"] == "cam1/31"]
    assert len(lost) == 1 and "not seen" in lost[0]["reason"]


def test_engine_links_one_person_seen_by_two_cameras():
    _, cv = scene()
    b = cv[cv["id"] == "23"]
    two = pd.concat([b, b.assign(camera="cam2", id="c2-9", x_m=b["x_m"] + 0.1)])
    alerts = feed(SafetyEngine(M, repeat_s=0), pd.DataFrame(columns=["t_s", "id", "x_m",
                                                                    "y_m"]), two)
    assert [(a["type"], a["person"]) for a in alerts if not a["update"]] == [
        ("hazard", "cam1/23")]
    assert {a["person"] for a in alerts} == {"cam1/23"}  # cam2's track is linked to it


def test_message_parsers():
    pos = pozyx_positions(orjson.dumps([{"tagId": "1", "success": True, "timestamp": 2.0,
                                         "data": {"coordinates": {"x": 1500, "y": 20}}},
                                        {"tagId": "2", "success": False, "timestamp": 2.0}]))
    assert pos == [("1", 2.0, 1.5, 0.02)]
    assert pozyx_positions(b"\xff") == []
    fr = cv_frame(b'{"timestamp": 3.0, "detections": [{"id": 5, "x": 1, "y": 2}]}',
                  "cv/cam7/detections")
    assert fr == ("cam7", 3.0, [("5", 1.0, 2.0)])
    assert cv_frame(b'{"timestamp": 3.0}', "cv/c/detections") is None


def test_margins_come_from_a_fitted_results_json(tmp_path):
    out = tmp_path / "r"
    assert run_cli(["fit", str(SAMPLE / "campaign.toml"), "--out", str(out), "--quiet",
                    "--bootstrap", "0", "--no-compare", "--no-figures"]) == 0
    doc = orjson.loads((out / "results.json").read_bytes())
    m = read_margins(out / "results.json")
    sm = doc["safety_margins"]
    assert m.thresholds == sm["thresholds_m"]
    assert m.hazard["mobile"][99.9] == sm["hazard"]["mobile"]["99.9"]
    assert m.hazard["static"][50.0] == pytest.approx(m.nominal["static"][50.0]
                                                     + m.thresholds["static"])
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(InputError, match="no safety_margins"):
        read_margins(tmp_path / "bad.json")
    with pytest.raises(InputError, match="not found"):
        read_margins(tmp_path / "nope.json")


def test_batch_and_streaming_classifiers_decide_alike():
    """One recorded stream through both: every CV person in every frame gets the same
    hazard/nominal decision and the same scenario from classify and from SafetyEngine."""
    rng = np.random.default_rng(11)
    frame = 0.25  # exact in binary: frame times and classify's slot ends coincide
    tc = np.arange(1, 41) * frame
    tu = np.round(np.arange(0, 10.5, 0.02), 6)
    people = {  # id: (x0, y0, vx, tagged): tagged walker, untagged walker, still ones
        "1": (1.0, 1.0, 1.0, True), "2": (1.0, 8.0, 1.2, False),
        "3": (5.0, 15.0, 0.0, False), "4": (12.0, 3.0, 0.0, True),
        "5": (3.0, 12.0, 0.15, True)}  # a slow walker: static by speed
    uwb, cv = [], []
    for pid, (x0, y0, vx, tagged) in people.items():
        if tagged:
            uwb.append(pd.DataFrame({"t_s": tu, "id": f"tag{pid}", "x_m": x0 + vx * tu
                                     + rng.normal(0, 0.05, tu.size), "y_m": y0}))
        cv.append(pd.DataFrame({"t_s": tc, "id": pid, "x_m": x0 + vx * tc, "y_m": y0
                                + rng.normal(0, 0.05, tc.size)}))
    stop = np.minimum(tc, 5.0)  # walks at 1 m/s, stands from t = 5 s: the window decides when
    cv.append(pd.DataFrame({"t_s": tc, "id": "6", "x_m": 14.0 + stop, "y_m": 9.0}))
    uwb_df = pd.concat(uwb, ignore_index=True)
    cv_df = pd.concat(cv, ignore_index=True).assign(camera="cam1")
    batch = classify(uwb_df, cv_df, margins=M, slot_s=frame)
    batch = batch[batch["label"] != TAG_ONLY]
    frames = set(np.round(tc, 6))  # classify's slots after the last frame hold stale frames
    want = {(round(r.t_s, 6), r.person): (r.label == HAZARD, r.state)
            for r in batch.itertuples() if round(r.t_s, 6) in frames}

    eng = SafetyEngine(M, confirm_frames=1, repeat_s=0)
    got = {}
    u = uwb_df.sort_values("t_s", kind="stable").to_numpy()
    k = 0
    for t in tc:
        while k < len(u) and u[k][0] <= t:
            eng.on_uwb(str(u[k][1]), float(u[k][0]), float(u[k][2]), float(u[k][3]))
            k += 1
        f = cv_df[cv_df["t_s"] == t]
        eng.on_cv_frame("cam1", float(t), list(zip(f["id"], f["x_m"], f["y_m"], strict=True)))
        for pid in f["id"]:
            tr = eng.tracks[f"cam1/{pid}"]
            got[(round(float(t), 6), f"cam1/{pid}")] = (tr.hazard, tr.state)
    assert got.keys() == want.keys() and len(got) == 6 * tc.size
    assert got == want
    # the stream exercises every decision: hazards and matches, both scenarios
    assert {v for v in got.values()} >= {(True, "mobile"), (True, "static"),
                                          (False, "mobile"), (False, "static")}


@pytest.mark.parametrize("mutate, msg", [
    (lambda sm: sm["hazard"]["static"].update({"99.9": -1.0}), "non-negative"),
    (lambda sm: sm.update(unit="cm"), "unit 'cm'"),
    (lambda sm: sm["hazard"].pop("mobile"), "missing the mobile radii"),
    (lambda sm: sm["thresholds_m"].update(static="far"), "'far' is not a number"),
    (lambda sm: sm.pop("thresholds_m"), "missing thresholds_m"),
])
def test_margins_are_checked_before_a_monitor_trusts_them(tmp_path, mutate, msg, capsys):
    sm = M.to_dict()
    mutate(sm)
    with pytest.raises(InputError, match=msg):
        margins_from_document({"safety_margins": sm})
    p = tmp_path / "results.json"
    p.write_bytes(orjson.dumps({"safety_margins": sm}))
    code = run_cli(["monitor", "--margins", str(p), "--broker", "127.0.0.1:9", "-q",
                    "--duration", "1"])
    err = capsys.readouterr().err
    assert code == 1 and msg.split("'")[0] in err and str(p) in err
