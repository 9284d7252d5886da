"""Parquet store (rtls-eval ingest) and the Dask engine on a real LocalCluster.

The engine must give the in-memory engine's results: exact fields (counts, moments, RMSE,
bias, covariance, the Gamma MLE and its standard errors, skewness, the bootstrap
intervals) to 1e-9 relative; percentiles within 0.1 mm; the paper's GOF and KS within
1e-5 (and within the bound of the histogram, rtls_eval.models.summary.gof_error_bound).
"""

from __future__ import annotations

import math
import shutil
import warnings

import pandas as pd
import pytest

from conftest import SAMPLE, run_cli
from rtls_eval.engine import evaluate
from rtls_eval.engine.ingest import ingest
from rtls_eval.io.store import load_log
from rtls_eval.models.summary import DEFAULT_WIDTH_M, gof_error_bound
from rtls_eval.output.results_json import campaign_document

EXACT = ("n",)
EXACT_STATS = ("mean", "std", "max", "rmse")
PCT = ("median", "p50", "p75", "p90", "p95", "p99", "p999")
EXACT_GAMMA = ("shape", "scale_m", "loglik", "se_shape", "se_scale_m", "mean_m", "var_m2",
               "skewness_sample", "skewness_model", "n")


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("distributed")
    from rtls_eval.engine.dask import local_cluster

    cluster = local_cluster(2)  # the engine's own cluster, as `fit --engine dask` starts it
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def assert_same(mem: dict, dk: dict) -> dict[str, float]:
    """Compare two results documents; return the largest approximate differences."""
    worst = {"pct_m": 0.0, "gof_mse": 0.0, "ks": 0.0}
    assert [c["name"] for c in mem["configurations"]] == [c["name"]
                                                          for c in dk["configurations"]]
    for a, b in zip(mem["configurations"], dk["configurations"], strict=True):
        name = a["name"]
        assert a["n"] == b["n"] and a["excluded"] == b["excluded"], name
        for k in EXACT_STATS:
            assert rel(a["stats_m"][k], b["stats_m"][k]) < 1e-9, (name, k)
        for k in PCT:
            d = abs(a["stats_m"][k] - b["stats_m"][k])
            worst["pct_m"] = max(worst["pct_m"], d)
            assert d < 1e-4, (name, k, d)  # 0.1 mm
        if "bias_m" in a:
            flat_a = [*a["bias_m"], *a["cov_m2"][0], *a["cov_m2"][1]]
            flat_b = [*b["bias_m"], *b["cov_m2"][0], *b["cov_m2"][1]]
            for u, v in zip(flat_a, flat_b, strict=True):
                assert abs(u - v) <= 1e-9 * max(abs(u), 1e-12), name
        assert set(a["points"]) == set(b["points"]), name
        for p, pa in a["points"].items():
            pb = b["points"][p]
            if pa["n"] == 0:  # a point whose windows hold no sample: no statistic in both
                assert pb["n"] == 0 and pa["mean"] is None and pb["mean"] is None, (name, p)
                continue
            assert pa["n"] == pb["n"] and rel(pa["mean"], pb["mean"]) < 1e-9, (name, p)
            assert abs(pa["p90"] - pb["p90"]) < 1e-4, (name, p)
        ga, gb = a["gamma"], b["gamma"]
        for k in EXACT_GAMMA:
            assert rel(ga[k], gb[k]) < 1e-9, (name, k, ga[k], gb[k])
        bound = gof_error_bound(ga["shape"], ga["scale_m"], DEFAULT_WIDTH_M)
        for k in ("gof_mse", "ks"):
            d = abs(ga[k] - gb[k])
            worst[k] = max(worst[k], d)
            assert d < 1e-5, (name, k, d)
        assert abs(ga["ks"] - gb["ks"]) <= bound + 1 / a["n"], name
        for k in ("cvm", "ad"):  # sums over n terms: n times the per-term bound
            assert abs(ga[k] - gb[k]) <= a["n"] * bound, (name, k)
        # GT-point blocks from per-point sums; time blocks from the gathered series
        for k in ("shape", "scale", "q90", "q999"):
            for u, v in zip(ga["ci"][k], gb["ci"][k], strict=True):
                assert rel(u, v) < 1e-9, (name, "ci", k)
        assert ga["ci"]["n_blocks"] == gb["ci"]["n_blocks"], name
        for lv, pa in a["percentiles"].items():
            assert abs(pa["experimental_m"] - b["percentiles"][lv]["experimental_m"]) < 1e-4
            assert rel(pa["estimated_m"], b["percentiles"][lv]["estimated_m"]) < 1e-9
    sa, sb = mem["safety_margins"], dk["safety_margins"]
    for kind in ("nominal", "hazard"):
        for sc in ("static", "mobile"):
            for lv, v in sa[kind][sc].items():
                assert abs(v - sb[kind][sc][lv]) < 1e-4
    for sc, v in sa["thresholds_m"].items():
        assert rel(v, sb["thresholds_m"][sc]) < 1e-9
    return worst


