"""Time and frame registration: a source's clock offset and a configuration's frame,
estimated against its ground truth, reported, and applied (never silently).

**Clock offset** (``offset_s = "estimate"`` on a source). The offset ``δ`` added to the
source's times minimises the RMS (``offset_measure = "rms"``, the default: the squared
motion term ``v² δ²`` adds to the noise) or the median (robust to outliers, flatter) 2D
error between its positions and its reference (or route, interpolated between its points
as the alignment does) at ``t + δ``: a grid over the bracket (default ``[-2, 2]`` s,
``offset_bracket_s``), then a bounded Brent refinement (scipy.optimize.minimize_scalar)
around the best grid point. Its 95% interval is the percentile interval of the profile's
minimum on moving-block bootstrap resamples of the samples (blocks of one second, so the
errors' autocorrelation is kept), computed from per-block sums of the pairs: neither the
grid step nor a refinement window bounds it. A reference that does not move while the
source reports cannot tell time: the estimate is refused, saying why.

**Offset and frame together.** When the configuration the offset is estimated on also asks
for a frame (``align``), the two are estimated jointly: at every candidate offset the frame
is refitted (Umeyama's closed form from the pairs' sums), and the offset minimises that
profile. On a curved walk a time shift looks like a rotation; estimated one after the
other, the offset absorbs part of the rotation and the frame the rest.

**Frame** (``align = "se2" | "sim2"`` on a configuration). The rigid (or similarity)
transform from the system's frame to the ground truth's minimising the summed squared
distances of time-matched pairs, in closed form (Umeyama 1991; what evo's ``-a`` / ``-s``
do): rotation, translation, scale and the RMS residual. ``axes = "yx"`` swaps the system's
axes first (systems that report (y, x)).

**Flags.** An estimate within one grid step of the bracket's edge, an offset whose 95%
interval spans a quarter of the bracket or more (the walk does not identify it), a sim2
scale outside [0.9, 1.1] (a units mismatch?) and a registration that does not reduce the
residual are written in results.json (``flags``), warned, and printed under the tables.

Both run before the engine reduces the plan, on the samples of the source in memory, and
are reported in results.json (``registration``) and under the tables of ``rtls-eval fit``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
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
OFFSET_RESAMPLES = 200
OFFSET_BLOCK_S = 1.0
#: Grid steps either side of the best one that the median's resamples search.
OFFSET_WINDOW = 20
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
        The measure at offset 0 without a frame, and at the estimate (with the frame
        estimated jointly, if any) [m].
    n
        Samples used.
    frame
        "none", or the frame ("se2", "sim2") estimated jointly with the offset.
    flags
        What the estimate cannot be trusted for, one line each (an estimate at the edge of
        the bracket, an offset the walk does not identify, no better residual than
        unregistered).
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
    frame: str = "none"
    flags: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        d = dataclasses.asdict(self)
        d["ci95_s"] = list(self.ci95_s)
        d["bracket_s"] = list(self.bracket_s)
        d["flags"] = list(self.flags)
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
    rms_before_m
        RMS distance of the same pairs without the transform [m] (NaN: not computed).
    flags
        What the transform cannot be trusted for (a sim2 scale far from 1, no better
        residual than unregistered).
    """

    kind: str
    rotation_deg: float
    translation_m: tuple[float, float]
    scale: float
    rms_residual_m: float
    axes: str = "xy"
    n: int = 0
    rms_before_m: float = math.nan
    flags: tuple[str, ...] = ()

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
        d["rms_before_m"] = None if math.isnan(self.rms_before_m) else self.rms_before_m
        d["flags"] = list(self.flags)
        return d


#: A sim2 scale outside this range suggests a units mismatch.
SCALE_RANGE = (0.9, 1.1)
#: An offset whose 95% interval covers this fraction of the bracket is not identified.
UNIDENTIFIED_FRACTION = 0.25


