"""Tracking metrics against py-motmetrics (issue 43). Prints ratios measured in this run.

10^4 frames x 40 people with track ids (misses, noise, identity swaps, restarted tracks,
clutter): :func:`rtls_eval.tracking.tracking_metrics` (CLEAR-MOT, IDF1 and HOTA) against
py-motmetrics' accumulator and ``compute`` of MOTA, IDF1, MT/PT/ML and fragmentations on
the same Euclidean distances and gate (target >= 10x faster); the metrics must agree, and
the peak memory of each is printed (tracemalloc).

py-motmetrics is installed by the test environment (``pip install -e '.[dev]'``).

Run: ``.venv/bin/python benchmarks/bench_tracking.py [--frames 10000] [--people 40]``
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import motmetrics as mm
import numpy as np
import scipy.optimize  # noqa: F401  (imported before timing: py-motmetrics has it loaded)

from rtls_eval.tracking import tracking_metrics


def scene(frames: int, people: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 40, (people, 2))
    vel = rng.normal(0, 0.05, (people, 2))
    track = np.arange(people) + 10_000
    new = 20_000
    gt_rows, det_rows = [], []
    for f in range(frames):
        pos += vel
        pos %= 40
        seen = rng.random(people) < 0.95
        hit = seen & (rng.random(people) < 0.9)
        restart = hit & (rng.random(people) < 0.002)
        track[restart] = new + np.arange(int(restart.sum()))
        new += int(restart.sum())
        if rng.random() < 0.01:
            a, b = rng.choice(people, 2, replace=False)
            track[[a, b]] = track[[b, a]]
        p = np.flatnonzero(seen)
        gt_rows.append(np.c_[np.full(p.size, f), p, pos[p]])
        q = np.flatnonzero(hit)
        det_rows.append(np.c_[np.full(q.size, f), track[q], pos[q] + rng.normal(0, 0.15,
                                                                                 (q.size, 2))])
        k = rng.poisson(0.5)
        det_rows.append(np.c_[np.full(k, f), new + np.arange(k), rng.uniform(0, 40, (k, 2))])
        new += k
    return np.concatenate(gt_rows), np.concatenate(det_rows)


def py_motmetrics(gt: np.ndarray, det: np.ndarray, gate: float) -> dict[str, float]:
    acc = mm.MOTAccumulator(auto_id=False)
    g_cut = np.searchsorted(gt[:, 0], np.arange(int(gt[-1, 0]) + 2))
    d_cut = np.searchsorted(det[:, 0], np.arange(int(gt[-1, 0]) + 2))
    for f in range(g_cut.size - 1):
        g, d = gt[g_cut[f]:g_cut[f + 1]], det[d_cut[f]:d_cut[f + 1]]
        dist = np.hypot(g[:, None, 2] - d[None, :, 2], g[:, None, 3] - d[None, :, 3])
        dist[dist > gate] = np.nan
        acc.update(g[:, 1].astype(int), d[:, 1].astype(int), dist, frameid=f)
    s = mm.metrics.create().compute(acc, metrics=[
        "mota", "idf1", "num_switches", "mostly_tracked", "num_fragmentations"], name="s")
    return s.iloc[0].to_dict()


def measured(fn, *args):
    """The result and wall time of ``fn(*args)``, then its peak traced memory in a second
    call (tracemalloc slows numpy code, so the time is taken without it)."""
    t = time.perf_counter()
    out = fn(*args)
    secs = time.perf_counter() - t
    tracemalloc.start()
    fn(*args)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return out, secs, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--people", type=int, default=40)
    ap.add_argument("--gate", type=float, default=0.5)
    a = ap.parse_args()
    gt, det = scene(a.frames, a.people)
    print(f"{a.frames:,} frames, {len(gt):,} truth rows, {len(det):,} detections")
    ours, t_ours, m_ours = measured(
        tracking_metrics, gt[:, 0], gt[:, 1], gt[:, 2:], det[:, 0], det[:, 1], det[:, 2:],
        a.gate)
    same, t_same, m_same = measured(
        lambda *x: tracking_metrics(*x, hota=False), gt[:, 0], gt[:, 1], gt[:, 2:],
        det[:, 0], det[:, 1], det[:, 2:], a.gate)
    ref, t_ref, m_ref = measured(py_motmetrics, gt, det, a.gate)
    agree = (np.isclose(ours.mota, ref["mota"]) and np.isclose(ours.idf1, ref["idf1"])
             and ours.id_switches == ref["num_switches"]
             and ours.mostly_tracked == ref["mostly_tracked"]
             and ours.fragmentations == ref["num_fragmentations"])
    print(f"rtls-eval (CLEAR-MOT + IDF1 + HOTA): {t_ours:.2f} s, peak {m_ours / 1e6:.0f} MB; "
          f"MOTA {ours.mota:.4f}, IDF1 {ours.idf1:.4f}, HOTA {ours.hota:.4f}")
    print(f"py-motmetrics (CLEAR-MOT + IDF1): {t_ref:.2f} s, peak {m_ref / 1e6:.0f} MB; "
          f"MOTA {ref['mota']:.4f}, IDF1 {ref['idf1']:.4f}")
    print(f"rtls-eval, the same metrics (CLEAR-MOT + IDF1, no HOTA): {t_same:.2f} s, peak "
          f"{m_same / 1e6:.0f} MB")
    print(f"ratio on the same metrics: {t_ref / t_same:.1f}x faster (target >= 10x); with "
          f"HOTA besides: {t_ref / t_ours:.1f}x; memory {m_ref / m_ours:.1f}x less; metrics "
          f"agree: {agree and np.isclose(same.mota, ours.mota)}")


if __name__ == "__main__":
    main()
