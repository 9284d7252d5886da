"""Figures, the HTML report in a real headless Chromium, and the executed notebooks."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import rtls_eval
from conftest import REPO, SAMPLE
from notebook_runs import NAMES as NOTEBOOK_NAMES
from notebook_runs import execute as execute_notebook
from notebook_runs import fingerprint
from rtls_eval.output.plotting import (
    cdf_plot,
    percentiles_plot,
    pp_plot,
    qq_plot,
    save_figures,
    spatial_scatter,
)


@pytest.fixture(scope="module")
def result():
    return rtls_eval.evaluate(SAMPLE / "campaign.toml", bootstrap=100)


def test_figures_have_units_legends_and_models(result, tmp_path):
    import matplotlib.pyplot as plt

    static = [c for c in result.configurations if c.kind == "static"]
    ax = cdf_plot(static)
    assert "[cm]" in ax.get_xlabel() and ax.get_legend() is not None
    # Each configuration: a step (data) and a dashed model line that follows it.
    lines = ax.get_lines()
    assert len(lines) == 2 * len(static)
    model = lines[1]
    xd, yd = lines[0].get_data()
    xm, ym = model.get_data()
    assert np.max(np.abs(np.interp(xd, xm, ym) - yd)) < 0.05  # KS-like distance
    plt.close("all")
    c = result["UWB (human)"]
    assert "[cm]" in qq_plot(c).get_xlabel()
    assert pp_plot(c).get_legend() is not None
    assert "[cm]" in percentiles_plot(result).get_ylabel()
    plt.close("all")
    import gc

    frozen = gc.get_freeze_count()
    files = save_figures(result, tmp_path, svg=True)
    assert gc.get_freeze_count() == frozen  # the caller's objects are collectable again
    names = {p.name for p in files}
    assert {"cdf_static.png", "ccdf_mobile.png", "scatter_static.png", "scatter_mobile.png",
            "model_checks_static.png", "model_checks_delta.png", "percentiles.png",
            "cdf_delta.svg"} <= names
    # QQ over PP, one column for each fitted configuration of the kind
    fitted = [c for c in result.configurations if c.gamma is not None]
    assert {f"model_checks_{c.kind}.png" for c in fitted} == {
        n for n in names if n.startswith("model_checks_") and n.endswith(".png")}
    assert all(p.stat().st_size > 5000 for p in files)


@pytest.mark.parametrize("n", [1, 5999, 6000, 6001, 10**5, 4_850_275, 10**8])
def test_ecdf_ranks_draw_every_step_a_pixel_can_show(n):
    """The ranks an ECDF / CCDF figure draws: all of them for small n; beyond, no gap wider
    than n / 3999 ranks (the CDF's linear axis) and no step in the count of larger values
    over 2 % unless the ranks are consecutive (the CCDF's log axis). Evenly spaced ranks
    alone left a gap of 1,213 ranks before the last 50 at 4.85 x 10^6 values."""
    from rtls_eval.output.plotting import ecdf_ranks

    k = ecdf_ranks(n)
    assert k[0] == 0 and k[-1] == n - 1 and np.all(np.diff(k) > 0)
    if n <= 6000:
        assert len(k) == n
        return
    assert len(k) <= 6000
    gap = np.diff(k)
    assert gap.max() <= (n - 1) / 3999 + 1
    larger = n - k  # values at or above each drawn rank
    ratio = larger[:-1] / larger[1:]
    assert np.all((gap == 1) | (ratio <= 1.02))
    assert np.array_equal(k[-100:], np.arange(n - 100, n))  # the tail: every value


@pytest.mark.parametrize("y_range", [(0.0, 20.0), (-12_345.0, -12_000.0), (0.001, 0.004)])
def test_a_row_of_panels_gets_room_for_its_y_labels(y_range):
    """The static scatter's margins are set once from the y tick labels (no layout engine):
    in the drawn figure no tick label or y label reaches the panel on its left or leaves
    the figure, whatever the labels' width."""
    import matplotlib.pyplot as plt

    from rtls_eval.output.plotting import _row_margins

    fig, axes = plt.subplots(1, 3, figsize=(12.6, 7.5))
    for ax in axes:
        ax.plot([0, 10], y_range, "o")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title("panel", fontsize=10)
    _row_margins(fig, list(axes))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    fig_box = fig.bbox
    for k, ax in enumerate(axes):
        boxes = [t.get_window_extent(renderer) for t in ax.get_yticklabels() if t.get_text()]
        boxes.append(ax.yaxis.label.get_window_extent(renderer))
        left = min(b.x0 for b in boxes)
        assert left >= fig_box.x0
        if k:  # clear of the panel on the left
            assert left > axes[k - 1].get_window_extent(renderer).x1
        assert max(b.x1 for b in boxes) <= ax.get_window_extent(renderer).x0
        assert ax.title.get_window_extent(renderer).y1 <= fig_box.y1
        assert ax.xaxis.label.get_window_extent(renderer).y0 >= fig_box.y0
    plt.close(fig)


def test_the_mobile_scatter_draws_each_reference_it_was_compared_with(result):
    import matplotlib.pyplot as plt

    mobile = [c for c in result.configurations if c.kind == "mobile"]
    ax = spatial_scatter(result, mobile)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    tagged = result["UWB tagged person"]  # its tag 27198 matched to body "A" of two
    assert f"reference of {tagged.label}" in labels and "GT route" in labels
    # the dashed line is the matched body's path, not the other person's
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 1
    x, _ = dashed[0].get_data()
    pos = tagged.errors.positions
    assert abs(np.median(x) - np.median(pos["x_m"])) < 0.2
    plt.close("all")


def test_fit_writes_figures(tmp_path, monkeypatch):
    """rtls-eval fit draws on two processes where the second keeps the run within 1 GB
    (or its own peak so far); a run that would go beyond draws on one."""
    from rtls_eval.cli import main
    from rtls_eval.output import plotting, writers

    if plotting.usable_cores() < 2:
        pytest.skip("one core: rtls-eval fit draws on one process")
    asked = []
    real = plotting.save_figures

    def spy(*args, **kw):  # what the room check answers, for which kind of process
        room = kw["room"]
        assert kw["processes"] == 2

        def judged(forked):
            asked.append((forked, room(forked)))
            return asked[-1][1]

        return real(*args, **{**kw, "room": judged})

    monkeypatch.setattr(plotting, "save_figures", spy)
    for k, (memory, worker_rss) in enumerate(((2**40, writers.FIGURE_WORKER_RSS),
                                               (writers.FIGURE_WORKER_MEMORY, 2**40))):
        monkeypatch.setattr(writers, "FIGURE_WORKER_MEMORY", memory)  # 1 TB: room ...
        monkeypatch.setattr(writers, "FIGURE_WORKER_RSS", worker_rss)  # ... or none
        monkeypatch.setattr(writers, "FORKED_FIGURE_WORKER_RSS", worker_rss)
        with pytest.raises(SystemExit) as ei:
            main(["fit", "--out", str(tmp_path / f"r{k}"), "-q", "--bootstrap", "50",
                  "--no-compare"])
        assert ei.value.code == 0
        assert (tmp_path / f"r{k}" / "figures" / "cdf_static.png").is_file()
    fork = plotting.FORK_WORKER  # a fork where there is one; without room, neither kind
    assert asked == ([(True, True), (True, False), (False, False)] if fork
                     else [(False, True), (False, False)])


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


_MEASURE = """<script>
(function () {
  var vw = document.documentElement.clientWidth;
  var tables = Array.prototype.map.call(document.querySelectorAll("table"), function (t) {
    var r = t.getBoundingClientRect();
    var head = Array.prototype.map.call(t.querySelectorAll("thead th"),
                                        function (c) { return c.textContent; });
    return {right: r.right, width: r.width, box: t.parentElement.clientWidth,
            scroll: t.parentElement.scrollWidth, head: head,
            section: t.closest("section").id};
  });
  var pre = document.createElement("pre");
  pre.id = "measure";
  pre.textContent = JSON.stringify({vw: vw, page: document.documentElement.scrollWidth,
                                    tables: tables});
  document.body.appendChild(pre);
})();
</script>"""


def measure_tables(page: str, tmp_path, width: int = 1400) -> dict:
    """Each table's box in headless Chromium at a ``width`` px window: its right edge, its
    width and its scroll box, its header cells and its section."""
    import html as html_lib
    import json
    import re

    browser = _chromium()
    if browser is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed (.ci/run installs it)")
        pytest.skip("chromium not installed (apt-get install chromium chromium-driver)")
    f = tmp_path / "measured.html"
    f.write_text(page.replace("</body>", _MEASURE + "</body>"), encoding="utf-8")
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                          f"--window-size={width},1000", f"--user-data-dir={tmp_path / 'm'}",
                          "--dump-dom", f.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    m = re.search(r'<pre id="measure">(.*?)</pre>', dom, re.S)
    assert m, dom[-2000:]
    return json.loads(html_lib.unescape(m.group(1)))


def assert_fits_the_page(measured: dict) -> None:
    """No table wider than the page, none that needs its scroll box, no page scrolling."""
    assert measured["tables"]
    for t in measured["tables"]:
        assert t["right"] <= measured["vw"] + 0.5, t
        assert t["scroll"] <= t["box"] + 1, t
    assert measured["page"] <= measured["vw"]


def test_report_renders_in_headless_chromium(result, tmp_path):
    from rtls_eval.output.report import build_report

    html = build_report(result)
    for t in ("Table 3", "Table 4", "Table 5", "Table 6", "What was used and what was excluded",
              "Manifest", "Versions", "data:image/png;base64,"):
        assert t in html
    page = tmp_path / "report.html"
    page.write_text(html, encoding="utf-8")
    browser = _chromium()
    if browser is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed (.ci/run installs it)")
        pytest.skip("chromium not installed (apt-get install chromium chromium-driver)")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}"]
    dom = subprocess.run([browser, *flags, "--dump-dom", page.as_uri()], capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert "<table" in dom and "Table 6" in dom and dom.count("<img") >= 8
    assert_fits_the_page(measure_tables(html, tmp_path, width=1280))
    shot = tmp_path / "shot.png"
    subprocess.run([browser, *flags, f"--screenshot={shot}", "--window-size=1280,2200",
                    page.as_uri()], capture_output=True, timeout=120, check=True)
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    assert img.shape[0] >= 2000 and img.shape[1] >= 1200
    assert img[..., :3].std() > 0.05  # not blank: text, tables and figures
    assert (img[..., :3].mean(axis=2) < 0.5).mean() > 0.01  # dark ink somewhere


def test_cli_report(tmp_path):
    from rtls_eval.cli import main

    with pytest.raises(SystemExit) as ei:
        main(["report", str(SAMPLE / "campaign.toml"), "-o", str(tmp_path / "r.html"),
              "--bootstrap", "50", "--levels", "95", "-q"])
    assert ei.value.code == 0
    page = (tmp_path / "r.html").read_text()
    assert len(page) > 100_000 and "95%" in page  # every level of the run, 95 % included


@pytest.mark.parametrize("name", NOTEBOOK_NAMES)
def test_notebooks_execute_to_their_stored_outputs(name, tmp_path):
    """Each notebook runs without an error, draws figures, and its stored outputs (what
    GitHub and the docs site show) are what this rtls_eval produces: a change that moves a
    number the notebook prints fails here until ``python tests/notebook_runs.py --write``."""
    import nbformat

    stored = nbformat.read(REPO / "notebooks" / name, as_version=4)
    assert any(c.get("outputs") for c in stored.cells if c.cell_type == "code"), \
        "the stored notebook carries its outputs"
    nb = execute_notebook(name, tmp_path)
    outs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outs)
    for k, (fresh, kept) in enumerate(zip(fingerprint(nb), fingerprint(stored), strict=True)):
        assert fresh == kept, f"{name}, code cell {k}: stored outputs are stale"


def test_report_escapes_manifest_text_and_shows_comparison_and_points(tmp_path):
    """A manifest label with markup is text in the report, in the tables as everywhere; the
    report carries the model comparison, per-point statistics and the Table 5 flags."""
    import shutil as sh

    from rtls_eval.output.report import build_report

    d = tmp_path / "camp"
    sh.copytree(SAMPLE, d)
    m = d / "campaign.toml"
    m.write_text(m.read_text().replace('label = "CV"', 'label = "CV <i>x</i><script>1</script>"',
                                       1))
    res = rtls_eval.evaluate(m, bootstrap=50)
    page = build_report(res, figures=False)
    assert "<i>x</i>" not in page and "<script>1</script>" not in page
    assert "CV &lt;i&gt;x&lt;/i&gt;&lt;script&gt;1&lt;/script&gt;" in page
    assert "Model comparison" in page and "Per-point statistics" in page
    assert "not supported by the data" in page and "RMSE, bias and covariance" in page
    assert "<li>gauss+gamma left out: degenerate: the Gaussian carries" in page
    browser = _chromium()
    if browser is None:
        return
    f = tmp_path / "r.html"
    f.write_text(page, encoding="utf-8")
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                          f"--user-data-dir={tmp_path / 'p'}", "--dump-dom", f.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    assert "<i>x</i>" not in dom and "&lt;i&gt;x&lt;/i&gt;" in dom


def test_figures_hold_up_with_ten_configurations_and_outliers(tmp_path):
    """Ten walks, one with gross errors: ten distinct colours, a CDF axis that shows the bulk
    (the outliers counted at its edge), a CCDF that stops at 1/n, an error-time panel each."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from rtls_eval.output.plotting import error_time_plot

    t = np.arange(0.0, 100.0, 0.1)
    pd.DataFrame({"t": t, "x": t, "y": 0.0}).to_csv(tmp_path / "ref.csv", index=False)
    rng = np.random.default_rng(1)
    e = rng.gamma(2.4, 0.04, t.size)
    e[[100, 400, 700]] = [2.5, 3.0, 3.9]  # gross failures in window 0..9
    pd.DataFrame({"t": t, "x": t, "y": e}).to_csv(tmp_path / "uwb.csv", index=False)
    text = ('[sources.uwb]\nsystem = "uwb"\nformat = "csv"\npath = "uwb.csv"\n'
            'columns = { t_s = "t", x_m = "x", y_m = "y" }\n')
    for k in range(10):
        text += (f'\n[[mobile]]\nname = "walk {k}"\nsource = "uwb"\n'
                 f'window = {{ t_start_s = {10 * k}, t_end_s = {10 * k + 10} }}\n'
                 'reference = { path = "ref.csv", columns = { t_s = "t", x_m = "x", '
                 'y_m = "y" } }\n')
    text = text.replace('window = { t_start_s = 0, t_end_s = 10 }',
                        'window = { t_start_s = 0, t_end_s = 100 }')
    (tmp_path / "c.toml").write_text(text)
    res = rtls_eval.evaluate(tmp_path / "c.toml", bootstrap=0, compare=False)
    cfgs = list(res.configurations)
    ax = cdf_plot(cfgs)
    steps = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    assert len({tuple(np.round(np.asarray(ln.get_color(), float).ravel(), 3))
                if not isinstance(ln.get_color(), str) else ln.get_color()
                for ln in steps}) == 10
    assert ax.get_xlim()[1] < 100 * 2.5  # the bulk, not the 3.9 m failure
    assert any("beyond" in t.get_text() for t in ax.texts)
    plt.close("all")
    ax = cdf_plot(cfgs, ccdf=True)
    n_max = max(c.n for c in cfgs)
    assert ax.get_ylim()[0] == pytest.approx(0.5 / n_max)
    lines = ax.get_lines()  # step, model, step, model, ...: each stops at its own 1/n
    for c, step, model in zip(cfgs, lines[0::2], lines[1::2], strict=True):
        assert np.nanmin(np.asarray(step.get_ydata(), float)) == pytest.approx(1 / c.n)
        assert np.nanmin(np.asarray(model.get_ydata(), float)) >= 0.5 / c.n
    plt.close("all")
    axes = error_time_plot(cfgs)
    assert len(axes) == 10 and axes[0].get_lines()[0].get_ydata().max() == pytest.approx(
        390.0, rel=1e-6)
    plt.close("all")


def test_report_of_an_output_folder_renders_it_as_written(tmp_path):
    """rtls-eval report DIR renders a finished run (tables, notes, comparisons, figures,
    exclusions) without evaluating again; manifest labels stay text."""
    import shutil as sh

    from conftest import run_cli

    d = tmp_path / "camp"
    sh.copytree(SAMPLE, d)
    m = d / "campaign.toml"
    m.write_text(m.read_text().replace('label = "CV"', 'label = "CV <b>x</b>"', 1))
    out = tmp_path / "run"
    assert run_cli(["fit", str(m), "--out", str(out), "--bootstrap", "50", "-q"]) == 0
    (d / "uwb_mobile.jsonl.gz").unlink()  # nothing is read again
    assert run_cli(["report", str(out), "-o", str(tmp_path / "r.html")]) == 0
    page = (tmp_path / "r.html").read_text()
    for t in ("Table 3", "Table 4", "Table 5", "Table 6", "Model comparison", "Figures",
              "What was used and what was excluded", "not supported by the data",
              "RMSE, bias and covariance",
              "<li>gauss+gamma left out: degenerate: the Gaussian carries"):
        assert t in page
    assert "<b>x</b>" not in page and "CV &lt;b&gt;x&lt;/b&gt;" in page
    assert page.count("data:image/png;base64,") == len(list((out / "figures").glob("*.png")))
    assert "Unnamed" not in page
    # the numbers are results.json's, rounded as the terminal prints them
    import json

    doc = json.loads((out / "results.json").read_text())
    measured = measure_tables(page, tmp_path)
    assert_fits_the_page(measured)
    sections = {}
    for t in measured["tables"]:
        sections.setdefault(t["section"], t)
    for key in ("table3", "table4", "table5", "table6", "models", "detection", "iso18305",
                "points", "used"):
        assert key in sections, key
    t3 = sections["table3"]["head"]
    assert t3[0] == "" and "Static Scenario" in t3 and "CV <b>x</b>" in t3  # text, escaped
    cfg = {c["name"]: c for c in doc["configurations"]}
    hum = cfg["UWB (human)"]
    rows = _table_rows(page, "table3")
    assert rows["Average [cm]"][list(rows["labels"]).index("UWB (human)")] == \
        f"{100 * hum['stats_m']['mean']:.0f}"
    rows4 = _table_rows(page, "table4")
    col = list(rows4["labels"]).index("UWB (human)")
    assert rows4["α"][col] == f"{hum['gamma']['shape']:.2f}"
    assert rows4["n"][col] == str(hum["gamma"]["n"])  # an integer, not 16029.0
    assert rows4["GOF"][col] == f"{hum['gamma']['gof_mse']:.1e}"
    assert run_cli(["report", str(tmp_path), "-o", str(tmp_path / "r2.html")]) == 1


def _table_rows(page: str, section: str) -> dict:
    """The first table of a report section: its column labels (the last header row) and
    its body rows by row label."""
    import html.parser

    class P(html.parser.HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.inside = self.done = False
            self.rows: list[list[str]] = []
            self.head: list[str] = []
            self.cell: list[str] | None = None
            self.in_head = False

        def handle_starttag(self, tag, attrs):
            if tag == "section" and dict(attrs).get("id") == section:
                self.inside = True
            if not self.inside or self.done:
                return
            if tag == "thead":
                self.in_head, self.head = True, []
            elif tag == "tr" and not self.in_head:
                self.rows.append([])
            elif tag in ("td", "th"):
                self.cell = []

        def handle_endtag(self, tag):
            if not self.inside or self.done:
                return
            if tag in ("td", "th") and self.cell is not None:
                text = "".join(self.cell)
                (self.head if self.in_head else self.rows[-1]).append(text)
                self.cell = None
            elif tag == "tr" and self.in_head:
                self.last_head = self.head
                self.head = []
            elif tag == "thead":
                self.in_head = False
            elif tag == "table":
                self.done = True

        def handle_data(self, data):
            if self.cell is not None:
                self.cell.append(data)

    p = P()
    p.feed(page)
    out: dict = {r[0]: r[1:] for r in p.rows}
    out["labels"] = p.last_head[1:]
    return out


def _figure_content(p):
    """A figure file's bytes, less what differs between two drawings of one figure: an
    SVG carries the time it was written and random path ids."""
    import re

    b = p.read_bytes()
    if p.suffix == ".svg":
        b = re.sub(rb"<dc:date>[^<]*</dc:date>", b"", b)
        b = re.sub(rb"\b(h|m|p|image)[0-9a-f]{10}\b", b"id", b)
    return b


def plotting_forks() -> bool:
    from rtls_eval.output import plotting

    return plotting.FORK_WORKER


@pytest.mark.skipif(not plotting_forks(), reason="a forked figure worker is Linux's")
def test_a_forked_process_draws_half_of_the_same_figures(result, tmp_path, monkeypatch):
    """save_figures(processes=2) on Linux: a fork of this process draws half of the
    figures from the result it shares, with a thread of this process busy meanwhile (as
    the errors writer is in a fit); the files are byte for byte those one process
    writes, in the same order. Its warnings are issued here with their category; its
    failure fails the call with its message; where the system refuses the fork, the new
    interpreter draws them."""
    import threading

    from rtls_eval.exceptions import OutputError
    from rtls_eval.output import plotting

    result = dataclasses.replace(result, configurations=tuple(
        c for c in result.configurations if c.name in ("UWB (human)", "UWB mobile",
                                                       "mobile case")))
    one = save_figures(result, tmp_path / "one")  # (SVG: the new interpreter's test)
    names = [n for n, _ in plotting._figure_jobs(result)]
    me = os.getpid()
    real_draw = plotting.draw_figures
    drawn_by = {}

    def draw(res, out, *, svg=False, names=None):
        files = real_draw(res, out, svg=svg, names=names)
        if os.getpid() == me:
            drawn_by["here"] = list(names)
        return files

    monkeypatch.setattr(plotting, "draw_figures", draw)
    stop = threading.Event()
    work = np.random.default_rng(0).random(1 << 18)
    # busy as the errors writer is: in native code that releases the GIL (a pure-Python
    # loop would make this a test of the GIL's convoy: 60-150 s for the same figures)
    busy = threading.Thread(target=lambda: [np.sort(work) for _ in iter(stop.is_set, True)])
    busy.start()
    try:
        two = save_figures(result, tmp_path / "two", processes=2)
    finally:
        stop.set()
        busy.join()
    assert [p.name for p in two] == [p.name for p in one]
    for a, b in zip(one, two, strict=True):
        assert _figure_content(a) == _figure_content(b), a.name
    theirs = set(names) - set(drawn_by["here"])  # the fork drew half, this one the rest
    assert len(theirs) == len(names) // 2 and theirs == set(plotting._worker_share(
        names, forked=True))

    # The child's warnings, issued here; its failure, with its message.
    def warn_or_fail(res, out, *, svg=False, names=None):
        if os.getpid() != me:
            import warnings

            from rtls_eval.exceptions import InputWarning
            warnings.warn("a warning of the fork", InputWarning, stacklevel=1)
            if (out / "fail").exists():
                raise ValueError("no figures here")
        return real_draw(res, out, svg=svg, names=names)

    monkeypatch.setattr(plotting, "draw_figures", warn_or_fail)
    from rtls_eval.exceptions import InputWarning

    with pytest.warns(InputWarning, match="a warning of the fork"):
        warned = save_figures(result, tmp_path / "warn", processes=2)
    assert [p.name for p in warned] == [p.name for p in one if p.suffix == ".png"]
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "fail").touch()
    with pytest.raises(OutputError, match=r"figure worker failed \(exit code 1\): "
                                          r"ValueError: no figures here"):
        save_figures(result, tmp_path / "bad", processes=2)
    # A refused fork: the other worker.
    monkeypatch.setattr(plotting, "draw_figures", real_draw)

    def no_fork():
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(os, "fork", no_fork)
    started = []
    real_start = plotting._FigureWorker.start
    monkeypatch.setattr(plotting._FigureWorker, "start",
                        lambda *a: started.append(a[3]) or real_start(*a))
    three = save_figures(result, tmp_path / "three", processes=2)
    assert len(started) == 1 and [p.name for p in three] == [p.name for p in one
                                                             if p.suffix == ".png"]


def test_a_second_process_draws_the_same_figures(result, tmp_path, monkeypatch, capsys):
    """save_figures(processes=2) without a fork: a new Python process draws some of the
    figures from
    figure_data's copy of the result (kilobytes of what is drawn, not the samples); the
    files are byte for byte those one process writes, in the same order. A worker that
    fails fails the call with its message; where no process can start, one draws all."""
    import pickle

    from rtls_eval.exceptions import OutputError
    from rtls_eval.output import plotting

    # a static, a mobile and a delta configuration: every kind of figure, each smaller
    # (the equality of the two processes' files does not need all eight curves)
    full = result
    result = dataclasses.replace(full, configurations=tuple(
        c for c in full.configurations if c.name in ("UWB (human)", "UWB mobile",
                                                     "mobile case")))
    one = save_figures(result, tmp_path / "one", svg=True)
    started = []
    real_start = plotting._FigureWorker.start

    def start(*args):
        started.append(args[3])
        return real_start(*args)

    monkeypatch.setattr(plotting._FigureWorker, "start", start)
    monkeypatch.setattr(plotting, "FORK_WORKER", False)  # the new interpreter (macOS's)
    two = save_figures(result, tmp_path / "two", svg=True, processes=2)
    assert len(started) == 1 and 0 < len(started[0]) < len(one) / 4  # png and svg each
    assert [p.name for p in two] == [p.name for p in one]
    for a, b in zip(one, two, strict=True):
        assert _figure_content(a) == _figure_content(b), a.name
    # The copy holds what the figures draw; asked for anything else it says so.
    drawn = plotting.figure_data(full)
    assert len(pickle.dumps(drawn)) < len(pickle.dumps(full)) / 2  # 3.7 MB at 10^7
    hum = drawn["UWB (human)"]
    k = plotting.drawn_ranks(hum.n)
    np.testing.assert_array_equal(hum.order_stats(k), full["UWB (human)"].order_stats(k))
    with pytest.raises(KeyError, match="only the ranks they draw"):
        hum.order_stats([int(k[0]) + 1 if k[1] != k[0] + 1 else int(k[-1]) + 1])
    assert hum.percentile_pairs() == result["UWB (human)"].percentile_pairs()
    # A failing worker fails the call, with its last line of error.
    monkeypatch.setattr(plotting, "_worker_command", lambda: [
        sys.executable, "-c", "import sys; sys.stderr.write('no figures here\\n'); sys.exit(3)"])
    with pytest.raises(OutputError, match=r"figure worker failed \(exit code 3\): no figures "
                                          "here"):
        save_figures(result, tmp_path / "three", processes=2)
    # What the worker says on standard error reaches this process's.
    monkeypatch.setattr(plotting, "_worker_command", lambda: [
        sys.executable, "-c", "import runpy, sys; "
        "sys.stderr.write('UserWarning: a warning of the worker\\n'); "
        "runpy.run_module('rtls_eval.output.figure_worker', run_name='__main__')"])
    warned = save_figures(result, tmp_path / "warn", processes=2)
    assert [p.name for p in warned] == [p.name for p in one if p.suffix == ".png"]
    assert "a warning of the worker" in capsys.readouterr().err
    # A worker that ends well without its files fails the call too.
    monkeypatch.setattr(plotting, "_worker_command", lambda: [
        sys.executable, "-c", "import sys; sys.stdin.buffer.read()"])
    with pytest.raises(OutputError, match=r"the figure worker wrote 0 of its \d+ figure files"):
        save_figures(result, tmp_path / "lost", processes=2)
    # No process to start, or a result that cannot be pickled: all drawn here.
    monkeypatch.setattr(plotting, "_worker_command", lambda: [str(tmp_path / "no-python")])
    started.clear()
    four = save_figures(result, tmp_path / "four", processes=2)
    assert len(started) == 1 and [p.name for p in four] == [p.name for p in one if
                                                            p.suffix == ".png"]
    monkeypatch.setattr(plotting, "figure_data", lambda r: (lambda: "not picklable"))
    five = save_figures(result, tmp_path / "five", processes=2)
    assert [p.name for p in five] == [p.name for p in four]
