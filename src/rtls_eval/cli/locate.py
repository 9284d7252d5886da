"""``rtls-eval locate``: positions from a UWB range log by multilateration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rtls_eval.choices import DEFAULT_WINDOW_S, LengthUnit, TimeUnit
from rtls_eval.cli._app import JsonOut, app, emit_json, out_console
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import staged_file


def _columns(items: list[str] | None, allowed: tuple[str, ...] | None = None
             ) -> dict[str, str] | None:
    """``canonical=file`` pairs of --column (or --anchor-column: ``allowed``)."""
    from rtls_eval.io.ranges import RANGE_COLUMNS  # the library: when a command runs

    if not items:
        return None
    names = allowed or RANGE_COLUMNS
    out: dict[str, str] = {}
    for it in items:
        canon, sep, col = it.partition("=")
        if not sep or canon.strip() not in names or not col.strip():
            raise typer.BadParameter(f"expected CANONICAL=COLUMN with CANONICAL one of "
                                     f"{', '.join(names)}, got {it!r}")
        out[canon.strip()] = col.strip()
    return out


@app.command()
def locate(
    ranges: Annotated[Path, typer.Argument(help="Range log (CSV/Parquet: t, tag, anchor, "
                                                "range[, quality]).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Positions CSV to write.")],
    anchors: Annotated[Path | None, typer.Option(
        "--anchors", help="anchor,x_m,y_m[,z_m] file (or --anchor-column).")] = None,
    anchor_column: Annotated[list[str] | None, typer.Option(
        "--anchor-column", help="Anchor positions from columns of the range rows, "
                                "CANONICAL=COLUMN with CANONICAL x_m, y_m or z_m "
                                "(repeatable).")] = None,
    column: Annotated[list[str] | None, typer.Option(
        "--column", help="Column map CANONICAL=FILE_COLUMN (repeatable; canonical: t_s, id, "
                         "anchor, range_m, quality).")] = None,
    window_s: Annotated[float, typer.Option(min=1e-9, help="One fix's round-robin [s].")]
    = DEFAULT_WINDOW_S,
    dims: Annotated[int, typer.Option(min=2, max=3, help="2 (tag height known) or 3.")] = 2,
    tag_z_m: Annotated[float, typer.Option(help="Tag height of a 2D solve [m].")] = 0.0,
    huber_m: Annotated[str, typer.Option(
        help="reject (least squares after dropping outlying ranges), none (least squares) "
             "or a Huber threshold [m].")] = "reject",
    time_unit: Annotated[TimeUnit, typer.Option(help="Unit of the times.")] = TimeUnit.s,
    length_unit: Annotated[LengthUnit, typer.Option(help="Unit of the ranges.")]
    = LengthUnit.m,
    fix: Annotated[str | None, typer.Option(
        help="window (disjoint groups of --window-s; a long table's default), sliding (a "
             "fix at each range from the latest of each anchor within --window-s) or row "
             "(one fix per row; a wide table's default).")] = None,
    range_columns: Annotated[str | None, typer.Option(
        help="A wide table: the template of its range columns, e.g. '{anchor}-{tag}'.")]
    = None,
    delimiter: Annotated[str | None, typer.Option(
        help="Field delimiter: ',', ';', tab, whitespace (default: sniffed).")] = None,
    no_header: Annotated[bool, typer.Option(
        "--no-header", help="The file has no header line: its fields are numbered 1, 2, "
                            "... for --column.")] = False,
    json_out: JsonOut = False,
) -> None:
    """Multilaterate a range log into positions (t_s, id, x_m, y_m, z_m, quality = GDOP)."""
    from rtls_eval.io.ranges import read_ranges

    if out.suffix.lower() != ".csv":
        raise InputError("the positions file must be a .csv", path=out)
    loss: float | str = huber_m
    if huber_m not in ("reject", "none"):
        try:
            loss = float(huber_m)
        except ValueError:
            raise InputError(f"--huber-m must be reject, none or a threshold in metres; "
                             f"got {huber_m!r}", field="--huber-m") from None
    dialect: dict[str, object] = {}
    if delimiter is not None:
        dialect["delimiter"] = delimiter
    if no_header:
        dialect["header"] = False
    df, meta = read_ranges(ranges, anchors=anchors, columns=_columns(column),
                           window_s=window_s, dims=dims, tag_z_m=tag_z_m, huber_m=loss,
                           time_unit=time_unit.value, length_unit=length_unit.value,
                           fix=fix, range_columns=range_columns,
                           anchor_columns=_columns(anchor_column, ("x_m", "y_m", "z_m")),
                           **dialect)
    with staged_file(out) as tmp:
        df.drop(columns=["system", "x_ls_m", "y_ls_m"], errors="ignore").to_csv(
            tmp, index=False, float_format="%.6f")
    if json_out:
        emit_json(meta.to_dict())
        return
    skipped = ", ".join(f"{k}={v}" for k, v in meta.skipped.items())
    out_console.print(f"{meta.rows:,} positions from {meta.lines_read:,} ranges written to "
                      f"{out}" + (f" (ranges not returned as rows: {skipped})" if skipped
                                  else ""), highlight=False)
    for n in meta.notes:
        out_console.print(f"  {n}", highlight=False)
