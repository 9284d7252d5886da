"""Time and frame registration: a source's clock offset and a configuration's frame,
estimated against its ground truth, reported, and applied (never silently).

**Clock offset** (``offset_s = "estimate"`` on a source). The offset ``δ`` added to the
source's times minimises the RMS (``offset_measure = "rms"``, the default: the squared
motion term ``v² δ²`` adds to the noise) or the median (robust to outliers, flatter) 2D
error between its positions and its reference (or route) interpolated at ``t + δ``: a
grid over the bracket (default ``[-2, 2]`` s, ``offset_bracket_s``), then a bounded Brent
refinement
(scipy.optimize.minimize_scalar) around the best grid point. Its 95% interval is the
percentile interval of the same minimisation on moving-block bootstrap resamples of the
samples (blocks of one second, so the errors' autocorrelation is kept). A reference that
does not move while the source reports cannot tell time: the estimate is refused, saying
why.

**Frame** (``align = "se2" | "sim2"`` on a configuration). The rigid (or similarity)
transform from the system's frame to the ground truth's minimising the summed squared
distances of time-matched pairs, in closed form (Umeyama 1991; what evo's ``-a`` / ``-s``
do): rotation, translation, scale and the RMS residual. ``axes = "yx"`` swaps the system's
axes first (systems that report (y, x)).

Both run before the engine reduces the plan, on the samples of the source in memory, and
are reported in results.json (``registration``) and under the tables of ``rtls-eval fit``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.align import OK, interp_at
from rtls_eval.exceptions import InputError, quote

#: Samples used for an offset estimate (evenly thinned beyond this).
OFFSET_SAMPLES = 20_000
#: Grid points over the bracket before refinement.
OFFSET_GRID = 201
#: Bootstrap resamples of the offset interval, and its block length [s].
OFFSET_RESAMPLES = 100
OFFSET_BLOCK_S = 1.0
#: A reference moving less than this during the samples cannot fix a clock offset [m].
MIN_MOTION_M = 0.5


@dataclass(frozen=True)
class OffsetEstimate:
    """A source's estimated clock offset.

    Attributes
    ----------
    source, configuration
        The source and the configuration whose ground truth was used.
    offset_s
        The estimate: added to the source's times [s].
    ci95_s
        Its 95% interval (moving-block bootstrap) [s].
    bracket_s
        The searched interval [s].
    measure
        "median" or "rms" (of the 2D errors).
    error_before_m, error_after_m
        The measure at offset 0 and at the estimate [m].
    n
        Samples used.
    """

    source: str
    configuration: str
    offset_s: float
    ci95_s: tuple[float, float]
    bracket_s: tuple[float, float]
    measure: str
    error_before_m: float
    error_after_m: float
    n: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = dataclasses.asdict(self)
        d["ci95_s"] = list(self.ci95_s)
        d["bracket_s"] = list(self.bracket_s)
        return d


@dataclass(frozen=True)
class FrameTransform:
    """A 2D similarity ``x_gt = scale * R(rotation) @ x + translation``.

    Attributes
    ----------
    kind
        "se2" (scale 1) or "sim2".
    rotation_deg, translation_m, scale
        The transform [deg, m, -].
    rms_residual_m
        RMS distance of the transformed pairs [m].
    axes
        "xy", or "yx" when the system's axes were swapped first.
    n
        Pairs used.
    """

    kind: str
    rotation_deg: float
    translation_m: tuple[float, float]
    scale: float
    rms_residual_m: float
    axes: str = "xy"
    n: int = 0

    def apply(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Transformed coordinates of system positions (axes swapped first if "yx") [m]."""
        if self.axes == "yx":
            x, y = y, x
        c, s = math.cos(math.radians(self.rotation_deg)), math.sin(math.radians(self.rotation_deg))
        tx, ty = self.translation_m
        return (self.scale * (c * x - s * y) + tx, self.scale * (s * x + c * y) + ty)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = dataclasses.asdict(self)
        d["translation_m"] = list(self.translation_m)
        return d


def umeyama(src: np.ndarray, dst: np.ndarray, *, scale: bool) -> tuple[np.ndarray,
                                                                      np.ndarray, float]:
    """Least-squares rotation R, translation t and scale c with dst ≈ c R src + t
    (Umeyama 1991), for (n, d) point sets.

    Raises
    ------
    InputError
        Fewer than 2 pairs, or all source points at one place.
    """
    src = np.asarray(src, dtype="float64")
    dst = np.asarray(dst, dtype="float64")
    n, d = src.shape
    if n < 2:
        raise InputError("a frame transform needs at least 2 pairs", field="align")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float((xs ** 2).sum() / n)
    if not var_s > 0:
        raise InputError("a frame transform needs positions at more than one place "
                         "(they all coincide)", field="align")
    cov = xd.T @ xs / n
    u, sv, vt = np.linalg.svd(cov)
    sign = np.eye(d)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1, -1] = -1.0
    rot = u @ sign @ vt
    c = float(np.trace(np.diag(sv) @ sign) / var_s) if scale else 1.0
    t = mu_d - c * rot @ mu_s
    return rot, t, c


