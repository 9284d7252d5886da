"""rtls-eval against evo on the same trajectories (issue 19, target 7).

A simulated walk: a reference trajectory (motion capture) of 2N poses at 200 Hz and an
estimate of N poses at 100 Hz on every other reference time, with 5 cm Gaussian noise in x
and y. evo reads TUM files (``evo_ape tum REF EST``: nearest-time association, translation
APE); rtls-eval reads the same poses as CSV (a ``[[mobile]]`` configuration with a
trajectory reference, interpolated in time). Because each estimate sits on a reference
time, both compare the same pairs: the script checks that the two RMSEs agree.

Each tool runs in its own process; wall time and peak RSS (``wait4``) are measured per run,
and the ratios evo / rtls-eval are printed. evo is not a dependency of rtls-eval: install it
in a separate environment (``python -m venv /somewhere/evo && /somewhere/evo/bin/pip
install evo``) and pass ``--evo /somewhere/evo/bin/evo_ape`` (default: ``evo_ape`` on PATH).
``--evo-limit-gb`` runs evo under an address-space limit, so that a size it cannot hold
fails instead of exhausting the machine (at 10^7 poses evo peaks near 20 GB).

Run: ``.venv/bin/python benchmarks/bench_evo.py [--sizes 100000 1000000 10000000]``
"""

from __future__ import annotations

import argparse
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pcsv


def write_trajectories(d: Path, n: int, seed: int = 0) -> float:
    """Reference (2n poses, TUM and CSV) and estimate (n poses, TUM and CSV) of a walk; the
    campaign manifest for rtls-eval. Returns the RMSE of the noise actually drawn [m]."""
    rng = np.random.default_rng(seed)
    t_ref = 1.7e9 + np.arange(2 * n) / 200.0
    s = np.arange(2 * n) / 200.0
    x_ref = 5.0 + 4.0 * np.cos(s / 20.0)  # a slow loop of the floor, ~1 m/s
    y_ref = 5.0 + 4.0 * np.sin(s / 20.0)
    t_est, xe, ye = t_ref[::2], x_ref[::2].copy(), y_ref[::2].copy()
    dx, dy = rng.normal(0.0, 0.05, n), rng.normal(0.0, 0.05, n)
    xe += dx
    ye += dy
    zeros, ones = np.zeros(2 * n), np.ones(2 * n)
    tum = pcsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    pcsv.write_csv(pa.table({"t": t_ref, "x": x_ref, "y": y_ref, "z": zeros, "qx": zeros,
                             "qy": zeros, "qz": zeros, "qw": ones}), d / "ref.tum", tum)
    pcsv.write_csv(pa.table({"t": t_est, "x": xe, "y": ye, "z": zeros[:n], "qx": zeros[:n],
                             "qy": zeros[:n], "qz": zeros[:n], "qw": ones[:n]}),
                   d / "est.tum", tum)
    pcsv.write_csv(pa.table({"t_s": t_ref, "x_m": x_ref, "y_m": y_ref}), d / "ref.csv")
    pcsv.write_csv(pa.table({"t_s": t_est, "x_m": xe, "y_m": ye}), d / "est.csv")
    (d / "campaign.toml").write_text(
        '[campaign]\nname = "evo comparison"\n\n'
        '[sources.est]\nsystem = "uwb"\nformat = "csv"\npath = "est.csv"\n\n'
        '[[mobile]]\nname = "walk"\nsource = "est"\n'
        'reference = { path = "ref.csv" }\n')
    return float(np.sqrt(np.mean(dx * dx + dy * dy)))


#: Runs argv[1:] and reports its peak RSS on the last stderr line. A child's ru_maxrss
#: starts from its parent's resident set at the fork, so the command is forked from this
#: small shim, not from the benchmark process (which held the trajectories).
SHIM = """
import os, sys
pid = os.fork()
if pid == 0:
    os.execvp(sys.argv[1], sys.argv[1:])
_, status, usage = os.wait4(pid, 0)
sys.stderr.write(f"\\nSHIM {os.waitstatus_to_exitcode(status)} {usage.ru_maxrss}\\n")
"""


