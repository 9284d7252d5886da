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
    bootstrap: Annotated[int, typer.Option(
        help="Simulated series (block intervals of walks) or resamples (iid) of the 95% "
             "intervals (0: no intervals).")] = 1000,
    bootstrap_method: Annotated[str, typer.Option(
        help="block (GT points / time batches) or iid.")] = "block",
    seed: Annotated[int, typer.Option(help="Seed of the intervals' random draws.")] = 0,
    models: Annotated[bool, typer.Option("--models/--no-models",
                                         help="Fit error models (Tables 4-6).")] = True,
    compare: Annotated[bool, typer.Option("--compare/--no-compare",
                                          help="Model comparison tables.")] = True,
    figures: Annotated[bool, typer.Option("--figures/--no-figures",
                                          help="Write DIR/figures/*.png.")] = True,
    svg: Annotated[bool, typer.Option("--svg", help="SVG figures too.")] = False,
    engine: Annotated[str, typer.Option(
        help="memory, or dask (a Parquet store from rtls-eval ingest).")] = "memory",
    scheduler: Annotated[str | None, typer.Option(
        help="Dask scheduler address (tcp://HOST:8786); default: a local cluster.")] = None,
    workers: Annotated[int, typer.Option(help="Workers of the local Dask cluster.")] = 2,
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
        if engine == "dask":
            from rtls_eval.engine_dask import evaluate_dask

            result = evaluate_dask(manifest, scheduler=scheduler, workers=workers,
                                   models=models, levels=lv, bootstrap=bootstrap,
                                   bootstrap_method=bootstrap_method, compare=compare,
                                   seed=seed, progress=say)
        elif engine == "memory":
            result = evaluate(manifest, models=models, levels=lv, bootstrap=bootstrap,
                              bootstrap_method=bootstrap_method, compare=compare, seed=seed,
                              progress=say)
        else:
            raise InputError(f"unknown engine {engine!r}; allowed: memory, dask",
                             field="--engine")
        say("writing results")
        write_results(result, out)
        if figures:
            say("drawing figures")
            from rtls_eval.plotting import save_figures

            save_figures(result, out / "figures", svg=svg)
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
    written = "results.json, models.json, tables/" if models else "results.json, tables/"
    if engine == "memory":
        written += ", errors/"
    if figures:
        written += ", figures/"
    out_console.print(f"results written to {out}/ ({written})", highlight=False)


@app.command()
def report(
    campaign: Annotated[Path | None, typer.Argument(
        help="Campaign manifest (default: the bundled sample).")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="HTML file to write.")]
    = Path("report.html"),
    bootstrap: Annotated[int, typer.Option(help="Bootstrap resamples.")] = 1000,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Write one self-contained HTML report: Tables 3-6, figures, exclusions, manifest."""
    from rtls_eval.pipeline import evaluate
    from rtls_eval.report import build_report
    from rtls_eval.sample import sample_manifest

    manifest = campaign if campaign is not None else sample_manifest()
    with _progress(quiet) as say, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = evaluate(manifest, bootstrap=bootstrap, progress=say)
        say("drawing the report")
        text = build_report(result)
    out.write_text(text, encoding="utf-8")
    out_console.print(f"report written to {out} ({len(text) / 1e6:.1f} MB)", highlight=False)


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder to write.")] = Path("sample"),
    seed: Annotated[int, typer.Option(help="Random seed.")] = 20240612,
    dwell_s: Annotated[float, typer.Option(help="Time on each static point [s].")] = 30.0,
    fmt: Annotated[str, typer.Option(
        "--format", help="mqtt (Pozyx and CV captures), csv or parquet.")] = "mqtt",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Write a simulated campaign like the paper's lab (the bundled sample by default)."""
    from rtls_eval.exceptions import InputError
    from rtls_eval.simulate import SimulationSettings, simulate_campaign

    if fmt not in ("mqtt", "csv", "parquet"):
        raise InputError(f"unknown format {fmt!r}; allowed: mqtt, csv, parquet",
                         field="--format")
    with _progress(quiet) as say:
        say("simulating the campaign")
        manifest = simulate_campaign(out, settings=SimulationSettings(seed=seed,
                                                                      dwell_s=dwell_s), fmt=fmt)
    out_console.print(f"wrote {manifest}", highlight=False)


