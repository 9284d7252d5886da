"""Multi-camera CV fusion: confidence regions and best-camera selection (paper Algorithm 1).

The CV system is several independent cameras; each reports its own coordinates of a person.
Fusion keeps, per place, the detections of the best camera:

1. per-camera accuracy at each GT point of a static campaign (d_avg, SD, variance, numel;
   paper Fig. 11) from detections that carry their camera;
2. confidence regions per camera (polygons or ellipses in site metres): a camera is a
   candidate at a point only if the point lies in one of its regions;
3. Algorithm 1 picks c_best among the candidates (see :func:`select_best`);
4. the calibration (per point: candidates, statistics, c_best) is stored as JSON; fusing a
   campaign or a live stream assigns each frame to the nearest calibrated point and keeps
   the detection of that point's c_best (none when c_best did not detect: counted).

The paper's baseline, direct averaging of all cameras' simultaneous readings, is
:func:`baseline_average`.

Algorithm 1 (pseudo-code, the default): with s1, s2 the two candidates of lowest d_avg,
choose s2 if ``d_avg(s2)/d_avg(s1) < 1.3 and sd(s2)/sd(s1) < 1`` or
``var(s2)/var(s1) < 1.7 and numel(s2)/numel(s1) > 5``; otherwise s1. The paper's prose
states the second condition differently — the second camera "not less than 70% worse" in
mean accuracy with more than 5 times the samples — read here as
``d_avg(s2)/d_avg(s1) < 1.7 and numel(s2)/numel(s1) > 5`` (``rule="prose"``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd

from rtls_eval.align import take_rows
from rtls_eval.association import match
from rtls_eval.exceptions import InputError, InputWarning, quote
from rtls_eval.fileio import read_bytes
from rtls_eval.metrics import first_sight_codes, run_codes
from rtls_eval.schema import CV_FRAME_PERIOD_S
from rtls_eval.validate import usable_rows


@dataclass(frozen=True)
class Region:
    """A confidence region of one camera.

    Attributes
    ----------
    camera
        Camera name.
    polygon
        (K, 2) vertices [m], or None for an ellipse.
    centre, semi_axes, angle_deg
        Ellipse centre [m], semi-axes [m] and rotation [deg, counter-clockwise].
    """

    camera: str
    polygon: np.ndarray | None = None
    centre: tuple[float, float] | None = None
    semi_axes: tuple[float, float] | None = None
    angle_deg: float = 0.0

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """(N,) mask of the points (N, 2) [m] inside the region (boundary counts as inside)."""
        xy = np.atleast_2d(np.asarray(xy, dtype="float64"))
        if self.polygon is not None:
            return points_in_polygon(xy, self.polygon)
        assert self.centre is not None and self.semi_axes is not None
        th = math.radians(self.angle_deg)
        dx = xy[:, 0] - self.centre[0]
        dy = xy[:, 1] - self.centre[1]
        u = (dx * math.cos(th) + dy * math.sin(th)) / self.semi_axes[0]
        v = (-dx * math.sin(th) + dy * math.cos(th)) / self.semi_axes[1]
        return np.asarray(u * u + v * v <= 1.0 + 1e-12)

    @classmethod
    def from_table(cls, t: Mapping[str, Any], *, key: str = "cameras.regions") -> Region:
        """From a manifest table ``{camera = "cam1", polygon = [[x, y], ...]}`` or
        ``{camera = "cam1", ellipse = {centre = [x, y], semi_axes = [a, b], angle_deg = 0}}``.
        """
        allowed = {"camera", "polygon", "ellipse"}
        if not isinstance(t, Mapping):
            raise InputError("a region is a table {camera = ..., polygon = [...]}", field=key)
        unknown = sorted(set(t) - allowed)
        if unknown:
            raise InputError(f"unknown key {quote(unknown[0])}; allowed: "
                             f"{', '.join(sorted(allowed))}",
                             field=f"{key}.{unknown[0]}")
        if "camera" not in t:
            raise InputError("a region needs a camera", field=f"{key}.camera")
        cam = str(t["camera"])
        if ("polygon" in t) == ("ellipse" in t):
            raise InputError("a region needs exactly one of polygon or ellipse", field=key)
        if "polygon" in t:
            try:
                poly = np.asarray(t["polygon"], dtype="float64")
            except (TypeError, ValueError):
                poly = np.empty((0, 0))
            if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
                raise InputError("polygon must be a list of at least 3 [x, y] vertices",
                                 field=f"{key}.polygon")
            return cls(cam, polygon=poly)
        e = t["ellipse"]
        try:
            c = (float(e["centre"][0]), float(e["centre"][1]))
            ax = (float(e["semi_axes"][0]), float(e["semi_axes"][1]))
        except (KeyError, TypeError, IndexError, ValueError):
            raise InputError("ellipse needs centre = [x, y] and semi_axes = [a, b]",
                             field=f"{key}.ellipse") from None
        if min(ax) <= 0:
            raise InputError("ellipse semi-axes must be positive", field=f"{key}.ellipse")
        return cls(cam, centre=c, semi_axes=ax, angle_deg=float(e.get("angle_deg", 0.0)))

    def to_dict(self) -> dict[str, Any]:
        """Manifest/JSON form."""
        if self.polygon is not None:
            return {"camera": self.camera, "polygon": self.polygon.tolist()}
        return {"camera": self.camera, "ellipse": {"centre": list(self.centre or ()),
                                                   "semi_axes": list(self.semi_axes or ()),
                                                   "angle_deg": self.angle_deg}}


def points_in_polygon(xy: np.ndarray, poly: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """(N,) mask of points inside a polygon (even-odd rule; points within ``eps`` [m] of an
    edge count as inside), vectorised over points, looping over the few edges.

    Only the points in the polygon's bounding box widened by ``2 eps`` are examined (no
    other point can be inside or within ``eps``). Each edge computes its crossing only for
    the points in its band of y, and its distance only for the points in its own widened
    bounding box. An axis-aligned rectangle (the usual camera region) is one comparison per
    bound, and only the points of the widened box outside it are measured against its
    edges: the same answer as testing every point, at a fraction of the cost.
    """
    x, y = xy[:, 0], xy[:, 1]
    pad = 2.0 * eps
    poly = np.asarray(poly, dtype="float64")
    lo, hi = poly.min(axis=0) - pad, poly.max(axis=0) + pad
    box = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    out = np.zeros(len(xy), dtype=bool)
    rows = np.flatnonzero(box)
    if not rows.size:
        return out
    bx, by = x[rows], y[rows]
    if _is_rectangle(poly):
        x0, y0 = poly.min(axis=0)
        x1, y1 = poly.max(axis=0)
        # the even-odd rule on a rectangle: its two vertical edges flip points with
        # y0 <= y < y1 at x < x0 and at x < x1
        inside = (bx >= x0) & (bx < x1) & (by >= y0) & (by < y1)
        # the rest of the widened box is the shell within 2 eps of the border
        shell = np.flatnonzero(~inside)
        if shell.size:
            inside[shell] |= _polygon_mask(bx[shell], by[shell], poly, eps)[1]
    else:
        inside, on_edge = _polygon_mask(bx, by, poly, eps)
        inside |= on_edge
    out[rows] = inside
    return out


def _is_rectangle(poly: np.ndarray) -> bool:
    """Whether the polygon (k, 2) is an axis-aligned rectangle: four distinct vertices,
    edges alternately parallel to the axes."""
    if poly.shape != (4, 2):
        return False
    d = np.roll(poly, -1, axis=0) - poly
    flat = (d[:, 0] == 0) != (d[:, 1] == 0)  # each edge along exactly one axis
    alternate = (d[0, 0] == 0) != (d[1, 0] == 0)
    return bool(flat.all() and alternate)


def _polygon_mask(x: np.ndarray, y: np.ndarray, poly: np.ndarray, eps: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Even-odd inside mask and within-``eps``-of-an-edge mask of the points ``x, y``."""
    inside = np.zeros(x.size, dtype=bool)
    on_edge = np.zeros(x.size, dtype=bool)
    k = len(poly)
    pad = 2.0 * eps
    for i in range(k):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % k]
        band = np.flatnonzero((y1 > y) != (y2 > y))  # the edge crosses these points' row
        if band.size:
            xint = (x2 - x1) * (y[band] - y1) / (y2 - y1) + x1  # y2 != y1 in the band
            inside[band] ^= x[band] < xint
        near = np.flatnonzero((x >= min(x1, x2) - pad) & (x <= max(x1, x2) + pad)
                              & (y >= min(y1, y2) - pad) & (y <= max(y1, y2) + pad))
        if near.size:
            xn, yn = x[near], y[near]
            dx, dy = x2 - x1, y2 - y1
            seg2 = dx * dx + dy * dy
            tpar = (np.clip(((xn - x1) * dx + (yn - y1) * dy) / seg2, 0.0, 1.0) if seg2 > 0
                    else 0.0)
            ex = xn - (x1 + tpar * dx)
            ey = yn - (y1 + tpar * dy)
            on_edge[near] |= ex * ex + ey * ey <= eps * eps
    return inside, on_edge