def estimate_frame(df: pd.DataFrame, kind: str, axes: str = "xy") -> FrameTransform:
    """The frame transform of an aligned errors frame (``x_m, y_m`` against
    ``x_gt_m, y_gt_m``), see the module notes."""
    x, y = df["x_m"].to_numpy(dtype="float64"), df["y_m"].to_numpy(dtype="float64")
    if axes == "yx":
        x, y = y, x
    src = np.c_[x, y]
    dst = df[["x_gt_m", "y_gt_m"]].to_numpy(dtype="float64")
    rot, t, c = umeyama(src, dst, scale=kind == "sim2")
    res = dst - (c * (rot @ src.T)).T - t
    return FrameTransform(kind=kind, rotation_deg=math.degrees(math.atan2(rot[1, 0], rot[0, 0])),
                          translation_m=(float(t[0]), float(t[1])), scale=c,
                          rms_residual_m=float(np.sqrt(np.mean((res ** 2).sum(axis=1)))),
                          axes=axes, n=len(df))


def _measure(d: np.ndarray, how: str) -> float:
    d = d[np.isfinite(d)]
    if not d.size:
        return math.inf
    return float(np.median(d)) if how == "median" else float(np.sqrt(np.mean(d * d)))


def estimate_offset(positions: pd.DataFrame, reference: pd.DataFrame, *, source: str,
                    configuration: str, bracket_s: tuple[float, float] = (-2.0, 2.0),
                    measure: str = "rms", max_gap_s: float = 1.0,
                    rng: np.random.Generator | None = None) -> OffsetEstimate:
    """A source's clock offset against a reference trajectory (see the module notes).

    Parameters
    ----------
    positions
        The source's samples (``t_s, x_m, y_m``) of one target.
    reference
        ``t_s, x_m, y_m`` of the ground truth.
    bracket_s
        The interval searched [s].
    measure
        "rms" or "median".

    Raises
    ------
    InputError
        No overlap of the samples with the reference anywhere in the bracket, or a
        reference that does not move (static only).
    """
    lo, hi = float(bracket_s[0]), float(bracket_s[1])
    if not hi > lo:
        raise InputError(f"offset_bracket_s must be [low, high] with low < high, got "
                         f"{list(bracket_s)}", field=f"sources.{source}.offset_bracket_s")
    if measure not in ("median", "rms"):
        raise InputError(f"unknown offset measure {quote(measure)}", field="offset_measure")
    p = positions.sort_values("t_s", kind="stable")
    if len(p) > OFFSET_SAMPLES:
        p = p.iloc[np.linspace(0, len(p) - 1, OFFSET_SAMPLES).astype(np.int64)]
    t = p["t_s"].to_numpy(dtype="float64")
    xy = p[["x_m", "y_m"]].to_numpy(dtype="float64")
    rt = reference["t_s"].to_numpy(dtype="float64")
    rxy = reference[["x_m", "y_m"]].to_numpy(dtype="float64")

    def errors(delta: float, sel: np.ndarray | None = None) -> np.ndarray:
        tt, pp = (t, xy) if sel is None else (t[sel], xy[sel])
        g, code = interp_at(rt, rxy, tt + delta, max_gap_s)
        d = np.hypot(pp[:, 0] - g[:, 0], pp[:, 1] - g[:, 1])
        return np.where(code == OK, d, np.nan)

    def objective(delta: float, sel: np.ndarray | None = None) -> float:
        d = errors(delta, sel)
        # too few overlapping samples at this offset: not a candidate
        return _measure(d, measure) if np.isfinite(d).sum() >= max(10, 0.5 * d.size) \
            else math.inf

    grid = np.linspace(lo, hi, OFFSET_GRID)
    curve = np.array([objective(g) for g in grid])
    if not np.isfinite(curve).any():
        raise InputError(f"configuration {quote(configuration)}: the samples of source "
                         f"{quote(source)} do not overlap its reference at any offset in "
                         f"[{lo:g}, {hi:g}] s; widen offset_bracket_s", field=f"sources.{source}"
                         ".offset_s")
    inside = np.flatnonzero(np.isfinite(errors(0.0)))
    g, code = interp_at(rt, rxy, t, max_gap_s)
    path = g[code == OK]
    motion = float(np.ptp(path, axis=0).max()) if path.size else 0.0
    if motion < MIN_MOTION_M or inside.size < 10:
        raise InputError(f"configuration {quote(configuration)}: its reference moves "
                         f"{motion:.2f} m while source {quote(source)} reports (static): a "
                         "clock offset needs motion to be estimated; give offset_s as a "
                         "number", field=f"sources.{source}.offset_s")
    step = (hi - lo) / (OFFSET_GRID - 1)
    from scipy.optimize import minimize_scalar  # imported where used (0.25-0.5 s)

    def refine(sel: np.ndarray | None, start: float) -> float:
        a, b = max(lo, start - 2 * step), min(hi, start + 2 * step)
        r = minimize_scalar(lambda v: objective(v, sel), bounds=(a, b), method="bounded",
                            options={"xatol": 1e-5})
        return float(r.x)

    best = refine(None, float(grid[int(np.nanargmin(curve))]))
    # moving-block bootstrap of the samples (blocks of OFFSET_BLOCK_S seconds)
    gen = rng or np.random.default_rng(0)
    block = np.floor((t - t[0]) / OFFSET_BLOCK_S).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
    sizes = np.diff(np.r_[starts, t.size])
    boots = []
    for _ in range(OFFSET_RESAMPLES):
        pick = gen.integers(0, starts.size, starts.size)
        sel = np.concatenate([np.arange(starts[k], starts[k] + sizes[k]) for k in pick])
        boots.append(refine(sel, best))
    ci = (float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5)))
    return OffsetEstimate(source=source, configuration=configuration, offset_s=best,
                          ci95_s=ci, bracket_s=(lo, hi), measure=measure,
                          error_before_m=objective(0.0), error_after_m=objective(best),
                          n=int(t.size))
