"""Shared machinery of the MQTT message readers (Pozyx, CV): flat record tables.

A reader turns each message into *records* (Pozyx updates, CV detections) of a fixed flat
pyarrow schema. ``jsonl`` captures are parsed in blocks by pyarrow's JSON reader with an
explicit schema (the fast path); a block that does not fit the schema (a torn line, a
payload of another shape, a number where a string belongs) is re-read message by message
with orjson, so one bad line costs one line and not its block.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.json as pj

from rtls_eval.exceptions import InputError, quote
from rtls_eval.io.captures import (
    Block,
    CaptureLog,
    Message,
    check_container,
    iter_blocks,
    iter_messages,
    topic_matches,
)
from rtls_eval.io.meta import ReadMeta
from rtls_eval.schema import Unit, length_factor

#: A line that is a bare JSON ``null`` (after blanks). pyarrow's JSON reader crashes the
#: process on one that starts the text it parses (or one of the chunks it splits it into)
#: (apache/arrow#47409, pyarrow 26): blocks holding one are read message by message.
#: Two patterns: the first line, and the others, searched by Arrow's RE2 over the block
#: (0.03 s over a 365 MB capture, against 0.14 s for Python's ``re``).
_NULL_LINE = r"\n[ \t\r]*null"
_NULL_FIRST = re.compile(rb"[ \t\r]*null")


def has_null_line(view: memoryview) -> bool:
    """Whether a block of lines holds a line that is a bare ``null`` (see
    :data:`_NULL_LINE`); the block is searched in place, not copied."""
    if _NULL_FIRST.match(view):
        return True
    text = pa.Array.from_buffers(pa.large_binary(), 1, [
        None, pa.py_buffer(np.array([0, len(view)], dtype=np.int64)), pa.py_buffer(view)])
    return bool(pc.match_substring_regex(text, _NULL_LINE)[0].as_py())


#: Flattens one parsed pyarrow block into a record table, or None when the block holds
#: anything the fast path does not handle.
FastFn = Callable[[pa.Table, int, CaptureLog], pa.Table | None]
#: Turns one message into record rows (dicts of the flat schema's fields).
SlowFn = Callable[[Message, CaptureLog], Iterable[dict[str, Any]]]


def read_records(
    path: str | Path, *, container: str | None, log: CaptureLog, flat: pa.Schema,
    envelope: pa.Schema | None, fast: FastFn | None, slow: SlowFn,
    topics: Sequence[str] | None, topic_counts: dict[str, int],
    chunk_bytes: int = 32 << 20,
) -> tuple[pa.Table, int]:
    """Read every record of a capture into one table of schema ``flat``.

    Parameters
    ----------
    path, container, log
        The capture, its container (None: detect) and where problems are counted.
    flat
        Schema of the record table (must contain ``line`` and ``t_rx``).
    envelope, fast
        pyarrow schema of a ``jsonl`` line and the block flattener (fast path); None to
        read everything message by message.
    slow
        Per-message fallback.
    topics
        MQTT topic filters; messages on other topics are counted in ``log``
        (``other_topic``). None accepts every topic (and containers without topics).
    topic_counts
        Filled with messages per topic.

    Returns
    -------
    (pyarrow.Table, int)
        The records and the number of messages read.
    """

    container = check_container(container, path)
    tables: list[pa.Table] = []
    n_msgs = 0
    payload_type = None if envelope is None else envelope.field("payload").type
    # a file of bare payloads (a websocket recording) parses as the payload's own struct
    bare = container == "lines" and isinstance(payload_type, pa.StructType)
    if (container == "jsonl" or bare) and fast is not None and envelope is not None:
        schema = pa.schema(list(payload_type)) if bare else envelope  # type: ignore[arg-type]
        po = pj.ParseOptions(explicit_schema=schema, unexpected_field_behavior="ignore")
        ro = pj.ReadOptions(block_size=4 << 20, use_threads=True)
        line = 1
        for blk in iter_blocks(path, chunk_bytes=chunk_bytes):
            block = _fast_block(blk, line, po, ro, path, log, topics, topic_counts, fast,
                                bare)
            if block is not None:
                tb, n_rows = block
                line += n_rows
            else:
                data = blk.tobytes()
                msgs = iter_messages(path, container=container, log=log, start_line=line,
                                     data=data)
                tb, n_rows = _slow_block(msgs, flat, slow, log, topics, topic_counts)
                line += blk.count_lines()
            tables.append(tb)
            n_msgs += n_rows
    else:
        msgs = iter_messages(path, container=container, log=log)
        block_tb, n_msgs = _slow_block(msgs, flat, slow, log, topics, topic_counts)
        tables.append(block_tb)
    if not tables:
        return flat.empty_table(), n_msgs
    return pa.concat_tables(tables).cast(flat), n_msgs


def _fast_block(blk: Block, line: int, po: Any, ro: Any, path: str | Path, log: CaptureLog,
                topics: Sequence[str] | None, topic_counts: dict[str, int], fast: FastFn,
                bare: bool = False) -> tuple[pa.Table, int] | None:
    """Parse a block with pyarrow; None when it must be read message by message. A
    ``bare`` block holds payloads without envelopes (no receive time, no topic)."""


    if has_null_line(blk.view):
        return None  # a bare null line: message by message (see _NULL_LINE)
    # pyarrow parses without the GIL: count the lines meanwhile.
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(pj.read_json, pa.BufferReader(pa.py_buffer(blk.view)),
                          parse_options=po, read_options=ro)
        n_lines = blk.count_lines() + (not blk.ends_with_newline())
        try:
            tb = fut.result()
        except pa.ArrowInvalid:
            return None
    if tb.num_rows != n_lines:
        return None  # blank lines: row numbers would not be line numbers
    if bare:
        n = tb.num_rows
        tb = pa.table({"t_rx": pa.nulls(n, pa.float64()), "topic": pa.nulls(n, pa.string()),
                       "payload": pa.StructArray.from_arrays(
                           [c.combine_chunks() for c in tb.columns], fields=list(tb.schema))})
    # Count into scratch copies: they are merged only if the block is taken.
    scratch = CaptureLog(path, strict=log.strict)
    counts: dict[str, int] = {}
    out = fast(_filter_topics(tb, topics, scratch, counts, line), line, scratch)
    if out is None:
        return None
    log.merge(scratch)
    for k, v in counts.items():
        topic_counts[k] = topic_counts.get(k, 0) + v
    return out, tb.num_rows


def _filter_topics(tb: pa.Table, topics: Sequence[str] | None, log: CaptureLog,
                   counts: dict[str, int], first: int) -> pa.Table:

    enc = pc.dictionary_encode(tb.column("topic")).combine_chunks()
    vc = pc.value_counts(enc)
    for item in vc.to_pylist():
        key = "(none)" if item["values"] is None else str(item["values"])
        counts[key] = counts.get(key, 0) + int(item["counts"])
    if topics is None:
        return tb
    names = enc.dictionary.to_pylist()
    ok = np.array([t is not None and any(topic_matches(p, t) for p in topics) for t in names],
                  dtype=bool)
    codes = enc.indices.to_numpy(zero_copy_only=False)
    valid = ~np.asarray(enc.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    keep = np.zeros(len(codes), dtype=bool)
    keep[valid] = ok[codes[valid].astype(np.int64)]
    n_bad = int((~keep).sum())
    if n_bad:
        log.bad("other_topic", first + int(np.flatnonzero(~keep)[0]),
                "message on a topic the reader does not take", n=n_bad, field="topic")
        tb = tb.filter(pa.array(keep))
    return tb


def _slow_block(msgs: Iterator[Message], flat: pa.Schema, slow: SlowFn, log: CaptureLog,
                topics: Sequence[str] | None, counts: dict[str, int]
                ) -> tuple[pa.Table, int]:
    cols: dict[str, list[Any]] = {f.name: [] for f in flat}
    n = 0
    for m in msgs:
        n += 1
        key = "(none)" if m.topic is None else m.topic
        counts[key] = counts.get(key, 0) + 1
        if topics is not None and m.topic is not None and not any(
                topic_matches(p, m.topic) for p in topics):
            log.bad("other_topic", m.line or None, f"topic {quote(m.topic)} is not read",
                    field="topic")
            continue
        for rec in slow(m, log):
            for name, lst in cols.items():
                lst.append(rec.get(name))
    return pa.table({f.name: pa.array(cols[f.name], type=f.type) for f in flat}), n


def num(v: Any) -> float | None:
    """``v`` as a float when it is a JSON number (not a bool), else None."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v)


