"""Digital twin: fit and simulation cost, and an hour's safety drill through
``rtls-eval monitor``.

1. ``fit``: the twins of every configuration of the bundled sample, against evaluating
   the campaign (``rtls_eval.evaluate``, no intervals) in the same run.
2. ``simulate``: one hour of a 50 Hz tag on a walk (180,000 update slots) by the UWB mobile
   twin, against ``ErrorModel.perturb`` (iid errors) of as many positions.
3. ``drill``: three tagged workers and untagged visitors (20 per hour) for an hour of
   simulated time through the monitor's ``SafetyEngine`` in process: false hazards per
   hour and missed-hazard fraction at the campaign's Table 6 margins, wall time and
   simulated-time / wall-time ratio.
4. ``broker``: a drill (``--broker-hours``, an hour) in process, and its
   messages replayed through a mosquitto broker (``rtls-eval twin publish`` does the same)
   at full speed into a real ``rtls-eval monitor`` process (needs mosquitto): the ratio of
   the monitor's false hazards to the in-process run's, and the message rate.

    .venv/bin/python benchmarks/bench_twin.py [--hours 1.0] [--broker-hours 1.0] [--no-broker]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

import rtls_eval
from rtls_eval.data import sample_manifest
from rtls_eval.io.captures import write_capture
from rtls_eval.live.drill import DrillSettings, drill_scene, run_drill, score_drill
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.twin.document import fit_twins
from rtls_eval.twin.scene import capture_lines

sys.path.insert(0, str(Path(__file__).parent))
from _timing import best_of

ALERTS = "bench/alerts"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def through_broker(scene, results: Path, folder: Path) -> tuple[list[dict], float, dict]:
    """Replay the scene's messages through mosquitto into ``rtls-eval monitor``; returns
    the alerts, the wall time of the replay until the last alert, and the last status."""
    import paho.mqtt.client as mqtt

    from rtls_eval.live.mqtt import BrokerConfig, replay

    port = free_port()
    conf = folder / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n"
                    "max_queued_messages 0\nmax_inflight_messages 100\n"
                    + ("user root\n" if os.geteuid() == 0 else ""))
    broker = subprocess.Popen([shutil.which("mosquitto") or "mosquitto", "-c", str(conf)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.5)
    alerts: list[dict] = []
    status: list[dict] = []
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.on_message = lambda cl, u, m: (status if m.topic.endswith("/status") else alerts).append(
        orjson.loads(m.payload))
    c.on_connect = lambda cl, u, f, rc, p=None: cl.subscribe([(ALERTS, 1),
                                                              (ALERTS + "/status", 1)])
    c.connect("127.0.0.1", port)
    c.loop_start()
    mon = subprocess.Popen([sys.executable, "-m", "rtls_eval", "monitor", "--broker",
                            f"127.0.0.1:{port}", "--margins", str(results), "--alerts-topic",
                            ALERTS, "--quiet", "--status-interval", "0.5"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 30
        while not status and time.monotonic() < t_end:
            time.sleep(0.05)
        cap = folder / "drill.jsonl"
        write_capture(cap, capture_lines([*scene.uwb, *scene.cv]))
        n_lines = sum(1 for _ in cap.open("rb"))
        t0 = time.perf_counter()
        replay(cap, BrokerConfig.parse(f"127.0.0.1:{port}"), speed=None, ack_timeout=120)
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end:  # until the monitor has taken every message
            time.sleep(0.2)
            st = status[-1]
            if st["uwb_messages"] + st["cv_messages"] >= n_lines:
                break
        else:
            raise RuntimeError(f"the monitor took {st['uwb_messages'] + st['cv_messages']} "
                               f"of {n_lines} messages within 120 s")
        wall = time.perf_counter() - t0
        time.sleep(1.0)
    finally:
        mon.send_signal(signal.SIGINT)
        mon.communicate(timeout=30)
        c.loop_stop()
        c.disconnect()
        broker.terminate()
        broker.wait(10)
    return alerts, wall, status[-1]


def main() -> None:
    sys.stdout.reconfigure(line_buffering=True)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--broker-hours", type=float, default=1.0,
                    help="simulated time of the run through the broker [h]")
    ap.add_argument("--no-broker", action="store_true")
    a = ap.parse_args()

    t = time.perf_counter()
    result = rtls_eval.evaluate(sample_manifest(), bootstrap=0)
    t_eval = time.perf_counter() - t
    t_fit = best_of(lambda: fit_twins(result), 3)
    twins = fit_twins(result)
    print(f"fit: twins of {len(twins.twins)} configurations in {t_fit:.2f} s; evaluating "
          f"the campaign {t_eval:.2f} s -> ratio {t_fit / t_eval:.2f}")

    tw = twins["UWB mobile"]
    n = int(3600 * tw.rate_hz)
    tt = np.arange(n) / tw.rate_hz
    y = 4.0 + (tt % 32.0) * 0.5
    xy = np.column_stack([np.full(n, 9.9), np.minimum(y, 36.0 - y)])
    rng = np.random.default_rng(1)
    t_sim = best_of(lambda: tw.simulate(tt, xy, rng), 3)
    em = ErrorModel.gamma(tw.marginal.params["shape"], tw.marginal.params["scale_m"])
    t_iid = best_of(lambda: em.perturb(xy, rng), 3)
    print(f"simulate: one hour at {tw.rate_hz:.0f} Hz ({n:,} slots) in {t_sim:.2f} s "
          f"({n / t_sim / 1e3:.0f} k slots/s, {3600 / t_sim:.0f}x real time); iid perturb "
          f"{t_iid:.3f} s -> ratio {t_sim / t_iid:.0f}")

    s = DrillSettings(duration_s=a.hours * 3600.0)
    uwb = (twins["UWB (human)"], twins["UWB mobile"])
    cv = (twins["CV static"], twins["CV mobile"])
    t = time.perf_counter()
    d = run_drill(uwb, cv, result.safety, s, seed=1)
    t_drill = time.perf_counter() - t
    print(f"drill in process: {s.duration_s / 3600:g} h simulated in {t_drill:.1f} s "
          f"({s.duration_s / t_drill:.0f}x real time); {d.messages['uwb_updates']:,} UWB "
          f"updates, {d.messages['cv_frames']:,} CV frames")
    thr = result.safety.thresholds
    print(f"  at the Table 6 thresholds (static {thr['static']:.2f} m, mobile "
          f"{thr['mobile']:.2f} m): false hazards {d.false_hazards_per_hour:.0f} per hour "
          f"(static {d.false_by_state['static']}, mobile {d.false_by_state['mobile']}); "
          f"missed {d.missed} of {d.detected} visitors seen ({d.missed_fraction:.1%}); "
          f"median time to alert {d.time_to_alert_s:.2f} s")
    if a.no_broker or shutil.which("mosquitto") is None:
        print("broker run skipped (--no-broker or no mosquitto)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        from rtls_eval.cli import main as cli

        try:
            cli(["fit", str(sample_manifest()), "--out", str(folder / "fit"), "--quiet",
                 "--bootstrap", "0", "--no-compare", "--no-figures"])
        except SystemExit:
            pass
        sb = DrillSettings(duration_s=a.broker_hours * 3600.0)
        ref = run_drill(uwb, cv, result.safety, sb, seed=2)
        scene = drill_scene(uwb, cv, sb, seed=2)
        alerts, wall, st = through_broker(scene, folder / "fit" / "results.json", folder)
    m = score_drill(scene, alerts, sb, result.safety, 99.9,
                    {"uwb_updates": st["uwb_updates"], "cv_frames": st["cv_frames"]})
    print(f"drill of {sb.duration_s / 3600:g} h in process (the reference): false hazards "
          f"{ref.false_hazards} (static {ref.false_by_state['static']}, mobile "
          f"{ref.false_by_state['mobile']}); missed {ref.missed} of {ref.detected}")
    print(f"the same drill through mosquitto into rtls-eval monitor: {st['uwb_messages']:,} "
          f"UWB and "
          f"{st['cv_messages']:,} CV messages in {wall:.1f} s ({s.duration_s / wall:.0f}x "
          f"real time); malformed {st['malformed']}, failed updates {st['failed_updates']:,}")
    print(f"  false hazards {m.false_hazards_per_hour:.0f} per hour (static "
          f"{m.false_by_state['static']}, mobile {m.false_by_state['mobile']}); missed "
          f"{m.missed} of {m.detected} ({m.missed_fraction:.1%}); ratio of false hazards "
          f"monitor / in process {m.false_hazards / max(ref.false_hazards, 1):.3f}")


if __name__ == "__main__":
    main()
