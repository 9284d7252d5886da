"""``rtls-eval fit``, ``ape``, ``detect`` and ``report``: evaluate a campaign (or two
trajectories, or detections against a truth), write and render it.

The library (numpy, scipy, pandas, matplotlib) is imported inside each command, so that
``--help`` is built from this module alone.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from rtls_eval.choices import BootstrapMethod, EngineName
from rtls_eval.cli._app import (
    EXIT_FAILED,
    app,
    checked,
    err_console,
    out_console,
    print_detection,
    print_tables,
    print_warnings,
    progress,
)
from rtls_eval.data import sample_manifest
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import atomic_write

Campaign = Annotated[Path | None, typer.Argument(
    help="Campaign manifest (TOML; for report also the output folder of a fit). Default: "
         "the bundled sample campaign.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")]


def _unit(text: str) -> float | str:
    """A ``--time-unit``: a unit's name, or a number (seconds per unit)."""
    try:
        return float(text)
    except ValueError:
        return text


def _levels(values: list[float]) -> tuple[float, ...]:
    """``--levels`` checked by the library's own rule."""
    from rtls_eval.engine.fit import table5_levels  # the scientific stack: when used

    return table5_levels(tuple(values))


@app.command()
def fit(
    campaign: Campaign = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("results"),
    json_out: Annotated[bool, typer.Option("--json", help="Print results.json to stdout.")]
    = False,
    quiet: Quiet = False,
    levels: Annotated[list[float] | None, typer.Option(
        "--levels", callback=checked(_levels),
        help="Extra Table 5 levels [%] (repeatable); 90 and 99.9 always.")] = None,
    bootstrap: Annotated[int, typer.Option(
        min=0, help="Simulated series (block intervals of walks) or resamples (iid) of the "
                    "95% intervals (0: no intervals).")] = 1000,
    bootstrap_method: Annotated[BootstrapMethod, typer.Option(
        help="block (GT points / time batches) or iid.")] = BootstrapMethod.block,
    seed: Annotated[int, typer.Option(help="Seed of the intervals' random draws.")] = 0,
    models: Annotated[bool, typer.Option("--models/--no-models",
                                         help="Fit error models (Tables 4-6).")] = True,
    compare: Annotated[bool, typer.Option("--compare/--no-compare",
                                          help="Model comparison tables.")] = True,
    figures: Annotated[bool, typer.Option("--figures/--no-figures",
                                          help="Write DIR/figures/*.png.")] = True,
    svg: Annotated[bool, typer.Option("--svg", help="SVG figures too.")] = False,
    engine: Annotated[EngineName, typer.Option(
        help="memory, or dask (a Parquet store from rtls-eval ingest).")] = EngineName.memory,
    scheduler: Annotated[str | None, typer.Option(
        help="Dask scheduler address (tcp://HOST:8786); default: a local cluster.")] = None,
    workers: Annotated[int | None, typer.Option(
        min=1, help="Workers of the local Dask cluster (default 2).")] = None,
) -> None:
    """Evaluate a campaign: align, compute errors, fit models, print Tables 3-6, write DIR/."""
    from rtls_eval.engine import evaluate
    from rtls_eval.output.writers import RunWriter, dumps, results_document

    manifest = campaign if campaign is not None else sample_manifest()
    caught: list[warnings.WarningMessage] = []
    try:
        with progress(quiet or json_out) as say, \
                warnings.catch_warnings(record=True) as caught, \
                RunWriter(out) as run:  # the errors files are written while the rest runs
            warnings.simplefilter("always")
            result = evaluate(manifest, engine=engine, models=models,
                              levels=tuple(levels or ()), bootstrap=bootstrap,
                              bootstrap_method=bootstrap_method, compare=compare, seed=seed,
                              progress=say, scheduler=scheduler, workers=workers,
                              on_errors=run.errors)
            say("writing results" + (" and drawing figures" if figures else ""))
            written = run.finish(result, figures=figures, svg=svg)
    except Exception:
        # what was read before the failure often says why (naive times read as UTC)
        print_warnings(list(dict.fromkeys(str(w.message) for w in caught)))
        raise
    if json_out:
        sys.stdout.buffer.write(dumps(results_document(result)))
        if any(c.fit_error is not None for c in result.configurations):
            raise typer.Exit(EXIT_FAILED)
        return
    shown = [str(w.message) for w in caught]
    print_warnings(shown)
    print_tables(result)
    for n in result.warnings:  # what the models cannot support, flags, missing intervals
        if n not in shown:
            out_console.print(f"  note: {escape(n)}", highlight=False)
    for c in result.configurations:
        if c.excluded:
            out_console.print(f"  {c.name}: {c.n} samples used; not used: "
                              + ", ".join(f"{k}={v}" for k, v in c.excluded.items()),
                              highlight=False)
    roles = {k.split(":")[0] for k in written}
    what = ", ".join(v for k, v in (("results", "results.json"), ("models", "models.json"),
                                    ("table3", "tables/"), ("errors", "errors/"),
                                    ("detection", "detection/"), ("figure", "figures/"))
                    if k in roles)
    out_console.print(f"results written to {out}/ ({what})", highlight=False)
    failed = [c for c in result.configurations if c.fit_error is not None]
    if failed:
        for c in failed:
            err_console.print(f"[red]no model[/] for {escape(c.name)}: {escape(c.fit_error or '')}",
                              highlight=False)
        err_console.print(f"error: {len(failed)} configuration(s) without a model: "
                          + ", ".join(escape(c.name) for c in failed), highlight=False)
        raise typer.Exit(EXIT_FAILED)


