"""``rtls-eval``: the command-line interface (typer + rich).

Thin by design: it parses arguments, calls :func:`rtls_eval.pipeline.evaluate` and the
writers, and renders with rich. Exit codes: 0 success, 1 bad input or failed check,
2 usage error (typer).
"""

from __future__ import annotations

import contextlib
import sys
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Annotated, Any

import pandas as pd
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from rtls_eval import __version__
from rtls_eval.exceptions import RtlsEvalError

app = typer.Typer(
    name="rtls-eval",
    help="Evaluate and model the accuracy of real-time locating systems (UWB, camera vision).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
out_console = Console(width=None if sys.stdout.isatty() else 120)
err_console = Console(stderr=True, soft_wrap=True)


class _State:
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
    _State.debug = debug


@contextlib.contextmanager
def _progress(quiet: bool) -> Iterator[Callable[..., None]]:
    """A rich progress display on stderr; ``say(msg)`` starts a step, ``say(msg, done,
    total)`` advances a bar. Silent when quiet or when stderr is not a terminal."""
    if quiet or not err_console.is_terminal:
        yield lambda *_a: None
        return
    from rich.progress import (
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
    from rtls_eval.tables import _fmt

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
        t.add_row(escape(str(idx)), *[_fmt(v, d) for v in row])
    return t


def print_tables(result: Any) -> None:
    """Tables 3-6 of a result on stdout."""
    from rtls_eval.tables import table3, table4, table5, table6

    name = result.campaign.name
    out_console.print(rich_table(table3(result), f"Table 3 — {name} [cm]"))
    if any(c.gamma is not None for c in result.configurations):
        t4 = table4(result)
        out_console.print(rich_table(t4, "Table 4 — Gamma models (β in cm; GOF = MSE of CDFs)",
                                     decimals={"GOF": -1, "n": 0}, default=2))
        t5 = table5(result)
        t5.index = [f"{a} {b}" for a, b in t5.index]
        out_console.print(rich_table(t5, "Table 5 — experimental vs model percentiles [cm]"))
        t6 = table6(result)
        if t6 is not None:
            out_console.print(rich_table(t6, "Table 6 — safety margins [m]", default=2,
                                         short=False))


@app.command()
def fit(
    campaign: Annotated[Path | None, typer.Argument(
        help="Campaign manifest (TOML). Default: the bundled sample campaign.")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("results"),
    json_out: Annotated[bool, typer.Option("--json", help="Print results.json to stdout.")]
    = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    levels: Annotated[list[float] | None, typer.Option(
        "--levels", help="Extra Table 5 levels [%] (repeatable); 90 and 99.9 always.")] = None,
    bootstrap: Annotated[int, typer.Option(help="Bootstrap resamples (0: no intervals).")]
    = 1000,
    bootstrap_method: Annotated[str, typer.Option(
        help="block (GT points / time blocks) or iid.")] = "block",
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap.")] = 0,
    models: Annotated[bool, typer.Option("--models/--no-models",
                                         help="Fit error models (Tables 4-6).")] = True,
    compare: Annotated[bool, typer.Option("--compare/--no-compare",
                                          help="Model comparison tables.")] = True,
) -> None:
    """Evaluate a campaign: align, compute errors, fit models, print Tables 3-6, write DIR/."""
    from rtls_eval.exceptions import InputError
    from rtls_eval.io.results import dumps, results_document, write_results
    from rtls_eval.pipeline import DEFAULT_LEVELS, evaluate
    from rtls_eval.sample import sample_manifest

    if bootstrap_method not in ("block", "iid"):
        raise InputError(f"unknown bootstrap method {bootstrap_method!r}; allowed: block, iid",
                         field="--bootstrap-method")
    lv = tuple(sorted({*DEFAULT_LEVELS, *(levels or [])}, reverse=True))
    for x in lv:
        if not 0 < x < 100:
            raise InputError(f"level {x} is not a percentage in (0, 100)", field="--levels")
    manifest = campaign if campaign is not None else sample_manifest()
    with _progress(quiet or json_out) as say, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = evaluate(manifest, models=models, levels=lv, bootstrap=bootstrap,
                          bootstrap_method=bootstrap_method, compare=compare, seed=seed,
                          progress=say)
        say("writing results")
        write_results(result, out)
    if json_out:
        sys.stdout.buffer.write(dumps(results_document(result)))
        return
    for w in caught:
        err_console.print(f"[yellow]warning:[/] {escape(str(w.message))}", highlight=False)
    print_tables(result)
    for c in result.configurations:
        if c.excluded:
            out_console.print(f"  {c.name}: {c.n} samples used; not used: "
                              + ", ".join(f"{k}={v}" for k, v in c.excluded.items()),
                              highlight=False)
    out_console.print(f"results written to {out}/ (results.json, models.json, tables/, "
                      "errors/)", highlight=False)


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder to write.")] = Path("sample"),
    seed: Annotated[int, typer.Option(help="Random seed.")] = 20240612,
    dwell_s: Annotated[float, typer.Option(help="Time on each static point [s].")] = 30.0,
    fmt: Annotated[str, typer.Option("--format", help="csv or parquet.")] = "csv",
) -> None:
    """Write a simulated campaign like the paper's lab (the bundled sample by default)."""
    from rtls_eval.exceptions import InputError
    from rtls_eval.simulate import SimulationSettings, simulate_campaign

    if fmt not in ("csv", "parquet"):
        raise InputError(f"unknown format {fmt!r}; allowed: csv, parquet", field="--format")
    manifest = simulate_campaign(out, settings=SimulationSettings(seed=seed, dwell_s=dwell_s),
                                 fmt=fmt)
    out_console.print(f"wrote {manifest}", highlight=False)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: runs the app, turning rtls_eval errors into exit 1.

    Usage errors are handled by typer (exit 2); an :class:`RtlsEvalError` prints one line
    (the traceback too with ``--debug``) and exits 1.
    """
    try:
        app(args=argv, prog_name="rtls-eval")
    except RtlsEvalError as exc:
        if _State.debug:
            traceback.print_exc()
        err_console.print(f"[red]error:[/] {escape(str(exc))}", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
