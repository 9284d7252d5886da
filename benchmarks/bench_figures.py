"""Figure benchmark (issue 19, target 2: <= 0.25 s per figure at any n).

Simulates a campaign of about 10^7 UWB samples (Parquet sources, as ``bench_pipeline.py``),
evaluates it once, then writes its figures with :func:`rtls_eval.output.plotting.save_figures`
three times. Each figure's time is the interval between the modification times of the files
written one after another (drawing, layout and the PNG), best of the three runs. The
reference, measured in the same process, is a bare figure: one axes, a 4000-step line, axis
labels, a title, a legend, constrained layout, the same dpi: what any matplotlib figure costs
here.

Last, the same figures drawn as ``rtls-eval fit`` draws them, on two processes
(``save_figures(processes=2)``), against one process, best of the runs.

Run: ``.venv/bin/python benchmarks/bench_figures.py [--uwb-samples N]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

import rtls_eval
from _timing import best_of
from rtls_eval.output.plotting import save_figures
from rtls_eval.simulate import SimulationSettings, simulate_campaign

TARGET_S = 0.25


def bare_figure(path: Path) -> None:
    """The reference: a one-axes figure with the decorations every study figure has."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    x = np.linspace(0.0, 100.0, 4000)
    ax.step(x, x / 100.0, where="post", label="data")
    ax.set_xlabel("error x [cm]")
    ax.set_ylabel("P(error ≤ x)")
    ax.set_title("reference", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.set_layout_engine("constrained")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_times(result: rtls_eval.CampaignResult, out: Path) -> dict[str, float]:
    """Seconds per figure of one ``save_figures`` call, from the files' modification
    times (each figure is written once it is drawn)."""
    start = time.time_ns()
    files = save_figures(result, out)
    stamps = [start] + [p.stat().st_mtime_ns for p in files]
    return {p.stem: (b - a) / 1e9 for p, a, b in zip(files, stamps[:-1], stamps[1:], strict=True)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uwb-samples", type=int, default=10_000_000)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    dwell = a.uwb_samples / (2 * 11 * 50.0)  # two static UWB sessions of 11 points, 50 Hz
    with tempfile.TemporaryDirectory() as d:
        manifest = simulate_campaign(d, settings=SimulationSettings(dwell_s=dwell),
                                     fmt="parquet")
        result = rtls_eval.evaluate(manifest, bootstrap=200, compare=False)
        n = {c.label: c.n for c in result.configurations}
        print(f"figures of a campaign of {len(n)} configurations, "
              f"{sum(n.values()):,} values (largest {max(n.values()):,})")
        bare_figure(Path(d) / "warm.png")  # fonts and caches, as a study's first figure
        t_ref = best_of(lambda: bare_figure(Path(d) / "bare.png"), repeat=5)
        runs = []
        walls = {1: [], 2: []}
        for k in range(a.runs):
            runs.append(figure_times(result, Path(d) / f"figures{k}"))
            walls[1].append(sum(runs[-1].values()))
            print(f"  run {k + 1}: {sum(runs[-1].values()):.2f} s for {len(runs[-1])} "
                  f"figures, {sum(runs[-1].values()) / len(runs[-1]):.3f} s each")
            t = time.perf_counter()  # the same figures, a second process drawing some
            save_figures(result, Path(d) / f"two{k}", processes=2)
            walls[2].append(time.perf_counter() - t)
    best = {name: min(r[name] for r in runs) for name in runs[0]}
    print(f"  reference (a bare one-axes figure): {t_ref:.3f} s")
    print(f"  {'figure':<26} {'best [s]':>8} {'/ bare':>7}  target <= {TARGET_S} s")
    for name, t in best.items():
        print(f"  {name:<26} {t:8.3f} {t / t_ref:7.1f}  {'met' if t <= TARGET_S else 'NOT met'}")
    met = sum(t <= TARGET_S for t in best.values())
    print(f"  {met} of {len(best)} figures within {TARGET_S} s; mean "
          f"{sum(best.values()) / len(best):.3f} s, largest {max(best.values()):.3f} s")
    one, two = min(walls[1]), min(walls[2])
    print(f"  all of them, best of {a.runs}: one process {one:.2f} s, two processes (as "
          f"rtls-eval fit draws them) {two:.2f} s: {two / one:.2f}x, "
          f"{two / len(best):.3f} s per figure")


if __name__ == "__main__":
    main()
