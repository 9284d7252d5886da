"""MQTT capture containers: how recorded messages are stored on disk.

Four containers are detected automatically (:func:`detect_container`), so a capture made
with the stock ``mosquitto_sub`` reads as well as one made by ``rtls-eval record``:

``jsonl``
    rtls-eval's own: one JSON object per line,
    ``{"t_rx": <receive time, s>, "topic": ..., "qos": ..., "retain": ..., "payload": ...}``
    where ``payload`` is the message's JSON, or a base64 string with
    ``"encoding": "base64"`` when the payload is not UTF-8 JSON.
``mosquitto-v``
    ``mosquitto_sub -v``: the topic, one space, the payload.
``mosquitto-f``
    ``mosquitto_sub -F '%U %t %p'``: UNIX receive time with its fraction, the topic, the
    payload, separated by single spaces.
``json``
    One JSON document: an array of payloads (or of Pozyx updates), as scripts save them.
``lines``
    One payload per line without a topic (``mosquitto_sub`` without ``-v``).

Any of these may be gzip-compressed (detected by the magic bytes, not the name).

Lines that cannot be read are counted by reason and by line number in a
:class:`CaptureLog`; with ``strict=True`` the first raises :class:`InputError`. The rest of
the file is still read: a torn last line (a recorder killed mid-write) costs one line.
"""

from __future__ import annotations

import base64
import gzip
import io
import json
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

import orjson
from paho.mqtt.client import topic_matches_sub

from rtls_eval.exceptions import InputError, quote

#: Container names, in the order they are described above.
CONTAINERS: tuple[str, ...] = ("jsonl", "mosquitto-v", "mosquitto-f", "json", "lines")

#: Line numbers kept per reason in a :class:`CaptureLog` (the counts are always complete).
MAX_LINES_KEPT = 1000

#: Reasons that are a filter or an expected event, not malformed input (``strict`` lets
#: them pass).
NOT_MALFORMED: frozenset[str] = frozenset({"other_topic", "other_tag", "other_camera",
                                           "not_success", "duplicate", "no_position",
                                           "not_position", "other_coordinate_system",
                                           "shell_output"})

_FLOAT_TOKEN = re.compile(rb"^\d+(\.\d*)?$")
_MISSING = object()


class CaptureLog:
    """Counts of what could not be read from a capture, with line numbers.

    Parameters
    ----------
    path
        The capture (named in errors).
    strict
        Raise :class:`InputError` at the first problem instead of counting it.
    keep_raw
        Yield messages whose payload is not JSON too (``payload`` None, the bytes in
        ``raw``): what a replay publishes unchanged. Readers leave it off.
    """

    def __init__(self, path: str | Path, *, strict: bool = False,
                 keep_raw: bool = False) -> None:
        self.path = str(path)
        self.strict = strict
        self.keep_raw = keep_raw
        self.counts: dict[str, int] = {}
        self.lines: dict[str, list[int]] = {}

    def bad(self, reason: str, line: int | None, what: str, *, n: int = 1,
            field: str = "payload") -> None:
        """Record ``n`` records lost to ``reason`` at ``line`` (``what`` explains it)."""
        if self.strict and reason not in NOT_MALFORMED:
            raise InputError(f"{reason}: {what}", path=self.path, line=line, field=field)
        self.counts[reason] = self.counts.get(reason, 0) + n
        kept = self.lines.setdefault(reason, [])
        if line is not None and len(kept) < MAX_LINES_KEPT:
            kept.append(line)

    def merge(self, other: CaptureLog) -> None:
        """Add the counts and line numbers of ``other``."""
        for r, c in other.counts.items():
            self.counts[r] = self.counts.get(r, 0) + c
            kept = self.lines.setdefault(r, [])
            kept.extend(other.lines.get(r, [])[: max(0, MAX_LINES_KEPT - len(kept))])

    def to_dict(self) -> dict[str, Any]:
        """Counts and (first :data:`MAX_LINES_KEPT`) line numbers per reason."""
        return {r: {"count": c, "lines": self.lines.get(r, [])} for r, c in self.counts.items()}

    def summary(self) -> str:
        """One line: ``reason=count (first on line L)``, or an empty string."""
        parts = []
        for r, c in self.counts.items():
            ls = self.lines.get(r)
            parts.append(f"{r}={c}" + (f" (first on line {ls[0]})" if ls else ""))
        return ", ".join(parts)


