"""Positions from time differences of arrival (TDoA): hyperbolic multilateration.

A TDoA system measures, for a pair of anchors (a, b), the difference of the tag's
distances to them, ``tdoa_m = |p - b| - |p - a|`` (a time difference times the speed of
light). A fix is a set of such differences over k anchor pairs; its position ``p``
minimises the robust cost ``sum_i w_i huber(|p - b_i| - |p - a_i| - d_i; huber_m)`` of
:mod:`rtls_eval.multilateration`, here by a Levenberg-Marquardt iteration with Huber
weights (IRLS), vectorised over fixes. The cost of one hyperbola pair is not convex, so
each fix is started from the centroid of its anchors and from each of its anchors moved a
quarter of the way to the centroid, and the lowest cost wins.

A 2D solve takes the tag height as known; a fix needs at least ``dims + 1`` differences
and anchor pairs that span the unknowns (else it is *not estimable*, with its reason).
GDOP is ``sqrt(trace((J^T J)^-1))`` with J the rows ``u_b - u_a`` of unit line-of-sight
vectors at the solution. The loss rules ("reject", "none", a Huber threshold) are those of
:func:`rtls_eval.multilateration.solve_fixes`, except that "reject" drops one difference per
fix and pass (the largest beyond the threshold): the differences of a fix share anchors, so
one NLOS difference moves every residual of its fix.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rtls_eval.exceptions import InputError
from rtls_eval.multilateration import (
    MAX_CONDITION,
    Fixes,
    Solver,
    anchor_positions,
    check_loss,
    robust_solve,
)

#: The speed of light [m/s]: ``tdoa_s`` times this is ``tdoa_m``.
SPEED_OF_LIGHT_M_S = 299_792_458.0

#: Reasons a TDoA fix is not estimated.
NOT_ESTIMABLE = ("too_few_tdoas", "degenerate_geometry")


def _geometry(p: np.ndarray, pairs: np.ndarray, anchors: np.ndarray, dims: int,
              tag_z_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The modelled differences |p - b| - |p - a| (n, k) and their Jacobian (n, k, dims)."""
    p3 = p if dims == 3 else np.concatenate([p, np.full((len(p), 1), tag_z_m)], axis=1)
    vb = p3[:, None, :] - anchors[pairs[:, 1]][None]
    va = p3[:, None, :] - anchors[pairs[:, 0]][None]
    db = np.maximum(np.linalg.norm(vb, axis=2), 1e-9)
    da = np.maximum(np.linalg.norm(va, axis=2), 1e-9)
    jac = (vb / db[..., None] - va / da[..., None])[..., :dims]
    return db - da, jac


def tdoa_residuals(position_m: np.ndarray, tdoa_m: Any, pairs: Any, anchors: Any, *,
                   dims: int = 2, tag_z_m: float = 0.0) -> np.ndarray:
    """(n, k) residuals ``|p - b| - |p - a| - d`` [m] (NaN where a fix has no difference
    of a pair, or no position)."""
    d, pr, a = _check(tdoa_m, pairs, anchors)
    p = np.asarray(position_m, dtype="float64").reshape(len(d), dims)
    model, _ = _geometry(np.nan_to_num(p), pr, a, dims, tag_z_m)
    return np.where(np.isnan(d) | np.isnan(p).any(axis=1)[:, None], np.nan, model - d)


def _check(tdoa_m: Any, pairs: Any, anchors: Any) -> tuple[np.ndarray, np.ndarray,
                                                           np.ndarray]:
    d = np.asarray(tdoa_m, dtype="float64")
    if d.ndim == 1:
        d = d[None, :]
    a = anchor_positions(anchors)
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if pr.shape[0] != d.shape[1]:
        raise InputError(f"{d.shape[1]} difference columns for {pr.shape[0]} anchor pairs",
                         field="tdoa_m")
    if pr.size and (pr.min() < 0 or pr.max() >= len(a) or bool(np.any(pr[:, 0] == pr[:, 1]))):
        raise InputError("an anchor pair names an unknown anchor, or one anchor twice",
                         field="anchor_b")
    return d, pr, a


def _cost(res: np.ndarray, w: np.ndarray, huber_m: float) -> np.ndarray:
    e = np.abs(res)
    if not np.isfinite(huber_m):  # least squares
        return (w * 0.5 * e * e).sum(axis=1)
    return (w * np.where(e <= huber_m, 0.5 * e * e, huber_m * e - 0.5 * huber_m ** 2)
            ).sum(axis=1)


