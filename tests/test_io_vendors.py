"""Vendor readers (issue 22): Sewio, Quuppa and DWM1001 excerpts in each vendor's published
layout (tests/data), their units and times, every skipped record by reason and line, the
pyarrow fast path equal to the message-by-message one, and a campaign evaluated from each."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import orjson
import pandas as pd
import pytest

import rtls_eval
from rtls_eval.exceptions import InputError
from rtls_eval.io import quuppa, read_positions, sewio
from rtls_eval.io.captures import capture_line
from rtls_eval.io.dwm1001 import read_dwm1001, read_dwm1001_ranges
from rtls_eval.io.quuppa import read_quuppa
from rtls_eval.io.ranges import read_ranges
from rtls_eval.io.sewio import read_sewio

DATA = Path(__file__).parent / "data"
SEWIO = DATA / "sewio_websocket_excerpt.jsonl"
QUUPPA = DATA / "quuppa_location_excerpt.jsonl"
DWM = DATA / "dwm1001_lec_excerpt.txt"


def utc(s: str) -> float:
    return datetime.fromisoformat(s).replace(tzinfo=UTC).timestamp()


def as_capture(src: Path, dst: Path, topic: str, t0: float = 1000.0) -> Path:
    """The payload lines of ``src`` as an MQTT ``jsonl`` capture (the fast path's input)."""
    lines = [capture_line(t0 + 0.01 * k, topic, 0, False, raw)[0]
             for k, raw in enumerate(src.read_bytes().splitlines())]
    dst.write_bytes(b"".join(lines))
    return dst


def no_slow_path(monkeypatch, module, name="_slow_fn"):
    """Make the message-by-message path fail loudly: the read must not need it."""
    def boom(*a, **k):
        raise AssertionError("slow path used")
    if name == "_slow_fn":
        monkeypatch.setattr(module, name, lambda *a, **k: boom)
    else:
        monkeypatch.setattr(module, name, boom)


# --------------------------------------------------------------------------- Sewio

def test_sewio_excerpt_positions_times_and_every_skipped_message():
    df, meta = read_sewio(SEWIO)
    assert list(df["id"]) == ["18", "18", "21", "18"]
    np.testing.assert_allclose(df["x_m"], [6.34, 6.48, 3.05, 6.48], rtol=0, atol=1e-12)
    np.testing.assert_allclose(df["y_m"], [2.27, 2.32, 4.10, 2.32], rtol=0, atol=1e-12)
    assert np.isnan(df["z_m"].iloc[0]) and df["z_m"].iloc[1] == pytest.approx(1.10)
    np.testing.assert_allclose(df["t_s"], [utc("2016-10-18 14:16:56.365"),
                                           utc("2016-10-18 14:16:56.565"),
                                           utc("2016-10-18 14:16:57.300"),
                                           utc("2016-10-18 15:02:07.610")], rtol=0, atol=1e-6)
    assert df["confidence_radius_m"].iloc[0] == pytest.approx(0.10)
    # battery and zone-status messages, a posX/posY pair 100 ms apart, an 'n/a' value
    assert meta.skipped == {"no_position": 2, "split_position": 1, "bad_value": 1}
    assert meta.lines_read == 8 and meta.lines_read - meta.rows == sum(meta.skipped.values())
    probs = meta.details["problems"]
    assert probs["split_position"]["lines"] == [6] and probs["bad_value"]["lines"] == [7]
    assert meta.details["tags"]["21"] == {"records": 3, "positions": 1}


def test_sewio_alias_naming_tag_filter_and_strict():
    df, meta = read_sewio(SEWIO, id_field="alias")
    assert set(df["id"]) == {"forklift-3", "operator-2"}
    assert meta.skipped["no_position"] == 2  # not 'wrong_shape': they name no alias
    df, meta = read_sewio(SEWIO, tags=["21"])
    assert list(df["id"]) == ["21"] and meta.skipped["other_tag"] == 5
    with pytest.raises(InputError, match=r"jsonl:6, .*split_position"):
        read_sewio(SEWIO, strict=True)
    with pytest.raises(InputError, match="id_field"):
        read_sewio(SEWIO, id_field="mac")


def sewio_messages(n: int, rng: np.random.Generator) -> tuple[list[bytes], pd.DataFrame]:
    t0 = datetime(2024, 3, 1, 8, 0, tzinfo=UTC).timestamp()
    t = t0 + np.round(np.cumsum(rng.uniform(0.05, 0.2, n)), 3)
    x, y = np.round(rng.uniform(0, 40, n), 2), np.round(rng.uniform(0, 20, n), 2)
    tag = rng.choice(["7", "8", "9"], n)
    out = []
    for k in range(n):
        at = datetime.fromtimestamp(t[k], UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
        out.append(orjson.dumps({"resource": f"/feeds/{tag[k]}", "body": {
            "id": str(tag[k]), "datastreams": [
                {"id": "posX", "current_value": f" {x[k]:.2f}", "at": at},
                {"id": "posY", "current_value": f"{y[k]:.2f}", "at": at}]}}))
    return out, pd.DataFrame({"t_s": t, "id": tag, "x_m": x, "y_m": y})


def test_sewio_fast_path_equals_the_message_path(tmp_path, monkeypatch):
    msgs, truth = sewio_messages(3000, np.random.default_rng(1))
    lines = tmp_path / "ws.jsonl"
    lines.write_bytes(b"\n".join(msgs) + b"\n")
    with monkeypatch.context() as mp:  # the reference: message by message
        mp.setattr(sewio, "_fast_fn", lambda *a: lambda *b: None)
        slow, _ = read_sewio(lines)
    cap = as_capture(lines, tmp_path / "mqtt.jsonl", "rtls/sewio")
    no_slow_path(monkeypatch, sewio)
    fast, meta = read_sewio(cap, chunk_bytes=1 << 18)  # several blocks
    bare, _ = read_sewio(lines, chunk_bytes=1 << 18)  # a websocket recording
    assert meta.rows == 3000 and meta.skipped == {}
    cols = ["t_s", "x_m", "y_m"]
    pd.testing.assert_frame_equal(fast[cols], slow[cols])
    pd.testing.assert_frame_equal(bare[cols], slow[cols])
    assert list(fast["id"]) == list(slow["id"]) == list(bare["id"])
    assert "t_rx_s" in fast and "t_rx_s" not in bare
    order = np.argsort(truth["t_s"].to_numpy(), kind="stable")
    np.testing.assert_allclose(fast["t_s"], truth["t_s"].to_numpy()[order], atol=1e-6,
                               rtol=0)
    np.testing.assert_array_equal(fast["x_m"], truth["x_m"].to_numpy()[order])


# --------------------------------------------------------------------------- Quuppa

def test_quuppa_excerpt_units_types_and_skipped():
    df, meta = read_quuppa(QUUPPA)
    np.testing.assert_array_equal(df["t_s"], [1700000000.123, 1700000000.223,
                                              1700000000.423, 1700000000.450])
    assert list(df["id"]) == ["a4da22e0f1c2"] * 3 + ["a4da22e0aa02"]
    np.testing.assert_array_equal(df["x_m"], [12.41, 12.52, 12.60, 7.5])
    assert np.isnan(df["z_m"].iloc[3]) and df["z_m"].iloc[0] == 1.2  # 2D location
    np.testing.assert_array_equal(df["location_radius_m"], [0.31, 0.30, 0.29, 0.8])
    assert (df["system"] == "ble").all()
    # a proximity "location" is a locator's position, not a fix; a null location; "x"
    assert meta.skipped == {"not_position": 1, "missing_data": 1, "bad_location": 1}
    assert meta.lines_read == 7 and meta.rows == 4
    assert meta.details["problems"]["bad_location"]["lines"] == [6]
    assert meta.details["coordinate_systems"] == {"cs-hall-a": 4}
    with pytest.raises(InputError, match=r"jsonl:6, .*bad_location"):
        read_quuppa(QUUPPA, strict=True)


def test_quuppa_refuses_positions_in_two_coordinate_systems(tmp_path):
    lines = QUUPPA.read_text().splitlines()
    other = orjson.loads(lines[0])
    other.update(locationCoordSysId="cs-hall-b", locationTS=1700000000999)
    p = tmp_path / "two.jsonl"
    p.write_text("\n".join([*lines, orjson.dumps(other).decode()]) + "\n")
    with pytest.raises(InputError, match=r"2 coordinate systems.*cs-hall-a: 4.*cs-hall-b: 1"):
        read_quuppa(p)
    df, meta = read_quuppa(p, coordinate_system="cs-hall-b")
    assert list(df["t_s"]) == [1700000000.999]
    assert meta.rows == 1 and meta.skipped["other_coordinate_system"] == 4
    with pytest.raises(InputError, match="cs-hall-c"):
        read_quuppa(p, coordinate_system="cs-hall-c")


def test_quuppa_fast_path_equals_the_message_path(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    msgs = []
    for k in range(2000):
        tag = {"tagId": f"tag{k % 5}", "locationType": "position",
               "location": [round(float(rng.uniform(0, 30)), 2),
                            round(float(rng.uniform(0, 30)), 2), 1.2],
               "locationTS": 1700000000000 + 50 * k, "locationRadius": 0.3,
               "locationCoordSysId": "cs"}
        if k % 100 == 0:  # a REST poll among the pushed objects
            msgs.append({"code": 0, "status": "Ok", "responseTS": 1, "tags": [tag]})
        else:
            msgs.append(tag)
    lines = tmp_path / "q.jsonl"
    lines.write_bytes(b"\n".join(orjson.dumps(m) for m in msgs) + b"\n")
    with monkeypatch.context() as mp:  # the reference: message by message
        mp.setattr(quuppa, "_fast", lambda *a: None)
        slow, _ = read_quuppa(lines)
    cap = as_capture(lines, tmp_path / "mqtt.jsonl", "quuppa/location")
    no_slow_path(monkeypatch, quuppa, "_slow")
    fast, meta = read_quuppa(cap, chunk_bytes=1 << 17)
    bare, _ = read_quuppa(lines, chunk_bytes=1 << 17)
    assert meta.rows == 2000 and meta.skipped == {}
    cols = ["t_s", "x_m", "y_m", "z_m", "location_radius_m"]
    pd.testing.assert_frame_equal(fast[cols], slow[cols])
    pd.testing.assert_frame_equal(bare[cols], slow[cols])
    np.testing.assert_array_equal(fast["t_s"], 1700000000.0 + 0.05 * np.arange(2000))


# --------------------------------------------------------------------------- DWM1001

#: The track the excerpt's ranges were computed from (2 decimals, as the shell prints).
DWM_TRACK = np.array([[1.20, 5.30], [1.25, 5.22], [1.31, 5.15], [1.38, 5.07], [1.44, 5.00]])


def test_dwm1001_device_positions_and_skipped_lines():
    df, meta = read_dwm1001(DWM, source_name="tag-17")
    np.testing.assert_array_equal(df["t_s"], [1722000000.10, 1722000000.20, 1722000000.40,
                                              1722000000.50, 1722000000.60])
    np.testing.assert_array_equal(df["x_m"], [1.23, 1.28, 1.41, 1.47, 1.50])
    np.testing.assert_array_equal(df["quality"], [90, 91, 93, 94, 96])  # qf [%]
    assert (df["id"] == "tag-17").all()
    # the prompt and its echo, a record cut after one anchor, a DIST without POS
    assert meta.skipped == {"shell_output": 2, "bad_record": 1, "no_position": 1}
    assert meta.lines_read == 9 and meta.details["problems"]["bad_record"]["lines"] == [6]
    with pytest.raises(InputError, match=r"txt:6, .*bad_record"):
        read_dwm1001(DWM, strict=True)


def test_dwm1001_multilateration_recovers_the_track_and_equals_the_ranges_reader(tmp_path):
    df, meta = read_dwm1001(DWM, solve="multilateration")
    assert meta.skipped == {"shell_output": 2, "bad_record": 1, "no_position": 1}
    np.testing.assert_allclose(df[["x_m", "y_m"]], DWM_TRACK, atol=0.02)  # 5 mm ranges
    ranges, anchors = read_dwm1001_ranges(DWM)
    assert len(ranges) == 20 and list(anchors["anchor"]) == ["1151", "0CA8", "111C", "1150"]
    np.testing.assert_array_equal(anchors[["x_m", "y_m", "z_m"]].iloc[0], [5.0, 8.0, 2.25])
    ranges.to_csv(tmp_path / "r.csv", index=False)
    anchors.to_csv(tmp_path / "a.csv", index=False)
    ref, _ = read_ranges(tmp_path / "r.csv", anchors=tmp_path / "a.csv", window_s=0.05)
    np.testing.assert_allclose(df[["x_m", "y_m"]], ref[["x_m", "y_m"]], atol=1e-9, rtol=0)


def test_dwm1001_from_an_mqtt_capture_takes_the_receive_time(tmp_path):
    rows = [ln.split(",", 1) for ln in DWM.read_text().splitlines() if ln[:1].isdigit()]
    cap = tmp_path / "dwm.jsonl"
    cap.write_bytes(b"".join(capture_line(float(t) + 0.5, "dwm/tag17/lec", 0, False,
                                          rest.encode())[0] for t, rest in rows))
    assert b'"encoding":"base64"' in cap.read_bytes().splitlines()[0]
    df, meta = read_dwm1001(cap, source_name="tag17")
    text, _ = read_dwm1001(DWM)
    np.testing.assert_array_equal(df["t_s"], text["t_s"] + 0.5)
    np.testing.assert_array_equal(df["t_rx_s"], df["t_s"])
    np.testing.assert_array_equal(df["x_m"], text["x_m"])
    assert meta.skipped == {"bad_record": 1, "no_position": 1}


def test_dwm1001_bad_logs(tmp_path):
    p = tmp_path / "no_time.txt"
    p.write_text("dwm> lec\nPOS,1.00,2.00,0.00,80\n")
    with pytest.raises(InputError, match=r"no_time.txt:2, .*carry no time"):
        read_dwm1001(p)
    p.write_text("dwm> les\n0CA8[0.00,0.00,2.25]=5.88\n")
    with pytest.raises(InputError, match="no DWM1001"):
        read_dwm1001(p)
    good = DWM.read_text().splitlines()
    moved = good[3].replace("AN1,0CA8,0.00,0.00", "AN1,0CA8,0.50,0.00")
    p.write_text("\n".join([good[2], moved]) + "\n")
    with pytest.raises(InputError, match=r"txt:2, .*anchor '0CA8'"):
        read_dwm1001(p, solve="multilateration")
    with pytest.raises(InputError, match="solve"):
        read_dwm1001(DWM, solve="kalman")


def test_dwm1001_is_vectorised_over_many_anchor_counts(tmp_path):
    """Lines with 3 to 8 anchors, parsed by index arithmetic, equal a per-line parse."""
    rng = np.random.default_rng(5)
    out, truth = [], []
    for k in range(400):
        n = int(rng.integers(3, 9))
        parts = ["DIST", str(n)]
        for j in range(n):
            parts += [f"AN{j}", f"{j:04X}", f"{j:.2f}", f"{2 * j:.2f}", "2.50",
                      f"{rng.uniform(1, 9):.2f}"]
        pos = np.round(rng.uniform(0, 10, 3), 2)
        parts += ["POS", *(f"{v:.2f}" for v in pos), str(int(rng.integers(0, 101)))]
        out.append(f"{100 + 0.1 * k:.1f}," + ",".join(parts))
        truth.append(pos)
    p = tmp_path / "many.txt"
    p.write_text("\n".join(out) + "\n")
    df, meta = read_dwm1001(p)
    assert meta.rows == 400 and meta.skipped == {}
    np.testing.assert_array_equal(df[["x_m", "y_m", "z_m"]].to_numpy(), np.array(truth))
    ranges, anchors = read_dwm1001_ranges(p)
    per_line = [ln.split(",") for ln in out]
    want = [float(f[2 + 1 + 6 * j + 5]) for f in per_line for j in range(int(f[2]))]
    np.testing.assert_array_equal(ranges["range_m"], want)
    assert len(anchors) == 8


# --------------------------------------------------------------------------- campaigns

@pytest.mark.parametrize("fmt", ["sewio", "quuppa", "dwm1001"])
def test_each_vendor_format_evaluates_in_a_campaign(tmp_path, fmt):
    """A tag walking y = 5 at 1 m/s, 5 cm off the reference in x: every format gives that
    error back through the campaign manifest."""
    t = 1700000000.0 + np.arange(200) * 0.1
    x, y = 2.0 + (t - t[0]) + 0.05, np.full(t.size, 5.0)
    if fmt == "sewio":
        src = tmp_path / "feed.jsonl"
        src.write_bytes(b"".join(orjson.dumps({"body": {"id": "7", "datastreams": [
            {"id": "posX", "current_value": f"{a:.4f}", "at": at},
            {"id": "posY", "current_value": f"{b:.4f}", "at": at}]}}) + b"\n"
            for a, b, at in zip(x, y, [datetime.fromtimestamp(v, UTC).strftime(
                "%Y-%m-%d %H:%M:%S.%f") for v in t], strict=True)))
    elif fmt == "quuppa":
        src = tmp_path / "qpe.jsonl"
        src.write_bytes(b"".join(orjson.dumps({
            "tagId": "7", "locationType": "position", "location": [float(a), float(b), 1.0],
            "locationTS": round(v * 1000), "locationCoordSysId": "cs"}) + b"\n"
            for a, b, v in zip(x, y, t, strict=True)))
    else:
        src = tmp_path / "tag.txt"
        src.write_text("".join(f"{v:.2f},POS,{a:.4f},{b:.4f},0.00,90\n"
                               for a, b, v in zip(x, y, t, strict=True)))
    ref_t = np.arange(t[0] - 1, t[-1] + 1, 0.01)
    pd.DataFrame({"t_s": ref_t, "x_m": 2.0 + (ref_t - t[0]), "y_m": 5.0}).to_csv(
        tmp_path / "ref.csv", index=False)
    (tmp_path / "campaign.toml").write_text(f'''
[sources.tag]
system = "uwb"
format = "{fmt}"
path = "{src.name}"

[[mobile]]
name = "walk"
source = "tag"
reference = "ref.csv"
''')
    res = rtls_eval.evaluate(tmp_path / "campaign.toml", models=False)
    c = res["walk"]
    assert c.n == 200
    assert c.stats.mean == pytest.approx(0.05, abs=2e-4)


def test_formats_are_registered_and_named_in_the_manifest_schema():
    schema = rtls_eval.campaign.manifest_schema()
    text = orjson.dumps(schema).decode()
    for fmt in ("sewio", "quuppa", "dwm1001"):
        df, _ = read_positions(fmt, str({"sewio": SEWIO, "quuppa": QUUPPA,
                                         "dwm1001": DWM}[fmt]))
        assert len(df) >= 4 and f'"{fmt}"' in text