def column(tb: pa.Table, name: str, dtype: str = "float64") -> np.ndarray:
    """A record column as numpy (nulls as NaN for floats)."""
    a = tb.column(name)
    if isinstance(a, pa.ChunkedArray) and a.num_chunks != 1:
        a = a.combine_chunks()
    if dtype == "float64":
        return np.asarray(a.to_numpy(zero_copy_only=False), dtype="float64")
    return np.asarray(a.to_numpy(zero_copy_only=False))


def categorical(a: pa.ChunkedArray | pa.Array) -> pd.Categorical:
    """A string column as a pandas Categorical (dictionary-encoded by pyarrow)."""

    enc = pc.dictionary_encode(a)
    if isinstance(enc, pa.ChunkedArray):
        enc = (enc.combine_chunks() if enc.num_chunks
               else pa.array([], pa.string()).dictionary_encode())
    cats = [str(c) for c in enc.dictionary.to_pylist()]
    codes = enc.indices.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int32)
    return pd.Categorical.from_codes(codes, categories=pd.Index(cats, dtype=object),
                                     validate=False)


def first_line(lines: np.ndarray, mask: np.ndarray) -> int | None:
    """The smallest nonzero line number among ``mask``, or None."""
    sel = lines[mask]
    sel = sel[sel > 0]
    return int(sel.min()) if sel.size else None


