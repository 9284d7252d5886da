"""Exports for peer tools: each mobile configuration's aligned estimate and its reference
as TUM trajectories, so ``evo_traj`` / ``evo_ape`` can plot and score them; and every
configuration's per-sample errors as CSV with all their keys, for Excel and notebooks.

For every mobile configuration whose per-sample rows are kept, and every id in it::

    DIR/<configuration>[.<id>].estimate.tum    the system's positions at its own times
    DIR/<configuration>[.<id>].reference.tum   the ground truth interpolated at those times

The CSV export writes ``DIR/<configuration>.errors.csv`` per configuration that kept its
samples, with :data:`ERRORS_CSV_COLUMNS` (those the configuration has).

Both TUM files hold the same timestamps, so evo's nearest-time association pairs them exactly
as rtls_eval did, and ``evo_ape tum reference.tum estimate.tum`` reproduces the
configuration's RMSE (in 3D: z is written as 0 when a side has no height, so the APE is the
2D error rtls_eval reports). Orientation is the identity quaternion.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import orjson
import pandas as pd

from rtls_eval.config import MobileConfiguration
from rtls_eval.exceptions import InputError
from rtls_eval.fileio import staged_folder
from rtls_eval.io.tum import tum_lines
from rtls_eval.metrics import error_vectors
from rtls_eval.output.writers import file_names, slug
from rtls_eval.results import CampaignResult


def mobile_frames(result: CampaignResult) -> dict[str, pd.DataFrame]:
    """The aligned per-sample rows of each mobile configuration that kept them."""
    out: dict[str, pd.DataFrame] = {}
    for c in result.configurations:
        f = c.errors.frame
        if (isinstance(c.configuration, MobileConfiguration) and f is not None
                and {"x_gt_m", "y_gt_m"} <= set(f.columns)):
            out[c.name] = f
    return out


def mobile_frames_from_results(path: str | Path) -> dict[str, pd.DataFrame]:
    """The same from a results.json and its ``errors/`` files.

    Raises
    ------
    InputError
        A results.json without mobile per-sample files (e.g. from the Dask engine).
    """
    out = {n: f for n, (_, f) in error_frames_from_results(path, kinds=("mobile",)).items()}
    if not out:
        raise InputError("no mobile configuration with per-sample errors files to export",
                         path=path)
    return out


def export_tum(frames: Mapping[str, pd.DataFrame], out_dir: str | Path) -> list[Path]:
    """Write the TUM pairs of :func:`mobile_frames` into ``out_dir`` (as one unit).

    Returns
    -------
    list of Path
        The files written (estimate, reference, ...).
    """
    out = Path(out_dir)
    names = file_names(list(frames))
    written: list[str] = []
    plan: list[tuple[str, pd.DataFrame]] = []
    for name, f in frames.items():
        ids = [str(i) for i in pd.unique(f["id"])] if "id" in f.columns else []
        if len(ids) <= 1:
            plan.append((names[name], f))
        else:
            for i in ids:
                plan.append((f"{names[name]}.{slug(i)}", f[np.asarray(f["id"] == i)]))
    with staged_folder(out, owned=tuple(f"{b}.{k}.tum" for b, _ in plan
                                        for k in ("estimate", "reference"))) as tmp:
        for base, f in plan:
            t = f["t_s"].to_numpy(dtype="float64")
            z = np.zeros(t.size)
            est = np.c_[f["x_m"].to_numpy(dtype="float64"), f["y_m"].to_numpy(dtype="float64"), z]
            ref = np.c_[f["x_gt_m"].to_numpy(dtype="float64"),
                        f["y_gt_m"].to_numpy(dtype="float64"), z]
            for kind, xyz in (("estimate", est), ("reference", ref)):
                (tmp / f"{base}.{kind}.tum").write_text(tum_lines(t, xyz))
                written.append(f"{base}.{kind}.tum")
    return [out / w for w in written]


#: Columns of an errors CSV, in order (a configuration writes those it has; a delta has
#: ``delta_m`` and no GT columns).
ERRORS_CSV_COLUMNS: tuple[str, ...] = (
    "configuration", "kind", "t_s", "id", "camera", "point", "x_m", "y_m", "x_gt_m",
    "y_gt_m", "dx_m", "dy_m", "error_m", "delta_m")


def error_frames(result: CampaignResult) -> dict[str, tuple[str, pd.DataFrame]]:
    """(kind, per-sample rows) of every configuration and delta that kept them."""
    frames = {c.name: (c.kind, c.errors.frame) for c in result.configurations
              if c.errors.rows is not None}  # (each frame made once)
    return {name: (kind, f) for name, (kind, f) in frames.items()
            if f is not None and len(f.columns)}


def error_frames_from_results(path: str | Path, *, kinds: tuple[str, ...] | None = None
                              ) -> dict[str, tuple[str, pd.DataFrame]]:
    """The same from a results.json and its ``errors/`` files (only those of ``kinds``,
    when given: the others are not read).

    Raises
    ------
    InputError
        A results.json without per-sample files (e.g. from the Dask engine).
    """
    p = Path(path)
    doc = orjson.loads(p.read_bytes())
    out = {c["name"]: (str(c.get("kind", "")), pd.read_parquet(p.parent / c["errors_file"]))
           for c in doc.get("configurations", []) if c.get("errors_file")
           and (kinds is None or c.get("kind") in kinds)}
    if not out and kinds is None:
        raise InputError("no configuration with per-sample errors files to export", path=p)
    return out


def export_errors_csv(frames: Mapping[str, tuple[str, pd.DataFrame]], out_dir: str | Path
                      ) -> list[Path]:
    """Write one errors CSV per configuration into ``out_dir`` (as one unit): its name and
    kind on every row, the keys (time [s], id, camera, GT point), the measured and GT
    positions [m], the error vector dx, dy [m] and the error (or CV–UWB difference) [m].

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    names = file_names(list(frames))
    files = {name: f"{names[name]}.errors.csv" for name in frames}
    with staged_folder(out, owned=tuple(files.values())) as tmp:
        for name, (kind, f) in frames.items():
            cols: dict[str, object] = {"configuration": name, "kind": kind}
            vec = error_vectors(f)
            for c in ERRORS_CSV_COLUMNS[2:]:
                if c in f.columns:
                    cols[c] = f[c]
                elif c in ("dx_m", "dy_m") and vec is not None:
                    cols[c] = vec[0] if c == "dx_m" else vec[1]
            table = pd.DataFrame(cols, index=f.index)
            table.to_csv(tmp / files[name], index=False)  # floats as repr: they round-trip
    return [out / files[n] for n in frames]
