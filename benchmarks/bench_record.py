"""Sustained record rate of ``rtls-eval record`` on loopback, against ``mosquitto_sub``.

A local mosquitto broker (its own config, a free port) is fed by the stock
``mosquitto_pub -l`` (QoS 1, at most 60,000 messages per process: see
``tests/broker.py``) at increasing rates of one-update Pozyx messages for
``--seconds`` each. For every rate, ``rtls-eval record`` and then, as the reference,
``mosquitto_sub -F '%U %t %p'`` (C, same QoS) subscribe; a rate is *sustained* when the
subscriber has every message within 1 s of the end of the feed. Needs the mosquitto and
mosquitto-clients packages. Bounded: at most len(rates) x 2 x (seconds + 6) s.

    .venv/bin/python benchmarks/bench_record.py [--seconds 10] [--rates 10000 20000 ...]
"""

from __future__ import annotations

import argparse
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# the tests' feeder: the stock mosquitto_pub in processes short enough for its 16-bit
# packet identifiers (one process given more can exit early with messages unsent)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from broker import feed_stock_publisher, pozyx_feed_lines


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_broker(folder: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    conf = folder / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n"
                    "max_queued_messages 0\nmax_inflight_messages 100\n")
    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    proc = subprocess.Popen([binary, "-c", str(conf)], stderr=subprocess.DEVNULL)
    for _ in range(100):
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc, port
        except OSError:
            time.sleep(0.05)
    raise RuntimeError("mosquitto did not start")


def lines_in(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.is_file() else 0


def feed(port: int, rate: int, seconds: float, k0: int) -> float:
    """Publish ``rate * seconds`` messages at ``rate``; return the feed's wall time (until
    the broker acknowledged the last message)."""
    lines = pozyx_feed_lines(int(rate * seconds), k0)
    return feed_stock_publisher(port, lines, rate)


def run_one(port: int, rate: int, seconds: float, out: Path, which: str, k0: int
            ) -> tuple[int, float, float]:
    """(messages within 1 s of the feed's end, feed time, catch-up lag [s])."""
    if which == "record":
        cmd = [sys.executable, "-m", "rtls_eval", "record", "--broker", f"127.0.0.1:{port}",
               "-t", "tags", "-t", "ready", "-o", str(out), "--quiet", "--clean-session",
               "--client-id", f"bench-{rate}"]
        sub = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    else:
        fh = out.open("wb")
        sub = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-q", "1",
                                "-t", "tags", "-t", "ready", "-F", "%U %t %p"], stdout=fh)
    # subscribed when a ping arrives
    for _ in range(200):
        subprocess.run(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(port), "-t", "ready",
                        "-m", "{}", "-q", "1"], check=True)
        time.sleep(0.05)
        if lines_in(out):
            break
    base = lines_in(out)
    n = int(rate * seconds)
    feed_s = feed(port, rate, seconds, k0)
    t_end = time.monotonic()
    time.sleep(1.0)
    in_time = lines_in(out) - base
    lag = 0.0
    while lines_in(out) - base < n and time.monotonic() - t_end < 5.0:
        time.sleep(0.05)
    if lines_in(out) - base >= n:
        lag = max(0.0, time.monotonic() - t_end) if in_time < n else 0.0
    else:
        lag = float("inf")
    sub.send_signal(signal.SIGINT if which == "record" else signal.SIGTERM)
    sub.wait(20)
    return in_time, feed_s, lag


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", type=int, nargs="+", default=[10_000, 20_000, 30_000, 40_000])
    args = ap.parse_args()
    if not (shutil.which("mosquitto_pub") and (shutil.which("mosquitto")
                                               or Path("/usr/sbin/mosquitto").is_file())):
        sys.exit("needs mosquitto and mosquitto-clients (apt-get install -y mosquitto "
                 "mosquitto-clients)")
    with tempfile.TemporaryDirectory() as d:
        broker, port = start_broker(Path(d))
        best = {"record": 0, "mosquitto_sub": 0}
        print(f"{'rate msg/s':>10} {'subscriber':>14} {'in time':>10} {'of':>10} "
              f"{'feed s':>7} {'lag s':>6}")
        try:
            k0 = 0
            for rate in args.rates:
                for which in ("record", "mosquitto_sub"):
                    out = Path(d) / f"{which}-{rate}.txt"
                    got, feed_s, lag = run_one(port, rate, args.seconds, out, which, k0)
                    k0 += int(rate * args.seconds)
                    n = int(rate * args.seconds)
                    print(f"{rate:>10,} {which:>14} {got:>10,} {n:>10,} {feed_s:>7.1f} "
                          f"{lag:>6.1f}", flush=True)
                    if got >= n:
                        best[which] = max(best[which], rate)
                    out.unlink()
        finally:
            broker.terminate()
            broker.wait(10)
    print(f"highest sustained rate: rtls-eval record {best['record']:,} msg/s, "
          f"mosquitto_sub {best['mosquitto_sub']:,} msg/s "
          f"(ratio {best['record'] / max(best['mosquitto_sub'], 1):.2f}; the C client's figure "
          f"is a lower bound when it kept up with the highest rate tried)")


if __name__ == "__main__":
    main()
