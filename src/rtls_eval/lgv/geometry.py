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
    """Intersections of circles (c1, r1) and (c2, r2), vectorised.

    Parameters
    ----------
    c1, c2
        (2,) or (N, 2) centres [m].
    r1, r2
        (N,) radii [m] (NaN: no circle).

    Returns
    -------
    (points, ok)
        (N, 2, 2) points (NaN where empty) and (N,) mask of non-empty intersections.
    """
    r1 = np.asarray(r1, dtype="float64")
    r2 = np.asarray(r2, dtype="float64")
    c1 = np.broadcast_to(np.asarray(c1, dtype="float64"), (*r1.shape, 2))
    c2 = np.broadcast_to(np.asarray(c2, dtype="float64"), (*r1.shape, 2))
    dx = c2[..., 0] - c1[..., 0]
    dy = c2[..., 1] - c1[..., 1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = (r1 * r1 - r2 * r2 + d2) / (2.0 * d)
        h2 = r1 * r1 - a * a
        ok = (d > 0) & (d <= r1 + r2) & (d >= np.abs(r1 - r2))
        h = np.sqrt(np.where(ok, np.maximum(h2, 0.0), np.nan))
        ux = dx / d
        uy = dy / d
    bx = c1[..., 0] + a * ux
    by = c1[..., 1] + a * uy
    px = -uy * h
    py = ux * h
    pts = np.empty((*r1.shape, 2, 2))
    pts[..., 0, 0] = bx + px
    pts[..., 0, 1] = by + py
    pts[..., 1, 0] = bx - px
    pts[..., 1, 1] = by - py
    pts[~ok] = np.nan
    return pts, ok


def circle_line_points(c: np.ndarray, r: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """The circle (c, r) cut by the line through ``c`` and ``toward``: (N, 2, 2) points."""
    r = np.asarray(r, dtype="float64")
    c = np.asarray(c, dtype="float64")
    t = np.asarray(toward, dtype="float64")
    dx = t[0] - c[0]
    dy = t[1] - c[1]
    n = np.sqrt(dx * dx + dy * dy)
    ux, uy = dx / n, dy / n
    pts = np.empty((*r.shape, 2, 2))
    pts[..., 0, 0] = c[0] + r * ux
    pts[..., 0, 1] = c[1] + r * uy
    pts[..., 1, 0] = c[0] - r * ux
    pts[..., 1, 1] = c[1] - r * uy
    return pts


#: Order of the candidate pairs in :func:`find_nearer` (index into A, index into B).
_PAIRS = ((0, 0), (0, 1), (1, 0), (1, 1))


def find_nearer(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pair between two 2-point sets (paper Eq. 5), vectorised.

    Parameters
    ----------
    a, b
        (N, 2, 2) point sets.

    Returns
    -------
    (p, q)
        (N, 2) points p in A and q in B with the smallest distance.
    """
    d = np.stack([(a[..., i, 0] - b[..., j, 0]) ** 2 + (a[..., i, 1] - b[..., j, 1]) ** 2
                  for i, j in _PAIRS], axis=-1)
    k = np.argmin(np.where(np.isnan(d), np.inf, d), axis=-1)
    ia = np.array([p[0] for p in _PAIRS])[k]
    ib = np.array([p[1] for p in _PAIRS])[k]
    idx = np.arange(a.shape[0])
    return a[idx, ia], b[idx, ib]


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