def hyperbolic(tdoa_m: Any, pairs: Any, anchors: Any, *, dims: int = 2,
               tag_z_m: float = 0.0, weights: Any = None, huber_m: float = float("inf"),
               max_iter: int = 100, tol_m: float = 1e-7) -> Fixes:
    """Positions of n fixes from their differences (see the module notes).

    Parameters
    ----------
    tdoa_m
        (n, k) differences ``|p - b| - |p - a|`` [m] of the k anchor pairs; NaN where a
        fix has none for a pair.
    pairs
        (k, 2) anchor indices (a, b) of each pair.
    anchors
        (m, 2) or (m, 3) anchor positions [m].
    dims, tag_z_m, weights, huber_m, max_iter, tol_m
        As :func:`rtls_eval.multilateration.multilaterate`.

    Returns
    -------
    Fixes
        ``n_ranges`` counts the differences used.
    """
    if dims not in (2, 3):
        raise InputError(f"dims must be 2 or 3, got {dims!r}", field="dims")
    d, pr, a = _check(tdoa_m, pairs, anchors)
    n, k = d.shape
    w = np.ones_like(d) if weights is None else np.asarray(weights, dtype="float64")
    avail = ~np.isnan(d) & (w > 0)
    n_d = avail.sum(axis=1)
    reason = np.full(n, "", dtype=object)
    reason[n_d < dims + 1] = "too_few_tdoas"
    dd = np.where(avail, d, 0.0)
    ww = np.where(avail, w, 0.0)
    # the anchors of each fix: the starts
    used = np.zeros((n, len(a)), dtype=bool)
    for j in range(k):
        used[avail[:, j], pr[j, 0]] = True
        used[avail[:, j], pr[j, 1]] = True
    counts = np.maximum(used.sum(axis=1), 1)
    centroid = (used @ a) / counts[:, None]
    starts = [centroid[:, :dims]]
    for anchor in range(len(a)):
        s = centroid[:, :dims] + 0.75 * (a[anchor, :dims] - centroid[:, :dims])
        starts.append(np.where(used[:, anchor:anchor + 1], s, np.nan))
    best = np.full((n, dims), np.nan)
    best_cost = np.full(n, np.inf)
    best_conv = np.zeros(n, dtype=bool)
    iters = np.zeros(n, dtype=np.int64)
    ok = reason == ""
    for start in starts:
        run = ok & ~np.isnan(start).any(axis=1)
        if not run.any():
            continue
        idx = np.flatnonzero(run)
        p, c, conv, it = _levenberg_marquardt(start[idx], dd[idx], ww[idx], pr, a, dims,
                                              tag_z_m, huber_m, max_iter, tol_m)
        better = c < best_cost[idx]
        best[idx[better]] = p[better]
        best_cost[idx[better]] = c[better]
        best_conv[idx[better]] = conv[better]
        iters[idx] += it
    gdop = np.full(n, np.inf)
    idx = np.flatnonzero(ok & np.isfinite(best_cost))
    if idx.size:
        _, jac = _geometry(best[idx], pr, a, dims, tag_z_m)
        m = avail[idx].astype(float)
        hh = np.einsum("nk,nki,nkj->nij", m, jac, jac)
        ev = np.linalg.eigvalsh(hh)
        good = ev[:, 0] > ev[:, -1] / MAX_CONDITION
        inv = np.full_like(hh, np.nan)
        if good.any():
            inv[good] = np.linalg.inv(hh[good])
        gdop[idx[good]] = np.sqrt(np.trace(inv[good], axis1=1, axis2=2))
        reason[idx[~good]] = "degenerate_geometry"
    est = reason == ""
    best[~est] = np.nan
    best_conv[~est] = False
    return Fixes(position_m=best, gdop=gdop, iterations=iters, converged=best_conv,
                 reason=reason.astype(str), n_ranges=n_d)


def _levenberg_marquardt(p: np.ndarray, d: np.ndarray, w: np.ndarray, pairs: np.ndarray,
                         a: np.ndarray, dims: int, tag_z_m: float, huber_m: float,
                         max_iter: int, tol_m: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Damped Gauss-Newton with Huber (IRLS) weights from ``p``; returns the positions,
    their costs, whether each converged and the iterations used."""
    n = len(p)
    p = p.copy()
    lam = np.full(n, 1e-3)
    model, jac = _geometry(p, pairs, a, dims, tag_z_m)
    res = np.where(w > 0, model - d, 0.0)
    cost = _cost(res, w, huber_m)
    conv = np.zeros(n, dtype=bool)
    it = np.zeros(n, dtype=np.int64)
    eye = np.eye(dims)[None]
    for _ in range(max_iter):
        active = ~conv
        if not active.any():
            break
        e = np.abs(res)
        hw = w * np.where(e <= huber_m, 1.0, huber_m / np.maximum(e, 1e-300))
        h = np.einsum("nk,nki,nkj->nij", hw, jac, jac)
        g = np.einsum("nk,nki->ni", hw * res, jac)
        diag = np.diagonal(h, axis1=1, axis2=2)[:, :, None] * eye
        step = np.linalg.solve(h + lam[:, None, None] * (diag + 1e-12 * eye), g[..., None]
                               )[..., 0]
        step[~active] = 0.0
        trial = p - step
        m_t, j_t = _geometry(trial, pairs, a, dims, tag_z_m)
        r_t = np.where(w > 0, m_t - d, 0.0)
        c_t = _cost(r_t, w, huber_m)
        take = active & (c_t <= cost)
        p[take], res[take], jac[take], cost[take] = trial[take], r_t[take], j_t[take], c_t[take]
        lam = np.where(take, np.maximum(lam / 3.0, 1e-12), lam * 4.0)
        it[active] += 1
        size = np.linalg.norm(step, axis=1)
        conv |= active & ((take & (size < tol_m)) | (lam > 1e12))
    return p, cost, conv, it


def solve_tdoa_fixes(tdoa_m: Any, pairs: Any, anchors: Any, *, dims: int = 2,
                     tag_z_m: float = 0.0, weights: Any = None,
                     huber_m: float | str = "reject") -> tuple[Fixes, Fixes, Solver]:
    """TDoA fixes under the chosen loss (the rules of
    :func:`rtls_eval.multilateration.solve_fixes`), their plain least-squares solution and
    the :class:`~rtls_eval.multilateration.Solver`."""
    check_loss(huber_m)
    d, pr, a = _check(tdoa_m, pairs, anchors)

    def solve(kept: np.ndarray, threshold_m: float) -> Fixes:
        return hyperbolic(kept, pr, a, dims=dims, tag_z_m=tag_z_m, weights=weights,
                          huber_m=threshold_m)

    def residuals(position_m: np.ndarray, kept: np.ndarray) -> np.ndarray:
        return tdoa_residuals(position_m, kept, pr, a, dims=dims, tag_z_m=tag_z_m)

    return robust_solve(d, huber_m, solve, residuals, min_kept=dims + 1, worst_only=True,
                        passes=max(1, d.shape[1] - dims - 1))