def frame_flags(tr: FrameTransform) -> tuple[str, ...]:
    """What a frame transform cannot be trusted for (see :class:`FrameTransform`)."""
    flags = []
    if tr.kind == "sim2" and not SCALE_RANGE[0] <= tr.scale <= SCALE_RANGE[1]:
        flags.append(f"sim2 scale {tr.scale:.3g} is outside [{SCALE_RANGE[0]:g}, "
                     f"{SCALE_RANGE[1]:g}]: a units mismatch (length_unit)?")
    if math.isfinite(tr.rms_before_m) and not tr.rms_residual_m < tr.rms_before_m:
        flags.append(f"the {tr.kind} frame does not reduce the residual "
                     f"({tr.rms_before_m:.3g} m unregistered, {tr.rms_residual_m:.3g} m "
                     "registered)")
    return tuple(flags)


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
    ``x_gt_m, y_gt_m``), see the module notes; ``flags`` says when it cannot be trusted."""
    x, y = df["x_m"].to_numpy(dtype="float64"), df["y_m"].to_numpy(dtype="float64")
    if axes == "yx":
        x, y = y, x
    src = np.c_[x, y]
    dst = df[["x_gt_m", "y_gt_m"]].to_numpy(dtype="float64")
    rot, t, c = umeyama(src, dst, scale=kind == "sim2")
    res = dst - (c * (rot @ src.T)).T - t
    before = float(np.sqrt(np.mean(((dst - src) ** 2).sum(axis=1))))
    tr = FrameTransform(kind=kind, rotation_deg=math.degrees(math.atan2(rot[1, 0], rot[0, 0])),
                        translation_m=(float(t[0]), float(t[1])), scale=c,
                        rms_residual_m=float(np.sqrt(np.mean((res ** 2).sum(axis=1)))),
                        axes=axes, n=len(df), rms_before_m=before)
    return dataclasses.replace(tr, flags=frame_flags(tr))


def _measure(d: np.ndarray, how: str) -> float:
    d = d[np.isfinite(d)]
    if not d.size:
        return math.inf
    return float(np.median(d)) if how == "median" else float(np.sqrt(np.mean(d * d)))


def estimate_offset(positions: pd.DataFrame, reference: pd.DataFrame, *, source: str,
                    configuration: str, bracket_s: tuple[float, float] = (-2.0, 2.0),
                    measure: str = "rms", max_gap_s: float = 1.0,
                    rng: np.random.Generator | None = None) -> OffsetEstimate:
    """A source's clock offset against a reference trajectory, without a frame (see
    :func:`estimate_registration`)."""
    return estimate_registration(positions, reference, source=source,
                                 configuration=configuration, bracket_s=bracket_s,
                                 measure=measure, max_gap_s=max_gap_s, rng=rng)[0]


#: Columns of the pair sums: count, sum s_x, s_y, d_x, d_y, s_x d_x, s_x d_y, s_y d_x,
#: s_y d_y, |s|^2, |d|^2 (s: the source's positions, d: the reference's at t + offset).
_PAIR_SUMS = 11


def _pair_sums(src: np.ndarray, dst: np.ndarray, ok: np.ndarray, block: np.ndarray,
               n_blocks: int) -> np.ndarray:
    """(n_blocks, 11) sums of the pairs of each block (rows not ``ok`` count nothing)."""
    w = ok.astype("float64")
    s0, s1 = src[:, 0] * w, src[:, 1] * w
    d0, d1 = np.where(ok, dst[:, 0], 0.0), np.where(ok, dst[:, 1], 0.0)
    cols = (w, s0, s1, d0, d1, s0 * d0, s0 * d1, s1 * d0, s1 * d1,
            s0 * s0 + s1 * s1, d0 * d0 + d1 * d1)
    return np.stack([np.bincount(block, c, minlength=n_blocks) for c in cols], axis=1)


def _mean_square(sums: np.ndarray, frame: str) -> np.ndarray:
    """Mean squared distance of the pairs whose sums are the last axis of ``sums``, after
    the best ``frame`` ("none", "se2", "sim2"; Umeyama's closed form from the sums)."""
    n = sums[..., 0]
    safe = np.where(n > 0, n, 1.0)
    if frame == "none":
        out = (sums[..., 10] - 2.0 * (sums[..., 5] + sums[..., 8]) + sums[..., 9]) / safe
        return np.where(n > 0, np.maximum(out, 0.0), np.nan)
    ms0, ms1 = sums[..., 1] / safe, sums[..., 2] / safe
    md0, md1 = sums[..., 3] / safe, sums[..., 4] / safe
    cov = np.empty((*n.shape, 2, 2))
    cov[..., 0, 0] = sums[..., 5] / safe - md0 * ms0
    cov[..., 0, 1] = sums[..., 7] / safe - md0 * ms1
    cov[..., 1, 0] = sums[..., 6] / safe - md1 * ms0
    cov[..., 1, 1] = sums[..., 8] / safe - md1 * ms1
    var_s = sums[..., 9] / safe - ms0 * ms0 - ms1 * ms1
    var_d = sums[..., 10] / safe - md0 * md0 - md1 * md1
    u, sv, vt = np.linalg.svd(cov)
    sign = np.where(np.linalg.det(u) * np.linalg.det(vt) < 0, -1.0, 1.0)
    trace = sv[..., 0] + sign * sv[..., 1]
    if frame == "se2":
        out = var_d - 2.0 * trace + var_s
    else:
        out = var_d - trace * trace / np.where(var_s > 0, var_s, np.nan)
    return np.where(n > 1, np.maximum(out, 0.0), np.nan)


def _parabola_vertex(x: np.ndarray, y: np.ndarray, k: int) -> float:
    """The minimum of the parabola through the grid points k-1, k, k+1 (x[k] at an edge
    or with a non-finite neighbour)."""
    if k <= 0 or k >= x.size - 1 or not np.all(np.isfinite(y[k - 1:k + 2])):
        return float(x[k])
    y0, y1, y2 = y[k - 1], y[k], y[k + 1]
    den = y0 - 2.0 * y1 + y2
    if not den > 0:
        return float(x[k])
    h = x[k + 1] - x[k]
    return float(x[k] + 0.5 * h * (y0 - y2) / den)


def estimate_registration(positions: pd.DataFrame, reference: pd.DataFrame, *, source: str,
                          configuration: str, bracket_s: tuple[float, float] = (-2.0, 2.0),
                          measure: str = "rms", max_gap_s: float = 1.0,
                          frame: str = "none", axes: str = "xy",
                          rng: np.random.Generator | None = None
                          ) -> tuple[OffsetEstimate, FrameTransform | None]:
    """A source's clock offset, and with ``frame`` ("se2", "sim2") its frame, estimated
    jointly against a reference trajectory (or route) of one target.

    The offset minimises the RMS (``measure = "rms"``) or the median 2D distance between
    the positions and the reference interpolated at ``t + offset``, with the frame refitted
    at every candidate (a profile over the bracket: on a curved walk a time shift can look
    like a rotation, and estimating one after the other finds neither). The grid's best
    point is refined by a bounded Brent search. The 95% interval is the percentile
    interval of the same profile's minimum on moving-block bootstrap resamples (blocks of
    :data:`OFFSET_BLOCK_S`), from per-block sums of the pairs, so neither the grid step nor
    a refinement window bounds it.

    Parameters
    ----------
    positions
        The source's samples (``t_s, x_m, y_m``) of one target, in the system's own axes.
    reference
        ``t_s, x_m, y_m`` of the ground truth.
    bracket_s
        The interval searched [s].
    measure
        "rms" or "median" (the median only without a frame: the frame is a least-squares
        fit).
    max_gap_s
        Reference rows farther apart than this are a gap, not interpolated across [s]
        (``inf`` for a route's vertices).
    frame, axes
        The frame to estimate with the offset ("none", "se2", "sim2") and the system's
        axis order.

    Raises
    ------
    InputError
        No overlap of the samples with the reference anywhere in the bracket, a reference
        that does not move (static only), or the median with a frame.
    """
    lo, hi = float(bracket_s[0]), float(bracket_s[1])
    if not hi > lo:
        raise InputError(f"offset_bracket_s must be [low, high] with low < high, got "
                         f"{list(bracket_s)}", field=f"sources.{source}.offset_bracket_s")
    if measure not in ("median", "rms"):
        raise InputError(f"unknown offset measure {quote(measure)}", field="offset_measure")
    if measure == "median" and frame != "none":
        raise InputError(f"source {quote(source)}: offset_measure = \"median\" with align = "
                         f"\"{frame}\" on {quote(configuration)}: the offset and the frame "
                         "are estimated jointly by least squares; use offset_measure = "
                         "\"rms\" (the default)", field=f"sources.{source}.offset_measure")
    p = positions.sort_values("t_s", kind="stable")
    if len(p) > OFFSET_SAMPLES:
        p = p.iloc[np.linspace(0, len(p) - 1, OFFSET_SAMPLES).astype(np.int64)]
    t = p["t_s"].to_numpy(dtype="float64")
    xy = p[["x_m", "y_m"]].to_numpy(dtype="float64")
    if axes == "yx":
        xy = xy[:, ::-1].copy()
    rt = reference["t_s"].to_numpy(dtype="float64")
    rxy = reference[["x_m", "y_m"]].to_numpy(dtype="float64")
    enough = max(10, math.ceil(0.5 * t.size))
    # the bootstrap's blocks: the seconds that hold samples, numbered 0..K-1 in time order
    second = np.floor((t - t[0]) / OFFSET_BLOCK_S).astype(np.int64) if t.size else \
        np.zeros(0, np.int64)
    block = np.unique(second, return_inverse=True)[1].ravel()
    n_blocks = int(block.max()) + 1 if t.size else 0
    sizes = np.bincount(block, minlength=n_blocks)
    starts = np.r_[0, np.cumsum(sizes)[:-1]] if n_blocks else np.zeros(0, np.int64)

    def pairs(delta: float) -> tuple[np.ndarray, np.ndarray]:
        g, code = interp_at(rt, rxy, t + delta, max_gap_s)
        return g, code == OK

    def distances(delta: float) -> np.ndarray:
        g, ok = pairs(delta)
        return np.where(ok, np.hypot(xy[:, 0] - g[:, 0], xy[:, 1] - g[:, 1]), np.nan)

    def objective(delta: float) -> float:
        if measure == "median":
            d = distances(delta)
            return _measure(d, "median") if np.isfinite(d).sum() >= enough else math.inf
        g, ok = pairs(delta)
        sums = _pair_sums(xy, g, ok, np.zeros(t.size, np.int64), 1)[0]
        if sums[0] < enough:
            return math.inf
        return float(np.sqrt(_mean_square(sums, frame)))

    grid = np.linspace(lo, hi, OFFSET_GRID)
    step = (hi - lo) / (OFFSET_GRID - 1)
    per_block = np.empty((OFFSET_GRID, n_blocks, _PAIR_SUMS))
    dist = np.empty((OFFSET_GRID, t.size)) if measure == "median" else None
    for k, delta in enumerate(grid):  # the profile: the frame refitted at every offset
        g, ok = pairs(float(delta))
        per_block[k] = _pair_sums(xy, g, ok, block, n_blocks)
        if dist is not None:
            dist[k] = np.where(ok, np.hypot(xy[:, 0] - g[:, 0], xy[:, 1] - g[:, 1]), np.nan)

    def profile(weights: np.ndarray | None, rows: np.ndarray | None = None,
                window: slice = slice(None)) -> np.ndarray:
        """The profile over the grid (``window`` of it): of all samples, of a resample's
        block ``weights`` (sums), or of its ``rows`` (the median's distances)."""
        if dist is not None:
            d = dist[window] if rows is None else dist[window][:, rows]
            count = np.isfinite(d).sum(axis=1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(d, axis=1)
            return np.where(count >= max(10, 0.5 * d.shape[1]), med, np.inf)
        if weights is None:
            totals, n = per_block.sum(axis=1), float(t.size)
        else:
            totals, n = per_block.transpose(0, 2, 1) @ weights, float(sizes @ weights)
        value = np.sqrt(_mean_square(totals, frame))
        return np.where((totals[:, 0] >= max(10.0, 0.5 * n)) & np.isfinite(value), value,
                        np.inf)

    curve = profile(None)
    if not np.isfinite(curve).any():
        raise InputError(f"configuration {quote(configuration)}: the samples of source "
                         f"{quote(source)} do not overlap its reference at any offset in "
                         f"[{lo:g}, {hi:g}] s; widen offset_bracket_s", field=f"sources.{source}"
                         ".offset_s")
    g0, ok0 = pairs(0.0)  # offset 0, without a frame: the motion check and "before"
    at_zero = np.where(ok0, np.hypot(xy[:, 0] - g0[:, 0], xy[:, 1] - g0[:, 1]), np.nan)
    inside = np.flatnonzero(np.isfinite(at_zero))
    path = g0[ok0]
    motion = float(np.ptp(path, axis=0).max()) if path.size else 0.0
    if motion < MIN_MOTION_M or inside.size < 10:
        raise InputError(f"configuration {quote(configuration)}: its reference moves "
                         f"{motion:.2f} m while source {quote(source)} reports (static): a "
                         "clock offset needs motion to be estimated; give offset_s as a "
                         "number", field=f"sources.{source}.offset_s")
    from scipy.optimize import minimize_scalar  # imported where used (0.25-0.5 s)

    start = int(np.argmin(curve))
    a, b = max(lo, grid[start] - step), min(hi, grid[start] + step)
    best = float(minimize_scalar(objective, bounds=(a, b), method="bounded",
                                 options={"xatol": 1e-5}).x)
    if objective(best) > curve[start]:
        best = float(grid[start])
    # moving-block bootstrap of the profile's minimum (blocks of OFFSET_BLOCK_S seconds)
    gen = rng or np.random.default_rng(0)
    # the median has no sums: its resamples search OFFSET_WINDOW grid steps either side
    window = (slice(max(0, start - OFFSET_WINDOW), start + OFFSET_WINDOW + 1)
              if dist is not None else slice(None))
    boots = []
    for _ in range(OFFSET_RESAMPLES):
        pick = gen.integers(0, n_blocks, n_blocks)
        if dist is not None:
            rows = np.concatenate([np.arange(starts[j], starts[j] + sizes[j]) for j in pick])
            c = profile(None, rows, window)
        else:
            c = profile(np.bincount(pick, minlength=n_blocks).astype("float64"))
        if np.isfinite(c).any():
            boots.append(_parabola_vertex(grid[window], c, int(np.argmin(c))))
    ci = ((float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))) if boots
          else (math.nan, math.nan))
    before = _measure(at_zero, measure)
    after = objective(best)
    tr = None
    if frame != "none":
        g, ok = pairs(best)
        src, dst = xy[ok], g[ok]
        rot, tvec, scale = umeyama(src, dst, scale=frame == "sim2")
        res = dst - (scale * (rot @ src.T)).T - tvec
        tr = FrameTransform(kind=frame,
                            rotation_deg=math.degrees(math.atan2(rot[1, 0], rot[0, 0])),
                            translation_m=(float(tvec[0]), float(tvec[1])), scale=scale,
                            rms_residual_m=float(np.sqrt(np.mean((res ** 2).sum(axis=1)))),
                            axes=axes, n=int(src.shape[0]),
                            rms_before_m=float(np.sqrt(np.mean(((dst - src) ** 2).sum(axis=1)))))
        tr = dataclasses.replace(tr, flags=frame_flags(tr))
    flags = []
    if best - lo <= step or hi - best <= step:
        flags.append(f"the offset {best:+.3f} s is at the edge of offset_bracket_s "
                     f"[{lo:g}, {hi:g}]: widen the bracket")
    if math.isfinite(ci[0]) and ci[1] - ci[0] >= UNIDENTIFIED_FRACTION * (hi - lo):
        flags.append(f"the walk does not identify the offset (its 95% interval "
                     f"[{ci[0]:+.2f}, {ci[1]:+.2f}] s spans {100 * (ci[1] - ci[0]) / (hi - lo):.0f}"
                     "% of the bracket"
                     + (f"; with the {frame} frame a time shift trades against a rotation"
                        if frame != "none" else "")
                     + "): use a straight segment or a known offset")
    if not after < before:
        flags.append(f"the registration does not reduce the residual ({measure} "
                     f"{before:.3g} m at offset 0 unregistered, {after:.3g} m estimated)")
    est = OffsetEstimate(source=source, configuration=configuration, offset_s=best,
                         ci95_s=ci, bracket_s=(lo, hi), measure=measure,
                         error_before_m=before, error_after_m=after, n=int(t.size),
                         frame=frame, flags=tuple(flags))
    return est, tr
