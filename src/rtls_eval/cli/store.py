"""``rtls-eval ingest``: a campaign's sources into a Parquet store (for ``--engine dask``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rtls_eval.cli._app import app, out_console
from rtls_eval.engine.ingest import ingest as do_ingest


@app.command()
def ingest(
    campaign: Annotated[Path, typer.Argument(help="Campaign manifest (TOML).")],
    store: Annotated[Path, typer.Option("--store", help="Store folder (created).")],
) -> None:
    """Convert a campaign's sources into a Parquet store (incremental) for --engine dask."""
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
