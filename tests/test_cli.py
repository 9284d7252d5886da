"""The command line: exit codes, outputs, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from rtls_eval.cli import main


def run(args, capsys):
    code = 0
    try:
        main(args)
    except SystemExit as exc:
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_fit_sample_prints_table3_and_writes_outputs(tmp_path, capsys):
    code, out, _ = run(["fit", "--out", str(tmp_path / "r")], capsys)
    assert code == 0
    assert "Table 3" in out and "Average [cm]" in out and "Maximum [cm]" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    names = [c["name"] for c in doc["configurations"]]
    assert names == ["CV static", "UWB (tripod)", "UWB (human)", "CV mobile", "UWB mobile",
                     "static case", "mobile case"]
    for c in doc["configurations"]:
        assert set(c) >= {"name", "kind", "system", "n", "excluded", "stats_m", "points"}
        assert set(c["stats_m"]) == {"mean", "std", "median", "max", "rmse", "p50", "p75",
                                     "p90", "p95", "p99", "p999"}
        err = pd.read_parquet(tmp_path / "r" / c["errors_file"])
        assert len(err) == c["n"]
    t3 = pd.read_csv(tmp_path / "r" / "tables" / "table3.csv", index_col=0)
    assert t3.shape == (4, 7)
    assert (tmp_path / "r" / "tables" / "table3.md").read_text().count("|") > 40


def test_fit_json(example, capsys, tmp_path):
    manifest, _ = example
    code, out, _ = run(["fit", str(manifest), "--out", str(tmp_path / "o"), "--json"], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["campaign"] == "AAU 5G Smart Production Lab"
    assert len(doc["configurations"]) == 5


def test_bad_input_one_line_exit_1(example, capsys, tmp_path):
    manifest, _ = example
    manifest.write_text(manifest.read_text().replace('length_unit = "mm"', 'length_unit = "yd"',
                                                     1))
    code, _, err = run(["fit", str(manifest), "--out", str(tmp_path / "o")], capsys)
    assert code == 1
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "unknown unit 'yd'" in lines[0]
    assert "Traceback" not in err


def test_debug_shows_traceback(example, capsys, tmp_path):
    manifest, _ = example
    manifest.write_text(manifest.read_text().replace('length_unit = "mm"', 'length_unit = "yd"',
                                                     1))
    code, _, err = run(["--debug", "fit", str(manifest), "--out", str(tmp_path / "o")], capsys)
    assert code == 1 and "Traceback" in err


def test_version_and_console_script():
    r = subprocess.run([sys.executable, "-m", "rtls_eval.cli", "--version"], capture_output=True,
                       text=True, check=False)
    assert r.returncode == 0 and r.stdout.startswith("rtls-eval ")


def test_simulate_command(tmp_path, capsys):
    code, _, _ = run(["simulate", "--out", str(tmp_path / "s"), "--dwell-s", "5"], capsys)
    assert code == 0 and (tmp_path / "s" / "campaign.toml").is_file()
    code, _, _ = run(["fit", str(tmp_path / "s" / "campaign.toml"), "--out",
                      str(tmp_path / "o"), "-q"], capsys)
    assert code == 0


@pytest.mark.parametrize("args", [["fit", "--nope"], ["frobnicate"]])
def test_usage_errors_exit_2(args, capsys):
    code, _, _ = run(args, capsys)
    assert code == 2
