"""Readers: one module per input format, each ``read_<fmt>(path, ...) -> (DataFrame, meta)``.

Readers are registered by the manifest's ``format`` key in :data:`READERS`
(:mod:`rtls_eval.io.registry`), so new formats
(MQTT captures, vendor logs) plug in without touching the pipeline::

    @register_reader("myformat", options={"tag_ids"})
    def read_myformat(path, **kw): ...
"""

from __future__ import annotations

# Importing the reader modules registers their formats.
from rtls_eval.io import (  # noqa: F401
    cv,
    dwm1001,
    motchallenge,
    poses,
    pozyx,
    quuppa,
    ranges,
    rosbag,
    sewio,
    store,
    tabular,
    tum,
)
from rtls_eval.io.meta import ReadMeta
from rtls_eval.io.registry import (
    COMMON_OPTIONS,
    READERS,
    ReaderSpec,
    get_reader,
    read_positions,
    register_reader,
)

__all__ = [
    "COMMON_OPTIONS",
    "READERS",
    "ReadMeta",
    "ReaderSpec",
    "get_reader",
    "read_positions",
    "register_reader",
]
