"""Reader of a Parquet campaign store (``format = "store"``; written by ``rtls-eval ingest``).

Layout of a store folder::

    store.json                 what was ingested: per source, per input file (size,
                               modification time, rows, skipped counts, Parquet parts)
    campaign.toml              the campaign's manifest with its sources pointing here
    data/source=<name>/day=<YYYY-MM-DD>/<file>-<hash>.parquet
    gt/                        copies of the ground-truth files the manifest names

The writer is :mod:`rtls_eval.engine.ingest`; both engines read stores through this module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import orjson
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rtls_eval.exceptions import InputError, quote
from rtls_eval.fileio import read_bytes
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import register_reader
from rtls_eval.io.tabular import _read_parquet_table
from rtls_eval.schema import Unit, empty_positions

STORE_SCHEMA = "rtls-eval/store/1"


def log_path(store: Path) -> Path:
    """The store's log file, ``store.json``."""
    return store / "store.json"


def load_log(store: Path) -> dict[str, Any]:
    """The store's ``store.json`` (an empty log for a new store)."""
    p = log_path(store)
    if not p.is_file():
        return {"schema": STORE_SCHEMA, "sources": {}}
    doc: dict[str, Any] = orjson.loads(read_bytes(p))
    if doc.get("schema") != STORE_SCHEMA:
        raise InputError(f"not an rtls-eval store (schema {quote(doc.get('schema'))})", path=p,
                         field="schema")
    return doc




def source_parts(path: str | Path) -> list[Path]:
    """Parquet parts of a store source folder (``data/source=<name>``), in time order of
    their days and then by name."""
    p = Path(path)
    if not p.is_dir():
        raise InputError("store source folder not found (run rtls-eval ingest)", path=p)
    return sorted(p.glob("day=*/*.parquet"))


def _store_root(source_dir: Path) -> Path:
    return source_dir.parent.parent


def read_part(path: str | Path) -> pd.DataFrame:
    """One Parquet part of a store as a positions frame."""
    return _read_parquet_table(Path(path))


@register_reader("store", description="a source folder of an rtls-eval Parquet store")
def read_store(
    path: str | Path,
    *,
    system: str = "unknown",
    source_name: str | None = None,
    columns: Any = None,
    time_unit: Unit = "s",
    length_unit: Unit = "m",
) -> tuple[pd.DataFrame, ReadMeta]:
    """Read every part of a store source (``data/source=<name>``) into one frame.

    The counts of what the original readers skipped come from ``store.json``, so the meta
    is the same as reading the inputs directly.
    """
    if columns is not None or time_unit != "s" or length_unit != "m":
        raise InputError("a store holds canonical positions: no columns or units",
                         path=path, field="columns")
    src = Path(path)
    parts = source_parts(src)
    name = src.name.removeprefix("source=")
    tables = [pq.read_table(p) for p in parts]
    if tables:
        tb = pa.concat_tables(tables, promote_options="default").unify_dictionaries()
        df = tb.to_pandas()
        df = df.sort_values("t_s", kind="stable").reset_index(drop=True)
    else:
        df = empty_positions()
    for c in ("system", "id", "camera"):
        if c in df.columns and not isinstance(df[c].dtype, pd.CategoricalDtype):
            df[c] = df[c].astype(str).astype("category")
    return df, _meta(src, name, parts, len(df))


def store_meta(path: str | Path) -> ReadMeta:
    """What :func:`read_store` reports of a store source, from ``store.json`` and the
    Parquet footers alone (no data read): the Dask engine's client never holds the
    samples."""
    src = Path(path)
    parts = source_parts(src)
    rows = sum(pq.ParquetFile(p).metadata.num_rows for p in parts)
    return _meta(src, src.name.removeprefix("source="), parts, rows)


def _meta(src: Path, name: str, parts: list[Path], rows: int) -> ReadMeta:
    lines = rows
    skipped: dict[str, int] = {}
    log = load_log(_store_root(src))
    files = log["sources"].get(name, {}).get("files", {})
    if files:
        lines = sum(int(f["lines_read"]) for f in files.values())
        for f in files.values():
            for k, v in f["skipped"].items():
                skipped[k] = skipped.get(k, 0) + int(v)
    return ReadMeta(format="store", path=str(src), lines_read=lines, rows=rows,
                    skipped=skipped, notes=(f"{len(parts)} Parquet part(s) from "
                                            f"{len(files)} input file(s)",))