def in_regions(regions: Sequence[Region], camera: str, xy: np.ndarray) -> np.ndarray:
    """Mask of the points inside any region of ``camera`` (all True if it has none)."""
    mine = [r for r in regions if r.camera == camera]
    xy = np.atleast_2d(np.asarray(xy, dtype="float64"))
    if not mine:
        return np.ones(len(xy), dtype=bool)
    out = np.zeros(len(xy), dtype=bool)
    for r in mine:
        out |= r.contains(xy)
    return out


@dataclass(frozen=True)
class Thresholds:
    """Algorithm 1's thresholds and the reading of its second condition."""

    avg_ratio: float = 1.3
    sd_ratio: float = 1.0
    var_ratio: float = 1.7
    numel_ratio: float = 5.0
    rule: str = "pseudocode"  # or "prose"

    def __post_init__(self) -> None:
        if self.rule not in ("pseudocode", "prose"):
            raise InputError(f"unknown Algorithm 1 rule {quote(self.rule)}; allowed: pseudocode, "
                             "prose", field="rule")


@dataclass(frozen=True)
class CameraStats:
    """Accuracy of one camera at one place (paper Fig. 11): d_avg, SD [m], var [m^2], numel."""

    camera: str
    d_avg_m: float
    d_sd_m: float
    d_var_m2: float
    numel: int


