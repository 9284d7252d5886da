"""Pozyx and CV message readers and the capture containers (no broker needed)."""

from __future__ import annotations

import base64
import gzip
from pathlib import Path

import numpy as np
import orjson
import pandas as pd
import pytest

from conftest import SAMPLE, run_cli
from rtls_eval.exceptions import InputError
from rtls_eval.io import read_positions
from rtls_eval.io.captures import capture_line, detect_container, iter_messages
from rtls_eval.io.cv import read_cv_csv, read_cv_mqtt
from rtls_eval.io.pozyx import read_pozyx

#: The v1 update of the issue, verbatim.
V1 = ('{"version":"1","alive":true,"tagId":"27196","success":true,"timestamp":1589960921.2,'
      '"data":{"tagData":{},"anchorData":[],"coordinates":{"x":11680,"y":44505,"z":783},'
      '"orientation":{"yaw":3.437,"roll":-0.003,"pitch":-0.036},"metrics":{"latency":33.6,'
      '"rates":{"update":12.9,"success":12.9}}}}')


def update(tag: str, t: float, x: int, y: int, *, ok: bool = True, v2: bool = False) -> dict:
    u = orjson.loads(V1)
    u.update(tagId=tag, timestamp=t, success=ok)
    u["data"]["coordinates"] = {"x": x, "y": y, "z": 800}
    if v2:
        u["version"] = "2.0"
        u["data"]["tagData"] = {"blinkIndex": 7, "accelerometer": [[0, 0, 981]]}
        u["data"]["anchorData"] = [{"tagId": tag, "anchorId": "a1", "rss": -80.5}]
        u["data"]["metrics"]["rates"]["packetLoss"] = 0.02
    if not ok:
        del u["data"]["coordinates"]
    return u


