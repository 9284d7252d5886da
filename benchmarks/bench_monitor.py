"""Alert latency of ``rtls-eval monitor`` under load, on loopback.

200 UWB tags at 50 Hz (10,000 Pozyx messages/s, fed through the stock ``mosquitto_pub -l``
at QoS 0, as a position stream is published)
and 3 cameras at 25 fps seeing 20 people (15 carry a tag; 5 do not, and their track ids
are renewed every 2 s, so that new hazards keep arising), each camera through its own
``mosquitto_pub -l``. Every payload carries its
publish time as ``timestamp``; the latency of an alert is its arrival at a subscriber
minus the timestamp of the CV frame that raised it. Printed: p50 / p99 latency, the
monitor's CPU use, and the same figures of a reference run without the 185 extra tags
(15 tags only), measured in the same process. Target: p99 < 100 ms under load.
Needs mosquitto and mosquitto-clients; bounded by --seconds (default 30) + 20 s.

    .venv/bin/python benchmarks/bench_monitor.py [--seconds 30] [--results results.json]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import orjson


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def people(t: float, n: int = 20) -> np.ndarray:
    """(n, 2) positions [m]: walkers on circles of 3 m at about 1 m/s."""
    k = np.arange(n)
    ang = t / 3.0 + k
    cx, cy = 4.0 + 8.0 * (k % 5), 4.0 + 8.0 * (k // 5)
    return np.column_stack([cx + 3.0 * np.cos(ang), cy + 3.0 * np.sin(ang)])


#: Seconds of each run before anything is measured (the publishers connect, the monitor
#: first sees the tags: the tagged people's first frames raise start-up hazards).
WARM_UP_S = 2.0


def run(port: int, results: Path, seconds: float, n_tags: int,
        view: Callable[[str], Any] | None = None) -> dict[str, float]:
    """One run; with ``view``, the monitor serves its live floor view and ``view(url)``
    opens it, returning an object whose ``mark()`` starts the measurement (after the
    warm-up) and ``read()`` gives the page's figures at the end."""
    import paho.mqtt.client as mqtt

    from rtls_eval.live.mqtt import BrokerConfig, make_client

    view_port = free_port() if view is not None else None
    mon = subprocess.Popen([sys.executable, "-m", "rtls_eval", "monitor", "--broker",
                            f"127.0.0.1:{port}", "--margins", str(results), "--quiet",
                            "--alerts-topic", "bench/alerts", "--duration",
                            str(seconds + 30),
                            *(["--serve", f"127.0.0.1:{view_port}"] if view_port else [])],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    lat: list[float] = []
    t_measure = [float("inf")]
    status: list[dict] = []

    def on_msg(c: mqtt.Client, u: object, m: mqtt.MQTTMessage) -> None:
        d = orjson.loads(m.payload)
        if m.topic.endswith("/status"):
            status.append(d)
        elif d["type"] == "hazard" and not d["update"]:
            if d["t_detection"] >= t_measure[0]:
                lat.append(time.time() - d["t_detection"])

    sub = make_client(BrokerConfig.parse(f"127.0.0.1:{port}"))
    sub.on_message = on_msg
    sub.on_connect = lambda c, u, f, rc, p=None: c.subscribe([("bench/alerts", 1),
                                                              ("bench/alerts/status", 1)])
    sub.connect("127.0.0.1", port)
    sub.loop_start()
    while not status:
        time.sleep(0.05)
    read_view = view(f"http://127.0.0.1:{view_port}/") if view is not None else None
    pub = subprocess.Popen(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(port), "-q", "0",
                            "-t", "tags", "-l"], stdin=subprocess.PIPE)
    assert pub.stdin is not None
    # the cameras publish through the stock client too (one per camera topic): a frame's
    # time stamp is when it is written to the publisher, not when a Python network thread
    # of this process gets round to sending it
    cams = [subprocess.Popen(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(port), "-q", "1",
                              "-t", f"cv/cam{cam + 1}/detections", "-l"],
                             stdin=subprocess.PIPE) for cam in range(3)]
    stop = threading.Event()
    rng = np.random.default_rng(1)
    far = rng.uniform(0, 40, (n_tags, 2))  # tags nobody in view carries

    def feed_uwb() -> None:
        t0 = time.monotonic()
        sent = 0
        rate = n_tags * 50
        while not stop.is_set():
            due = int((time.monotonic() - t0) * rate)
            if due > sent:
                now = time.time()
                pos = people(now)
                lines = []
                for k in range(sent, due):
                    tag = k % n_tags
                    x, y = pos[tag] if tag < 15 else far[tag]
                    upd = {"tagId": str(27000 + tag), "success": True, "timestamp": now,
                           "data": {"coordinates": {"x": int(x * 1000), "y": int(y * 1000),
                                                    "z": 1200}}}
                    lines.append(orjson.dumps([upd]) + b"\n")
                pub.stdin.write(b"".join(lines))
                pub.stdin.flush()
                sent = due
            time.sleep(0.005)

    def feed_cv() -> None:
        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            due = t0 + k * 0.04
            time.sleep(max(0.0, due - time.monotonic()))
            now = time.time()
            pos = people(now)
            epoch = int(now // 2)  # untagged people get new track ids every 2 s
            for cam in range(3):
                mine = [p for p in range(20) if p % 3 == cam]
                dets = [{"id": f"{p}" if p < 15 else f"{p}-{epoch}",
                         "x": float(pos[p][0] + rng.normal(0, 0.08)),
                         "y": float(pos[p][1] + rng.normal(0, 0.08)), "confidence": 0.9}
                        for p in mine]
                pipe = cams[cam].stdin
                assert pipe is not None
                pipe.write(orjson.dumps({"timestamp": time.time(), "camera": f"cam{cam + 1}",
                                         "detections": dets}) + b"\n")
                pipe.flush()
            k += 1

    threads = [threading.Thread(target=feed_uwb), threading.Thread(target=feed_cv)]
    for th in threads:
        th.start()
    time.sleep(WARM_UP_S)
    t_measure[0] = time.time()
    if read_view is not None:
        read_view.mark()
    cpu0, w0 = cpu_seconds(mon.pid), time.monotonic()
    time.sleep(seconds)
    stop.set()
    for th in threads:
        th.join()
    cpu = (cpu_seconds(mon.pid) - cpu0) / (time.monotonic() - w0)
    page = read_view.read() if read_view is not None else {}
    pub.stdin.close()
    pub.wait(30)
    time.sleep(1.5)
    mon.send_signal(signal.SIGINT)
    mon.wait(30)
    for cam_pub in cams:
        assert cam_pub.stdin is not None
        cam_pub.stdin.close()
        cam_pub.wait(30)
    sub.disconnect()
    sub.loop_stop()
    a = np.array(lat)
    last = status[-1]
    return {"alerts": float(a.size), "p50_ms": float(np.median(a) * 1e3) if a.size else np.nan,
            "p99_ms": float(np.quantile(a, 0.99) * 1e3) if a.size else np.nan,
            "cpu": cpu, "uwb": float(last["uwb_messages"]), "cv": float(last["cv_messages"]),
            **page}


def own_cost(results: Path, n: int = 20_000) -> float:
    """The monitor's own work per Pozyx message [µs]: its message callback on ``n``
    one-update messages of 200 tags, in this process, without a broker or paho's reading."""
    from types import SimpleNamespace

    from rtls_eval.live.monitor import Monitor, SafetyEngine
    from rtls_eval.live.mqtt import BrokerConfig
    from rtls_eval.output.results_json import read_margins

    mon = Monitor(BrokerConfig.parse("127.0.0.1:1"), SafetyEngine(read_margins(results)))
    client = SimpleNamespace(publish=lambda *a, **k: None)
    msgs = [SimpleNamespace(topic="tags", payload=orjson.dumps([{
        "tagId": str(27000 + k % 200), "success": True, "timestamp": 1.7e9 + k / 1e4,
        "data": {"coordinates": {"x": 1000 + k % 7, "y": 2000, "z": 1200}}}]))
        for k in range(n)]
    t0 = time.perf_counter()
    for m in msgs:
        mon._on_message(client, None, m)  # the callback paho calls
    return (time.perf_counter() - t0) / n * 1e6


def arguments() -> argparse.Namespace:
    """``--seconds`` of each loaded run and ``--results`` with the margins."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--results", type=Path, default=None,
                    help="results.json with the margins (default: fit the sample)")
    return ap.parse_args()


@contextlib.contextmanager
def broker_and_margins(results: Path | None) -> Iterator[tuple[int, Path]]:
    """A mosquitto on a free loopback port and the margins' results.json (``results``, or
    the sample fitted here) for the runs, stopped afterwards."""
    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if not Path(binary).is_file() or not shutil.which("mosquitto_pub"):
        sys.exit("needs mosquitto and mosquitto-clients")
    with tempfile.TemporaryDirectory() as d:
        if results is None:
            subprocess.run([sys.executable, "-m", "rtls_eval", "fit", "--out", d, "--quiet",
                            "--bootstrap", "0", "--no-compare", "--no-figures"], check=True,
                           stdout=subprocess.DEVNULL)
            results = Path(d) / "results.json"
        port = free_port()
        conf = Path(d) / "mosquitto.conf"
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n"
                        "max_queued_messages 0\nmax_inflight_messages 100\n")
        broker = subprocess.Popen([binary, "-c", str(conf)], stderr=subprocess.DEVNULL)
        time.sleep(0.5)
        try:
            yield port, results
        finally:
            broker.terminate()
            broker.wait(10)


def main() -> None:
    args = arguments()
    with broker_and_margins(args.results) as (port, results):
        ref, load = (run(port, results, min(10.0, args.seconds), 15),
                     run(port, results, args.seconds, 200))
        own = own_cost(results)
    print(f"the monitor's own work per UWB message (no broker, no paho): {own:.1f} µs")
    for name, r in (("reference: 15 tags + 3 cameras", ref),
                    ("load: 200 tags at 50 Hz + 3 cameras", load)):
        print(f"{name:38s} alerts {r['alerts']:5.0f}  latency p50 {r['p50_ms']:6.1f} ms  "
              f"p99 {r['p99_ms']:6.1f} ms  monitor CPU {r['cpu']:5.1%} of a core  "
              f"({r['uwb']:,.0f} UWB, {r['cv']:,.0f} CV messages)")
    print(f"load / reference: p50 {load['p50_ms'] / ref['p50_ms']:.2f}x, "
          f"p99 {load['p99_ms'] / ref['p99_ms']:.2f}x, CPU {load['cpu'] / ref['cpu']:.1f}x; "
          f"target p99 < 100 ms: {'met' if load['p99_ms'] < 100 else 'MISSED'}")


if __name__ == "__main__":
    main()
