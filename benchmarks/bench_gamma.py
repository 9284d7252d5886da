"""Gamma fit benchmarks (issue: Gamma error models). Prints ratios measured in this run.

- ``fit_gamma(x, full=False)`` against ``scipy.stats.gamma.fit(x, floc=0)`` and against the
  floor of one pass over the data (``x.sum()`` plus ``np.log(x).sum()``), n = 10^4..10^7.
  Targets: within 1.3x of the floor at 10^6 and 10^7; faster than scipy at every n.
- A full Table 4 + Table 5 row (``fit_gamma(x)`` with the sort behind GOF/KS/AD/CvM, the
  experimental percentiles and the model quantiles) for 10^7 values: target under 3 s.
- Intervals: the GT-point jackknife-t of 10^6 values in 11 points, and the calibrated
  time-batch jackknife-t of walks (1000 simulated series) against the floor of simulating
  those series (normal draws, the AR filter and the quantile interpolation alone).

Run: ``.venv/bin/python benchmarks/bench_gamma.py``
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from _timing import best_of
from rtls_eval.models.bootstrap import bootstrap_gamma
from rtls_eval.models.coverage import draw
from rtls_eval.models.gamma import fit_gamma


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"{'n':>10} {'floor ms':>9} {'fit ms':>9} {'scipy ms':>9} {'fit/floor':>9} "
          f"{'scipy/fit':>9}")
    for n in (10**4, 10**5, 10**6, 10**7):
        x = rng.gamma(2.2, 0.088, n)
        rep = 20 if n <= 10**5 else 5
        t_floor = best_of(lambda x=x: (x.sum(), np.log(x).sum()), rep)
        t_fit = best_of(lambda x=x: fit_gamma(x, full=False), rep)
        t_sp = best_of(lambda x=x: stats.gamma.fit(x, floc=0), max(2, rep // 4))
        print(f"{n:>10,} {t_floor * 1e3:9.2f} {t_fit * 1e3:9.2f} {t_sp * 1e3:9.2f} "
              f"{t_fit / t_floor:9.2f} {t_sp / t_fit:9.1f}")
    x = rng.gamma(2.2, 0.088, 10**7)

    def row() -> None:
        g = fit_gamma(x)
        np.percentile(x, [90.0, 99.9])
        g.ppf([0.9, 0.999])

    t_row = best_of(row, 3)
    print(f"full Table 4 + 5 row, 10^7 values: {t_row:.2f} s (target < 3 s)")
    from scipy import special as sp

    def gof_floor() -> None:  # sort, one CDF pass and the two log passes of AD
        xs = np.sort(x)
        f = sp.gammainc(2.2, xs / 0.088)
        np.log(f)
        np.log1p(-f)

    t_gf = best_of(gof_floor, 3)
    t_full = best_of(lambda: fit_gamma(x), 3)
    print(f"full fit_gamma (MLE, GOF, KS, CvM, AD, skewness), 10^7 values: {t_full:.2f} s = "
          f"{t_full / t_gf:.2f}x the one-thread floor of a sort, one CDF pass and two log "
          f"passes ({t_gf:.2f} s; target <= 1.2x, <= 1.0x with two threads)")
    y = x[:10**6]
    t_b = best_of(lambda: bootstrap_gamma(y, blocks=np.arange(y.size) * 11 // y.size), 3)
    print(f"GT-point jackknife-t, 10^6 values in 11 points: {t_b:.2f} s")
    from scipy import signal, special
    grid = np.linspace(-9, 9, 8193)
    logq = np.log(special.gammaincinv(2.13, special.ndtr(grid)))
    for n in (936, 2406, 20_000):
        w = draw(2.13, 0.1458, 1, n, correlated=True, rng=np.random.default_rng(n))

        def floor(n: int = n) -> None:
            e = rng.standard_normal((1000, n + 500))
            z = signal.lfilter([1.0], [1.0, -0.96], e, axis=1)[:, 500:]
            np.interp(z / 3.6, grid, logq)

        t_f = best_of(floor, 3)
        t_c = best_of(lambda w=w: bootstrap_gamma(w, n_resamples=1000, rng=1), 3)
        ci = bootstrap_gamma(w, n_resamples=1000, rng=1)
        print(f"calibrated time-batch interval, walk of {n:,} ({ci.interval}, AR({ci.ar_order})):"
              f" {t_c:.2f} s = {t_c / t_f:.1f}x the floor of simulating its 1000 series")

if __name__ == "__main__":
    main()
