"""The ``rtls-eval`` app, its consoles and rendering helpers; it imports no command.

Each command module of :mod:`rtls_eval.cli` registers its commands on :data:`app` (the
pattern of spaCy's CLI); :func:`rtls_eval.cli.main` imports them all and runs the app.
Exit codes: 0 success, 1 bad input or failed check, 2 usage error (typer).

This module and the command modules import only typer and rich at the top, so that
``--help`` answers in a tenth of a second; the library is imported when a command runs.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from rtls_eval._version import __version__
from rtls_eval.exceptions import InputError, Terminated

if TYPE_CHECKING:
    import pandas as pd

    from rtls_eval.results import CampaignResult


class _Root(TyperGroup):
    """The root command: Ctrl-C is exit 130 with one line (outputs are staged, so nothing
    partial stays), and a damaged input that reaches the CLI is a one-line error."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except Terminated:
            err_console.print("[red]terminated[/] (SIGTERM, exit 143): outputs of this run "
                              "are kept only when complete", highlight=False)
            raise typer.Exit(EXIT_TERMINATED) from None
        except KeyboardInterrupt:
            err_console.print("[red]interrupted[/] (exit 130): outputs of this run are kept "
                              "only when complete", highlight=False)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except EOFError:
            raise InputError("an input ended early (a truncated gzip or capture?)") from None


def checked(parse: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """A typer callback: ``parse`` the option's value with the library's own check; its
    InputError becomes a usage error (exit 2) naming the option."""

    def callback(value: Any) -> Any:
        if value is None or value == []:
            return value
        try:
            parse(value)
        except InputError as exc:
            raise typer.BadParameter(exc.detail) from None
        return value

    return callback


#: Exit codes of every command (README, "Exit status").
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143

app = typer.Typer(
    cls=_Root,
    name="rtls-eval",
    help="Evaluate and model the accuracy of real-time locating systems (UWB, camera vision).",
    no_args_is_help=True,
    add_completion=True,
    rich_markup_mode=None,  # help texts are plain: units like [s] and [m] stay visible
    pretty_exceptions_enable=False,
)
out_console = Console(width=None if sys.stdout.isatty() else 120)
err_console = Console(stderr=True, soft_wrap=True)


class State:
    """Options of the root command that the entry point reads."""

    debug = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"rtls-eval {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    State.debug = debug


@contextlib.contextmanager
def progress(quiet: bool) -> Iterator[Callable[..., None]]:
    """A rich progress display on stderr; ``say(msg)`` starts a step, ``say(msg, done,
    total)`` advances a bar. Silent when quiet or when stderr is not a terminal."""
    if quiet or not err_console.is_terminal:
        yield lambda *_a: None
        return
    from rich.progress import (  # only for a terminal
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
    )

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), console=err_console,
                  transient=True) as prog:
        task = prog.add_task("starting", total=None)

        def say(msg: str, done: int | None = None, total: int | None = None) -> None:
            prog.update(task, description=msg, completed=done or 0, total=total)

        yield say


#: Short scenario headings for the terminal (the files keep the paper's full headings).
_SHORT = {"Static Scenario": "Static", "Mobile Scenario": "Mobile",
          "Run-time Safety (CV vs. UWB)": "CV vs. UWB"}


def rich_table(df: pd.DataFrame, title: str, decimals: Mapping[str, int] | None = None,
               default: int = 0, short: bool = True) -> Table:
    """A rich table of a (scenario, label) columned frame; ``decimals`` per row label."""
    from rtls_eval.output.tables import fmt_cell

    t = Table(title=escape(title), title_justify="left", show_lines=False)
    t.add_column("", no_wrap=True)
    for c in df.columns:
        if isinstance(c, tuple):
            head = f"{_SHORT.get(c[0], c[0]) if short else c[0]}\n{c[1]}"
        else:
            head = str(c)
        t.add_column(escape(head), justify="right", overflow="fold")
    dec = decimals or {}
    for idx, row in zip(df.index, df.to_numpy(), strict=True):
        d = dec.get(str(idx), default)
        t.add_row(escape(str(idx)), *[fmt_cell(v, d) for v in row])
    return t


