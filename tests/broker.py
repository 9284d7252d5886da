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
from pathlib import Path

import pytest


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
    (almost) nothing: the fault tests kill it. It costs throughput, so the load test runs
    without it (the database is then saved every 60 s and on shutdown).
    """

    def __init__(self, folder: Path, *, port: int | None = None,
                 durable: bool = False, websockets: bool = False) -> None:
        self.binary = need("mosquitto")
        self.folder = folder
        self.port = port or free_port()
        self.ws_port = free_port() if websockets else None
        self.proc: subprocess.Popen[bytes] | None = None
        folder.mkdir(parents=True, exist_ok=True)
        self.conf = folder / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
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