@dataclass(frozen=True)
class Message:
    """One recorded MQTT message.

    Attributes
    ----------
    line
        1-based line of the capture where the message starts (0 for the ``json`` container,
        whose elements have no line of their own).
    t_rx
        Receive time [s, UNIX epoch], when the container has it.
    topic
        MQTT topic, when the container has it.
    payload
        The payload's parsed JSON (a list or dict for the formats rtls-eval reads).
    raw
        The payload bytes as published, when the container keeps them.
    qos, retain
        As recorded (``jsonl`` only; otherwise 0 and False).
    """

    line: int
    t_rx: float | None
    topic: str | None
    payload: Any
    raw: bytes | None = None
    qos: int = 0
    retain: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def payload_bytes(self) -> bytes:
        """The payload as bytes to publish (the recorded bytes when kept)."""
        if self.raw is not None:
            return self.raw
        return orjson.dumps(self.payload)


#: The UTF-8 byte-order mark some Windows tools write first.
BOM = b"\xef\xbb\xbf"


def open_capture(path: str | Path) -> IO[bytes]:
    """Open a capture for binary reading, decompressing gzip transparently and skipping a
    leading UTF-8 byte-order mark.

    Raises
    ------
    InputError
        The file does not exist or cannot be opened.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("capture file not found", path=p)
    try:
        fh: IO[bytes] = p.open("rb")
        magic = fh.read(2)
        fh.seek(0)
        if magic == b"\x1f\x8b":
            fh.close()
            fh = cast(IO[bytes], gzip.open(p, "rb"))
        # a UTF-8 byte-order mark (PowerShell 5's Out-File, Notepad) is not the first line's
        if fh.read(len(BOM)) != BOM:
            fh.seek(0)
        return fh
    except (OSError, EOFError) as exc:
        raise InputError(f"cannot open: {exc}", path=p) from None


def detect_container(path: str | Path) -> str:
    """Return the container of a capture (one of :data:`CONTAINERS`) from its first line.

    Raises
    ------
    InputError
        The file is empty.
    """
    with open_capture(path) as fh:
        first = b""
        for line in fh:
            if line.strip():
                first = line.strip()
                break
    if not first:
        raise InputError("capture is empty (no message)", path=path)
    return _container_of(first)


def _container_of(first: bytes) -> str:
    if first[:1] in (b"{", b"["):
        try:
            v = orjson.loads(first)
        except orjson.JSONDecodeError:
            return "json"  # a document spread over several lines
        if isinstance(v, dict) and "topic" in v and "payload" in v:
            return "jsonl"
        return "lines"
    parts = first.split(b" ", 2)
    if len(parts) == 3 and _FLOAT_TOKEN.match(parts[0]):
        return "mosquitto-f"
    return "mosquitto-v"


def check_container(container: str | None, path: str | Path) -> str:
    """Validate an explicit container name, or detect it when ``None``."""
    if container is None or container == "auto":
        return detect_container(path)
    if container not in CONTAINERS:
        raise InputError(f"unknown capture container {quote(container)}; allowed: auto, "
                         f"{', '.join(CONTAINERS)}", path=path, field="container")
    return container


def iter_messages(path: str | Path, *, container: str | None = None,
                  log: CaptureLog | None = None, start_line: int = 1,
                  data: bytes | None = None) -> Iterator[Message]:
    """Yield the messages of a capture, in file order.

    Parameters
    ----------
    path
        The capture file.
    container
        One of :data:`CONTAINERS`, or None to detect it.
    log
        Where unreadable lines are counted (a fresh non-strict log when None).
    start_line, data
        Read ``data`` (complete lines of the file, the first being line ``start_line``)
        instead of the file: the fallback of the chunked fast readers.

    Yields
    ------
    Message
        Every message whose line could be read; payloads that are not JSON are counted in
        ``log`` (``payload_not_json``) and not yielded.
    """
    log = log if log is not None else CaptureLog(path)
    container = check_container(container, path)
    if container == "json":
        yield from _iter_json_document(path, log, data)
        return
    parse = {"jsonl": _parse_jsonl, "mosquitto-v": _parse_v, "mosquitto-f": _parse_f,
             "lines": _parse_payload_line}[container]
    fh: IO[bytes] = io.BytesIO(data) if data is not None else open_capture(path)
    with fh:
        for i, line in enumerate(fh, start_line):
            line = line.rstrip(b"\r\n")
            if not line.strip():
                continue
            msg = parse(line, i, log)
            if msg is not None:
                yield msg


def loads(b: bytes | str) -> Any:
    """JSON with orjson, or, where orjson refuses only a number (``Infinity``, ``NaN``,
    ``1e999``: what some producers write for a lost position), with the standard library,
    which reads them as floats, so the validation boundary counts that one value instead of
    the line losing every other value it holds.

    Raises
    ------
    orjson.JSONDecodeError
        The text is no JSON either way.
    """
    try:
        return orjson.loads(b)
    except orjson.JSONDecodeError:
        try:
            return json.loads(b)
        except (ValueError, RecursionError):
            pass
        raise


def _loads(b: bytes, line: int, log: CaptureLog, what: str) -> Any:
    try:
        return loads(b)
    except orjson.JSONDecodeError as exc:
        if log.keep_raw:
            return None  # the bytes travel in Message.raw
        try:
            b.decode("utf-8")
        except UnicodeDecodeError:
            log.bad("payload_not_utf8", line, f"{what} is not UTF-8 text")
            return _MISSING
        log.bad("payload_not_json", line, f"{what} is not JSON ({exc})")
        return _MISSING


def _parse_jsonl(line: bytes, i: int, log: CaptureLog) -> Message | None:
    try:
        env = loads(line)
    except orjson.JSONDecodeError:
        log.bad("malformed_line", i, "not a JSON object (torn or edited line)", field="line")
        return None
    if not isinstance(env, dict) or "payload" not in env:
        log.bad("malformed_line", i, "a capture line needs a 'payload'", field="payload")
        return None
    topic = env.get("topic")
    if topic is not None and not isinstance(topic, str):
        log.bad("malformed_line", i, f"topic {quote(topic)} is not a text", field="topic")
        return None
    t_rx = env.get("t_rx")
    if t_rx is not None and not isinstance(t_rx, int | float):
        log.bad("malformed_line", i, f"t_rx {quote(t_rx)} is not a number", field="t_rx")
        return None
    payload = env["payload"]
    raw: bytes | None = None
    if env.get("encoding") == "base64":
        try:
            raw = base64.b64decode(payload, validate=True)
        except (ValueError, TypeError):
            log.bad("malformed_line", i, "payload is not valid base64", field="payload")
            return None
        payload = _loads(raw, i, log, "payload")
        if payload is _MISSING:
            return None
    else:
        raw = _raw_payload(line, env)
    return Message(i, None if t_rx is None else float(t_rx), env.get("topic"), payload, raw,
                   int(env.get("qos", 0) or 0), bool(env.get("retain", False)))


def envelope_prefix(t_rx: float, topic: str, qos: int, retain: bool) -> bytes:
    """The bytes of a ``jsonl`` capture line before the payload, as the recorder writes it."""
    return (b'{"t_rx":' + repr(t_rx).encode() + b',"topic":' + orjson.dumps(topic)
            + b',"qos":' + str(qos).encode() + (b',"retain":true' if retain else
                                                b',"retain":false') + b',"payload":')


def capture_line(t_rx: float, topic: str, qos: int, retain: bool, payload: bytes
                 ) -> tuple[bytes, bool]:
    """One ``jsonl`` capture line (with its newline) and whether the payload is JSON.

    A payload that is UTF-8 JSON on one line is written as it came; JSON spread over lines
    is re-serialised onto one; anything else is base64 with ``"encoding": "base64"``.
    """
    try:
        v = orjson.loads(payload)
    except orjson.JSONDecodeError:
        env = {"t_rx": t_rx, "topic": topic, "qos": qos, "retain": retain,
               "encoding": "base64", "payload": base64.b64encode(payload).decode("ascii")}
        return orjson.dumps(env) + b"\n", False
    if b"\n" in payload or b"\r" in payload:
        payload = orjson.dumps(v)
    return envelope_prefix(t_rx, topic, qos, retain) + payload + b"}\n", True


def write_capture(path: str | Path, lines: Iterable[bytes]) -> Path:
    """Write capture lines (from :func:`capture_line`) to ``path``; a ``.gz`` name is
    gzip-compressed reproducibly (no time stamp or name in the gzip header)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("wb") as raw:
        if p.suffix == ".gz":
            with gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=9,
                               mtime=0) as gz:
                for line in lines:
                    gz.write(line)
        else:
            for line in lines:
                raw.write(line)
    return p


