"""No broker is never silent: record and monitor exit 1 naming why (no broker needed)."""

from __future__ import annotations

import socket
import threading

import orjson
import pytest

from conftest import run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.io.captures import check_topic_filter, topic_matches


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def silent_port():
    """A TCP port that accepts connections and never speaks MQTT (another service)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(0.2)
    stop = threading.Event()
    conns = []

    def serve():
        while not stop.is_set():
            try:
                conns.append(srv.accept()[0])
            except OSError:
                pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    yield int(srv.getsockname()[1])
    stop.set()
    th.join(2)
    for c in conns:
        c.close()
    srv.close()


@pytest.fixture
def margins(tmp_path):
    from rtls_eval.safety import safety_margins

    m = safety_margins({99.9: 0.8, 90.0: 0.4, 50.0: 0.2}, {99.9: 1.0, 90.0: 0.5, 50.0: 0.25},
                       0.5, 1.0)
    p = tmp_path / "results.json"
    p.write_bytes(orjson.dumps({"safety_margins": m.to_dict()}))
    return p


def _cmd(kind, broker, tmp_path, margins):
    if kind == "record":
        return ["record", "--broker", broker, "-t", "#", "-o", str(tmp_path / "c.jsonl"),
                "--duration", "1.5", "-q"]
    return ["monitor", "--broker", broker, "--margins", str(margins), "--duration", "1.5",
            "-q"]


@pytest.mark.parametrize("kind", ["record", "monitor"])
def test_no_broker_exits_1_with_the_reason(kind, tmp_path, margins, silent_port, capsys):
    cases = {f"127.0.0.1:{_closed_port()}": "refused",
             "nosuchhost.invalid:1883": "cannot resolve host",
             f"127.0.0.1:{silent_port}": "no MQTT broker answered"}
    for broker, why in cases.items():
        assert run_cli(_cmd(kind, broker, tmp_path, margins)) == 1
        err = capsys.readouterr().err
        assert why in err and broker.split(":")[0] in err and "Traceback" not in err


@pytest.mark.parametrize("bad", ["a/#/b", "tags#", "cv/cam+/detections", ""])
def test_invalid_topic_filters_are_bad_input(bad, tmp_path, capsys):
    with pytest.raises(InputError):
        check_topic_filter(bad)
    assert run_cli(["record", "--broker", "127.0.0.1:1", "-t", bad, "-o",
                    str(tmp_path / "c.jsonl"), "--duration", "1", "-q"]) == 1
    assert "topic filter" in capsys.readouterr().err


def test_topic_matching_is_paho_s():
    assert topic_matches("cv/+/detections", "cv/cam1/detections")
    assert topic_matches("tags/#", "tags/27196") and topic_matches("#", "tags")
    assert not topic_matches("#", "$SYS/broker/uptime")  # wildcards skip $-topics
    assert topic_matches("$SYS/#", "$SYS/broker/uptime")


def test_the_fatal_error_is_a_json_line_under_log_format_json(tmp_path):
    """Under ``--log-format json`` the line a log shipper most needs, the error that ends
    the run, is one JSON object like the retries before it (not plain text)."""
    import json
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "rtls_eval", "record", "--broker",
         f"127.0.0.1:{_closed_port()}", "-t", "tags", "-o", str(tmp_path / "c.jsonl"),
         "--duration", "1", "--log-format", "json", "--log-level", "info"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    events = [json.loads(line) for line in lines]  # every line is JSON
    fatal = events[-1]
    assert fatal["level"] == "error" and fatal["event"] == "fatal"
    assert "refused" in fatal["message"] and fatal["message"].startswith("error: ")
