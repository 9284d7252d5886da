"""Multilateration (issue 17): against scipy.optimize.least_squares on random geometries,
the Cramér-Rao spread on a 4-anchor square, degenerate geometry, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from rtls_eval.exceptions import InputError
from rtls_eval.multilateration import multilaterate


def _scipy(r, a, dims, z, huber, x0):
    ok = ~np.isnan(r)

    def f(p):
        q = p if dims == 3 else np.r_[p, z]
        return np.linalg.norm(q[None, :] - a[ok], axis=1) - r[ok]

    return least_squares(f, x0, loss="huber" if np.isfinite(huber) else "linear",
                         f_scale=huber if np.isfinite(huber) else 1.0, xtol=1e-15,
                         ftol=1e-15, gtol=1e-15, max_nfev=10000).x


def _huber_cost(p, r, a, dims, z, c=0.15):
    ok = ~np.isnan(r)
    q = p if dims == 3 else np.r_[p, z]
    e = np.abs(np.linalg.norm(q[None, :] - a[ok], axis=1) - r[ok])
    return float(np.sum(np.where(e <= c, 0.5 * e * e, c * (e - 0.5 * c))))


@pytest.mark.parametrize("dims", [2, 3])
def test_equals_scipy_least_squares_huber_on_random_geometries(dims):
    rng = np.random.default_rng(dims)
    n, k = 60, 6
    for _ in range(3):
        # anchors high and low in 3D (anchors in one plane leave a mirror solution)
        a = np.c_[rng.uniform(0, 30, (k, 2)), rng.uniform(2, 6, k) if dims == 2
                  else np.tile([0.2, 6.0], k // 2)]
        truth = np.c_[rng.uniform(3, 27, (n, 2)), np.full(n, 1.2) if dims == 2
                      else rng.uniform(0.5, 2.0, n)]
        r = np.linalg.norm(truth[:, None, :] - a[None, :, :], axis=2)
        r += rng.normal(0, 0.05, r.shape)
        nlos = rng.random(r.shape) < 0.1
        r[nlos] += rng.uniform(0.5, 2.0)  # NLOS outliers
        r[rng.random(r.shape) < 0.1] = np.nan  # missing anchors
        fx = multilaterate(r, a, dims=dims, tag_z_m=1.2, huber_m=0.15)
        for i in range(n):
            if not fx.estimable[i]:
                assert np.sum(~np.isnan(r[i])) < dims + 1
                continue
            # a minimum of the same robust cost: scipy started there stays there
            ref = _scipy(r[i], a, dims, 1.2, 0.15, fx.position_m[i])
            np.testing.assert_allclose(fx.position_m[i], ref, atol=1e-6)
            # and no worse than the minimum scipy reaches from the true position (with NLOS
            # errors or weak vertical geometry the robust cost has several minima)
            seen = ~np.isnan(r[i])
            from_truth = _scipy(r[i], a, dims, 1.2, 0.15, truth[i, :dims] + 0.1)
            assert _huber_cost(fx.position_m[i], r[i], a, dims, 1.2) <= _huber_cost(
                from_truth, r[i], a, dims, 1.2) + 1e-10
            if seen.sum() >= dims + 2 and not nlos[i].any() and dims == 2:
                np.testing.assert_allclose(fx.position_m[i], from_truth, atol=1e-6)
        assert fx.converged[fx.estimable].all()


def test_recovers_positions_within_the_cramer_rao_spread():
    """4-anchor square, LOS noise sigma: the spread of the estimates at a point equals
    sigma^2 (H^T H)^-1 (the CRB of unbiased estimators with Gaussian ranges)."""
    rng = np.random.default_rng(7)
    a = np.array([[0.0, 0.0, 2.5], [20.0, 0.0, 2.5], [20.0, 20.0, 2.5], [0.0, 20.0, 2.5]])
    p = np.array([6.0, 11.0, 1.0])
    sigma, n = 0.05, 4000
    d = np.linalg.norm(p[None, :] - a, axis=1)
    r = d[None, :] + rng.normal(0, sigma, (n, 4))
    fx = multilaterate(r, a, tag_z_m=1.0, huber_m=np.inf)
    u = (p[None, :2] - a[:, :2]) / d[:, None]
    crb = sigma ** 2 * np.linalg.inv(u.T @ u)
    cov = np.cov(fx.position_m.T)
    np.testing.assert_allclose(cov, crb, rtol=0.1, atol=2e-5)
    np.testing.assert_allclose(fx.position_m.mean(axis=0), p[:2], atol=3e-3)
    np.testing.assert_allclose(fx.gdop[0], np.sqrt(np.trace(np.linalg.inv(u.T @ u))),
                               rtol=0.02)


def test_nlos_bias_is_bounded_by_the_huber_weights():
    a = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0], [10.0, -5.0]])
    p = np.array([8.0, 9.0])
    r = np.linalg.norm(p[None, :] - a, axis=1)
    r_nlos = r.copy()
    r_nlos[2] += 1.5
    robust = multilaterate(r_nlos[None, :], a, huber_m=0.1).position_m[0]
    plain = multilaterate(r_nlos[None, :], a, huber_m=np.inf).position_m[0]
    assert np.linalg.norm(robust - p) < 0.5 * np.linalg.norm(plain - p)


def test_degenerate_fixes_are_marked_never_a_crash():
    a = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])  # collinear
    fx = multilaterate([[5.0, 7.0, 15.0, 25.0]], a)
    assert list(fx.reason) == ["degenerate_geometry"] and np.isnan(fx.position_m).all()
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    fx = multilaterate([[5.0, 7.0, np.nan, np.nan], [np.nan] * 4], sq)
    assert list(fx.reason) == ["too_few_ranges"] * 2 and not fx.converged.any()
    with pytest.raises(InputError, match="negative range"):
        multilaterate([[-1.0, 2.0, 3.0, 4.0]], sq)
    with pytest.raises(InputError, match="3 range columns for 4 anchors"):
        multilaterate([[1.0, 2.0, 3.0]], sq)


def test_weights_equal_scipy_weighted_least_squares():
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(0, 20, (5, 2)), np.zeros(5)]
    p = np.array([7.0, 8.0, 0.0])
    r = np.linalg.norm(p[None, :] - a, axis=1) + rng.normal(0, 0.1, 5)
    w = rng.uniform(0.2, 1.0, 5)
    fx = multilaterate(r[None, :], a, weights=w[None, :], huber_m=np.inf)
    ref = least_squares(lambda q: np.sqrt(w) * (np.linalg.norm(np.r_[q, 0.0] - a, axis=1) - r),
                        p[:2] + 0.5, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    np.testing.assert_allclose(fx.position_m[0], ref, atol=1e-6)


def test_blocks_give_the_same_fixes(monkeypatch):
    import rtls_eval.multilateration as m

    rng = np.random.default_rng(9)
    a = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]])
    p = rng.uniform(2, 18, (500, 2))
    r = np.linalg.norm(p[:, None, :] - a[None], axis=2) + rng.normal(0, 0.05, (500, 4))
    r[::7, 1] = np.nan
    whole = multilaterate(r, a)
    monkeypatch.setattr(m, "BLOCK_FIXES", 64)
    parts = multilaterate(r, a)
    np.testing.assert_array_equal(whole.position_m, parts.position_m)
    np.testing.assert_array_equal(whole.gdop, parts.gdop)
    assert (whole.reason == parts.reason).all()
