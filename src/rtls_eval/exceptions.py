"""Exception hierarchy of rtls_eval.

Every error raised on bad input names what was wrong and where (file, line, field or key)
so that a user can fix the input without reading a traceback.
"""

from __future__ import annotations

import os
from pathlib import Path


class RtlsEvalError(Exception):
    """Base class of all rtls_eval errors."""


def shown_path(path: str | Path) -> str:
    """A path as a message shows it: relative to the working folder when it lies in it (as
    a user gives paths there), else as it is; so that one run's messages name files alike
    whether the path came from the command line or was resolved from a manifest."""
    text = str(path)
    try:
        if os.path.isabs(text):
            relative = os.path.relpath(text, os.getcwd())
            if relative != ".." and not relative.startswith(".." + os.sep):
                return relative
    except (OSError, ValueError):
        pass
    return text


class InputError(RtlsEvalError, ValueError):
    """Bad input: a file, manifest key, column or value that cannot be used.

    Parameters
    ----------
    message
        What is wrong and what was expected.
    path
        The file concerned, if any.
    line
        1-based line number in ``path`` (header is line 1 for CSV), if known.
    field
        Column or manifest key concerned, if any.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        self.detail = message
        where = []
        if self.path is not None:
            shown = shown_path(self.path)
            where.append(shown if line is None else f"{shown}:{line}")
        elif line is not None:
            where.append(f"line {line}")
        if field is not None:
            where.append(f"field {field!r}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class AlignmentError(RtlsEvalError):
    """Samples cannot be aligned with ground truth (no usable samples, inconsistent GT)."""


class FitError(RtlsEvalError):
    """A model cannot be fitted to the data (too few values, zeros, degenerate sample)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (what ``timeout``, systemd and CI runners send), raised in the main thread
    like Ctrl-C's KeyboardInterrupt, so that the same clean-up runs (staged outputs are
    removed, the previous ones stay) and the command exits 143."""


#: The signal that interrupted the run (set by the CLI's handlers), or None.
_INTERRUPTED: list[int] = []


def note_interrupt(signum: int) -> None:
    """Record that a signal interrupts the run (see :func:`interrupted`)."""
    _INTERRUPTED.append(signum)


def interrupted() -> int | None:
    """The signal that interrupted the run, or None: a reader whose library turned the
    interrupt into an error of its own (pandas' C parser makes it a ``ParserError``)
    re-raises it as the interrupt it was."""
    return _INTERRUPTED[-1] if _INTERRUPTED else None


def raise_interrupt() -> None:
    """Raise the recorded interrupt: :class:`Terminated` for SIGTERM, else
    KeyboardInterrupt."""
    import signal

    if interrupted() == signal.SIGTERM:
        raise Terminated
    raise KeyboardInterrupt


class InputWarning(UserWarning):
    """Partial or suspicious input that was used with a correction (sorted, counted, skipped)."""


class OutputError(RtlsEvalError):
    """An output cannot be written (the folder is a file, not writable, the disk is full).

    Nothing partial is left behind: outputs are staged and moved into place only when
    complete (:mod:`rtls_eval.fileio`).
    """

    def __init__(self, message: str, *, path: str | Path | None = None) -> None:
        self.path = None if path is None else str(path)
        super().__init__(f"{shown_path(self.path)}: {message}" if self.path else message)


#: Longest value quoted in a message [characters]; longer ones are cut with "…".
QUOTE_MAX = 60


def quote(value: object, limit: int = QUOTE_MAX) -> str:
    """``repr`` of a value for a one-line message, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"
