"""Honest models (issue 18): a failed fit does not lose the run; statistics that cannot be
computed say why."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

import rtls_eval
from conftest import run_cli

MANIFEST = """
[sources.good]
system = "uwb"
format = "csv"
path = "good.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[sources.exact]
system = "uwb"
format = "csv"
path = "exact.csv"
columns = { t_s = "t", x_m = "x", y_m = "y" }

[[mobile]]
name = "good"
source = "good"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }

[[mobile]]
name = "exact"
source = "exact"
reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }
"""


def campaign(tmp_path):
    t = np.arange(0.0, 60.0, 0.1)
    pd.DataFrame({"t": t, "x": t, "y": 0.0}).to_csv(tmp_path / "ref.csv", index=False)
    rng = np.random.default_rng(3)
    e = rng.gamma(2.4, 0.04, t.size)
    ang = rng.uniform(0, 2 * np.pi, t.size)
    pd.DataFrame({"t": t, "x": t + e * np.cos(ang), "y": e * np.sin(ang)}).to_csv(
        tmp_path / "good.csv", index=False)
    pd.DataFrame({"t": t, "x": t, "y": 0.0}).to_csv(tmp_path / "exact.csv", index=False)
    (tmp_path / "campaign.toml").write_text(MANIFEST)
    return tmp_path / "campaign.toml"


def test_one_failed_fit_keeps_the_others_table3_and_the_files(tmp_path, capsys):
    m = campaign(tmp_path)
    res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    assert res["good"].gamma is not None and res["exact"].gamma is None
    assert "zero" in (res["exact"].fit_error or "")
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "--bootstrap", "0",
                    "--no-compare", "--no-figures", "-q"]) == 1
    cap = capsys.readouterr()
    last = cap.err.strip().splitlines()[-1]
    assert last.startswith("error: 1 configuration(s) without a model: exact")
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    by = {c["name"]: c for c in doc["configurations"]}
    assert "gamma" in by["good"] and "zero" in by["exact"]["fit_error"]
    assert (tmp_path / "o" / "tables" / "table3.csv").is_file()
    assert "exact" in (tmp_path / "o" / "tables" / "table3.csv").read_text()
