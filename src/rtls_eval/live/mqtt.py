"""MQTT clients: record a live feed to a capture, replay a capture to a broker.

Both use paho-mqtt >= 2 (callback API version 2, MQTT 3.1.1) and share
:class:`BrokerConfig` (host, port, credentials, TLS).

The recorder is built not to lose what the broker delivered:

- QoS 1 subscriptions and a persistent session (a fixed client id and
  ``clean_session=False``): while the recorder is away, the broker queues its messages;
- every message is written to the capture (``os.write`` on an append-only file) *before*
  paho acknowledges it (PUBACK is sent when the callback returns), so a killed recorder
  loses nothing the broker considers delivered, and a torn last line is the worst a crash
  leaves in the file; ``fsync_interval`` bounds what an operating-system crash can take;
- paho reconnects by itself, with exponential backoff, and the subscriptions are renewed
  on every connection.

Credentials are never written to the capture or to any log line.
"""

from __future__ import annotations

import logging
import os
import socket
import ssl
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt

from rtls_eval.choices import PASSWORD_ENV
from rtls_eval.exceptions import InputError, RtlsEvalError, quote
from rtls_eval.fileio import guarded
from rtls_eval.io.captures import (
    CaptureLog,
    Message,
    capture_line,
    check_container,
    check_topic_filter,
    iter_messages,
)


class BrokerError(RtlsEvalError):
    """The broker refused the connection (bad credentials, not authorised, TLS)."""


#: The logger of the run-time commands (record, replay, monitor): connection events at INFO
#: and WARNING, a count line every :data:`LOG_EVERY_S`.
logger = logging.getLogger("rtls_eval.live")
#: Seconds between the count lines of a running recorder, replay or monitor (environment
#: variable ``RTLS_EVAL_LOG_EVERY_S`` to change it).
LOG_EVERY_S = float(os.environ.get("RTLS_EVAL_LOG_EVERY_S", "60"))

#: Broker URL schemes and their default ports.
SCHEMES: dict[str, int] = {"mqtt": 1883, "mqtts": 8883, "ws": 80, "wss": 443}


@dataclass(frozen=True)
class BrokerConfig:
    """Where and how to connect.

    Attributes
    ----------
    host, port
        Broker address (port 1883, or 8883 with TLS, by default).
    username, password
        Credentials (the password is never shown in ``repr`` or logs).
    cafile, certfile, keyfile
        TLS: CA bundle, client certificate and key (PEM). TLS is on when any is given.
    keepalive
        MQTT keep-alive [s].
    transport, ws_path
        "tcp", or "websockets" with the websocket path (``ws://``, ``wss://``).
    secure
        TLS asked for by the URL scheme (``mqtts://``, ``wss://``).
    """

    host: str = "127.0.0.1"
    port: int = 1883
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    cafile: str | None = None
    certfile: str | None = None
    keyfile: str | None = None
    keepalive: int = 30
    transport: str = "tcp"
    ws_path: str = ""
    secure: bool = False

    @property
    def tls(self) -> bool:
        """True when the connection uses TLS (an ``mqtts://``/``wss://`` URL, or files)."""
        return self.secure or any((self.cafile, self.certfile, self.keyfile))

    @classmethod
    def parse(cls, broker: str, *, username: str | None = None,
              password: str | None = None, cafile: str | None = None,
              certfile: str | None = None, keyfile: str | None = None,
              keepalive: int = 30) -> BrokerConfig:
        """Build a config from a broker URL or ``HOST[:PORT]``.

        Schemes (:data:`SCHEMES`): ``mqtt://`` (1883), ``mqtts://`` (TLS, 8883),
        ``ws://`` and ``wss://`` (MQTT over websockets, paho's transport; 80 / 443; the path
        defaults to ``/mqtt``); ``tcp://`` and ``ssl://`` are aliases. A user may be given
        in the URL (``mqtts://user@host:8883``); the password comes from ``password`` or
        the environment variable :data:`PASSWORD_ENV` (a password in the URL is refused:
        it would end up in shell histories and process lists).

        Raises
        ------
        InputError
            An unknown scheme, no host, a port that is not 1-65535, or a password in the URL.
        """
        text = broker.strip()
        u = urlsplit(text if "://" in text else f"mqtt://{text}")
        scheme = {"tcp": "mqtt", "ssl": "mqtts"}.get(u.scheme, u.scheme)
        if scheme not in SCHEMES:
            raise InputError(f"unknown broker scheme {quote(u.scheme)}; use "
                             f"{', '.join(s + '://' for s in SCHEMES)}", field="broker")
        if u.password is not None:
            raise InputError("a password in the broker URL is not accepted: give "
                             f"--password or set {PASSWORD_ENV}", field="broker")
        try:
            port = u.port
        except ValueError:
            raise InputError(f"bad port in broker address {quote(broker)}; expected "
                             "1-65535", field="broker") from None
        if port is not None and not 0 < port < 65536:
            raise InputError(f"bad port {port} in broker address; expected 1-65535",
                             field="broker")
        host = u.hostname
        if not host:
            raise InputError(f"no host in broker address {quote(broker)}", field="broker")
        tls = scheme in ("mqtts", "wss")
        if port is None:
            port = SCHEMES[scheme] if scheme in ("ws", "wss") else (
                8883 if tls or any((cafile, certfile, keyfile)) else 1883)
        if password is None:
            password = os.environ.get(PASSWORD_ENV)
        if tls and not cafile:
            cafile = _system_cafile()
        transport = "websockets" if scheme in ("ws", "wss") else "tcp"
        return cls(host, port, username if username is not None else u.username, password,
                   cafile, certfile, keyfile, keepalive, transport=transport,
                   ws_path=(u.path or "/mqtt") if transport == "websockets" else "",
                   secure=tls)

    def describe(self) -> str:
        """``host:port`` with the user and TLS, never the password."""
        who = f"{self.username}@" if self.username else ""
        host = f"[{self.host}]" if ":" in self.host else self.host
        if self.transport == "websockets":
            return f"{'wss' if self.tls else 'ws'}://{who}{host}:{self.port}{self.ws_path}"
        return f"{'mqtts' if self.tls else 'mqtt'}://{who}{host}:{self.port}"


