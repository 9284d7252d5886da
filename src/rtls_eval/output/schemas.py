"""The JSON Schemas of rtls-eval's contracts: results.json, models.json and the campaign
manifest (``rtls-eval schema NAME``). results and models ship as package data; the manifest's
is built from the loader's own keys (:func:`rtls_eval.campaign.manifest_schema`)."""

from __future__ import annotations

from typing import Any

import orjson

from rtls_eval.campaign import manifest_schema
from rtls_eval.choices import SchemaName
from rtls_eval.data import data_file


def json_schema(name: str | SchemaName) -> dict[str, Any]:
    """The JSON Schema of ``name`` ("results", "models" or "campaign")."""
    which = SchemaName(name)
    if which is SchemaName.campaign:
        return manifest_schema()
    doc: dict[str, Any] = orjson.loads(data_file(f"schemas/{which.value}.schema.json")
                                       .read_bytes())
    return doc
