"""``rtls-eval record | replay | convert | monitor``: the MQTT commands.

paho-mqtt and the library are imported inside each command, so that ``--help`` is built
from this module alone.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from rtls_eval.choices import PASSWORD_ENV, CaptureKind
from rtls_eval.cli._app import (
    JsonOut,
    LogFormat,
    LogFormatOpt,
    LogLevelOpt,
    app,
    checked,
    emit_json,
    err_console,
    out_console,
    setup_logging,
)
from rtls_eval.exceptions import InputError

if TYPE_CHECKING:
    from rtls_eval.io.meta import ReadMeta
    from rtls_eval.live.mqtt import BrokerConfig, Recorder, RecordStats

Broker = Annotated[str, typer.Option("--broker", "-b",
                                     help="Broker HOST[:PORT] (mqtts://HOST for TLS).")]
Username = Annotated[str | None, typer.Option("--username", "-u", help="Broker user.")]
Password = Annotated[str | None, typer.Option(
    "--password", envvar=PASSWORD_ENV, show_envvar=True,
    help="Broker password (better: the environment variable).")]
CaFile = Annotated[Path | None, typer.Option("--cafile", help="TLS: CA certificates (PEM).")]
CertFile = Annotated[Path | None, typer.Option("--cert", help="TLS: client certificate.")]
KeyFile = Annotated[Path | None, typer.Option("--key", help="TLS: client key.")]


def _cfg(broker: str, username: str | None, password: str | None, cafile: Path | None,
         cert: Path | None, key: Path | None) -> BrokerConfig:
    from rtls_eval.live.mqtt import BrokerConfig  # paho-mqtt: when a command runs

    for name, p in (("--cafile", cafile), ("--cert", cert), ("--key", key)):
        if p is not None and not p.is_file():
            raise InputError("file not found", path=p, field=name)
    return BrokerConfig.parse(broker, username=username, password=password,
                              cafile=None if cafile is None else str(cafile),
                              certfile=None if cert is None else str(cert),
                              keyfile=None if key is None else str(key))


def _speed(value: str) -> float | None:
    """``--speed`` checked by the replay's own parser."""
    from rtls_eval.live import mqtt

    return mqtt.parse_speed(value)


class _StatusView:
    """The live status of a recording: per-topic counts and rates since the last view."""

    def __init__(self) -> None:
        self.prev: dict[str, int] = {}
        self.prev_t: float | None = None

    def __call__(self, rec: Recorder) -> Table:
        s = rec.stats
        now = time.monotonic()
        el = max(now - s.started, 1e-9)
        dt = max(now - (self.prev_t if self.prev_t is not None else s.started), 1e-9)
        t = Table(title=f"recording {escape(str(rec.out))} from {escape(rec.cfg.describe())}",
                  title_justify="left")
        t.add_column("topic")
        t.add_column("messages", justify="right")
        t.add_column("msg/s", justify="right")
        for topic, n in sorted(s.per_topic.items()):
            t.add_row(escape(topic), f"{n:,}", f"{(n - self.prev.get(topic, 0)) / dt:,.0f}")
        self.prev, self.prev_t = dict(s.per_topic), now
        return self._caption(t, s, el)

    @staticmethod
    def _caption(t: Table, s: RecordStats, el: float) -> Table:
        state = "[green]connected[/]" if s.connected else "[red]disconnected[/]"
        t.caption = (f"{state} · {s.messages:,} messages · {s.bytes / 1e6:,.1f} MB · "
                     f"{s.messages / el:,.0f} msg/s mean · reconnects {s.reconnects}"
                     + (f" · {escape(s.last_error)}" if s.last_error and not s.connected
                        else ""))
        return t


