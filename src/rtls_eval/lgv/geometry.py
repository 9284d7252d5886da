"""Geometry of the three-anchor LGV localizers, vectorised over rounds.

Conventions (shared with the scalar reference in the tests, so both agree bit for bit):

- ``circle_intersections(c1, r1, c2, r2)`` returns the two points
  ``base ± h * perp`` with ``perp`` the centre-to-centre direction turned +90°; point 0 is
  ``base + h * perp``. Tangent circles give one double point (h = 0). Circles that do not
  meet (or concentric ones) give an empty set (``ok`` False, NaN points).
- ``circle_line_points(c, r, toward)``: the circle centred at ``c`` cut by the line through
  ``c`` and ``toward`` (R01 or R02 of the paper): ``c + r u`` (point 0) and ``c - r u``,
  ``u`` the unit vector from ``c`` to ``toward``.
- ``find_nearer(A, B)``: the pair (a, b), a in A and b in B, at the smallest distance (paper
  Eq. 5); ties go to the first pair in the order (a0, b0), (a0, b1), (a1, b0), (a1, b1).
- ``min_abscissa`` / ``max_abscissa``: the point with the smaller / larger x; ties go to
  point 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LGVGeometry:
    """Anchor layout on the vehicle [m]: s0 = [0, L], s1 = [-V, 0], s2 = [V, 0].

    Attributes
    ----------
    L
        Distance from the back axis (AN1-AN2) to AN0 along +y [m] (paper: 2 m).
    V
        Half the distance between AN1 and AN2 [m] (paper: 0.5 m).
    """

    L: float = 2.0
    V: float = 0.5

    @property
    def anchors(self) -> np.ndarray:
        """(3, 2) anchor coordinates s0, s1, s2 [m]."""
        return np.array([[0.0, self.L], [-self.V, 0.0], [self.V, 0.0]])


def circle_intersections(
    c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Intersections of the circles (c1, r1) and (c2, r2), vectorised over the radii.

    Parameters
    ----------
    c1, c2
        (2,) centres [m] (the anchors).
    r1, r2
        (N,) radii [m] (NaN: no circle).

    Returns
    -------
    (points, ok)
        (N, 2, 2) points (NaN where empty) and (N,) mask of non-empty intersections.
    """
    sv, ok = circle_intersections_soa(np.asarray(c1, float), np.atleast_1d(
        np.asarray(r1, float)), np.asarray(c2, float), np.atleast_1d(np.asarray(r2, float)))
    pts = _aos(sv)
    pts[~ok] = np.nan
    return pts, ok


Soa = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def circle_intersections_soa(
    c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray
) -> tuple[Soa, np.ndarray]:
    """:func:`circle_intersections` as separate coordinate arrays (x0, y0, x1, y1) for fixed
    centres (2,): the form the localizers use internally (no strided (N, 2, 2) access)."""
    dx = float(c2[0] - c1[0])
    dy = float(c2[1] - c1[1])
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    ux = dx / d
    uy = dy / d
    r1s = r1 * r1
    with np.errstate(invalid="ignore"):
        a = r1s - r2 * r2
        a += d2
        a /= 2.0 * d
        s = r1 + r2
        ok = d <= s
        np.subtract(r1, r2, out=s)
        np.abs(s, out=s)
        ok &= d >= s
        if not d > 0:
            ok[:] = False
        h = a * a  # h = sqrt(max(r1^2 - a^2, 0)), NaN where the circles do not meet
        np.subtract(r1s, h, out=h)
        np.maximum(h, 0.0, out=h)
        np.sqrt(h, out=h)
        h[~ok] = np.nan
    bx = a * ux
    bx += c1[0]
    by = a * uy
    by += c1[1]
    px = h * -uy
    py = h * ux
    return (bx + px, by + py, np.subtract(bx, px, out=bx), np.subtract(by, py, out=by)), ok


