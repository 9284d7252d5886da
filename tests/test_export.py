"""Exports for peers: the per-sample errors CSV with all keys (TUM: test_io_dialects)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from conftest import run_cli
from rtls_eval.output.export import ERRORS_CSV_COLUMNS


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    assert run_cli(["fit", "--out", str(d / "r"), "--no-models", "--no-figures", "-q"]) == 0
    return d / "r"


def test_errors_csv_round_trips_every_configuration(fitted, tmp_path):
    """One CSV per configuration with per-sample rows: as many rows as its n, times equal
    to the errors file's bit for bit, the error equal to |(dx, dy)|, and its mean and RMSE
    those of results.json."""
    assert run_cli(["export", str(fitted / "results.json"), "--csv", str(tmp_path / "c")]) == 0
    doc = json.loads((fitted / "results.json").read_text())
    kept = [c for c in doc["configurations"] if c.get("errors_file")]
    files = sorted((tmp_path / "c").glob("*.errors.csv"))
    assert len(files) == len(kept) > 5
    for c in kept:
        stem = c["errors_file"].split("/")[-1].removesuffix(".parquet")
        csv = pd.read_csv(tmp_path / "c" / f"{stem}.errors.csv")
        par = pd.read_parquet(fitted / c["errors_file"])
        cols = list(csv.columns)
        assert cols == [k for k in ERRORS_CSV_COLUMNS if k in cols]
        assert len(csv) == c["n"] and set(csv["configuration"]) == {c["name"]}
        assert set(csv["kind"]) == {c["kind"]}
        assert np.array_equal(csv["t_s"].to_numpy(), par["t_s"].to_numpy())
        v = csv["delta_m" if c["kind"] == "delta" else "error_m"].to_numpy()
        assert v.mean() == pytest.approx(c["stats_m"]["mean"], rel=1e-12)
        assert np.sqrt(np.mean(v * v)) == pytest.approx(c["stats_m"]["rmse"], rel=1e-12)
        if c["kind"] != "delta":
            assert np.allclose(np.hypot(csv["dx_m"], csv["dy_m"]), v, rtol=0, atol=1e-12)
            assert np.allclose(csv["x_m"] - csv["x_gt_m"], csv["dx_m"], rtol=0, atol=1e-12)


def test_export_of_a_campaign_writes_both_and_needs_a_target(tmp_path, capsys):
    from rtls_eval import sample_manifest

    m = str(sample_manifest())
    assert run_cli(["export", m, "--tum", str(tmp_path / "t"), "--csv", str(tmp_path / "c"),
                    "-q"]) == 0
    assert list((tmp_path / "t").glob("*.estimate.tum"))
    assert list((tmp_path / "c").glob("*.errors.csv"))
    assert run_cli(["export", m]) == 2
    assert "--tum DIR and/or --csv DIR" in capsys.readouterr().err
