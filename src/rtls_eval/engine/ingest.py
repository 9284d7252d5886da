"""The Parquet campaign store's writer: ``rtls-eval ingest`` (the layout and the reader are
in :mod:`rtls_eval.io.store`).

The Parquet files hold canonical positions (the readers' output: units converted, tag
filters applied, unreadable records counted in ``store.json``). Clock offsets and camera
fusion stay in the manifest and are applied when the store is read, so they can change
without a new ingest. Ingest is incremental: an input file already ingested with the same
size and modification time is not read again; new files (a source ``path`` may be a glob
such as ``captures/uwb-*.jsonl.gz``) are appended as new Parquet parts.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import shutil
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pyarrow as pa
import pyarrow.parquet as pq
import tomli_w

from rtls_eval.campaign import Campaign, load_campaign
from rtls_eval.exceptions import OutputError
from rtls_eval.fileio import atomic_write, describe
from rtls_eval.io import read_positions
from rtls_eval.io.store import load_log, log_path


@dataclass(frozen=True)
class IngestReport:
    """What an ingest did.

    Attributes
    ----------
    store, manifest
        The store folder and its manifest.
    added, unchanged
        Input files read now / skipped as already ingested, by source.
    rows
        Positions written now, by source.
    parts
        Parquet files written now.
    skipped
        Records not stored (unreadable, filtered), by source and reason.
    """

    store: Path
    manifest: Path
    added: dict[str, list[str]] = field(default_factory=dict)
    unchanged: dict[str, list[str]] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    parts: int = 0
    skipped: dict[str, dict[str, int]] = field(default_factory=dict)



def _day_of(t: np.ndarray) -> np.ndarray:
    return np.floor(t / 86400.0).astype(np.int64)


def ingest(campaign: str | Path, store: str | Path) -> IngestReport:
    """Convert a campaign's sources into the Parquet store ``store`` (incrementally).

    The store changes as a unit: parts of this ingest are removed again when it fails (bad
    input, a full disk, Ctrl-C), and ``store.json`` is replaced last, so the store is the
    previous one or the new one.

    Raises
    ------
    InputError
        Bad manifest or input files (as the readers), or ``store`` is not a store.
    OutputError
        The store cannot be written.
    """
    camp = load_campaign(campaign)
    root = Path(store)
    if root.exists() and not root.is_dir():
        raise OutputError("exists and is a file, not a store folder", path=root)
    log = load_log(root)
    existed = root.exists()
    written: list[Path] = []
    stale: list[Path] = []
    try:
        rep = _ingest(camp, root, log, written, stale)
        log["campaign"] = camp.name
        atomic_write(log_path(root), orjson.dumps(log, option=orjson.OPT_INDENT_2))
    except BaseException as exc:
        for part in written:
            with contextlib.suppress(OSError):
                part.unlink()
        if not existed:  # a first ingest that failed leaves no half store behind
            shutil.rmtree(root, ignore_errors=True)
        else:  # the day and source folders this ingest made, now empty
            for folder in sorted({p.parent for p in written} | {p.parent.parent
                                                                for p in written},
                                 key=lambda q: len(q.parts), reverse=True):
                with contextlib.suppress(OSError):
                    folder.rmdir()
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write the store: {describe(exc)}",
                              path=getattr(exc, "filename", None) or root) from None
        raise
    for part in stale:  # parts of files that changed, replaced by this ingest
        part.unlink(missing_ok=True)
    _write_manifest(camp, root)
    return rep


def _ingest(camp: Campaign, root: Path, log: dict[str, Any], written: list[Path],
            stale: list[Path]) -> IngestReport:
    rep = IngestReport(store=root, manifest=root / "campaign.toml")
    n_parts = 0
    for name, spec in camp.sources.items():
        slog = log["sources"].setdefault(name, {"system": spec.system, "files": {}})
        for f in spec.paths or (spec.path,):
            st = f.stat()
            key = str(f)
            known = slog["files"].get(key)
            if known and known["size"] == st.st_size and known["mtime_ns"] == st.st_mtime_ns:
                rep.unchanged.setdefault(name, []).append(key)
                continue
            if known:  # the file changed (a capture still being recorded): replace its parts
                stale.extend(root / part for part in known["parts"])
            df, meta = read_positions(spec.format, str(f), system=spec.system,
                                      source_name=name, **dict(spec.options))
            tag = hashlib.sha1(f"{key}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()[:8]
            parts = []
            if len(df):
                days = _day_of(df["t_s"].to_numpy())
                for d in np.unique(days):
                    date = datetime.fromtimestamp(int(d) * 86400, UTC).strftime("%Y-%m-%d")
                    rel = Path("data") / f"source={name}" / f"day={date}" / \
                        f"{_stem(f)}-{tag}.parquet"
                    (root / rel).parent.mkdir(parents=True, exist_ok=True)
                    sel = df[days == d]
                    written.append(root / rel)
                    pq.write_table(pa.Table.from_pandas(sel, preserve_index=False), root / rel)
                    parts.append(rel.as_posix())
            slog["files"][key] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns,
                                  "format": spec.format, "lines_read": meta.lines_read,
                                  "rows": meta.rows, "skipped": dict(meta.skipped),
                                  "parts": parts}
            rep.added.setdefault(name, []).append(key)
            rep.rows[name] = rep.rows.get(name, 0) + len(df)
            for k, v in meta.skipped.items():
                rep.skipped.setdefault(name, {})[k] = rep.skipped.get(name, {}).get(k, 0) + v
            n_parts += len(parts)
    return replace(rep, parts=n_parts)


def _stem(p: Path) -> str:
    s = p.name
    for suf in (".gz", ".jsonl", ".json", ".txt", ".csv", ".parquet", ".pq"):
        s = s.removesuffix(suf)
    return s or "part"


def _write_manifest(camp: Campaign, root: Path) -> None:
    """The campaign's manifest with its sources reading the store and its ground-truth
    files copied into ``gt/``."""


    doc = copy.deepcopy(dict(camp.raw))
    base = camp.path.parent
    gt = root / "gt"
    gt.mkdir(exist_ok=True)

    def copied(rel: str) -> str:
        src = (base / rel).resolve()
        dst = gt / src.name
        if dst.exists() and dst.resolve() != src and dst.read_bytes() != src.read_bytes():
            dst = gt / f"{hashlib.sha1(str(src).encode()).hexdigest()[:6]}-{src.name}"
        if dst.resolve() != src:
            shutil.copyfile(src, dst)
        return dst.relative_to(root).as_posix()

    def copy_key(t: dict[str, Any], key: str) -> None:
        """A ground-truth file named by ``t[key]``: a path, or a table with a path."""
        v = t.get(key)
        if isinstance(v, str):
            t[key] = copied(v)
        elif isinstance(v, dict) and "path" in v:
            v["path"] = copied(v["path"])

    if "ground_truth" in doc:
        copy_key(doc["ground_truth"], "points")
    for kind, keys in (("static", ("windows",)), ("mobile", ("route", "reference")),
                       ("detection", ("truth",))):
        for t in _tables(doc.get(kind)):
            for key in keys:
                copy_key(t, key)
    new_sources = {}
    for name, s in doc["sources"].items():
        ns: dict[str, Any] = {"system": s["system"], "format": "store",
                              "path": f"data/source={name}"}
        for k in ("offset_s", "ids"):
            if k in s:
                ns[k] = s[k]
        cal = s.get("calibration", s.get("cameras"))
        if isinstance(cal, str):
            ns["calibration"] = copied(cal)
        new_sources[name] = ns
    doc["sources"] = new_sources
    head = (f"# rtls-eval store of {camp.name!r}, written by `rtls-eval ingest` from "
            f"{camp.path.name}.\n# Sources read the Parquet parts under data/; ground "
            "truth is copied into gt/.\n")
    atomic_write(root / "campaign.toml", head + tomli_w.dumps(doc))


def _tables(v: Any) -> list[dict[str, Any]]:
    if isinstance(v, dict):
        return [v]
    return list(v or [])