@app.command()
def ape(
    reference: Annotated[Path, typer.Argument(help="Reference trajectory file.")],
    estimate: Annotated[Path, typer.Argument(help="Estimated trajectory file.")],
    format: Annotated[str, typer.Option(
        "--format", "-f", help="Layout of both files: tum, csv (t_s, x_m, y_m[, z_m]), "
                               "parquet, kitti (time = line index x --time-unit) or euroc."
    )] = "tum",
    align: Annotated[str, typer.Option(
        help="Frame registration of the estimate: none, se2 or sim2.")] = "none",
    offset_s: Annotated[str, typer.Option(
        help="Clock offset added to the estimate's times [s], or 'estimate'.")] = "0",
    max_gap_s: Annotated[float | None, typer.Option(
        min=1e-9, help="Longest reference gap interpolated across [s].")] = None,
    plane: Annotated[str, typer.Option(
        help="The two coordinates of the floor: xy, xz (KITTI's camera frame) or yz.")]
    = "xy",
    time_unit: Annotated[str, typer.Option(
        help="Unit of the times: s, ms, us, ns or seconds per unit (KITTI: the pose "
             "period, e.g. 0.1).")] = "s",
    min_error_m: Annotated[float | None, typer.Option(
        min=0.0, help="Floor of the errors the model sees [m].")] = None,
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Also write the usual outputs (results.json, tables/, errors/, "
                            "figures/) to this folder.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print results.json to stdout.")]
    = False,
    models: Annotated[bool, typer.Option("--models/--no-models",
                                         help="Fit the error model.")] = True,
    bootstrap: Annotated[int, typer.Option(
        min=0, help="Simulated series of the 95% intervals (0: none).")] = 1000,
    seed: Annotated[int, typer.Option(help="Seed of the intervals' random draws.")] = 0,
    quiet: Quiet = False,
) -> None:
    """Compare an estimated trajectory with a reference, without a manifest: Table 3 and
    the model (the trajectory comparison of evo_ape, in the plane)."""
    import contextlib

    from rtls_eval.engine.trajectories import compare
    from rtls_eval.output.writers import RunWriter, dumps, results_document

    offset: float | str = offset_s
    if offset_s != "estimate":
        try:
            offset = float(offset_s)
        except ValueError:
            raise InputError(f"--offset-s must be seconds or 'estimate', got {offset_s!r}",
                             field="--offset-s") from None
    unit = _unit(time_unit)
    caught: list[warnings.WarningMessage] = []
    try:
        with progress(quiet or json_out) as say, \
                warnings.catch_warnings(record=True) as caught, \
                (RunWriter(out) if out is not None else contextlib.nullcontext()) as run:
            warnings.simplefilter("always")
            result = compare(reference, estimate, format=format, align=align,
                             offset_s=offset, max_gap_s=max_gap_s, plane=plane,
                             time_unit=unit, min_error_m=min_error_m, models=models,
                             bootstrap=bootstrap, seed=seed, progress=say,
                             on_errors=run.errors if run is not None else None)
            if run is not None:
                run.finish(result, figures=True)
    except Exception:
        print_warnings(list(dict.fromkeys(str(w.message) for w in caught)))
        raise
    if json_out:
        sys.stdout.buffer.write(dumps(results_document(result)))
    else:
        print_warnings([str(w.message) for w in caught])
        print_tables(result)
        for n in result.warnings:
            out_console.print(f"  note: {escape(n)}", highlight=False)
        if out is not None:
            out_console.print(f"results written to {out}/", highlight=False)
    if any(c.fit_error is not None for c in result.configurations):
        for c in result.configurations:
            if c.fit_error is not None:
                err_console.print(f"[red]no model[/] for {escape(c.name)}: "
                                  f"{escape(c.fit_error)}", highlight=False)
        raise typer.Exit(EXIT_FAILED)