def test_sample_campaign_equals_the_in_memory_engine(client, tmp_path):
    rep = ingest(SAMPLE / "campaign.toml", tmp_path / "store")
    assert rep.parts == 7 and rep.rows["uwb_human"] == 19_900
    man = rep.manifest
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem_result = evaluate(SAMPLE / "campaign.toml", compare=False)
        dk_result = evaluate(man, engine="dask", client=client, compare=False)
        mem, dk = campaign_document(mem_result), campaign_document(dk_result)
        via_store = campaign_document(evaluate(man, compare=False))
    # the store itself changes nothing for the in-memory engine
    assert via_store["configurations"] == mem["configurations"]
    assert via_store["sources"]["uwb_human"]["skipped"] == mem["sources"]["uwb_human"][
        "skipped"]
    worst = assert_same(mem, dk)
    assert worst["pct_m"] < 1e-6  # 1 µm bins
    # the detection configuration: the same CLEAR-MOD counts from the partitions
    md = next(c for c in mem["configurations"] if c["kind"] == "detection")["detection"]
    kd = next(c for c in dk["configurations"] if c["kind"] == "detection")["detection"]
    assert {k: kd[k] for k in ("tp", "fp", "fn", "n_gt", "n_det", "frames")} \
        == {k: md[k] for k in ("tp", "fp", "fn", "n_gt", "n_det", "frames")}
    # the tracking metrics need the whole sequence: the Dask engine says so, with the reason
    assert md["id_switches"] == md["tracking"]["id_switches"] and "tracking" not in kd
    assert kd["id_switches"] is None
    assert kd["not_computable"]["mota"].startswith("the tracking metrics need each sequence")
    assert kd["moda"] == pytest.approx(md["moda"], rel=1e-12)
    assert kd["modp"] == pytest.approx(md["modp"], rel=1e-12)
    # and the same per-frame series (misses of frames without detections included)
    name = next(c["name"] for c in mem["configurations"] if c["kind"] == "detection")
    pm, pk = (r[name].detection.per_frame for r in (mem_result, dk_result))
    pd.testing.assert_frame_equal(pk, pm, check_dtype=False)
    assert int(pm["fn"].sum()) == md["fn"] and int(pm["fp"].sum()) == md["fp"]


