"""``rtls-eval monitor`` against a real mosquitto broker, driven by replayed captures."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import orjson
import pytest

from broker import Mosquitto
from rtls_eval.io.captures import capture_line, write_capture
from rtls_eval.live.mqtt import BrokerConfig, make_client, replay

ALERTS = "test/alerts"


class Alerts:
    """Collects alerts and status messages with their arrival (wall) times."""

    def __init__(self, b: Mosquitto) -> None:
        self.alerts: list[tuple[float, dict]] = []
        self.status: list[tuple[float, dict]] = []
        self.c = make_client(BrokerConfig.parse(b.address))
        self.c.on_message = self._on
        self.c.on_connect = lambda c, u, f, rc, p=None: c.subscribe([(ALERTS, 1),
                                                                     (ALERTS + "/status", 1)])
        self.c.connect("127.0.0.1", b.port)
        self.c.loop_start()

    def _on(self, c, u, msg) -> None:
        (self.status if msg.topic.endswith("/status") else self.alerts).append(
            (time.time(), orjson.loads(msg.payload)))

    def wait_status(self, n: int = 1, timeout: float = 20.0, after: float = 0.0) -> dict:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            new = [s for t, s in self.status if t > after]
            if len(new) >= n and new[-1]["connected"]:
                return new[-1]
            time.sleep(0.05)
        raise AssertionError(f"no status from the monitor within {timeout} s")

    def close(self) -> None:
        self.c.disconnect()
        self.c.loop_stop()


def start_monitor(b: Mosquitto, results: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "rtls_eval", "monitor", "--broker", b.address, "--margins",
         str(results), "--alerts-topic", ALERTS, "--quiet", "--duration", "120",
         "--status-interval", "0.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def stop(proc: subprocess.Popen[bytes]) -> str:
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    assert proc.returncode == 0, (out + err).decode()
    return (out + err).decode()


def scene_capture(path: Path, *, untagged: bool, seconds: float = 4.0,
                  t0: float = 1_700_000_000.0, leave_s: float = np.inf) -> tuple[Path, float]:
    """Tag 27196 walks with CV track 17 (cam1); with ``untagged``, CV track 23 (cam2)
    walks from 2 s on without a tag (until ``leave_s``, when it leaves the cameras' view).
    Returns the capture and the offset of track 23's first frame from the capture's first
    message [s]."""
    rng = np.random.default_rng(7)
    msgs: list[tuple[float, bytes]] = []
    for k in range(int(seconds * 50)):
        t = round(t0 + k * 0.02, 3)
        x, y = 2.0 + 1.0 * (t - t0), 5.0
        upd = {"version": "1", "tagId": "27196", "success": True, "timestamp": t,
               "data": {"coordinates": {"x": round(x * 1000), "y": round(y * 1000),
                                        "z": 1200}}}
        msgs.append((t + 0.03, capture_line(t + 0.03, "tags", 1, False,
                                            orjson.dumps([upd]))[0]))
    first = np.inf
    for k in range(int(seconds * 25)):
        t = round(t0 + k * 0.04, 3)
        x = 2.0 + 1.0 * (t - t0)
        det = [{"id": "17", "x": round(x + rng.normal(0, 0.08), 4),
                "y": round(5.0 + rng.normal(0, 0.08), 4), "confidence": 0.9}]
        p = {"timestamp": t, "camera": "cam1", "detections": det}
        msgs.append((t + 0.06, capture_line(t + 0.06, "cv/cam1/detections", 1, False,
                                            orjson.dumps(p))[0]))
        if untagged and 2.0 <= t - t0 < leave_s:
            first = min(first, t + 0.06 - (t0 + 0.03))
            q = {"timestamp": t, "camera": "cam2",
                 "detections": [{"id": "23", "x": round(12.0 - 1.1 * (t - t0 - 2), 4),
                                 "y": 9.0, "confidence": 0.8}]}
            msgs.append((t + 0.06, capture_line(t + 0.06, "cv/cam2/detections", 1, False,
                                                orjson.dumps(q))[0]))
    msgs.sort(key=lambda m: m[0])
    return write_capture(path, [m[1] for m in msgs]), float(first)


def play(path: Path, b: Mosquitto) -> float:
    """Replay at the original speed; return the wall time of its first message."""
    started: list[float] = []
    th = threading.Thread(target=lambda: (started.append(time.time()),
                                          replay(path, BrokerConfig.parse(b.address),
                                                 speed=1.0)))
    th.start()
    th.join(60)
    return started[0]


def test_untagged_walker_raises_a_hazard_within_1_s(broker, results, tmp_path):
    cap, first = scene_capture(tmp_path / "scene.jsonl", untagged=True)
    al = Alerts(broker)
    mon = start_monitor(broker, results)
    try:
        al.wait_status()
        t_start = play(cap, broker)
        time.sleep(1.0)
    finally:
        log = stop(mon)
        al.close()
    hz = [(t, a) for t, a in al.alerts if a["type"] == "hazard" and not a["update"]]
    assert [a["person"] for _, a in hz] == ["cam2/23"], al.alerts
    t_alert, a = hz[0]
    # within 1 s of the first CV detection of the untagged person being published
    assert t_alert - (t_start + first) < 1.0
    doc = orjson.loads(results.read_bytes())["safety_margins"]
    assert a["radius_m"] == pytest.approx(doc["hazard"][a["state"]]["99.9"])
    assert a["nearest_tag"] == "27196" and "no UWB tag within" in a["reason"]
    assert "1 alert" in log or "alert(s)" in log


def test_tagged_person_raises_nothing(broker, results, tmp_path):
    cap, _ = scene_capture(tmp_path / "tagged.jsonl", untagged=False)
    al = Alerts(broker)
    mon = start_monitor(broker, results)
    try:
        al.wait_status()
        play(cap, broker)
        time.sleep(1.0)
        st = al.wait_status(after=time.time())
    finally:
        stop(mon)
        al.close()
    assert al.alerts == []
    assert st["cv_frames"] == 100 and st["uwb_updates"] == 200 and st["hazards"] == 0


def test_monitor_survives_a_broker_restart(broker, results, tmp_path):
    cap, first = scene_capture(tmp_path / "scene.jsonl", untagged=True)
    mon = start_monitor(broker, results)
    al = Alerts(broker)
    try:
        al.wait_status()
        broker.kill()
        time.sleep(1.0)
        broker.start()
        t_back = time.time()
        st = al.wait_status(after=t_back, timeout=40)  # reconnected and publishing again
        assert st["reconnects"] >= 1
        t_start = play(cap, broker)
        time.sleep(1.0)
    finally:
        stop(mon)
        al.close()
    hz = [(t, a) for t, a in al.alerts if a["type"] == "hazard" and not a["update"]]
    assert [a["person"] for _, a in hz] == ["cam2/23"]
    assert hz[0][0] - (t_start + first) < 1.0
