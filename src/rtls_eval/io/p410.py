"""Time Domain P410 RcmRangeInfo logs -> LGV ranging rounds (r0..r2 [m], vPeak0..2).

A log line, as Time Domain's tools write it::

    Timestamp, RcmRangeInfo, MessageId, ResponderId, RangeStatus, ReqAntennaMode,
    RespAntennaMode, StopwatchTime, PrecisionRangeMm, CoarseRangeMm, FilteredRangeMm,
    PrecisionRangeErrEstMm, CoarseRangeErrEstMm, FilteredRangeErrEstMm,
    FilteredRangeVelocityMmPerSec, FilteredRangeVelocityMmPerSecErrEst, RangeMeasurementType,
    ReqLEDFlags, RespLEDFlags, Noise, Vpeak, CoarseTOFInBins, EmbeddedTimestamp

Lines of other message types are skipped and counted by type. Input is one log per anchor
(``{"AN0": path, "AN1": path, "AN2": path}``) or one log with a ``RequesterId`` column and
the anchors' ids. A ranging round is AN0's broadcast to a responder followed by AN1 and AN2
interrogating the same responder within ``round_s``; ``RangeStatus != 0`` is an
unavailable range (NaN).
"""

from __future__ import annotations

import csv
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError, quote
from rtls_eval.fileio import reading
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.tabular import numeric, read_table
from rtls_eval.schema import require_columns

#: The RcmRangeInfo fields, in order (the log's header line).
FIELDS: tuple[str, ...] = (
    "Timestamp", "RcmRangeInfo", "MessageId", "ResponderId", "RangeStatus", "ReqAntennaMode",
    "RespAntennaMode", "StopwatchTime", "PrecisionRangeMm", "CoarseRangeMm", "FilteredRangeMm",
    "PrecisionRangeErrEstMm", "CoarseRangeErrEstMm", "FilteredRangeErrEstMm",
    "FilteredRangeVelocityMmPerSec", "FilteredRangeVelocityMmPerSecErrEst",
    "RangeMeasurementType", "ReqLEDFlags", "RespLEDFlags", "Noise", "Vpeak", "CoarseTOFInBins",
    "EmbeddedTimestamp",
)
_NUMERIC = ("Timestamp", "ResponderId", "RangeStatus", "PrecisionRangeMm", "Vpeak")


