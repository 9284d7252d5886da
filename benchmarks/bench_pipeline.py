"""Pipeline benchmarks (issue: core pipeline). Prints ratios measured in this run.

1. End-to-end ``rtls-eval fit`` of a simulated campaign with about 10^7 UWB samples (Parquet
   sources): wall time and peak memory of the process, and the ratio to the floor of just
   reading the same Parquet files.
2. Mobile alignment throughput: :func:`rtls_eval.align.align_route` against a bare
   ``np.interp`` of x and y on the same arrays.

Run: ``.venv/bin/python benchmarks/bench_pipeline.py [--uwb-samples N]``
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from _timing import best_of
from rtls_eval.align import Route, align_route
from rtls_eval.simulate import SimulationSettings, simulate_campaign
from rtls_eval.site import derive_layout


def io_floor(files: list[Path], errors_dir: Path) -> tuple[float, float, float]:
    """The I/O floor of a fit (issue 19): reading the Parquet sources (best of 3) plus
    writing the per-sample errors files the fit produced, same rows, columns and lz4
    compression (best of 3). Returns (read, write, total) [s]."""
    t_read = best_of(lambda: [pq.read_table(f) for f in files], repeat=3)
    tables = [pq.read_table(f) for f in sorted(errors_dir.glob("*.parquet"))]
    with tempfile.TemporaryDirectory() as w:
        t_write = best_of(lambda: [pq.write_table(tb, f"{w}/{k}.parquet", compression="lz4")
                                   for k, tb in enumerate(tables)], repeat=3)
    return t_read, t_write, t_read + t_write


def _pss(pid: int) -> int:
    """Proportional set size [bytes] of process ``pid``: its resident pages, each shared
    page divided among the processes sharing it (a forked figure worker's pages that its
    parent holds too count once in a sum); 0 once it has ended."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            return next((int(ln.split()[1]) * 1024 for ln in fh if ln.startswith("Pss:")), 0)
    except (FileNotFoundError, ProcessLookupError):
        return 0


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants' pids (those still running)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(k) for k in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError):
            pass
    return sorted(out)


def tree_pss_peak(proc: subprocess.Popen[str]) -> int:
    """The largest sum of the proportional set sizes of ``proc`` and its descendants (the
    fit's figure worker) [bytes], sampled every 10 ms until ``proc`` ends: the memory the
    tree holds (a sum of resident sets would count the pages a fork shares twice). A sample
    during which a process started or ended is dropped: a parent read before its fork
    (whole) and its child after (half of the same pages) would count them one and a half
    times."""
    peak = 0
    while proc.poll() is None:
        pids = _tree(proc.pid)
        total = sum(_pss(p) for p in pids)
        if _tree(proc.pid) == pids:
            peak = max(peak, total)
        time.sleep(0.01)
    return peak


def bench_fit(n_uwb: int) -> None:
    # Two static UWB sessions (tripod, human) of 11 points at 50 Hz carry ~all UWB samples.
    dwell = n_uwb / (2 * 11 * 50.0)
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        manifest = simulate_campaign(d, settings=SimulationSettings(dwell_s=dwell),
                                     fmt="parquet")
        t_sim = time.perf_counter() - t
        files = sorted(Path(d).glob("*.parquet"))
        n_rows = {f.name: pq.ParquetFile(f).metadata.num_rows for f in files}
        uwb = sum(v for k, v in n_rows.items() if k.startswith("uwb"))
        print(f"fit end-to-end: {uwb:,} UWB samples ({sum(n_rows.values()):,} rows in all), "
              f"simulated in {t_sim:.1f} s")
        floor = None
        for label, extra in (("Table 3 only (--no-models --no-figures)",
                              ["--no-models", "--no-figures"]),
                             ("Table 3 and figures (--no-models)", ["--no-models"]),
                             ("everything (Tables 3-6, block intervals with 1000 simulated "
                              "series, model comparison, figures)", [])):
            args = ["fit", str(manifest), "--out", d + "/out", "-q", *extra]
            code = (
                "import sys, time\n"
                "t = time.perf_counter()\n"
                "from rtls_eval.cli import main\n"
                "try:\n"
                f"    main({args!r})\n"
                "except SystemExit:\n"
                "    pass\n"
                "print('WALL', time.perf_counter() - t)\n"
                "print('RSS', [int(ln.split()[1]) for ln in open('/proc/self/status')\n"
                "              if ln.startswith('VmHWM:')][0])\n"
            )
            with tempfile.TemporaryFile("w+") as log:  # not a pipe: nothing waits on it
                proc = subprocess.Popen([sys.executable, "-c", code], stdout=log,
                                        stderr=subprocess.STDOUT, text=True)
                tree_peak = tree_pss_peak(proc)
                log.seek(0)
                stdout = log.read()
            if proc.returncode:
                raise RuntimeError(stdout)
            vals = dict(line.split() for line in stdout.splitlines()
                        if line.startswith(("WALL", "RSS")))
            wall = float(vals["WALL"])
            rss_gb = int(vals["RSS"]) * 1024 / 1e9  # VmHWM: not ru_maxrss, which a forked
            # child inherits from this (large) benchmark process
            if floor is None:  # the errors files are the same in every mode
                t_read, t_write, floor = io_floor(files, Path(d) / "out" / "errors")
                print(f"  I/O floor: reading the Parquet sources {t_read:.2f} s + writing the "
                      f"errors files (lz4) {t_write:.2f} s = {floor:.2f} s")
            target = "2x" if "Table 3 only" in label else "3x"
            print(f"  {label}: wall {wall:.2f} s, {wall / floor:.1f}x the I/O floor (target "
                  f"<= {target}); peak RSS {rss_gb:.2f} GB (target <= 1 GB); with the "
                  "figure worker (proportional set sizes, sampled every 10 ms): "
                  f"{tree_peak / 1e9:.2f} GB")


def bench_align(n: int) -> None:
    gt = derive_layout().points
    names = list(gt["point"]) + list(gt["point"])[-2::-1]
    xy = gt.set_index("point").loc[names, ["x_m", "y_m"]].to_numpy()
    seg = np.hypot(*np.diff(xy, axis=0).T)
    ts = np.concatenate([[0.0], np.cumsum(seg)])
    route = Route(tuple(names), xy, ts)
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(-1.0, ts[-1] + 1.0, n))
    pos = pd.DataFrame({"t_s": t, "system": "uwb", "id": "1", "x_m": rng.normal(size=n),
                        "y_m": rng.normal(size=n), "z_m": np.nan})

    def bare() -> None:
        np.interp(t, ts, xy[:, 0])
        np.interp(t, ts, xy[:, 1])

    t_bare = best_of(bare)
    t_ours = best_of(lambda: align_route(pos, route, gt))
    print(f"mobile alignment, {n:,} samples on a {len(names)}-vertex route:")
    print(f"  bare np.interp x+y {n / t_bare / 1e6:.1f} M samples/s, align_route "
          f"{n / t_ours / 1e6:.1f} M samples/s: {t_bare / t_ours:.2f}x of bare "
          f"(target >= 0.5x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uwb-samples", type=int, default=10_000_000)
    ap.add_argument("--align-samples", type=int, default=10_000_000)
    a = ap.parse_args()
    bench_align(a.align_samples)
    bench_fit(a.uwb_samples)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"(benchmark process peak RSS {rss:.2f} GB)")


if __name__ == "__main__":
    main()
