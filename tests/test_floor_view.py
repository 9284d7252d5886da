"""The live floor view (``rtls-eval monitor --serve``) in headless Chromium, against a real
mosquitto fed by ``rtls-eval replay``: an untagged person walks into view (a hazard element
appears, naming them) and leaves (it disappears); what the server answers and refuses."""

from __future__ import annotations

import http.client
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import orjson
import pytest

from conftest import SAMPLE
from test_monitor_broker import scene_capture, stop

SECRET = "floor-view-secret-42"


def _start(broker, results: Path, *extra: str) -> tuple[subprocess.Popen[bytes], str]:
    """The monitor with its floor view on a free loopback port, and the view's address."""
    env = {**os.environ, "RTLS_EVAL_MQTT_PASSWORD": SECRET}
    mon = subprocess.Popen(
        [sys.executable, "-m", "rtls_eval", "monitor", "--broker", broker.address,
         "--margins", str(results), "--alerts-topic", "floor/alerts", "--quiet",
         "--duration", "90", "--serve", "127.0.0.1:0", "--username", "viewer", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln.decode()) for ln in mon.stdout],
                     daemon=True).start()
    t_end = time.monotonic() + 20
    while time.monotonic() < t_end:
        try:
            ln = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        m = re.search(r"live floor view on (http://127\.0\.0\.1:\d+/)", ln)
        if m:
            return mon, m.group(1)
    mon.kill()
    raise AssertionError("the monitor did not say where its floor view is")


def _browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if chromium is None or driver is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium / chromium-driver are not installed (.ci/run installs them)")
        pytest.skip("chromium and chromium-driver are not installed")
    opts = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--no-first-run", "--disable-background-networking",
              # a page in front, as on a floor display: headless Chromium otherwise
              # treats its window as hidden and throttles it
              "--disable-renderer-backgrounding", "--disable-background-timer-throttling",
              "--disable-backgrounding-occluded-windows"):
        opts.add_argument(a)
    opts.binary_location = chromium
    return webdriver.Chrome(service=Service(driver), options=opts)


def _hazards(page) -> dict[str, str]:
    """The page's hazard elements (read in one script: the page redraws as it likes)."""
    return dict(page.execute_script(
        "return Array.from(document.querySelectorAll('[data-hazard]'))"
        ".map(e => [e.getAttribute('data-hazard'), e.textContent]);"))


def _text(page, selector: str) -> str:
    return str(page.execute_script(
        "const e = document.querySelector(arguments[0]); return e ? e.textContent : '';",
        selector))


def _ink(page) -> float:
    """The fraction of the floor canvas that is drawn on (not transparent)."""
    return float(page.execute_script(
        "const c = document.getElementById('floor');"
        "const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        "let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;"
        "return n / (d.length / 4);"))


def _wait(predicate, timeout: float, what: str) -> float:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if predicate():
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError(f"{what} within {timeout} s")


def test_hazard_appears_on_the_floor_view_and_goes_when_the_person_leaves(
        broker, results, tmp_path):
    leave = 4.0  # the untagged person walks in at 2 s and leaves at 4 s
    cap, first = scene_capture(tmp_path / "scene.jsonl", untagged=True, seconds=7.0,
                               leave_s=leave)
    mon, url = _start(broker, results, "--campaign", str(SAMPLE / "campaign.toml"))
    page = _browser()
    try:
        page.get(url)
        name = orjson.loads(results.read_bytes())["campaign"]
        assert name in page.title and page.title.startswith("rtls-eval live floor")
        _wait(lambda: _text(page, "#conn").startswith("connected to"), 15,
              "the page shows the monitor connected")
        assert SECRET not in page.page_source
        # the site of the campaign is drawn: its GT points and camera regions
        assert re.search(r"Site: 11 GT points, [1-9]\d* camera regions, a GT route",
                         _text(page, "#site-summary"))
        assert _ink(page) > 0.01
        assert _hazards(page) == {}
        rep = subprocess.Popen([sys.executable, "-m", "rtls_eval", "replay", str(cap),
                                "--broker", broker.address, "--speed", "1",
                                "--log-level", "info"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # the capture's clock starts when the replay says it is connected and replaying
        assert rep.stderr is not None
        for line in rep.stderr:
            if b"replaying" in line:
                break
        t0 = time.monotonic()
        t_seen = _wait(lambda: "cam2/23" in _hazards(page), 10,
                       "the untagged person's hazard element appears")
        hz = _hazards(page)
        assert list(hz) == ["cam2/23"] and "cam2/23" in hz["cam2/23"]  # named in its text
        assert "no UWB tag within" in hz["cam2/23"]
        # ... shortly after the person's first frame was published (3 confirming frames)
        assert t_seen - t0 < first + 1.5
        # the tagged worker is drawn but never a hazard; the rates are shown
        assert "cam1/17" not in hz
        assert _ink(page) > 0.05  # the hazard margin, to scale, is a large red disc
        assert re.search(r"UWB \d+ msg/s, CV \d+ msg/s", _text(page, "#rates"))
        assert "hazard: cam2/23" in _text(page, "#alerts")
        # the person leaves; the hazard is cleared 1 s (lost_s) of data later
        t_gone = _wait(lambda: not _hazards(page), 10, "the hazard element disappears")
        assert leave - first < t_gone - t_seen < leave - first + 3.0
        assert "cleared: cam2/23" in _text(page, "#alerts")
        assert _text(page, "#hazards li.none") == "no hazard"
        rest = rep.stderr.read()
        rep.wait(30)
        assert rep.returncode == 0, rest
        state = orjson.loads(page.execute_script(
            "return JSON.stringify(window.rtlsFloor)"))
        assert state["updates"] > 20 and len(state["ages"]["cv"]) > 20
        assert len(state["ages"]["uwb"]) > 20
    finally:
        page.quit()
        log = stop(mon)
    assert SECRET not in log


def test_the_view_serves_only_its_page_and_data(broker, results):
    mon, url = _start(broker, results)
    try:
        port = int(url.rsplit(":", 1)[1].strip("/"))

        def get(path: str, host: str = f"127.0.0.1:{port}") -> tuple[int, dict, bytes]:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            c.putrequest("GET", path, skip_host=True)
            c.putheader("Host", host)
            c.endheaders()
            r = c.getresponse()
            body = r.read() if path != "/events" else r.read(200)
            c.close()
            return r.status, dict(r.getheaders()), body

        code, head, body = get("/")
        assert code == 200 and b"data-hazard" in body and SECRET.encode() not in body
        csp = head["Content-Security-Policy"]
        assert "default-src 'none'" in csp and "connect-src 'self'" in csp
        assert b"http://" not in body.replace(b"http://www.w3.org/2000/svg", b"")  # no CDN
        nonce = re.search(r"script-src 'nonce-([^']+)'", csp).group(1)
        assert body.count(f'nonce="{nonce}"'.encode()) == 2  # the script and the style
        for path in ("/etc/passwd", "/../../../etc/passwd", "/state/../../etc/passwd",
                     "/site.json", "//etc/passwd"):
            assert get(path)[0] == 404, path
        # a page elsewhere that renames itself to this address (DNS rebinding) is refused
        assert get("/", host=f"attacker.example:{port}")[0] == 421
        code, _, body = get("/state")
        assert code == 200 and SECRET.encode() not in body
        code, head, body = get("/events")
        assert code == 200 and head["Content-Type"] == "text/event-stream"
        assert body.startswith(b"retry: 1000\n\ndata: ")
    finally:
        log = stop(mon)
    assert SECRET not in log
