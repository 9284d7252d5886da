"""The Dask engine at 10^8 (or 10^9) samples: wall time, peak memory per worker, the cost
per partition, and the ratio to the in-memory engine at 10^7 measured in the same run.

A static UWB campaign of ``--samples`` samples (50 Hz, a tag moved between the 11 GT points
every 10 minutes) is written as Parquet files of 10^6 samples (as many captures would be),
ingested into a store (``rtls-eval ingest``: partitioned by source and day), then fitted
with ``--engine dask``. The peak resident memory of each worker (VmHWM) must stay below
4 GB: no worker holds more than a partition and its summary. A campaign of 10^7 samples
is fitted by both engines: the time ratio, and the results compared.

``--cluster local`` (default) uses the engine's own LocalCluster of 2 worker processes, as
``rtls-eval fit --engine dask`` starts it. ``--cluster processes`` starts the cluster as a
user would on several machines: ``dask scheduler`` and two ``dask worker`` commands as
separate processes (127.0.0.1, a scheduler file), and runs ``rtls-eval fit ... --engine
dask --scheduler ADDRESS`` as its own process; the workers' CPU time before and after gives
the cost per partition.

    .venv/bin/python benchmarks/bench_dask.py [--samples 100000000] [--keep DIR]
    .venv/bin/python benchmarks/bench_dask.py --samples 1e9 --cluster processes --drop-raw
"""

from __future__ import annotations

import os

# as the CLI starts its process and the workers it spawns (rtls_eval.cli): before numpy
# and pyarrow load here and in the LocalCluster's worker processes
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # rtls_eval.memory.NUMPY_HUGEPAGE
os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "jemalloc")

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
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


def worker_cpu(client: object) -> dict[str, float]:
    """CPU time (user + system) of each worker process so far [s]."""
    def cpu() -> float:
        t = os.times()
        return t.user + t.system

    return client.run(cpu)  # type: ignore[attr-defined,no-any-return]