def select_best(
    candidates: Sequence[CameraStats], thresholds: Thresholds | None = None
) -> tuple[str | None, str]:
    """Algorithm 1: the best camera among candidates (already filtered by region).

    Returns
    -------
    (camera, reason)
        ``camera`` is None when there is no candidate; ``reason`` says which branch decided:
        "none", "single", "s1", "s2:condition1", "s2:condition2".
    """
    t = thresholds or Thresholds()
    k = [c for c in candidates if c.numel > 0]
    if not k:
        return None, "none"
    if len(k) == 1:
        return k[0].camera, "single"
    s1, s2 = sorted(k, key=lambda c: c.d_avg_m)[:2]

    def ratio(a: float, b: float) -> float:
        return a / b if b > 0 else (math.inf if a > 0 else 1.0)

    cond1 = (ratio(s2.d_avg_m, s1.d_avg_m) < t.avg_ratio
             and ratio(s2.d_sd_m, s1.d_sd_m) < t.sd_ratio)
    first = (ratio(s2.d_var_m2, s1.d_var_m2) if t.rule == "pseudocode"
             else ratio(s2.d_avg_m, s1.d_avg_m))
    cond2 = first < t.var_ratio and s2.numel / s1.numel > t.numel_ratio
    if cond1:
        return s2.camera, "s2:condition1"
    if cond2:
        return s2.camera, "s2:condition2"
    return s1.camera, "s1"


def per_camera_stats(errors: pd.DataFrame) -> pd.DataFrame:
    """Per (camera, point) accuracy from aligned detections with ``camera, point, error_m``.

    Returns
    -------
    pandas.DataFrame
        ``camera, point, d_avg_m, d_sd_m, d_var_m2, numel`` (SD and variance with ddof=1).
    """
    g = errors.groupby(["camera", "point"], observed=True, sort=True)["error_m"]
    out = pd.DataFrame({"d_avg_m": g.mean(), "d_sd_m": g.std(ddof=1),
                        "d_var_m2": g.var(ddof=1), "numel": g.size()}).reset_index()
    out["camera"] = out["camera"].astype(str)
    out["point"] = out["point"].astype(str)
    return out


