"""Seeded simulation of P410 ranging rounds around an LGV (the paper's section 3-5 setting).

The vehicle is the frame of :class:`~rtls_eval.lgv.geometry.LGVGeometry`. Obstacles, in
that frame [m]: the mast at the back, around AN1 and AN2, and the two forks behind it
(taller than the vehicle, paper section 3). A path from an anchor to the target is NLOS
when it runs more than ``mast_clearance_m`` inside the mast or crosses a fork.

- LOS: range = true + N(0, sigma_los); vPeak high, decreasing slowly with distance.
- NLOS: usually a bias of about a metre (positive 80% of the time), sometimes accurate
  (``p_nlos_accurate``: the paper's [-2, -2] case, accurate ranges with low vPeak); vPeak
  low; AN1/AN2 replies missing more often.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from rtls_eval.lgv.geometry import LGVGeometry

#: Obstacles as axis-aligned rectangles (x0, x1, y0, y1) [m] in the vehicle frame.
MAST = (-0.52, 0.52, -0.25, 0.6)
FORKS = ((-0.45, -0.28, -1.6, -0.25), (0.28, 0.45, -1.6, -0.25))


@dataclass(frozen=True)
class LGVSimSettings:
    """Knobs of :func:`simulate_rounds` (lengths in m).

    Attributes
    ----------
    sigma_los_m
        LOS range noise (P410: a few cm).
    nlos_bias_shape, nlos_bias_scale_m
        Gamma law of the NLOS bias magnitude (mean = shape x scale).
    p_nlos_negative
        Probability that an NLOS bias is negative (an underestimate, as in Fig. 6).
    p_nlos_accurate
        Probability that an NLOS range is accurate despite its low vPeak.
    vpeak_los0, vpeak_los_decay_m, vpeak_sd
        LOS vPeak = vpeak_los0 * exp(-d / decay) + N(0, sd).
    vpeak_nlos
        Mean vPeak in NLOS.
    p_miss_los, p_miss_nlos
        Probability that AN1/AN2 get no reply (LOS / NLOS).
    p_miss_r0
        Probability that AN0's broadcast gets no usable reply (round not estimable).
    mast_clearance_m
        Path length inside the mast beyond which the path is shadowed by it.
    p_nlos_shadow
        Probability that a path shadowed by the mast is NLOS in a given round (the mast
        and load only partly block the first path; crossing a fork is always NLOS).
    """

    sigma_los_m: float = 0.02
    nlos_bias_shape: float = 2.0
    nlos_bias_scale_m: float = 0.45
    p_nlos_negative: float = 0.2
    p_nlos_accurate: float = 0.25
    vpeak_los0: float = 12000.0
    vpeak_los_decay_m: float = 25.0
    vpeak_sd: float = 800.0
    vpeak_nlos: float = 3000.0
    p_miss_los: float = 0.02
    p_miss_nlos: float = 0.15
    p_miss_r0: float = 0.01
    mast_clearance_m: float = 0.15
    p_nlos_shadow: float = 0.35


def _inside_length(a: np.ndarray, b: np.ndarray, rect: tuple[float, ...]) -> np.ndarray:
    """Length of the segments a -> b (N, 2) inside an axis-aligned rectangle (Liang-Barsky)."""
    x0, x1, y0, y1 = rect
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-d[:, 0], a[:, 0] - x0), (d[:, 0], x1 - a[:, 0]),
                     (-d[:, 1], a[:, 1] - y0), (d[:, 1], y1 - a[:, 1])):
            t = q / p
            par = p == 0
            outside = par & (q < 0)
            t0 = np.where(~par & (p < 0), np.maximum(t0, t), t0)
            t1 = np.where(~par & (p > 0), np.minimum(t1, t), t1)
            t1 = np.where(outside, -1.0, t1)
    return np.maximum(t1 - t0, 0.0) * np.hypot(d[:, 0], d[:, 1])


def nlos_probability(targets: np.ndarray, geometry: LGVGeometry | None = None,
                     settings: LGVSimSettings | None = None) -> np.ndarray:
    """(P, 3) probability that the path anchor i -> target is NLOS in a round."""
    g = geometry or LGVGeometry()
    s = settings or LGVSimSettings()
    t = np.asarray(targets, dtype="float64")
    out = np.zeros((len(t), 3))
    for i, anchor in enumerate(g.anchors):
        a = np.broadcast_to(anchor, t.shape)
        fork = np.zeros(len(t), dtype=bool)
        for f in FORKS:
            fork |= _inside_length(a, t, f) > 0
        mast = _inside_length(a, t, MAST) > s.mast_clearance_m
        out[:, i] = np.where(fork, 1.0, np.where(mast, s.p_nlos_shadow, 0.0))
    return out


def simulate_rounds(
    targets: np.ndarray,
    n_rounds: int = 100,
    *,
    settings: LGVSimSettings | None = None,
    geometry: LGVGeometry | None = None,
    rng: np.random.Generator | int | None = 0,
) -> pd.DataFrame:
    """Ranging rounds for each target position.

    Parameters
    ----------
    targets
        (P, 2) true target positions in the vehicle frame [m].
    n_rounds
        Rounds per position (the paper's N_s = 100).

    Returns
    -------
    pandas.DataFrame
        One row per round: ``position, round, x_true_m, y_true_m, r0_m, r1_m, r2_m,
        vpeak0, vpeak1, vpeak2, nlos0, nlos1, nlos2`` (NaN range and vPeak where no reply).
    """
    s = settings or LGVSimSettings()
    g = geometry or LGVGeometry()
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    t = np.asarray(targets, dtype="float64")
    p = len(t)
    n = p * n_rounds
    pos = np.repeat(np.arange(p), n_rounds)
    u = t[pos]
    nl = gen.random((n, 3)) < nlos_probability(t, g, s)[pos]  # (n, 3)
    true = np.stack([np.hypot(*(u - a).T) for a in g.anchors], axis=1)
    noise = gen.normal(0.0, s.sigma_los_m, (n, 3))
    bias = gen.gamma(s.nlos_bias_shape, s.nlos_bias_scale_m, (n, 3))
    bias *= np.where(gen.random((n, 3)) < s.p_nlos_negative, -1.0, 1.0)
    bias *= gen.random((n, 3)) >= s.p_nlos_accurate
    r = np.abs(true + noise + np.where(nl, bias, 0.0)) + 1e-3
    vp_los = s.vpeak_los0 * np.exp(-true / s.vpeak_los_decay_m)
    vp = np.where(nl, s.vpeak_nlos, vp_los) + gen.normal(0.0, s.vpeak_sd, (n, 3))
    vp = np.clip(vp, 200.0, None).round()
    miss = gen.random((n, 3)) < np.where(nl, s.p_miss_nlos, s.p_miss_los)
    miss[:, 0] = gen.random(n) < s.p_miss_r0
    r[miss] = np.nan
    vp[miss] = np.nan
    return pd.DataFrame({
        "position": pos, "round": np.tile(np.arange(n_rounds), p),
        "x_true_m": u[:, 0], "y_true_m": u[:, 1],
        "r0_m": r[:, 0], "r1_m": r[:, 1], "r2_m": r[:, 2],
        "vpeak0": vp[:, 0], "vpeak1": vp[:, 1], "vpeak2": vp[:, 2],
        "nlos0": nl[:, 0], "nlos1": nl[:, 1], "nlos2": nl[:, 2],
    })
