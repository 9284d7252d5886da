"""The Dask engine at 10^8 samples: wall time, peak memory per worker, and the ratio to the
in-memory engine at 10^7 measured in the same run.

A static UWB campaign of ``--samples`` samples (50 Hz, a tag moved between the 11 GT points
every 10 minutes) is written as Parquet files of 10^6 samples (as many captures would be),
ingested into a store (``rtls-eval ingest``: partitioned by source and day), then fitted
with ``--engine dask`` on a LocalCluster of 2 worker processes. The peak resident memory of
each worker (VmHWM) must stay below 4 GB: no worker holds more than a partition and its
summary. For the ratio, the first 10^7 samples are fitted by both engines.

    .venv/bin/python benchmarks/bench_dask.py [--samples 100000000] [--keep DIR]
"""

from __future__ import annotations

import os

# as the CLI starts its process and the workers it spawns (rtls_eval.cli): before numpy
# and pyarrow load here and in the LocalCluster's worker processes
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # rtls_eval.memory.NUMPY_HUGEPAGE
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "jemalloc")

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

PER_FILE = 1_000_000
RATE_HZ = 50.0
DWELL_S = 600.0


def make_campaign(root: Path, n: int, seed: int = 0) -> Path:
    """Write ``n`` samples as Parquet parts plus GT points, windows and the manifest."""
    from rtls_eval.site import derive_layout

    pts = derive_layout().points
    root.mkdir(parents=True, exist_ok=True)
    (root / "uwb").mkdir(exist_ok=True)
    pts[["point", "x_m", "y_m"]].to_csv(root / "gt_points.csv", index=False)
    t0 = 1_700_000_000.0
    span = n / RATE_HZ
    k = np.arange(int(np.ceil(span / DWELL_S)))
    names = pts["point"].to_numpy()[k % len(pts)]
    pd.DataFrame({"point": names, "t_start_s": t0 + k * DWELL_S + 30.0,
                  "t_end_s": t0 + (k + 1) * DWELL_S}).to_csv(root / "windows.csv", index=False)
    gx = pts["x_m"].to_numpy()
    gy = pts["y_m"].to_numpy()
    rng = np.random.default_rng(seed)
    for f in range(int(np.ceil(n / PER_FILE))):
        m = min(PER_FILE, n - f * PER_FILE)
        i = f * PER_FILE + np.arange(m)
        t = t0 + i / RATE_HZ
        w = ((t - t0) // DWELL_S).astype(np.int64) % len(pts)
        e = rng.gamma(2.5, 0.06, m)
        a = rng.uniform(0, 2 * np.pi, m)
        pd.DataFrame({"t_s": t, "id": "27196", "x_m": gx[w] + e * np.cos(a),
                      "y_m": gy[w] + e * np.sin(a)}).to_parquet(
            root / "uwb" / f"part-{f:04d}.parquet", index=False)
    man = root / "campaign.toml"
    man.write_text('[campaign]\nname = "bench"\n[ground_truth]\npoints = "gt_points.csv"\n'
                   '[sources.uwb]\nsystem = "uwb"\nformat = "parquet"\n'
                   'path = "uwb/part-*.parquet"\n'
                   '[[static]]\nname = "UWB"\nsource = "uwb"\nwindows = "windows.csv"\n')
    return man


def worker_peak(client: object) -> dict[str, int]:
    def hwm() -> int:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
        return -1

    return client.run(hwm)  # type: ignore[attr-defined,no-any-return]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=float, default=1e8)
    ap.add_argument("--keep", type=Path, default=None, help="keep the data in this folder")
    args = ap.parse_args()
    from distributed import Client

    from rtls_eval.engine import evaluate
    from rtls_eval.engine.dask import local_cluster
    from rtls_eval.engine.ingest import ingest

    n = int(args.samples)
    with tempfile.TemporaryDirectory() as tmp:
        d = args.keep or Path(tmp)
        t = time.perf_counter()
        big = make_campaign(d / "big", n)
        small = make_campaign(d / "small", min(n, 10_000_000))
        print(f"written {n:,} + {min(n, 10**7):,} samples in {time.perf_counter() - t:.0f} s")
        t = time.perf_counter()
        rep_big = ingest(big, d / "store-big")
        t_ing = time.perf_counter() - t
        rep_small = ingest(small, d / "store-small")
        print(f"ingest {n:,}: {t_ing:.0f} s, {rep_big.parts} Parquet parts")
        cluster = local_cluster(2)  # as `rtls-eval fit --engine dask` starts it
        client = Client(cluster)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t = time.perf_counter()
                r_small_mem = evaluate(small, compare=False)
                t_mem = time.perf_counter() - t
                t = time.perf_counter()
                evaluate(rep_small.manifest, engine="dask", client=client, compare=False)
                t_dask_small = time.perf_counter() - t
                t = time.perf_counter()
                r_big = evaluate(rep_big.manifest, engine="dask", client=client, compare=False)
                t_big = time.perf_counter() - t
            peaks = worker_peak(client)
        finally:
            client.close()
            cluster.close()
    c = r_big.configurations[0]
    print(f"in-memory engine, 10^7 samples:   {t_mem:6.1f} s")
    print(f"Dask engine (2 workers), 10^7:    {t_dask_small:6.1f} s "
          f"(ratio in-memory / Dask {t_mem / t_dask_small:.2f})")
    print(f"Dask engine (2 workers), {n:.0e}: {t_big:6.1f} s "
          f"({n / t_big / 1e6:.1f} M samples/s; {t_big / t_dask_small:.1f}x the 10^7 time "
          f"for {n / 10**7:.0f}x the samples)")
    for w, p in peaks.items():
        print(f"worker {w}: peak RSS {p / 1e9:.2f} GB (limit 4 GB)")
    print(f"fitted: n = {c.n:,}, alpha = {c.gamma.shape:.4f}, beta = {c.gamma.scale:.5f} m "
          f"(generated 2.5, 0.06); in-memory 10^7: alpha = "
          f"{r_small_mem.configurations[0].gamma.shape:.4f}")


if __name__ == "__main__":
    main()
