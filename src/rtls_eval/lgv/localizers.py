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
import pandas as pd

from rtls_eval.exceptions import InputError
from rtls_eval.lgv.geometry import (
    LGVGeometry,
    Soa,
    circle_intersections_soa,
    circle_line_soa,
    find_nearer_soa,
)
from rtls_eval.multilateration import multilaterate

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
def _branch_table() -> np.ndarray:
    """Branch code by procedure (0 none, 1 Listing 1, 2 NoS2, 3 NoS1, 4 case 4) and the bits
    ok_i (8), ok_j (4), near_i (2), near_j (1): the case analysis of the listings."""
    lut = np.zeros(5 * 16, dtype=np.int8)
    for bits in range(16):
        oi, oj, n1, n2 = bool(bits & 8), bool(bits & 4), bool(bits & 2), bool(bits & 1)
        if oi and oj:
            b1 = 1
        elif oj:
            b1 = 2 if n1 else 3
        elif oi:
            b1 = 4 if n2 else 5
        else:
            b1 = 6 if n1 and n2 else 7 if n1 else 8 if n2 else 9
        lut[16 + bits] = b1
        lut[32 + bits] = 10 if oi else 11 if n1 else 12
        lut[48 + bits] = 13 if oj else 14 if n2 else 15
        lut[64 + bits] = 16
    return lut


_BRANCH_LUT = _branch_table()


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
    if ranges is None:
        raise InputError("ranges are required (vPeak alone locates nothing)", field="ranges")
    r = np.asarray(ranges, dtype="float64")
    if r.ndim == 1 and r.size == 3:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3:
        raise InputError(f"ranges must have shape (N, 3) [r0, r1, r2], got {r.shape}",
                         field="ranges")
    if vpeak is None:
        v = None
    else:
        v = np.asarray(vpeak, dtype="float64")
        if v.ndim == 1 and v.size == 3:
            v = v[None, :]
        if v.shape != r.shape:
            raise InputError(f"vpeak must have the shape of ranges {r.shape}, got {v.shape}",
                             field="vpeak")
    bad = first_bad_value(r, v)
    if bad is not None:
        i, field, msg = bad
        raise InputError(msg.format(where=f" in row {i}"), field=field)
    return r, v


def first_bad_value(r: np.ndarray, v: np.ndarray | None) -> tuple[int, str, str] | None:
    """The first unusable value of (N, 3) ranges [m] and vPeak values: (0-based row, field,
    what is wrong, with ``{where}`` for the location), or None. A range must be a positive
    finite number or NaN (no reply); a vPeak must be given where its range is."""
    nonpos = (r <= 0) | np.isinf(r)
    if bool(nonpos.any()):
        bad = np.argwhere(nonpos)
        i, j = map(int, bad[0])
        return i, f"r{j}_m", (f"range r{j} = {float(r[i, j])!r}{{where}} is not a positive "
                              f"finite number ({len(bad)} such value(s)); an unavailable "
                              "range is NaN")
    if v is not None:
        miss = ~np.isnan(r) & np.isnan(v)
        if bool(miss.any()):
            bad = np.argwhere(miss)
            i, j = map(int, bad[0])
            return i, f"vpeak{j}", (f"vPeak{j} is NaN{{where}} but r{j} is available "
                                    f"({len(bad)} such value(s))")
    return None


