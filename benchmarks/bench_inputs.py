"""Inputs as users have them (issue 17). Prints ratios measured in this run.

1. Reading an N-row semicolon CSV with ISO date-times (``t;id;x;y``, local times in a named
   zone) with :func:`rtls_eval.io.tabular.read_csv` against ``pandas.read_csv`` with the same
   options plus ``pandas.to_datetime`` and the zone (target <= 1.2x).
2. Multilateration throughput: 4 anchors, 2D with a known height (target >= 10^5 fixes/s).

Run: ``.venv/bin/python benchmarks/bench_inputs.py [--rows 10000000] [--fixes 1000000]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from _timing import best_of
from rtls_eval.io.tabular import read_csv
from rtls_eval.multilateration import multilaterate


def write_csv(path: Path, rows: int) -> None:
    rng = np.random.default_rng(0)
    t = pd.Timestamp("2022-08-15 09:00:00") + pd.to_timedelta(np.arange(rows) * 10, unit="ms")
    text = t.strftime("%Y-%m-%d %H:%M:%S.%f").str[:-3]
    df = pd.DataFrame({"time": text, "id": rng.choice(["tag1", "tag2", "tag3"], rows),
                       "x": rng.uniform(0, 40, rows).round(3),
                       "y": rng.uniform(0, 20, rows).round(3)})
    df.to_csv(path, sep=";", index=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rows", type=int, default=10_000_000)
    ap.add_argument("--fixes", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "export.csv"
        t0 = time.perf_counter()
        write_csv(p, a.rows)
        print(f"wrote {a.rows:,} rows ({p.stat().st_size / 1e6:.0f} MB) in "
              f"{time.perf_counter() - t0:.1f} s")
        cols = {"t_s": "time", "id": "id", "x_m": "x", "y_m": "y"}

        def ours() -> None:
            _, meta = read_csv(p, columns=cols, timezone="Europe/Copenhagen")
            assert meta.rows == a.rows

        def pandas_only() -> None:
            raw = pd.read_csv(p, sep=";", skipinitialspace=True, encoding="utf-8-sig")
            t = pd.to_datetime(raw["time"], format="ISO8601")
            t = t.dt.tz_localize("Europe/Copenhagen", ambiguous="raise", nonexistent="raise")
            assert len(t) == a.rows

        base = best_of(pandas_only, a.repeat)
        mine = best_of(ours, a.repeat)
        print(f"read {a.rows:,} rows: read_csv {mine:.2f} s, pandas.read_csv + to_datetime "
              f"{base:.2f} s: {mine / base:.2f}x (target <= 1.2x)")
    rng = np.random.default_rng(1)
    anchors = np.array([[0.0, 0.0, 2.5], [30.0, 0.0, 2.5], [30.0, 20.0, 2.5], [0.0, 20.0, 2.5]])
    p = np.c_[rng.uniform(2, 28, a.fixes), rng.uniform(2, 18, a.fixes), np.full(a.fixes, 1.0)]
    r = np.linalg.norm(p[:, None, :] - anchors[None, :, :], axis=2)
    r += rng.normal(0, 0.05, r.shape)
    r[rng.random(r.shape) < 0.05] += 1.0
    secs = best_of(lambda: multilaterate(r, anchors, tag_z_m=1.0), a.repeat)
    fx = multilaterate(r, anchors, tag_z_m=1.0)
    err = np.hypot(*(fx.position_m - p[:, :2]).T)
    print(f"multilateration: {a.fixes:,} fixes of 4 ranges in {secs:.2f} s = "
          f"{a.fixes / secs:,.0f} fixes/s (target >= 100,000); median error "
          f"{100 * np.median(err):.1f} cm, {int((~fx.converged).sum())} not converged")


if __name__ == "__main__":
    main()
