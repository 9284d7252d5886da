"""Shared fixtures: the issue's example manifest with small files made for it."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from broker import Mosquitto

# A suite started in the background of a non-interactive shell (``cmd &`` in a script)
# inherits SIGINT ignored, as POSIX has it, and so does every command the tests start:
# they would never see the Ctrl-C the tests send them (``rtls-eval record``, ``monitor``)
# and be killed at the tests' timeout instead. The tests' processes get Python's own
# handler back, which their children see as the default disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "src" / "rtls_eval" / "data" / "sample"

#: The manifest example of the README, verbatim.
EXAMPLE_MANIFEST = '''\
[campaign]
name = "AAU 5G Smart Production Lab"

[ground_truth]
points = "gt_points.csv"            # point,x_m,y_m[,z_m]

[sources.uwb_tripod]
system = "uwb"
format = "csv"
path = "uwb_static_tripod.csv"
columns = { t_s = "timestamp", id = "tag", x_m = "x", y_m = "y" }
length_unit = "mm"

[sources.uwb_walk]
system = "uwb"
format = "csv"
path = "uwb_mobile.csv"
columns = { t_s = "timestamp", id = "tag", x_m = "x", y_m = "y" }
length_unit = "mm"

[sources.cv_walk]
system = "cv"
format = "csv"
path = "cv_mobile.csv"
columns = { t_s = "t", id = "track", x_m = "x", y_m = "y" }

[sources.rtk_walk]
system = "uwb"
format = "csv"
path = "ls.csv"
columns = { t_s = "timestamp", x_m = "x", y_m = "y" }
time_unit = "ns"

[[static]]
name = "UWB (tripod)"
source = "uwb_tripod"
windows = "static_windows_tripod.csv"   # point,t_start_s,t_end_s

[[mobile]]
name = "UWB"
source = "uwb_walk"
route = "route.csv"                      # point,t_s : when the walker passed each point

[[mobile]]
name = "CV"
source = "cv_walk"
route = "route.csv"

[[delta]]
name = "mobile case"
a = "CV"
b = "UWB"
max_gap_s = 0.5

[[mobile]]
name = "UWB vs reference trajectory"
source = "rtk_walk"
reference = { path = "trajectory.csv", format = "csv", columns = { t_s = "timestamp", x_m = "x", y_m = "y" }, time_unit = "ns" }
window = { t_start_s = 1734501537.125, t_end_s = 1734501676.875 }
'''

T0 = 1734501500.0
POINTS = pd.DataFrame({"point": ["P1", "P2", "P3"], "x_m": [0.0, 2.0, 2.0],
                       "y_m": [0.0, 0.0, 3.0]})
WINDOWS = pd.DataFrame({"point": ["P1", "P2", "P3"],
                        "t_start_s": [T0, T0 + 12.0, T0 + 22.0],
                        "t_end_s": [T0 + 10.0, T0 + 20.0, T0 + 30.0]})
ROUTE = pd.DataFrame({"point": ["P1", "P2", "P3", "P2"],
                      "t_s": [T0 + 40.0, T0 + 42.0, T0 + 45.0, T0 + 48.0]})


def write_example(d: Path) -> dict[str, pd.DataFrame]:
    """Write the example campaign's files into ``d``; return the frames written."""
    rng = np.random.default_rng(7)
    frames: dict[str, pd.DataFrame] = {}
    POINTS.to_csv(d / "gt_points.csv", index=False)
    WINDOWS.to_csv(d / "static_windows_tripod.csv", index=False)
    ROUTE.to_csv(d / "route.csv", index=False)
    # Static tripod at 10 Hz over 32 s (some samples between windows).
    t = T0 + np.arange(0, 32.0, 0.1)
    xy = rng.normal(0.0, 0.05, (t.size, 2)) + np.array([1.0, 1.0])
    frames["uwb_static_tripod"] = pd.DataFrame({
        "timestamp": np.round(t, 3), "tag": "27196",
        "x": np.rint(xy[:, 0] * 1000).astype(int), "y": np.rint(xy[:, 1] * 1000).astype(int)})
    # Mobile UWB at 10 Hz from 1 s before the route to 1 s after it.
    t = T0 + np.arange(39.0, 49.0, 0.1)
    xy = rng.normal(1.0, 0.3, (t.size, 2))
    frames["uwb_mobile"] = pd.DataFrame({
        "timestamp": np.round(t, 3), "tag": "27196",
        "x": np.rint(xy[:, 0] * 1000).astype(int), "y": np.rint(xy[:, 1] * 1000).astype(int)})
    # CV at 5 Hz with a 1 s dropout (longer than max_gap_s = 0.5).
    t = T0 + np.arange(39.6, 48.4, 0.2)
    t = t[(t < T0 + 43.0) | (t > T0 + 44.0)]
    xy = rng.normal(1.0, 0.3, (t.size, 2))
    frames["cv_mobile"] = pd.DataFrame({"t": np.round(t, 3), "track": "5",
                                        "x": xy[:, 0].round(4), "y": xy[:, 1].round(4)})
    # A reference trajectory at 2 Hz (ns) with a 3 s gap, and UWB on it at 10 Hz (ns).
    tr = np.arange(1734501530.0, 1734501690.0, 0.5)
    tr = tr[(tr < 1734501600.0) | (tr > 1734501603.0)]
    frames["trajectory"] = pd.DataFrame({
        "timestamp": np.rint(tr * 1e9).astype("int64"),
        "x": np.round(5 + 3 * np.cos(tr / 10.0), 4), "y": np.round(5 + 3 * np.sin(tr / 10.0), 4)})
    tl = np.arange(1734501520.0, 1734501700.0, 0.1)
    frames["ls"] = pd.DataFrame({
        "timestamp": np.rint(tl * 1e9).astype("int64"),
        "x": np.round(5 + 3 * np.cos(tl / 10.0) + rng.normal(0, 0.1, tl.size), 4),
        "y": np.round(5 + 3 * np.sin(tl / 10.0) + rng.normal(0, 0.1, tl.size), 4)})
    for name, df in frames.items():
        df.to_csv(d / f"{name}.csv", index=False)
    (d / "campaign.toml").write_text(EXAMPLE_MANIFEST)
    return frames


@pytest.fixture()
def example(tmp_path: Path) -> tuple[Path, dict[str, pd.DataFrame]]:
    """(manifest path, frames written) of the example campaign in a temporary folder."""
    frames = write_example(tmp_path)
    return tmp_path / "campaign.toml", frames


def run_captured(args: list[str], capsys: pytest.CaptureFixture[str]
                 ) -> tuple[int, str, str]:
    """Run ``rtls-eval ARGS`` in-process; return (exit code, stdout, stderr)."""
    code = run_cli(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def run_cli(args: list[str]) -> int:
    """Run ``rtls-eval ARGS`` in-process; return the exit code."""
    from rtls_eval.cli import main

    try:
        main(args)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


# The broker fixtures of the MQTT, monitor and twin tests.

@pytest.fixture()
def broker(tmp_path):
    """A real mosquitto broker on a free loopback port (tests/broker.py)."""
    b = Mosquitto(tmp_path / "broker")
    b.start()
    yield b
    b.stop()


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """results.json of the fitted sample campaign: the margins the monitor uses."""
    out = tmp_path_factory.mktemp("fit")
    assert run_cli(["fit", str(SAMPLE / "campaign.toml"), "--out", str(out), "--quiet",
                    "--bootstrap", "0", "--no-compare", "--no-figures"]) == 0
    return out / "results.json"