@app.command()
def detect(
    truth: Annotated[Path, typer.Argument(help="Ground-truth people (t_s, id, x_m, y_m).")],
    detections: Annotated[Path, typer.Argument(
        help="Detections (t_s, x_m, y_m; id: track ids for MOTA, IDF1, HOTA).")],
    gate_m: Annotated[list[float] | None, typer.Option(
        "--gate-m", min=1e-9, help="Match gate [m] (repeatable: every metric at each; the "
                                   "first for the errors). Default 0.5.")] = None,
    format: Annotated[str, typer.Option(
        "--format", "-f", help="Layout of both files: csv (canonical columns), parquet or "
                               "motchallenge (3D text; --time-unit is the frame period).")]
    = "csv",
    time_unit: Annotated[str, typer.Option(
        help="Unit of the times: s, ms, us, ns or seconds per unit (a frame period).")]
    = "s",
    json_out: Annotated[bool, typer.Option("--json", help="Print results.json to stdout.")]
    = False,
    quiet: Quiet = False,
) -> None:
    """Evaluate people detections against a truth, without a manifest: CLEAR-MOD, and with
    track ids MOTA, IDF1, HOTA and the rest, at each gate."""

    from rtls_eval.engine.trajectories import detect as run_detect
    from rtls_eval.output.writers import dumps, results_document

    unit = _unit(time_unit)
    caught: list[warnings.WarningMessage] = []
    try:
        with progress(quiet or json_out) as say, \
                warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_detect(truth, detections, gate_m=gate_m or [0.5], format=format,
                                time_unit=unit, progress=say)
    except Exception:
        print_warnings(list(dict.fromkeys(str(w.message) for w in caught)))
        raise
    if json_out:
        sys.stdout.buffer.write(dumps(results_document(result)))
        return
    print_warnings([str(w.message) for w in caught])
    from rtls_eval.output.tables import detection_columns

    print_detection(detection_columns(result))


@app.command()
def export(
    results: Annotated[Path, typer.Argument(
        help="A fit's output folder or its results.json (with its errors/ files), or a "
             "campaign manifest (evaluated first, without models).")],
    tum: Annotated[Path | None, typer.Option(
        "--tum", help="Folder for the TUM files of each mobile configuration.")] = None,
    csv: Annotated[Path | None, typer.Option(
        "--csv", help="Folder for one per-sample errors CSV per configuration.")] = None,
    quiet: Quiet = False,
) -> None:
    """Export each mobile configuration's aligned estimate and reference as TUM files
    (for evo_traj / evo_ape), and/or every configuration's per-sample errors as CSV with
    all keys (for Excel and notebooks)."""
    from rtls_eval.engine import evaluate
    from rtls_eval.output.export import (
        error_frames,
        error_frames_from_results,
        export_errors_csv,
        export_tum,
        mobile_frames,
        mobile_frames_from_results,
    )

    if tum is None and csv is None:
        raise typer.BadParameter("give --tum DIR and/or --csv DIR", param_hint="--tum/--csv")
    result = None
    if results.is_dir():  # a fit's output folder, as report takes it
        if not (results / "results.json").is_file():
            raise InputError("no results.json in this folder (give a fit's output folder, "
                             "its results.json, or a campaign manifest)", path=results)
        results = results / "results.json"
    if results.suffix.lower() != ".json":
        with progress(quiet) as say:
            result = evaluate(results, models=False, progress=say)
    if tum is not None:
        frames = mobile_frames_from_results(results) if result is None else mobile_frames(
            result)
        written = export_tum(frames, tum)
        out_console.print(f"{len(written)} TUM files written to {tum}/ ("
                          f"{len(frames)} mobile configuration(s))", highlight=False)
    if csv is not None:
        errors = error_frames_from_results(results) if result is None else error_frames(
            result)
        files = export_errors_csv(errors, csv)
        rows = sum(len(f) for _, f in errors.values())
        out_console.print(f"{len(files)} errors CSV file(s) ({rows:,} samples) written to "
                          f"{csv}/", highlight=False)


@app.command()
def report(
    campaign: Campaign = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="HTML file to write.")]
    = Path("report.html"),
    bootstrap: Annotated[int, typer.Option(min=0, help="Bootstrap resamples.")] = 1000,
    levels: Annotated[list[float] | None, typer.Option(
        "--levels", callback=checked(_levels),
        help="Extra Table 5 levels [%] (repeatable); 90 and 99.9 always.")] = None,
    quiet: Quiet = False,
) -> None:
    """Write one self-contained HTML report: Tables 3-6, figures, exclusions, manifest.

    CAMPAIGN may also be the output folder of a finished ``rtls-eval fit``: it is rendered
    as written, without evaluating again."""
    from rtls_eval.engine import evaluate
    from rtls_eval.output.report import build_report, build_report_from_dir

    if campaign is not None and campaign.is_dir():
        text = build_report_from_dir(campaign)
        atomic_write(out, text)
        out_console.print(f"report of {campaign}/ written to {out} "
                          f"({len(text) / 1e6:.1f} MB)", highlight=False)
        return
    manifest = campaign if campaign is not None else sample_manifest()
    with progress(quiet) as say, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = evaluate(manifest, bootstrap=bootstrap, levels=tuple(levels or ()),
                          progress=say)
        say("drawing the report")
        text = build_report(result)
    atomic_write(out, text)
    out_console.print(f"report written to {out} ({len(text) / 1e6:.1f} MB)", highlight=False)