def _system_cafile() -> str | None:

    return ssl.get_default_verify_paths().cafile


#: Bytes :class:`BufferedClient` asks of the socket at once.
RECEIVE_CHUNK = 65536


class BufferedClient(mqtt.Client):
    """paho's client reading its socket in :data:`RECEIVE_CHUNK` blocks.

    paho reads each packet with three or more ``recv`` calls (the command byte, each
    byte of the remaining length, the rest); at 10^4 small messages a second those system
    calls were most of its cost. This client serves them from one block read at a time
    (about 20 instead of 32 us of CPU per Pozyx message against a local mosquitto; the
    monitor under 200 tags at 50 Hz at about 40 instead of 70 % of a core, as
    ``benchmarks/bench_monitor.py`` prints it) and keeps reading packets while its block
    holds data, since ``select`` no longer sees bytes the block took off the socket (but
    not beyond the block: a flood must not keep the loop from writing). The bytes and
    packets are paho's own: only where they are read from changes. A closed socket drops
    what its block held.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._block = b""
        self._block_at = 0
        self._draining = False

    def buffered(self) -> int:
        """Bytes read off the socket and not yet handed to paho."""
        return len(self._block) - self._block_at

    def _sock_recv(self, bufsize: int) -> bytes:
        if self._block_at >= len(self._block):
            if self._draining:  # the block is used up: back to select (and to writing)
                raise BlockingIOError
            data: bytes = super()._sock_recv(RECEIVE_CHUNK)  # BlockingIOError: none yet
            if not data:  # the connection closed
                return data
            self._block, self._block_at = data, 0
        out = self._block[self._block_at:self._block_at + bufsize]
        self._block_at += len(out)
        return out

    def _sock_close(self) -> None:
        super()._sock_close()
        self._block, self._block_at = b"", 0

    def loop_read(self, max_packets: int = 1) -> Any:
        rc = super().loop_read(max_packets)
        # the packets the block still holds, without reading the socket again: a packet
        # cut at the block's end waits for select, so a flood of messages cannot keep
        # the network loop from its writes (acknowledgements, pings, the disconnect)
        self._draining = True
        try:
            while (rc == mqtt.MQTT_ERR_SUCCESS and self._sock is not None
                   and self._block_at < len(self._block)):
                rc = super().loop_read(1)
        finally:
            self._draining = False
        return rc


#: paho's private methods :class:`BufferedClient` overrides (``_sock_recv``,
#: ``_sock_close``) or relies on (``_packet_read``, which ``loop_read`` calls); without
#: them (another paho major version) :func:`make_client` makes paho's own client.
_BUFFERED_HOOKS = ("_sock_recv", "_sock_close", "_packet_read")


def make_client(cfg: BrokerConfig, client_id: str = "", *, clean_session: bool = True) -> Any:
    """A paho client for ``cfg`` (callback API version 2, MQTT 3.1.1, reconnect backoff
    from 0.5 s to 30 s), reading its socket in blocks (:class:`BufferedClient`)."""

    cls = (BufferedClient if all(hasattr(mqtt.Client, h) for h in _BUFFERED_HOOKS)
           else mqtt.Client)
    c = cls(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id,
            clean_session=clean_session, protocol=mqtt.MQTTv311,
            transport="websockets" if cfg.transport == "websockets" else "tcp")
    if cfg.transport == "websockets":
        c.ws_set_options(path=cfg.ws_path or "/mqtt")
    if cfg.username is not None:
        c.username_pw_set(cfg.username, cfg.password)
    if cfg.tls:
        try:
            c.tls_set(ca_certs=cfg.cafile, certfile=cfg.certfile, keyfile=cfg.keyfile)
        except (OSError, ValueError) as exc:
            raise InputError(f"TLS set-up failed: {exc}", field="cafile") from None
    c.reconnect_delay_set(min_delay=1, max_delay=30)
    c.max_inflight_messages_set(1000)
    c.max_queued_messages_set(0)
    return c


def default_client_id(kind: str, out: str | Path | None = None) -> str:
    """A stable client id (the persistent session's key): host name and output name."""
    stem = Path(out).name if out is not None else "stdout"
    cid = f"rtls-eval-{kind}-{socket.gethostname()}-{stem}"
    return cid[:64]


# --------------------------------------------------------------------------- recorder


@dataclass
class ConnectionStats:
    """Connection counters of a :class:`Subscriber` (read by status displays)."""

    connects: int = 0
    disconnects: int = 0
    connected: bool = False
    session_present: bool = False
    last_error: str | None = None
    started: float = field(default_factory=time.monotonic)

    @property
    def reconnects(self) -> int:
        """Connections after the first."""
        return max(0, self.connects - 1)


@dataclass
class RecordStats(ConnectionStats):
    """Live counters of a recording."""

    messages: int = 0
    bytes: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    non_json: int = 0


def connect_error(exc: BaseException, *, tls: bool = False) -> str:
    """What a failed connection says, for one line: the TLS verification text (a
    self-signed certificate, a host-name mismatch), a TLS handshake that is not one (a plain
    MQTT port, which answers the TLS greeting by closing), a refused port, an unknown host."""
    if tls and isinstance(exc, ConnectionResetError | BrokenPipeError | ssl.SSLEOFError):
        return ("the TLS handshake fails (the broker closed the connection): is it a plain "
                "MQTT port? (mqtt:// or mqtts://)")
    if isinstance(exc, ssl.SSLCertVerificationError):
        return (f"the broker's TLS certificate is not accepted: "
                f"{exc.verify_message or exc.reason} (give --cafile, or check the host name)")
    if isinstance(exc, ssl.SSLError):
        return (f"the TLS handshake fails ({exc.reason or exc}): is it a plain MQTT port? "
                "(mqtt:// or mqtts://)")
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve host ({exc.strerror or exc})"
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused (no broker on that port)"
    if isinstance(exc, OSError):
        return exc.strerror or str(exc) or type(exc).__name__
    return str(exc) or type(exc).__name__


def probe(cfg: BrokerConfig, timeout: float = 2.0) -> str:
    """Why a TCP connection to the broker fails ("cannot resolve host", "connection refused",
    ...), or "TCP connects but MQTT does not" when it does not fail."""
    try:
        infos = socket.getaddrinfo(cfg.host, cfg.port, type=socket.SOCK_STREAM)
    except OSError as exc:
        return f"cannot resolve host {quote(cfg.host)} ({exc.strerror or exc})"
    last = "no address"
    for family, kind, proto, _, addr in infos:
        try:
            with socket.socket(family, kind, proto) as sk:
                sk.settimeout(timeout)
                sk.connect(addr)
            return "TCP connects but the MQTT handshake fails (TLS or another service?)"
        except OSError as exc:
            last = exc.strerror or str(exc) or type(exc).__name__
    return f"{last} ({cfg.host}:{cfg.port})"


class Subscriber:
    """A paho client subscribed to ``subscriptions`` on a network thread of its own.

    paho's ``loop_forever`` runs in a thread of ours, not ``loop_start``: without
    loop_start's wake-up socket pair every PUBACK costs two system calls less (about 1.4x
    the message rate on loopback). paho reconnects with the configured backoff and the
    subscriptions are renewed on every connection; refused credentials stop it.
    Subclasses set ``stats`` (a :class:`ConnectionStats`) and define ``_on_message``.
    """

    stats: ConnectionStats

    def __init__(self, cfg: BrokerConfig, client_id: str, subscriptions: list[tuple[str, int]],
                 *, clean_session: bool, thread_name: str) -> None:
        self.cfg = cfg
        self.subscriptions = subscriptions
        self.done = threading.Event()
        self._thread_name = thread_name
        self._thread: threading.Thread | None = None
        self._client = make_client(cfg, client_id, clean_session=clean_session)
        self._client.on_connect = self._on_connect
        self._client.on_connect_fail = self._on_connect_fail
        self._client.on_disconnect = self._on_disconnect
        self._client.on_message = self._on_message

    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        raise NotImplementedError

    def _on_connect(self, client: Any, userdata: Any, flags: Any, rc: Any,
                    properties: Any = None) -> None:
        if rc.is_failure:
            self.stats.last_error = f"broker refused the connection: {rc}"
            if str(rc).lower().startswith(("not authorized", "bad user")):
                self.done.set()  # retrying will not help
            return
        self.stats.connects += 1
        self.stats.connected = True
        self.stats.last_error = None
        logger.info("connected to %s (%s)", self.cfg.describe(),
                 "first connection" if self.stats.connects == 1 else
                 f"reconnect {self.stats.connects - 1}",
                 extra={"event": "connected", "broker": self.cfg.describe(),
                        "connects": self.stats.connects})
        self.stats.session_present = bool(getattr(flags, "session_present", False))
        client.subscribe(self.subscriptions)

    def _on_connect_fail(self, client: Any, userdata: Any) -> None:
        # paho retries without saying why: find out once per failure streak
        if self.stats.connected or not (self.stats.last_error or "").startswith("cannot"):
            self.stats.last_error = f"cannot connect: {probe(self.cfg)}"
            logger.warning("%s: %s; retrying", self.cfg.describe(), self.stats.last_error,
                        extra={"event": "connect_failed", "broker": self.cfg.describe()})

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, rc: Any,
                       properties: Any = None) -> None:
        if self.stats.connected:
            self.stats.disconnects += 1
            logger.warning("disconnected from %s: %s", self.cfg.describe(), rc,
                        extra={"event": "disconnected", "broker": self.cfg.describe(),
                               "reason": str(rc)})
        self.stats.connected = False
        if rc.is_failure and not (self.stats.last_error or "").startswith("broker refused"):
            self.stats.last_error = f"connection lost: {rc}"  # a refusal's reason is kept

    def _start_network(self) -> None:
        """Connect in the background (retried until it works)."""
        self._client.connect_async(self.cfg.host, self.cfg.port, keepalive=self.cfg.keepalive)
        self._thread = threading.Thread(target=self._loop, name=self._thread_name,
                                        daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self.done.is_set():
            try:
                self._client.loop_forever(retry_first_connection=True)
                return  # disconnect() was called
            except OSError as exc:  # e.g. DNS failure: keep trying like a lost broker
                self.stats.last_error = f"cannot connect: {exc}"
                self.done.wait(1.0)

    def _stop_network(self) -> None:
        """Disconnect and wait for the network thread."""
        self.done.set()
        try:
            self._client.disconnect()
        finally:
            if self._thread is not None:
                self._thread.join(timeout=10.0)

    def _check_connected_once(self) -> None:
        """Raise :class:`BrokerError` if no broker accepted a connection during the run."""
        if self.stats.connects == 0:
            why = self.stats.last_error or (
                "no MQTT broker answered (the port accepts TCP connections but sent no "
                "CONNACK: another service?)")
            raise BrokerError(f"{self.cfg.describe()}: {why}")


class Recorder(Subscriber):
    """Subscribe to topics and append every message to a ``jsonl`` capture.

    Parameters
    ----------
    cfg
        Broker.
    topics
        Topic filters to subscribe to.
    out
        Capture file (opened for appending: a restarted recording continues it).
    qos
        Subscription QoS (1: at least once; duplicates are removed on conversion).
    client_id
        Persistent-session id (default :func:`default_client_id`).
    clean_session
        Start without the broker's stored session (loses what was queued meanwhile).
    fsync_interval
        Seconds between ``fsync`` of the capture (0: after every message).
    max_count
        Stop after this many messages (messages already on their way when it is reached
        are written too: they are acknowledged either way).
    """

    def __init__(self, cfg: BrokerConfig, topics: Sequence[str], out: str | Path, *,
                 qos: int = 1, client_id: str | None = None, clean_session: bool = False,
                 fsync_interval: float = 1.0, max_count: int | None = None) -> None:
        if not topics:
            raise InputError("no topic to record: give --topic at least once", field="topic")
        if qos not in (0, 1, 2):
            raise InputError(f"QoS must be 0, 1 or 2, got {qos}", field="qos")
        self.topics = [check_topic_filter(t) for t in topics]
        self.out = Path(out)
        self.qos = qos
        self.client_id = client_id or default_client_id("record", out)
        self.fsync_interval = fsync_interval
        self.max_count = max_count
        self.stats: RecordStats = RecordStats()
        self._lock = threading.Lock()
        self._fd = -1
        self._last_sync = time.monotonic()
        self._last_log = time.monotonic()
        self._logged = 0
        super().__init__(cfg, self.client_id, [(t, qos) for t in self.topics],
                         clean_session=clean_session, thread_name="rtls-eval-record")

    # paho callback (network thread) ------------------------------------------------------
    def _on_message(self, client: Any, userdata: Any, msg: Any) -> None:
        line, is_json = capture_line(time.time(), msg.topic, msg.qos, bool(msg.retain),
                                     msg.payload)
        with self._lock:
            if self._fd < 0:  # only after the network thread ended: cannot happen
                return
            # Written even while stopping: paho acknowledges every message delivered to
            # this callback, so a message not written here would be lost.
            view = memoryview(line)
            while view:
                view = view[os.write(self._fd, view):]
            s = self.stats
            s.messages += 1
            s.bytes += len(line)
            s.per_topic[msg.topic] = s.per_topic.get(msg.topic, 0) + 1
            if not is_json:
                s.non_json += 1
            if self.fsync_interval == 0:
                os.fsync(self._fd)
            if self.max_count is not None and s.messages >= self.max_count:
                self.done.set()

    # control ---------------------------------------------------------------------------
    def start(self) -> None:
        """Open the capture and connect (in the background; retried until it works)."""
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.out, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._start_network()

    def tick(self) -> None:
        """Periodic work of the controlling thread: ``fsync`` every ``fsync_interval``, a
        count line in the log every :data:`LOG_EVERY_S`."""
        now = time.monotonic()
        if now - self._last_log >= LOG_EVERY_S:
            s = self.stats
            rate = (s.messages - self._logged) / (now - self._last_log)
            logger.info("recorded %d messages (%.0f msg/s over the last minute) to %s; "
                     "reconnects %d", s.messages, rate, self.out, s.reconnects,
                     extra={"event": "counts", "messages": s.messages, "rate_per_s": rate,
                            "reconnects": s.reconnects, "connected": s.connected})
            self._last_log, self._logged = now, s.messages
        if self.fsync_interval > 0 and now - self._last_sync >= self.fsync_interval:
            # Not under the lock: the network thread keeps writing while the disk syncs
            # (the descriptor is only closed by stop(), in this same thread).
            if self._fd >= 0:
                os.fsync(self._fd)
            self._last_sync = now

    def stop(self) -> None:
        """Disconnect (the session stays on the broker), sync and close the capture."""
        try:
            self._stop_network()
        finally:
            with self._lock:
                if self._fd >= 0:
                    os.fsync(self._fd)
                    os.close(self._fd)
                    self._fd = -1

    def run(self, *, duration: float | None = None, on_tick: Callable[[Recorder], None]
            | None = None, interval: float = 0.25) -> RecordStats:
        """Record until ``duration`` [s], ``max_count`` or :meth:`stop` from elsewhere
        (KeyboardInterrupt stops cleanly)."""
        self.start()
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while not self.done.is_set():
                left = None if t_end is None else t_end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self.done.wait(interval if left is None else min(interval, left))
                self.tick()
                if on_tick is not None:
                    on_tick(self)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
        self._check_connected_once()
        return self.stats


# --------------------------------------------------------------------------- replay


@dataclass(frozen=True)
class ReplayStats:
    """What a replay published.

    Attributes
    ----------
    messages
        Messages published (and, for QoS > 0, acknowledged by the broker).
    seconds
        Wall time [s].
    span_s
        Time span of the capture [s] (0 when it has no times).
    skipped
        Capture lines not published, by reason (from the capture reader).
    """

    messages: int
    seconds: float
    span_s: float
    skipped: dict[str, int]


def unpublishable(topic: str) -> str:
    """Why a topic cannot be published (MQTT 3.1.1 section 4.7), or "": empty, a wildcard
    (``+``, ``#``), a NUL character, or longer than 65,535 bytes in UTF-8."""
    if not topic:
        return "it is empty"
    if "+" in topic or "#" in topic:
        return "a wildcard (+ or #) subscribes, it does not publish"
    if "\x00" in topic:
        return "it holds a NUL character"
    try:
        size = len(topic.encode("utf-8"))
    except UnicodeEncodeError:
        return "it is not valid UTF-8"
    if size > 65_535:
        return "longer than 65,535 bytes"
    return ""


def message_time(m: Message) -> float | None:
    """The time a message was received, or else the time its payload carries [s]."""
    if m.t_rx is not None:
        return m.t_rx
    p = m.payload
    if isinstance(p, list) and p and isinstance(p[0], dict):
        p = p[0]
    if isinstance(p, dict):
        t = p.get("timestamp")
        if isinstance(t, int | float) and not isinstance(t, bool):
            return float(t)
    return None


def parse_speed(text: str) -> float | None:
    """A replay speed: a positive time scale, or ``"max"`` (None: as fast as acknowledged).

    Raises
    ------
    InputError
        Neither a positive number nor "max".
    """
    if text == "max":
        return None
    try:
        sp = float(text)
    except ValueError:
        raise InputError(f"speed {quote(text)} is neither a number nor 'max'",
                         field="--speed") from None
    if not sp > 0:
        raise InputError("speed must be > 0", field="--speed")
    return sp


#: Most messages a replay leaves unacknowledged before it waits (paho keeps them all in
#: memory, and an unbounded burst of several 10^5 stalled the broker's acknowledgements).
MAX_PENDING = 2000

#: MQTT packet identifiers are 16-bit: at most this many messages can wait for their
#: acknowledgements at once.
MAX_PACKET_IDS = 65_535


def _wait_acks(acked: list[int], target: int, ack_timeout: float, cfg: BrokerConfig,
               n: int) -> None:
    """Wait until ``acked[0] >= target``; BrokerError when no acknowledgement arrives for
    ``ack_timeout`` seconds."""
    seen, t_seen = acked[0], time.monotonic()
    while acked[0] < target:
        time.sleep(0.001)
        if acked[0] != seen:
            seen, t_seen = acked[0], time.monotonic()
        elif time.monotonic() - t_seen > ack_timeout:
            raise BrokerError(f"{cfg.describe()}: {n - acked[0]} of {n} message(s) not "
                              f"acknowledged within {ack_timeout:g} s")


def replay(path: str | Path, cfg: BrokerConfig, *, speed: float | None = 1.0,
           topic_prefix: str = "", topic: str | None = None, qos: int | None = None,
           retain: bool = False, client_id: str = "", container: str | None = None,
           on_progress: Callable[[int], None] | None = None,
           connect_timeout: float = 10.0, ack_timeout: float = 60.0,
           max_pending: int = MAX_PENDING) -> ReplayStats:
    """Republish a capture with its original timing.

    Parameters
    ----------
    path
        Capture in any container.
    cfg
        Broker.
    speed
        Time scale (2.0: twice as fast); None publishes as fast as the broker acknowledges.
    topic_prefix
        Prepended to every topic (``"replay/"``: ``tags`` becomes ``replay/tags``).
    topic
        Topic for messages whose container has none (required for such captures).
    qos
        Publish QoS (default: each message's recorded QoS, at least 1).
    retain
        Keep recorded retain flags (default: publish without retain).
    client_id
        Client id; with one, the session is persistent (unacknowledged messages survive a
        reconnect either way: paho resends them).
    max_pending
        Unacknowledged messages (QoS > 0) after which publishing waits for the broker
        (1 to :data:`MAX_PACKET_IDS` - 1, as one more is published before it waits: paho
        files unacknowledged messages by their packet identifier, and more would reuse one
        still waiting).

    Returns
    -------
    ReplayStats

    Raises
    ------
    BrokerError
        The broker cannot be reached within ``connect_timeout`` or refuses the connection.
    """

    if not 1 <= max_pending < MAX_PACKET_IDS:  # the check follows a publish: one more
        raise InputError(f"max_pending must be 1 to {MAX_PACKET_IDS - 1:,}, got "
                         f"{max_pending}", field="max_pending")
    why = unpublishable(topic_prefix + "x") if topic_prefix else ""
    if why:
        raise InputError(f"topic prefix {quote(topic_prefix)}: {why}", field="topic_prefix")
    if topic is not None and unpublishable(topic):
        raise InputError(f"topic {quote(topic)}: {unpublishable(topic)}", field="topic")
    log = CaptureLog(path, keep_raw=True)  # binary payloads are published as recorded
    container = check_container(container, path)  # a missing or unknown file: before connecting
    client = make_client(cfg, client_id, clean_session=not client_id)
    connected = threading.Event()
    refused: list[str] = []

    def on_connect(c: Any, u: Any, flags: Any, rc: Any, props: Any = None) -> None:
        if rc.is_failure:
            refused.append(str(rc))
        else:
            connected.set()

    acked = [0]

    def on_publish(c: Any, u: Any, mid: int, rc: Any, props: Any = None) -> None:
        acked[0] += 1

    client.on_connect = on_connect
    client.on_publish = on_publish
    try:  # at once, so that a refused port, DNS or a TLS failure is said as it is
        client.connect(cfg.host, cfg.port, keepalive=cfg.keepalive)
    except (OSError, ValueError) as exc:
        raise BrokerError(f"{cfg.describe()}: {connect_error(exc, tls=cfg.tls)}") from None
    client.loop_start()
    t_start = time.monotonic()
    n = 0
    t0: float | None = None
    t_last = 0.0
    try:
        if not connected.wait(connect_timeout) or refused:
            why = refused[0] if refused else (
                f"no MQTT answer within {connect_timeout:g} s: {probe(cfg)}")
            raise BrokerError(f"{cfg.describe()}: {why}")
        logger.info("connected to %s; replaying %s", cfg.describe(), path,
                 extra={"event": "connected", "broker": cfg.describe()})
        last_log = time.monotonic()
        for m in guarded(iter_messages(path, container=container, log=log), path):
            if n == 0 and m.payload is None and m.topic is None:
                raise InputError("not a capture: the first payload is not JSON (a capture "
                                 "without topics holds one JSON payload per line)", path=path,
                                 line=m.line or None)
            tp = m.topic if m.topic is not None else topic
            if tp is None:
                raise InputError("the capture has no topics: give --topic", path=path,
                                 line=m.line or None, field="topic")
            why = unpublishable(topic_prefix + tp)
            if why:  # counted with its line, never half a capture and a traceback
                log.bad("bad_topic", m.line or None, f"topic {quote(topic_prefix + tp)} "
                        f"cannot be published: {why}")
                continue
            t = message_time(m)
            if speed is not None and t is not None:
                if t0 is None:
                    t0 = t
                due = t_start + (t - t0) / speed
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            if t is not None:
                t_last = t
            q = qos if qos is not None else max(1, m.qos)
            client.publish(topic_prefix + tp, m.payload_bytes(), qos=q,
                                       retain=retain and m.retain)
            n += 1
            if n - acked[0] > max_pending:  # back-pressure: a bounded backlog in paho
                _wait_acks(acked, n - max_pending // 2, ack_timeout, cfg, n)
            if on_progress is not None and n % 1000 == 0:
                on_progress(n)
            if n % 1000 == 0 and time.monotonic() - last_log >= LOG_EVERY_S:
                last_log = time.monotonic()
                logger.info("replayed %d messages, %d acknowledged", n, acked[0],
                         extra={"event": "counts", "messages": n, "acknowledged": acked[0]})
        # Wait until every publish is acknowledged (paho resends after reconnects).
        _wait_acks(acked, n, ack_timeout, cfg, n)
    finally:
        client.disconnect()
        client.loop_stop()
    if n == 0:
        why = ", ".join(f"{k}={v}" for k, v in log.counts.items()) or "the capture is empty"
        raise InputError(f"nothing replayed ({why}); is it an MQTT capture?", path=path)
    span = 0.0 if t0 is None else t_last - t0
    return ReplayStats(n, time.monotonic() - t_start, span, dict(log.counts))
