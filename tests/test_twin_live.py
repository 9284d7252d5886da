"""Twins driving the safety monitor: the drill's scores, and ``rtls-eval twin publish``
into a real mosquitto broker watched by ``rtls-eval monitor``."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pandas as pd
import pytest

import rtls_eval
from conftest import SAMPLE, run_cli
from rtls_eval.live.drill import DrillSettings, people, run_drill
from rtls_eval.twin.document import fit_twins
from test_monitor_broker import Alerts, start_monitor, stop


@pytest.fixture(scope="module")
def fitted():
    r = rtls_eval.evaluate(SAMPLE / "campaign.toml", bootstrap=0)
    return r, fit_twins(r)


def _drill(fitted, settings, thresholds=None, seed=2):
    r, tw = fitted
    margins = r.safety if thresholds is None else dataclasses.replace(
        r.safety, thresholds=thresholds)
    return run_drill((tw["UWB (human)"], tw["UWB mobile"]), (tw["CV static"], tw["CV mobile"]),
                     margins, settings, seed=seed)


def test_people_follow_the_scene_settings():
    s = DrillSettings(duration_s=1800, tagged=2, visitors_per_hour=40)
    gt = people(s, np.random.default_rng(1))
    workers = gt[gt["tagged"]]
    assert sorted(workers["id"].unique()) == ["worker-1", "worker-2"]
    assert workers.groupby("id")["t_s"].agg(["min", "max"]).to_numpy() == pytest.approx(
        np.array([[0.0, 1800 - 0.1]] * 2), abs=0.2)
    n_visitors = gt.loc[~gt["tagged"], "id"].nunique()
    assert n_visitors == pytest.approx(20, abs=3 * math.sqrt(20))  # Poisson(40 / h * 0.5 h)
    x0, x1, y0, y1 = s.area_m
    assert gt["x_m"].between(x0, x1).all() and gt["y_m"].between(y0, y1).all()
    # walking speed while walking, standing still otherwise
    w = gt[gt["id"] == "worker-1"]
    v = np.hypot(np.diff(w["x_m"]), np.diff(w["y_m"])) * s.sample_hz
    walking = w["walking"].to_numpy()[:-1] & w["walking"].to_numpy()[1:]
    assert np.median(v[walking]) == pytest.approx(s.speed_m_s, rel=0.2)
    assert np.all(v[~w["walking"].to_numpy()[:-1] & ~w["walking"].to_numpy()[1:]] < 1e-9)


def test_drill_scores_move_with_the_thresholds(fitted):
    # visitors alone, no tag anywhere: every visitor a camera sees is a hazard in 3 frames
    alone = _drill(fitted, DrillSettings(duration_s=600, tagged=0, visitors_per_hour=60),
                   thresholds={"static": 100.0, "mobile": 100.0})
    assert alone.detected >= 5 and alone.missed == 0 and alone.false_hazards == 0
    assert alone.time_to_alert_s == pytest.approx(2 / 25, abs=1e-3)  # the 3rd frame
    # workers alone with gates of 1 mm: every worker becomes a (false) hazard
    tight = _drill(fitted, DrillSettings(duration_s=120, tagged=2, visitors_per_hour=0),
                   thresholds={"static": 1e-3, "mobile": 1e-3})
    assert tight.visitors == 0 and math.isnan(tight.missed_fraction)
    assert tight.false_hazards >= 2
    assert tight.false_hazards == sum(tight.false_by_state.values())
    # and with 100 m gates nothing is false
    loose = _drill(fitted, DrillSettings(duration_s=120, tagged=2, visitors_per_hour=0),
                   thresholds={"static": 100.0, "mobile": 100.0})
    assert loose.false_hazards == 0


def test_drill_at_the_campaign_margins(fitted):
    d = _drill(fitted, DrillSettings(duration_s=600, tagged=3, visitors_per_hour=30))
    r, _ = fitted
    assert d.margins["thresholds_m"] == dict(r.safety.thresholds)
    assert d.messages["uwb_updates"] > 3 * 600 * 50 * 0.9
    assert d.false_hazards_per_hour == pytest.approx(d.false_hazards / (600 / 3600))
    hz = [a for a in d.alerts if a["type"] == "hazard" and not a["update"]]
    assert d.false_hazards == sum(a["track"].startswith("worker") for a in hz)
    assert 0 <= d.missed <= d.detected <= d.visitors
    doc = d.to_dict()
    assert doc["alerts"] == len(d.alerts) and "settings" in doc


def test_publish_drives_the_monitor(broker, results, tmp_path):
    twin = tmp_path / "twin.json"
    assert run_cli(["twin", "fit", str(SAMPLE / "campaign.toml"), "-o", str(twin), "-q"]) == 0
    t = np.arange(0.0, 12.0, 0.1)
    track = pd.concat([
        pd.DataFrame({"t_s": 1.7e9 + t, "x_m": 9.9, "y_m": 5.0 + 1.0 * t, "id": "worker",
                      "tagged": True}),
        pd.DataFrame({"t_s": 1.7e9 + t, "x_m": 6.0, "y_m": 4.0 + 0.8 * t, "id": "visitor",
                      "tagged": False})])
    track.to_csv(tmp_path / "track.csv", index=False)
    al = Alerts(broker)
    mon = start_monitor(broker, results)
    try:
        al.wait_status()
        code = run_cli(["twin", "publish", str(twin), "--track", str(tmp_path / "track.csv"),
                        "--configuration", "UWB mobile", "--configuration", "CV mobile",
                        "--broker", broker.address, "--speed", "max"])
        assert code == 0
        time.sleep(1.5)
        st = al.wait_status(after=time.time())
    finally:
        stop(mon)
        al.close()
    hz = [a for _, a in al.alerts if a["type"] == "hazard" and not a["update"]]
    assert "visitor" in {a["track"] for a in hz}
    # every slot of the tagged worker's 11.9 s at 50 Hz went through (failed updates too)
    assert st["uwb_messages"] == pytest.approx(11.9 * 50 + 1, abs=1)
    # the dropped slots are Pozyx failed updates (success: false), not malformed messages
    assert st["cv_frames"] > 0 and st["malformed"] == 0 and st["failed_updates"] > 0
    assert st["uwb_updates"] + st["failed_updates"] == st["uwb_messages"]
