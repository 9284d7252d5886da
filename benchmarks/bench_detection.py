"""Detection evaluation (CLEAR-MOD) benchmark: frames x people against
``scipy.optimize.linear_sum_assignment`` alone on the same cost matrices, in this run.

Run: ``.venv/bin/python benchmarks/bench_detection.py [--frames 100000] [--people 20]``
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from rtls_eval.detection import evaluate_detections


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--people", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    f, p = a.frames, a.people
    t = np.repeat(np.arange(f) * 0.04, p)
    gx, gy = rng.uniform(0, 20, f * p), rng.uniform(0, 20, f * p)
    truth = pd.DataFrame({"t_s": t, "id": np.tile([f"p{i}" for i in range(p)], f),
                          "x_m": gx, "y_m": gy})
    keep = rng.random(f * p) > 0.1  # 10% missed, detections jittered by 0.1 m
    det = pd.DataFrame({"t_s": t[keep], "x_m": gx[keep] + rng.normal(0, 0.1, keep.sum()),
                        "y_m": gy[keep] + rng.normal(0, 0.1, keep.sum())})
    ours = math.inf
    for _ in range(a.repeat):  # best of a few runs, for both sides
        t0 = time.perf_counter()
        _, c = evaluate_detections(det, truth, 0.5)
        ours = min(ours, time.perf_counter() - t0)
    # the reference: lsa alone on the same gated cost matrices, built beforehand
    t0 = time.perf_counter()
    mats = []
    dv, tv = det[["x_m", "y_m"]].to_numpy(), truth[["x_m", "y_m"]].to_numpy()
    dk = np.searchsorted(det["t_s"].to_numpy(), np.arange(f + 1) * 0.04 - 1e-9)
    for k in range(f):
        a_ = dv[dk[k]:dk[k + 1]]
        b_ = tv[k * p:(k + 1) * p]
        d = np.hypot(a_[:, None, 0] - b_[None, :, 0], a_[:, None, 1] - b_[None, :, 1])
        mats.append(np.where(d <= 0.5, d, 1e9))
    naive = time.perf_counter() - t0
    bare = math.inf
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        for m in mats:
            linear_sum_assignment(m)
        bare = min(bare, time.perf_counter() - t0)
    naive += bare
    print(f"{f:,} frames x {p} people ({len(det):,} detections): evaluate_detections "
          f"{ours:.2f} s ({ours / f * 1e6:.1f} us/frame), linear_sum_assignment alone "
          f"{bare:.2f} s ({bare / f * 1e6:.1f} us/frame): {ours / bare:.2f}x "
          f"(target <= 1.5x); the per-frame loop a user would write (gated matrices + "
          f"linear_sum_assignment) {naive:.2f} s: {ours / naive:.2f}x; MODA {c.moda:.3f}, "
          f"MODP {c.modp:.3f}")


if __name__ == "__main__":
    main()