@dataclass(frozen=True)
class Calibration:
    """Per-point camera statistics and c_best (JSON: ``rtls-eval/cameras/1``)."""

    points: pd.DataFrame  # point, x_m, y_m, c_best, reason, candidates (";"-joined)
    stats: pd.DataFrame  # camera, point, d_avg_m, d_sd_m, d_var_m2, numel
    thresholds: Thresholds = field(default_factory=Thresholds)
    regions: tuple[Region, ...] = ()
    cameras: tuple[str, ...] = ()

    def best(self) -> dict[str, str]:
        """point -> c_best."""
        return dict(zip(self.points["point"], self.points["c_best"], strict=True))

    def to_json(self) -> bytes:
        """Serialise (stable, human-readable)."""
        cells = []
        for _, p in self.points.iterrows():
            st = self.stats[self.stats["point"] == p["point"]]
            cells.append({
                "point": p["point"], "x_m": float(p["x_m"]), "y_m": float(p["y_m"]),
                "c_best": p["c_best"], "reason": p["reason"],
                "candidates": [c for c in str(p["candidates"]).split(";") if c],
                "stats": {r.camera: {"d_avg_m": float(r.d_avg_m),
                                     "d_sd_m": None if pd.isna(r.d_sd_m) else float(r.d_sd_m),
                                     "d_var_m2": None if pd.isna(r.d_var_m2)
                                     else float(r.d_var_m2),
                                     "numel": int(r.numel)} for r in st.itertuples()},
            })
        doc = {"schema": "rtls-eval/cameras/1", "cameras": list(self.cameras),
               "thresholds": {k: getattr(self.thresholds, k) for k in
                              ("avg_ratio", "sd_ratio", "var_ratio", "numel_ratio", "rule")},
               "regions": [r.to_dict() for r in self.regions], "cells": cells}
        return orjson.dumps(doc, option=orjson.OPT_INDENT_2) + b"\n"

    @classmethod
    def from_json(cls, path: str | Path) -> Calibration:
        """Load a calibration written by :meth:`to_json`."""
        p = Path(path)
        if not p.is_file():
            raise InputError("camera calibration not found", path=p)
        try:
            doc = orjson.loads(read_bytes(p))
            cells = doc["cells"]
        except (orjson.JSONDecodeError, KeyError, TypeError) as exc:
            raise InputError(f"not a camera calibration (rtls-eval/cameras/1): {exc}",
                             path=p) from None
        pts = pd.DataFrame([{"point": c["point"], "x_m": c["x_m"], "y_m": c["y_m"],
                             "c_best": c["c_best"], "reason": c.get("reason", ""),
                             "candidates": ";".join(c.get("candidates", []))} for c in cells])
        st = pd.DataFrame([{"camera": cam, "point": c["point"], **v} for c in cells
                           for cam, v in c.get("stats", {}).items()])
        return cls(points=pts, stats=st, thresholds=Thresholds(**doc.get("thresholds", {})),
                   regions=tuple(Region.from_table(r) for r in doc.get("regions", [])),
                   cameras=tuple(doc.get("cameras", [])))


def calibrate(
    errors: pd.DataFrame,
    points: pd.DataFrame,
    *,
    regions: Sequence[Region] = (),
    thresholds: Thresholds | None = None,
    cameras: Sequence[str] | None = None,
) -> Calibration:
    """Algorithm 1 at every GT point of a static campaign.

    Parameters
    ----------
    errors
        Aligned raw detections (all cameras) with ``camera, point, error_m``.
    points
        GT points (``point, x_m, y_m``).
    regions
        Confidence regions; a camera is a candidate at a point inside one of its regions
        (every camera everywhere when it has no region).
    cameras
        Declared cameras; a detection from another camera is an error naming it.

    Warns
    -----
    InputWarning
        GT points no region covers; regions whose camera has no sample.
    """
    t = thresholds or Thresholds()
    cams = sorted(map(str, pd.unique(errors["camera"])))
    if cameras is not None:
        unknown = [c for c in cams if c not in set(cameras)]
        if unknown:
            raise InputError(f"detections from camera {quote(unknown[0])}, which is not declared "
                             f"(declared: {', '.join(cameras)})", field="camera")
    stats = per_camera_stats(errors)
    for cam in sorted({r.camera for r in regions} - set(cams)):
        warnings.warn(f"confidence region of camera {quote(cam)}, which has no samples",
                      InputWarning, stacklevel=2)
    xy = points[["x_m", "y_m"]].to_numpy()
    if regions:
        covered = np.zeros(len(points), dtype=bool)
        for r in regions:
            covered |= r.contains(xy)
        if not covered.all():
            names = ", ".join(points["point"].to_numpy()[~covered])
            warnings.warn(f"GT point(s) {names} lie in no confidence region: every camera is "
                          "a candidate there", InputWarning, stacklevel=2)
    else:
        covered = np.ones(len(points), dtype=bool)
    rows = []
    for i, p in enumerate(points.itertuples()):  # loop over points (few)
        st = stats[stats["point"] == p.point]
        cand = []
        for r in st.itertuples():
            inside = in_regions(regions, r.camera, xy[i:i + 1])[0] if covered[i] else True
            if inside:
                cand.append(CameraStats(r.camera, r.d_avg_m, 0.0 if pd.isna(r.d_sd_m)
                                        else r.d_sd_m, 0.0 if pd.isna(r.d_var_m2)
                                        else r.d_var_m2, int(r.numel)))
        best, reason = select_best(cand, t)
        rows.append({"point": p.point, "x_m": p.x_m, "y_m": p.y_m, "c_best": best or "",
                     "reason": reason, "candidates": ";".join(c.camera for c in cand)})
    return Calibration(points=pd.DataFrame(rows), stats=stats, thresholds=t,
                       regions=tuple(regions), cameras=tuple(cameras or cams))


