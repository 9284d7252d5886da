"""Gated optimal assignment: the one association code of rtls_eval.

CV persons to UWB tags (the run-time safety rule, batch and streaming), detections to
ground-truth people (the CLEAR-MOD detection evaluation): pairs farther apart than their
gate are never matched; among the rest, the assignment with the most pairs and then the
smallest total distance (scipy's linear sum assignment, :mod:`rtls_eval.assignment`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rtls_eval.assignment import linear_sum_assignment

#: Cost of a pair beyond its gate: larger than any sum of real distances [m].
BEYOND_GATE = 1e9


def match(cv_xy: Any, uwb_xy: Any, gates: Any) -> tuple[Any, Any]:
    """Optimal assignment of ``cv_xy`` (persons, detections) to ``uwb_xy`` (tags, ground
    truth) by distance, gated per row.

    Parameters
    ----------
    cv_xy, uwb_xy
        (n, 2) and (m, 2) positions [m].
    gates
        (n,) association thresholds [m] (or one for all): a pair farther apart is no
        match.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        For each CV person the matched tag's index (-1: none) and the distance to its
        nearest tag [m] (inf without tags).
    """

    cv_xy = np.asarray(cv_xy, dtype=float).reshape(-1, 2)
    uwb_xy = np.asarray(uwb_xy, dtype=float).reshape(-1, 2)
    n, m = len(cv_xy), len(uwb_xy)
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0:
        return out, np.full(n, np.inf)
    d = np.hypot(cv_xy[:, None, 0] - uwb_xy[None, :, 0], cv_xy[:, None, 1] - uwb_xy[None, :, 1])
    nearest = d.min(axis=1)
    g = np.asarray(gates, dtype=float).reshape(-1, 1)
    cost = np.where(d <= g, d, BEYOND_GATE)
    rows, cols = linear_sum_assignment(cost)
    ok = cost[rows, cols] < BEYOND_GATE
    out[rows[ok]] = cols[ok]
    return out, nearest
