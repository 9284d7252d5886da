"""record / replay / convert against a real mosquitto broker on a free loopback port.

Every test starts its own broker (tests/broker.py), bounds its own time and stops what it
started.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import orjson
import pytest

from broker import Mosquitto, feed_stock_publisher, need, pozyx_feed_lines
from conftest import SAMPLE
from rtls_eval.exceptions import InputError
from rtls_eval.io.captures import capture_line, write_capture
from rtls_eval.io.pozyx import read_pozyx
from rtls_eval.live.mqtt import BrokerConfig, make_client, replay
from rtls_eval.output.convert import convert_capture

READY = "ready/ping"


@pytest.fixture()
def durable_broker(tmp_path):
    """A broker that saves every change: what survives its SIGKILL is what was sent."""
    b = Mosquitto(tmp_path / "broker", durable=True)
    b.start()
    yield b
    b.stop()


def start_recorder(b: Mosquitto, out: Path, *extra: str, client_id: str = "rec-test"
                   ) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "rtls_eval", "record", "--broker", b.address,
           "-t", "tags", "-t", "tags/+", "-t", "cv/+/detections", "-t", "ready/#",
           "-o", str(out), "--client-id", client_id, "--quiet", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_ready(b: Mosquitto, files: list[Path], timeout: float = 20.0) -> None:
    """Publish on ``ready/ping`` until every capture file has seen it (subscribed)."""
    c = make_client(BrokerConfig.parse(b.address))
    c.connect("127.0.0.1", b.port)
    c.loop_start()
    try:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            c.publish(READY, b'{"ready": true}', qos=1).wait_for_publish(2)
            time.sleep(0.2)
            if all(f.is_file() and READY.encode() in f.read_bytes() for f in files):
                return
        raise AssertionError(f"subscribers not ready within {timeout} s")
    finally:
        c.disconnect()
        c.loop_stop()


def wait_lines(path: Path, n: int, timeout: float) -> int:
    """Wait until ``path`` has at least ``n`` lines; return the count."""
    t_end = time.monotonic() + timeout
    k = 0
    while time.monotonic() < t_end:
        k = path.read_bytes().count(b"\n") if path.is_file() else 0
        if k >= n:
            return k
        time.sleep(0.1)
    return k


def wait_quiet(path: Path, quiet: float, timeout: float) -> None:
    """Wait until ``path`` has not grown for ``quiet`` seconds (a QoS 1 redelivery counts
    as a line, so a line count alone can be reached before the last message arrives)."""
    t_end = time.monotonic() + timeout
    size, since = -1, time.monotonic()
    while time.monotonic() < t_end:
        now = path.stat().st_size if path.is_file() else 0
        if now != size:
            size, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet:
            return
        time.sleep(0.1)


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> tuple[int, str]:
    proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, (out + err).decode(errors="replace")


def pozyx_capture(path: Path, n: int, *, tag: str, t0: float = 1_700_000_000.0,
                  rate_hz: float = 500.0) -> Path:
    """A capture of ``n`` one-update Pozyx messages of ``tag`` at ``rate_hz``."""
    lines = []
    for k in range(n):
        t = round(t0 + k / rate_hz, 4)
        upd = {"version": "1", "tagId": tag, "success": True, "timestamp": t,
               "data": {"coordinates": {"x": k, "y": 2 * k, "z": 1000}}}
        lines.append(capture_line(t, "tags", 1, False, orjson.dumps([upd]))[0])
    return write_capture(path, lines)


def test_record_and_mosquitto_sub_convert_identically(broker, tmp_path):
    sub_bin = need("mosquitto_sub")
    rec_out, sub_out = tmp_path / "rec.jsonl", tmp_path / "sub.txt"
    rec = start_recorder(broker, rec_out)
    with sub_out.open("wb") as fh:
        sub = subprocess.Popen([sub_bin, "-h", "127.0.0.1", "-p", str(broker.port), "-q", "1",
                                "-t", "tags", "-t", "tags/+", "-t", "cv/+/detections",
                                "-t", "ready/#", "-F", "%U %t %p"], stdout=fh)
        try:
            wait_ready(broker, [rec_out, sub_out])
            cfg = BrokerConfig.parse(broker.address)
            uwb, cv = SAMPLE / "uwb_mobile.jsonl.gz", SAMPLE / "cv_mobile.jsonl.gz"
            st = replay(uwb, cfg, speed=20.0)
            # the original timing, 20 times faster
            assert st.messages == 2035 and st.seconds == pytest.approx(st.span_s / 20, rel=0.2)
            st2 = replay(cv, cfg, speed=None)
            # bad payloads travel too: counted on conversion, never fatal
            c = make_client(cfg)
            c.connect("127.0.0.1", broker.port)
            c.loop_start()
            for p in (b"\xff\xfe not utf-8", b"[1, 2", b'{"detections": 5}'):
                c.publish("tags", p, qos=1).wait_for_publish(5)
            c.disconnect()
            c.loop_stop()
            n = 2035 + st2.messages + 3
            k_sub = wait_lines(sub_out, n, 20)
            k_rec = wait_lines(rec_out, n, 20)
            # the readiness pings count as lines too: wait for the last payload itself
            for out in (sub_out, rec_out):
                wait_quiet(out, 0.5, 10)
        finally:
            sub.terminate()
            sub.wait(10)
    code, log = stop(rec)
    assert code == 0, log
    assert "recorded" in log
    assert k_rec >= n and k_sub >= n
    a, ma = convert_capture(rec_out)
    b, mb = convert_capture(sub_out)
    assert [m.format for m in ma] == ["pozyx-mqtt", "cv-mqtt"]
    cols = ["t_s", "system", "id", "x_m", "y_m", "z_m", "camera", "quality"]
    assert a[cols].equals(b[cols])
    # the same except for the readiness pings each subscriber happened to see
    assert ({k: v for k, v in ma[0].skipped.items() if k != "other_topic"}
            == {k: v for k, v in mb[0].skipped.items() if k != "other_topic"})
    sk = ma[0].skipped
    assert (sk["payload_not_utf8"], sk["payload_not_json"], sk["wrong_shape"]) == (1, 1, 1)
    assert sk["other_topic"] >= st2.messages + 1  # CV messages and pings, for this reader
    # ... and equal to the capture that was replayed
    ref, _ = read_pozyx(uwb)
    got = a[a["system"] == "uwb"].reset_index(drop=True)
    np.testing.assert_array_equal(got["t_s"], ref["t_s"])
    np.testing.assert_array_equal(got["x_m"], ref["x_m"])
    # the recorder's receive times are wall clock, not the capture's
    assert abs(float(a["t_rx_s"].iloc[0]) - time.time()) < 300


def _replay_in_thread(path: Path, cfg: BrokerConfig, speed: float, cid: str,
                      errors: list[BaseException]) -> threading.Thread:
    def run() -> None:
        try:
            replay(path, cfg, speed=speed, client_id=cid, ack_timeout=60)
        except BaseException as exc:  # reported by the test
            errors.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_broker_sigkill_during_recording_loses_only_what_the_broker_lost(durable_broker, tmp_path):
    broker = durable_broker
    out = tmp_path / "rec.jsonl"
    rec = start_recorder(broker, out)
    try:
        wait_ready(broker, [out])
        cfg = BrokerConfig.parse(broker.address)
        n = 2500
        caps = [pozyx_capture(tmp_path / f"p{k}.jsonl", n, tag=f"7{k}", rate_hz=400)
                for k in range(2)]
        errors: list[BaseException] = []
        threads = [_replay_in_thread(p, cfg, 1.0, f"pub-{k}", errors)
                   for k, p in enumerate(caps)]
        time.sleep(2.0)
        broker.kill()  # SIGKILL mid-stream: publishers and recorder lose the connection
        time.sleep(1.0)
        broker.start()
        for th in threads:
            th.join(90)
        assert not errors, errors
        wait_lines(out, 2 * n + 1, 30)
        wait_quiet(out, 2.0, 30)  # redeliveries are lines too: wait for the last message
    finally:
        code, log = stop(rec)
    assert code == 0, log
    df, meta = read_pozyx(out)
    # Every published update is there once (QoS 1 redeliveries were removed), except what
    # the broker itself lost: mosquitto acknowledges a message before it saves it (even
    # with autosave_on_changes), so its SIGKILL may take the last message or two each
    # publisher had acknowledged, sent at the kill (2 s in, message 800 of each).
    for k in range(2):
        got = np.round(df.loc[df["id"] == f"7{k}", "x_m"].to_numpy() * 1000).astype(int)
        assert len(np.unique(got)) == len(got), "a duplicate was left in"
        lost = np.setdiff1d(np.arange(n), got)
        assert len(lost) <= 2 and np.all((lost >= 400) & (lost < 1200)), (
            f"publisher {k} lost {lost.tolist()}")
        assert set(got) <= set(range(n))
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())
    assert "reconnects 1" in log or "reconnects 2" in log, log


def test_recorder_sigkill_keeps_every_complete_line(durable_broker, tmp_path):
    broker = durable_broker
    out = tmp_path / "rec.jsonl"
    rec = start_recorder(broker, out)
    cfg = BrokerConfig.parse(broker.address)
    n = 4000
    cap = pozyx_capture(tmp_path / "p.jsonl", n, tag="55", rate_hz=1000)
    errors: list[BaseException] = []
    try:
        wait_ready(broker, [out])
        th = _replay_in_thread(cap, cfg, 1.0, "pub-kill", errors)
        wait_lines(out, 1500, 20)
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
        data = out.read_bytes()
        complete = data.count(b"\n")
        df, meta = read_pozyx(out)
        # every complete line is read; a torn last line would be the only loss
        torn = 0 if data.endswith(b"\n") else 1
        assert meta.details["messages"] == complete
        assert len(df) == complete - 1 - meta.skipped.get("duplicate", 0)  # minus ready
        assert meta.skipped.get("malformed_line", 0) == torn
        # restarted with the same persistent session, it gets what the broker kept
        rec = start_recorder(broker, out)
        th.join(60)
        assert not errors, errors
        wait_lines(out, n + 1, 30)
        wait_quiet(out, 2.0, 30)  # the file holds duplicates: wait for the last message
    finally:
        code, log = stop(rec)
    assert code == 0, log
    df, meta = read_pozyx(out)
    assert len(df) == n, meta.skipped
    np.testing.assert_array_equal(np.sort(df["x_m"].to_numpy() * 1000).round(), np.arange(n))


@pytest.mark.slow
def test_20000_messages_per_second_for_6_s_without_loss(broker, tmp_path):
    """Every message of a 20,000 messages/s feed recorded once (6 s: 120,000 messages,
    beyond what the recorder takes per second here, so the broker's queue is in play; the
    recorder's sustained rate over longer runs is benchmarks/bench_record.py's)."""
    out = tmp_path / "rec.jsonl"
    rec = start_recorder(broker, out, "--fsync-interval", "1")
    rate, seconds = 20_000, 6.0
    n = int(rate * seconds)
    try:
        wait_ready(broker, [out])
        lines = pozyx_feed_lines(n)
        # the stock client, in processes of at most 60,000 messages (its own limit:
        # broker.STOCK_PUBLISHER_MAX); returns once the broker acknowledged every message
        feed_s = feed_stock_publisher(broker.port, lines, rate)
        del lines
        # the broker queues what the recorder has not taken yet (without limit): on a
        # 2-core machine the recorder takes 6,000-20,000 messages/s
        got = wait_lines(out, n + 1, 180)
        wait_quiet(out, 2.0, 30)  # redeliveries are lines too: wait for the last message
    finally:
        code, log = stop(rec)
    assert code == 0, log
    # The feed ran at a rate that is a load test (the broker's acknowledgements pace the
    # stock client; 16,000-20,000 messages/s here, whatever the recorder keeps up with:
    # what it has not taken yet waits in the broker's queue). benchmarks/bench_record.py
    # measures the recorder's own sustained rate.
    assert feed_s < seconds * 2, f"fed at only {n / feed_s:,.0f} messages/s"
    assert got >= n + 1, f"{got - 1} of {n} recorded; the recorder's log: {log[-2000:]}"
    df, meta = read_pozyx(out)
    # every message, each once; QoS 1 redelivers (and the capture keeps twice) only what
    # was in flight when a connection dropped, which the recorder logs
    np.testing.assert_array_equal(np.sort(np.round((df["t_s"].to_numpy() - 1e9) * 1e4)),
                                  np.arange(n))
    if meta.skipped.get("duplicate", 0):  # the counts are running totals
        assert max(map(int, re.findall(r"reconnects (\d+)", log))) > 0, log[-2000:]
    os.remove(out)


def test_credentials_refused_and_never_written(tmp_path):
    passwd = need("mosquitto_passwd")
    b = Mosquitto(tmp_path / "broker")
    pw_file = tmp_path / "broker" / "passwd"
    subprocess.run([passwd, "-b", "-c", str(pw_file), "alice", "s3cret-Pw"], check=True)
    b.conf.write_text(b.conf.read_text().replace("allow_anonymous true",
                                                 f"allow_anonymous false\npassword_file {pw_file}"))
    b.start()
    try:
        out = tmp_path / "rec.jsonl"
        bad = start_recorder(b, out, "--username", "alice", "--password", "wrong-Pw",
                             "--duration", "20")
        try:
            bad.wait(15)
        finally:
            code, log = stop(bad)
        assert code == 1 and "refused" in log and "wrong-Pw" not in log, log
        env = {**os.environ, "RTLS_EVAL_MQTT_PASSWORD": "s3cret-Pw"}
        cmd = [sys.executable, "-m", "rtls_eval", "record", "--broker", b.address, "-t", "#",
               "-o", str(out), "--username", "alice", "--quiet", "--count", "1",
               "--duration", "20"]
        good = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        c = make_client(BrokerConfig.parse(b.address, username="alice", password="s3cret-Pw"))
        c.connect("127.0.0.1", b.port)
        c.loop_start()
        t_end = time.monotonic() + 15
        while good.poll() is None and time.monotonic() < t_end:
            c.publish("x/y", b"{}", qos=1).wait_for_publish(2)
            time.sleep(0.2)
        c.disconnect()
        c.loop_stop()
        code, log = stop(good)
        assert code == 0, log
        text = out.read_bytes() + log.encode()
        assert b"s3cret" not in text and b'"topic":"x/y"' in out.read_bytes()
    finally:
        b.stop()


def test_tls_broker_recorded_with_a_ca_file(tmp_path):
    openssl = need("openssl")
    d = tmp_path / "pki"
    d.mkdir()

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, cwd=d)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=test-ca",
        "-keyout", "ca.key", "-out", "ca.crt")
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout",
        "server.key", "-out", "server.csr")
    (d / "san.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    run("x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
        "-CAcreateserial", "-days", "2", "-extfile", "san.cnf", "-out", "server.crt")
    b = Mosquitto(tmp_path / "broker")
    b.conf.write_text(b.conf.read_text().replace(
        f"listener {b.port} 127.0.0.1\n",
        f"listener {b.port} 127.0.0.1\ncafile {d}/ca.crt\ncertfile {d}/server.crt\n"
        f"keyfile {d}/server.key\n"))
    b.start()
    try:
        out = tmp_path / "rec.jsonl"
        cmd = [sys.executable, "-m", "rtls_eval", "record", "--broker", b.address, "-t", "#",
               "-o", str(out), "--cafile", str(d / "ca.crt"), "--quiet", "--count", "1",
               "--duration", "20"]
        rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        cfg = BrokerConfig.parse(b.address, cafile=str(d / "ca.crt"))
        assert cfg.tls
        c = make_client(cfg)
        c.connect("127.0.0.1", b.port)
        c.loop_start()
        t_end = time.monotonic() + 15
        while rec.poll() is None and time.monotonic() < t_end:
            c.publish("secure/x", b'{"ok": true}', qos=1).wait_for_publish(2)
            time.sleep(0.2)
        c.disconnect()
        c.loop_stop()
        code, log = stop(rec)
        assert code == 0, log
        assert b'"topic":"secure/x"' in out.read_bytes()
        # replayed over TLS too, with the topic prefix
        st = replay(out, cfg, speed=None, topic_prefix="again/")
        assert st.messages >= 1
    finally:
        b.stop()


def _replayed_under_again(broker, cap, expected: int):
    """Replay ``cap`` under the prefix ``again/`` and collect what a subscriber receives
    (until ``expected`` payloads or 10 s)."""
    got: list[bytes] = []
    c = make_client(BrokerConfig.parse(broker.address))
    c.on_message = lambda cl, u, msg: got.append(msg.payload)
    c.connect("127.0.0.1", broker.port)
    c.subscribe("again/#", qos=1)
    c.loop_start()
    try:
        time.sleep(0.5)
        st = replay(cap, BrokerConfig.parse(broker.address), speed=None, topic_prefix="again/")
        t_end = time.monotonic() + 10
        while len(got) < expected and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        c.disconnect()
        c.loop_stop()
    return st, got


def test_replay_publishes_binary_payloads_as_recorded(broker, tmp_path):
    """A base64 line (a payload that is not JSON) is replayed byte for byte, not skipped."""
    blobs = [bytes(range(256)), b"\xff\x00not json", b'{"ok": 1}']
    lines = [capture_line(1_700_000_000.0 + k, "raw/blob", 1, False, b)[0]
             for k, b in enumerate(blobs)]
    cap = write_capture(tmp_path / "bin.jsonl", lines)
    st, got = _replayed_under_again(broker, cap, len(blobs))
    assert st.messages == len(blobs) and not st.skipped
    assert got == blobs


def test_replay_keeps_a_bounded_backlog_and_loses_nothing(broker, tmp_path, monkeypatch):
    """At full speed the replay waits whenever more than max_pending messages are
    unacknowledged (an unbounded burst of several 10^5 once stalled the broker's
    acknowledgements); every message arrives, in order."""
    import rtls_eval.live.mqtt as lm

    n = 20_000
    lines = [capture_line(1_700_000_000.0 + k * 1e-3, "burst", 1, False,
                          orjson.dumps({"k": k}))[0] for k in range(n)]
    cap = write_capture(tmp_path / "burst.jsonl", lines)
    got: list[int] = []
    c = make_client(BrokerConfig.parse(broker.address))
    c.on_message = lambda cl, u, msg: got.append(orjson.loads(msg.payload)["k"])
    c.connect("127.0.0.1", broker.port)
    c.subscribe("burst", qos=1)
    c.loop_start()
    waits: list[int] = []
    real_wait = lm._wait_acks

    def spy(acked, target, *a):
        waits.append(target)
        return real_wait(acked, target, *a)

    monkeypatch.setattr(lm, "_wait_acks", spy)
    try:
        time.sleep(0.5)
        st = replay(cap, BrokerConfig.parse(broker.address), speed=None, max_pending=500)
        t_end = time.monotonic() + 30
        while len(got) < n and time.monotonic() < t_end:
            time.sleep(0.05)
    finally:
        c.disconnect()
        c.loop_stop()
    assert st.messages == n and got == list(range(n))
    # it waited along the way (not only at the end), each time for the backlog to halve
    assert len(waits) > 10 and waits[-1] == n and waits[:-1] == sorted(waits[:-1])
    assert all(w <= n - 250 for w in waits[:-1])


def test_replay_of_a_file_that_is_no_capture_fails(broker, tmp_path):
    from rtls_eval.exceptions import InputError

    csv = tmp_path / "positions.csv"
    csv.write_text("t,x,y\n1,2,3\n")
    with pytest.raises(InputError, match="capture"):
        replay(csv, BrokerConfig.parse(broker.address), speed=None, topic="x")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(InputError, match="empty"):
        replay(empty, BrokerConfig.parse(broker.address), speed=None)


def test_record_over_websockets(tmp_path):
    """ws:// goes through paho's websocket transport to a websockets listener."""
    b = Mosquitto(tmp_path / "broker", websockets=True)
    b.start()
    try:
        out = tmp_path / "ws.jsonl"
        proc = subprocess.Popen(
            [sys.executable, "-m", "rtls_eval", "record", "--broker",
             f"ws://127.0.0.1:{b.ws_port}", "-t", "tags", "-t", "ready/#", "-o", str(out),
             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        wait_ready(b, [out])
        c = make_client(BrokerConfig.parse(b.address))
        c.connect("127.0.0.1", b.port)
        c.loop_start()
        for k in range(20):
            c.publish("tags", orjson.dumps([{"tagId": "1", "timestamp": float(k)}]),
                      qos=1).wait_for_publish(2)
        c.disconnect()
        c.loop_stop()
        assert wait_lines(out, 21, 10) >= 21
        code, text = stop(proc)
        assert code == 0, text
        assert "recorded" in text
    finally:
        b.stop()


def test_broker_urls_are_parsed_with_urlsplit():
    from rtls_eval.exceptions import InputError

    c = BrokerConfig.parse("mqtts://operator@broker.example:8884")
    assert (c.host, c.port, c.username, c.tls) == ("broker.example", 8884, "operator", True)
    assert ("operator@" in c.describe() and c.password is None) or "pw" not in c.describe()
    w = BrokerConfig.parse("wss://broker.example/ws")
    assert (w.transport, w.port, w.ws_path, w.tls) == ("websockets", 443, "/ws", True)
    assert BrokerConfig.parse("[::1]:1884").describe() == "mqtt://[::1]:1884"
    for bad in ("http://h", "h:99999", "mqtt://u:secret@h", "mqtt://:1883"):
        with pytest.raises(InputError):
            BrokerConfig.parse(bad)


def test_record_logs_json_lines_for_operations(broker, tmp_path):
    """Under systemd or in a container (stderr not a terminal): one JSON object a line on
    stderr, connection events and periodic counts, nothing on stdout but the summary."""
    import json as _json
    import os as _os

    out = tmp_path / "c.jsonl"
    env = {**_os.environ, "RTLS_EVAL_LOG_EVERY_S": "0.3"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rtls_eval", "record", "--broker", broker.address, "-t", "tags",
         "-t", "ready/#", "-o", str(out), "--log-format", "json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    wait_ready(broker, [out])
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    so, se = proc.communicate(timeout=20)
    assert proc.returncode == 0, se
    events = [_json.loads(line) for line in se.decode().splitlines() if line.strip()]
    kinds = [e.get("event") for e in events]
    assert "connected" in kinds and "counts" in kinds
    assert all({"time", "level", "logger", "message"} <= set(e) for e in events)
    assert events[kinds.index("connected")]["broker"] == f"mqtt://{broker.address}"
    assert b"recorded" in so


@pytest.mark.parametrize("max_pending", [0, 65_535])
def test_replay_refuses_a_backlog_bound_that_would_reuse_packet_ids(tmp_path, max_pending):
    """More than 65,535 unacknowledged messages (max_pending, and the one published before
    the wait) would reuse a 16-bit packet identifier still waiting (paho files them by it):
    refused before connecting."""
    cap = pozyx_capture(tmp_path / "p.jsonl", 3, tag="1")
    with pytest.raises(InputError, match="max_pending must be 1 to 65,534"):
        replay(cap, BrokerConfig.parse("127.0.0.1:1"), max_pending=max_pending)


def test_replay_counts_topics_it_cannot_publish(broker, tmp_path):
    """Wildcards and a NUL in a capture's topics: each is counted as bad_topic with its line
    and not published; the rest of the capture is (no traceback, no half replay). An empty
    topic is refused too (here the prefix makes one)."""
    from rtls_eval.live.mqtt import unpublishable

    assert "empty" in unpublishable("") and unpublishable("again/") == ""
    good = [capture_line(1_700_000_000.0 + k, "tags/1", 1, False, b'{"k": %d}' % k)[0]
            for k in range(4)]
    bad = [capture_line(1_700_000_010.0, topic, 1, False, b'{"k": 9}')[0]
           for topic in ("tags/#", "tags/+/x", "tags/\x00x")]
    cap = write_capture(tmp_path / "topics.jsonl", [good[0], *bad, *good[1:]])
    st, got = _replayed_under_again(broker, cap, len(good))
    assert st.messages == len(good) and st.skipped == {"bad_topic": 3}
    assert len(got) == len(good)
    with pytest.raises(InputError, match="wildcard"):
        replay(cap, BrokerConfig.parse(broker.address), topic_prefix="a/#/")


def test_replay_says_why_it_cannot_connect(tmp_path, broker):
    """A self-signed TLS listener, plain MQTT to that TLS port and TLS to a plain port:
    replay (and so twin publish) names each cause at once or after its short wait, with the
    TLS verification text, instead of "no connection within 10 s"."""
    from broker import self_signed
    from rtls_eval.live.mqtt import BrokerError

    cap = write_capture(tmp_path / "c.jsonl", [capture_line(1.0, "t", 1, False, b"{}")[0]])
    cert, key = self_signed(tmp_path / "pki", "localhost")
    tls = Mosquitto(tmp_path / "tls", tls=(cert, key))
    tls.start()
    try:
        with pytest.raises(BrokerError) as info:  # a certificate no CA vouches for
            replay(cap, BrokerConfig.parse(f"mqtts://127.0.0.1:{tls.port}"), speed=None)
        assert "certificate is not accepted" in str(info.value)
        assert "self-signed" in str(info.value) or "self signed" in str(info.value)
        with pytest.raises(BrokerError) as info:  # plain MQTT to the TLS port
            replay(cap, BrokerConfig.parse(f"mqtt://127.0.0.1:{tls.port}"), speed=None,
                   connect_timeout=1.0)
        assert "MQTT handshake fails" in str(info.value)
    finally:
        tls.stop()
    with pytest.raises(BrokerError) as info:  # TLS to a plain port
        replay(cap, BrokerConfig.parse(f"mqtts://{broker.address}", cafile=str(cert)),
               speed=None)
    assert "TLS handshake fails" in str(info.value) and "plain MQTT port" in str(info.value)


def test_block_reading_client_hands_paho_every_packet_in_order_and_at_once(broker):
    """The client of every command reads its socket in blocks: through a real mosquitto,
    payloads of every remaining-length encoding (1 to 4 bytes, one longer than a block)
    arrive complete and in order, as paho's own client receives them; a message after a
    burst is handed over as it arrives (not when more bytes wake ``select``); the block
    left by a closed connection is dropped."""
    from paho.mqtt.client import Client

    from rtls_eval.live.mqtt import RECEIVE_CHUNK, BufferedClient

    cfg = BrokerConfig(host="127.0.0.1", port=broker.port)
    sizes = [0, 1, 100, 127, 128, 300, 16_383, 16_384, 70_000, 2 * RECEIVE_CHUNK + 5,
             2_097_151, 2_097_152, *range(1, 3000)]
    payloads = [bytes([k % 251]) * n for k, n in enumerate(sizes)]
    received: dict[str, list[tuple[bytes, float]]] = {"buffered": [], "paho": []}
    clients = {}
    for name in received:
        c = make_client(cfg, f"reader-{name}") if name == "buffered" else Client(
            mqtt_version2(), client_id="reader-paho")
        c.on_message = (lambda got: lambda cl, u, m: got.append((m.payload, time.monotonic()))
                        )(received[name])
        c.connect("127.0.0.1", broker.port)
        c.subscribe("block/#", qos=1)
        c.loop_start()
        clients[name] = c
    assert isinstance(clients["buffered"], BufferedClient)
    pub = Client(mqtt_version2(), client_id="writer")
    pub.connect("127.0.0.1", broker.port)
    pub.loop_start()
    time.sleep(0.3)
    try:
        for p in payloads:
            pub.publish("block/a", p, qos=1)
        deadline = time.monotonic() + 30
        while min(map(len, received.values())) < len(payloads) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the burst is read; then one more message on a quiet socket
        # nothing of the burst waits in a block for bytes that will not come
        assert [len(g) for g in received.values()] == [len(payloads)] * 2
        sent = time.monotonic()
        pub.publish("block/a", b"last", qos=1).wait_for_publish(5)
        deadline = time.monotonic() + 5
        while min(map(len, received.values())) < len(payloads) + 1 and \
                time.monotonic() < deadline:
            time.sleep(0.005)
        for name, got in received.items():
            assert [g[0] for g in got] == [*payloads, b"last"], name
        assert received["buffered"][-1][1] - sent < 0.25
        assert clients["buffered"].buffered() == 0
        clients["buffered"]._block, clients["buffered"]._block_at = b"stale", 0
        clients["buffered"]._sock_close()
        assert clients["buffered"].buffered() == 0
    finally:
        for c in (*clients.values(), pub):
            c.loop_stop()
            c.disconnect()


def mqtt_version2():
    from paho.mqtt.client import CallbackAPIVersion

    return CallbackAPIVersion.VERSION2


def test_a_paho_without_the_hooks_gets_its_own_client(monkeypatch):
    """Another paho whose private read methods are gone: make_client falls back to paho's
    client rather than breaking every command."""
    from paho.mqtt.client import Client

    from rtls_eval.live import mqtt as live_mqtt

    assert isinstance(make_client(BrokerConfig()), live_mqtt.BufferedClient)
    monkeypatch.setattr(live_mqtt, "_BUFFERED_HOOKS", ("_sock_recv", "_no_such_method"))
    c = make_client(BrokerConfig())
    assert type(c) is Client


@pytest.mark.parametrize("chunk", [37, 65536])
def test_block_reading_client_stops_under_a_flood(broker, tmp_path, monkeypatch, chunk):
    """A flood of small messages (mosquitto_pub -l at QoS 0, as fast as it can): the network
    loop still gets to its writes, so the disconnect ends ``loop_forever`` within a second
    while the flood goes on, because it reads no further than the block it has. The
    callback is slower than the flood and holds paho's callback lock, so the disconnect is
    written by the network loop, not by the caller (reading on from the socket, the loop
    never got to it; blocks of 37 bytes cut nearly every packet)."""
    from rtls_eval.live import mqtt as live_mqtt

    monkeypatch.setattr(live_mqtt, "RECEIVE_CHUNK", chunk)
    pub_bin = need("mosquitto_pub")
    lines = tmp_path / "flood.txt"
    lines.write_bytes(b"".join(b"%08d some payload of a pozyx-sized message....\n" % k
                               for k in range(1_000_000)))
    c = make_client(BrokerConfig(host="127.0.0.1", port=broker.port), "flooded")
    got = []

    def slow(cl, u, m):  # slower than the flood: the socket always has more
        until = time.perf_counter() + 1e-4
        while time.perf_counter() < until:
            pass
        got.append(len(m.payload))

    c.on_message = slow
    c.on_connect = lambda cl, u, f, rc, p=None: cl.subscribe("flood", qos=0)
    c.connect("127.0.0.1", broker.port)
    loop = threading.Thread(target=c.loop_forever, daemon=True)
    loop.start()
    time.sleep(0.5)
    with lines.open("rb") as fh:
        pub = subprocess.Popen([pub_bin, "-h", "127.0.0.1", "-p", str(broker.port), "-t",
                                "flood", "-q", "0", "-l"], stdin=fh)
        try:
            deadline = time.monotonic() + 20
            while len(got) < 5_000 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert len(got) >= 5_000
            t = time.monotonic()
            c.disconnect()
            loop.join(timeout=5)
            assert not loop.is_alive() and time.monotonic() - t < 1.0
            assert pub.poll() is None  # the flood was still on
        finally:
            pub.kill()
            pub.wait()
