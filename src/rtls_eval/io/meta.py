"""What a reader reports beside its DataFrame."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class ReadMeta:
    """Provenance and counts of one read.

    Attributes
    ----------
    format
        Reader name (the manifest ``format``).
    path
        File read.
    lines_read
        Data rows (or messages) read from the file, before any skipping.
    rows
        Rows in the returned frame.
    skipped
        Rows not returned, by reason (``{"nan_position": 3}``). ``lines_read - rows`` equals
        their sum: nothing is dropped without a reason.
    notes
        Corrections applied to what was returned (sorted timestamps, duplicates kept, ...).
    details
        Reader-specific figures (MQTT readers: messages per topic, per-tag availability,
        line numbers of every problem).
    """

    format: str
    path: str
    lines_read: int
    rows: int
    skipped: Mapping[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    details: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {
            "format": self.format,
            "path": self.path,
            "lines_read": self.lines_read,
            "rows": self.rows,
            "skipped": dict(self.skipped),
            "notes": list(self.notes),
            **({"details": dict(self.details)} if self.details else {}),
        }
