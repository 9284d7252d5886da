"""The paper's localizers (Listing 1, NoS1/NoS2, Listing 2) and a robust least-squares one.

:func:`locate` runs over N ranging rounds at once with numpy (no per-round loop): every
candidate estimate of the listings is computed for all rounds, then each round takes the one
its case analysis selects. ``LocateResult.branch`` records which branch of the listings
produced each estimate, so the paper's case analysis can be counted.

Listing 1's lines 7-13 were garbled in the paper's text; the prose of its section 4.1.1
(ii) is followed: when C0 and C1 do not meet but C0 and C2 do, the nearest points of C0 and
C1 on the line R01 through their centres replace I if they are within ``d_th``; otherwise
the estimate is the point of J with the largest abscissa (AN1 hidden by the vehicle), the
mirror image of line 20.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rtls_eval.exceptions import InputError
from rtls_eval.lgv.geometry import (
    LGVGeometry,
    circle_intersections,
    circle_line_points,
    find_nearer,
    max_abscissa,
    min_abscissa,
)

#: Branch codes of :attr:`LocateResult.branch` (index -> description, with the listing line).
BRANCHES: tuple[str, ...] = (
    "not estimable: r0 missing",                                   # 0
    "L1 l.6: I and J intersect -> barycentre of findNearer(I, J)",  # 1
    "L1 l.11: I empty, C0-C1 nearest points within d_th",           # 2
    "L1 l.13: I empty, C0-C1 too far -> maxAbscissa(J)",            # 3
    "L1 l.18: J empty, C0-C2 nearest points within d_th",           # 4
    "L1 l.20: J empty, C0-C2 too far -> minAbscissa(I)",            # 5
    "L1 l.28: I, J empty, both nearest pairs within d_th",          # 6
    "L1 l.30: I, J empty, only C0-C1 pair within d_th",             # 7
    "L1 l.32: I, J empty, only C0-C2 pair within d_th",             # 8
    "L1 l.34: I, J empty, both pairs too far: not estimable",       # 9
    "NoS2: I -> minAbscissa(I)",                                    # 10
    "NoS2: I empty, C0-C1 nearest points within d_th",              # 11
    "NoS2: I empty, too far: not estimable",                        # 12
    "NoS1: J -> maxAbscissa(J)",                                    # 13
    "NoS1: J empty, C0-C2 nearest points within d_th",              # 14
    "NoS1: J empty, too far: not estimable",                        # 15
    "case 4: r1 and r2 missing: not estimable",                     # 16
)
#: Branches that give no estimate.
NOT_ESTIMABLE: frozenset[int] = frozenset({0, 9, 12, 15, 16})


@dataclass(frozen=True)
class LocateResult:
    """Estimates of :func:`locate`.

    Attributes
    ----------
    xy
        (N, 2) target positions in the vehicle frame [m]; NaN where the paper sets
        [inf, inf] (not estimable).
    branch
        (N,) int8 codes into :data:`BRANCHES`.
    case
        (N,) int8: the paper's case 1-4 from the available ranges (0: r0 missing).
    vpeak_dropped
        (N,) int8: 0 none, 1 r1 ignored, 2 r2 ignored by Listing 2's vPeak check.
    """

    xy: np.ndarray
    branch: np.ndarray
    case: np.ndarray
    vpeak_dropped: np.ndarray

    @property
    def estimable(self) -> np.ndarray:
        """(N,) mask of rounds with an estimate."""
        return ~np.isnan(self.xy[:, 0])

    def branch_counts(self) -> dict[str, int]:
        """How many rounds each branch produced (branches that occurred)."""
        c = np.bincount(self.branch, minlength=len(BRANCHES))
        return {BRANCHES[i]: int(c[i]) for i in np.flatnonzero(c)}


def _check(ranges: Any, vpeak: Any) -> tuple[np.ndarray, np.ndarray | None]:
    r = np.asarray(ranges, dtype="float64")
    if r.ndim == 1 and r.size == 3:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3:
        raise InputError(f"ranges must have shape (N, 3) [r0, r1, r2], got {r.shape}",
                         field="ranges")
    bad = np.argwhere(~np.isnan(r) & ~(r > 0))
    if bad.size:
        i, j = map(int, bad[0])
        raise InputError(f"range r{j} = {float(r[i, j])!r} in row {i} is not positive "
                         f"({len(bad)} such value(s)); an unavailable range is NaN",
                         field=f"r{j}")
    if vpeak is None:
        return r, None
    v = np.asarray(vpeak, dtype="float64")
    if v.ndim == 1 and v.size == 3:
        v = v[None, :]
    if v.shape != r.shape:
        raise InputError(f"vpeak must have the shape of ranges {r.shape}, got {v.shape}",
                         field="vpeak")
    bad = np.argwhere(~np.isnan(r) & np.isnan(v))
    if bad.size:
        i, j = map(int, bad[0])
        raise InputError(f"vPeak{j} is NaN in row {i} but r{j} is available "
                         f"({len(bad)} such value(s))", field=f"vpeak{j}")
    return r, v


def _mid(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return 0.5 * (p + q)


def _dist(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    dx = p[:, 0] - q[:, 0]
    dy = p[:, 1] - q[:, 1]
    return np.sqrt(dx * dx + dy * dy)


def locate(
    ranges: Any,
    *,
    vpeak: Any = None,
    geometry: LGVGeometry | None = None,
    d_th: float = 0.5,
    vpeak_th: float = 5000.0,
) -> LocateResult:
    """Locate targets from their three ranges (paper section 4).

    Parameters
    ----------
    ranges
        (N, 3) ranges r0, r1, r2 [m] to AN0, AN1, AN2 in the anchors' plane (see
        :func:`~rtls_eval.lgv.geometry.project_ranges`). NaN r1 or r2: that range is
        unavailable (status 0); NaN r0: not estimable.
    vpeak
        None: the distance-based algorithm (Listing 1 and NoS1/NoS2). (N, 3) vPeak values:
        the improved algorithm (Listing 2 replaces Listing 1 in case 1).
    geometry
        Anchor layout (default L = 2 m, V = 0.5 m).
    d_th
        Distance threshold for nearly touching circles [m] (paper: 0.5 m).
    vpeak_th
        vPeak threshold of a reliable range (paper: 5000).

    Returns
    -------
    LocateResult

    Raises
    ------
    InputError
        Wrong shapes, zero or negative ranges, NaN vPeak for an available range.
    """
    r, v = _check(ranges, vpeak)
    g = geometry or LGVGeometry()
    s0, s1, s2 = g.anchors
    r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
    n = r.shape[0]
    has0, has1, has2 = ~np.isnan(r0), ~np.isnan(r1), ~np.isnan(r2)

    case = np.zeros(n, dtype=np.int8)
    case[has0 & has1 & has2] = 1
    case[has0 & has1 & ~has2] = 2
    case[has0 & ~has1 & has2] = 3
    case[has0 & ~has1 & ~has2] = 4
    dropped = np.zeros(n, dtype=np.int8)
    proc = case.copy()  # procedure actually used: 1 Listing 1, 2 NoS2, 3 NoS1
    if v is not None:
        c1 = case == 1
        reliable = (v[:, 1] >= vpeak_th) & (v[:, 2] >= vpeak_th)
        use_nos2 = c1 & ~reliable & (v[:, 1] >= v[:, 2])
        use_nos1 = c1 & ~reliable & ~(v[:, 1] >= v[:, 2])
        proc[use_nos2] = 2
        proc[use_nos1] = 3
        dropped[use_nos2] = 2
        dropped[use_nos1] = 1

    big_i, ok_i = circle_intersections(s0, r0, s1, r1)
    big_j, ok_j = circle_intersections(s0, r0, s2, r2)
    p0, p1 = find_nearer(circle_line_points(s0, r0, s1), circle_line_points(s1, r1, s0))
    q0, q1 = find_nearer(circle_line_points(s0, r0, s2), circle_line_points(s2, r2, s0))
    d1 = _dist(p0, p1)
    d2 = _dist(q0, q1)
    near_i = np.stack([p0, p1], axis=1)
    near_j = np.stack([q0, q1], axis=1)
    n1 = d1 <= d_th
    n2 = d2 <= d_th

    branch = np.zeros(n, dtype=np.int8)
    L1 = proc == 1
    branch[L1 & ok_i & ok_j] = 1
    branch[L1 & ~ok_i & ok_j & n1] = 2
    branch[L1 & ~ok_i & ok_j & ~n1] = 3
    branch[L1 & ok_i & ~ok_j & n2] = 4
    branch[L1 & ok_i & ~ok_j & ~n2] = 5
    both_empty = L1 & ~ok_i & ~ok_j
    branch[both_empty & n1 & n2] = 6
    branch[both_empty & n1 & ~n2] = 7
    branch[both_empty & ~n1 & n2] = 8
    branch[both_empty & ~n1 & ~n2] = 9
    ns2 = proc == 2
    branch[ns2 & ok_i] = 10
    branch[ns2 & ~ok_i & n1] = 11
    branch[ns2 & ~ok_i & ~n1] = 12
    ns1 = proc == 3
    branch[ns1 & ok_j] = 13
    branch[ns1 & ~ok_j & n2] = 14
    branch[ns1 & ~ok_j & ~n2] = 15
    branch[proc == 4] = 16

    xy = np.full((n, 2), np.nan)

    def put(codes: tuple[int, ...], value: Any) -> None:
        m = np.isin(branch, codes)
        if m.any():
            val = value() if callable(value) else value
            xy[m] = val[m]

    put((1,), lambda: _mid(*find_nearer(big_i, big_j)))
    put((2,), lambda: _mid(*find_nearer(near_i, big_j)))
    put((3, 13), lambda: max_abscissa(big_j))
    put((4,), lambda: _mid(*find_nearer(big_i, near_j)))
    put((5, 10), lambda: min_abscissa(big_i))
    put((6,), lambda: _mid(*find_nearer(near_i, near_j)))
    put((7, 11), lambda: _mid(p0, p1))
    put((8, 14), lambda: _mid(q0, q1))
    return LocateResult(xy=xy, branch=branch, case=case, vpeak_dropped=dropped)


def locate_nlls(
    ranges: Any,
    *,
    vpeak: Any = None,
    geometry: LGVGeometry | None = None,
    d_th: float = 0.5,
    vpeak_th: float = 5000.0,
    huber_m: float = 0.15,
    iterations: int = 15,
) -> np.ndarray:
    """Robust nonlinear least squares over the available ranges (beyond the paper).

    Gauss-Newton with iteratively reweighted residuals ``|u - s_i| - r_i``: a Huber weight
    (threshold ``huber_m`` [m]) times a vPeak weight ``clip(vPeak / vpeak_th, 0.1, 1)^2``,
    started from :func:`locate`'s estimate (vPeak variant when ``vpeak`` is given).

    Returns
    -------
    numpy.ndarray
        (N, 2) estimates [m]; NaN where the start is not estimable or fewer than two ranges
        are available.
    """
    r, v = _check(ranges, vpeak)
    g = geometry or LGVGeometry()
    s = g.anchors
    start = locate(r, vpeak=v, geometry=g, d_th=d_th, vpeak_th=vpeak_th).xy
    avail = ~np.isnan(r)
    wv = np.ones_like(r) if v is None else np.clip(np.nan_to_num(v) / vpeak_th, 0.1, 1.0) ** 2
    wv = np.where(avail, wv, 0.0)
    rr = np.where(avail, r, 0.0)
    u = start.copy()
    ok = ~np.isnan(u[:, 0]) & (avail.sum(axis=1) >= 2)
    u[~ok] = 0.0

    def cost(p: np.ndarray) -> np.ndarray:
        ex = p[:, None, 0] - s[None, :, 0]
        ey = p[:, None, 1] - s[None, :, 1]
        a = np.abs(np.sqrt(ex * ex + ey * ey) - rr)
        rho = np.where(a <= huber_m, 0.5 * a * a, huber_m * (a - 0.5 * huber_m))
        return np.asarray((wv * rho).sum(axis=1))

    c_best = cost(u)
    best = u.copy()
    for _ in range(iterations):  # iterations over all rounds at once
        dx = u[:, None, 0] - s[None, :, 0]
        dy = u[:, None, 1] - s[None, :, 1]
        dist = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-9)
        res = dist - rr
        a = np.abs(res)
        w = wv * np.where(a <= huber_m, 1.0, huber_m / np.maximum(a, 1e-12))
        jx, jy = dx / dist, dy / dist
        hxx = (w * jx * jx).sum(1) + 1e-9
        hxy = (w * jx * jy).sum(1)
        hyy = (w * jy * jy).sum(1) + 1e-9
        gx = (w * jx * res).sum(1)
        gy = (w * jy * res).sum(1)
        det = hxx * hyy - hxy * hxy
        step_x = (hyy * gx - hxy * gy) / det
        step_y = (hxx * gy - hxy * gx) / det
        step = np.column_stack([step_x, step_y])
        norm = np.hypot(step_x, step_y)
        step *= np.minimum(1.0, 0.5 / np.maximum(norm, 1e-12))[:, None]  # at most 0.5 m
        u = u - np.nan_to_num(step)
        c = cost(u)
        better = c < c_best  # keep the best point seen: the robust cost never increases
        best[better] = u[better]
        c_best = np.where(better, c, c_best)
    best[~ok] = np.nan
    return best