def test_cli_ingest_is_incremental_and_fit_engine_dask(tmp_path):
    d = tmp_path / "camp"
    shutil.copytree(SAMPLE, d)
    man = d / "campaign.toml"
    # the tripod session as two captures and a glob
    text = man.read_text().replace('path = "uwb_static_tripod.jsonl.gz"',
                                   'path = "captures/tripod-*.jsonl.gz"')
    (d / "captures").mkdir()
    import gzip

    lines = gzip.decompress((d / "uwb_static_tripod.jsonl.gz").read_bytes()).splitlines(True)
    half = len(lines) // 2
    (d / "captures" / "tripod-1.jsonl.gz").write_bytes(gzip.compress(b"".join(lines[:half])))
    man.write_text(text)
    store = tmp_path / "store"
    assert run_cli(["ingest", str(man), "--store", str(store)]) == 0
    log = load_log(store)
    assert len(log["sources"]["uwb_tripod"]["files"]) == 1
    parts_before = sorted(p.name for p in (store / "data").rglob("*.parquet"))
    (d / "captures" / "tripod-2.jsonl.gz").write_bytes(gzip.compress(b"".join(lines[half:])))
    rep = ingest(man, store)
    assert list(rep.added) == ["uwb_tripod"] and len(rep.unchanged["uwb_tripod"]) == 1
    assert sum(len(v) for v in rep.unchanged.values()) == 7  # nothing else re-read
    parts_after = sorted(p.name for p in (store / "data").rglob("*.parquet"))
    assert set(parts_before) < set(parts_after) and len(parts_after) == 8
    out_m, out_d = tmp_path / "mem", tmp_path / "dask"
    assert run_cli(["fit", str(SAMPLE / "campaign.toml"), "--out", str(out_m), "--quiet",
                    "--no-compare", "--no-figures"]) == 0
    assert run_cli(["fit", str(store / "campaign.toml"), "--engine", "dask", "--workers",
                    "2", "--out", str(out_d), "--quiet", "--no-compare"]) == 0
    # the glob source, read in memory, is the original single file
    out_g = tmp_path / "glob"
    assert run_cli(["fit", str(man), "--out", str(out_g), "--quiet", "--no-compare",
                    "--no-figures"]) == 0
    assert (out_g / "tables" / "table3.md").read_text().split("\n", 1)[1] == \
        (out_m / "tables" / "table3.md").read_text().split("\n", 1)[1]
    t3m = (out_m / "tables" / "table3.md").read_text()
    t3d = (out_d / "tables" / "table3.md").read_text()
    assert t3m == t3d  # Table 3 at its printed precision
    assert (out_m / "tables" / "table6.md").read_text() == \
        (out_d / "tables" / "table6.md").read_text()
    # per-sample errors stay on the workers; the static delta (one value per GT point) is
    # computed on the client and written as in memory
    from rtls_eval.output.writers import slug

    assert {p.name for p in (out_d / "errors").iterdir()} == {f"{slug('static case')}.parquet"}
    # the same figures, drawn from the histograms and a sample of positions
    assert {p.name for p in (out_d / "figures").iterdir()} == {
        f"{k}_{kind}.png" for k in ("cdf", "ccdf", "model_checks")
        for kind in ("static", "mobile", "detection", "delta")
    } | {"scatter_static.png", "scatter_mobile.png", "percentiles.png", "floor_map.png"}
    # the Dask engine refuses a manifest that does not read a store
    assert run_cli(["fit", str(man), "--engine", "dask", "--out", str(tmp_path / "x"),
                    "--quiet"]) == 1


