"""Writing a campaign's results: results.json, tables and per-sample errors.

Layout of an output folder (``rtls-eval fit CAMPAIGN --out DIR``)::

    DIR/results.json                 the contract (docs/results-json.md)
    DIR/tables/table3.csv, .md       paper Table 3 [cm]
    DIR/errors/<configuration>.parquet  per-sample errors (or deltas)
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import orjson

from rtls_eval.pipeline import CampaignResult
from rtls_eval.tables import table3, to_csv, to_markdown

#: Columns of the per-sample error files (the rest is derivable or constant).
ERROR_FILE_COLUMNS: tuple[str, ...] = (
    "t_s", "id", "camera", "x_m", "y_m", "point", "x_gt_m", "y_gt_m", "error_m", "delta_m",
)


def slug(name: str) -> str:
    """File-system-safe name of a configuration: ``"UWB (tripod)" -> "UWB_tripod"``."""
    s = re.sub(r"[^A-Za-z0-9.-]+", "_", name).strip("_")
    return s or "configuration"


def dumps(doc: Any) -> bytes:
    """JSON bytes as rtls_eval writes them (indented, NaN as null, numpy arrays as lists)."""
    return orjson.dumps(doc, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY
                        | orjson.OPT_NON_STR_KEYS) + b"\n"


def results_document(result: CampaignResult) -> dict[str, Any]:
    """results.json content, with the relative paths of the per-sample error files."""
    doc = result.to_dict()
    for entry in doc["configurations"]:
        entry["errors_file"] = f"errors/{slug(entry['name'])}.parquet"
    return doc


def write_results(result: CampaignResult, out_dir: str | Path) -> dict[str, Path]:
    """Write results.json, Table 3 and per-sample errors into ``out_dir``.

    Returns
    -------
    dict
        What was written, by role.
    """
    out = Path(out_dir)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    (out / "errors").mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    doc = results_document(result)
    t3 = table3(result)
    (out / "tables" / "table3.csv").write_text(to_csv(t3))
    (out / "tables" / "table3.md").write_text(
        to_markdown(t3, title=f"Table 3 — {result.campaign.name}"))
    written["table3"] = out / "tables" / "table3.csv"
    for cfg in result.configurations:
        p = out / "errors" / f"{slug(cfg.name)}.parquet"
        cols = [c for c in ERROR_FILE_COLUMNS if c in cfg.data.columns]
        cfg.data[cols].to_parquet(p, index=False)
        written[f"errors:{cfg.name}"] = p
    (out / "results.json").write_bytes(dumps(doc))
    written["results"] = out / "results.json"
    return written
