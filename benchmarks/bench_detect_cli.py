"""The one-line detection command against a py-motmetrics script, as a user runs them
(issue 44): ``rtls-eval detect TRUTH DETECTIONS --gate-m 0.5 --json`` and a ``python``
script that reads the same two CSV files with pandas and computes MOTA, IDF1, switches,
MT and fragmentations with py-motmetrics' accumulator on the same Euclidean distances and
gate. Each is a new process (start-up and imports included), best of --repeat; printed:
the wall time and peak memory of each and their ratio, at 40 frames (a WILDTRACK-sized
evaluation set) and at --frames (where the work, not the start-up, dominates), and whether
the two agree.

py-motmetrics is installed by the test environment (``pip install -e '.[dev]'``).

Run: ``.venv/bin/python benchmarks/bench_detect_cli.py [--frames 2000] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_tracking import scene

MOTMETRICS = """
import sys
import numpy as np, pandas as pd, motmetrics as mm
gt, dt = pd.read_csv(sys.argv[1]), pd.read_csv(sys.argv[2])
gate = float(sys.argv[3])
acc = mm.MOTAccumulator(auto_id=True)
g_by, d_by = dict(tuple(gt.groupby("t_s"))), dict(tuple(dt.groupby("t_s")))
for t in sorted(set(g_by) | set(d_by)):
    g, d = g_by.get(t, gt.iloc[:0]), d_by.get(t, dt.iloc[:0])
    gx, dx = g[["x_m", "y_m"]].to_numpy(), d[["x_m", "y_m"]].to_numpy()
    dist = np.hypot(gx[:, None, 0] - dx[None, :, 0], gx[:, None, 1] - dx[None, :, 1])
    dist[dist > gate] = np.nan
    acc.update(g["id"].tolist(), d["id"].tolist(), dist)
s = mm.metrics.create().compute(acc, metrics=[
    "mota", "idf1", "num_switches", "mostly_tracked", "num_fragmentations"], name="s")
print(s.iloc[0].to_json())
"""


#: Both commands run as a user's would: with Python's bytecode cache (a machine that sets
#: PYTHONDONTWRITEBYTECODE compiles every module of both at every start).
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def write(folder: Path, frames: int, people: int) -> tuple[Path, Path]:
    """The scene of bench_tracking.py as two CSV files (t_s = frame / 10)."""
    gt, det = scene(frames, people)
    cols = ["t_s", "id", "x_m", "y_m"]
    paths = folder / f"truth_{frames}.csv", folder / f"det_{frames}.csv"
    for arr, p in zip((gt, det), paths, strict=True):
        df = pd.DataFrame(arr, columns=cols)
        df["t_s"] = df["t_s"] / 10.0
        df["id"] = df["id"].astype(int)
        df.to_csv(p, index=False)
    return paths


def timed(cmd: list[str], repeat: int) -> tuple[float, float, str]:
    """Best wall time [s] of ``repeat`` runs of ``cmd``, the peak resident memory of a run
    [MB] and its output."""
    best, peak, out = np.inf, 0.0, ""
    for _ in range(repeat):
        with tempfile.TemporaryFile() as fh:
            t = time.perf_counter()
            p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.DEVNULL, env=ENV)
            _, status, usage = os.wait4(p.pid, 0)  # this child's own peak
            best = min(best, time.perf_counter() - t)
            p.returncode = os.waitstatus_to_exitcode(status)
            if p.returncode:
                raise RuntimeError(f"{cmd[:4]} failed ({p.returncode})")
            peak = max(peak, usage.ru_maxrss / 1024)
            fh.seek(0)
            out = fh.read().decode()
    return best, peak, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--people", type=int, default=20)
    ap.add_argument("--gate", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    floor, m_floor, _ = timed([sys.executable, "-c", "import pandas"], a.repeat)
    floor_ref, m_floor_ref, _ = timed([sys.executable, "-c", "import pandas, scipy.optimize"],
                                      a.repeat)
    print(f"start-up floors: a new python importing pandas (rtls-eval: its matching solves "
          f"small problems without scipy.optimize) {floor:.2f} s, peak {m_floor:.0f} MB; "
          f"pandas and scipy.optimize (py-motmetrics) {floor_ref:.2f} s, peak "
          f"{m_floor_ref:.0f} MB")
    with tempfile.TemporaryDirectory() as d:
        script = Path(d) / "motmetrics_eval.py"
        script.write_text(MOTMETRICS)
        for frames in (40, a.frames):
            truth, det = write(Path(d), frames, a.people)
            ours, m_ours, out = timed([sys.executable, "-m", "rtls_eval", "detect", str(truth),
                                       str(det), "--gate-m", str(a.gate), "--json", "-q"],
                                      a.repeat)
            ref, m_ref, ref_out = timed([sys.executable, str(script), str(truth), str(det),
                                         str(a.gate)], a.repeat)
            block = json.loads(out)["configurations"][0]["detection"]
            theirs = json.loads(ref_out)
            agree = (np.isclose(block["tracking"]["mota"], theirs["mota"])
                     and np.isclose(block["tracking"]["idf1"], theirs["idf1"])
                     and block["id_switches"] == theirs["num_switches"]
                     and block["tracking"]["fragmentations"]
                     == theirs["num_fragmentations"])
            print(f"{frames:6,} frames x {a.people} people: rtls-eval detect {ours:.2f} s "
                  f"(peak {m_ours:.0f} MB), py-motmetrics script {ref:.2f} s (peak "
                  f"{m_ref:.0f} MB): {ref / ours:.2f}x; beyond each one's floor "
                  f"{ours - floor:.2f} s against {ref - floor_ref:.2f} s "
                  f"({(ref - floor_ref) / max(ours - floor, 1e-3):.1f}x)"
                  f"; metrics agree: {agree}")
    print("target >= 3x at 40 frames")


if __name__ == "__main__":
    main()
