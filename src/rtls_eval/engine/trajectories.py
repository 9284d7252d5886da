"""One-off evaluations without a manifest: two trajectories (``rtls_eval.compare``,
``rtls-eval ape``) and people detections against a truth (``rtls_eval.detect``,
``rtls-eval detect``).

A one-off comparison of an estimate (a UWB tag, a SLAM or VIO run) with a reference
(motion capture, a total station, RTK), as ``evo_ape tum ref.txt est.txt -a`` does: the
two are read in any layout rtls-eval reads (TUM, CSV, Parquet, KITTI, EuRoC, or arrays and
DataFrames), the estimate is compared with the reference interpolated at its times, and
the result is the one of a campaign of one ``[[mobile]]`` configuration: Table 3, the
Gamma model and its intervals, with every choice in results.json. The comparison is built
as that manifest, so it runs the same steps as ``rtls-eval fit``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
import pandas as pd

from rtls_eval.campaign import REFERENCE_FORMATS, parse_campaign
from rtls_eval.config import ALIGN_KINDS
from rtls_eval.exceptions import InputError, quote
from rtls_eval.results import CampaignResult
from rtls_eval.schema import Unit

#: Layouts of the two trajectories (``format``): the readers that hold one body each.
TRAJECTORY_FORMATS: tuple[str, ...] = ("tum", "csv", "parquet", "kitti", "euroc")
#: The plane evaluated, as the two coordinates of each pose that span it.
PLANES: Mapping[str, tuple[str, str, str]] = {"xy": ("x_m", "y_m", "z_m"),
                                              "xz": ("x_m", "z_m", "y_m"),
                                              "yz": ("y_m", "z_m", "x_m")}

#: A trajectory as ``compare`` takes it: a file, a DataFrame or an array.
Trajectory: TypeAlias = str | Path | pd.DataFrame | np.ndarray


def compare(reference: Trajectory, estimate: Trajectory, *, format: str = "tum",
            reference_format: str | None = None, estimate_format: str | None = None,
            align: str = "none", offset_s: float | str = 0.0, max_gap_s: float | None = None,
            plane: str = "xy", time_unit: Unit = "s", length_unit: Unit = "m",
            min_error_m: float | None = None, name: str = "ape",
            **evaluate_options: Any) -> CampaignResult:
    """Compare an estimated trajectory with a reference (see the module notes).

    Parameters
    ----------
    reference, estimate
        A file (in ``format``), a DataFrame with ``t_s, x_m, y_m[, z_m]`` [s, m], or an
        array of rows ``t, x, y[, z]`` [s, m].
    format, reference_format, estimate_format
        The files' layout: "tum" (the default), "csv" (canonical column names), "parquet",
        "kitti" (time = line index in ``time_unit``) or "euroc"; one for both, or each.
    align
        Frame registration of the estimate onto the reference: "none", "se2" or "sim2"
        (estimated jointly with the clock offset when ``offset_s = "estimate"``).
    offset_s
        Clock offset added to the estimate's times [s], or "estimate".
    max_gap_s
        Longest reference gap interpolated across [s] (default: the mobile default).
    plane
        The two pose coordinates that span the evaluated floor: "xy" (default), "xz"
        (KITTI's camera frame) or "yz".
    time_unit, length_unit
        Units of both files' numbers (KITTI: ``time_unit`` is the pose period).
    min_error_m
        Floor of the errors the model sees (the small-values policy; default: none).
    name
        The configuration's name (its row in the tables).
    **evaluate_options
        Passed to :func:`rtls_eval.engine.evaluate` (``models``, ``bootstrap``, ``seed``,
        ``on_errors``, ...).

    Returns
    -------
    CampaignResult
        One mobile configuration, ``result[name]``.

    Raises
    ------
    InputError
        An unknown format, plane or alignment; unreadable files; too little overlap.

    Examples
    --------
    >>> import numpy as np, rtls_eval
    >>> t = np.arange(0, 60, 0.1)
    >>> ref = np.c_[t, np.cos(t / 10), np.sin(t / 10)]
    >>> est = ref + np.c_[np.zeros_like(t), np.full_like(t, 0.05), np.zeros_like(t)]
    >>> r = rtls_eval.compare(ref, est, models=False)
    >>> round(r["ape"].stats.mean, 3)
    0.05
    """
    from rtls_eval.engine.evaluate import evaluate  # the engine: when a comparison runs

    if plane not in PLANES:
        raise InputError(f"plane must be one of {', '.join(PLANES)}, got {quote(plane)}",
                         field="plane")
    if align not in ALIGN_KINDS:
        raise InputError(f"align must be one of {', '.join(ALIGN_KINDS)}, got "
                         f"{quote(align)}", field="align")
    with tempfile.TemporaryDirectory(prefix="rtls-eval-ape-") as tmp:
        ref_path, ref_fmt = _as_file(reference, reference_format or format, Path(tmp), "reference")
        est_path, est_fmt = _as_file(estimate, estimate_format or format, Path(tmp), "estimate")
        x, y, z = PLANES[plane]
        columns = {"t_s": "t_s", "x_m": x, "y_m": y, "z_m": z}
        units: dict[str, Any] = {"time_unit": time_unit, "length_unit": length_unit}
        source: dict[str, Any] = {"system": "estimate", "format": est_fmt,
                                  "path": str(est_path), "offset_s": offset_s,
                                  "columns": _present(columns, est_path, est_fmt), **units}
        ref: dict[str, Any] = {"path": str(ref_path), "format": ref_fmt,
                               "columns": _present(columns, ref_path, ref_fmt), **units}
        mobile: dict[str, Any] = {"name": name, "source": "estimate", "reference": ref,
                                  "align": align}
        if max_gap_s is not None:
            mobile["max_gap_s"] = max_gap_s
        if min_error_m is not None:
            mobile["min_error_m"] = min_error_m
        doc = {"campaign": {"name": name}, "sources": {"estimate": source},
               "mobile": [mobile]}
        campaign = parse_campaign(doc, Path(tmp) / f"{name}.toml")
        return evaluate(campaign, **evaluate_options)


def _as_file(value: Trajectory, fmt: str, tmp: Path, what: str) -> tuple[Path, str]:
    """A trajectory as a file and its format: a path as given, arrays and DataFrames
    written to Parquet in ``tmp``."""
    if isinstance(value, str | Path):
        if fmt not in TRAJECTORY_FORMATS or fmt not in REFERENCE_FORMATS:
            raise InputError(f"unknown trajectory format {quote(fmt)}; allowed: "
                             f"{', '.join(TRAJECTORY_FORMATS)}", field="format")
        p = Path(value).resolve()
        if not p.exists():
            raise InputError(f"{what} not found", path=p)
        if fmt == "csv" and p.suffix.lower() in (".parquet", ".pq"):
            fmt = "parquet"
        return p, fmt
    if isinstance(value, np.ndarray):
        a = np.asarray(value, dtype="float64")
        if a.ndim != 2 or a.shape[1] not in (3, 4):
            raise InputError(f"the {what} array must have rows t, x, y[, z], got shape "
                             f"{a.shape}", field=what)
        frame = pd.DataFrame(a, columns=["t_s", "x_m", "y_m", "z_m"][:a.shape[1]])
    elif isinstance(value, pd.DataFrame):
        missing = [c for c in ("t_s", "x_m", "y_m") if c not in value.columns]
        if missing:
            raise InputError(f"the {what} DataFrame lacks {', '.join(missing)} (columns "
                             f"t_s, x_m, y_m[, z_m] in s and m)", field=what)
        frame = value[[c for c in ("t_s", "x_m", "y_m", "z_m") if c in value.columns]]
    else:
        raise InputError(f"the {what} must be a file, a DataFrame or an array, got "
                         f"{type(value).__name__}", field=what)
    if "z_m" not in frame.columns:
        frame = frame.assign(z_m=0.0)
    p = tmp / f"{what}.parquet"
    frame.to_parquet(p, index=False)
    return p, "parquet"


def _present(columns: Mapping[str, str], path: Path, fmt: str) -> dict[str, str]:
    """The column map of a file: the plane's coordinates, where the layout has them (a
    CSV or Parquet file names its columns canonically)."""
    if fmt in ("tum", "kitti", "euroc"):
        return dict(columns)
    from rtls_eval.io.tabular import read_table

    names = set(read_table(path).columns) if fmt == "csv" else set(
        pd.read_parquet(path).columns)
    return {k: v for k, v in columns.items() if v in names}


#: Layouts of ``detect``'s files.
DETECTION_FORMATS: tuple[str, ...] = ("csv", "parquet", "motchallenge")


def detect(truth: str | Path | pd.DataFrame, detections: str | Path | pd.DataFrame, *,
           gate_m: float | Sequence[float] = 0.5, format: str = "csv",
           truth_format: str | None = None, detections_format: str | None = None,
           time_unit: Unit = "s", length_unit: Unit = "m", name: str = "detection",
           **evaluate_options: Any) -> CampaignResult:
    """Evaluate people detections against a truth without a manifest: CLEAR-MOD, and with
    track ids MOTA, IDF1 and HOTA, at each gate (``rtls-eval detect``).

    Parameters
    ----------
    truth, detections
        Files (``format``) or DataFrames with ``t_s, x_m, y_m`` and ``id`` (the truth's
        people; the detections' track ids, if any).
    gate_m
        The gate(s) [m]; the first drives the errors.
    format, truth_format, detections_format
        "csv" (canonical column names), "parquet" or "motchallenge" (3D text; ``time_unit``
        is then the frame period).
    time_unit, length_unit
        Units of both files.
    **evaluate_options
        Passed to :func:`rtls_eval.engine.evaluate` (default ``models=False``).

    Returns
    -------
    CampaignResult
        One detection configuration, ``result[name].detection``.
    """
    from rtls_eval.engine.evaluate import evaluate

    gates = [float(g) for g in (gate_m if isinstance(gate_m, Sequence) else [gate_m])]
    evaluate_options.setdefault("models", False)
    with tempfile.TemporaryDirectory(prefix="rtls-eval-detect-") as tmp:
        t_path, t_fmt = _detection_file(truth, truth_format or format, Path(tmp), "truth")
        d_path, d_fmt = _detection_file(detections, detections_format or format, Path(tmp),
                                        "detections")
        units: dict[str, Any] = {"time_unit": time_unit, "length_unit": length_unit}
        source: dict[str, Any] = {"system": "cv", "format": d_fmt, "path": str(d_path),
                                  **units}
        if d_fmt != "motchallenge":
            source["columns"] = {k: k for k in ("t_s", "id", "x_m", "y_m")
                                 if k in _names(d_path, d_fmt)}
        ref: dict[str, Any] = {"path": str(t_path), "format": t_fmt, **units}
        if t_fmt != "motchallenge":
            ref["columns"] = {k: k for k in ("t_s", "id", "x_m", "y_m")
                              if k in _names(t_path, t_fmt)}
        doc = {"campaign": {"name": name}, "sources": {"detections": source},
               "detection": [{"name": name, "source": "detections", "truth": ref,
                              "gate_m": gates}]}
        campaign = parse_campaign(doc, Path(tmp) / f"{name}.toml")
        return evaluate(campaign, **evaluate_options)


def _detection_file(value: str | Path | pd.DataFrame, fmt: str, tmp: Path, what: str
                    ) -> tuple[Path, str]:
    if isinstance(value, pd.DataFrame):
        missing = [c for c in ("t_s", "x_m", "y_m") if c not in value.columns]
        if missing:
            raise InputError(f"the {what} DataFrame lacks {', '.join(missing)}", field=what)
        p = tmp / f"{what}.parquet"
        value.to_parquet(p, index=False)
        return p, "parquet"
    if fmt not in DETECTION_FORMATS:
        raise InputError(f"unknown detection format {quote(fmt)}; allowed: "
                         f"{', '.join(DETECTION_FORMATS)}", field="format")
    p = Path(value).resolve()
    if not p.is_file():
        raise InputError(f"{what} file not found", path=p)
    return p, ("parquet" if p.suffix.lower() in (".parquet", ".pq") else fmt)


def _names(path: Path, fmt: str) -> set[str]:
    """The column names of a CSV or Parquet file."""
    from rtls_eval.io.tabular import read_table

    return set(read_table(path).columns) if fmt == "csv" else set(
        pd.read_parquet(path).columns)