@app.command()
def cameras(
    args: Annotated[list[str], typer.Argument(
        help="CAMPAIGN, or: calibrate CAMPAIGN", metavar="[calibrate] CAMPAIGN")],
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Output folder (report) or calibration JSON (calibrate).")] = None,
    configuration: Annotated[str | None, typer.Option(
        "--configuration", help="Static configuration to use.")] = None,
) -> None:
    """Per-camera accuracy and best-camera selection (paper Algorithm 1, Fig. 11).

    `rtls-eval cameras CAMPAIGN` prints per point each camera's accuracy and the selected
    camera, and the fused CV against the averaging baseline; writes DIR/cameras.csv and
    DIR/fig11_cameras.png. `rtls-eval cameras calibrate CAMPAIGN -o cameras.json` stores
    the calibration that `cameras = "cameras.json"` in a manifest source applies.
    """
    from rtls_eval.exceptions import InputError
    from rtls_eval.pipeline import evaluate_cameras

    if args and args[0] == "calibrate":
        if len(args) != 2:
            raise InputError("usage: rtls-eval cameras calibrate CAMPAIGN -o cameras.json",
                             field="CAMPAIGN")
        ev = evaluate_cameras(Path(args[1]), configuration=configuration)
        target = out or Path("cameras.json")
        target.write_bytes(ev.calibration.to_json())
        out_console.print(f"calibration of {len(ev.calibration.points)} points written to "
                          f"{target}", highlight=False)
        return
    if len(args) != 1:
        raise InputError("usage: rtls-eval cameras CAMPAIGN [-o DIR]", field="CAMPAIGN")
    with _progress(False) as say:
        say("per-camera accuracy and selection")
        ev = evaluate_cameras(Path(args[0]), configuration=configuration)
    tab = ev.table()
    cams = sorted(ev.calibration.stats["camera"].unique())
    t = Table(title=escape(f"Per-camera accuracy — {ev.configuration}: d_avg ± SD [cm] (n)"),
              title_justify="left")
    for col in ("point", *cams, "candidates", "c_best", "reason"):
        t.add_column(col, justify="right" if col in cams else "left")
    for idx, row in tab.iterrows():
        cells = []
        for cam in cams:
            avg, sd, n = row[f"{cam} d_avg [cm]"], row[f"{cam} SD [cm]"], row[f"{cam} n"]
            cells.append("–" if pd.isna(avg) else f"{avg:.1f} ± {sd:.1f} ({int(n)})")
        t.add_row(str(idx), *cells, str(row["candidates"]), str(row["c_best"]),
                  str(row["reason"]))
    out_console.print(t)
    cmp_ = Table(title=escape("Fused CV vs averaging baseline [cm]"), title_justify="left")
    for col in ("", "average", "median", "maximum"):
        cmp_.add_column(col, justify="right")
    for name, st in (("best-camera selection", ev.fused), ("averaging baseline", ev.baseline)):
        cmp_.add_row(name, f"{st.mean * 100:.0f}", f"{st.median * 100:.0f}",
                     f"{st.max * 100:.0f}")
    out_console.print(cmp_)
    c = ev.fusion_counts
    out_console.print(f"frames {c['frames']}: fused {c['fused']}, best camera missing "
                      f"{c['best_camera_missing']}, no candidate {c['no_candidate']}",
                      highlight=False)
    target = out or Path("cameras")
    target.mkdir(parents=True, exist_ok=True)
    tab.to_csv(target / "cameras.csv")
    from rtls_eval.camera import fig11

    ax = fig11(ev)
    ax.figure.tight_layout()
    ax.figure.savefig(target / "fig11_cameras.png", dpi=120)
    out_console.print(f"written to {target}/ (cameras.csv, fig11_cameras.png)",
                      highlight=False)


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option("--out", "-o", help="Reproduction JSON to write.")]
    = Path("reproduction.json"),
    seed: Annotated[int, typer.Option(help="Seed of the LGV simulation.")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Recompute the papers' derivable numbers (for `rtls-eval regress` against
    data/reference/), and list the IEEE Access paper's internal inconsistencies."""
    from rtls_eval.io.results import dumps
    from rtls_eval.regress import paper_consistency
    from rtls_eval.regress import reproduce as do_reproduce

    with _progress(quiet) as say:
        say("reproducing the papers' numbers (LGV simulation)")
        doc = do_reproduce(seed=seed)
    findings = paper_consistency()
    doc["inconsistencies"] = [{"what": f.what, "printed": f.printed, "derived": f.derived,
                               "size": f.size, "unit": f.unit} for f in findings]
    out.write_bytes(dumps(doc))
    t = Table(title="Inconsistencies within the IEEE Access paper", title_justify="left")
    for col in ("where", "printed", "derived", "size"):
        t.add_column(col, justify="left" if col == "where" else "right")
    for f in findings:
        t.add_row(escape(f.what), f"{f.printed:g} {f.unit}", f"{f.derived:.3g} {f.unit}",
                  f"{f.size:+.3g}")
    out_console.print(t)
    out_console.print(f"reproduction written to {out}", highlight=False)


