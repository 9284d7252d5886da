"""Results that read well in a notebook (issue 45): tables as DataFrames equal to what
`rtls-eval fit` writes under tables/ and errors/, figures returned as matplotlib Figures and
not kept open, HTML displays that parse and carry results.json's numbers, and notebooks
that use only names the API reference documents."""

from __future__ import annotations

import html.parser
import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest

import rtls_eval
from rtls_eval.output.tables import flat_index, to_csv
from rtls_eval.output.writers import file_names, write_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit") / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = rtls_eval.evaluate(rtls_eval.sample_manifest(), bootstrap=50)
        write_run(result, out, figures=False)
    return result, out


def test_tables_equal_the_files_fit_writes(run):
    result, out = run
    t = result.tables
    for key, df in (("table3", t.table3()), ("table4", t.table4()), ("table5", t.table5()),
                    ("table6", t.table6()), ("iso18305", t.iso18305())):
        assert df is not None
        assert (out / "tables" / f"{key}.csv").read_text() == to_csv(flat_index(df),
                                                                      decimals=6), key
    names = file_names([c.name for c in result.configurations])
    for c in result.configurations:
        if c.models:
            written = pd.read_csv(out / "tables" / f"models_{names[c.name]}.csv")
            mine = t.models(c.name)
            assert list(written.columns) == list(mine.columns)
            num = mine.select_dtypes("number").columns
            np.testing.assert_allclose(written[num].to_numpy(float),
                                       mine[num].to_numpy(float), rtol=1e-12)
        if c.errors.frame is not None:
            written = pd.read_parquet(out / "errors" / f"{names[c.name]}.parquet")
            pd.testing.assert_frame_equal(written, t.errors(c.name), check_dtype=False,
                                          check_categorical=False)
    doc = json.loads((out / "results.json").read_text())
    det = next(c for c in doc["configurations"] if c["kind"] == "detection")
    table = t.detection()
    assert table.loc["TP", det["label"]] == det["detection"]["tp"]
    assert table.loc["MOTA", det["label"]] == pytest.approx(det["detection"]["tracking"]["mota"])
    pts = t.points()
    hum = next(c for c in doc["configurations"] if c["name"] == "UWB (human)")
    gt1 = pts[(pts["configuration"] == "UWB (human)") & (pts["point"] == "GT1")].iloc[0]
    assert gt1["mean_cm"] == pytest.approx(100 * hum["points"]["GT1"]["mean"])
    assert result.to_dict()["configurations"][0]["stats_m"] == doc["configurations"][0][
        "stats_m"]
    with pytest.raises(KeyError):
        t.models("no such configuration")


class _Cells(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: object) -> None:
        self.tags.append(tag)

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def test_html_displays_parse_and_carry_results_json_numbers(run):
    result, out = run
    doc = json.loads((out / "results.json").read_text())
    p = _Cells()
    p.feed(result._repr_html_())
    assert p.tags.count("table") == 2  # Table 3 and Table 4
    hum = next(c for c in doc["configurations"] if c["name"] == "UWB (human)")
    assert f"{100 * hum['stats_m']['mean']:.1f}" in p.text
    assert any(t.startswith("† ") for t in p.text)  # the Table 5 / 6 notes
    c = result["UWB (human)"]
    q = _Cells()
    q.feed(c._repr_html_())
    assert f"{hum['gamma']['shape']:.3f}" in q.text and "α 95%" in q.text
    assert "Table 3" in result._repr_markdown_()
    # escaped: a name with markup stays text
    assert "<script>" not in result._repr_html_()


def test_plots_are_figures_not_kept_open(run):
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    result, _ = run
    names = result.plot.names()
    assert {"cdf_static", "ccdf_mobile", "scatter_static", "scatter_mobile",
            "error_time_mobile", "model_checks_static", "percentiles"} <= set(names)
    before = set(plt.get_fignums())
    for fig in (result.plot.cdf("static"), result.plot.scatter("mobile"),
                result.plot.model_checks("static"), result.plot.percentiles(),
                result.plot.error_time()):
        assert isinstance(fig, Figure) and fig.axes and any(
            a.lines or a.collections or a.patches for a in fig.axes)
    assert set(plt.get_fignums()) == before
    with pytest.raises(KeyError, match="this result has"):
        result.plot.cdf("nothing")


def test_importing_the_results_loads_no_output_or_matplotlib():
    code = ("import sys, rtls_eval.results; "
            "print(any(m.startswith(('rtls_eval.output', 'matplotlib')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def documented() -> set[str]:
    text = (ROOT / "docs" / "api.md").read_text()
    return set(re.findall(r"^::: ([\w.]+)", text, flags=re.M))


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb")))
def test_notebooks_use_only_documented_public_names(name):
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    docs = documented()
    used = []
    for module, names in re.findall(r"^from (rtls_eval[\w.]*) import ([\w, ]+)", code, re.M):
        used += [f"{module}.{n.strip()}" for n in names.split(",")]
    used += re.findall(r"\brtls_eval\.(?!\w+\.)(\w+)\(", code)  # rtls_eval.x(...) calls
    for u in used:
        if "." not in u:
            assert u in rtls_eval.__all__, u
            continue
        module, _, attr = u.rpartition(".")
        ok = u in docs or module in docs or (module == "rtls_eval" and attr in rtls_eval.__all__)
        # a name re-exported by a package: documented under its defining module
        target = getattr(__import__(module, fromlist=[attr]), attr)
        defined = f"{getattr(target, '__module__', module)}.{attr}"
        assert ok or defined in docs or getattr(target, "__name__", "") in docs, u
    assert "rtls_eval.output.plotting" not in code and "rtls_eval.output.tables" not in code
