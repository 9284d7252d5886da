"""``rtls-eval record | replay | convert``: the MQTT commands (registered on the main app)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from rtls_eval.cli import app, err_console, out_console
from rtls_eval.exceptions import InputError
from rtls_eval.mqtt import PASSWORD_ENV, BrokerConfig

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
    for name, p in (("--cafile", cafile), ("--cert", cert), ("--key", key)):
        if p is not None and not p.is_file():
            raise InputError("file not found", path=p, field=name)
    return BrokerConfig.parse(broker, username=username, password=password,
                              cafile=None if cafile is None else str(cafile),
                              certfile=None if cert is None else str(cert),
                              keyfile=None if key is None else str(key))


def _status_table(rec: Any) -> Table:
    s = rec.stats
    el = max(time.monotonic() - s.started, 1e-9)
    t = Table(title=f"recording {escape(str(rec.out))} from {escape(rec.cfg.describe())}",
              title_justify="left")
    t.add_column("topic")
    t.add_column("messages", justify="right")
    t.add_column("msg/s", justify="right")
    prev = getattr(rec, "_prev_counts", {})
    dt = max(time.monotonic() - getattr(rec, "_prev_t", s.started), 1e-9)
    for topic, n in sorted(s.per_topic.items()):
        t.add_row(escape(topic), f"{n:,}", f"{(n - prev.get(topic, 0)) / dt:,.0f}")
    rec._prev_counts = dict(s.per_topic)
    rec._prev_t = time.monotonic()
    state = "[green]connected[/]" if s.connected else "[red]disconnected[/]"
    t.caption = (f"{state} · {s.messages:,} messages · {s.bytes / 1e6:,.1f} MB · "
                 f"{s.messages / el:,.0f} msg/s mean · reconnects {s.reconnects}"
                 + (f" · {escape(s.last_error)}" if s.last_error and not s.connected else ""))
    return t


@app.command()
def record(
    topic: Annotated[list[str], typer.Option("--topic", "-t",
                                             help="Topic filter (repeatable).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Capture file (JSONL, appended).")],
    broker: Broker = "127.0.0.1:1883",
    qos: Annotated[int, typer.Option(help="Subscription QoS.")] = 1,
    client_id: Annotated[str | None, typer.Option(
        help="Client id of the persistent session (default: host and capture name).")] = None,
    clean_session: Annotated[bool, typer.Option(
        "--clean-session", help="Drop what the broker kept for this client.")] = False,
    fsync_interval: Annotated[float, typer.Option(
        help="Seconds between fsyncs of the capture (0: every message).")] = 1.0,
    duration: Annotated[float | None, typer.Option(help="Stop after SECONDS.")] = None,
    count: Annotated[int | None, typer.Option(
        help="Stop after N messages (a few in flight may follow).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live status.")] = False,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
) -> None:
    """Record MQTT messages to a capture (Ctrl-C stops cleanly)."""
    import signal

    from rtls_eval.mqtt import Recorder

    cfg = _cfg(broker, username, password, cafile, cert, key)
    rec = Recorder(cfg, topic, out, qos=qos, client_id=client_id, clean_session=clean_session,
                   fsync_interval=fsync_interval, max_count=count)

    def on_term(signum: int, frame: Any) -> None:
        rec.done.set()

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        if quiet or not err_console.is_terminal:
            stats = rec.run(duration=duration)
        else:
            from rich.live import Live

            with Live(_status_table(rec), console=err_console, refresh_per_second=4,
                      transient=False) as live:
                stats = rec.run(duration=duration,
                                on_tick=lambda r: live.update(_status_table(r)))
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
    speed: Annotated[str, typer.Option(
        help="Time scale of the original timing, or 'max'.")] = "1.0",
    topic_prefix: Annotated[str, typer.Option(help="Prefix added to every topic.")] = "",
    topic: Annotated[str | None, typer.Option(
        help="Topic for captures without topics (mosquitto_sub without -v).")] = None,
    qos: Annotated[int | None, typer.Option(
        help="Publish QoS (default: as recorded, at least 1).")] = None,
    retain: Annotated[bool, typer.Option("--retain", help="Keep recorded retain flags.")]
    = False,
    container: Annotated[str | None, typer.Option(help="Capture container (default: detect).")]
    = None,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
) -> None:
    """Republish a capture with its original timing (or as fast as possible)."""
    from rtls_eval.mqtt import replay as do_replay

    cfg = _cfg(broker, username, password, cafile, cert, key)
    if speed == "max":
        sp: float | None = None
    else:
        try:
            sp = float(speed)
        except ValueError:
            raise InputError(f"speed {speed!r} is neither a number nor 'max'",
                             field="--speed") from None
        if not sp > 0:
            raise InputError("speed must be > 0", field="--speed")
    st = do_replay(capture, cfg, speed=sp, topic_prefix=topic_prefix, topic=topic, qos=qos,
                   retain=retain, container=container)
    out_console.print(f"replayed {st.messages:,} messages ({st.span_s:,.1f} s of capture) in "
                      f"{st.seconds:,.1f} s to {cfg.describe()}", highlight=False)
    if st.skipped:
        out_console.print("  not replayed: " + ", ".join(f"{k}={v}" for k, v in
                                                           st.skipped.items()), highlight=False)


@app.command()
def convert(
    capture: Annotated[Path, typer.Argument(help="Capture (any container, gzip allowed).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="positions .parquet or .csv")],
    kind: Annotated[str, typer.Option(help="pozyx, cv, or auto (both, as found).")] = "auto",
    tags: Annotated[list[str] | None, typer.Option("--tag", help="Keep this tag (repeatable).")]
    = None,
    cameras: Annotated[list[str] | None, typer.Option(
        "--camera", help="Keep this camera (repeatable).")] = None,
    container: Annotated[str | None, typer.Option(help="Capture container (default: detect).")]
    = None,
    strict: Annotated[bool, typer.Option("--strict", help="Fail on the first bad line.")]
    = False,
) -> None:
    """Convert an MQTT capture to canonical positions (Parquet or CSV)."""
    from rtls_eval.io.convert import convert_capture

    if out.suffix.lower() not in (".parquet", ".pq", ".csv"):
        raise InputError("output must end in .parquet or .csv", path=out, field="--out")
    df, metas = convert_capture(capture, kind=kind, tags=tags, cameras=cameras,
                                container=container, strict=strict)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".csv":
        df.to_csv(out, index=False, float_format="%.17g")
    else:
        df.to_parquet(out, index=False)
    for meta in metas:
        _print_meta(meta)
    out_console.print(f"wrote {len(df):,} positions to {out}", highlight=False)


def _print_meta(meta: Any) -> None:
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
    confirm_frames: Annotated[int, typer.Option(
        help="Consecutive frames that raise or clear a hazard.")] = 3,
    status_interval: Annotated[float, typer.Option(help="Seconds between status messages.")]
    = 1.0,
    duration: Annotated[float | None, typer.Option(help="Stop after SECONDS.")] = None,
    persistent_session: Annotated[bool, typer.Option(
        help="Keep a broker session (and its backlog) across reconnects.")] = False,
    client_id: Annotated[str, typer.Option(help="Client id.")] = "",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live view.")] = False,
    username: Username = None, password: Password = None, cafile: CaFile = None,
    cert: CertFile = None, key: KeyFile = None,
) -> None:
    """Run-time safety monitor: CV persons without a UWB tag raise hazard alerts."""
    import signal

    from rtls_eval.monitor import Monitor, SafetyEngine
    from rtls_eval.safety import MonitorSettings, margins_from_results

    cfg = _cfg(broker, username, password, cafile, cert, key)
    m = margins_from_results(margins)
    try:
        engine = SafetyEngine(m, MonitorSettings(level=level, speed_mobile_m_s=speed_mobile),
                              confirm_frames=confirm_frames)
    except KeyError as exc:
        raise InputError(str(exc).strip('"'), path=margins, field="--level") from None
    mon = Monitor(cfg, engine, uwb_topics=uwb_topic or ("tags", "tags/+"),
                  cv_topics=cv_topic or ("cv/+/detections",), alerts_topic=alerts_topic,
                  status_interval=status_interval, client_id=client_id,
                  persistent_session=persistent_session)
    old = signal.signal(signal.SIGTERM, lambda *_: mon.done.set())
    out_console.print(
        f"monitoring {cfg.describe()}: thresholds static {m.thresholds['static']:.2f} m, "
        f"mobile {m.thresholds['mobile']:.2f} m; hazard radius at {level:g}%: static "
        f"{m.hazard['static'][level]:.2f} m, mobile {m.hazard['mobile'][level]:.2f} m; "
        f"alerts on {alerts_topic}", highlight=False)
    try:
        if quiet or not err_console.is_terminal:
            stats = mon.run(duration=duration)
        else:
            from rich.live import Live

            with Live(console=err_console, refresh_per_second=4) as live:
                stats = mon.run(duration=duration,
                                on_status=lambda st: live.update(_monitor_view(st, cfg)))
    finally:
        signal.signal(signal.SIGTERM, old)
    out_console.print(f"monitored {stats.uwb_messages:,} UWB and {stats.cv_messages:,} CV "
                      f"messages; {stats.alerts} alert(s); reconnects {stats.reconnects}",
                      highlight=False)


@app.command()
def ingest(
    campaign: Annotated[Path, typer.Argument(help="Campaign manifest (TOML).")],
    store: Annotated[Path, typer.Option("--store", help="Store folder (created).")],
) -> None:
    """Convert a campaign's sources into a Parquet store (incremental) for --engine dask."""
    from rtls_eval.store import ingest as do_ingest

    rep = do_ingest(campaign, store)
    for name in sorted({*rep.added, *rep.unchanged}):
        new, old = rep.added.get(name, []), rep.unchanged.get(name, [])
        sk = rep.skipped.get(name, {})
        out_console.print(
            f"{name}: {len(new)} file(s) added ({rep.rows.get(name, 0):,} positions), "
            f"{len(old)} already in the store"
            + (f"; not stored: {', '.join(f'{k}={v}' for k, v in sk.items())}" if sk else ""),
            highlight=False)
    out_console.print(f"wrote {rep.parts} Parquet part(s); manifest {rep.manifest} "
                      f"(rtls-eval fit {rep.manifest} --engine dask)", highlight=False)