@app.command()
def regress(
    results: Annotated[Path, typer.Argument(
        help="results.json, a reproduction.json, or a campaign manifest (evaluated first).")],
    reference: Annotated[Path | None, typer.Option(
        "--reference", "-r", help="Reference file to compare with.")] = None,
    tolerance: Annotated[str | None, typer.Option(
        help="Override every cell's tolerance: abs=X, rel=X or printed=X.")] = None,
    write_reference: Annotated[Path | None, typer.Option(
        "--write-reference", help="Freeze RESULTS as a reference file instead.")] = None,
    show_all: Annotated[bool, typer.Option("--all", help="List every cell.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Compare results with a reference table; exit 1 on any regression."""
    from rtls_eval import regress as rg
    from rtls_eval.exceptions import InputError
    from rtls_eval.io.results import dumps, results_document

    if results.suffix == ".toml":
        from rtls_eval.pipeline import evaluate

        with _progress(quiet) as say, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            doc = results_document(evaluate(results, progress=say))
    else:
        if not results.is_file():
            raise InputError("results file not found", path=results)
        try:
            import orjson

            doc = orjson.loads(results.read_bytes())
        except ValueError as exc:
            raise InputError(f"not JSON: {exc}", path=results) from None
    tol = rg.parse_tolerance(tolerance) if tolerance else None
    if write_reference is not None:
        ref = rg.write_reference(doc, tolerance=tol)
        write_reference.write_bytes(dumps(ref))
        out_console.print(f"{len(ref['cells'])} cells frozen into {write_reference}",
                          highlight=False)
        return
    if reference is None:
        raise InputError("give --reference REF (or --write-reference REF)", field="--reference")
    rep = rg.regress(doc, rg.load_reference(reference), tolerance=tol)
    t = Table(title=escape(f"Regression against {reference.name}: {rep.title}"),
              title_justify="left")
    for col in ("cell", "reference", "measured", "difference", "tolerance", "status"):
        t.add_column(col, justify="left" if col in ("cell", "status") else "right")
    for c in rep.cells:
        if not show_all and c.status in ("pass", "not compared"):
            continue
        diff = c.difference
        t.add_row(escape(c.id), f"{c.reference:.6g} {c.unit}" if isinstance(
            c.reference, int | float) else str(c.reference),
            "–" if c.measured is None else (f"{c.measured:.6g}" if isinstance(
                c.measured, int | float) else str(c.measured)),
            "–" if diff is None else f"{diff:+.3g}", c.tolerance,
            {"FAIL": "[red]FAIL[/]", "missing": "[red]missing[/]",
             "known": "[yellow]known[/]"}.get(c.status, c.status)
            + (f" ({escape(c.note)})" if c.note and c.status != "not compared" else ""))
    if t.row_count:
        out_console.print(t)
    counts = rep.counts()
    out_console.print(", ".join(f"{k}: {v}" for k, v in sorted(counts.items())),
                      highlight=False)
    if not rep.passed:
        err_console.print(f"[red]regression:[/] {len(rep.failed)} cell(s) outside tolerance",
                          highlight=False)
        raise typer.Exit(1)


lgv_app = typer.Typer(help="LGV-mounted three-anchor UWB localizers (Monica & Ferrari 2020).",
                      no_args_is_help=True)
app.add_typer(lgv_app, name="lgv")


@lgv_app.command("simulate")
def lgv_simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Rounds CSV to write.")]
    = Path("lgv_rounds.csv"),
    rounds: Annotated[int, typer.Option(help="Rounds per position (paper: 100).")] = 100,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Simulate ranging rounds at the 66 evaluation positions (LOS/NLOS, vPeak, dropouts)."""
    from rtls_eval.lgv.evaluate import default_positions
    from rtls_eval.lgv.simulate import simulate_rounds

    df = simulate_rounds(default_positions(), rounds, rng=seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out, index=False)
    out_console.print(f"wrote {len(df)} rounds at {df['position'].nunique()} positions to "
                      f"{out}", highlight=False)


@lgv_app.command("evaluate")
def lgv_evaluate(
    rounds_csv: Annotated[Path | None, typer.Argument(
        help="Rounds with true positions (default: simulate them).")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("lgv"),
    rounds: Annotated[int, typer.Option(help="Rounds per position when simulating.")] = 100,
    seed: Annotated[int, typer.Option(help="Random seed when simulating.")] = 0,
    figures: Annotated[bool, typer.Option("--figures/--no-figures")] = True,
    svg: Annotated[bool, typer.Option("--svg", help="SVG figures too.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the counts as JSON.")]
    = False,
) -> None:
    """The paper's experiment: d_avg per position for both algorithms (and NLLS), counts,
    Figs. 4, 7, 8 and the CRB map."""
    from rtls_eval.io.results import dumps
    from rtls_eval.lgv.evaluate import default_positions, evaluate_rounds
    from rtls_eval.lgv.simulate import simulate_rounds

    with _progress(quiet or json_out) as say:
        if rounds_csv is None:
            say("simulating rounds")
            df = simulate_rounds(default_positions(), rounds, rng=seed)
        else:
            from rtls_eval.io.tabular import read_table
            from rtls_eval.schema import require_columns

            df = read_table(rounds_csv)
            require_columns(df, ("position", "x_true_m", "y_true_m", "r0_m", "r1_m", "r2_m",
                                 "vpeak0", "vpeak1", "vpeak2"), path=str(rounds_csv))
        say("locating")
        ev = evaluate_rounds(df)
        out.mkdir(parents=True, exist_ok=True)
        ev.positions.to_csv(out / "positions.csv", index=False)
        ev.errors.to_csv(out / "errors.csv", index=False)
        (out / "counts.json").write_bytes(dumps(ev.counts))
        if figures:
            say("drawing figures")
            from rtls_eval.lgv.figures import save_all

            save_all(ev, out / "figures", svg=svg)
    if json_out:
        sys.stdout.buffer.write(dumps(ev.counts))
        return
    t = Table(title="LGV localizers: positions by d_avg (of "
              f"{ev.counts['positions']})", title_justify="left")
    for col in ("algorithm", "< 20 cm", "< 40 cm", "> 1 m", "availability"):
        t.add_column(col, justify="right")
    for alg in ("distance", "vpeak", "nlls"):
        c = ev.counts[alg]
        t.add_row(alg, str(c["below_20cm"]), str(c["below_40cm"]), str(c["above_1m"]),
                  f"{c['availability']:.1%}")
    out_console.print(t)
    v = ev.counts["vpeak_vs_distance"]
    out_console.print(f"vPeak vs distance-based: better at {v['better']}, worse at "
                      f"{v['worse']}, similar at {v['similar']} positions ({v['rule']})",
                      highlight=False)
    for x, y in ((-3.0, 8.0), (-1.0, -3.0)):
        r = ev.at(x, y)
        out_console.print(f"u = [{x:g}, {y:g}]: d_avg {r['d_avg_distance_m']:.2f} m -> "
                          f"{r['d_avg_vpeak_m']:.2f} m, max {r['d_max_distance_m']:.2f} m -> "
                          f"{r['d_max_vpeak_m']:.2f} m", highlight=False)
    out_console.print(f"written to {out}/ (positions.csv, errors.csv, counts.json"
                      + (", figures/)" if figures else ")"), highlight=False)


@lgv_app.command("locate")
def lgv_locate(
    source: Annotated[list[Path], typer.Argument(
        help="A rounds CSV (r0_m, r1_m, r2_m[, vpeak0..2]), one P410 log with RequesterId, "
             "or three P410 logs (AN0 AN1 AN2).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Estimates CSV.")]
    = Path("lgv_estimates.csv"),
    vpeak: Annotated[bool, typer.Option("--vpeak/--no-vpeak",
                                        help="Listing 2 (default) or Listing 1.")] = True,
    anchor_ids: Annotated[str | None, typer.Option(
        help="For one log: requester ids of AN0,AN1,AN2, e.g. 101,102,103.")] = None,
    d_th: Annotated[float, typer.Option(help="Distance threshold [m].")] = 0.5,
    vpeak_th: Annotated[float, typer.Option(help="vPeak threshold.")] = 5000.0,
) -> None:
    """Locate targets from recorded rounds; writes x_m, y_m (vehicle frame) and the branch."""
    from rtls_eval.exceptions import InputError
    from rtls_eval.io.p410 import read_p410_rounds
    from rtls_eval.io.tabular import read_table
    from rtls_eval.lgv.localizers import BRANCHES, locate

    if len(source) == 3:
        df, meta = read_p410_rounds(dict(zip(("AN0", "AN1", "AN2"), source, strict=True)))
    elif len(source) == 1 and source[0].suffix.lower() in (".csv", ".parquet", ".pq") \
            and "r0_m" in read_table(source[0]).columns:
        df = read_table(source[0])
        meta = None
    elif len(source) == 1:
        if anchor_ids is None:
            raise InputError("one P410 log needs --anchor-ids AN0,AN1,AN2", field="--anchor-ids")
        ids = [int(x) for x in anchor_ids.split(",")]
        if len(ids) != 3:
            raise InputError("--anchor-ids takes three ids", field="--anchor-ids")
        df, meta = read_p410_rounds(source[0], anchor_ids=dict(zip(("AN0", "AN1", "AN2"), ids,
                                                                    strict=True)))
    else:
        raise InputError("give one rounds CSV, one P410 log or three (AN0 AN1 AN2)",
                         field="SOURCE")
    r = df[["r0_m", "r1_m", "r2_m"]].to_numpy(dtype="float64")
    vp = None
    if vpeak and {"vpeak0", "vpeak1", "vpeak2"} <= set(df.columns):
        vp = df[["vpeak0", "vpeak1", "vpeak2"]].to_numpy(dtype="float64")
    res = locate(r, vpeak=vp, d_th=d_th, vpeak_th=vpeak_th)
    est = df.copy()
    est["x_m"] = res.xy[:, 0]
    est["y_m"] = res.xy[:, 1]
    est["case"] = res.case
    est["branch"] = [BRANCHES[b] for b in res.branch]
    est.to_csv(out, index=False)
    n_ok = int(res.estimable.sum())
    out_console.print(f"{len(est)} rounds, {n_ok} located ({n_ok / max(len(est), 1):.1%}); "
                      f"wrote {out}", highlight=False)
    if meta is not None and meta.skipped:
        out_console.print("  skipped: " + ", ".join(f"{k}={v}" for k, v in meta.skipped.items()),
                          highlight=False)


# The MQTT commands live in their own module; importing it registers them on ``app``.
from rtls_eval import cli_mqtt as _cli_mqtt  # noqa: E402, F401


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


if __name__ == "__main__":  # ``python -m rtls_eval.cli``: run the imported module's app
    from rtls_eval.cli import main as _main

    _main()
