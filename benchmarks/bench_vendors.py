"""Vendor readers on 10^6 messages each: Sewio, Quuppa (MQTT ``jsonl`` captures) and DWM1001
(a ``lec`` text log with time prefixes), against a per-line parse of the same file.

Prints messages/s of each reader (target >= 500,000 messages/s) and its ratio to the
per-line reference measured in the same run: ``json.loads`` of every line for the JSON
feeds, ``str.split(",")`` of every line for the DWM1001 log (the least a hand-written
converter does; neither builds a table). The websocket form of the JSON feeds (one bare
message per line: no envelope, read message by message) is timed too.

    .venv/bin/python benchmarks/bench_vendors.py [--messages 1000000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import orjson

from rtls_eval.io.captures import capture_line

sys.path.insert(0, str(Path(__file__).parent))
from _timing import best_of

T0 = 1_700_000_000.0


def sewio_payloads(n: int, rng: np.random.Generator) -> list[bytes]:
    """Sewio websocket position messages of 20 tags (posX, posY, posZ, clr)."""
    x, y = rng.uniform(0, 50, n), rng.uniform(0, 30, n)
    base = datetime.fromtimestamp(T0, UTC)
    out = []
    for k in range(n):
        at = (base.replace(microsecond=0).timestamp() + k * 1e-3)
        s = datetime.fromtimestamp(at, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
        out.append(orjson.dumps({"resource": f"/feeds/{k % 20}", "body": {
            "id": str(k % 20), "datastreams": [
                {"id": "posX", "current_value": f" {x[k]:.2f}", "at": s},
                {"id": "posY", "current_value": f" {y[k]:.2f}", "at": s},
                {"id": "posZ", "current_value": "1.10", "at": s},
                {"id": "clr", "current_value": " 0.10", "at": s}]}}))
    return out


def quuppa_payloads(n: int, rng: np.random.Generator) -> list[bytes]:
    """Quuppa DefaultLocation objects of 20 tags, as an output target pushes them."""
    x, y = rng.uniform(0, 50, n), rng.uniform(0, 30, n)
    return [orjson.dumps({
        "tagId": f"a4da22e0{k % 20:04x}", "tagName": f"tag{k % 20}", "color": "#FF0000",
        "locationType": "position", "locationMovementStatus": "moving",
        "locationRadius": 0.3, "location": [round(float(x[k]), 2), round(float(y[k]), 2),
                                            1.2],
        "locationTS": int(T0 * 1000) + k, "locationCoordSysId": "cs-hall-a",
        "locationCoordSysName": "Hall A", "locationZoneIds": [], "locationZoneNames": []})
        for k in range(n)]


def dwm_lines(n: int, rng: np.random.Generator) -> list[bytes]:
    """``lec`` lines with 4 anchors and POS, each prefixed with its time."""
    anchors = "AN0,1151,5.00,8.00,2.25,{:.2f},AN1,0CA8,0.00,0.00,2.25,{:.2f}," \
              "AN2,111C,5.00,0.00,2.25,{:.2f},AN3,1150,0.00,8.00,2.25,{:.2f}"
    d = rng.uniform(1, 9, (n, 4))
    p = rng.uniform(0, 8, (n, 2))
    return [(f"{T0 + k * 0.01:.2f},DIST,4," + anchors.format(*d[k])
             + f",POS,{p[k, 0]:.2f},{p[k, 1]:.2f},0.05,{k % 100}").encode()
            for k in range(n)]


def write(path: Path, lines: list[bytes], topic: str | None) -> Path:
    with path.open("wb") as fh:
        for k, raw in enumerate(lines):
            if topic is None:
                fh.write(raw + b"\n")
            else:
                fh.write(capture_line(T0 + k * 1e-3, topic, 0, False, raw)[0])
    return path


def per_line(path: Path, parse: Callable[[bytes], object]) -> Callable[[], None]:
    def run() -> None:
        with path.open("rb") as fh:
            for line in fh:
                parse(line)
    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from rtls_eval.io.dwm1001 import read_dwm1001
    from rtls_eval.io.quuppa import read_quuppa
    from rtls_eval.io.sewio import read_sewio

    n = args.messages
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        cases = []
        sew = sewio_payloads(n, rng)
        cases.append(("sewio (MQTT jsonl)", write(d / "sewio.jsonl", sew, "rtls/sewio"),
                      read_sewio, json.loads))
        cases.append(("sewio (websocket lines)", write(d / "sewio_ws.jsonl", sew, None),
                      read_sewio, json.loads))
        del sew
        qpe = quuppa_payloads(n, rng)
        cases.append(("quuppa (MQTT jsonl)", write(d / "quuppa.jsonl", qpe, "quuppa/loc"),
                      read_quuppa, json.loads))
        cases.append(("quuppa (websocket lines)", write(d / "quuppa_ws.jsonl", qpe, None),
                      read_quuppa, json.loads))
        del qpe
        cases.append(("dwm1001 (lec text log)", write(d / "dwm.txt", dwm_lines(n, rng), None),
                      read_dwm1001, lambda b: b.decode().split(",")))
        print(f"{n:,} messages per file; best of {args.repeat}")
        print(f"{'reader':26s} {'MB':>6s} {'reader':>8s} {'msg/s':>11s} {'per-line':>9s} "
              f"{'ratio':>6s}")
        for name, path, reader, ref in cases:
            df, meta = reader(path)
            assert len(df) == n and not meta.skipped, (name, meta.skipped)
            reps = 1 if "websocket" in name else args.repeat
            t_read = best_of(lambda r=reader, p=path: r(p), reps)
            t_ref = best_of(per_line(path, ref), 1)
            print(f"{name:26s} {path.stat().st_size / 1e6:6.0f} {t_read:7.2f}s "
                  f"{n / t_read:11,.0f} {t_ref:8.2f}s {t_ref / t_read:5.1f}x")
    print("target: >= 500,000 messages/s; ratio = per-line reference time / reader time")


if __name__ == "__main__":
    main()
