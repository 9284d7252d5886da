"""Plain scalar implementation of the paper's localizers: the reference for the tests and
the benchmark. Written from the listings and prose, one round at a time, with the same
floating-point operations as the vectorised code so that both agree exactly."""

from __future__ import annotations

import math

INF = (math.nan, math.nan)


def circ(c1, r1, c2, r2):
    """Intersection points of two circles (point 0 = base + h * perp), or None."""
    if math.isnan(r1) or math.isnan(r2):
        return None
    dx = c2[0] - c1[0]
    dy = c2[1] - c1[1]
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    if not (d > 0 and d <= r1 + r2 and d >= abs(r1 - r2)):
        return None
    a = (r1 * r1 - r2 * r2 + d2) / (2.0 * d)
    h = math.sqrt(max(r1 * r1 - a * a, 0.0))
    ux, uy = dx / d, dy / d
    bx, by = c1[0] + a * ux, c1[1] + a * uy
    px, py = -uy * h, ux * h
    return ((bx + px, by + py), (bx - px, by - py))


def line_pts(c, r, toward):
    dx, dy = toward[0] - c[0], toward[1] - c[1]
    n = math.sqrt(dx * dx + dy * dy)
    ux, uy = dx / n, dy / n
    return ((c[0] + r * ux, c[1] + r * uy), (c[0] - r * ux, c[1] - r * uy))


def nearer(a, b):
    best = None
    for i in (0, 1):
        for j in (0, 1):
            ex, ey = a[i][0] - b[j][0], a[i][1] - b[j][1]
            d = ex * ex + ey * ey
            if best is None or d < best[0]:
                best = (d, a[i], b[j])
    return best[1], best[2]


def mid(p, q):
    return (0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]))


def dist(p, q):
    ex, ey = p[0] - q[0], p[1] - q[1]
    return math.sqrt(ex * ex + ey * ey)


def min_abs(s):
    return s[1] if s[1][0] < s[0][0] else s[0]


def max_abs(s):
    return s[1] if s[1][0] > s[0][0] else s[0]


def anchors(L=2.0, V=0.5):
    return (0.0, L), (-V, 0.0), (V, 0.0)


def find_target_position(r0, r1, r2, d_th=0.5, L=2.0, V=0.5):
    """Listing 1 (case 1)."""
    s0, s1, s2 = anchors(L, V)
    i_set = circ(s0, r0, s1, r1)
    j_set = circ(s0, r0, s2, r2)
    if i_set is not None and j_set is not None:
        return mid(*nearer(i_set, j_set)), 1
    if i_set is None and j_set is not None:
        p = nearer(line_pts(s0, r0, s1), line_pts(s1, r1, s0))
        if dist(*p) <= d_th:
            return mid(*nearer(p, j_set)), 2
        return max_abs(j_set), 3
    if i_set is not None and j_set is None:
        q = nearer(line_pts(s0, r0, s2), line_pts(s2, r2, s0))
        if dist(*q) <= d_th:
            return mid(*nearer(i_set, q)), 4
        return min_abs(i_set), 5
    p = nearer(line_pts(s0, r0, s1), line_pts(s1, r1, s0))
    q = nearer(line_pts(s0, r0, s2), line_pts(s2, r2, s0))
    d1, d2 = dist(*p), dist(*q)
    if d1 <= d_th and d2 <= d_th:
        return mid(*nearer(p, q)), 6
    if d1 <= d_th and d2 > d_th:
        return mid(*p), 7
    if d1 > d_th and d2 <= d_th:
        return mid(*q), 8
    return INF, 9


def no_s2(r0, r1, d_th=0.5, L=2.0, V=0.5):
    s0, s1, _ = anchors(L, V)
    i_set = circ(s0, r0, s1, r1)
    if i_set is not None:
        return min_abs(i_set), 10
    p = nearer(line_pts(s0, r0, s1), line_pts(s1, r1, s0))
    if dist(*p) <= d_th:
        return mid(*p), 11
    return INF, 12


def no_s1(r0, r2, d_th=0.5, L=2.0, V=0.5):
    s0, _, s2 = anchors(L, V)
    j_set = circ(s0, r0, s2, r2)
    if j_set is not None:
        return max_abs(j_set), 13
    q = nearer(line_pts(s0, r0, s2), line_pts(s2, r2, s0))
    if dist(*q) <= d_th:
        return mid(*q), 14
    return INF, 15


def locate_one(r0, r1, r2, vp=None, d_th=0.5, vpeak_th=5000.0):
    """One round: cases 1-4, Listing 2 when ``vp`` = (vp0, vp1, vp2) is given."""
    if math.isnan(r0):
        return INF, 0
    a1, a2 = not math.isnan(r1), not math.isnan(r2)
    if a1 and a2:
        if vp is None or (vp[1] >= vpeak_th and vp[2] >= vpeak_th):
            return find_target_position(r0, r1, r2, d_th)
        if vp[1] >= vp[2]:
            return no_s2(r0, r1, d_th)
        return no_s1(r0, r2, d_th)
    if a1:
        return no_s2(r0, r1, d_th)
    if a2:
        return no_s1(r0, r2, d_th)
    return INF, 16