@pytest.mark.slow
def test_series_of_sources_over_the_limit_stay_on_the_workers(client, tmp_path):
    """A source with more rows than series_limit ships no series from its partitions; a
    configuration that selects few enough of it gets its series in a second pass, so the
    results still equal the in-memory engine's, and one over the limit says why it has
    none."""
    from rtls_eval.engine.dask import DaskEngine

    rep = ingest(SAMPLE / "campaign.toml", tmp_path / "store")
    assert rep.rows["uwb_tripod"] > 17_000
    from rtls_eval.campaign import load_campaign
    from rtls_eval.io.store import read_store, store_meta

    for src in load_campaign(rep.manifest).sources.values():  # the client reads no data
        assert store_meta(src.path) == read_store(src.path)[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = evaluate(SAMPLE / "campaign.toml", compare=False)
        dk = evaluate(rep.manifest, engine=DaskEngine(client=client, series_limit=17_000),
                      compare=False)
        tight = evaluate(rep.manifest, engine=DaskEngine(client=client, series_limit=10_000),
                         compare=False)
    assert mem["UWB (tripod)"].n <= 17_000
    assert dk["UWB (tripod)"].errors.series() is not None  # from the second pass
    assert_same(campaign_document(mem), campaign_document(dk))
    assert tight["UWB (tripod)"].errors.series() is None
    assert any("series_limit = 10,000" in n for n in tight.warnings)


def test_four_million_samples_equal_the_in_memory_engine(client, tmp_path):
    """Millions of samples in several partitions per source: the engines agree (the Dask
    engine's own scale, 10^8 samples, is benchmarks/bench_dask.py's)."""
    from rtls_eval.simulate import SimulationSettings, simulate_campaign

    n_uwb = 3_500_000
    man = simulate_campaign(tmp_path / "camp", fmt="parquet",
                            settings=SimulationSettings(dwell_s=n_uwb / (2 * 11 * 50.0)))
    rep = ingest(man, tmp_path / "store")
    total = sum(rep.rows.values())
    assert total >= 4_000_000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = campaign_document(evaluate(man, compare=False, bootstrap=200))
        dk = campaign_document(evaluate(rep.manifest, engine="dask", client=client,
                                        compare=False, bootstrap=200))
    worst = assert_same(mem, dk)
    assert worst["pct_m"] < 1e-6 and math.isfinite(worst["ks"])


def test_several_targets_through_the_dask_engine(client, tmp_path):
    """The plan's per-configuration ids, pooling rule and per-id references run where the
    partitions are: the Dask engine gives the in-memory counts and statistics."""
    from test_many_targets import OFFSETS, _bodies, trolley

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    m = trolley(tmp_path / "a", "pool_ids = true")
    rep = ingest(m, tmp_path / "store")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = evaluate(m, models=False)["trolley"]
        dk = evaluate(rep.manifest, engine="dask", client=client, models=False)["trolley"]
    assert dk.n == mem.n == 3 * 598
    assert dk.stats.mean == pytest.approx(mem.stats.mean, rel=1e-12)
    assert dk.pool_ids and dk.ids == {}  # per-id rows need the samples (the note says so)
    b = _bodies(tmp_path / "b", 'match = { tag0 = "body0", tag1 = "body1", tag2 = "body2" }')
    rep = ingest(b, tmp_path / "store_b")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dk = evaluate(rep.manifest, engine="dask", client=client, models=False)["trolley"]
    assert dk.n == 3 * 598
    assert dk.stats.max == pytest.approx(max(OFFSETS.values()), abs=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_a_k_way_merge_equals_the_pairwise_sum(seed):
    """ErrorSummary.merge(*parts) is parts[0] + parts[1] + ... exactly: the same histogram
    bins and counts (dense and sparse ranges, empty parts, points seen by some parts only),
    moments, exclusions, sample and series."""
    import functools
    import operator

    import numpy as np

    from rtls_eval.models.summary import ErrorSummary, Histogram, summarize

    rng = np.random.default_rng(seed)
    parts = []
    for k in range(int(rng.integers(2, 12))):
        n = int(rng.integers(0, 3000)) if k else 2000
        e = rng.gamma(2.0, 0.05, n)
        if seed % 2:  # a far outlier: the sparse (unique) path of the merge
            e[: min(n, 1)] = 5e3
        pts = rng.choice(["P1", "P2", "P3"][: int(rng.integers(1, 4))], n)
        dx, dy = rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)
        s = summarize(e, pd.Categorical(pts), dx=dx, dy=dy,
                      px=dx, py=dy, t=np.sort(rng.uniform(0, 100, n)), width=1e-6,
                      floor=0.001, excluded={"x": k})
        parts.append(s)
    got = ErrorSummary.merge(*parts)
    want = functools.reduce(operator.add, parts)
    assert got.total == want.total and got.excluded == want.excluded
    assert np.array_equal(got.hist.bins, want.hist.bins)
    assert np.array_equal(got.hist.counts, want.hist.counts)
    assert list(got.points) == list(want.points)
    for p in want.points:
        assert got.points[p][0] == want.points[p][0]
        assert np.array_equal(got.points[p][1].bins, want.points[p][1].bins)
        assert np.array_equal(got.points[p][1].counts, want.points[p][1].counts)
    assert got.hist.n == sum(len(s.hist.bins) and s.hist.n for s in parts)
    with pytest.raises(ValueError, match="widths"):
        Histogram.merge([parts[0].hist, Histogram.of(np.array([0.1]), 1e-3)])


def test_the_engines_workers_keep_large_columns_on_the_heap(client, monkeypatch):
    """The engine's LocalCluster starts its workers with glibc's mmap threshold raised
    (distributed's own trim setting kept), and a MALLOC_MMAP_THRESHOLD_ of the user's
    environment wins."""
    import distributed

    from rtls_eval.engine.dask import WORKER_MMAP_THRESHOLD, local_cluster

    def env() -> tuple[str | None, str | None]:
        import os

        return os.environ.get("MALLOC_MMAP_THRESHOLD_"), os.environ.get("MALLOC_TRIM_THRESHOLD_")

    got = set(client.run(env).values())
    assert got == {(str(WORKER_MMAP_THRESHOLD), "65536")}
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "1048576")
    cluster = local_cluster(1)
    try:
        with distributed.Client(cluster) as c:
            assert set(c.run(env).values()) == {("1048576", "65536")}
    finally:
        cluster.close()