@contextmanager
def separate_cluster(folder: Path, workers: int = 2) -> Iterator[str]:
    """``dask scheduler`` and ``workers`` ``dask worker`` processes, each started as its own
    command on 127.0.0.1 (as on several machines); yields the scheduler's address."""
    from rtls_eval.engine.dask import WORKER_MMAP_THRESHOLD

    dask_cli = str(Path(sys.executable).with_name("dask"))
    sched_file = folder / "scheduler.json"
    sched_file.unlink(missing_ok=True)
    # the allocator setting the engine's LocalCluster gives its workers (docs/dask.md)
    env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": str(WORKER_MMAP_THRESHOLD)}
    logs = [open(folder / f"dask-{k}.log", "w") for k in range(workers + 1)]
    procs = [subprocess.Popen([dask_cli, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=logs[0], stderr=subprocess.STDOUT, env=env)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError("dask scheduler did not start: see " + logs[0].name)
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for k in range(workers):
            procs.append(subprocess.Popen(
                [dask_cli, "worker", address, "--nthreads", "1", "--nworkers", "1",
                 "--memory-limit", "4GB", "--no-dashboard", "--host", "127.0.0.1",
                 "--local-directory", str(folder / f"worker-{k}")],
                stdout=logs[k + 1], stderr=subprocess.STDOUT, env=env))
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        for fh in logs:
            fh.close()


def cli_fit(manifest: Path, out: Path, address: str) -> float:
    """``rtls-eval fit MANIFEST --engine dask --scheduler ADDRESS`` as its own process;
    returns its wall time [s]."""
    t = time.perf_counter()
    log = out.with_suffix(".log")  # the tables it prints
    with open(log, "w") as fh:
        code = subprocess.run([str(Path(sys.executable).with_name("rtls-eval")), "fit",
                               str(manifest), "--engine", "dask", "--scheduler", address,
                               "--out", str(out), "-q"], stdout=fh,
                              stderr=subprocess.STDOUT).returncode
    if code:
        # exit 1: a configuration without a model, the rest written (the log says which)
        print(f"rtls-eval fit exited with {code}; the end of {log}:\n"
              + "\n".join(log.read_text().splitlines()[-15:]))
    return time.perf_counter() - t


def compare_engines(mem: object, dask_doc: dict[str, object]) -> None:
    """Print the in-memory result next to the Dask one (results.json) at 10^7."""
    c = mem.configurations[0]  # type: ignore[attr-defined]
    d = dask_doc["configurations"][0]  # type: ignore[index]
    g = d["gamma"]
    st = d["stats_m"]
    rel = abs(g["shape"] - c.gamma.shape) / c.gamma.shape
    print(f"10^7 in memory vs on the cluster: n {c.n:,} / {d['n']:,}; alpha "
          f"{c.gamma.shape:.6f} / {g['shape']:.6f} (relative difference {rel:.1e}); mean "
          f"{c.stats.mean:.6f} / {st['mean']:.6f} m; p95 {c.stats.p95:.6f} / "
          f"{st['p95']:.6f} m (histogram bins of 1 um)")


def partition_work_in_one_process(manifest: Path) -> float:
    """What the workers do with each part (read, prepare, align, summarise), for every
    part of a store in this process: seconds per 10^6 samples."""
    from rtls_eval.campaign import load_campaign
    from rtls_eval.engine.dask import SERIES_LIMIT, _config_part, _read_part, _Task
    from rtls_eval.engine.plan import make_plan
    from rtls_eval.io.store import source_parts
    from rtls_eval.models.summary import DEFAULT_WIDTH_M

    plan = make_plan(load_campaign(manifest))
    cfg = plan.configurations[0]
    task = _Task(cfg, plan.sources[cfg.source], DEFAULT_WIDTH_M, SERIES_LIMIT,
                 ship_series=False)
    rows = 0
    t = time.perf_counter()
    for part in source_parts(plan.campaign.sources[cfg.source].path):
        df = _read_part(str(part))
        rows += len(df)
        _config_part(df, task)
    return (time.perf_counter() - t) / rows * 1e6


def main_separate(args: argparse.Namespace, d: Path, n: int) -> None:
    from distributed import Client

    from rtls_eval.engine import evaluate
    from rtls_eval.engine.ingest import ingest

    t = time.perf_counter()
    small = make_campaign(d / "small", min(n, 10_000_000))
    big = make_campaign(d / "big", n)
    t_write = time.perf_counter() - t
    print(f"written {n:,} + {min(n, 10**7):,} samples as Parquet files of {PER_FILE:,} in "
          f"{t_write:.0f} s")
    t = time.perf_counter()
    rep_big = ingest(big, d / "store-big")
    t_ing = time.perf_counter() - t
    print(f"ingest {n:,}: {t_ing:.0f} s ({n / t_ing / 1e6:.1f} M samples/s), "
          f"{rep_big.parts} Parquet parts")
    if args.drop_raw:
        shutil.rmtree(d / "big" / "uwb")
    rep_small = ingest(small, d / "store-small")
    per_part_1e6 = partition_work_in_one_process(rep_small.manifest)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        r_mem = evaluate(small, compare=False)
        t_mem = time.perf_counter() - t
    with separate_cluster(d) as address:
        client = Client(address, timeout=60)
        try:
            client.wait_for_workers(2, timeout=120)
            cpu0 = worker_cpu(client)
            t_small = cli_fit(rep_small.manifest, d / "out-small", address)
            cpu1 = worker_cpu(client)
            t_big = cli_fit(rep_big.manifest, d / "out-big", address)
            cpu2 = worker_cpu(client)
            peaks = worker_peak(client)
        finally:
            client.close()
    doc_small = json.loads((d / "out-small" / "results.json").read_text())
    doc_big = json.loads((d / "out-big" / "results.json").read_text())
    per_small = sum(cpu1[w] - cpu0[w] for w in cpu0) / (rep_small.parts or 1)
    per_big = sum(cpu2[w] - cpu1[w] for w in cpu1) / (rep_big.parts or 1)
    print(f"in-memory engine, one process, 10^7 samples: {t_mem:6.1f} s "
          f"({t_mem / 10:.2f} s per 10^6 samples)")
    print(f"the workers' per-partition work (read, align, summarise) in one process, 10^7 "
          f"store: {per_part_1e6:.2f} s per 10^6 samples")
    print("cluster (dask scheduler + 2 dask worker processes), `rtls-eval fit --engine dask "
          "--scheduler`:")
    print(f"  10^7: {t_small:6.1f} s (in-memory / cluster {t_mem / t_small:.2f}); workers' "
          f"CPU {per_small:.2f} s per partition ({rep_small.parts} parts)")
    print(f"  {n:.0e}: {t_big:6.1f} s ({n / t_big / 1e6:.2f} M samples/s; "
          f"{t_big / t_small:.0f}x the 10^7 time for {n / 10**7:.0f}x the samples); workers' "
          f"CPU {per_big:.2f} s per partition of {n / rep_big.parts / 1e6:.2f} x 10^6 "
          f"samples ({per_big * rep_big.parts / n * 1e6:.2f} s per 10^6, against "
          f"{per_part_1e6:.2f} s for the same work in one process at 10^7)")
    for w, p in peaks.items():
        print(f"  worker {w}: peak RSS {p / 1e9:.2f} GB (limit 4 GB)")
    c = doc_big["configurations"][0]
    print(f"fitted at {n:.0e}: n = {c['n']:,}, alpha = {c['gamma']['shape']:.4f}, beta = "
          f"{c['gamma']['scale_m']:.5f} m (generated 2.5, 0.06)")
    compare_engines(r_mem, doc_small)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=float, default=1e8)
    ap.add_argument("--keep", type=Path, default=None, help="keep the data in this folder")
    ap.add_argument("--cluster", choices=("local", "processes"), default="local")
    ap.add_argument("--drop-raw", action="store_true",
                    help="delete the generated Parquet files once ingested (disk space)")
    args = ap.parse_args()
    if args.cluster == "processes":
        if args.keep is not None:  # kept, also when a step fails
            args.keep.mkdir(parents=True, exist_ok=True)
            main_separate(args, args.keep, int(args.samples))
        else:
            with tempfile.TemporaryDirectory() as tmp:
                main_separate(args, Path(tmp), int(args.samples))
        return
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
