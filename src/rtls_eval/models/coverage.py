"""Parameter recovery: how often the reported 95% intervals cover the generating model.

Campaign-sized samples are drawn from a Gamma model either iid or *correlated* — a Gaussian
copula of an AR(1) latent process per GT point (magnitudes ``F^-1(Phi(z_t))``), the way a
person standing still at 50 Hz produces errors — and the interval of
:func:`~rtls_eval.models.bootstrap.bootstrap_gamma` is checked against the true alpha and
beta. With the matching interval (iid for iid draws, block for correlated ones: GT-point
blocks for a static campaign and time batches for a walk, as the pipeline chooses) the
coverage should be close to the nominal 95%.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import special

from rtls_eval.models.bootstrap import bootstrap_gamma


@dataclass(frozen=True)
class Coverage:
    """Fraction of seeds whose interval covered the true shape and scale."""

    shape: float
    scale: float
    seeds: int
    method: str
    correlated: bool


def draw(shape: float, scale: float, n_points: int, n_per_point: int, *,
         correlated: bool, rng: np.random.Generator, phi: float = 0.96) -> np.ndarray:
    """One campaign's errors: ``n_points`` blocks of ``n_per_point`` values."""
    n = n_points * n_per_point
    if not correlated:
        return rng.gamma(shape, scale, n)
    e = rng.standard_normal((n_points, n_per_point))
    e[:, 1:] *= np.sqrt(1 - phi * phi)  # z_0 ~ N(0, 1): stationary, unit variance
    from scipy import signal  # imported where used (scipy.signal takes 0.1 s)

    z = signal.lfilter([1.0], [1.0, -phi], e, axis=1)
    nodes, quantiles = _normal_score_quantiles(shape)
    return np.interp(z.ravel(), nodes, quantiles) * scale


#: Normal scores of the tabulated Gamma quantile function (|z| beyond 8.2: p < 1e-16).
_Z_NODES = np.linspace(-8.2, 8.2, 32_769)


@functools.lru_cache(maxsize=16)
def _normal_score_quantiles(shape: float) -> tuple[np.ndarray, np.ndarray]:
    """The unit-scale Gamma quantile ``F^-1(Phi(z))`` tabulated at :data:`_Z_NODES`: a
    smooth function of z, which linear interpolation between the nodes gives to 3e-6
    relative at worst (in the far lower tail; the exact ``gammaincinv`` of every value cost
    most of a coverage run)."""
    return _Z_NODES, np.asarray(special.gammaincinv(shape, special.ndtr(_Z_NODES)))


def coverage(shape: float, scale: float, n_points: int, n_per_point: int, *, seeds: int = 200,
             correlated: bool = False, method: str = "iid", n_resamples: int = 1000,
             blocks: str = "auto", seed: int = 0) -> Coverage:
    """Coverage of the 95% intervals over ``seeds`` simulated campaigns.

    ``blocks`` chooses the blocks of the block method: "point" (GT points), "time" (the
    series in time order), or "auto": points when there are several, as the pipeline does
    for static configurations, else time.
    """
    if blocks == "auto":
        blocks = "point" if n_points > 1 else "time"
    hit_a = hit_b = 0
    root = np.random.default_rng(seed)
    for _ in range(seeds):  # loop over simulated campaigns
        rng = np.random.default_rng(root.integers(2**63))
        x = draw(shape, scale, n_points, n_per_point, correlated=correlated, rng=rng)
        b = None
        if method == "block" and blocks == "point":
            b = np.repeat(np.arange(n_points), n_per_point)
        ci = bootstrap_gamma(x, blocks=b, method=method, n_resamples=n_resamples, rng=rng)
        hit_a += ci.shape[0] <= shape <= ci.shape[1]
        hit_b += ci.scale[0] <= scale <= ci.scale[1]
    return Coverage(hit_a / seeds, hit_b / seeds, seeds, method, correlated)