def frames(df: pd.DataFrame, frame_s: float) -> np.ndarray:
    """Frame index of each detection: time rounded to the camera frame period."""
    q = df["t_s"].to_numpy(dtype="float64") / frame_s
    return np.rint(q, out=q).astype("int64")


#: Detections of different cameras farther apart than this are not one person [m].
FUSION_GATE_M = 1.0


def fuse(
    detections: pd.DataFrame, calibration: Calibration, *, frame_s: float = CV_FRAME_PERIOD_S,
    gate_m: float = FUSION_GATE_M,
) -> tuple[pd.DataFrame, dict[str, int]]:
    """Fused CV stream: per frame and person, the detection of the best camera of the
    person's nearest calibrated point (Algorithm 1 per person).

    A frame in which no camera reports detections farther apart than ``gate_m`` (inside its
    regions) is one person, as in the paper. When a camera does, the frame holds several
    people:
    each camera's detections are first associated with persons across cameras by the gated
    optimal assignment of :func:`rtls_eval.association.match` (gate ``gate_m``; a detection
    no person is near starts a person), then each person keeps the detection of the best
    camera of the point nearest its mean position.

    Parameters
    ----------
    detections
        Positions with a ``camera`` column (several cameras per frame).
    calibration
        From :func:`calibrate` or :meth:`Calibration.from_json`.
    frame_s
        Camera frame period [s] (detections within half a period are simultaneous).
    gate_m
        Largest distance between two cameras' detections of one person [m].

    Returns
    -------
    (DataFrame, counts)
        The selected detections (same columns, time order), and ``{"frames": n,
        "persons": n, "fused": n, "best_camera_missing": n, "no_candidate": n}``
        (``best_camera_missing`` counts persons, ``no_candidate`` frames;
        ``unusable_position``, when there are any, the detections left out because their
        position is NaN, infinite or out of range).

    Raises
    ------
    InputError
        Detections from a camera the calibration does not declare; a gate that is not
        positive.
    """
    if "camera" not in detections.columns:
        raise InputError("camera fusion needs a camera column", field="camera")
    if not gate_m > 0 or not math.isfinite(gate_m):
        raise InputError(f"the fusion gate must be a positive length [m], got {gate_m!r}",
                         field="fusion_gate_m")
    cam_code, cam_names = _camera_codes(detections["camera"])
    declared = set(calibration.cameras)
    if declared:
        unknown = sorted(set(cam_names) - declared)
        if unknown:
            raise InputError(f"detections from camera {quote(unknown[0])}, which the calibration "
                             f"does not declare ({', '.join(sorted(declared))})",
                             field="camera")
    # the intermediates are dropped as soon as they are used: at 3.5 x 10^6 detections
    # each is 28 MB, and the selected rows' copy comes last
    codes, n_fr = _frame_codes(frames(detections, frame_s))
    xy = detections[["x_m", "y_m"]].to_numpy()
    # a detection whose position breaks the validation rule (a library caller's NaN, inf
    # or 1e300; the readers drop them) is in no region: it joins no person and takes no
    # other detection of its frame with it
    inside = usable_rows(xy)
    n_unusable = int(len(xy) - np.count_nonzero(inside))
    for k, c in enumerate(cam_names):  # loop over cameras (few)
        m = cam_code == k
        inside[m] &= in_regions(calibration.regions, c, xy[m])
    crowded = _crowded_frames(xy, cam_code, codes, inside, n_fr, len(cam_names), gate_m)
    w = (inside & ~crowded[codes]).astype(float)
    cnt = np.bincount(codes, weights=w, minlength=n_fr)
    sx = np.bincount(codes, weights=xy[:, 0] * w, minlength=n_fr)
    sy = np.bincount(codes, weights=xy[:, 1] * w, minlength=n_fr)
    del w
    has = cnt > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = np.where(has, sx / cnt, np.nan)
        cy = np.where(has, sy / cnt, np.nan)
    del cnt, sx, sy
    name_to_code = {c: k for k, c in enumerate(cam_names)}
    best_code = np.array([name_to_code.get(str(b), -1)
                          for b in calibration.points["c_best"]], dtype=np.intp)
    cell = np.zeros(n_fr, dtype=np.intp)  # frames without a position: never kept
    cell[has] = _nearest_cell(cx[has], cy[has], calibration.points)
    del cx, cy
    keep = inside & has[codes]
    keep &= cam_code == best_code[cell][codes]
    del cell
    # One detection per frame of one person: the first of the best camera.
    keep_idx = np.flatnonzero(keep)
    kc = codes[keep_idx]
    if kc.size and bool(np.all(kc[1:] >= kc[:-1])):  # time-sorted input
        first = np.flatnonzero(np.diff(kc, prepend=-1) != 0)
    else:
        _, first = np.unique(kc, return_index=True)
    sel = keep_idx[first]
    del keep, keep_idx, kc, first
    fused_frames = np.zeros(n_fr, dtype=bool)
    fused_frames[codes[sel]] = True
    persons = int(has.sum())
    missing = int((has & ~fused_frames).sum())
    if bool(crowded.any()):
        more, n_persons, n_missing = _fuse_crowded(xy, cam_code, codes, inside, crowded,
                                                   best_code, calibration.points, gate_m)
        sel = np.concatenate([sel, more])
        persons += n_persons
        missing += n_missing
    del xy, cam_code, codes, inside
    # a frame with a detection inside its camera's regions is crowded or has a position
    counts = {"frames": int(n_fr), "persons": persons, "fused": len(sel),
              "best_camera_missing": missing, "no_candidate": int((~(has | crowded)).sum())}
    if n_unusable:
        counts["unusable_position"] = n_unusable
    return take_rows(detections, np.sort(sel)), counts


