"""The paper's LGV experiment (section 5): 66 positions left of the vehicle, N_s rounds each.

d(j) is the distance between the true position and the j-th estimate (Eq. 2) and
d_avg its mean over the estimable rounds of a position (Eq. 3). Two algorithms are compared
on the *same* ranges, as in the paper; the robust least-squares localizer of
:func:`~rtls_eval.lgv.localizers.locate_nlls` is reported beside them.

"Similar" performance of two algorithms at a position means
``|d_avg,a - d_avg,b| <= max(similar_abs_m, similar_rel * max(d_avg,a, d_avg,b))``
(defaults 5 cm and 15%); the paper does not state its rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from rtls_eval.lgv.geometry import LGVGeometry
from rtls_eval.lgv.localizers import locate, locate_nlls

#: The paper's colour classes of Fig. 4 [m]: upper bounds of d_avg.
CLASSES_M: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
CLASS_LABELS: tuple[str, ...] = ("< 20 cm", "20-40 cm", "40-60 cm", "60-80 cm", "80-100 cm",
                                 "> 1 m")
ALGORITHMS: tuple[str, ...] = ("distance", "vpeak", "nlls")


def default_positions() -> np.ndarray:
    """66 target positions left of the vehicle [m].

    The 1 m grid x in {-1..-6}, y in {-3..8} (72 points) without the six far corner points
    (x = -6, y >= 3); it contains the paper's named positions [-3, 8], [-1, -3], [-3, 7] and
    [-2, -2].
    """
    xs, ys = np.meshgrid(np.arange(-1.0, -7.0, -1.0), np.arange(-3.0, 9.0))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    keep = ~((pts[:, 0] == -6.0) & (pts[:, 1] >= 3.0))
    return pts[keep]


@dataclass(frozen=True)
class LGVEvaluation:
    """Per-position results and the paper's counts.

    Attributes
    ----------
    positions
        One row per position: ``x_m, y_m`` and, per algorithm, ``d_avg_<alg>_m``,
        ``d_max_<alg>_m``, ``availability_<alg>`` (fraction of rounds estimable) and
        ``class_<alg>`` (index into :data:`CLASS_LABELS`).
    errors
        Per round: ``position, round`` and ``d_<alg>_m`` (NaN if not estimable).
    counts
        The paper's figures: positions with d_avg below 20 / 40 cm and above 1 m per
        algorithm, and vpeak vs distance better / worse / similar.
    """

    positions: pd.DataFrame
    errors: pd.DataFrame = field(repr=False)
    counts: dict[str, Any]

    def at(self, x: float, y: float) -> pd.Series:
        """The row of the position (x, y) [m]."""
        p = self.positions
        m = np.isclose(p["x_m"], x) & np.isclose(p["y_m"], y)
        if not m.any():
            raise KeyError((x, y))
        return p[m].iloc[0]


def evaluate_rounds(
    rounds: pd.DataFrame,
    *,
    geometry: LGVGeometry | None = None,
    d_th: float = 0.5,
    vpeak_th: float = 5000.0,
    similar_abs_m: float = 0.05,
    similar_rel: float = 0.15,
) -> LGVEvaluation:
    """Run the three localizers on simulated or recorded rounds with known true positions.

    Parameters
    ----------
    rounds
        Columns ``position, x_true_m, y_true_m, r0_m, r1_m, r2_m, vpeak0..2`` (as
        :func:`~rtls_eval.lgv.simulate.simulate_rounds` returns).
    """
    r = rounds[["r0_m", "r1_m", "r2_m"]].to_numpy(dtype="float64")
    vp = rounds[["vpeak0", "vpeak1", "vpeak2"]].to_numpy(dtype="float64")
    truth = rounds[["x_true_m", "y_true_m"]].to_numpy(dtype="float64")
    est = {
        "distance": locate(r, geometry=geometry, d_th=d_th).xy,
        "vpeak": locate(r, vpeak=vp, geometry=geometry, d_th=d_th, vpeak_th=vpeak_th).xy,
        "nlls": locate_nlls(r, vpeak=vp, geometry=geometry, d_th=d_th, vpeak_th=vpeak_th),
    }
    errors = pd.DataFrame({"position": rounds["position"].to_numpy(),
                           "round": rounds["round"].to_numpy()
                           if "round" in rounds else np.arange(len(rounds))})
    for alg, xy in est.items():
        errors[f"d_{alg}_m"] = np.hypot(xy[:, 0] - truth[:, 0], xy[:, 1] - truth[:, 1])
    g = errors.groupby("position", sort=True)
    first = rounds.groupby("position", sort=True)[["x_true_m", "y_true_m"]].first()
    pos = pd.DataFrame({"x_m": first["x_true_m"], "y_m": first["y_true_m"]})
    for alg in ALGORITHMS:
        col = f"d_{alg}_m"
        pos[f"d_avg_{alg}_m"] = g[col].mean()
        pos[f"d_max_{alg}_m"] = g[col].max()
        pos[f"availability_{alg}"] = g[col].count() / g[col].size()
        pos[f"class_{alg}"] = np.searchsorted(np.array(CLASSES_M),
                                              pos[f"d_avg_{alg}_m"].to_numpy(), side="right")
    pos = pos.reset_index()
    counts: dict[str, Any] = {"positions": len(pos)}
    for alg in ALGORITHMS:
        d = pos[f"d_avg_{alg}_m"]
        counts[alg] = {"below_20cm": int((d < 0.2).sum()), "below_40cm": int((d < 0.4).sum()),
                       "above_1m": int((d > 1.0).sum()),
                       "availability": float(pos[f"availability_{alg}"].mean())}
    a, b = pos["d_avg_distance_m"], pos["d_avg_vpeak_m"]
    tol = np.maximum(similar_abs_m, similar_rel * np.maximum(a, b))
    counts["vpeak_vs_distance"] = {"better": int((b < a - tol).sum()),
                                   "worse": int((b > a + tol).sum()),
                                   "similar": int((np.abs(a - b) <= tol).sum()),
                                   "rule": f"similar if |diff| <= max({similar_abs_m} m, "
                                           f"{similar_rel:.0%} of the larger)"}
    return LGVEvaluation(positions=pos, errors=errors, counts=counts)


def crb_map(
    xs: np.ndarray, ys: np.ndarray, *, sigma_m: float = 0.04,
    geometry: LGVGeometry | None = None,
) -> np.ndarray:
    """Cramér-Rao bound of the position error [m] on a grid, all three anchors in LOS.

    For iid range noise of std ``sigma_m`` the bound is sigma * GDOP with
    ``GDOP = sqrt(trace((H^T H)^-1))``, H the unit vectors from the anchors to the target.

    Returns
    -------
    numpy.ndarray
        (len(ys), len(xs)) bound [m] (inf where the geometry is singular).
    """
    g = geometry or LGVGeometry()
    gx, gy = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float))
    u = np.stack([gx.ravel(), gy.ravel()], axis=1)
    h = []
    for a in g.anchors:
        d = u - a
        h.append(d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None])
    hh = np.stack(h, axis=1)  # (M, 3, 2)
    fim = np.einsum("mki,mkj->mij", hh, hh)
    det = fim[:, 0, 0] * fim[:, 1, 1] - fim[:, 0, 1] ** 2
    with np.errstate(divide="ignore"):
        tr = (fim[:, 0, 0] + fim[:, 1, 1]) / det
    out = sigma_m * np.sqrt(np.where(det > 1e-12, tr, np.inf))
    return out.reshape(gx.shape)