def _raw_payload(line: bytes, env: dict[str, Any]) -> bytes | None:
    """The payload bytes of a line written by the recorder (None for other writers)."""
    try:
        prefix = envelope_prefix(float(env["t_rx"]), str(env["topic"]), int(env["qos"]),
                                 bool(env["retain"]))
    except (KeyError, TypeError, ValueError):
        return None
    if line.startswith(prefix) and line.endswith(b"}") and len(env) == 5:
        return line[len(prefix):-1]
    return None


def _parse_v(line: bytes, i: int, log: CaptureLog) -> Message | None:
    topic, sep, raw = line.partition(b" ")
    if not sep:
        log.bad("malformed_line", i, "expected 'topic payload'", field="line")
        return None
    return _topic_payload(i, None, topic, raw, log)


def _parse_f(line: bytes, i: int, log: CaptureLog) -> Message | None:
    parts = line.split(b" ", 2)
    if len(parts) != 3 or not _FLOAT_TOKEN.match(parts[0]):
        log.bad("malformed_line", i, "expected 'unix-time topic payload' (mosquitto_sub -F "
                "'%U %t %p')", field="line")
        return None
    return _topic_payload(i, float(parts[0]), parts[1], parts[2], log)


def _topic_payload(i: int, t_rx: float | None, topic: bytes, raw: bytes,
                   log: CaptureLog) -> Message | None:
    try:
        tp = topic.decode("utf-8")
    except UnicodeDecodeError:
        log.bad("malformed_line", i, "topic is not UTF-8", field="topic")
        return None
    payload = _loads(raw, i, log, "payload")
    if payload is _MISSING:
        return None
    return Message(i, t_rx, tp, payload, raw)


