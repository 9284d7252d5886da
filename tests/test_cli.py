"""The command line: exit codes, outputs, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from conftest import run_captured as run


def test_fit_sample_prints_table3_and_writes_outputs(tmp_path, capsys):
    code, out, _ = run(["fit", "--out", str(tmp_path / "r")], capsys)
    assert code == 0
    assert "Table 3" in out and "Average [cm]" in out and "Maximum [cm]" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    names = [c["name"] for c in doc["configurations"]]
    assert names == ["CV static", "UWB (tripod)", "UWB (human)", "CV mobile", "UWB mobile",
                     "UWB tagged person", "CV detector", "static case", "mobile case"]
    assert "CLEAR-MOD" in out and "MODA" in out  # the two-person scene's detection table
    for c in doc["configurations"]:
        assert set(c) >= {"name", "kind", "system", "n", "excluded", "stats_m", "points"}
        assert set(c["stats_m"]) == {"mean", "std", "median", "max", "rmse", "p50", "p75",
                                     "p90", "p95", "p99", "p999"}
        err = pd.read_parquet(tmp_path / "r" / c["errors_file"])
        assert len(err) == c["n"]
    t3 = pd.read_csv(tmp_path / "r" / "tables" / "table3.csv", index_col=0)
    assert t3.shape == (4, 9)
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


def test_fit_writes_model_tables_and_models_json(tmp_path, capsys):
    from rtls_eval.models.error_model import ErrorModel

    code, out, _ = run(["fit", "--out", str(tmp_path / "r"), "--levels", "95",
                        "--bootstrap", "200"], capsys)
    assert code == 0
    assert "Table 4" in out and "Table 5" in out and "Table 6" in out
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    hum = next(c for c in doc["configurations"] if c["name"] == "UWB (human)")
    assert set(hum["gamma"]) >= {"shape", "scale_m", "skewness_sample", "skewness_model",
                                 "gof_mse", "ks", "ad", "cvm", "se_shape", "ci"}
    assert set(hum["percentiles"]) == {"99.9", "95", "90"}
    p = hum["percentiles"]["99.9"]
    assert p["deviation_m"] == pytest.approx(p["estimated_m"] - p["experimental_m"])
    assert doc["safety_margins"]["nominal"]["static"]["50"] == hum["stats_m"]["median"]
    m = ErrorModel.from_json(tmp_path / "r" / "models.json", "UWB (human)")
    assert m.params["shape"] == hum["gamma"]["shape"]
    t5 = pd.read_csv(tmp_path / "r" / "tables" / "table5.csv", index_col=0)
    assert len(t5) == 9
    cmp_ = pd.read_csv(tmp_path / "r" / "tables" / "models_UWB_human.csv")
    # the sample is drawn from Gamma models: the mixture's Gaussian is no component of it
    # (too few effective values, or a spike), left out with its reason
    assert set(cmp_["family"]) == {"gamma", "rayleigh", "weibull", "lognormal"}
    assert "degenerate" in hum["model_comparison"]["left_out"]["gauss+gamma"]


def test_zero_errors_need_min_error(tmp_path, capsys):
    pts = "point,x_m,y_m\nA,0,0\n"
    (tmp_path / "p.csv").write_text(pts)
    (tmp_path / "w.csv").write_text("point,t_start_s,t_end_s\nA,0,10\n")
    (tmp_path / "c.csv").write_text("t_s,x_m,y_m\n1,0,0\n2,0.025,0\n3,0,0.05\n4,0.025,0.025\n")
    man = tmp_path / "m.toml"
    man.write_text('[ground_truth]\npoints = "p.csv"\n[sources.c]\nsystem = "cv"\n'
                   'format = "csv"\npath = "c.csv"\n[[static]]\nname = "CV"\nsource = "c"\n'
                   'windows = "w.csv"\n')
    code, _, err = run(["fit", str(man), "--out", str(tmp_path / "o")], capsys)
    assert code == 1 and "'CV'" in err and "1 zero" in err and "min_error_m" in err
    man.write_text(man.read_text() + "min_error_m = 0.0125\n")
    code, _, _ = run(["fit", str(man), "--out", str(tmp_path / "o"), "--bootstrap", "0"],
                     capsys)
    assert code == 0
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert doc["configurations"][0]["gamma"]["n_floored"] == 1


def test_public_api_names_resolve():
    import rtls_eval

    for name in rtls_eval.__all__:
        assert getattr(rtls_eval, name) is not None, name


@pytest.mark.parametrize("args", [["fit", "--engine", "spark"],
                                  ["fit", "--bootstrap-method", "jack"],
                                  ["simulate", "--format", "xml"],
                                  ["convert", "x.jsonl", "-o", "x.csv", "--kind", "uwb"]])
def test_a_bad_choice_is_a_usage_error_listed_in_help(args, capsys):
    code, _, err = run(args, capsys)
    assert code == 2 and "Invalid value" in err
    code, out, _ = run([args[0], "--help"], capsys)
    assert code == 0
    allowed = {"fit": ["memory", "dask", "block", "iid"], "simulate": ["mqtt", "csv",
                                                                       "parquet"],
               "convert": ["auto", "pozyx", "cv"]}[args[0]]
    assert all(a in out for a in allowed)


def test_cameras_accepts_campaign_or_calibrate(tmp_path, capsys):
    code, out, _ = run(["cameras", "--help"], capsys)
    assert code == 0 and "calibrate" in out and "show" in out
    code, _, err = run(["cameras", str(tmp_path / "missing.toml")], capsys)  # -> show
    assert code == 1 and "missing.toml" in err
    code, _, err = run(["cameras", "calibrate", str(tmp_path / "missing.toml")], capsys)
    assert code == 1 and "missing.toml" in err


@pytest.mark.parametrize("args", [["fit", "--levels", "150"], ["fit", "--bootstrap", "-5"],
                                  ["replay", "x.jsonl", "--speed", "fast"],
                                  ["regress", "r.json", "--tolerance", "foo=1"],
                                  ["regress", "r.json"],
                                  ["record", "-t", "a", "-o", "c.jsonl", "--duration", "-5"],
                                  ["record", "-t", "a", "-o", "c.jsonl", "--qos", "3"],
                                  ["simulate", "--dwell-s", "0"],
                                  ["lgv", "simulate", "--rounds", "0"]])
def test_out_of_range_options_are_usage_errors(args, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(args, capsys)
    assert code == 2 and "Invalid value" in err, err
    assert not any(tmp_path.iterdir())  # nothing was started or written