def run(cmd: list[str], limit_gb: float | None = None) -> tuple[float, float, int, str]:
    """Wall time [s], peak RSS [GB], exit code and output of ``cmd`` in its own process."""

    def limit() -> None:
        if limit_gb is not None:
            b = int(limit_gb * 1e9)
            resource.setrlimit(resource.RLIMIT_AS, (b, b))

    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", SHIM, *cmd], capture_output=True, text=True,
                       preexec_fn=limit)
    wall = time.perf_counter() - t
    last = p.stderr.strip().splitlines()[-1].split()
    code, maxrss_kb = int(last[1]), int(last[2])
    return wall, maxrss_kb * 1024 / 1e9, code, p.stdout + p.stderr


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 10_000_000],
                    help="Estimate poses (the reference has twice as many).")
    ap.add_argument("--evo", default=shutil.which("evo_ape") or "evo_ape")
    ap.add_argument("--evo-limit-gb", type=float, default=None)
    a = ap.parse_args()
    if shutil.which(a.evo) is None and not Path(a.evo).is_file():
        sys.exit(f"evo_ape not found ({a.evo}); install evo in its own venv and pass --evo")
    cli = [sys.executable, "-m", "rtls_eval.cli"]
    print("| estimate poses | tool | wall [s] | peak RSS [GB] | RMSE [m] |")
    print("| --- | --- | --- | --- | --- |")
    ratios = []
    for n in a.sizes:
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            truth = write_trajectories(d, n)
            w_r, m_r, code, out = run([*cli, "fit", str(d / "campaign.toml"), "-o",
                                       str(d / "out"), "--no-models", "--no-figures", "-q",
                                       "--json"])
            rmse_r = float("nan")
            if code in (0, 1):
                m = re.search(rb'"rmse":\s*([0-9.eE+-]+)', out.encode())
                rmse_r = float(m.group(1)) if m else float("nan")
            w_f, m_f, _, _ = run([*cli, "fit", str(d / "campaign.toml"), "-o",
                                  str(d / "out2"), "--no-figures", "-q"])
            # the one-line command on the very TUM files evo reads
            w_t, m_t, code_t, out_t = run([*cli, "ape", str(d / "ref.tum"),
                                           str(d / "est.tum"), "--no-models", "--json", "-q"])
            mt = re.search(rb'"rmse":\s*([0-9.eE+-]+)', out_t.encode())
            rmse_t = float(mt.group(1)) if mt and code_t in (0, 1) else float("nan")
            print(f"| {n:,} | rtls-eval ape ref.tum est.tum --no-models | {w_t:.2f} | "
                  f"{m_t:.2f} | {rmse_t:.6f} |")
            print(f"| {n:,} | rtls-eval fit --no-models --no-figures | {w_r:.2f} | "
                  f"{m_r:.2f} | {rmse_r:.6f} |")
            print(f"| {n:,} | rtls-eval fit --no-figures (Gamma, intervals, comparison) | "
                  f"{w_f:.2f} | {m_f:.2f} | |")
            w_e, m_e, code, out = run([a.evo, "tum", str(d / "ref.tum"), str(d / "est.tum")],
                                      limit_gb=a.evo_limit_gb)
            m = re.search(r"rmse\s+([0-9.eE+-]+)", out)
            if code != 0 or m is None:
                last = out.strip().splitlines()[-1] if out.strip() else ""
                print(f"| {n:,} | evo_ape tum | failed after {w_e:.1f} s (exit {code}, "
                      f"limit {a.evo_limit_gb} GB): {last[:80]} | {m_e:.2f} | |")
                continue
            rmse_e = float(m.group(1))
            print(f"| {n:,} | evo_ape tum | {w_e:.2f} | {m_e:.2f} | {rmse_e:.6f} |")
            ratios.append((n, w_e / w_r, m_e / m_r, rmse_e, rmse_r, truth, w_e / w_t,
                           m_e / m_t, rmse_t))
    print()
    for n, rw, rm, re_, rr, truth, tw, tm, rt in ratios:
        print(f"n = {n:,}: evo / rtls-eval (Table 3 path) wall {rw:.1f}x, peak RSS {rm:.1f}x; "
              f"evo / `rtls-eval ape` on the same TUM files wall {tw:.1f}x, peak RSS "
              f"{tm:.1f}x (target >= 10x, evo's memory >= 3x); RMSE evo {re_:.6f} m, "
              f"rtls-eval {rr:.6f} / {rt:.6f} m (drawn noise {truth:.6f} m; agree: "
              f"{abs(re_ - rr) < 1e-6 and abs(re_ - rt) < 1e-6})")


if __name__ == "__main__":
    main()
