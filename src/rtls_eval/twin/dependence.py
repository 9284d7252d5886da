"""Temporal dependence of a twin: a vector autoregression of the Gaussian-copula latent.

The latent of a twin is the pair of normal scores of the standardised residual components
(x, y), one value per slot of the system's update grid. Its dependence is a VAR(p),

    z_t = A_1 z_{t-1} + ... + A_p z_{t-p} + e_t,   e_t ~ N(0, Sigma),

fitted by least squares on the slots whose ``p_max`` predecessors are all observed in the
same segment (the same rows for every order, so the AICs compare), with the order chosen
by AIC ``log det Sigma_p + 2 d^2 p / n``. A fit that is not stationary falls back to the
highest stationary order.

Least squares underestimates persistence in short series (for an AR(1) without a mean,
by about ``2 phi / n``), and a twin simulated from such a fit would show the bias twice
once its own series are estimated the same way. :meth:`VarModel.fit` therefore corrects
the coefficients by the bootstrap-bias correction of Kilian (1998): it simulates the
fitted model on the same grid (the same segments and missing slots), refits, and
subtracts the mean estimation bias, shrunk when the corrected model would not be
stationary.

Simulated latents are scaled to unit marginal variance with the model's stationary
covariance (a discrete Lyapunov equation), so the copula's marginals stay exact whatever
the order.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import linalg, signal

#: Highest order tried.
MAX_ORDER = 12

#: Fewer usable rows than this: no dependence fit (iid latent, with a warning).
MIN_ROWS = 200

#: Simulations of the bootstrap-bias correction of the coefficients.
BIAS_REPLICATES = 20


@dataclass(frozen=True)
class VarModel:
    """A fitted VAR(p) of a d-dimensional latent.

    Attributes
    ----------
    coefficients
        (p, d, d) lag matrices ``A_1..A_p`` (p = 0: no dependence).
    innovation_cov
        (d, d) innovation covariance ``Sigma``.
    rows
        Rows the fit used (0 when not fitted).
    aic
        AIC by order tried (``{p: aic}``).
    note
        Why the model is iid, or "" when it was fitted.
    """

    coefficients: np.ndarray
    innovation_cov: np.ndarray
    rows: int = 0
    aic: Mapping[int, float] = field(default_factory=dict)
    note: str = ""

    @property
    def order(self) -> int:
        """The order p."""
        return int(self.coefficients.shape[0])

    @property
    def dim(self) -> int:
        """The dimension d."""
        return int(self.innovation_cov.shape[0])

    @classmethod
    def iid(cls, corr: np.ndarray, note: str) -> VarModel:
        """No temporal dependence; ``corr`` the (d, d) contemporaneous correlation."""
        d = corr.shape[0]
        return cls(np.zeros((0, d, d)), np.asarray(corr, dtype="float64"), 0, {}, note)

    @classmethod
    def fit(cls, z: np.ndarray, segment_starts: np.ndarray, *, max_order: int = MAX_ORDER,
            min_rows: int = MIN_ROWS, bias_replicates: int = BIAS_REPLICATES) -> VarModel:
        """Fit to a latent on the update grid.

        Parameters
        ----------
        z
            (n, d) latent values in grid order, NaN where the slot has no sample.
        segment_starts
            Indices of ``z`` where a new segment starts (lags never cross them; 0 first).
        max_order, min_rows
            Highest order; fewest usable rows for a fit.
        bias_replicates
            Simulations of the bias correction (0: none).
        """
        z = np.asarray(z, dtype="float64")
        n, d = z.shape
        ok_all = np.all(np.isfinite(z), axis=1)
        corr = np.corrcoef(z[ok_all].T) if ok_all.sum() > 2 else np.eye(d)
        corr = np.atleast_2d(np.nan_to_num(corr, nan=0.0))
        np.fill_diagonal(corr, 1.0)
        seg = np.zeros(n, dtype=np.int64)
        seg[np.asarray(segment_starts, dtype=np.int64)[1:]] = 1
        seg = np.cumsum(seg)
        pm = max_order
        while pm > 0:
            rows = _usable_rows(ok_all, seg, pm)
            if rows.size >= max(min_rows, 20 * pm * d):
                break
            pm //= 2
        if pm == 0:
            return cls.iid(corr, f"too few consecutive samples for a dependence fit "
                                 f"({int(_usable_rows(ok_all, seg, 1).size)} usable pairs, "
                                 f"at least {min_rows} needed): iid latent")
        y = z[rows]
        lags = [z[rows - j] for j in range(1, pm + 1)]
        m = rows.size
        best: tuple[float, int, np.ndarray, np.ndarray] | None = None
        aic: dict[int, float] = {}
        for p in range(pm + 1):
            if p == 0:
                a = np.zeros((0, d))
                res = y
            else:
                x = np.hstack(lags[:p])
                a = np.linalg.lstsq(x, y, rcond=None)[0]
                res = y - x @ a
            sigma = res.T @ res / m
            sign, logdet = np.linalg.slogdet(sigma)
            if sign <= 0:
                continue
            coef = a.reshape(p, d, d).transpose(0, 2, 1) if p else np.zeros((0, d, d))
            aic[p] = float(logdet + 2.0 * d * d * p / m)
            if best is None or aic[p] < best[0]:
                if p == 0 or _spectral_radius(coef) < 1.0:
                    best = (aic[p], p, coef, sigma)
        if best is None:
            return cls.iid(corr, "the latent has no variance: iid latent")
        model = cls(best[2], best[3], int(m), aic)
        if model.order and bias_replicates:
            model = model._bias_corrected(ok_all, seg, rows, bias_replicates)
        return model

    def _bias_corrected(self, ok: np.ndarray, seg: np.ndarray, rows: np.ndarray,
                        reps: int) -> VarModel:
        """Kilian's bootstrap-bias correction on the fit's own grid (module notes)."""
        rng = np.random.default_rng(12345)  # the correction is part of the fit: fixed
        p, d = self.order, self.dim
        n = ok.size
        starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        est = np.zeros_like(self.coefficients)
        sd = np.sqrt(np.diag(self.stationary_cov()))
        zz = np.empty((reps, n, d))
        for a, b in zip(starts, np.r_[starts[1:], n], strict=True):  # simulate on the grid
            zz[:, a:b] = self.simulate(int(b - a), rng, reps) * sd
        for z in zz:  # refit each with the same rows
            y = z[rows]
            x = np.hstack([z[rows - j] for j in range(1, p + 1)])
            a = np.linalg.lstsq(x, y, rcond=None)[0]
            est += a.reshape(p, d, d).transpose(0, 2, 1)
        bias = est / reps - self.coefficients
        for delta in np.linspace(1.0, 0.0, 101):  # shrink until stationary
            coef = self.coefficients - delta * bias
            if _spectral_radius(coef) < 1.0:
                return VarModel(coef, self.innovation_cov, self.rows, self.aic, self.note)
        return self

    def stationary_cov(self) -> np.ndarray:
        """(d, d) stationary covariance of the latent."""
        p, d = self.order, self.dim
        if p == 0:
            return self.innovation_cov
        return self._state_cov()[:d, :d]

    def _state_cov(self) -> np.ndarray:
        """(p d, p d) stationary covariance of the companion state ``[z_t, ..., z_{t-p+1}]``
        (a discrete Lyapunov equation; solved once per model)."""
        g = self.__dict__.get("_g")
        if g is None:
            p, d = self.order, self.dim
            q = np.zeros((p * d, p * d))
            q[:d, :d] = self.innovation_cov
            g = np.asarray(linalg.solve_discrete_lyapunov(_companion(self.coefficients), q))
            object.__setattr__(self, "_g", g)
        return np.asarray(g)

    def simulate(self, n: int, rng: np.random.Generator, reps: int = 1) -> np.ndarray:
        """(reps, n, d) latent series with unit marginal variances, started in the
        stationary distribution."""
        p, d = self.order, self.dim
        chol = np.linalg.cholesky(self.innovation_cov + 1e-12 * np.eye(d))
        e = rng.standard_normal((reps, n, d)) @ chol.T
        if p == 0:
            out = e
        else:
            state = rng.standard_normal((reps, p * d)) @ np.linalg.cholesky(
                self._state_cov() + 1e-12 * np.eye(p * d)).T  # stationary start: no burn-in
            out = self.recursion(e, state)
        sd = np.sqrt(np.diag(self.stationary_cov()))
        return out / sd

    def recursion(self, e: np.ndarray, state: np.ndarray, *, modes: bool = True
                  ) -> np.ndarray:
        """(reps, n, d) series ``z_t = sum A_i z_{t-i} + e_t`` from the innovations ``e``
        (reps, n, d) and the initial state ``[z_{-1}, ..., z_{-p}]`` (reps, p d).

        With ``modes`` the companion matrix is diagonalised and each eigenmode is a
        first-order filter (:func:`scipy.signal.lfilter`, complex coefficients), vectorised
        over time; an ill-conditioned eigenbasis falls back to the step-by-step recursion
        (``modes=False``), which it equals to rounding."""
        p, d = self.order, self.dim
        reps, n, _ = e.shape
        comp = _companion(self.coefficients)
        if modes:
            lam, vec = np.linalg.eig(comp)
            if np.linalg.cond(vec) < 1e6:
                vinv = np.linalg.inv(vec)
                f = e @ vinv[:, :d].T  # (reps, n, p d): each mode's input
                y0 = state @ vinv.T  # (reps, p d): the modes before the first slot
                y = np.empty_like(f)
                for k in range(p * d):  # a first-order filter per mode
                    zi = (lam[k] * y0[:, k])[:, None]
                    y[..., k] = signal.lfilter([1.0], [1.0, -lam[k]], f[..., k], axis=-1,
                                               zi=zi)[0]
                return np.asarray((y @ vec[:d].T).real)
        out = np.empty((reps, n, d))
        a = np.hstack(list(self.coefficients)).T  # (p d, d): z_t = state @ a + e_t
        state = state.copy()
        for t in range(n):  # the recursion; vectorised over replicates
            zt = state @ a + e[:, t]
            out[:, t] = zt
            if p > 1:
                state[:, d:] = state[:, :-d]
            state[:, :d] = zt
        return out

    def integrated_time(self, lags: int = 2000) -> np.ndarray:
        """(d,) integrated autocorrelation time of each component [slots] from the model's
        autocovariances (``1 + 2 sum rho_k``)."""
        p, d = self.order, self.dim
        if p == 0:
            return np.ones(d)
        comp = _companion(self.coefficients)
        g = self._state_cov()
        g0 = np.diag(g[:d, :d])
        total = np.zeros(d)
        m = np.eye(p * d)
        for _ in range(lags):  # Gamma_k = C^k Gamma_0 (top-left block)
            m = comp @ m
            gk = np.diag((m @ g)[:d, :d])
            total += gk
            if np.all(np.abs(gk) < 1e-9 * g0):
                break
        return np.asarray(1.0 + 2.0 * total / g0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"model": "var" if self.order else "iid", "order": self.order,
                "coefficients": self.coefficients.tolist(),
                "innovation_cov": self.innovation_cov.tolist(), "rows": self.rows,
                "aic": [{"order": k, "aic": v} for k, v in self.aic.items()],
                "note": self.note}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> VarModel:
        """Inverse of :meth:`to_dict`."""
        cov = np.atleast_2d(np.asarray(d["innovation_cov"], dtype="float64"))
        k = cov.shape[0]
        coef = np.asarray(d["coefficients"], dtype="float64").reshape(-1, k, k)
        return cls(coef, cov, int(d.get("rows", 0)),
                   {int(a["order"]): float(a["aic"]) for a in d.get("aic", [])},
                   str(d.get("note", "")))


def _usable_rows(ok: np.ndarray, seg: np.ndarray, p: int) -> np.ndarray:
    good = ok.copy()
    good[:p] = False
    for j in range(1, p + 1):
        good[j:] &= ok[:-j] & (seg[j:] == seg[:-j])
    return np.flatnonzero(good)


def _companion(coef: np.ndarray) -> np.ndarray:
    p, d, _ = coef.shape
    c = np.zeros((p * d, p * d))
    c[:d] = np.hstack(list(coef))
    if p > 1:
        c[d:, :-d] = np.eye((p - 1) * d)
    return c


def _spectral_radius(coef: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(_companion(coef))))) if coef.size else 0.0
