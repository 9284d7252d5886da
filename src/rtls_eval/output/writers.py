"""Writing a campaign's results: results.json, tables and per-sample errors.

Layout of an output folder (``rtls-eval fit CAMPAIGN --out DIR``)::

    DIR/results.json                 the contract (docs/results-json.md)
    DIR/tables/table3.csv, .md       paper Table 3 [cm]
    DIR/tables/table4 .. table6      Gamma parameters, percentile validation, safety margins
    DIR/tables/models_<configuration>.csv  model comparison (ranked by AIC)
    DIR/tables/iso18305.csv, .md     ISO/IEC 18305 metrics (heights, latency, availability)
    DIR/models.json                  exportable error models (ErrorModel.from_json)
    DIR/errors/<configuration>.parquet  per-sample errors (or deltas)
    DIR/detection/<configuration>.csv   per-frame counts of a detection configuration
"""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from functools import partial
from pathlib import Path
from typing import Any

import orjson
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from rtls_eval._version import __version__
from rtls_eval.fileio import staged_folder
from rtls_eval.memory import release_free_memory, room_for
from rtls_eval.metrics import PointColumns
from rtls_eval.models.compare import comparison_table
from rtls_eval.models.error_model import ErrorModel
from rtls_eval.output.results_json import campaign_document
from rtls_eval.output.tables import (
    ISO18305_DECIMALS,
    TABLE4_DECIMALS,
    flat_index,
    iso18305_table,
    table3,
    table4,
    table5,
    table5_notes,
    table6,
    table6_notes,
    to_csv,
    to_markdown_any,
)
from rtls_eval.results import CampaignResult, ConfigurationResult, ErrorData

#: Columns of the per-sample error files (the rest is derivable or constant).
ERROR_FILE_COLUMNS: tuple[str, ...] = (
    "t_s", "id", "camera", "x_m", "y_m", "point", "x_gt_m", "y_gt_m", "error_m", "delta_m",
)


def slug(name: str) -> str:
    """File-system-safe name of a configuration: ``"UWB (tripod)" -> "UWB_tripod"``; never
    hidden (a leading dot) nor ``.``/``..``."""
    s = re.sub(r"[^A-Za-z0-9.-]+", "_", name).strip("_").lstrip(".")
    return s or "configuration"


def file_names(names: list[str]) -> dict[str, str]:
    """A distinct file name for each configuration: its :func:`slug`, and where two
    configurations share one (``"UWB human"``, ``"UWB (human)"``), the slug and a short
    hash of the full name (stable whatever the order), so no output replaces another."""
    base = {n: slug(n) for n in names}
    counts: dict[str, int] = {}
    for b in base.values():
        counts[b.lower()] = counts.get(b.lower(), 0) + 1  # case-insensitive file systems
    return {n: (b if counts[b.lower()] == 1 else f"{b}-{zlib.crc32(n.encode()):08x}")
            for n, b in base.items()}


#: What an output folder of ``rtls-eval fit`` holds (a folder holding more is not replaced).
OUTPUT_ENTRIES: tuple[str, ...] = ("results.json", "models.json", "tables", "errors",
                                   "detection", "figures")


def dumps(doc: Any) -> bytes:
    """JSON bytes as rtls_eval writes them (indented, NaN as null, numpy arrays as lists)."""
    return orjson.dumps(doc, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY
                        | orjson.OPT_NON_STR_KEYS) + b"\n"


def results_document(result: CampaignResult) -> dict[str, Any]:
    """results.json content, with the relative paths of the per-sample error files."""
    doc = campaign_document(result)
    names = file_names([c.name for c in result.configurations])
    for entry, cfg in zip(doc["configurations"], result.configurations, strict=True):
        if _has_samples(cfg):
            entry["errors_file"] = f"errors/{names[cfg.name]}.parquet"
        if cfg.detection is not None and cfg.detection.per_frame is not None:
            entry["detection_frames_file"] = f"detection/{names[cfg.name]}.csv"
    return doc


def _has_samples(cfg: ConfigurationResult) -> bool:
    """Whether the engine kept the configuration's per-sample rows (its notes say why not)."""
    return cfg.errors.rows is not None