def test_censored_detector_on_the_dask_engine_says_why(client, tmp_path):
    """zeros = "censor" on the Dask engine, which keeps no per-sample values: the model is
    refused with that one named reason (not a wrong, floored model), and the detection
    counts are still those of the memory engine."""
    from test_small_values import grid_detector

    m = grid_detector(tmp_path, frames=300)
    rep = ingest(m, tmp_path / "store")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dk = evaluate(rep.manifest, engine="dask", client=client)["grid detector"]
        mem = evaluate(m, bootstrap=0, compare=False)["grid detector"]
    assert dk.gamma is None and "does not keep" in (dk.fit_error or "")
    assert mem.gamma is not None and mem.gamma.n_censored > 0
    assert dk.detection is not None and mem.detection is not None
    assert (dk.detection.tp, dk.detection.fp, dk.detection.fn) == (
        mem.detection.tp, mem.detection.fp, mem.detection.fn)


#: Engine cells of the features-together matrix: each hazard in one kind's file (the
#: whole campaign, all kinds and both deltas, is evaluated in every cell), with the model
#: comparison and the intervals on. The memory engine's cells of every kind x hazard are in
#: test_features_together; here each hazard once, each kind at least once.
ENGINE_CELLS = [("static", "clean"), ("static", "nan"), ("mobile", "inf"),
                ("detection", "1e300"), ("mobile", "duplicate"), ("static", "empty window")]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from test_features_together import small_campaign

    return small_campaign(tmp_path_factory.mktemp("small") / "camp")


@pytest.mark.parametrize(("kind", "hazard"), ENGINE_CELLS)
def test_a_hazard_gives_both_engines_one_answer(client, small, tmp_path, kind, hazard):
    """One bad row (or a window without a sample) through both engines, models on: the same
    counts, statistics, Gamma models, intervals and families for every configuration, the
    dropped row counted once by its reason, and every configuration with a model and its
    interval or one named reason."""
    from test_features_together import _assert_every_model_or_reason, empty_window, put_hazard

    bad = tmp_path / "bad"
    shutil.copytree(small, bad)
    reason = point = None
    if hazard == "empty window":
        point = empty_window(bad)
    elif hazard != "clean":
        reason, _ = put_hazard(bad, None, kind, hazard)
    rep = ingest(bad / "campaign.toml", tmp_path / "store")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = campaign_document(evaluate(bad / "campaign.toml", bootstrap=200))
        dk = campaign_document(evaluate(rep.manifest, engine="dask", client=client,
                                        bootstrap=200))
    for doc in (mem, dk):
        _assert_every_model_or_reason({c["name"]: c for c in doc["configurations"]},
                                      doc["warnings"])
    assert_same(mem, dk)
    for a, b in zip(mem["configurations"], dk["configurations"], strict=True):
        ra = [m["family"] for m in a["model_comparison"]["ranking"]]
        rb = [m["family"] for m in b["model_comparison"]["ranking"]]
        assert sorted(ra) == sorted(rb) and ra[0] == rb[0], a["name"]
    if reason is not None:
        for doc in (mem, dk):
            assert sum(s["skipped"].get(reason, 0) for s in doc["sources"].values()) == 1
    if point is not None:
        for doc in (mem, dk):
            tripod = next(c for c in doc["configurations"] if c["name"] == "UWB (tripod)")
            assert tripod["points"][point]["n"] == 0 and len(tripod["points"]) == 11
