"""The validation boundary: what counts as a usable position, time or coordinate.

Every positions reader hands its frame to :func:`check_positions` (through
:func:`rtls_eval.io.registry.read_positions`, the one door of every reader, built-in or
registered), and every reference, truth and ground-truth reader classifies its coordinates
with :func:`coordinate_faults`. The rule lives here once:

- a time must be finite;
- x and y must be finite and at most :data:`MAX_COORDINATE_M` in magnitude (z too, when the
  system reports one; a NaN z means "no height");
- a NaN is counted as ``nan_position`` (``nan_time``), ``inf`` and ``-inf`` as
  ``infinite_position`` (``infinite_time``), a finite value beyond the bound (``1e300``,
  whose square overflows in every distance) as ``out_of_range_position``.

Rows that break it are not returned; they are counted by reason in the reader's
``meta.skipped``, with the first file:line where the reader knows it. With ``strict`` the
first one is a one-line :class:`~rtls_eval.exceptions.InputError` naming the file, line and
field. Library callers that bypass the readers are guarded where it matters:
:func:`rtls_eval.detection.candidate_pairs` and the camera fusion never pair a position that
breaks the rule.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from rtls_eval.exceptions import InputError

#: Largest coordinate magnitude accepted as a position [m]: 10,000 km, beyond any floor and
#: any Earth-centred frame (the Earth's radius is 6,371 km), far below the magnitude whose
#: square overflows float64 (1.3e154).
MAX_COORDINATE_M: float = 1e7

#: Reasons this boundary counts, with the sentence a note or an error uses.
REASONS: Mapping[str, str] = {
    "nan_time": "no time (NaN)",
    "infinite_time": "an infinite time",
    "nan_position": "no x/y position (NaN)",
    "infinite_position": "an infinite coordinate",
    "out_of_range_position": f"a coordinate beyond {MAX_COORDINATE_M:g} m",
}


def usable(values: np.ndarray, length_factor: float = 1.0) -> np.ndarray:
    """True where ``values`` is a usable coordinate: finite and within
    :data:`MAX_COORDINATE_M` once multiplied by ``length_factor`` (the source unit's
    metres; one pass: NaN and inf compare false)."""
    return np.asarray(np.abs(values) <= MAX_COORDINATE_M / length_factor, dtype=bool)


def usable_value(value: float, length_factor: float = 1.0) -> bool:
    """:func:`usable` of one coordinate (no array: the live path's per-message check)."""
    return abs(value) <= MAX_COORDINATE_M / length_factor


def usable_rows(xy: np.ndarray) -> np.ndarray:
    """True for the rows of ``xy`` [m] (n, k) whose every coordinate is usable
    (:func:`usable`)."""
    return np.asarray(usable(xy).all(axis=1), dtype=bool)


def coordinate_faults(
    x: np.ndarray, y: np.ndarray, z: np.ndarray | None = None, *, length_factor: float = 1.0
) -> dict[str, np.ndarray]:
    """Masks of the rows whose coordinates break the rule, by reason (disjoint, in the
    order of :data:`REASONS`): ``nan_position`` (x or y NaN), ``infinite_position`` (x, y
    or z infinite), ``out_of_range_position`` (a finite coordinate beyond the bound). A
    NaN z is no height, not a fault. Reasons with no row are left out. ``length_factor``:
    the coordinates' unit in metres (a reader that converts later)."""
    good = usable(x, length_factor) & usable(y, length_factor)
    if z is not None and z.size and z.strides != (0,):  # a broadcast NaN z: no height
        good &= usable(z, length_factor) | np.isnan(z)
    if bool(good.all()):
        return {}
    bad = ~good
    nan = bad & (np.isnan(x) | np.isnan(y))
    inf = bad & ~nan & (np.isinf(x) | np.isinf(y)
                        | (np.isinf(z) if z is not None and z.size else False))
    far = bad & ~nan & ~inf
    out = {"nan_position": nan, "infinite_position": inf, "out_of_range_position": far}
    return {k: m for k, m in out.items() if m.any()}


def time_faults(t: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the rows whose time is not finite, by reason (``nan_time``,
    ``infinite_time``); reasons with no row are left out."""
    good = np.isfinite(t)
    if bool(good.all()):
        return {}
    nan = np.isnan(t)
    out = {"nan_time": nan, "infinite_time": ~good & ~nan}
    return {k: m for k, m in out.items() if m.any()}


def row_faults(t: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray | None = None,
               *, length_factor: float = 1.0) -> dict[str, np.ndarray]:
    """:func:`time_faults` and :func:`coordinate_faults` together, disjoint (a row without a
    usable time is counted by its time)."""
    faults = time_faults(t)
    timeless = None
    for m in faults.values():
        timeless = m if timeless is None else timeless | m
    for k, m in coordinate_faults(x, y, z, length_factor=length_factor).items():
        m = m if timeless is None else m & ~timeless
        if m.any():
            faults[k] = m
    return faults


def nonfinite_faults(t: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray | None,
                     among: np.ndarray, *, length_factor: float = 1.0
                     ) -> dict[str, np.ndarray]:
    """The faults of :func:`row_faults` among the rows ``among`` other than NaN ones: for
    readers that count a missing (NaN) time or position under a vendor-specific reason of
    their own (``missing_data``, ``missing_timestamp``) and add these."""
    if not among.any():
        return {}
    out = {}
    for k, m in row_faults(t, x, y, z, length_factor=length_factor).items():
        if k not in ("nan_time", "nan_position"):
            m = m & among
            if m.any():
                out[k] = m
    return out


def describe(faults: Mapping[str, np.ndarray], where: Callable[[int], str]) -> str:
    """One clause per reason: ``infinite_position=1 (first on line 17)``; ``where`` gives
    the place of a row index (``"on line 17"``)."""
    return ", ".join(f"{k}={int(m.sum())} (first {where(int(np.argmax(m)))})"
                     for k, m in faults.items())


def raise_first(faults: Mapping[str, np.ndarray], *, path: str, line_of: Callable[[int], int]
                | None, values: Mapping[str, np.ndarray]) -> None:
    """The strict-mode error: the first faulty row's file, line and field, in one line.

    Raises
    ------
    InputError
        Always (when ``faults`` has a row).
    """
    first = min(int(np.argmax(m)) for m in faults.values())
    reason = next(k for k, m in faults.items() if m[first])
    def broken(column: str, v: np.ndarray) -> bool:
        x = float(v[first])
        if column == "t_s":  # a time is any finite number (UNIX seconds pass 10^7)
            return not np.isfinite(x)
        return not (abs(x) <= MAX_COORDINATE_M or (column == "z_m" and np.isnan(x)))

    field = next((c for c, v in values.items() if broken(c, v)), "t_s")
    value = values[field][first] if field in values else float("nan")
    raise InputError(f"{REASONS[reason]}: {value!r} ({reason})", path=path,
                     line=None if line_of is None else line_of(first), field=field)


def check_positions(
    frame: pd.DataFrame, *, path: str, strict: bool = False
) -> tuple[pd.DataFrame, dict[str, int], str | None]:
    """The boundary every positions reader's frame passes: the rows that break the rule
    dropped and counted.

    Readers that know the file lines count their faults with :func:`row_faults` before
    this; what reaches here from a reader that does not (or from a registered reader) is
    named by its time and id.

    Parameters
    ----------
    frame
        Positions (``t_s``, ``x_m``, ``y_m``, optional ``z_m``).
    path
        The file read (for the note and the error).
    strict
        Raise at the first faulty row instead of dropping it.

    Returns
    -------
    (DataFrame, dict, str or None)
        The usable rows (``frame`` itself when all are), the count per reason, and the
        note saying what was dropped (None when nothing was).

    Raises
    ------
    InputError
        ``strict`` and a row breaks the rule.
    """
    t = frame["t_s"].to_numpy(dtype="float64")
    x = frame["x_m"].to_numpy(dtype="float64")
    y = frame["y_m"].to_numpy(dtype="float64")
    z = frame["z_m"].to_numpy(dtype="float64") if "z_m" in frame.columns else None
    faults = row_faults(t, x, y, z)
    if not faults:
        return frame, {}, None
    ids = frame["id"].to_numpy() if "id" in frame.columns else None

    def where(i: int) -> str:
        return f"at t = {t[i]!r} s" + ("" if ids is None else f", id {ids[i]}")

    values = {"t_s": t, "x_m": x, "y_m": y, **({} if z is None else {"z_m": z})}
    if strict:
        raise_first(faults, path=path, line_of=None, values=values)
    bad = np.zeros(len(frame), dtype=bool)
    for m in faults.values():
        bad |= m
    note = (f"{path}: {int(bad.sum())} row(s) without a usable time or position skipped "
            f"({describe(faults, where)})")
    counts = {k: int(m.sum()) for k, m in faults.items()}
    return frame[~bad].reset_index(drop=True), counts, note


__all__ = ["MAX_COORDINATE_M", "REASONS", "check_positions", "coordinate_faults",
           "describe", "nonfinite_faults", "raise_first", "row_faults", "time_faults", "usable",
           "usable_rows"]
