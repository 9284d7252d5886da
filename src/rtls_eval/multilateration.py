"""Positions from ranges to anchors: robust multilateration, vectorised over fixes.

Anchor-based UWB systems log ranges (tag-to-anchor distances), not positions. Each fix is
a set of ranges ``r_i`` to anchors ``a_i`` (2D or 3D, heights known); its position ``p``
minimises the robust cost

    sum_i w_i * huber(|p - a_i| - r_i; huber_m),   huber(e; c) = e^2/2 if |e| <= c
                                                                  else c|e| - c^2/2

by iteratively reweighted Gauss-Newton (IRLS: Huber weights ``min(1, c/|e|)`` times the
optional per-range quality weights ``w_i``), started from the linearised least-squares
solution (differences of squared ranges) and stopped when the step is below ``tol_m`` or
after ``max_iter`` iterations (``converged`` says which). With weights 1 this is the
minimum ``scipy.optimize.least_squares(loss="huber", f_scale=huber_m)`` finds.

A 2D solve takes the tag height as known (``tag_z_m``, default 0) and estimates x, y; a 3D
solve estimates x, y, z. A fix is *not estimable* (NaN, with its reason) when it has fewer
ranges than unknowns + 1, or its anchors do not span the unknowns (collinear anchors in 2D,
coplanar in 3D): such fixes have two or more exact solutions and a position would be a
guess. GDOP per fix is ``sqrt(trace((H^T H)^-1))`` with H the unit line-of-sight vectors at
the solution (in the solved dimensions).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rtls_eval.exceptions import InputError

#: Reasons a fix is not estimated.
NOT_ESTIMABLE = ("too_few_ranges", "degenerate_geometry")

#: Fixes solved at once (larger problems are solved in blocks of this many).
BLOCK_FIXES = 32_768

#: Iterations with Newton steps before IRLS steps only (a Newton step may cycle between
#: two inlier sets at a kink of the cost; an IRLS step cannot).
NEWTON_ITERATIONS = 30

#: Largest condition number of the linearised system of an estimable fix.
MAX_CONDITION = 1e8

#: The median absolute deviation of a Gaussian times this is its sd.
MAD_TO_SD = 1.4826
#: ``huber_m = "reject"`` (the default) drops ranges whose least-squares residual is
#: farther than this many robust sds from the median residual ...
REJECT_SD = 4.0
#: ... in at most this many passes (each re-solves by least squares).
REJECT_PASSES = 2
#: What ``huber_m`` may say besides a Huber threshold in metres.
HUBER_RULES: tuple[str, ...] = ("reject", "none")


@dataclass(frozen=True)
class Solver:
    """The loss a range log's fixes were solved with, and why (results.json, Table 3).

    Attributes
    ----------
    loss
        "linear" (least squares) or "huber".
    rule
        "reject" (the default: least squares after dropping ranges whose least-squares
        residual is more than :data:`REJECT_SD` robust sds from the median residual),
        "none" (least squares) or "given" (Huber with the given threshold).
    threshold_m
        The rejection threshold (``REJECT_SD`` times ``residual_scale_m``) or the Huber
        threshold [m]; None for least squares.
    residual_scale_m
        The robust scale of the least-squares range residuals of the log: ``MAD_TO_SD``
        times their median absolute deviation [m] (NaN without ranges).
    rejected_ranges
        Ranges dropped by the rejection (their fixes are still solved from the rest).
    mean_shift_m
        Mean distance between a fix's position and its plain least-squares one [m].
    """

    loss: str
    rule: str
    threshold_m: float | None
    residual_scale_m: float = float("nan")
    rejected_ranges: int = 0
    mean_shift_m: float = 0.0

    def describe(self) -> str:
        """One line for the notes."""
        moved = f"; fixes moved {100 * self.mean_shift_m:.2g} cm on average from least squares"
        if self.rule == "none":
            return "solver: least squares (huber_m = \"none\")"
        if self.rule == "reject":
            return (f"solver: least squares after rejecting {self.rejected_ranges:,} range(s) "
                    f"beyond {REJECT_SD:g} robust sd ({self.threshold_m or 0:.3g} m) of the "
                    "least-squares residuals (huber_m = \"reject\", the default)" + moved)
        return f"solver: Huber loss, threshold {self.threshold_m or 0:.3g} m (given)" + moved

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        d = dataclasses.asdict(self)
        return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}


def range_residuals(position_m: np.ndarray, ranges: Any, anchors: Any, *, dims: int = 2,
                    tag_z_m: float = 0.0) -> np.ndarray:
    """(n, k) residuals ``|p - a_i| - r_i`` [m] of fixes at ``position_m`` (NaN where a fix
    has no range to an anchor or no position)."""
    r, a, _ = _check(ranges, anchors, None)
    zoff = np.zeros(len(a)) if dims == 3 else (tag_z_m - a[:, 2])
    p = np.asarray(position_m, dtype="float64").reshape(len(r), dims)
    _, res, _ = _residuals(np.nan_to_num(p), np.nan_to_num(r), a, dims, zoff)
    return np.where(np.isnan(r) | np.isnan(p).any(axis=1)[:, None], np.nan, res)


def robust_scale(residuals: np.ndarray) -> float:
    """``MAD_TO_SD`` times the median absolute deviation of the finite residuals [m]."""
    e = np.asarray(residuals, dtype="float64")
    e = e[np.isfinite(e)]
    if not e.size:
        return float("nan")
    return float(MAD_TO_SD * np.median(np.abs(e - np.median(e))))


def solve_fixes(ranges: Any, anchors: Any, *, dims: int = 2, tag_z_m: float = 0.0,
                weights: Any = None, huber_m: float | str = "reject"
                ) -> tuple[Fixes, Fixes, Solver]:
    """Fixes under the chosen loss, their plain least-squares solution, and the
    :class:`Solver`.

    ``huber_m``: "reject" (the default) solves by least squares, drops the ranges whose
    residual is more than :data:`REJECT_SD` robust sds (``MAD_TO_SD`` times the median
    absolute deviation of all the log's residuals) from the median residual, and solves
    again (at most :data:`REJECT_PASSES` times; a fix keeps at least ``dims + 1`` ranges).
    Per-anchor biases of tens of centimetres are then averaged as least squares averages
    them, and NLOS excesses of a metre or more are dropped. A number is a Huber threshold
    [m]; "none" (or inf) is least squares.

    Raises
    ------
    InputError
        A ``huber_m`` that is neither a positive number nor "reject" / "none", and what
        :func:`multilaterate` raises.
    """
    check_loss(huber_m)
    r, a, _ = _check(ranges, anchors, weights)

    def solve(kept: np.ndarray, threshold_m: float) -> Fixes:
        return multilaterate(kept, a, dims=dims, tag_z_m=tag_z_m, weights=weights,
                             huber_m=threshold_m)

    def residuals(position_m: np.ndarray, kept: np.ndarray) -> np.ndarray:
        return range_residuals(position_m, kept, a, dims=dims, tag_z_m=tag_z_m)

    return robust_solve(r, huber_m, solve, residuals, min_kept=dims + 1)


def check_loss(huber_m: float | str) -> None:
    """Refuse a ``huber_m`` that is neither a positive threshold [m] nor one of
    :data:`HUBER_RULES`.

    Raises
    ------
    InputError
        Naming the allowed values.
    """
    if isinstance(huber_m, str):
        if huber_m not in HUBER_RULES:
            raise InputError(f"huber_m must be a Huber threshold in metres, \"reject\" (the "
                             f"default) or \"none\"; got {huber_m!r}", field="huber_m")
    elif isinstance(huber_m, bool) or not huber_m > 0:
        raise InputError(f"huber_m must be a positive threshold [m], got {huber_m!r}",
                         field="huber_m")


def robust_solve(values: np.ndarray, huber_m: float | str,
                 solve: Callable[[np.ndarray, float], Fixes],
                 residuals: Callable[[np.ndarray, np.ndarray], np.ndarray], *,
                 min_kept: int, worst_only: bool = False, passes: int = REJECT_PASSES
                 ) -> tuple[Fixes, Fixes, Solver]:
    """The loss rule of :func:`solve_fixes` for any measurement model: ``solve(values,
    threshold)`` solves every fix (NaN: no measurement; threshold inf: least squares) and
    ``residuals(positions, values)`` gives the (n, k) residuals [m]. ``min_kept``: the
    measurements a fix keeps through the rejection. ``worst_only``: each pass drops only
    a fix's largest residual beyond the threshold (for measurements that share an anchor,
    as time differences do, where one outlier moves every residual of its fix), in up to
    ``passes`` passes."""
    plain = solve(values, float("inf"))
    scale = robust_scale(residuals(plain.position_m, values))
    if huber_m == "none" or huber_m == float("inf"):
        return plain, plain, Solver("linear", "none", None, scale)
    if huber_m == "reject":
        threshold = REJECT_SD * scale
        current, kept = plain, values.copy()
        rejected = np.zeros(values.shape, dtype=bool)
        for _ in range(passes if threshold == threshold else 0):
            res = residuals(current.position_m, kept)
            dev = np.abs(res - np.nanmedian(res))
            bad = dev > threshold
            if worst_only:
                worst = np.zeros_like(bad)
                rows = np.flatnonzero(bad.any(axis=1))
                worst[rows, np.nanargmax(np.where(bad[rows], dev[rows], -1.0), axis=1)] = True
                bad = worst
            left = (~np.isnan(kept) & ~bad).sum(axis=1)
            bad[left < min_kept] = False  # a fix keeps enough measurements to be solved
            if not bad.any():
                break
            kept[bad] = np.nan
            rejected |= bad
            current = solve(kept, float("inf"))
        return current, plain, Solver("linear", "reject", threshold, scale,
                                      int(rejected.sum()), _mean_shift(current, plain))
    robust = solve(values, float(huber_m))
    return robust, plain, Solver("huber", "given", float(huber_m), scale, 0,
                                 _mean_shift(robust, plain))


def _mean_shift(fixes: Fixes, plain: Fixes) -> float:
    """Mean distance between the positions of two solutions of the same fixes [m]."""
    both = fixes.estimable & plain.estimable
    if not both.any():
        return 0.0
    return float(np.mean(np.linalg.norm(fixes.position_m[both] - plain.position_m[both],
                                        axis=1)))



@dataclass(frozen=True)
class Fixes:
    """Multilateration results of n fixes.

    Attributes
    ----------
    position_m
        (n, 2) or (n, 3) positions [m]; NaN rows for fixes not estimated.
    gdop
        (n,) geometric dilution of precision (dimensionless; inf when degenerate).
    iterations
        (n,) Gauss-Newton iterations used.
    converged
        (n,) the last step was below ``tol_m`` (False also for fixes not estimated).
    reason
        (n,) "" for estimated fixes, else one of :data:`NOT_ESTIMABLE`.
    n_ranges
        (n,) ranges used.
    """

    position_m: np.ndarray
    gdop: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    reason: np.ndarray
    n_ranges: np.ndarray

    @property
    def estimable(self) -> np.ndarray:
        """(n,) whether each fix has a position."""
        return self.reason == ""


def anchor_positions(anchors: Any) -> np.ndarray:
    """Anchor positions as (k, 3) [m] (z 0 for (k, 2) input).

    Raises
    ------
    InputError
        Not a (k, 2) or (k, 3) array.
    """
    a = np.asarray(anchors, dtype="float64")
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise InputError(f"anchors must be (k, 2) or (k, 3) positions [m], got shape {a.shape}",
                         field="anchors")
    return np.c_[a, np.zeros(len(a))] if a.shape[1] == 2 else a


def _check(ranges: Any, anchors: Any, weights: Any) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]:
    r = np.asarray(ranges, dtype="float64")
    if r.ndim == 1:
        r = r[None, :]
    a = anchor_positions(anchors)
    if r.shape[1] != len(a):
        raise InputError(f"{r.shape[1]} range columns for {len(a)} anchors", field="ranges")
    if bool(np.any(r < 0)):
        raise InputError("negative range", field="range_m")
    w = np.ones_like(r) if weights is None else np.asarray(weights, dtype="float64")
    if w.shape != r.shape:
        raise InputError(f"weights of shape {w.shape} for ranges of shape {r.shape}",
                         field="quality")
    if bool(np.any(w < 0)):
        raise InputError("negative range weight", field="quality")
    return r, a, w


def multilaterate(ranges: Any, anchors: Any, *, dims: int = 2, tag_z_m: float = 0.0,
                  weights: Any = None, huber_m: float = 0.15, max_iter: int = 100,
                  tol_m: float = 1e-7, start: Any = None, step_cap_m: float | None = None,
                  min_ranges: int | None = None) -> Fixes:
    """Positions of n fixes from their ranges (see the module notes).

    Parameters
    ----------
    ranges
        (n, k) ranges [m] to the k anchors; NaN where an anchor has no range in a fix.
    anchors
        (k, 2) or (k, 3) anchor positions [m] (z 0 when 2D).
    dims
        2 (x, y with the tag height ``tag_z_m`` known) or 3 (x, y, z).
    tag_z_m
        Tag height of a 2D solve [m].
    weights
        (n, k) per-range quality weights (>= 0), or None.
    huber_m
        Huber threshold [m] (inf: ordinary least squares).
    max_iter, tol_m
        Iteration cap and the step [m] below which a fix has converged.
    start
        (n, dims) start positions [m] instead of the linearised solution (NaN rows: not
        estimated).
    step_cap_m
        Largest Gauss-Newton step [m] (None: no cap). A step that raises the robust cost
        is halved until it does not, so the cost never increases.
    min_ranges
        Fewest ranges of an estimated fix (default ``dims + 1``). Fewer are only
        meaningful with a ``start`` that has chosen between the mirror solutions (the LGV
        localizers' geometry does).

    Returns
    -------
    Fixes

    Raises
    ------
    InputError
        Shapes that do not fit, negative ranges or weights, dims not 2 or 3.
    """
    if dims not in (2, 3):
        raise InputError(f"dims must be 2 or 3, got {dims!r}", field="dims")
    r, a, w = _check(ranges, anchors, weights)
    n, k = r.shape
    if n > BLOCK_FIXES:  # blocks that stay in cache; the fixes are independent
        st = None if start is None else np.asarray(start, dtype="float64").reshape(n, dims)
        parts = [multilaterate(r[i:i + BLOCK_FIXES], a, dims=dims, tag_z_m=tag_z_m,
                               weights=w[i:i + BLOCK_FIXES], huber_m=huber_m,
                               max_iter=max_iter, tol_m=tol_m,
                               start=None if st is None else st[i:i + BLOCK_FIXES],
                               step_cap_m=step_cap_m, min_ranges=min_ranges)
                 for i in range(0, n, BLOCK_FIXES)]
        return Fixes(*(np.concatenate([getattr(f, fld.name) for f in parts])
                       for fld in dataclasses.fields(Fixes)))
    avail = ~np.isnan(r) & (w > 0)
    n_r = avail.sum(axis=1)
    reason = np.full(n, "", dtype=object)
    reason[n_r < (dims + 1 if min_ranges is None else min_ranges)] = "too_few_ranges"
    rr = np.where(avail, r, 0.0)
    ww = np.where(avail, w, 0.0)
    zoff = np.zeros(k) if dims == 3 else (tag_z_m - a[:, 2])  # known vertical offsets
    if start is None:
        p, cond = _linear_start(rr, avail, a, dims, zoff)
        reason[(reason == "") & ~(cond < MAX_CONDITION)] = "degenerate_geometry"
    else:
        p = np.asarray(start, dtype="float64").reshape(n, dims).copy()
        reason[(reason == "") & np.isnan(p).any(axis=1)] = "degenerate_geometry"
    ok = reason == ""
    p[~ok] = 0.0
    iters = np.zeros(n, dtype=np.int64)
    conv = np.zeros(n, dtype=bool)
    best = p.copy()
    c_best = _cost(p, rr, ww, a, dims, zoff, huber_m)
    eye = np.eye(dims) * 1e-12
    # the active fixes, compacted: their rows of every array (gathered once, shrunk as
    # fixes converge)
    idx = np.flatnonzero(ok)
    q, r_a, w_a, c_a = p[idx], rr[idx], ww[idx], c_best[idx]
    dist, res, u = _residuals(q, r_a, a, dims, zoff)
    for it in range(max_iter):
        if not idx.size:
            break
        abs_res = np.abs(res)
        inlier = abs_res <= huber_m
        hw = np.where(inlier, 1.0, huber_m / np.maximum(abs_res, 1e-300))
        wt = w_a * hw
        g = ((wt * res)[..., None] * u).sum(axis=1)  # the gradient of the robust cost
        # Newton step on the exact Hessian of the Huber cost: the inliers' u u^T plus every
        # range's curvature psi(e) (I - u u^T) / d (psi = e inside the threshold, +-c
        # outside), i.e. sum_k (inl w - psi) u u^T + (sum_k psi) I; where it is not
        # positive definite, the IRLS (majorise-minimise) step
        psi = w_a * np.clip(res, -huber_m, huber_m) / dist  # no inf * 0 when huber_m = inf
        h_newton = _weighted_outer(w_a * inlier - psi, u) + psi.sum(axis=1)[
            :, None, None] * np.eye(dims)[None]
        lo, hi = _eig_bounds(h_newton)
        pd_ok = (lo > 1e-9 * np.maximum(hi, 1e-300)) & (it < NEWTON_ITERATIONS)
        h = np.where(pd_ok[:, None, None], h_newton + eye, _weighted_outer(wt, u) + eye)
        step = np.nan_to_num(_solve(h, g))
        if step_cap_m is not None:
            norm = np.linalg.norm(step, axis=1)
            step *= np.minimum(1.0, step_cap_m / np.maximum(norm, 1e-300))[:, None]
        # backtracking: halve a step that raises the robust cost, so it never increases
        trial = q - step
        d_t, res_t, u_t = _residuals(trial, r_a, a, dims, zoff)
        c = _huber(res_t, w_a, huber_m)
        for _half in range(30):
            worse = np.flatnonzero(c > c_a)
            if not worse.size:
                break
            step[worse] *= 0.5
            trial[worse] = q[worse] - step[worse]
            d_t[worse], res_t[worse], u_t[worse] = _residuals(trial[worse], r_a[worse], a,
                                                              dims, zoff)
            c[worse] = _huber(res_t[worse], w_a[worse], huber_m)
        keep = c <= c_a
        step[~keep] = 0.0
        q = np.where(keep[:, None], trial, q)
        # the residuals of the accepted points serve the next iteration
        dist = np.where(keep[:, None], d_t, dist)
        res = np.where(keep[:, None], res_t, res)
        u = np.where(keep[:, None, None], u_t, u)
        c_new = np.where(keep, c, c_a)
        iters[idx] += 1
        norm = np.linalg.norm(step, axis=1)
        # converged: the step is below tol_m, or the cost no longer changes (a Newton step
        # cycling at a kink of the Huber cost moves the point by less than it matters)
        stalled = np.abs(c_a - c_new) <= 1e-13 * np.maximum(c_a, 1e-12)
        done = (norm < tol_m) | (stalled & (norm < 1e3 * tol_m))
        c_a = c_new
        if done.any() or it == max_iter - 1:
            best[idx] = q
            c_best[idx] = c_a
            conv[idx[done]] = True
            left = ~done
            idx, q, r_a, w_a, c_a = idx[left], q[left], r_a[left], w_a[left], c_a[left]
            dist, res, u = dist[left], res[left], u[left]
    slow = np.flatnonzero(ok & ~conv)
    for i in slow.tolist():  # the few fixes still moving at the cap: scipy's trust region
        best[i], conv[i] = _polish(best[i], rr[i], ww[i], a, dims, zoff, huber_m, tol_m)
    out = best
    gdop = np.full(n, np.inf)
    if ok.any():
        idx = np.flatnonzero(ok)
        _, _, u = _residuals(out[idx], rr[idx], a, dims, zoff)
        m = avail[idx].astype(float)
        hh = np.einsum("nk,nki,nkj->nij", m, u, u)
        det_ok = _cond(hh) < MAX_CONDITION
        if det_ok.any():
            inv = np.linalg.inv(hh[det_ok])
            gdop[idx[det_ok]] = np.sqrt(np.trace(inv, axis1=1, axis2=2))
    out[~ok] = np.nan
    conv[~ok] = False
    return Fixes(position_m=out, gdop=gdop, iterations=iters, converged=conv,
                 reason=reason.astype(str), n_ranges=n_r)


def _weighted_outer(w: np.ndarray, u: np.ndarray) -> np.ndarray:
    """sum_k w[n, k] u[n, k] u[n, k]^T as (n, d, d) (2D written out: the common case)."""
    if u.shape[2] != 2:
        return np.einsum("nk,nki,nkj->nij", w, u, u)
    ux, uy = u[..., 0], u[..., 1]
    wx = w * ux
    hxx = (wx * ux).sum(axis=1)
    hxy = (wx * uy).sum(axis=1)
    hyy = (w * uy * uy).sum(axis=1)
    return np.stack([np.stack([hxx, hxy], axis=1), np.stack([hxy, hyy], axis=1)], axis=1)


def _eig_bounds(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest eigenvalues of stacked symmetric matrices."""
    if h.shape[1] == 2:
        a, b, c = h[:, 0, 0], h[:, 0, 1], h[:, 1, 1]
        mid, rad = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
        return mid - rad, mid + rad
    w = np.linalg.eigvalsh(h)
    return w[:, 0], w[:, -1]


def _solve(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """h^-1 g for stacked (n, d, d) and (n, d) (2D by Cramer's rule)."""
    if h.shape[1] == 2:
        a, b, c = h[:, 0, 0], h[:, 0, 1], h[:, 1, 1]
        det = a * c - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([(c * g[:, 0] - b * g[:, 1]) / det,
                             (a * g[:, 1] - b * g[:, 0]) / det], axis=1)
    return np.asarray(np.linalg.solve(h, g[..., None])[..., 0])


def _cond(h: np.ndarray) -> np.ndarray:
    """Condition numbers of stacked symmetric positive semi-definite matrices (eigenvalues,
    cheaper than the SVD of numpy.linalg.cond; inf when singular)."""
    if not len(h):
        return np.empty(0)
    lo, hi = _eig_bounds(h)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(lo > 0, hi / lo, np.inf)
    return np.where(np.isfinite(c), c, np.inf)


def _polish(p: np.ndarray, rr: np.ndarray, ww: np.ndarray, a: np.ndarray, dims: int,
            zoff: np.ndarray, huber_m: float, tol_m: float) -> tuple[np.ndarray, bool]:
    """One fix minimised by scipy.optimize.least_squares (trust region, the same robust
    cost) from ``p``: for fixes whose IRLS zig-zags at a kink of the Huber cost."""
    use = ww > 0
    sw = np.sqrt(ww[use])

    def f(q: np.ndarray) -> np.ndarray:
        _, res, _ = _residuals(q[None, :], rr[None, use], a[use], dims, zoff[use])
        return np.asarray(sw * res[0])

    def _jacobian(q: np.ndarray) -> np.ndarray:
        _, _, u = _residuals(q[None, :], rr[None, use], a[use], dims, zoff[use])
        return np.asarray(sw[:, None] * u[0])

    from scipy.optimize import least_squares  # imported where used (0.25-0.5 s)

    robust = bool(np.isfinite(huber_m))
    sol = least_squares(f, p, jac=lambda q: _jacobian(q), loss="huber" if robust else
                        "linear", f_scale=huber_m if robust else 1.0, method="lm" if not robust
                        else "trf", xtol=1e-12, ftol=1e-14, gtol=1e-14, max_nfev=500)
    return sol.x, bool(sol.status > 0)


def _residuals(p: np.ndarray, rr: np.ndarray, a: np.ndarray, dims: int, zoff: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted ranges, residuals (predicted - measured) and the Jacobian rows (unit
    vectors in the solved dimensions) of positions ``p`` (n, dims)."""
    diff = p[:, None, :dims] - a[None, :, :dims]  # (n, k, dims)
    if dims == 2:
        dist = np.sqrt((diff ** 2).sum(axis=2) + zoff[None, :] ** 2)
    else:
        dist = np.sqrt((diff ** 2).sum(axis=2))
    dist = np.maximum(dist, 1e-12)
    return dist, dist - rr, diff / dist[..., None]


def _cost(p: np.ndarray, rr: np.ndarray, ww: np.ndarray, a: np.ndarray, dims: int,
          zoff: np.ndarray, huber_m: float) -> np.ndarray:
    """The robust cost of each fix at ``p``."""
    _, res, _ = _residuals(p, rr, a, dims, zoff)
    return _huber(res, ww, huber_m)


def _huber(res: np.ndarray, ww: np.ndarray, huber_m: float) -> np.ndarray:
    """sum_k w_k huber(res_k) per fix."""
    e = np.abs(res)
    rho = np.where(e <= huber_m, 0.5 * e * e, huber_m * (e - 0.5 * huber_m))
    return np.asarray((ww * rho).sum(axis=1))


def _linear_start(rr: np.ndarray, avail: np.ndarray, a: np.ndarray, dims: int,
                  zoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linearised least squares: with s_i = r_i^2 - zoff_i^2 - |a_i|^2 (2D) the equations
    -2 a_i . p + |p|^2 = s_i differ from their mean by a linear system in p. Returns the
    start positions and each system's condition number (inf: not estimable)."""
    n = rr.shape[0]
    m = avail.astype(float)
    cnt = np.maximum(m.sum(axis=1), 1.0)
    ad = a[:, :dims]
    s = rr ** 2 - (zoff ** 2)[None, :] - (ad ** 2).sum(axis=1)[None, :]
    s_mean = (m * s).sum(axis=1) / cnt
    a_mean = (m[..., None] * ad[None, :, :]).sum(axis=1) / cnt[:, None]  # (n, dims)
    rows = -2.0 * (ad[None, :, :] - a_mean[:, None, :]) * m[..., None]  # (n, k, dims)
    rhs = (s - s_mean[:, None]) * m
    ata = np.einsum("nki,nkj->nij", rows, rows)
    atb = np.einsum("nki,nk->ni", rows, rhs)
    cond = _cond(ata)
    good = cond < MAX_CONDITION
    p = np.full((n, dims), np.nan)
    if good.any():
        p[good] = np.linalg.solve(ata[good], atb[good][..., None])[..., 0]
    return p, cond