def _dist_soa(pq: Soa) -> np.ndarray:
    dx = pq[0] - pq[2]
    dy = pq[1] - pq[3]
    return np.asarray(np.sqrt(dx * dx + dy * dy))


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

    big_i, ok_i = circle_intersections_soa(s0, r0, s1, r1)
    big_j, ok_j = circle_intersections_soa(s0, r0, s2, r2)
    # Nearest points of C0-C1 (C0-C2) on the line through their centres, where needed; kept
    # compact (only those rows), with a row -> compact index map.
    need1 = ~ok_i & ((proc == 1) | (proc == 2))
    need2 = ~ok_j & ((proc == 1) | (proc == 3))
    n1 = np.zeros(n, dtype=bool)
    n2 = np.zeros(n, dtype=bool)
    pos1 = np.zeros(n, dtype=np.intp)
    pos2 = np.zeros(n, dtype=np.intp)
    near_i: Soa = (np.empty(0),) * 4
    near_j: Soa = (np.empty(0),) * 4
    if need1.any():
        near_i = find_nearer_soa(circle_line_soa(s0, r0[need1], s1),
                                 circle_line_soa(s1, r1[need1], s0))
        n1[need1] = _dist_soa(near_i) <= d_th
        pos1[need1] = np.arange(int(need1.sum()))
    if need2.any():
        near_j = find_nearer_soa(circle_line_soa(s0, r0[need2], s2),
                                 circle_line_soa(s2, r2[need2], s0))
        n2[need2] = _dist_soa(near_j) <= d_th
        pos2[need2] = np.arange(int(need2.sum()))

    bits = (ok_i.astype(np.uint8) << 3) | (ok_j.astype(np.uint8) << 2) \
        | (n1.astype(np.uint8) << 1) | n2.astype(np.uint8)
    branch = _BRANCH_LUT[proc.astype(np.intp) * 16 + bits]

    xy = np.full((n, 2), np.nan)

    def take(sv: Soa, m: np.ndarray) -> Soa:
        return (sv[0][m], sv[1][m], sv[2][m], sv[3][m])

    def put_mid(m: np.ndarray, pq: Soa) -> None:
        xy[m, 0] = 0.5 * (pq[0] + pq[2])
        xy[m, 1] = 0.5 * (pq[1] + pq[3])

    # Each candidate is computed only on the rounds whose branch selects it.
    m = branch == 1
    if m.any():  # the common branch: computed on all rounds (cheaper than gathering)
        px, py, qx, qy = find_nearer_soa(big_i, big_j)
        xy[:, 0] = np.where(m, 0.5 * (px + qx), np.nan)
        xy[:, 1] = np.where(m, 0.5 * (py + qy), np.nan)
    m = branch == 2
    if m.any():
        put_mid(m, find_nearer_soa(take(near_i, pos1[m]), take(big_j, m)))
    m = branch == 4
    if m.any():
        put_mid(m, find_nearer_soa(take(big_i, m), take(near_j, pos2[m])))
    m = branch == 6
    if m.any():
        put_mid(m, find_nearer_soa(take(near_i, pos1[m]), take(near_j, pos2[m])))
    for codes, sv, larger in (((3, 13), big_j, True), ((5, 10), big_i, False)):
        m = (branch == codes[0]) | (branch == codes[1])
        if m.any():
            x0, y0, x1, y1 = take(sv, m)
            second = (x1 > x0) if larger else (x1 < x0)  # ties: point 0
            xy[m, 0] = np.where(second, x1, x0)
            xy[m, 1] = np.where(second, y1, y0)
    for codes, sv, pos in (((7, 11), near_i, pos1), ((8, 14), near_j, pos2)):
        m = (branch == codes[0]) | (branch == codes[1])
        if m.any():
            put_mid(m, take(sv, pos[m]))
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

    The robust multilateration of :func:`rtls_eval.multilateration.multilaterate` on the
    residuals ``|u - s_i| - r_i``: Huber (threshold ``huber_m`` [m]) times a vPeak weight
    ``clip(vPeak / vpeak_th, 0.1, 1)^2``, steps of at most 0.5 m, started from
    :func:`locate`'s estimate (vPeak variant when ``vpeak`` is given), which has chosen
    between the mirror solutions, so two ranges suffice.

    Returns
    -------
    numpy.ndarray
        (N, 2) estimates [m]; NaN where the start is not estimable or fewer than two ranges
        are available.
    """
    r, v = _check(ranges, vpeak)
    g = geometry or LGVGeometry()
    start = locate(r, vpeak=v, geometry=g, d_th=d_th, vpeak_th=vpeak_th).xy
    avail = ~np.isnan(r)
    wv = np.ones_like(r) if v is None else np.clip(np.nan_to_num(v) / vpeak_th, 0.1, 1.0) ** 2
    fixes = multilaterate(r, g.anchors, dims=2, weights=np.where(avail, wv, 0.0),
                          huber_m=huber_m, max_iter=iterations, start=start, step_cap_m=0.5,
                          min_ranges=2)
    return fixes.position_m


def locate_rounds(rounds: pd.DataFrame, *, vpeak: bool = True, d_th: float = 0.5,
                  vpeak_th: float = 5000.0, path: str | None = None,
                  first_line: int = 2) -> tuple[pd.DataFrame, LocateResult]:
    """:func:`locate` over a rounds table (``r0_m, r1_m, r2_m``[, ``vpeak0..2``]).

    Parameters
    ----------
    rounds
        pandas DataFrame of rounds [m].
    vpeak
        Use Listing 2 when the table has vPeak columns (else Listing 1).
    d_th, vpeak_th
        Distance threshold [m] and vPeak threshold.
    path, first_line
        The table's file and the line of its first row (2 under a CSV header), named by an
        error.

    Returns
    -------
    (DataFrame, LocateResult)
        The rounds with ``x_m, y_m`` (vehicle frame), ``case`` and ``branch`` added.
    """
    r = rounds[["r0_m", "r1_m", "r2_m"]].to_numpy(dtype="float64")
    vp = None
    cols = ["vpeak0", "vpeak1", "vpeak2"]
    if vpeak and set(cols) <= set(rounds.columns):
        vp = rounds[cols].to_numpy(dtype="float64")
    bad = first_bad_value(r, vp)
    if bad is not None:
        i, field, msg = bad
        where = "" if path else f" in row {i + 1}"  # a file: its line; a frame: 1-based row
        raise InputError(msg.format(where=where), path=path,
                         line=first_line + i if path else None, field=field)
    res = locate(r, vpeak=vp, d_th=d_th, vpeak_th=vpeak_th)
    est = rounds.copy()
    est["x_m"] = res.xy[:, 0]
    est["y_m"] = res.xy[:, 1]
    est["case"] = res.case
    est["branch"] = [BRANCHES[b] for b in res.branch]
    return est, res
