"""``rtls-eval ingest``: a campaign's sources into a Parquet store (for ``--engine dask``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from rtls_eval.cli._app import JsonOut, app, emit_json, out_console


@app.command()
def ingest(
    campaign: Annotated[Path, typer.Argument(help="Campaign manifest (TOML).")],
    store: Annotated[Path, typer.Option("--store", help="Store folder (created).")],
    json_out: JsonOut = False,
) -> None:
    """Convert a campaign's sources into a Parquet store (incremental) for --engine dask."""
    from rtls_eval.engine.ingest import ingest as do_ingest  # the library: when it runs

    rep = do_ingest(campaign, store)
    if json_out:
        d = dataclasses.asdict(rep)
        emit_json({**d, "store": str(rep.store), "manifest": str(rep.manifest)})
        return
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
