"""Latency of the live floor view (``rtls-eval monitor --serve``) under load, on loopback.

The load of ``bench_monitor.py`` (200 UWB tags at 50 Hz, 10,000 Pozyx messages/s, and 3
cameras at 25 fps seeing 20 people, 5 without a tag), with the monitor serving its floor
view to a headless Chromium (selenium). Every payload carries its publish time as
``timestamp``; at each update the page records its own clock minus the time stamp of the
oldest message the update is the first to show: the time from a published message to the
page showing it. Chromium runs with its background throttling off: headless, it treats
its window as hidden and delays a hidden page's updates, where a floor display or a
user's open tab is in front. Printed: p50 / p99 / max of that latency, the page's updates
per second, the monitor's CPU, and the same of a reference run with 15 tags (same
process). Target:
p99 <= 250 ms under load. Needs mosquitto, mosquitto-clients, chromium, chromium-driver
and selenium; bounded by --seconds (default 30) + 30 s.

    .venv/bin/python benchmarks/bench_floor_view.py [--seconds 30] [--results results.json]
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_monitor import arguments, broker_and_margins, run  # the benchmark next to this one


class View:
    """The floor view open in headless Chromium (selenium)."""

    def __init__(self, url: str) -> None:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        opts = webdriver.ChromeOptions()
        for a in ("--headless=new", "--no-sandbox", "--disable-gpu",
                  "--disable-dev-shm-usage", "--disable-renderer-backgrounding",
                  "--disable-background-timer-throttling",
                  "--disable-backgrounding-occluded-windows"):
            opts.add_argument(a)
        opts.binary_location = shutil.which("chromium") or "chromium"
        self.page = webdriver.Chrome(
            service=Service(shutil.which("chromedriver") or "chromedriver"), options=opts)
        self.page.set_window_size(1400, 900)
        self.page.get(url)
        t_open = time.monotonic()
        while not self.page.execute_script("return window.rtlsFloor && "
                                           "window.rtlsFloor.updates"):
            time.sleep(0.1)
            if time.monotonic() - t_open > 20:
                raise RuntimeError("the floor view never updated")

    def _js(self, script: str) -> Any:
        return self.page.execute_script(script)

    def mark(self) -> None:
        """Start measuring (after the warm-up)."""
        self.start = self._js("return [window.rtlsFloor.ages.uwb.length, "
                              "window.rtlsFloor.ages.cv.length, window.rtlsFloor.updates]")
        self.t0 = time.monotonic()

    def read(self) -> dict[str, float]:
        """The page's latencies since :meth:`mark` [ms], its update rate; closes it."""
        got = self._js("return window.rtlsFloor.ages")
        uwb = np.array(got["uwb"][self.start[0]:], float)
        cv = np.array(got["cv"][self.start[1]:], float)
        updates = self._js("return window.rtlsFloor.updates") - self.start[2]
        hazards = self._js("return document.querySelectorAll('[data-hazard]').length")
        span = time.monotonic() - self.t0
        self.page.quit()
        return {"view_p50_ms": float(np.median(cv) * 1e3),
                "view_p99_ms": float(np.quantile(cv, 0.99) * 1e3),
                "view_max_ms": float(cv.max() * 1e3), "view_n": float(cv.size),
                "uwb_p50_ms": float(np.median(uwb) * 1e3),
                "uwb_p99_ms": float(np.quantile(uwb, 0.99) * 1e3),
                "view_updates_s": updates / span, "view_hazards": float(hazards)}


def main() -> None:
    args = arguments()
    with broker_and_margins(args.results) as (port, results):
        ref, load = (run(port, results, min(10.0, args.seconds), 15, view=View),
                     run(port, results, args.seconds, 200, view=View))
    for name, r in (("reference: 15 tags + 3 cameras", ref),
                    ("load: 200 tags at 50 Hz + 3 cameras", load)):
        print(f"{name:38s} CV frame -> page p50 {r['view_p50_ms']:6.1f} ms  p99 "
              f"{r['view_p99_ms']:6.1f} ms  max {r['view_max_ms']:6.1f} ms "
              f"({r['view_n']:.0f} updates, {r['view_updates_s']:4.1f}/s); UWB -> page p50 "
              f"{r['uwb_p50_ms']:6.1f} ms  p99 {r['uwb_p99_ms']:6.1f} ms; hazards shown "
              f"{r['view_hazards']:.0f}; monitor CPU {r['cpu']:5.1%} of a core; alerts p99 "
              f"{r['p99_ms']:.1f} ms")
    print(f"load / reference: p99 {load['view_p99_ms'] / ref['view_p99_ms']:.2f}x; target "
          f"p99 <= 250 ms: {'met' if load['view_p99_ms'] <= 250 else 'MISSED'}")


if __name__ == "__main__":
    main()