@app.command()
def record(
    topic: Annotated[list[str], typer.Option("--topic", "-t",
                                             help="Topic filter (repeatable).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Capture file (JSONL, appended).")],
    broker: Broker = "127.0.0.1:1883",
    qos: Annotated[int, typer.Option(min=0, max=2, help="Subscription QoS.")] = 1,
    client_id: Annotated[str | None, typer.Option(
        help="Client id of the persistent session (default: host and capture name).")] = None,
    clean_session: Annotated[bool, typer.Option(
        "--clean-session", help="Drop what the broker kept for this client.")] = False,
    fsync_interval: Annotated[float, typer.Option(min=0.0,
        help="Seconds between fsyncs of the capture (0: every message).")] = 1.0,
    duration: Annotated[float | None, typer.Option(min=0.0, help="Stop after SECONDS.")]
    = None,
    count: Annotated[int | None, typer.Option(min=1,
        help="Stop after N messages (a few in flight may follow).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live status.")] = False,
    log_level: LogLevelOpt = None, log_format: LogFormatOpt = LogFormat.text,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
) -> None:
    """Record MQTT messages to a capture (Ctrl-C stops cleanly)."""
    from rtls_eval.live.mqtt import Recorder

    cfg = _cfg(broker, username, password, cafile, cert, key)
    rec = Recorder(cfg, topic, out, qos=qos, client_id=client_id, clean_session=clean_session,
                   fsync_interval=fsync_interval, max_count=count)

    def on_term(signum: int, frame: Any) -> None:
        rec.done.set()

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        if setup_logging(log_level, log_format) or quiet or not err_console.is_terminal:
            stats = rec.run(duration=duration)
        else:
            from rich.live import Live  # only for a live terminal view

            view = _StatusView()
            with Live(view(rec), console=err_console, refresh_per_second=4,
                      transient=False) as live:
                stats = rec.run(duration=duration, on_tick=lambda r: live.update(view(r)))
    finally:
        signal.signal(signal.SIGTERM, old)
    el = time.monotonic() - stats.started
    out_console.print(
        f"recorded {stats.messages:,} messages ({stats.bytes / 1e6:,.2f} MB) to {out} in "
        f"{el:,.1f} s; reconnects {stats.reconnects}"
        + (f"; {stats.non_json} non-JSON payload(s) stored as base64" if stats.non_json
           else ""), highlight=False)


@app.command()
def replay(
    capture: Annotated[Path, typer.Argument(help="Capture (any container).")],
    broker: Broker = "127.0.0.1:1883",
    speed: Annotated[str, typer.Option(callback=checked(_speed),
        help="Time scale of the original timing, or 'max'.")] = "1.0",
    topic_prefix: Annotated[str, typer.Option(help="Prefix added to every topic.")] = "",
    topic: Annotated[str | None, typer.Option(
        help="Topic for captures without topics (mosquitto_sub without -v).")] = None,
    qos: Annotated[int | None, typer.Option(min=0, max=2,
        help="Publish QoS (default: as recorded, at least 1).")] = None,
    retain: Annotated[bool, typer.Option("--retain", help="Keep recorded retain flags.")]
    = False,
    container: Annotated[str | None, typer.Option(help="Capture container (default: detect).")]
    = None,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
    log_level: LogLevelOpt = None, log_format: LogFormatOpt = LogFormat.text,
) -> None:
    """Republish a capture with its original timing (or as fast as possible)."""
    from rtls_eval.live import mqtt

    setup_logging(log_level, log_format)
    cfg = _cfg(broker, username, password, cafile, cert, key)
    st = mqtt.replay(capture, cfg, speed=mqtt.parse_speed(speed), topic_prefix=topic_prefix,
                     topic=topic, qos=qos, retain=retain, container=container)
    out_console.print(f"replayed {st.messages:,} messages ({st.span_s:,.1f} s of capture) in "
                      f"{st.seconds:,.1f} s to {cfg.describe()}", highlight=False)
    if st.skipped:
        out_console.print("  not replayed: " + ", ".join(f"{k}={v}" for k, v in
                                                           st.skipped.items()), highlight=False)


