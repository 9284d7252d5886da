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
problems' work passes :data:`BY_HAND_BUDGET` (then the C implementation is faster and
the import pays). Either way the answer is scipy's: the tests compare the two on random,
tied and rectangular matrices.

Reference: D. F. Crouse, "On implementing 2D rectangular assignment algorithms", IEEE
Transactions on Aerospace and Electronic Systems 52(4), 2016, pp. 1679-1696.
"""

from __future__ import annotations

import math
import sys
import threading

import numpy as np

#: Work solved by hand in one process before scipy's solver is imported, in units of
#: :func:`_work` (about 20 ns each on a 2-core machine): about 0.05 s of Python, a tenth
#: of the import it saves.
BY_HAND_BUDGET = 2_500_000

#: A call's own overhead by hand, in the units of :func:`_work` (about 20 us).
_CALL_WORK = 1_000

_spent = 0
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
    if _by_hand(_work(*c.shape)):
        return solve(c, maximize=maximize)
    from scipy.optimize import linear_sum_assignment as scipy_lsa

    rows, cols = scipy_lsa(c, maximize=maximize)
    return rows, cols


def use_library() -> None:
    """Import scipy's solver now, so that every later problem goes to it: for a process
    that matches for long and answers within milliseconds (the live monitor), which
    should pay the import before its stream, not in the middle of it."""
    import scipy.optimize  # noqa: F401  (its presence in sys.modules is the switch)


def _by_hand(work: int) -> bool:
    """Whether a problem of ``work`` (:func:`_work`) is solved by hand: while scipy's
    solver is not imported and the process's work by hand stays within
    :data:`BY_HAND_BUDGET` (counted here)."""
    global _spent
    with _lock:
        if "scipy.optimize" in sys.modules or _spent + work > BY_HAND_BUDGET:
            return False
        _spent += work
        return True


def _work(n: int, m: int) -> int:
    """An upper bound of the inner steps of an (n, m) problem by hand (rows x columns x
    augmentations), plus the call's own overhead."""
    return n * m * min(n, m) + _CALL_WORK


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
