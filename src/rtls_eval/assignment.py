"""The linear sum assignment of the matching steps, without importing scipy.optimize for
the small problems of a run.

Importing :mod:`scipy.optimize` takes 0.35-0.6 s on a 2-core machine, more than a whole
detection evaluation of a few dozen frames and about a tenth of a Table 3 run of 10^7
samples, whose matching problems are a few matrices of 2 x 2 to 20 x 40. So
:func:`linear_sum_assignment` solves a run's first problems itself, by the algorithm
scipy uses (the shortest augmenting path of Crouse 2016, as scipy's
``rectangular_lsap.cpp`` implements it, operation for operation: the same floating-point
sums in the same order, the same choice among ties), and hands over to
:func:`scipy.optimize.linear_sum_assignment` once scipy is imported anyway or the
time spent by hand reaches what the import costs, :data:`BY_HAND_SECONDS` (the
ski-rental rule: whatever problems come later, the run never spends more than about
twice what the better of the two choices, made in hindsight, would have cost). Either
way the answer is scipy's: the tests compare the two on random, tied and rectangular
matrices.

Reference: D. F. Crouse, "On implementing 2D rectangular assignment algorithms", IEEE
Transactions on Aerospace and Electronic Systems 52(4), 2016, pp. 1679-1696.
"""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np

#: CPU time a process may spend solving by hand before it imports scipy's solver [s]:
#: about what the import costs on a 2-core machine (0.35-0.6 s).
BY_HAND_SECONDS = 0.35

#: Upper bound of one inner step of the search by hand [s] (at most 0.5 us measured, in a
#: 1 x 10^5 row; 10-70 ns in square problems) and of a call's own overhead (18 us for a
#: 2 x 2): a problem whose worst case does not fit in what is left of the budget goes to
#: scipy at once, so a single large one cannot overrun it.
_STEP_SECONDS = 5e-7
_CALL_SECONDS = 2e-5

_spent = 0.0  # [s] of CPU time by hand in this process
_lock = threading.Lock()


def linear_sum_assignment(cost: np.ndarray, maximize: bool = False
                          ) -> tuple[np.ndarray, np.ndarray]:
    """The assignment of least (``maximize``: greatest) total cost, as
    :func:`scipy.optimize.linear_sum_assignment` returns it.

    Parameters
    ----------
    cost
        (n, m) cost matrix [any unit]; finite values, or +inf for a forbidden pair (-inf
        when maximising).
    maximize
        Maximise the total instead.

    Returns
    -------
    rows, cols
        The assigned rows (ascending) and their columns, ``min(n, m)`` of each (int).

    Raises
    ------
    ValueError
        For a matrix that is not 2-D, holds NaN or -inf (+inf when maximising), or has no
        assignment of finite total cost: scipy's errors.
    """
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"expected a matrix (2-d array), got a {c.ndim}-d array")
    if _by_hand(_worst_seconds(*c.shape)):
        start = time.thread_time()  # CPU time: a loaded machine does not inflate it
        try:
            return solve(c, maximize=maximize)
        finally:
            _charge(time.thread_time() - start)
    from scipy.optimize import linear_sum_assignment as scipy_lsa

    rows, cols = scipy_lsa(c, maximize=maximize)
    return rows, cols


def use_library() -> None:
    """Import scipy's solver now, so that every later problem goes to it: for a process
    that matches for long and answers within milliseconds (the live monitor), which
    should pay the import before its stream, not in the middle of it."""
    import scipy.optimize  # noqa: F401  (its presence in sys.modules is the switch)


def _by_hand(worst_s: float) -> bool:
    """Whether a problem that takes at most ``worst_s`` [s] by hand is solved by hand:
    while scipy's solver is not imported and it fits in what is left of
    :data:`BY_HAND_SECONDS`."""
    with _lock:
        return "scipy.optimize" not in sys.modules and _spent + worst_s <= BY_HAND_SECONDS


def _charge(seconds: float) -> None:
    """Count ``seconds`` spent by hand against the budget."""
    global _spent
    with _lock:
        _spent += seconds


def _worst_seconds(n: int, m: int) -> float:
    """An upper bound of the time of an (n, m) problem by hand [s]: with k = min(n, m)
    and l = max(n, m), augmentation r scans at most r rows' l columns, k (k + 1) / 2 x l
    inner steps in all."""
    k, length = min(n, m), max(n, m)
    return k * (k + 1) / 2 * length * _STEP_SECONDS + _CALL_SECONDS


def solve(cost: np.ndarray, maximize: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_sum_assignment` by hand, whatever the size (see the module)."""
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"expected a matrix (2-d array), got a {c.ndim}-d array")
    n, m = c.shape
    if n == 0 or m == 0:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    transpose = m < n
    work = c.T if transpose else c
    if maximize:
        work = -work
    if np.isnan(work).any() or np.isneginf(work).any():
        raise ValueError("matrix contains invalid numeric entries")
    rows_n, cols_n = work.shape
    matrix: list[list[float]] = work.tolist()
    col4row = _shortest_augmenting_paths(matrix, rows_n, cols_n)
    if col4row is None:
        raise ValueError("cost matrix is infeasible")
    assigned = np.asarray(col4row, dtype=np.intp)
    if transpose:
        order = np.argsort(assigned)
        return assigned[order], order.astype(np.intp)
    return np.arange(rows_n, dtype=np.intp), assigned


def _shortest_augmenting_paths(cost: list[list[float]], nr: int, nc: int
                               ) -> list[int] | None:
    """Each row's column (nr <= nc), or None when no finite assignment exists: row after
    row, the shortest augmenting path in the reduced costs, then the dual update and the
    augmentation (Crouse 2016, pp. 1685-1686, as scipy orders it)."""
    inf = math.inf
    u = [0.0] * nr
    v = [0.0] * nc
    path = [-1] * nc
    col4row = [-1] * nr
    row4col = [-1] * nc
    for cur in range(nr):
        shortest = [inf] * nc
        in_rows = [False] * nr
        in_cols = [False] * nc
        # filled in reverse: a constant cost matrix gives the identity (scipy #11602)
        remaining = list(range(nc - 1, -1, -1))
        num_remaining = nc
        min_val = 0.0
        i = cur
        sink = -1
        while sink == -1:
            index = -1
            lowest = inf
            in_rows[i] = True
            row = cost[i]
            ui = u[i]
            for it in range(num_remaining):
                j = remaining[it]
                r = min_val + row[j] - ui - v[j]
                if r < shortest[j]:
                    path[j] = i
                    shortest[j] = r
                s = shortest[j]
                # among equal lowest costs, prefer a free column: a new sink
                if s < lowest or (s == lowest and row4col[j] == -1):
                    lowest = s
                    index = it
            min_val = lowest
            if min_val == inf:
                return None
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            in_cols[j] = True
            num_remaining -= 1
            remaining[index] = remaining[num_remaining]
        u[cur] += min_val
        for k in range(nr):
            if in_rows[k] and k != cur:
                u[k] += min_val - shortest[col4row[k]]
        for k in range(nc):
            if in_cols[k]:
                v[k] -= min_val - shortest[k]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return col4row
