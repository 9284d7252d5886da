"""LGV localizer benchmark (issue: LGV localizers). Prints ratios measured in this run.

Vectorised ``locate`` (Listing 1 and Listing 2) on 10^6 simulated rounds against the plain
scalar reference of the tests (``tests/lgv_reference.py``) run on a sample of the same
rounds. Targets: >= 2 million rounds/s and >= 20x the scalar reference.

Run: ``.venv/bin/python benchmarks/bench_lgv.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from lgv_reference import locate_one
from rtls_eval.lgv import locate
from rtls_eval.lgv.evaluate import default_positions
from rtls_eval.lgv.simulate import simulate_rounds


def main(n: int = 1_000_000, n_scalar: int = 20_000) -> None:
    pos = default_positions()
    df = simulate_rounds(pos, n // len(pos) + 1, rng=0).iloc[:n]
    r = df[["r0_m", "r1_m", "r2_m"]].to_numpy()
    vp = df[["vpeak0", "vpeak1", "vpeak2"]].to_numpy()
    for label, v in (("Listing 1 (distance)", None), ("Listing 2 (vPeak)", vp)):
        best = np.inf
        for _ in range(3):
            t = time.perf_counter()
            locate(r, vpeak=v)
            best = min(best, time.perf_counter() - t)
        idx = np.random.default_rng(1).choice(n, n_scalar, replace=False)
        t = time.perf_counter()
        for i in idx:
            locate_one(*r[i], vp=None if v is None else tuple(v[i]))
        t_scalar = (time.perf_counter() - t) / n_scalar
        rate = n / best
        print(f"{label}: vectorised {rate / 1e6:.2f} M rounds/s on {n:,} rounds "
              f"(target >= 2 M/s); scalar reference {1 / t_scalar / 1e3:.0f} k rounds/s; "
              f"ratio {rate * t_scalar:.0f}x (target >= 20x)")


if __name__ == "__main__":
    main()
