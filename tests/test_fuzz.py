"""Fuzzing the readers and the manifest loader (hypothesis): whatever the bytes, the answer
is a result or an InputError naming the file — never another exception."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import orjson
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtls_eval.campaign import load_campaign
from rtls_eval.exceptions import InputError
from rtls_eval.io import read_positions

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
        st.sampled_from(["tagId", "timestamp", "success", "data", "coordinates", "x", "y",
                         "z", "detections", "id", "camera", "confidence", "payload", "t_rx",
                         "topic", "encoding"]) | st.text(max_size=5), kids, max_size=5),
    max_leaves=12)


def _outcome(fn, path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            fn(path)
        except InputError as exc:
            assert str(path) in str(exc) or exc.path is not None or exc.field is not None, exc


def _on_bytes(fn, data: bytes, suffix: str) -> None:
    """Run ``fn`` on ``data`` written to a file named ``input{suffix}``, removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="fuzz-") as d:
        p = Path(d) / f"input{suffix}"
        p.write_bytes(data)
        _outcome(fn, p)


@FUZZ
@given(st.binary(max_size=400))
def test_csv_reader_on_any_bytes(data):
    _on_bytes(lambda p: read_positions("csv", str(p), system="uwb"), data, ".csv")


cells = st.one_of(st.integers(-10**6, 10**6).map(str), st.floats().map(repr),
                  st.text(alphabet=",;\"' .-e0123456789abcnNa:T\t", max_size=6),
                  st.just(""))


@FUZZ
@given(st.lists(st.lists(cells, min_size=1, max_size=5), max_size=8))
def test_csv_reader_on_rows_under_a_header(rows):
    text = "t_s,id,x_m,y_m\n" + "\n".join(",".join(r) for r in rows) + "\n"
    _on_bytes(lambda p: read_positions("csv", str(p), system="uwb"),
              text.encode(), ".csv")


@FUZZ
@given(st.lists(json_values, max_size=6), st.sampled_from(["pozyx-mqtt", "cv-mqtt"]))
def test_capture_readers_on_json_lines(values, fmt):
    lines = b"\n".join(orjson.dumps({"t_rx": 1.0, "topic": "tags", "payload": v})
                       if i % 2 else orjson.dumps(v) for i, v in enumerate(values))
    _on_bytes(lambda p: read_positions(fmt, str(p), system="uwb"), lines, ".jsonl")


@FUZZ
@given(st.binary(max_size=300), st.sampled_from(["pozyx-mqtt", "cv-mqtt"]),
       st.booleans())
def test_capture_readers_on_any_bytes(data, fmt, gz):
    import gzip

    raw = gzip.compress(data)[: max(1, len(data))] if gz else data  # gzip, maybe cut
    _on_bytes(lambda p: read_positions(fmt, str(p), system="uwb"),
              raw, ".jsonl.gz" if gz else ".jsonl")


toml_values = st.recursive(
    st.booleans() | st.integers(-1000, 1000) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=10),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(
        st.sampled_from(["campaign", "ground_truth", "sources", "static", "mobile", "delta",
                         "points", "path", "format", "system", "name", "source", "windows",
                         "route", "a", "b", "columns", "length_unit", "window", "cameras",
                         "min_error_m", "max_gap_s", "offset_s", "ids"]), kids, max_size=5),
    max_leaves=15)


@FUZZ
@given(st.dictionaries(st.sampled_from(["campaign", "ground_truth", "sources", "static",
                                         "mobile", "delta", "safety", "cameras", "extra"]),
                       toml_values, max_size=5))
def test_manifest_loader_on_any_table(doc):
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        return  # not representable as TOML (e.g. mixed arrays in old TOML)
    _on_bytes(load_campaign, text.encode(), ".toml")


@FUZZ
@given(st.binary(max_size=200))
def test_manifest_loader_on_any_bytes(data):
    _on_bytes(load_campaign, data, ".toml")


def _paths(d, prefix=()):
    """Every (path, value) of a parsed TOML document."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield (*prefix, k), v
            yield from _paths(v, (*prefix, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield (*prefix, i), v
            yield from _paths(v, (*prefix, i))


@FUZZ
@given(st.data())
def test_manifest_loader_on_mutations_of_the_sample(data):
    """One value of the sample manifest replaced by anything: the loader still answers
    with a campaign or an InputError (deep paths: sources, routes, windows, deltas)."""
    import copy
    import shutil
    import tomllib

    from conftest import SAMPLE

    base = tomllib.loads((SAMPLE / "campaign.toml").read_text())
    paths = [p for p, _ in _paths(base)]
    where = data.draw(st.sampled_from(paths))
    value = data.draw(toml_values)
    doc = copy.deepcopy(base)
    cur = doc
    for k in where[:-1]:
        cur = cur[k]
    cur[where[-1]] = value
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):
        return
    with tempfile.TemporaryDirectory(prefix="fuzz-camp-") as folder:
        d = Path(folder)
        for f in ("gt_points.csv", "route.csv", "static_windows_human.csv",
                  "static_windows_tripod.csv", "cameras.json"):
            shutil.copy(SAMPLE / f, d / f)
        for f in SAMPLE.glob("*.jsonl.gz"):
            (d / f.name).write_bytes(b"")  # the loader checks existence, not content
        (d / "campaign.toml").write_text(text)
        _outcome(load_campaign, d / "campaign.toml")


@FUZZ
@given(st.sampled_from(["uwb_mobile.jsonl.gz", "cv_mobile.jsonl.gz"]), st.integers(0, 29),
       st.integers(0, 300), st.binary(max_size=6))
def test_capture_readers_on_damaged_sample_lines(name, line, pos, junk):
    import gzip

    from conftest import SAMPLE

    lines = gzip.decompress((SAMPLE / name).read_bytes()).splitlines()[:30]
    s = lines[line]
    pos = min(pos, len(s))
    lines[line] = s[:pos] + junk + s[pos + len(junk):]
    fmt = "pozyx-mqtt" if name.startswith("uwb") else "cv-mqtt"
    _on_bytes(lambda p: read_positions(fmt, str(p), system="uwb"),
              b"\n".join(lines) + b"\n", ".jsonl")