@app.command()
def convert(
    capture: Annotated[Path, typer.Argument(help="Capture (any container, gzip allowed).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="positions .parquet or .csv")],
    kind: Annotated[CaptureKind, typer.Option(help="pozyx, cv, or auto (both, as found).")]
    = CaptureKind.auto,
    tags: Annotated[list[str] | None, typer.Option("--tag", help="Keep this tag (repeatable).")]
    = None,
    cameras: Annotated[list[str] | None, typer.Option(
        "--camera", help="Keep this camera (repeatable).")] = None,
    container: Annotated[str | None, typer.Option(help="Capture container (default: detect).")]
    = None,
    strict: Annotated[bool, typer.Option("--strict", help="Fail on the first bad line.")]
    = False,
    json_out: JsonOut = False,
) -> None:
    """Convert an MQTT capture to canonical positions (Parquet or CSV)."""
    from rtls_eval.output.convert import POSITION_SUFFIXES, convert_capture, write_positions

    if out.suffix.lower() not in POSITION_SUFFIXES:  # before reading a large capture
        raise InputError("output must end in .parquet or .csv", path=out, field="--out")
    df, metas = convert_capture(capture, kind=kind, tags=tags, cameras=cameras,
                                container=container, strict=strict)
    write_positions(df, out)
    if json_out:
        emit_json({"out": str(out), "positions": len(df),
                   "reads": [m.to_dict() for m in metas]})
        return
    for meta in metas:
        _print_meta(meta)
    out_console.print(f"wrote {len(df):,} positions to {out}", highlight=False)


def _print_meta(meta: ReadMeta) -> None:
    d = meta.details
    out_console.print(f"{meta.format}: {d.get('messages', 0):,} messages, {meta.lines_read:,} "
                      f"records, {meta.rows:,} positions", highlight=False)
    probs = d.get("problems", {})
    for reason, n in meta.skipped.items():
        lines = probs.get(reason, {}).get("lines", []) or probs.get(
            f"{reason}_message", {}).get("lines", [])
        where = f" (lines {', '.join(map(str, lines[:5]))}{', ...' if len(lines) > 5 else ''})" \
            if lines else ""
        err_console.print(f"  skipped {reason}: {n:,}{where}", highlight=False)
    for tag, t in d.get("tags", {}).items():
        if t["failed"]:
            out_console.print(f"  tag {tag}: {t['updates']:,} updates, availability "
                              f"{t['availability']:.2%}", highlight=False)


def _floor_view(serve: str, mon: Any, title: str, campaign: Path | None,
                cfg: BrokerConfig) -> Any:
    """Start the live floor view of ``mon`` (``--serve``), titled with the campaign's
    name, and say where it is."""
    from rtls_eval.campaign import load_campaign
    from rtls_eval.exceptions import InputError
    from rtls_eval.live.floor import FloorView, is_loopback, parse_serve, site_layout

    try:
        host, port = parse_serve(serve)
    except ValueError as exc:
        raise InputError(str(exc), field="--serve") from None
    camp = load_campaign(campaign, layout=True) if campaign is not None else None
    try:
        view = FloorView(mon, title=title, site=site_layout(camp), host=host, port=port,
                         broker=cfg.describe())
    except OSError as exc:
        raise InputError(f"cannot listen on {serve}: {exc.strerror or exc}",
                         field="--serve") from None
    view.start()
    out_console.print(f"live floor view on {view.url}", highlight=False)
    if not is_loopback(host):
        err_console.print(f"[yellow]warning:[/] the floor view listens on {escape(host)}, "
                          "beyond this machine, without authentication: anyone who can "
                          "reach it sees the floor", highlight=False)
    return view


def _monitor_view(st: dict[str, Any], cfg: BrokerConfig) -> Table:
    t = Table(title=f"safety monitor on {escape(cfg.describe())}", title_justify="left")
    for col in ("person", "x [m]", "y [m]", "state"):
        t.add_column(col)
    for h in st["active_hazards"]:
        t.add_row(f"[red]{escape(h['person'])}[/]", f"{h['x']:.2f}", f"{h['y']:.2f}",
                  h["state"])
    p99 = st.get("processing_p99_s")
    state = "[green]connected[/]" if st["connected"] else "[red]disconnected[/]"
    t.caption = (f"{state} · tags {st['tags_fresh']}/{st['tags']} · CV tracks {st['tracks']} · "
                 f"hazards raised {st['hazards']} · cleared {st['cleared']} · "
                 f"UWB {st['uwb_messages']:,} / CV {st['cv_messages']:,} messages · "
                 f"malformed {st['malformed']} · reconnects {st['reconnects']}"
                 + (f" · p99 processing {p99 * 1000:.1f} ms" if p99 is not None else ""))
    return t


@app.command()
def monitor(
    margins: Annotated[Path, typer.Option(
        "--margins", help="results.json of a fitted campaign (Table 6 and the thresholds).")],
    broker: Broker = "127.0.0.1:1883",
    uwb_topic: Annotated[list[str] | None, typer.Option(
        "--uwb-topic", help="Pozyx topic filter (repeatable; default tags, tags/+).")] = None,
    cv_topic: Annotated[list[str] | None, typer.Option(
        "--cv-topic", help="CV topic filter (repeatable; default cv/+/detections).")] = None,
    alerts_topic: Annotated[str, typer.Option(
        help="Where alerts go (status on TOPIC/status).")] = "rtls-eval/alerts",
    level: Annotated[float, typer.Option(help="Table 6 level of the radii [%].")] = 99.9,
    speed_mobile: Annotated[float, typer.Option(
        help="Faster than this is the mobile scenario [m/s].")] = 0.3,
    confirm_frames: Annotated[int, typer.Option(min=1,
        help="Consecutive frames that raise or clear a hazard.")] = 3,
    status_interval: Annotated[float, typer.Option(
        min=0.01, help="Seconds between status messages.")]
    = 1.0,
    duration: Annotated[float | None, typer.Option(min=0.0, help="Stop after SECONDS.")]
    = None,
    persistent_session: Annotated[bool, typer.Option(
        help="Keep a broker session (and its backlog) across reconnects.")] = False,
    client_id: Annotated[str, typer.Option(help="Client id.")] = "",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live view.")] = False,
    uwb_qos: Annotated[int, typer.Option(
        min=0, max=1, help="QoS of the UWB subscriptions (0: a lost position is replaced "
                           "by the next; CV is always QoS 1).")] = 0,
    serve: Annotated[str | None, typer.Option(
        "--serve", metavar="HOST:PORT",
        help="Serve the live floor view (one page, updated as messages arrive) at "
             "HOST:PORT (PORT or :PORT: loopback; port 0: a free one).")] = None,
    campaign: Annotated[Path | None, typer.Option(
        "--campaign", help="Campaign manifest whose GT points, camera regions, route and "
                           "anchors the floor view draws.")] = None,
    log_level: LogLevelOpt = None, log_format: LogFormatOpt = LogFormat.text,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
) -> None:
    """Run-time safety monitor: CV persons without a UWB tag raise hazard alerts."""
    from rtls_eval.io.cv import CV_TOPICS
    from rtls_eval.io.pozyx import POZYX_TOPICS
    from rtls_eval.live.monitor import Monitor, SafetyEngine
    from rtls_eval.output.results_json import read_document
    from rtls_eval.safety import MonitorSettings, margins_from_document

    cfg = _cfg(broker, username, password, cafile, cert, key)
    doc = read_document(margins)
    m = margins_from_document(doc, str(margins))
    engine = SafetyEngine(m, MonitorSettings(level=level, speed_mobile_m_s=speed_mobile),
                          confirm_frames=confirm_frames)
    mon = Monitor(cfg, engine, uwb_topics=uwb_topic or POZYX_TOPICS,
                  cv_topics=cv_topic or CV_TOPICS, alerts_topic=alerts_topic,
                  status_interval=status_interval, client_id=client_id,
                  persistent_session=persistent_session, uwb_qos=uwb_qos)
    view = None
    if serve is not None:
        view = _floor_view(serve, mon, str(doc.get("campaign") or margins.name), campaign,
                           cfg)
    old = signal.signal(signal.SIGTERM, lambda *_: mon.done.set())
    out_console.print(
        f"monitoring {cfg.describe()}: thresholds static {m.thresholds['static']:.2f} m, "
        f"mobile {m.thresholds['mobile']:.2f} m; hazard radius at {level:g}%: static "
        f"{m.hazard['static'][level]:.2f} m, mobile {m.hazard['mobile'][level]:.2f} m; "
        f"alerts on {alerts_topic}", highlight=False)
    try:
        if setup_logging(log_level, log_format) or quiet or not err_console.is_terminal:
            stats = mon.run(duration=duration)
        else:
            from rich.live import Live  # only for a live terminal view

            with Live(console=err_console, refresh_per_second=4) as live:
                stats = mon.run(duration=duration,
                                on_status=lambda st: live.update(_monitor_view(st, cfg)))
    finally:
        signal.signal(signal.SIGTERM, old)
        if view is not None:
            view.stop()
    out_console.print(f"monitored {stats.uwb_messages:,} UWB and {stats.cv_messages:,} CV "
                      f"messages ({stats.malformed:,} malformed, not used); "
                      f"{stats.alerts} alert(s); reconnects {stats.reconnects}",
                      highlight=False)
    if stats.malformed:
        err_console.print(f"[yellow]warning:[/] {stats.malformed:,} message(s) could not be "
                          "read (not JSON, NaN literals, missing fields): persons in them "
                          "were not checked", highlight=False)
