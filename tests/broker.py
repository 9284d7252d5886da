"""A real mosquitto broker for the tests: its own config, a free loopback port, persistence.

Without the ``mosquitto`` binary the tests that need it skip with the reason, except under
``CI=true`` where a missing broker is a failure (``.ci/run`` installs it).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import orjson
import pytest


def self_signed(folder: Path, name: str = "localhost") -> tuple[Path, Path]:
    """A self-signed certificate and its key for ``name`` (openssl), for a TLS listener."""
    binary = need("openssl")
    folder.mkdir(parents=True, exist_ok=True)
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run([binary, "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                    "-subj", f"/CN={name}", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True, timeout=60)
    return cert, key


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def need(binary: str) -> str:
    """Path of ``binary``; skip (or, in CI, fail) when it is missing."""
    path = shutil.which(binary) or (f"/usr/sbin/{binary}" if Path(f"/usr/sbin/{binary}")
                                    .is_file() else None)
    if path is None:
        msg = f"{binary} is not installed (apt-get install -y mosquitto mosquitto-clients)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


class Mosquitto:
    """One broker process on 127.0.0.1:``port`` with persistence in ``folder``.

    With ``durable``, ``autosave_on_changes`` and an interval of 1 save the in-memory
    database after every change (subscription, queued message), so that a SIGKILL loses
    (almost) nothing: the fault tests kill it (mosquitto acknowledges a message before it
    saves it, so the kill may still take the last message or two acknowledged). It costs
    throughput, so the load test runs without it (the database is then saved every 60 s and
    on shutdown).
    """

    def __init__(self, folder: Path, *, port: int | None = None,
                 durable: bool = False, websockets: bool = False,
                 tls: tuple[Path, Path] | None = None) -> None:
        self.binary = need("mosquitto")
        self.folder = folder
        self.port = port or free_port()
        self.ws_port = free_port() if websockets else None
        self.proc: subprocess.Popen[bytes] | None = None
        folder.mkdir(parents=True, exist_ok=True)
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
            + (f"certfile {tls[0]}\nkeyfile {tls[1]}\n" if tls is not None else "")
            + (f"listener {self.ws_port} 127.0.0.1\nprotocol websockets\n" if websockets
               else "")
            + "allow_anonymous true\n"
            "persistence true\n"
            f"persistence_location {folder}/\n"
            + ("autosave_interval 1\nautosave_on_changes true\n" if durable
               else "autosave_interval 60\n")
            + "max_queued_messages 0\n"
            "max_inflight_messages 100\n"
            f"log_dest file {folder}/mosquitto.log\n"
            # as root, mosquitto would switch to its own user, which cannot enter the
            # tests' private temporary folders
            + ("user root\n" if os.geteuid() == 0 else ""))

    @property
    def address(self) -> str:
        """``127.0.0.1:PORT``."""
        return f"127.0.0.1:{self.port}"

    def start(self, timeout: float = 10.0) -> None:
        """Start the broker and wait until it accepts connections."""
        self.proc = subprocess.Popen([self.binary, "-c", str(self.conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                log = (self.folder / "mosquitto.log")
                raise RuntimeError(f"mosquitto exited with {self.proc.returncode}: "
                                   f"{log.read_text()[-2000:] if log.is_file() else ''}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError(f"mosquitto did not listen on {self.port} within {timeout} s")

    def kill(self) -> None:
        """SIGKILL: no clean shutdown, no final save."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
            self.proc = None

    def stop(self) -> None:
        """SIGTERM and wait (the broker saves its database)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.proc = None


#: Most messages one stock ``mosquitto_pub -l`` process is given. Its packet identifiers are
#: 16-bit, and at the end of its input it waits only for the acknowledgement of the last
#: message's identifier: with more than 65,535 messages unacknowledged at that moment, an
#: earlier message's acknowledgement under the same identifier ends it (exit status 0) with
#: the rest never sent. With mosquitto 2.0.11, 150,000 lines given at once reached a
#: subscriber as 18,932 messages; a 20,000 messages/s feed of 600,000 lost its last 65,533.
STOCK_PUBLISHER_MAX = 60_000


def pozyx_feed_lines(n: int, k0: int = 0) -> list[bytes]:
    """``n`` one-update Pozyx messages of tag 900 for ``mosquitto_pub -l``, one a line; the
    k-th has timestamp 1e9 + (k0 + k) x 1e-4 s, so every message can be told apart.
    Made beforehand, so that a feeder only paces the writes."""
    base = orjson.dumps([{"version": "1", "tagId": "900", "success": True, "timestamp": 0.0,
                          "data": {"coordinates": {"x": 1, "y": 2, "z": 3}}}])
    head, tail = base.split(b"0.0", 1)
    return [head + str(1e9 + (k0 + k) * 1e-4).encode() + tail + b"\n" for k in range(n)]


def feed_stock_publisher(port: int, lines: Sequence[bytes], rate: float, *,
                         topic: str = "tags", timeout: float = 120.0) -> float:
    """Publish ``lines`` (each ending in a newline) at QoS 1 through the stock
    ``mosquitto_pub -l``, paced at ``rate`` [messages/s].

    The lines are spread over successive publisher processes of at most
    :data:`STOCK_PUBLISHER_MAX` messages each (all started beforehand, so that each has
    connected by its turn), so that every message's identifier is unique within its
    process.

    Returns
    -------
    float
        Wall time [s] from the first write until every process exited, that is, until the
        broker acknowledged every message.

    Raises
    ------
    AssertionError
        A publisher exited with a failure or did not finish within ``timeout`` [s].
    """
    binary = need("mosquitto_pub")
    n = len(lines)
    bounds = [*range(0, n, STOCK_PUBLISHER_MAX), n]
    procs = [subprocess.Popen([binary, "-h", "127.0.0.1", "-p", str(port), "-q", "1",
                               "-t", topic, "-l"], stdin=subprocess.PIPE,
                              stderr=subprocess.PIPE) for _ in bounds[:-1]]
    try:
        t0 = time.monotonic()
        sent = 0
        while sent < n:
            due = min(n, int((time.monotonic() - t0) * rate))
            while sent < due:
                k = sent // STOCK_PUBLISHER_MAX  # the process whose share this is
                upto = min(due, bounds[k + 1])
                stdin = procs[k].stdin
                assert stdin is not None
                stdin.write(b"".join(lines[sent:upto]))
                stdin.flush()
                if upto == bounds[k + 1]:
                    stdin.close()  # this process has all of its share
                sent = upto
            time.sleep(0.005)
        t_end = t0 + timeout
        for k, p in enumerate(procs):
            try:
                p.wait(timeout=max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise AssertionError(f"mosquitto_pub {k + 1} of {len(procs)} did not finish "
                                     f"within {timeout:g} s of the feed's start") from None
            err = p.stderr.read().decode(errors="replace") if p.stderr else ""
            assert p.returncode == 0, (f"mosquitto_pub {k + 1} of {len(procs)} exited with "
                                       f"{p.returncode}: {err}")
        return time.monotonic() - t0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