def _parse_payload_line(line: bytes, i: int, log: CaptureLog) -> Message | None:
    payload = _loads(line, i, log, "line")
    if payload is _MISSING:
        return None
    return Message(i, None, None, payload, line)


def _iter_json_document(path: str | Path, log: CaptureLog, data: bytes | None
                        ) -> Iterator[Message]:
    if data is None:
        with open_capture(path) as fh:
            data = fh.read()
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise InputError(f"not a JSON document: {exc}", path=path, line=exc.lineno,
                         field="document") from None
    if not isinstance(doc, list):
        doc = [doc]
    for v in doc:
        yield Message(0, None, None, v)


def topic_matches(pattern: str, topic: str) -> bool:
    """MQTT topic-filter match, paho's own (``+`` one level, ``#`` the rest; a wildcard
    first level does not match ``$SYS/...`` topics)."""
    if not isinstance(topic, str) or not isinstance(pattern, str):
        return False
    return bool(topic_matches_sub(pattern, topic))


def check_topic_filter(pattern: str, *, field: str = "topic") -> str:
    """A valid MQTT topic filter (MQTT 3.1.1 section 4.7), or InputError saying why.

    ``#`` only as the last level and alone in it; ``+`` alone in its level; not empty; no
    NUL character.
    """
    if not pattern or "\0" in pattern:
        raise InputError(f"topic filter {quote(pattern)} is empty or holds a NUL", field=field)
    levels = pattern.split("/")
    for k, lev in enumerate(levels):
        if "#" in lev and (lev != "#" or k != len(levels) - 1):
            raise InputError(f"topic filter {quote(pattern)}: '#' must be a whole level and "
                             "the last one (e.g. tags/#)", field=field)
        if "+" in lev and lev != "+":
            raise InputError(f"topic filter {quote(pattern)}: '+' must be a whole level "
                             "(e.g. cv/+/detections)", field=field)
    return pattern


class Block:
    """A block of whole lines of a capture: a zero-copy view of the reader's buffer, valid
    until the next block is requested."""

    def __init__(self, base: bytearray, n: int) -> None:
        self._base, self._n = base, n
        self.view = memoryview(base)[:n]

    def __len__(self) -> int:
        return self._n

    def count_lines(self) -> int:
        """Newlines in the block (a last line without one is not counted)."""
        return self._base.count(b"\n", 0, self._n)

    def ends_with_newline(self) -> bool:
        """True unless the block ends in a torn line."""
        return self._n > 0 and self._base[self._n - 1] == 10

    def tobytes(self) -> bytes:
        """A copy of the block."""
        return self.view.tobytes()

    def release(self) -> None:
        """Release the view."""
        self.view.release()


def iter_blocks(path: str | Path, *, chunk_bytes: int = 32 << 20) -> Iterator[Block]:
    """Yield blocks of whole lines of a capture (the file's last line may be torn), about
    ``chunk_bytes`` each: memory is bounded by one buffer, not by the file. gzip files are
    decompressed block by block."""
    buf = bytearray(chunk_bytes)
    carry = 0
    with open_capture(path) as fh:
        while True:
            mv = memoryview(buf)
            got = fh.readinto(mv[carry:])  # type: ignore[attr-defined]
            mv.release()
            n = carry + (got or 0)
            if n == 0:
                return
            if not got:  # end of file: what is left is the last (maybe torn) line
                cut = n
            else:
                cut = buf.rfind(b"\n", 0, n) + 1
                if cut == 0:  # a line longer than the buffer: grow it
                    if n == len(buf):
                        buf.extend(bytes(len(buf)))
                    carry = n
                    continue
            blk = Block(buf, cut)
            try:
                yield blk
            finally:
                blk.release()
            rest = n - cut
            if rest:
                buf[:rest] = buf[cut:n]
            carry = rest
            if not got:
                return


__all__ = [
    "CONTAINERS",
    "Block",
    "CaptureLog",
    "Message",
    "capture_line",
    "check_container",
    "detect_container",
    "envelope_prefix",
    "iter_blocks",
    "iter_messages",
    "open_capture",
    "topic_matches",
    "write_capture",
]