def write_run(result: CampaignResult, out_dir: str | Path, *, figures: bool = True,
              svg: bool = False) -> dict[str, Path]:
    """Write a run's outputs into ``out_dir`` as one unit: staged beside it and swapped in
    when complete (results.json last), so a failure leaves the previous folder.

    Parameters
    ----------
    figures, svg
        Also draw the figures (PNG; and SVG).

    Returns
    -------
    dict
        What was written, by role, at its final path.

    Raises
    ------
    OutputError
        ``out_dir`` is a file, holds files rtls-eval did not write, or cannot be written.
    """
    with RunWriter(out_dir) as run:
        return run.finish(result, figures=figures, svg=svg)


class RunWriter:
    """A run's output folder, written as one unit, that takes the per-sample errors files
    while the evaluation still runs.

    ::

        with RunWriter(out) as run:
            result = evaluate(manifest, on_errors=run.errors)
            written = run.finish(result)

    The folder is staged beside ``out`` (checked when the block is entered, before any
    work) and swapped in when the block ends after :meth:`finish`; an exception in the
    block, a failed write, or a block left without :meth:`finish` leaves the previous
    folder as it was. The errors files handed to :meth:`errors` are written by one thread
    (Arrow encodes and compresses without the GIL) while the evaluation goes on, in the
    order they were handed over; the figures are drawn while the rest are written.

    Parameters
    ----------
    out_dir
        The output folder.

    Raises
    ------
    OutputError
        On entering: ``out_dir`` is a file, holds files rtls-eval did not write, or cannot
        be written.
    """

    def __init__(self, out_dir: str | Path) -> None:
        self.out = Path(out_dir)
        self._stack = ExitStack()
        self._handed: dict[str, tuple[ErrorData, Path, Future[None]]] = {}
        self._stale: list[tuple[Path, Future[None]]] = []
        self._count = 0
        self._finished = False

    def __enter__(self) -> RunWriter:
        with ExitStack() as stack:
            self._tmp = stack.enter_context(staged_folder(self.out, owned=OUTPUT_ENTRIES))
            self._pool = stack.enter_context(ThreadPoolExecutor(max_workers=1))
            self._stack = stack.pop_all()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool | None:
        if exc_type is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            return self._stack.__exit__(exc_type, exc, tb)
        if not self._finished:
            err = RuntimeError(f"{self.out}: the run's folder was closed before finish(); "
                               "nothing was replaced")
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._stack.__exit__(RuntimeError, err, None)
            raise err
        return self._stack.__exit__(None, None, None)

    def errors(self, name: str, errors: ErrorData) -> None:
        """Start writing the per-sample errors file of configuration ``name``'s
        ``errors`` (an :data:`~rtls_eval.results.ErrorsHook`: the errors its result will
        hold, whose rows must not change afterwards)."""
        if self._finished:
            raise RuntimeError("errors() after finish()")
        (self._tmp / "errors").mkdir(exist_ok=True)
        part = self._tmp / "errors" / f".{self._count}.parquet.part"
        self._count += 1
        if name in self._handed:  # handed again: the later frame is the one
            self._stale.append(self._handed[name][1:])
        rows = errors.rows
        assert rows is not None, "handed errors keep their rows"
        self._handed[name] = (errors, part, self._pool.submit(
            write_errors_file, rows, part, point_columns=errors.point_columns))

    def finish(self, result: CampaignResult, *, figures: bool = True, svg: bool = False
               ) -> dict[str, Path]:
        """Write everything else of ``result`` (and draw its figures), wait for the errors
        files, and return what was written, by role, at its final path (valid once the
        block ends).

        Errors handed to :meth:`errors` that are not the ones ``result`` holds (or whose
        configuration ``result`` lacks) are not used: the result's own are written.
        """
        tmp = self._tmp
        pending: list[Future[None]] = []
        handed = {n: (f, p) for n, (f, p, _) in self._handed.items()}
        written = write_results(result, tmp, defer=lambda job: pending.append(
            self._pool.submit(job)), handed=handed)
        early = [(p, f) for _, p, f in self._handed.values()] + self._stale
        if figures:
            # matplotlib: only when drawn
            from rtls_eval.output.plotting import save_figures, usable_cores

            procs = 2 if usable_cores() > 1 else 1
            if procs > 1:
                # the errors files first: a fork shares this process's pages, and each one
                # the writer's buffers reuse while it lives is copied
                for _, fut in early:
                    fut.result()
                release_free_memory()  # the models' temporaries: before the room is judged
            for i, p in enumerate(save_figures(result, tmp / "figures", svg=svg,
                                               processes=procs, room=figure_worker_fits)):
                written[f"figure:{i}"] = p
        for _, fut in early:
            fut.result()  # a failed write fails the run (the folder is not swapped)
        for fut in pending:
            fut.result()
        for part, _ in early:
            part.unlink(missing_ok=True)  # handed frames the result did not use
        self._finished = True
        return {k: self.out / p.relative_to(tmp) for k, p in written.items()}