def fixed_schema(path: str | Path, fmt: str, noun: str, system: str, columns: Any,
                 time_unit: Unit, length_unit: Unit) -> float:
    """Check that a fixed-schema reader got no column map and seconds; return the factor of
    ``length_unit`` to metres.

    Raises
    ------
    InputError
        A column map, a time unit other than s, or an unknown length unit.
    """

    if columns is not None:
        raise InputError(f"{fmt} has a fixed {noun} schema: remove 'columns'", path=path,
                         field="columns")
    if time_unit != "s":
        raise InputError(f"{system} timestamps are UNIX seconds: remove 'time_unit'",
                         path=path, field="time_unit")
    return length_factor(length_unit, path=str(path))


#: Reasons counted per message (the message never became records).
MESSAGE_REASONS: tuple[str, ...] = ("malformed_line", "payload_not_json", "payload_not_utf8",
                                    "other_topic", "wrong_shape_message")


def finish(df: pd.DataFrame, log: CaptureLog, *, path: str | Path, fmt: str, n_rows: int,
           n_msgs: int, topics: dict[str, int], details: dict[str, Any], key: str
           ) -> tuple[pd.DataFrame, ReadMeta]:
    """Sort by time, drop repeated (``key``, t_s) records (QoS 1 redeliveries) and build
    the meta of an MQTT reader; ``n_rows`` records were read, besides the messages that
    never became records (:data:`MESSAGE_REASONS`, one record each)."""
    n_records = n_rows + sum(log.counts.get(r, 0) for r in MESSAGE_REASONS)
    notes: list[str] = []
    keys = [df[k].cat.codes.to_numpy() for k in ("camera", key) if k in df.columns]
    order = np.lexsort((*keys, df["t_s"].to_numpy()))
    if np.any(order != np.arange(len(order))):
        df = df.take(order).reset_index(drop=True)
        keys = [k[order] for k in keys]
    t = df["t_s"].to_numpy()
    dup = np.zeros(len(df), dtype=bool)
    if len(df) > 1:
        dup[1:] = t[1:] == t[:-1]
        for k in keys:
            dup[1:] &= k[1:] == k[:-1]
    n_dup = int(dup.sum())
    if n_dup:
        log.bad("duplicate", None, "same source and timestamp as an earlier record", n=n_dup)
        df = df[~dup].reset_index(drop=True)
    skipped = {r: c for r, c in log.counts.items()}
    if skipped:
        notes.append(f"{path}: {sum(skipped.values())} record(s) not returned: "
                     f"{log.summary()}")
    if "wrong_shape_message" in skipped:  # one name per reason in the report
        skipped["wrong_shape"] = skipped.get("wrong_shape", 0) + skipped.pop(
            "wrong_shape_message")
    meta = ReadMeta(format=fmt, path=str(path), lines_read=n_records, rows=len(df),
                    skipped=skipped, notes=tuple(notes),
                    details={"messages": n_msgs, "topics": topics, "problems": log.to_dict(),
                             **details})
    return df, meta
