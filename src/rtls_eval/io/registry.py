"""The reader registry: manifest ``format`` -> reader function.

Readers register with :func:`register_reader`; :mod:`rtls_eval.io` imports the built-in
reader modules, so every format is known once the package is imported.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import pandas as pd

from rtls_eval.exceptions import InputError, InputWarning, quote
from rtls_eval.fileio import reading
from rtls_eval.io.meta import ReadMeta
from rtls_eval.validate import check_positions

ReaderFn = Callable[..., tuple[pd.DataFrame, ReadMeta]]

#: Options every positions reader accepts (the generic manifest source keys).
COMMON_OPTIONS: frozenset[str] = frozenset(
    {"columns", "time_unit", "length_unit", "system", "source_name"}
)


@dataclass(frozen=True)
class ReaderSpec:
    """A registered positions reader.

    Attributes
    ----------
    name
        The manifest ``format`` value.
    func
        ``func(path, **options) -> (DataFrame, ReadMeta)``.
    options
        Keyword options the reader accepts beyond :data:`COMMON_OPTIONS`.
    description
        One line for ``--help`` and error messages.
    """

    name: str
    func: ReaderFn
    options: frozenset[str]
    description: str = ""


READERS: dict[str, ReaderSpec] = {}


def register_reader(
    name: str, *, options: set[str] | frozenset[str] = frozenset(), description: str = ""
) -> Callable[[ReaderFn], ReaderFn]:
    """Register a positions reader under the manifest format ``name`` (decorator)."""

    def deco(func: ReaderFn) -> ReaderFn:
        READERS[name] = ReaderSpec(name, func, frozenset(options), description)
        return func

    return deco


def get_reader(name: str, *, path: str | None = None, key: str = "format") -> ReaderSpec:
    """Return the reader registered as ``name``.

    Raises
    ------
    InputError
        Naming the allowed formats when ``name`` is unknown.
    """
    try:
        return READERS[name]
    except KeyError:
        raise InputError(
            f"unknown format {quote(name)}; allowed: {', '.join(sorted(READERS))}",
            path=path,
            field=key,
        ) from None


def read_positions(fmt: str, path: str, **options: Any) -> tuple[pd.DataFrame, ReadMeta]:
    """Read a positions file with the reader registered for ``fmt``, through the validation
    boundary (:func:`rtls_eval.validate.check_positions`): every row returned has a finite
    time and usable coordinates; the others are counted in ``meta.skipped`` by reason
    (``strict = true``: the first is an error). ``origin_m`` ([x, y] or [x, y, z], metres)
    is added to every reader's coordinates, after their unit."""
    spec = get_reader(fmt, path=path)
    origin = options.pop("origin_m", None)
    with reading(path):
        frame, meta = spec.func(path, **options)
    if origin is not None:
        frame = shift_origin(frame, origin)
    frame, counts, note = check_positions(frame, path=path,
                                          strict=bool(options.get("strict", False)))
    if note is None:
        return frame, meta
    warnings.warn(note, InputWarning, stacklevel=2)
    skipped = dict(meta.skipped)
    for reason, k in counts.items():
        skipped[reason] = skipped.get(reason, 0) + k
    return frame, replace(meta, rows=len(frame), skipped=skipped, notes=(*meta.notes, note))


def origin_offsets(origin_m: Any) -> dict[str, float]:
    """``origin_m`` ([x, y] or [x, y, z], metres; None: none) as the offset of each
    coordinate column.

    Raises
    ------
    InputError
        Not two or three numbers.
    """
    o = [float(v) for v in (origin_m or ())]
    if len(o) not in (0, 2, 3):
        raise InputError(f"origin_m must be [x, y] or [x, y, z], got {o}", field="origin_m")
    return {"x_m": o[0] if o else 0.0, "y_m": o[1] if o else 0.0,
            "z_m": o[2] if len(o) == 3 else 0.0}


def shift_origin(frame: pd.DataFrame, origin_m: Any) -> pd.DataFrame:
    """``frame`` with ``origin_m`` ([x, y] or [x, y, z], metres) added to its coordinates."""
    shift = origin_offsets(origin_m)
    cols = {c: frame[c].to_numpy() + v for c, v in shift.items()
            if c in frame.columns and (c != "z_m" or v)}
    return frame.assign(**cols)
