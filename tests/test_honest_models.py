"""Honest models (issue 18): a failed fit does not lose the run; statistics that cannot be
computed say why."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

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


def test_percentile_levels_the_data_cannot_support_are_flagged(tmp_path):
    """n = 600 iid errors and no interval (n_eff = n): 99.9% has 0.6 expected samples
    beyond it, 90% has 60; the first is flagged in results.json and under Table 5."""
    m = campaign(tmp_path)
    m.write_text(m.read_text().replace(
        '[[mobile]]\nname = "exact"\nsource = "exact"\n'
        'reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", y_m = "y" } }\n',
        ""))
    res = rtls_eval.evaluate(m, bootstrap=0, compare=False)
    c = res["good"]
    assert c.n == 600 and c.n_effective == 600
    assert c.tail_count(99.9) == pytest.approx(0.6) and not c.level_reliable(99.9)
    assert c.tail_count(90) == pytest.approx(60.0) and c.level_reliable(90)
    d = c.to_dict()["percentiles"]
    assert d["99.9"]["reliable"] is False and d["90"]["reliable"] is True
    assert run_cli(["fit", str(m), "--out", str(tmp_path / "o"), "--bootstrap", "0",
                    "--no-compare", "--no-figures", "-q"]) == 0
    md = (tmp_path / "o" / "tables" / "table5.md").read_text()
    assert "† good: 99.9% not supported by the data (n_eff = 600; n_eff (1 - p) = 0.6 < 10)" \
        in md