#: Resident memory of the figures' second process [bytes] when it is a new interpreter
#: (measured: 0.14-0.16 GB with what it draws; 0.25 GB leaves room for this process's own
#: growth while they draw) ...
FIGURE_WORKER_RSS = 250 * 2**20
#: ... and when it is a fork of this one (``plotting.FORK_WORKER``): only the memory it
#: writes is its own (measured: 71 MB at most on the 10^7-sample benchmark, this process
#: drawing the other half meanwhile; benchmarks/README.md) ...
FORKED_FIGURE_WORKER_RSS = 100 * 2**20
#: ... and the memory a run may reach with it [bytes] (issue 19's target), or its own peak
#: so far where that is higher: a large run draws on one process rather than raise its peak.
FIGURE_WORKER_MEMORY = 2**30


def figure_worker_fits(forked: bool) -> bool:
    """Whether this process's resident memory now plus the second figure process's
    (:data:`FORKED_FIGURE_WORKER_RSS` for a fork, else :data:`FIGURE_WORKER_RSS`) stays
    within the larger of its peak so far and :data:`FIGURE_WORKER_MEMORY` (False where the
    system does not say: ``/proc/self/status``). ``save_figures`` asks it once what the
    figures draw is made."""
    return room_for(FORKED_FIGURE_WORKER_RSS if forked else FIGURE_WORKER_RSS,
                    FIGURE_WORKER_MEMORY)


#: Rows of an errors file's row group (pyarrow's default, 1024 x 1024); the writer converts
#: the frame to Arrow one row group at a time.
ERRORS_ROW_GROUP_ROWS = 1 << 20


def write_errors_file(frame: pd.DataFrame, path: Path, *,
                      point_columns: PointColumns | None = None) -> None:
    """A configuration's per-sample errors file: the :data:`ERROR_FILE_COLUMNS` it has,
    Parquet with lz4.

    The frame goes to Arrow one row group (:data:`ERRORS_ROW_GROUP_ROWS`) at a time, so
    the writer holds a row group's copy of the frame, not a whole one (0.24 GB for 4.85 x
    10^6 UWB samples). The file is byte for byte the one a single
    ``pyarrow.parquet.write_table`` of the whole frame, with row groups of that size, writes.
    ``point_columns``: the columns ``frame`` keeps once per GT point (an
    :attr:`~rtls_eval.results.ErrorData.rows` frame), joined back a row group at a time.
    """
    have = point_columns.order if point_columns is not None else tuple(frame.columns)
    cols = [c for c in ERROR_FILE_COLUMNS if c in have]
    rows = ERRORS_ROW_GROUP_ROWS

    def arrow(start: int) -> pa.Table:
        part = frame.iloc[start:start + rows]
        if point_columns is not None:
            part = point_columns.join(part)
        # one conversion thread: the writer runs beside the evaluation, on the core it leaves
        return pa.Table.from_pandas(part, columns=cols, preserve_index=False, nthreads=1)

    table = arrow(0)
    with pq.ParquetWriter(path, table.schema, compression="lz4") as writer:
        writer.write_table(table, row_group_size=rows)
        del table
        for start in range(rows, len(frame), rows):
            writer.write_table(arrow(start), row_group_size=rows)


