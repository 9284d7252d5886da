"""``rtls-eval reproduce``, ``regress`` and ``schema``: the papers' numbers, CI checks and
the contracts' JSON Schemas."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from rtls_eval.choices import SchemaName
from rtls_eval.cli._app import (
    EXIT_USAGE,
    JsonOut,
    app,
    checked,
    emit_json,
    err_console,
    out_console,
    progress,
)
from rtls_eval.data import BUNDLED_REFERENCES
from rtls_eval.exceptions import InputError, OutputError
from rtls_eval.fileio import atomic_write


def _tolerance(value: str) -> Any:
    """``--tolerance`` checked by the library's own parser."""
    from rtls_eval import regress as rg  # the library: when a command runs

    return rg.parse_tolerance(value)


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option("--out", "-o", help="Reproduction JSON to write.")]
    = Path("reproduction.json"),
    seed: Annotated[int, typer.Option(help="Seed of the LGV simulation.")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    json_out: JsonOut = False,
) -> None:
    """Recompute the papers' derivable numbers (for `rtls-eval regress` against the bundled
    references), and list the IEEE Access paper's internal inconsistencies."""
    from rtls_eval import regress as rg
    from rtls_eval.output.writers import dumps

    with progress(quiet or json_out) as say:
        say("reproducing the papers' numbers (LGV simulation)")
        doc = rg.reproduce(seed=seed)
    findings = rg.paper_consistency()
    doc["inconsistencies"] = [{"what": f.what, "printed": f.printed, "derived": f.derived,
                               "size": f.size, "unit": f.unit} for f in findings]
    atomic_write(out, dumps(doc))
    if json_out:
        emit_json(doc)
        return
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
    reference: Annotated[str | None, typer.Option(
        "--reference", "-r", help="Reference file, or a bundled one: "
                                  + ", ".join(BUNDLED_REFERENCES) + ".")] = None,
    tolerance: Annotated[str | None, typer.Option(callback=checked(_tolerance),
        help="Override every cell's tolerance: abs=X, rel=X or printed=X.")] = None,
    write_reference: Annotated[Path | None, typer.Option(
        "--write-reference", help="Freeze RESULTS as a reference file instead.")] = None,
    show_all: Annotated[bool, typer.Option("--all", help="List every cell.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    json_out: JsonOut = False,
    junit: Annotated[Path | None, typer.Option(
        "--junit", help="Also write JUnit XML (one testcase per cell) for CI systems.")]
    = None,
) -> None:
    """Compare results with a reference table: exit 0 when every cell passes, 1 on a
    regression, 2 on a usage error or an unreadable input (the linters' convention)."""
    from rtls_eval import regress as rg
    from rtls_eval.output.writers import dumps

    tol = rg.parse_tolerance(tolerance) if tolerance else None
    if write_reference is None and reference is None:
        raise typer.BadParameter("give --reference REF (or --write-reference REF)",
                                 param_hint="--reference")
    try:  # the linters' convention: unreadable input is exit 2, a regression exit 1
        with progress(quiet or json_out) as say:
            doc = rg.load_results(results, progress=say)
        ref_doc = rg.load_reference(reference) if reference is not None else None
    except InputError as exc:
        err_console.print(f"[red]error:[/] {escape(str(exc))}", highlight=False)
        raise typer.Exit(EXIT_USAGE) from None
    if write_reference is not None:
        ref = rg.write_reference(doc, tolerance=tol)
        atomic_write(write_reference, dumps(ref))
        if json_out:
            emit_json({"reference": str(write_reference), "cells": len(ref["cells"])})
        else:
            out_console.print(f"{len(ref['cells'])} cells frozen into {write_reference}",
                              highlight=False)
        return
    assert reference is not None and ref_doc is not None
    rep = rg.regress(doc, ref_doc, tolerance=tol)
    if junit is not None:
        try:
            atomic_write(junit, rep.junit_xml())
        except OutputError as exc:  # not a regression (exit 1): the run could not report
            err_console.print(f"[red]error:[/] {escape(str(exc))}", highlight=False)
            raise typer.Exit(EXIT_USAGE) from None
    if json_out:
        emit_json(rep.to_dict())
        if not rep.passed:
            raise typer.Exit(1)
        return
    t = Table(title=escape(f"Regression against {Path(reference).name}: {rep.title}"),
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


@app.command()
def schema(
    name: Annotated[SchemaName, typer.Argument(help="results, models or campaign.")],
) -> None:
    """Print the JSON Schema of results.json, models.json or a campaign manifest."""
    from rtls_eval.output.schemas import json_schema

    emit_json(json_schema(name))