def _camera_codes(camera: pd.Series) -> tuple[np.ndarray, list[str]]:
    """Code of each detection's camera, cameras in order of first appearance (as
    ``pandas.factorize``; -1 for a missing one), in the categorical's own small integers
    (:func:`rtls_eval.metrics.first_sight_codes`: no 8-byte code per detection)."""
    codes, names = first_sight_codes(camera.astype("category"), compact=True)
    return codes, [str(c) for c in names]


def _frame_codes(fr: np.ndarray) -> tuple[np.ndarray, int]:
    """Code of each detection's frame in order of first appearance (as
    :func:`pandas.factorize`), and the number of frames; time-sorted input (the usual
    case) takes one pass instead of a hash table."""
    if fr.size and bool(np.all(fr[1:] >= fr[:-1])):
        codes = run_codes(fr)
        return codes, int(codes[-1]) + 1
    codes, uniq = pd.factorize(fr)
    return codes, len(uniq)


def _crowded_frames(xy: np.ndarray, cam_code: np.ndarray, codes: np.ndarray,
                    inside: np.ndarray, n_fr: int, n_cam: int, gate_m: float) -> np.ndarray:
    """Frames holding several people: one camera reports detections farther apart than
    ``gate_m`` in them (a camera's detections closer than that are one person seen twice,
    e.g. two samples of one track within a frame period)."""
    key = codes[inside].astype(np.int64) * max(n_cam, 1) + cam_code[inside]
    several = np.bincount(key, minlength=n_fr * max(n_cam, 1)) > 1
    rows = np.flatnonzero(inside)[several[key]]
    crowded = np.zeros(n_fr, dtype=bool)
    if not rows.size:
        return crowded
    g = pd.DataFrame({"k": key[several[key]], "x": xy[rows, 0], "y": xy[rows, 1]})
    ext = g.groupby("k", sort=False).agg(x0=("x", "min"), x1=("x", "max"), y0=("y", "min"),
                                         y1=("y", "max"))
    spread = np.hypot(ext["x1"] - ext["x0"], ext["y1"] - ext["y0"]).to_numpy()
    crowded[(ext.index.to_numpy()[spread > gate_m] // max(n_cam, 1))] = True
    return crowded


def _nearest_cell(x: np.ndarray, y: np.ndarray, points: pd.DataFrame) -> np.ndarray:
    """Index of the calibrated point nearest each position (0 for NaN positions)."""
    px = points["x_m"].to_numpy(dtype="float64")
    py = points["y_m"].to_numpy(dtype="float64")
    x = np.asarray(x, dtype="float64")
    y = np.asarray(y, dtype="float64")
    cell = np.zeros(np.shape(x), dtype=np.intp)
    if not px.size:
        return cell
    # blocks of positions x all points: argmin takes the first of equal distances, as a
    # strict "nearer" update over the points in order would
    step = max(1, _CELL_BLOCK // px.size)
    d2 = np.empty((min(step, x.size), px.size))  # reused: no fresh pages per block
    dy = np.empty_like(d2)
    nan = np.empty(d2.shape, dtype=bool)
    for s in range(0, x.size, step):
        m = min(step, x.size - s)
        bx, by, bn = d2[:m], dy[:m], nan[:m]
        np.subtract(x[s:s + m, None], px, out=bx)
        np.multiply(bx, bx, out=bx)
        np.subtract(y[s:s + m, None], py, out=by)
        np.multiply(by, by, out=by)
        np.add(bx, by, out=bx)
        np.isnan(bx, out=bn)
        np.copyto(bx, np.inf, where=bn)  # NaN is never nearer: 0 if all are
        cell[s:s + m] = np.argmin(bx, axis=1)
    return cell


#: Distances computed at once by :func:`_nearest_cell` (positions x points).
_CELL_BLOCK = 1 << 16


def _fuse_crowded(xy: np.ndarray, cam_code: np.ndarray, codes: np.ndarray,
                  inside: np.ndarray, crowded: np.ndarray, best_code: np.ndarray,
                  points: pd.DataFrame, gate_m: float) -> tuple[np.ndarray, int, int]:
    """Frames of several people: persons by the gated assignment across cameras, then
    Algorithm 1 per person. Returns the rows kept, the persons and those whose best camera
    did not see them."""
    rows = np.flatnonzero(inside & crowded[codes])
    rows = rows[np.lexsort((rows, codes[rows]))]
    cuts = np.flatnonzero(np.diff(codes[rows])) + 1
    kept: list[int] = []
    n_persons = n_missing = 0
    for frame_rows in np.split(rows, cuts):  # a loop over crowded frames only
        cams = cam_code[frame_rows]
        # the camera with the most detections seeds the persons; the others join them
        order = np.argsort(-np.bincount(cams), kind="stable")
        members: list[list[int]] = []
        for c in order:
            mine = frame_rows[cams == c]
            if not mine.size:
                continue
            # one camera's detections within the gate of an earlier one: the same person
            reps: list[int] = []
            for r in mine.tolist():
                if not any(math.dist(xy[r], xy[q]) <= gate_m for q in reps):
                    reps.append(r)
            mine = np.asarray(reps, dtype=np.int64)
            if members:
                centre = np.array([xy[m].mean(axis=0) for m in members])
                who, _ = match(xy[mine], centre, gate_m)
            else:
                who = np.full(mine.size, -1)
            for r, p in zip(mine.tolist(), who.tolist(), strict=True):
                if p >= 0:
                    members[p].append(r)
                else:
                    members.append([r])
        centre = np.array([xy[m].mean(axis=0) for m in members])
        cell = _nearest_cell(centre[:, 0], centre[:, 1], points)
        for m, k in zip(members, cell.tolist(), strict=True):
            best = [r for r in m if cam_code[r] == best_code[k]]
            if best:
                kept.append(min(best))
            else:
                n_missing += 1
        n_persons += len(members)
    return np.asarray(kept, dtype=np.int64), n_persons, n_missing


def baseline_average(detections: pd.DataFrame, *,
                     frame_s: float = CV_FRAME_PERIOD_S) -> pd.DataFrame:
    """The paper's baseline: per frame, the mean of all cameras' readings (no regions)."""
    fr = frames(detections, frame_s)
    g = detections.assign(_frame=fr).groupby("_frame", sort=True)
    out = g[["t_s", "x_m", "y_m"]].mean().reset_index(drop=True)
    out["n_cameras"] = g.size().to_numpy()
    return out