def stream(n: int = 300, tags: tuple[str, ...] = ("1", "2", "3"), seed: int = 1
           ) -> list[tuple[float, str, bytes]]:
    """(t_rx, topic, payload) of a Pozyx stream: one update per message, some batched
    (cloud), 2 % failures."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = round(1_700_000_000 + 0.02 * k, 3)
        tag = tags[k % len(tags)]
        ok = rng.random() > 0.02
        ups = [update(tag, t, int(rng.integers(0, 40000)), int(rng.integers(0, 20000)),
                      ok=ok, v2=k % 2 == 0)]
        if k % 50 == 49:  # a cloud batch of two
            ups.append(update(tags[(k + 1) % len(tags)], t, 5, 6))
        out.append((round(t + 0.03, 6), f"tags/{tag}" if k % 3 else "tags", orjson.dumps(ups)))
    return out


def write_containers(d: Path, msgs: list[tuple[float, str, bytes]]) -> dict[str, Path]:
    files = {
        "jsonl": b"".join(capture_line(t, tp, 1, False, p)[0] for t, tp, p in msgs),
        "mosquitto-v": b"".join(tp.encode() + b" " + p + b"\n" for _, tp, p in msgs),
        "mosquitto-f": b"".join(f"{t:.9f} {tp} ".encode() + p + b"\n" for t, tp, p in msgs),
        "json": b"[\n" + b",\n".join(p for _, _, p in msgs) + b"\n]\n",
        "lines": b"".join(p + b"\n" for _, _, p in msgs),
    }
    out = {}
    for name, data in files.items():
        out[name] = d / f"{name}.txt"
        out[name].write_bytes(data)
    out["jsonl.gz"] = d / "cap.jsonl.gz"
    out["jsonl.gz"].write_bytes(gzip.compress(files["jsonl"]))
    return out


def test_v1_update_of_the_issue(tmp_path):
    p = tmp_path / "c.jsonl"
    p.write_bytes(capture_line(1589960921.25, "tags", 1, False, f"[{V1}]".encode())[0])
    df, meta = read_pozyx(p)
    row = df.iloc[0]
    assert (row["t_s"], row["id"], row["x_m"], row["y_m"], row["z_m"]) == (
        1589960921.2, "27196", 11.68, 44.505, 0.783)
    assert row["latency_ms"] == 33.6 and row["update_rate_hz"] == 12.9
    assert row["t_rx_s"] == 1589960921.25
    assert meta.rows == 1 and meta.skipped == {}


def test_containers_detected_and_read_alike(tmp_path):
    msgs = stream()
    files = write_containers(tmp_path, msgs)
    frames = {}
    for name, p in files.items():
        assert detect_container(p) == name.replace(".gz", "")
        df, meta = read_pozyx(p, topics=None if name in ("json", "lines") else ("tags",
                                                                                 "tags/+"))
        assert meta.lines_read - meta.rows == sum(meta.skipped.values())
        frames[name] = df
    ref = frames["jsonl"][["t_s", "id", "x_m", "y_m", "z_m"]].astype({"id": str})
    # Expected, independently: every successful update, sorted by time then tag.
    exp = [(u["timestamp"], u["tagId"], u["data"]["coordinates"]["x"] / 1000)
           for _, _, p in msgs for u in orjson.loads(p) if u["success"]]
    exp.sort(key=lambda r: (r[0], r[1]))
    got = list(zip(ref["t_s"], ref["id"], ref["x_m"], strict=True))
    assert len(got) == len(exp)
    got, exp = sorted(got), sorted(exp)
    assert [g[:2] for g in got] == [e[:2] for e in exp]
    np.testing.assert_allclose([g[2] for g in got], [e[2] for e in exp], rtol=1e-15)
    for name, df in frames.items():
        pd.testing.assert_frame_equal(df[["t_s", "id", "x_m", "y_m", "z_m"]].astype(
            {"id": str}), ref, obj=name)
    # receive times come from the containers that have them
    assert "t_rx_s" in frames["mosquitto-f"] and "t_rx_s" not in frames["mosquitto-v"]
    np.testing.assert_allclose(frames["mosquitto-f"]["t_rx_s"], frames["jsonl"]["t_rx_s"],
                               atol=1e-6)


def test_failed_updates_counted_per_tag(tmp_path):
    msgs = stream(600)
    p = write_containers(tmp_path, msgs)["jsonl"]
    df, meta = read_pozyx(p)
    ups = [u for _, _, pl in msgs for u in orjson.loads(pl)]
    for tag in ("1", "2", "3"):
        mine = [u for u in ups if u["tagId"] == tag]
        failed = sum(not u["success"] for u in mine)
        t = meta.details["tags"][tag]
        assert (t["updates"], t["failed"]) == (len(mine), failed)
        assert t["availability"] == pytest.approx(1 - failed / len(mine))
    assert meta.skipped["not_success"] == sum(not u["success"] for u in ups) > 0
    assert not df.empty and set(df["id"]) == {"1", "2", "3"}


def test_fast_path_falls_back_per_block_with_exact_lines(tmp_path):
    msgs = stream(400)
    good = [capture_line(t, tp, 1, False, pl)[0] for t, tp, pl in msgs]
    lines = list(good)
    # line 101: torn; 202: a number where the tag id string belongs (fast schema mismatch);
    # 303: wrong shape; blank line at 350
    lines[100] = good[100][:40] + b"\n"
    lines[201] = capture_line(1.0, "tags", 1, False,
                              orjson.dumps([update("9", 1.0, 1, 1) | {"tagId": 9}]))[0]
    lines[302] = capture_line(1.0, "tags", 1, False, b'"not an array"')[0]
    lines[349] = b"\n"
    p = tmp_path / "c.jsonl"
    p.write_bytes(b"".join(lines))
    ref, _ = read_pozyx(_write(tmp_path / "r.jsonl", good))
    for chunk in (1 << 12, 1 << 16, 32 << 20):  # many blocks, some fall back; one block
        df, meta = read_pozyx(p, chunk_bytes=chunk)
        probs = meta.details["problems"]
        assert probs["malformed_line"]["lines"] == [101]
        assert probs["wrong_shape_message"]["lines"] == [303]
        assert meta.skipped["wrong_shape"] == 1 and meta.skipped["malformed_line"] == 1
        # the numeric tag id is read (as "9") by the message-by-message path
        assert (df["id"] == "9").sum() == 1
        lost = {orjson.loads(msgs[k][2])[0]["timestamp"] for k in (100, 201, 302, 349)}
        keep = ~ref["t_s"].isin(lost)
        exp = ref[keep].reset_index(drop=True)
        got = df[df["id"] != "9"].reset_index(drop=True)
        np.testing.assert_array_equal(got["t_s"], exp["t_s"])
        np.testing.assert_array_equal(got["x_m"], exp["x_m"])


def _write(p: Path, lines: list[bytes]) -> Path:
    p.write_bytes(b"".join(lines))
    return p


def test_malformed_input_counted_never_fatal_and_strict(tmp_path):
    p = tmp_path / "dirty.txt"
    p.write_bytes(
        b"tags " + f"[{V1}]".encode() + b"\n"                    # 1 good
        b"tags \xff\xfe\x00binary\n"                              # 2 not UTF-8
        b"tags {not json\n"                                       # 3 not JSON
        b"tags {\"a\": 1}\n"                                      # 4 a dict without tagId
        b"tags 42\n"                                              # 5 wrong shape
        b"tags [{\"tagId\": \"5\", \"success\": true, \"timestamp\": 3.0}]\n"  # 6 no data
        b"tags [{\"tagId\": \"5\", \"success\": false, \"timestamp\": 4.0}]\n"  # 7 failed
        b"tags " + f"[{V1}]".encode() + b"\n"                    # 8 duplicate of 1
        b"justonetoken\n")                                        # 9 no payload
    df, meta = read_pozyx(p)
    assert len(df) == 1
    assert meta.skipped == {"payload_not_utf8": 1, "payload_not_json": 1, "malformed_line": 1,
                            "wrong_shape": 2, "missing_data": 1, "not_success": 1,
                            "duplicate": 1}
    probs = meta.details["problems"]
    assert probs["payload_not_utf8"]["lines"] == [2]
    assert probs["malformed_line"]["lines"] == [9]
    assert probs["missing_data"]["lines"] == [6]
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())
    with pytest.raises(InputError, match=r"dirty.txt:2.*not UTF-8"):
        read_pozyx(p, strict=True)


def test_recorder_base64_payloads_round_trip(tmp_path):
    line, is_json = capture_line(5.0, "tags", 1, False, b"\x00\xffraw")
    assert not is_json and orjson.loads(line)["encoding"] == "base64"
    p = tmp_path / "c.jsonl"
    pretty = orjson.dumps([update("1", 1.0, 1000, 2000)], option=orjson.OPT_INDENT_2)
    p.write_bytes(line + capture_line(6.0, "tags", 1, False, pretty)[0])
    msgs = list(iter_messages(p))
    assert len(msgs) == 1 and msgs[0].payload[0]["tagId"] == "1"  # pretty JSON on one line
    assert base64.b64decode(orjson.loads(line)["payload"]) == b"\x00\xffraw"
    df, meta = read_pozyx(p)
    assert len(df) == 1 and meta.skipped == {"payload_not_utf8": 1}


def test_tag_and_topic_filters(tmp_path):
    msgs = stream(90)
    p = write_containers(tmp_path, msgs)["jsonl"]
    df, meta = read_pozyx(p, tags=["2"])
    assert set(df["id"]) == {"2"}
    n_other = sum(u["tagId"] != "2" for _, _, pl in msgs for u in orjson.loads(pl))
    assert meta.skipped["other_tag"] == n_other
    df, meta = read_pozyx(p, topics=["tags"])  # only the un-suffixed topic
    assert meta.skipped["other_topic"] == sum(tp != "tags" for _, tp, _ in msgs)


def cv_stream() -> list[tuple[float, str, bytes]]:
    out = []
    for k in range(60):
        t = round(1_700_000_000 + 0.04 * k, 3)
        for cam, dx in (("cam1", 0.0), ("cam2", 0.1)):
            dets = [{"id": "17", "x": 5.0 + 0.01 * k + dx, "y": 3.0, "confidence": 0.9}]
            if k % 10 == 0:
                dets = []  # nobody seen
            if k % 7 == 0 and cam == "cam2":
                dets.append({"id": 23, "x": 1.0, "y": 2.0})  # numeric id, no confidence
            payload = {"timestamp": t, "camera": cam, "detections": dets}
            if cam == "cam2" and k % 5 == 0:
                del payload["camera"]  # the topic names the camera
            out.append((t + 0.06, f"cv/{cam}/detections", orjson.dumps(payload)))
    return out


def test_cv_reader_and_its_csv_twin(tmp_path):
    msgs = cv_stream()
    p = write_containers(tmp_path, msgs)["jsonl"]
    df, meta = read_cv_mqtt(p)
    exp = []
    for _, tp, pl in msgs:
        d = orjson.loads(pl)
        for det in d["detections"]:
            exp.append((d["timestamp"], tp.split("/")[1], str(det["id"]), det["x"]))
    got = list(zip(df["t_s"], df["camera"].astype(str), df["id"].astype(str), df["x_m"],
                   strict=True))
    assert sorted(got) == sorted(exp)
    assert meta.details["frames"] == {"cam1": 60, "cam2": 60}
    assert meta.details["empty_frames"] == sum(not orjson.loads(pl)["detections"]
                                               for _, _, pl in msgs) == 11
    assert df["quality"].isna().sum() == sum(1 for e in exp if e[2] == "23")
    one, m1 = read_cv_mqtt(p, cameras=["cam1"])
    assert set(one["camera"]) == {"cam1"} and m1.skipped["other_camera"] == (df["camera"]
                                                                             == "cam2").sum()
    csv = tmp_path / "cv.csv"
    pd.DataFrame({"t_s": df["t_s"], "camera": df["camera"], "id": df["id"], "x_m": df["x_m"],
                  "y_m": df["y_m"], "confidence": df["quality"]}).to_csv(csv, index=False)
    twin, _ = read_cv_csv(csv)
    np.testing.assert_array_equal(twin["x_m"], df["x_m"])
    assert list(twin["camera"].astype(str)) == list(df["camera"].astype(str))
    np.testing.assert_array_equal(twin["quality"], df["quality"])


def test_convert_cli_round_trips_through_parquet_and_csv(tmp_path):
    cap = SAMPLE / "uwb_static_human.jsonl.gz"
    ref, meta = read_pozyx(cap)
    for suffix in (".parquet", ".csv"):
        out = tmp_path / f"pos{suffix}"
        assert run_cli(["convert", str(cap), "-o", str(out)]) == 0
        df, _ = read_positions("parquet" if suffix == ".parquet" else "csv", str(out))
        np.testing.assert_array_equal(df["t_s"], ref["t_s"])
        np.testing.assert_array_equal(df["x_m"], ref["x_m"])
        assert list(df["id"].astype(str)) == list(ref["id"].astype(str))
    assert meta.skipped["not_success"] > 0


def test_manifest_sources_with_filters(tmp_path):
    text = (SAMPLE / "campaign.toml").read_text()
    man = tmp_path / "campaign.toml"
    for f in SAMPLE.iterdir():
        if f.name != "campaign.toml":
            (tmp_path / f.name).write_bytes(f.read_bytes())
    man.write_text(text.replace('tags = ["27197"]', 'tags = ["nope"]', 1))
    from rtls_eval.campaign import load_campaign
    from rtls_eval.engine import read_source

    camp = load_campaign(man)
    df, meta = read_source(camp, "uwb_tripod")
    assert df.empty and meta.skipped["other_tag"] > 0
    man.write_text(text.replace('format = "cv-mqtt"\npath = "cv_mobile.jsonl.gz"',
                                'format = "cv-mqtt"\npath = "cv_mobile.jsonl.gz"\n'
                                'cameras = ["cam3"]'))
    df, meta = read_source(load_campaign(man), "cv_walk")
    assert set(df["camera"]) == {"cam3"} and meta.skipped.get("other_camera", 0) > 0
    man.write_text(text.replace('tags = ["27197"]', 'tags = [{ a = 1 }]', 1))
    with pytest.raises(InputError, match=r"sources.uwb_tripod.tags"):
        load_campaign(man)
    man.write_text(text.replace('path = "uwb_static_tripod.jsonl.gz"',
                                'path = "uwb_static_tripod.jsonl.gz"\ncolumns = { t_s = "t" }'))
    with pytest.raises(InputError, match="fixed message schema"):
        read_source(load_campaign(man), "uwb_tripod")


@pytest.mark.parametrize("where", ["first", "middle", "blanks"])
@pytest.mark.parametrize("fmt", ["pozyx-mqtt", "cv-mqtt"])
def test_a_bare_null_line_is_a_malformed_message_not_a_crash(tmp_path, where, fmt):
    """pyarrow's JSON reader kills the process on a line that is a bare ``null`` at the
    start of what it parses (apache/arrow#47409): such blocks are read message by message,
    the null counted with its line. In a subprocess, so that a crash fails this test
    alone."""
    import subprocess
    import sys

    good = [capture_line(t, tp, 1, False, pl)[0] for t, tp, pl in stream(60)]
    null = {"first": b"null\n", "middle": b"null\n", "blanks": b" \tnull\n"}[where]
    at = 0 if where == "first" else 30
    p = _write(tmp_path / "c.jsonl", [*good[:at], null, *good[at:]])
    code = ("import sys\nfrom rtls_eval.io import read_positions\n"
            f"df, meta = read_positions({fmt!r}, sys.argv[1], system='uwb')\n"
            "print(len(df), meta.details['problems']['malformed_line']['lines'] "
            "if 'malformed_line' in meta.details.get('problems', {}) else meta.skipped)")
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    if fmt == "pozyx-mqtt" and where != "first":  # a first line decides the container
        ref, _ = read_pozyx(_write(tmp_path / "r.jsonl", good))
        assert r.stdout.split()[0] == str(len(ref))  # every real update read
        assert r.stdout.strip().endswith(f"[{at + 1}]")  # the null, by its line


@pytest.mark.parametrize("block, found", [
    (b"null\n{}", True), (b"  null\n", True), (b"{}\nnull\n", True), (b"{}\n \t\rnull", True),
    (b'{"x":1}\r\nnull\r\n', True), (b"\xff\xfe{}\nnull", True),  # not UTF-8 around it
    (b'{"a":null}\n{}', False), (b"{}\n{}\n", False), (b"", False), (b"{}\n\n  nul", False),
    (b"\xff\n\xfe", False)])
def test_a_bare_null_line_is_found_in_a_block(block, found):
    """The check before pyarrow parses a block (a bare null line crashes it): Arrow's RE2
    over the block in place, as Python's re would find it."""
    import re

    from rtls_eval.io.mqtt_records import has_null_line

    assert has_null_line(memoryview(bytearray(block))) is found
    assert found == bool(re.match(rb"[ \t\r]*null", block) or re.search(rb"\n[ \t\r]*null",
                                                                          block))
