"""The engine seam: a new engine plugs in without any change downstream.

A toy engine reduces with the in-memory engine and then keeps only mergeable summaries
(:class:`rtls_eval.engine.summary.SummaryErrors`, as the Dask engine does, without Dask).
Tables, writers, figures and the fit must work on it unchanged, and agree with the
in-memory engine: exactly for moments and the Gamma MLE, within the histogram bin for
order statistics.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import rtls_eval
from conftest import SAMPLE
from rtls_eval.engine import MemoryEngine
from rtls_eval.engine.memory import Reduction, SampleErrors
from rtls_eval.engine.summary import SummaryErrors
from rtls_eval.models.summary import summarize
from rtls_eval.output import plotting, tables
from rtls_eval.output.writers import write_results
from rtls_eval.results import ErrorData

WIDTH = 1e-6


class SummariesOnly:
    """Memory reduction, then every configuration's samples replaced by a summary."""

    name = "summaries-only"

    def reduce(self, plan, *, keep_series=True, progress=lambda *a: None):
        red = MemoryEngine().reduce(plan, keep_series=keep_series, progress=progress)
        errors = {}
        order = [str(p) for p in plan.points["point"]]
        for name, e in red.errors.items():
            f = e.frame
            if "x_gt_m" not in f.columns:  # a delta: keep it as samples (as Dask's static
                errors[name] = e                # delta)
                continue
            s = summarize(f["error_m"].to_numpy(), f["point"].array,
                          dx=f["x_m"].to_numpy() - f["x_gt_m"].to_numpy(),
                          dy=f["y_m"].to_numpy() - f["y_gt_m"].to_numpy(), px=f["x_m"].to_numpy(),
                          py=f["y_m"].to_numpy(), t=f["t_s"].to_numpy(), width=WIDTH,
                          floor=e.min_error_m)
            errors[name] = SummaryErrors(s, e.min_error_m, order, note="summaries only",
                                         name=e.name)
        return Reduction(errors, red.excluded, red.sources, ("toy engine",))


@pytest.fixture(scope="module")
def both():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = rtls_eval.evaluate(SAMPLE / "campaign.toml", bootstrap=0)
        toy = rtls_eval.evaluate(SAMPLE / "campaign.toml", bootstrap=0,
                                 engine=SummariesOnly())
    return mem, toy


