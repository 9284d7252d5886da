"""Ingest of a 10^6-message Pozyx capture (rtls-eval JSONL): read_pozyx vs pandas.

Prints messages/s of :func:`rtls_eval.io.pozyx.read_pozyx` and its ratio to
``pandas.read_json(lines=True)`` on the same file, in the same run (targets: >= 500,000
messages/s and >= 10x), its ratio to the floor of pyarrow's JSON reader parsing the same
file with the same schema, and the reader's peak memory next to the file and output sizes
(measured in a fresh process, so that the peak is the reader's own).

    .venv/bin/python benchmarks/bench_ingest.py [--messages 1000000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

from rtls_eval.io.captures import capture_line

sys.path.insert(0, str(Path(__file__).parent))
from _timing import best_of


def make_capture(path: Path, n: int, seed: int = 0) -> Path:
    """``n`` Pozyx v1 messages of 20 tags, one update each, as the local stream sends."""
    rng = np.random.default_rng(seed)
    xs = rng.integers(0, 50_000, n)
    ys = rng.integers(0, 30_000, n)
    with path.open("wb") as fh:
        for k in range(n):
            t = round(1_700_000_000 + k * 1e-3, 3)
            upd = {"version": "1", "alive": True, "tagId": str(27000 + k % 20),
                   "success": True, "timestamp": t,
                   "data": {"tagData": {}, "anchorData": [],
                            "coordinates": {"x": int(xs[k]), "y": int(ys[k]), "z": 783},
                            "orientation": {"yaw": 3.437, "roll": -0.003, "pitch": -0.036},
                            "metrics": {"latency": 33.6,
                                        "rates": {"update": 12.9, "success": 12.9}}}}
            fh.write(capture_line(round(t + 0.03, 6), "tags", 1, False,
                                  orjson.dumps([upd]))[0])
    return path


# VmHWM (peak resident set of this process image), not ru_maxrss, which Linux keeps across
# exec and would report the parent's peak.
PEAK = """
import sys
from rtls_eval.io.pozyx import read_pozyx
def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
before = hwm()
df, meta = read_pozyx(sys.argv[1])
print(before, hwm(), int(df.memory_usage(deep=True).sum()), len(df))
"""


def json_floor(path: Path) -> None:
    """The floor of the fast path: pyarrow's JSON reader on the whole capture with the
    reader's envelope schema and options (what :func:`read_pozyx` adds is the records,
    the checks and the frame)."""
    import pyarrow as pa
    import pyarrow.json as pj

    from rtls_eval.io.pozyx import ENVELOPE

    po = pj.ParseOptions(explicit_schema=ENVELOPE, unexpected_field_behavior="ignore")
    ro = pj.ReadOptions(block_size=4 << 20, use_threads=True)
    pj.read_json(pa.BufferReader(pa.py_buffer(path.read_bytes())), parse_options=po,
                 read_options=ro)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    import pandas as pd

    from rtls_eval.io.pozyx import read_pozyx

    with tempfile.TemporaryDirectory() as d:
        path = make_capture(Path(d) / "capture.jsonl", args.messages)
        size = path.stat().st_size
        print(f"capture: {args.messages:,} messages, {size / 1e6:,.0f} MB")
        df, meta = read_pozyx(path)
        assert len(df) == args.messages and not meta.skipped
        t_fast = best_of(lambda: read_pozyx(path), args.repeat)
        t_floor = best_of(lambda: json_floor(path), args.repeat)
        out = subprocess.run([sys.executable, "-c", PEAK, str(path)], capture_output=True,
                             text=True, check=True).stdout.split()
        before, after, frame, rows = map(int, out)
        t0 = time.perf_counter()
        ref = pd.read_json(path, lines=True)
        t_pd = time.perf_counter() - t0
        assert len(ref) == args.messages
        del ref
    rate = args.messages / t_fast
    print(f"read_pozyx:                 {t_fast:6.2f} s  {rate:12,.0f} messages/s "
          f"(target >= 500,000)")
    print(f"pandas.read_json(lines):    {t_pd:6.2f} s  {args.messages / t_pd:12,.0f} "
          f"messages/s (envelope only, payload left as Python objects)")
    print(f"ratio pandas / read_pozyx:  {t_pd / t_fast:6.1f}x (target >= 10x)")
    print(f"pyarrow read_json (floor):  {t_floor:6.2f} s  {args.messages / t_floor:12,.0f} "
          f"messages/s (the same file and schema, one call, no records or checks)")
    print(f"ratio read_pozyx / floor:   {t_fast / t_floor:6.2f}x (issue 19: >= 1 M/s, where "
          f"the floor was 1.1-1.8 M/s)")
    print(f"memory: file {size / 1e6:,.0f} MB, output frame {frame / 1e6:,.0f} MB "
          f"({rows:,} rows), reader peak RSS {after / 1e6:,.0f} MB (interpreter and imports "
          f"{before / 1e6:,.0f} MB)")


if __name__ == "__main__":
    main()