def print_tables(result: CampaignResult) -> None:
    """Tables 3-6 of a result on stdout, the model comparison, the detection tables and
    what was registered (built from the result's results.json document, as the files and
    the report are)."""
    from rtls_eval.output.tables import (
        detection_columns,
        document,
        table3,
        table4,
        table5,
        table5_notes,
        table6,
        table6_notes,
    )

    doc = document(result)
    name = result.campaign.name
    out_console.print(rich_table(table3(doc), f"Table 3 — {name} [cm]"))
    if any(c.gamma is not None for c in result.configurations):
        t4 = table4(doc)
        out_console.print(rich_table(t4, "Table 4 — Gamma models (β in cm; GOF = MSE of CDFs)",
                                     decimals={"GOF": -1, "n": 0}, default=2))
        t5 = table5(doc)
        t5.index = [f"{a} {b}" for a, b in t5.index]
        out_console.print(rich_table(t5, "Table 5 — experimental vs model percentiles [cm]"))
        for n in table5_notes(doc):
            out_console.print(f"  † {escape(n)}", highlight=False)
        t6 = table6(doc)
        if t6 is not None:
            out_console.print(rich_table(t6, "Table 6 — safety margins [m]", default=2,
                                         short=False))
            for n in table6_notes(doc):
                out_console.print(f"  † {escape(n)}", highlight=False)
    ranked = [c for c in result.configurations if c.models]
    if ranked:
        t = Table(title="Model comparison: rank (Δ of the criterion; aic_eff = AIC with the "
                        "log-likelihood scaled to n_eff)", title_justify="left")
        t.add_column("")
        for c in ranked:
            t.add_column(escape(c.label), justify="left")
        depth = max(len(c.models) for c in ranked)
        for k in range(depth):
            cells = []
            for c in ranked:
                if k >= len(c.models):
                    cells.append("")
                    continue
                m = c.models[k]
                crit = [x.aic_eff for x in c.models] if math.isfinite(m.aic_eff) else [
                    x.aic for x in c.models]
                cells.append(f"{m.family} ({crit[k] - min(crit):+.1f})")
            t.add_row(f"{k + 1}", *cells)
        t.add_row("criterion", *["aic_eff" if math.isfinite(c.models[0].aic_eff) else "aic"
                                  for c in ranked])
        out_console.print(t)
    print_detection(detection_columns(doc))
    print_registration(result.registration)


def print_detection(columns: Sequence[tuple[str, Mapping[str, Any]]]) -> None:
    """The detection table (CLEAR-MOD, and the tracking metrics where computable), one
    column per detection block of results.json (a configuration or a pool); a table per
    gate list; what is not computable and why."""
    from rtls_eval.output.tables import (  # the library: when a command prints
        DETECTION_DECIMALS,
        detection_table,
        gate_table,
        not_computable_notes,
    )

    if not columns:
        return
    out_console.print(rich_table(detection_table(columns),
                                 "Detection (CLEAR-MOD; tracking metrics with track ids)",
                                 decimals=DETECTION_DECIMALS))
    for label, block in columns:
        g = gate_table(block)
        if g is not None:
            out_console.print(rich_frame(g, f"{label} at each gate"))
        for note in not_computable_notes(label, block):
            out_console.print(escape(note), highlight=False)


def rich_frame(df: pd.DataFrame, title: str) -> Table:
    """A rich table of a plain frame, decimals by column (:data:`GATE_DECIMALS`)."""
    from rtls_eval.output.tables import GATE_DECIMALS, fmt_cell

    t = Table(title=escape(title), title_justify="left")
    for c in df.columns:
        t.add_column(escape(str(c)), justify="right")
    for row in df.itertuples(index=False):
        t.add_row(*[fmt_cell(v, GATE_DECIMALS.get(str(c), 3))
                    for c, v in zip(df.columns, row, strict=True)])
    return t