def test_a_new_engine_needs_no_change_downstream(both, tmp_path):
    mem, toy = both
    assert toy.engine == "summaries-only" and "toy engine" in toy.warnings
    for m, t in zip(mem.configurations, toy.configurations, strict=True):
        assert isinstance(t.errors, ErrorData)
        assert t.n == m.n and t.excluded == m.excluded
        assert t.stats.mean == pytest.approx(m.stats.mean, rel=1e-12)
        assert t.stats.p999 == pytest.approx(m.stats.p999, abs=WIDTH)
        assert t.gamma.shape == pytest.approx(m.gamma.shape, rel=1e-12)
        assert t.gamma.gof_mse == pytest.approx(m.gamma.gof_mse, abs=1e-6)
        np.testing.assert_allclose(t.order_stats([0, t.n // 2, t.n - 1]),
                                   m.order_stats([0, m.n // 2, m.n - 1]), atol=WIDTH)
    # writers, tables and figures read the protocol only
    written = write_results(toy, tmp_path)
    doc = json.loads(written["results"].read_text())
    kept = {c.name for c in toy.configurations if isinstance(c.errors, SampleErrors)}
    assert {c["name"] for c in doc["configurations"] if "errors_file" in c} == kept
    assert all("summaries only" in c.get("notes", []) for c in doc["configurations"]
               if c["name"] not in kept)
    t3m, t3t = tables.table3(mem), tables.table3(toy)
    np.testing.assert_allclose(t3t.to_numpy(float), t3m.to_numpy(float), atol=1e-3)  # cm
    figs = plotting.save_figures(toy, tmp_path / "figures")
    assert figs and all(p.stat().st_size > 10_000 for p in figs)


def test_an_engine_object_takes_no_named_options():
    with pytest.raises(rtls_eval.InputError, match="configure the engine object"):
        rtls_eval.evaluate(SAMPLE / "campaign.toml", engine=SummariesOnly(), workers=2)


@pytest.mark.parametrize("factor", [0, 1, 10**9])
def test_histogram_counts_are_numpys_unique_counts_by_either_path(factor, monkeypatch):
    """Both ways of counting (a dense bincount over a narrow bin range, a sort of a wide
    one; ``factor`` forces each) give numpy's ``unique(..., return_counts=True)`` of the
    bin indices, int64, for values far apart, ties, one value, none and negative bins."""
    from rtls_eval.models import summary

    monkeypatch.setattr(summary, "DENSE_RANGE_FACTOR", factor)
    rng = np.random.default_rng(factor % 7)
    for v in (rng.gamma(2.5, 0.06, 50_000), np.round(rng.gamma(2.5, 0.06, 50_000), 3),
              np.r_[rng.gamma(2, 0.05, 9000), 40.0, 1e3], np.array([0.25]), np.empty(0),
              rng.normal(0.0, 0.1, 5000)):
        h = summary.Histogram.of(v, 1e-6)
        u, c = np.unique(np.floor(v / 1e-6).astype(np.int64), return_counts=True)
        assert h.bins.dtype == h.counts.dtype == np.int64
        assert np.array_equal(h.bins, u) and np.array_equal(h.counts, c)


def test_histograms_pickle_compactly_and_exactly():
    """Partition summaries travel between Dask workers: a histogram pickles its bins as
    offsets and its counts in the smallest unsigned type (about a third of the bytes) and
    comes back as the same int64 arrays."""
    import pickle

    import numpy as np

    from rtls_eval.models.summary import Histogram

    rng = np.random.default_rng(0)
    for v in (rng.gamma(2.5, 0.06, 200_000), np.empty(0), np.array([3.0]),
              rng.gamma(2.5, 60.0, 1000), np.r_[np.zeros(70_000), 5.0]):
        h = Histogram.of(v, 1e-6)
        blob = pickle.dumps(h, protocol=5)
        r = pickle.loads(blob)
        assert r.width == h.width and r.bins.dtype == r.counts.dtype == np.int64
        assert np.array_equal(r.bins, h.bins) and np.array_equal(r.counts, h.counts)
        if h.bins.size > 1000:
            assert len(blob) < 0.4 * (h.bins.nbytes + h.counts.nbytes)


def test_group_codes_of_categories_present_keep_missing_labels_out():
    """Group codes number the categories present in category order; a missing label stays
    -1 even when the last category is present (it is no point's row), and plain labels
    are pandas' factorize."""
    import pandas as pd

    from rtls_eval.metrics import group_codes

    cat = pd.Categorical(["P3", None, "P1", "P3", None], categories=["P1", "P2", "P3"])
    codes, names = group_codes(pd.Series(cat))
    assert names == ["P1", "P3"] and codes.tolist() == [1, -1, 0, 1, -1]
    codes, names = group_codes(np.array(["b", "a", "b"], dtype=object))
    assert names == ["b", "a"] and codes.tolist() == [0, 1, 0]


def test_sample_errors_sort_once_when_the_models_follow(monkeypatch):
    """With ``keep_sorted`` (the models follow) the statistics and the models share one
    sort of the values; without, the statistics sort a copy of their own and the models
    sort again. The statistics, the Gamma's sufficient statistics and the GOF are the same
    either way."""
    import pandas as pd

    rng = np.random.default_rng(5)
    n = 5000
    frame = pd.DataFrame({"t_s": np.arange(n) * 0.02, "x_m": rng.normal(size=n),
                          "y_m": rng.normal(size=n), "point": ["GT1", "GT2"] * (n // 2),
                          "x_gt_m": 0.0, "y_gt_m": 0.0})
    frame["error_m"] = np.hypot(frame["x_m"], frame["y_m"])
    real = np.sort
    got = {}
    for keep in (False, True):
        sorts: list[int] = []
        with monkeypatch.context() as m:
            m.setattr(np, "sort", lambda *a, c=sorts, **k: c.append(np.size(a[0])) or real(*a, **k))
            e = SampleErrors(frame, "error_m", None, keep_sorted=keep)
            got[keep] = (e.summary(), e.gamma_stats(), e.gof(2.0, 0.5))
        assert sorts.count(n) == (1 if keep else 2)
    assert got[True] == got[False]
