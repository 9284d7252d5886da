"""Convert MQTT captures to canonical positions (``rtls-eval convert``)."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import islice
from pathlib import Path

import pandas as pd

from rtls_eval.choices import CaptureKind
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import reading, staged_file
from rtls_eval.io.captures import (
    CaptureLog,
    Message,
    check_container,
    iter_messages,
    topic_matches,
)
from rtls_eval.io.cv import CV_TOPICS, read_cv_mqtt
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.pozyx import POZYX_TOPICS, read_pozyx

#: Message kinds a capture may hold.
KINDS: tuple[str, ...] = ("pozyx", "cv")


def kind_of(m: Message) -> str | None:
    """``pozyx``, ``cv`` or None, from the topic or else the payload's shape."""
    if m.topic is not None:
        if m.topic == "tags" or m.topic.startswith("tags/"):
            return "pozyx"
        if m.topic.startswith("cv/"):
            return "cv"
    p = m.payload
    if isinstance(p, list) and p:
        p = p[0][0] if isinstance(p[0], list) and p[0] else p[0]
    if isinstance(p, dict):
        if "tagId" in p:
            return "pozyx"
        if "detections" in p:
            return "cv"
    return None


def sniff_kinds(path: str | Path, *, container: str | None = None, n: int = 2000
                ) -> list[str]:
    """Kinds found in the first ``n`` readable messages of a capture."""
    found: set[str] = set()
    for m in islice(iter_messages(path, container=container, log=CaptureLog(path)), n):
        k = kind_of(m)
        if k is not None:
            found.add(k)
    return [k for k in KINDS if k in found]


#: Containers that record topics.
TOPIC_CONTAINERS: tuple[str, ...] = ("jsonl", "mosquitto-v", "mosquitto-f")


def _not_pozyx(meta: ReadMeta) -> int:
    """Records of a Pozyx read that were other messages (another topic or shape)."""
    sk = meta.skipped
    return sk.get("other_topic", 0) + sk.get("wrong_shape", 0)


#: File suffixes :func:`write_positions` writes.
POSITION_SUFFIXES: tuple[str, ...] = (".parquet", ".pq", ".csv")


def write_positions(df: pd.DataFrame, out: str | Path) -> Path:
    """Write a positions frame as Parquet or CSV (by the suffix; CSV with exact floats).

    Raises
    ------
    InputError
        Another suffix.
    """
    p = Path(out)
    if p.suffix.lower() not in POSITION_SUFFIXES:
        raise InputError("output must end in .parquet or .csv", path=p, field="--out")
    with staged_file(p) as tmp:  # complete or absent
        if p.suffix.lower() == ".csv":
            df.to_csv(tmp, index=False, float_format="%.17g")
        else:
            df.to_parquet(tmp, index=False)
    return p


def convert_capture(path: str | Path, *, kind: str | CaptureKind = "auto",
                    tags: Sequence[str] | None = None, cameras: Sequence[str] | None = None,
                    container: str | None = None, strict: bool = False
                    ) -> tuple[pd.DataFrame, list[ReadMeta]]:
    """Read a capture's Pozyx positions and/or CV detections into one positions frame.

    Parameters
    ----------
    path
        Capture file.
    kind
        ``pozyx``, ``cv``, or ``auto`` (every kind found in the capture's first messages).
    tags, cameras
        Filters passed to the readers.
    container, strict
        As for the readers.

    Returns
    -------
    (pandas.DataFrame, list of ReadMeta)
        Positions sorted by time (``system`` tells UWB from CV), and one meta per kind.

    Raises
    ------
    InputError
        Unknown kind, or nothing readable in the capture.
    """
    with reading(path):
        return _convert_capture(path, kind=kind, tags=tags, cameras=cameras,
                                container=container, strict=strict)


def _skipped(meta: ReadMeta) -> str:
    """``reason=count (first on line L)`` of what a reader skipped."""
    probs = meta.details.get("problems", {})
    out = []
    for k, v in meta.skipped.items():
        lines = probs.get(k, {}).get("lines") or []
        out.append(f"{k}={v}" + (f" (first on line {lines[0]})" if lines else ""))
    return ", ".join(out)


def _convert_capture(path: str | Path, *, kind: str | CaptureKind,
                     tags: Sequence[str] | None, cameras: Sequence[str] | None,
                     container: str | None, strict: bool
                     ) -> tuple[pd.DataFrame, list[ReadMeta]]:
    container = check_container(container, path)
    kind = kind.value if isinstance(kind, CaptureKind) else kind
    if kind not in ("auto", *KINDS):
        raise InputError(f"unknown kind {kind!r}; allowed: auto, {', '.join(KINDS)}",
                         path=path, field="--kind")
    frames, metas = [], []
    if kind in ("auto", "pozyx"):
        df, meta = read_pozyx(path, tags=tags, container=container, strict=strict,
                              topics=POZYX_TOPICS if container in TOPIC_CONTAINERS else None)
        topics = list(meta.details.get("topics", {}))
        if kind == "pozyx" or meta.lines_read - _not_pozyx(meta) > 0:
            frames.append(df)
            metas.append(meta)
    if kind == "cv" or (kind == "auto" and (
            any(topic_matches(p, t) for t in topics for p in CV_TOPICS)
            if container in TOPIC_CONTAINERS else "cv" in sniff_kinds(path,
                                                                       container=container))):
        df, meta = read_cv_mqtt(path, cameras=cameras, container=container, strict=strict,
                                topics=CV_TOPICS if container in TOPIC_CONTAINERS else None)
        frames.append(df)
        metas.append(meta)
    if not frames:
        raise InputError("no Pozyx or CV message found in the capture; give --kind",
                         path=path, field="--kind")
    if sum(len(f) for f in frames) == 0:  # nothing converted: say why, never exit 0
        why = "; ".join(_skipped(m) for m in metas if m.skipped) or "no records"
        raise InputError(f"no position in the capture ({why}); is it an MQTT capture?",
                         path=path)
    if len(frames) == 1:
        return frames[0], metas
    out = pd.concat([f.astype({c: str for c in ("system", "id", "camera") if c in f})
                     for f in frames], ignore_index=True)
    out = out.sort_values("t_s", kind="stable").reset_index(drop=True)
    return out, metas