def print_registration(reg: Mapping[str, Any]) -> None:
    """What was estimated before evaluating (clock offsets, frame transforms)."""
    from rtls_eval.output.tables import registration_lines

    for line, flags in registration_lines(reg):
        out_console.print(escape(line), highlight=False)
        for flag in flags:
            out_console.print(f"  † {escape(flag)}", highlight=False)


class LogLevel(enum.StrEnum):
    """``--log-level`` of the run-time commands."""

    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"


class LogFormat(enum.StrEnum):
    """``--log-format``: one text line, or one JSON object, per event."""

    text = "text"
    json = "json"


LogLevelOpt = Annotated[LogLevel | None, typer.Option(
    "--log-level", help="Log connection events and a count line every minute on stderr at "
                        "this level (default: info when stderr is not a terminal, e.g. "
                        "under systemd or in a container; off under the live view).")]
LogFormatOpt = Annotated[LogFormat, typer.Option(
    "--log-format", help="text, or json (one object per line, for log collectors).")]

#: Attributes every logging.LogRecord has (the rest are a message's extra fields).
_RECORD_FIELDS = frozenset(vars(logging.makeLogRecord({}))) | {"message", "asctime"}


class JsonLogFormatter(logging.Formatter):
    """One JSON object per line: time (UTC, ISO 8601), level, logger, message, extras."""

    def format(self, record: logging.LogRecord) -> str:
        from rtls_eval.output.writers import dumps

        doc: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(
                timespec="milliseconds"),
            "level": record.levelname.lower(), "logger": record.name,
            "message": record.getMessage()}
        doc.update({k: v for k, v in vars(record).items() if k not in _RECORD_FIELDS})
        return dumps(doc).decode().replace("\n", " ").strip()


class _StderrHandler(logging.StreamHandler):
    """A stream handler writing to whatever ``sys.stderr`` is when a record is emitted (a
    command run in-process, as the tests and notebooks do, must not keep the stream that
    was current at its start: it may be closed by then)."""

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


def setup_logging(level: LogLevel | None, fmt: LogFormat) -> bool:
    """Send the ``rtls_eval`` loggers to stderr; returns whether logging is on (then the
    live terminal view is off, so the two never interleave)."""
    if level is None and err_console.is_terminal:
        return False
    lg = logging.getLogger("rtls_eval")
    for h in list(lg.handlers):
        lg.removeHandler(h)
    handler = _StderrHandler()
    handler.setFormatter(JsonLogFormatter() if fmt is LogFormat.json else logging.Formatter(
        "%(asctime)s %(levelname)s %(name)s: %(message)s"))
    lg.addHandler(handler)
    lg.setLevel((level or LogLevel.info).value.upper())
    lg.propagate = False
    return True


def report_fatal(message: str) -> bool:
    """Log the error that ends the run as the logs are written (one JSON object under
    ``--log-format json``), so that a log shipper sees the line it most needs; False when
    the run logs as text or not at all (the caller prints ``error: ...``)."""
    lg = logging.getLogger("rtls_eval")
    if not any(isinstance(h.formatter, JsonLogFormatter) for h in lg.handlers):
        return False
    lg.error("error: %s", message, extra={"event": "fatal"})
    return True


#: The ``--json`` option of every command that produces results.
JsonOut = Annotated[bool, typer.Option(
    "--json", help="Print the result as JSON on stdout (and nothing else there).")]


def emit_json(doc: Any) -> None:
    """Write ``doc`` as JSON to stdout (the only thing a ``--json`` command prints there)."""
    from rtls_eval.output.writers import dumps

    sys.stdout.buffer.write(dumps(doc))
    sys.stdout.flush()


def print_warnings(messages: list[str]) -> None:
    """Warnings on stderr, one line each."""
    for m in messages:
        err_console.print(f"[yellow]warning:[/] {escape(m)}", highlight=False)