def read_range_info(path: str | Path) -> tuple[pd.DataFrame, dict[str, int]]:
    """Parse the RcmRangeInfo records of one log.

    Returns
    -------
    (DataFrame, counts)
        ``t_s, responder, status, range_m, vpeak`` (and ``requester`` when the log has a
        RequesterId column), and counts: ``lines``, ``range_info``, ``skipped:<type>``.

    Raises
    ------
    InputError
        Missing file, an RcmRangeInfo line with too few fields or a non-numeric value
        (naming the line and field).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", path=p)
    header: list[str] = list(FIELDS)
    rows: list[list[str]] = []
    lines: list[int] = []
    counts: Counter[str] = Counter()
    with reading(p), p.open(newline="") as fh:
        for lineno, rec in enumerate(csv.reader(fh, skipinitialspace=True), start=1):
            if not rec or not "".join(rec).strip():
                continue
            counts["lines"] += 1
            first = rec[0].strip()
            if first == "Timestamp":
                header = [h.strip() for h in rec]
                counts["header"] += 1
                continue
            kind = rec[1].strip() if len(rec) > 1 else "?"
            if kind != "RcmRangeInfo":
                counts[f"skipped:{kind or '?'}"] += 1
                continue
            if len(rec) < len(header):
                raise InputError(f"RcmRangeInfo line has {len(rec)} fields, the header has "
                                 f"{len(header)}", path=p, line=lineno)
            rows.append([x.strip() for x in rec[: len(header)]])
            lines.append(lineno)
    counts["range_info"] = len(rows)
    df = pd.DataFrame(rows, columns=header)
    out = {}
    for col in (*_NUMERIC, *(("RequesterId",) if "RequesterId" in header else ())):
        if col not in df.columns:
            raise InputError(f"header lacks {col}", path=p, field=col)
        v = pd.to_numeric(df[col], errors="coerce")
        bad = np.flatnonzero(v.isna().to_numpy())
        if bad.size:
            raise InputError(f"non-numeric value {quote(df[col].iloc[bad[0]])}", path=p,
                             line=lines[bad[0]], field=col)
        out[col] = v.to_numpy()
    res = pd.DataFrame({
        "t_s": out["Timestamp"].astype("float64"),
        "responder": out["ResponderId"].astype("int64"),
        "status": out["RangeStatus"].astype("int64"),
        "range_m": out["PrecisionRangeMm"].astype("float64") / 1000.0,
        "vpeak": out["Vpeak"].astype("float64"),
    })
    if "RequesterId" in out:
        res["requester"] = out["RequesterId"].astype("int64")
    return res.sort_values("t_s", kind="stable").reset_index(drop=True), dict(counts)


def read_p410_rounds(
    logs: Mapping[str, str | Path] | str | Path,
    *,
    anchor_ids: Mapping[str, int] | None = None,
    round_s: float = 0.2,
) -> tuple[pd.DataFrame, ReadMeta]:
    """Group P410 range records into LGV ranging rounds.

    Parameters
    ----------
    logs
        ``{"AN0": path, "AN1": path, "AN2": path}`` (one log per anchor), or one path of a
        log with a RequesterId column (then ``anchor_ids`` maps AN0..AN2 to requester ids).
    round_s
        Longest time from AN0's range to AN1's and AN2's [s] (the paper's rounds take
        about 80 ms).

    Returns
    -------
    (DataFrame, ReadMeta)
        One row per round: ``t_s, responder, r0_m, r1_m, r2_m, vpeak0, vpeak1, vpeak2``
        (NaN where no reply or RangeStatus != 0); meta counts skipped message types, failed
        ranges and AN1/AN2 records that belong to no round.
    """
    per: dict[str, pd.DataFrame] = {}
    counts: Counter[str] = Counter()
    paths: list[str] = []
    if isinstance(logs, Mapping):
        for an in ("AN0", "AN1", "AN2"):
            if an not in logs:
                raise InputError(f"no log for {an}; give AN0, AN1 and AN2", field=an)
        for an in ("AN0", "AN1", "AN2"):
            df, c = read_range_info(logs[an])
            counts.update(c)
            per[an] = df
            paths.append(str(logs[an]))
    else:
        df, c = read_range_info(logs)
        counts.update(c)
        paths.append(str(logs))
        if "requester" not in df.columns:
            raise InputError("a single log needs a RequesterId column (or give one log per "
                             "anchor)", path=logs, field="RequesterId")
        if anchor_ids is None:
            raise InputError("anchor_ids (AN0..AN2 -> requester id) are needed for a single "
                             "log", path=logs, field="anchor_ids")
        for an in ("AN0", "AN1", "AN2"):
            per[an] = df[df["requester"] == int(anchor_ids[an])].reset_index(drop=True)
        counts["other_requester"] = int((~df["requester"].isin(
            [int(v) for v in anchor_ids.values()])).sum())
    base = per["AN0"].rename(columns={"range_m": "r0_m", "vpeak": "vpeak0", "status": "s0"})
    base = base[["t_s", "responder", "r0_m", "vpeak0", "s0"]]
    for k, an in ((1, "AN1"), (2, "AN2")):
        other = per[an].rename(columns={"range_m": f"r{k}_m", "vpeak": f"vpeak{k}",
                                        "status": f"s{k}", "t_s": f"t{k}_s"})
        other = other[[f"t{k}_s", "responder", f"r{k}_m", f"vpeak{k}", f"s{k}"]]
        base = pd.merge_asof(base.sort_values("t_s"), other.sort_values(f"t{k}_s"),
                             left_on="t_s", right_on=f"t{k}_s", by="responder",
                             direction="forward", tolerance=round_s)
        used = base[f"t{k}_s"].dropna().nunique()
        counts[f"orphan_{an}"] = int(len(other) - used)
    for k in range(3):
        failed = base[f"s{k}"].fillna(0).to_numpy() != 0
        counts[f"failed_AN{k}"] = int(failed.sum())
        base.loc[failed, [f"r{k}_m", f"vpeak{k}"]] = np.nan
    out = base[["t_s", "responder", "r0_m", "r1_m", "r2_m", "vpeak0", "vpeak1", "vpeak2"]]
    out = out.reset_index(drop=True)
    skipped = {k: v for k, v in counts.items() if k.startswith(("skipped:", "orphan_",
                                                                 "other_requester")) and v}
    meta = ReadMeta(format="p410", path=", ".join(paths), lines_read=int(counts["lines"]),
                    rows=len(out), skipped=skipped,
                    notes=tuple(f"{k}={v}" for k, v in counts.items()
                                if k.startswith("failed_") and v))
    return out, meta


#: Columns of a rounds table: the three ranges [m] and, optionally, their vPeak values.
ROUND_RANGE_COLUMNS: tuple[str, ...] = ("r0_m", "r1_m", "r2_m")
ROUND_VPEAK_COLUMNS: tuple[str, ...] = ("vpeak0", "vpeak1", "vpeak2")
#: Columns of a rounds table with the true positions (``rtls-eval lgv evaluate``).
TRUTH_ROUND_COLUMNS: tuple[str, ...] = ("position", "x_true_m", "y_true_m",
                                        *ROUND_RANGE_COLUMNS, *ROUND_VPEAK_COLUMNS)


def read_rounds(sources: Sequence[str | Path],
                anchor_ids: tuple[int, int, int] | None = None
                ) -> tuple[pd.DataFrame, ReadMeta | None]:
    """Ranging rounds from what a user has: a rounds table (CSV/Parquet with ``r0_m``,
    ``r1_m``, ``r2_m``[, ``vpeak0..2``]), one P410 log with a RequesterId column and
    ``anchor_ids`` (AN0, AN1, AN2), or three P410 logs (AN0, AN1, AN2).

    Returns
    -------
    (DataFrame, ReadMeta or None)
        The rounds; the P410 reader's meta (None for a rounds table).

    Raises
    ------
    InputError
        Another number of sources, one log without ``anchor_ids``, or a table whose range
        columns are missing or not numeric.
    """
    paths = [Path(p) for p in sources]
    if len(paths) == 3:
        return read_p410_rounds(dict(zip(("AN0", "AN1", "AN2"), paths, strict=True)))
    if len(paths) != 1:
        raise InputError("give one rounds table, one P410 log or three (AN0 AN1 AN2)",
                         field="SOURCE")
    p = paths[0]
    if p.suffix.lower() in (".csv", ".parquet", ".pq"):
        df = read_table(p)
        if "r0_m" in df.columns or anchor_ids is None:
            require_columns(df, ROUND_RANGE_COLUMNS, path=str(p))
            for c in (*ROUND_RANGE_COLUMNS, *ROUND_VPEAK_COLUMNS):
                if c in df.columns:
                    df[c] = numeric(df, c, path=str(p), field=c)
            return df, None
    if anchor_ids is None:
        raise InputError("one P410 log needs --anchor-ids AN0,AN1,AN2", path=p,
                         field="--anchor-ids")
    return read_p410_rounds(p, anchor_ids=dict(zip(("AN0", "AN1", "AN2"), anchor_ids,
                                                   strict=True)))


def parse_anchor_ids(text: str) -> tuple[int, int, int]:
    """``"101,102,103"`` -> the requester ids of AN0, AN1, AN2.

    Raises
    ------
    InputError
        Not three integers.
    """
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--anchor-ids takes three integers, got {quote(text)}",
                         field="--anchor-ids") from None
    if len(ids) != 3:
        raise InputError(f"--anchor-ids takes three ids, got {quote(text)}", field="--anchor-ids")
    return ids[0], ids[1], ids[2]


def read_truth_rounds(path: str | Path) -> pd.DataFrame:
    """A rounds table with the true positions (``rtls-eval lgv simulate`` writes one).

    Raises
    ------
    InputError
        A missing column of :data:`TRUTH_ROUND_COLUMNS`, or a non-numeric value.
    """
    df = read_table(path)
    require_columns(df, TRUTH_ROUND_COLUMNS, path=str(path))
    for c in TRUTH_ROUND_COLUMNS[1:]:
        df[c] = numeric(df, c, path=str(path), field=c)
    return df
