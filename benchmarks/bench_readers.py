"""Trajectory and ground-truth readers against pandas (issue 40). Prints ratios measured
in this run.

1. TUM, KITTI and EuRoC files of N poses: rtls-eval's raw-table reader against
   ``pandas.read_csv`` of the same file with the same separator (target <= 1.5x).
2. A truth of 40 000 bodies of one row each (a detection truth of unnamed frames turned
   into ids): :func:`rtls_eval.io.groundtruth.read_trajectory` against ``pandas.read_csv``
   plus a ``groupby`` of the ids (first time, mean position) (target <= 2x: linear in rows).

Run: ``.venv/bin/python benchmarks/bench_readers.py [--poses 1000000] [--bodies 40000]``
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from _timing import best_of
from rtls_eval.io.groundtruth import read_trajectory
from rtls_eval.io.poses import read_euroc_table, read_kitti_table
from rtls_eval.io.tum import read_tum_table, tum_lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--poses", type=int, default=1_000_000)
    ap.add_argument("--bodies", type=int, default=40_000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    n = a.poses
    t = 1.4e9 + np.arange(n) * 0.01
    xyz = rng.normal(size=(n, 3))
    with tempfile.TemporaryDirectory() as d:
        tum = Path(d) / "poses.tum"
        tum.write_text(tum_lines(t, xyz))
        kitti = Path(d) / "poses.txt"
        m = np.tile(np.eye(3, 4).ravel(), (n, 1))
        m[:, [3, 7, 11]] = xyz
        np.savetxt(kitti, m, fmt="%.6e")
        euroc = Path(d) / "data.csv"
        ns = (1_403_636_579_758_555_392 + np.arange(n) * 5_000_000).astype(np.int64)
        pd.DataFrame({"#timestamp": ns, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                      "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}).to_csv(
            euroc, index=False, float_format="%.6f")
        cases = [
            ("TUM", lambda: read_tum_table(tum),
             lambda: pd.read_csv(tum, sep=r"\s+", comment="#", header=None)),
            ("KITTI", lambda: read_kitti_table(kitti),
             lambda: pd.read_csv(kitti, sep=r"\s+", header=None)),
            ("EuRoC", lambda: read_euroc_table(euroc),
             lambda: pd.read_csv(euroc, comment="#", header=None)),
        ]
        for name, ours, ref in cases:
            base = best_of(ref, a.repeat)
            mine = best_of(ours, a.repeat)
            print(f"{name} {n:,} poses: rtls-eval {mine:.2f} s, pandas.read_csv {base:.2f} s: "
                  f"{mine / base:.2f}x (target <= 1.5x)")
        k = a.bodies
        truth = Path(d) / "truth.csv"
        pd.DataFrame({"t": np.arange(k) * 0.1, "id": rng.permutation(k),
                      "x": rng.normal(size=k), "y": rng.normal(size=k)}).to_csv(truth,
                                                                              index=False)
        cols = {"t_s": "t", "id": "id", "x_m": "x", "y_m": "y"}

        def ours_truth() -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                read_trajectory(truth, columns=cols, min_positions=1)

        def pandas_truth() -> None:
            raw = pd.read_csv(truth)
            raw.groupby("id").agg({"t": "min", "x": "mean", "y": "mean"})

        base = best_of(pandas_truth, a.repeat)
        mine = best_of(ours_truth, a.repeat)
        print(f"truth of {k:,} bodies x 1 row: read_trajectory {mine:.3f} s, pandas read_csv "
              f"+ groupby {base:.3f} s: {mine / base:.2f}x (target <= 2x)")


if __name__ == "__main__":
    main()
