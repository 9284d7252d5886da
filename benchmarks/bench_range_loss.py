"""Which loss the range-log solver should use by default: its mean error against plain
least squares and a fixed Huber threshold, on simulated range logs with known truth
(rtls_eval.simulate.range_log_campaign: 8 anchors, per-anchor biases of sd 0.2 m, 5 cm
noise, and 0 % or 2 % NLOS ranges 1-3 m long).

The targets (issue 39): with biases and no outliers the default is within 5 % of least
squares; with 2 % NLOS outliers it is better than least squares.

Run: ``.venv/bin/python benchmarks/bench_range_loss.py [--seeds 5]``
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import rtls_eval
from rtls_eval.simulate import range_log_campaign

#: The solvers compared: the default ("reject"), plain least squares, the old fixed Huber.
LOSSES: dict[str, float | str | None] = {"default (reject)": None, "least squares": "none",
                                         "Huber 0.15 m": 0.15}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    print(f"{'NLOS':>5} {'seed':>4} " + " ".join(f"{name:>17}" for name in LOSSES)
          + "  default / LS")
    worst = {0.0: 0.0, 0.02: -1.0}
    with tempfile.TemporaryDirectory() as tmp:
        for nlos in (0.0, 0.02):
            for seed in range(1, args.seeds + 1):
                means = {}
                for name, loss in LOSSES.items():
                    folder = Path(tmp) / f"{nlos}-{seed}-{len(means)}"
                    manifest = range_log_campaign(folder, nlos_fraction=nlos, huber_m=loss,
                                                  seed=seed)
                    result = rtls_eval.evaluate(manifest, models=False)
                    means[name] = result["tag0"].stats.mean
                ratio = means["default (reject)"] / means["least squares"]
                worst[nlos] = (max(worst[nlos], abs(ratio - 1)) if nlos == 0.0
                               else max(worst[nlos], ratio))
                print(f"{100 * nlos:4.0f}% {seed:4d} "
                      + " ".join(f"{100 * v:14.2f} cm" for v in means.values())
                      + f"  {ratio:8.3f}")
    print(f"no outliers: the default is within {100 * worst[0.0]:.1f} % of least squares "
          "(target 5 %)")
    print(f"2 % NLOS: the default's mean error is at most {worst[0.02]:.2f} x least "
          "squares' (target < 1)")


if __name__ == "__main__":
    main()