def write_results(result: CampaignResult, out_dir: str | Path, *,
                  defer: Callable[[Callable[[], None]], None] | None = None,
                  handed: Mapping[str, tuple[ErrorData, Path]] | None = None
                  ) -> dict[str, Path]:
    """Write results.json, the tables, models.json and per-sample errors into ``out_dir``
    (as they are: :func:`write_run` makes the folder atomic).

    Parameters
    ----------
    defer
        Runs each per-sample errors file's write (default: at once); :class:`RunWriter`
        passes a thread pool's submit, and waits for them.
    handed
        Per configuration, the errors whose file ``defer``'s executor is already writing,
        first in first out, and that file: when the result holds those very errors, the
        file is moved into place instead of written again (:class:`RunWriter`).

    Returns
    -------
    dict
        What was written, by role.
    """
    if handed and defer is None:
        raise ValueError("handed errors files need the executor that writes them (defer)")
    out = Path(out_dir)
    names = file_names([c.name for c in result.configurations])
    (out / "tables").mkdir(parents=True, exist_ok=True)
    (out / "errors").mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    doc = results_document(result)
    name = result.campaign.name
    tables: list[tuple[str, Any, int | dict[str, int], str]] = [
        ("table3", table3(doc), 0, "Table 3")]
    if any(c.gamma is not None for c in result.configurations):
        tables += [("table4", table4(doc), TABLE4_DECIMALS, "Table 4"),
                   ("table5", table5(doc), 0, "Table 5")]
        t6 = table6(doc)
        if t6 is not None:
            tables.append(("table6", t6, 2, "Table 6"))
    iso = iso18305_table(doc)
    if iso is not None:
        tables.append(("iso18305", iso, ISO18305_DECIMALS, "ISO/IEC 18305 metrics"))
    notes = {"table5": table5_notes(doc), "table6": table6_notes(doc)}
    for key, df, dec, title in tables:
        (out / "tables" / f"{key}.csv").write_text(to_csv(flat_index(df), decimals=6))
        md = to_markdown_any(df, decimals=dec, title=f"{title} — {name}")
        if notes.get(key):
            md += "\n" + "".join(f"- † {n}\n" for n in notes[key])
        (out / "tables" / f"{key}.md").write_text(md)
        written[key] = out / "tables" / f"{key}.csv"
    for cfg in result.configurations:
        if cfg.models:
            p = out / "tables" / f"models_{names[cfg.name]}.csv"
            comparison_table(list(cfg.models), unit_scale=100.0).assign(
                n_used=cfg.models_n, length_unit="cm").to_csv(p, index=False)
            written[f"models:{cfg.name}"] = p
        if cfg.detection is not None and cfg.detection.per_frame is not None:
            (out / "detection").mkdir(exist_ok=True)
            p = out / "detection" / f"{names[cfg.name]}.csv"
            cfg.detection.per_frame.to_csv(p, index=False, float_format="%.6f")
            written[f"detection:{cfg.name}"] = p
        if not _has_samples(cfg):
            continue
        p = out / "errors" / f"{names[cfg.name]}.parquet"
        frame = cfg.errors.rows
        assert frame is not None
        early = (handed or {}).get(cfg.name)
        job: Callable[[], None] = (
            partial(os.replace, early[1], p) if early is not None and early[0] is cfg.errors
            else partial(write_errors_file, frame, p,
                         point_columns=cfg.errors.point_columns))
        if defer is None:
            job()
        else:
            defer(job)
        written[f"errors:{cfg.name}"] = p
    models = models_document(result)
    if models["models"]:
        (out / "models.json").write_bytes(dumps(models))
        written["models"] = out / "models.json"
    (out / "results.json").write_bytes(dumps(doc))
    written["results"] = out / "results.json"
    return written


def models_document(result: CampaignResult) -> dict[str, Any]:
    """models.json: one Gamma :class:`ErrorModel` per fitted configuration."""
    models = []
    for c in result.configurations:
        g = c.gamma
        if g is None:
            continue
        m = ErrorModel.gamma(
            g.shape, g.scale, name=c.name, n=g.n,
            provenance={"campaign": result.campaign.name, "configuration": c.name,
                        "kind": c.kind, "system": c.system,
                        "fit": ("left-censored Gamma MLE, location 0 (values below "
                                f"{g.censored_below:g} m censored: {g.n_censored})"
                                if g.censored_below is not None else
                                "Gamma MLE, location 0, on sufficient statistics"),
                        "gof_mse": g.gof_mse, "ks": g.ks, "loglik": g.loglik,
                        "min_error_m": g.min_error, "rtls_eval_version": __version__})
        models.append(m.to_dict())
    return {"schema": "rtls-eval/models/1", "campaign": result.campaign.name, "models": models}