def find_nearer_soa(a: Soa, b: Soa) -> Soa:
    """:func:`find_nearer` on coordinate arrays: returns (px, py, qx, qy)."""
    ax0, ay0, ax1, ay1 = a
    bx0, by0, bx1, by1 = b

    def d(px: np.ndarray, py: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        ex = px - qx
        ey = py - qy
        ex *= ex
        ey *= ey
        ex += ey
        return ex

    best = d(ax0, ay0, bx0, by0)
    ia = np.zeros(best.shape, dtype=bool)
    ib = np.zeros(best.shape, dtype=bool)
    for i_a, i_b, (px, py, qx, qy) in ((False, True, (ax0, ay0, bx1, by1)),
                                       (True, False, (ax1, ay1, bx0, by0)),
                                       (True, True, (ax1, ay1, bx1, by1))):
        dd = d(px, py, qx, qy)
        better = dd < best  # strict: ties keep the earlier pair
        np.copyto(best, dd, where=better)
        if i_a:
            ia |= better
        else:
            ia &= ~better
        if i_b:
            ib |= better
        else:
            ib &= ~better
    return (np.where(ia, ax1, ax0), np.where(ia, ay1, ay0),
            np.where(ib, bx1, bx0), np.where(ib, by1, by0))


def circle_line_soa(c: np.ndarray, r: np.ndarray, toward: np.ndarray) -> Soa:
    """:func:`circle_line_points` as coordinate arrays (x0, y0, x1, y1)."""
    dx = float(toward[0] - c[0])
    dy = float(toward[1] - c[1])
    nrm = np.sqrt(dx * dx + dy * dy)
    ux, uy = dx / nrm, dy / nrm
    return (c[0] + r * ux, c[1] + r * uy, c[0] - r * ux, c[1] - r * uy)


def circle_line_points(c: np.ndarray, r: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """The circle (c, r) cut by the line through ``c`` and ``toward``: (N, 2, 2) points."""
    return _aos(circle_line_soa(np.asarray(c, float), np.asarray(r, float),
                                np.asarray(toward, float)))


def find_nearer(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pair between two 2-point sets (paper Eq. 5), vectorised.

    Parameters
    ----------
    a, b
        (N, 2, 2) point sets (rows of empty sets give meaningless pairs: select the rows
        with both sets before calling).

    Returns
    -------
    (p, q)
        (N, 2) points p in A and q in B with the smallest distance (ties: the first pair in
        the order (a0, b0), (a0, b1), (a1, b0), (a1, b1)).
    """
    px, py, qx, qy = find_nearer_soa(_soa(a), _soa(b))
    return np.column_stack([px, py]), np.column_stack([qx, qy])


def _soa(a: np.ndarray) -> Soa:
    return (a[:, 0, 0], a[:, 0, 1], a[:, 1, 0], a[:, 1, 1])


def _aos(sv: Soa) -> np.ndarray:
    out = np.empty((sv[0].shape[0], 2, 2))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = sv
    return out


def min_abscissa(a: np.ndarray) -> np.ndarray:
    """The point of each 2-point set with the smaller x (ties: point 0); (N, 2)."""
    return np.where((a[..., 1, 0] < a[..., 0, 0])[..., None], a[..., 1, :], a[..., 0, :])


def max_abscissa(a: np.ndarray) -> np.ndarray:
    """The point of each 2-point set with the larger x (ties: point 0); (N, 2)."""
    return np.where((a[..., 1, 0] > a[..., 0, 0])[..., None], a[..., 1, :], a[..., 0, :])


def project_ranges(ranges: np.ndarray, dz_m: float | np.ndarray) -> np.ndarray:
    """Project slant ranges onto the anchors' plane (Pythagoras, paper section 3).

    Parameters
    ----------
    ranges
        Measured ranges [m], any shape.
    dz_m
        Height of the target above (or below) the anchors' plane [m], broadcastable.

    Returns
    -------
    numpy.ndarray
        ``sqrt(r^2 - dz^2)``; 0 where the range is shorter than the height difference (the
        target is then taken to be right below/above the anchor); NaN stays NaN.
    """
    r = np.asarray(ranges, dtype="float64")
    dz = np.asarray(dz_m, dtype="float64")
    return np.sqrt(np.maximum(r * r - dz * dz, 0.0))


def to_world(xy_local: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Vehicle frame -> world frame.

    Parameters
    ----------
    xy_local
        (N, 2) points in the vehicle frame [m] (+y towards AN0, the front).
    pose
        (3,) or (N, 3): vehicle frame origin x, y [m] in the world and heading [rad], the
        direction of the vehicle's +y axis counted counter-clockwise from the world +x axis
        (as the laser navigation reports it).
    """
    p = np.asarray(xy_local, dtype="float64")
    pose = np.broadcast_to(np.asarray(pose, dtype="float64"), (p.shape[0], 3))
    th = pose[:, 2] - np.pi / 2  # rotation taking local +y onto the heading
    c, s = np.cos(th), np.sin(th)
    x = pose[:, 0] + c * p[:, 0] - s * p[:, 1]
    y = pose[:, 1] + s * p[:, 0] + c * p[:, 1]
    return np.column_stack([x, y])


def to_local(xy_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World frame -> vehicle frame (inverse of :func:`to_world`)."""
    p = np.asarray(xy_world, dtype="float64")
    pose = np.broadcast_to(np.asarray(pose, dtype="float64"), (p.shape[0], 3))
    th = pose[:, 2] - np.pi / 2
    c, s = np.cos(th), np.sin(th)
    dx = p[:, 0] - pose[:, 0]
    dy = p[:, 1] - pose[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy])
