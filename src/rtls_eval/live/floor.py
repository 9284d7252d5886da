"""The live floor view of the safety monitor: one page that draws the site, the UWB tags
with their Table 6 margin circles, the CV persons, each current hazard, the alerts and the
message rates, updated as messages arrive (``rtls-eval monitor --serve HOST:PORT``).

The floor is drawn on a canvas (a few hundred circles ten to twenty times a second cost a
browser far less than as SVG elements); the hazards and alerts are HTML lists. The server
is the standard library's threading HTTP server and the page's updates are
server-sent events (``EventSource``): no dependency beyond the monitor's own, nothing
loaded from the internet (the page's script and style are inline, under a Content Security
Policy that allows nothing else). It serves exactly three things: the page (``/``), its
event stream (``/events``) and the current state as JSON (``/state``); no request names a
file. It binds to loopback unless told otherwise, and on loopback it answers only requests
addressed to a loopback name (a page elsewhere cannot reach it by DNS rebinding). The
broker's password is never part of what it serves.

Contract of the page (what tests and integrations may rely on): the title names the
campaign; each current hazard is an element with the attribute ``data-hazard`` (the person:
``camera/track``) whose text names that person; the element is gone when the hazard is.
"""

from __future__ import annotations

import html
import http.server
import ipaddress
import math
import queue
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

import orjson

from rtls_eval.campaign import Campaign
from rtls_eval.live.monitor import Monitor
from rtls_eval.live.mqtt import logger
from rtls_eval.safety import HAZARD, NOMINAL, radius, scenario_of

#: Fastest update of the page [s]: a snapshot at most this often while messages arrive
#: (10 per second: smooth for people walking at 1-2 m/s, and cheap for the browser).
PUSH_INTERVAL_S = 0.1
#: A snapshot at least this often when nothing arrives, so the page can show the data's age.
IDLE_PUSH_S = 1.0
#: Alerts the page lists (newest first).
ALERTS_SHOWN = 30
#: Host names that address this machine's loopback interface.
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "[::1]"})


def site_layout(campaign: Campaign | None) -> dict[str, Any]:
    """What the page draws under the people: GT points, camera regions, the first GT
    route and the anchors of range or TDoA sources (all in site metres); empty lists
    without a campaign (the page then fits its view to the positions it sees)."""
    out: dict[str, Any] = {"points": [], "regions": [], "route": [], "anchors": []}
    if campaign is None:
        return out
    from rtls_eval.engine.plan import campaign_anchors, campaign_points, route_of

    pts = campaign_points(campaign)
    out["points"] = [[str(p), float(x), float(y)] for p, x, y in
                     zip(pts["point"], pts["x_m"], pts["y_m"], strict=True)]
    out["regions"] = [r.to_dict() for r in (campaign.cameras.regions if campaign.cameras
                                             else ())]
    route = next((mo for mo in campaign.mobile if mo.route is not None), None)
    if route is not None:
        out["route"] = route_of(route, pts).xy_m.tolist()
    a = campaign_anchors(campaign)
    if a is not None:
        out["anchors"] = [[str(n), float(x), float(y)] for n, x, y in
                          zip(a["anchor"], a["x_m"], a["y_m"], strict=True)]
    return out


def parse_serve(value: str) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` (loopback) as (host, port); port 0 picks a free
    one.

    Raises
    ------
    ValueError
        Not an address of that form.
    """
    host, sep, port = value.rpartition(":")
    if not sep:
        host, port = "", value
    host = host.strip("[]") or "127.0.0.1"
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{value!r}: the port must be a number (HOST:PORT)") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{value!r}: the port must be 0..65535")
    return host, p


def is_loopback(host: str) -> bool:
    """Whether ``host`` names the loopback interface only."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class FloorView:
    """Serve the live floor view of a running :class:`~rtls_eval.live.monitor.Monitor`.

    Parameters
    ----------
    monitor
        The monitor whose engine the page shows (read under its lock).
    title
        The campaign's name (the page's title).
    site
        :func:`site_layout` of the campaign.
    host, port
        Where to listen (port 0: a free one; :attr:`url` says which).
    broker
        The broker as shown to the reader (``BrokerConfig.describe()``: no password).
    """

    def __init__(self, monitor: Monitor, *, title: str, site: Mapping[str, Any],
                 host: str = "127.0.0.1", port: int = 0, broker: str = "") -> None:
        self.monitor = monitor
        self.title = title
        self.site = dict(site)
        self.broker = broker
        self.loopback = is_loopback(host)
        self._clients: list[queue.Queue[bytes]] = []
        self._clients_lock = threading.Lock()
        self._alerts: deque[dict[str, Any]] = deque(maxlen=ALERTS_SHOWN)
        self._reasons: dict[str, dict[str, Any]] = {}
        self._tag_hist: dict[str, deque[tuple[float, float, float]]] = {}
        self._tag_state: dict[str, str] = {}
        self._last: bytes = b"{}"
        self._seq = 0
        self._rates: deque[tuple[float, int, int]] = deque(maxlen=64)
        self._stop = threading.Event()
        self._wake = threading.Event()
        monitor.alert_listeners.append(self._on_alert)
        monitor.message_listeners.append(self._wake.set)
        view = self

        class Handler(_Handler):
            floor = view

        family = socket.AF_INET6 if ":" in host else socket.AF_INET

        class Server(http.server.ThreadingHTTPServer):
            address_family = family
            daemon_threads = True

        self._server = Server((host, port), Handler)
        self._threads = [threading.Thread(target=self._server.serve_forever,
                                          name="rtls-eval-floor-http", daemon=True),
                         threading.Thread(target=self._push_loop, name="rtls-eval-floor-push",
                                          daemon=True)]

    @property
    def url(self) -> str:
        """The page's address."""
        addr = self._server.server_address
        host = addr[0].decode() if isinstance(addr[0], bytes) else str(addr[0])
        port = addr[1]
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{port}/"

    def start(self) -> None:
        """Listen and push in background threads."""
        for th in self._threads:
            th.start()

    def stop(self) -> None:
        """Stop listening and end every open event stream."""
        self._stop.set()
        self._wake.set()
        self._server.shutdown()
        self._server.server_close()
        with self._clients_lock:
            for q in self._clients:
                _offer(q, b"")
        for th in self._threads:
            th.join(5)

    # ------------------------------------------------------------------ state
    def _on_alert(self, alert: dict[str, Any]) -> None:
        keep = {k: alert.get(k) for k in ("type", "update", "person", "camera", "state",
                                           "radius_m", "reason", "t_alert", "t_detection")}
        with self._clients_lock:
            self._alerts.appendleft(keep)
            if alert.get("type") == "hazard":
                self._reasons[str(alert.get("person"))] = keep
            else:
                self._reasons.pop(str(alert.get("person")), None)
        self._wake.set()

    def snapshot(self) -> dict[str, Any]:
        """What the page draws now (a JSON-ready dict)."""
        mon = self.monitor
        eng = mon.engine
        st = eng.settings
        now = time.time()
        with mon.lock:
            t_data = eng.t_data
            tags = [(k, *v) for k, v in eng.tags.items()]
            tracks = [(tr.key, tr.camera, tr.last, tr.state, tr.hazard and tr.linked is None,
                       tr.linked) for tr in eng.tracks.values()]
            uwb, cvm = mon.stats.uwb_messages, mon.stats.cv_messages
            connected, last_rx = mon.stats.connected, mon.last_rx
            oldest_new = mon.take_oldest_unshown()
        level = st.level
        tag_rows = []
        for tag, t, x, y in tags:
            if t <= t_data - st.max_age_s:
                continue  # not a fresh position: not drawn as if current
            hist = self._tag_hist.setdefault(tag, deque())
            if not hist or hist[-1][0] != t:
                hist.append((t, x, y))
            while hist and hist[0][0] < t - st.speed_window_s:
                hist.popleft()
            t0, x0, y0 = hist[0]
            state = scenario_of(t - t0, math.hypot(x - x0, y - y0), st,
                                self._tag_state.get(tag, "static"))
            self._tag_state[tag] = state
            tag_rows.append([tag, round(x, 3), round(y, 3), state,
                             radius(eng.margins, NOMINAL, state, level)])
        people, hazards = [], []
        with self._clients_lock:
            reasons = dict(self._reasons)
            alerts = list(self._alerts)
        for key, camera, (_, x, y), state, hazard, linked in tracks:
            r = radius(eng.margins, HAZARD if hazard else NOMINAL, state, level)
            people.append([key, round(x, 3), round(y, 3), state, hazard, r, linked])
            if hazard:
                why = reasons.get(key, {})
                hazards.append({"person": key, "camera": camera, "x": round(x, 3),
                                "y": round(y, 3), "state": state, "radius_m": r,
                                "reason": why.get("reason") or "no UWB tag within the gate",
                                "since": why.get("t_alert")})
        self._rates.append((now, uwb, cvm))
        old = next((r for r in self._rates if r[0] >= now - 5.0), self._rates[0])
        span = now - old[0]
        rates = ({"uwb_msgs_s": (uwb - old[1]) / span, "cv_msgs_s": (cvm - old[2]) / span}
                 if span > 0.2 else {"uwb_msgs_s": None, "cv_msgs_s": None})
        self._seq += 1
        return {"seq": self._seq, "t_sent": now,
                "t_data": t_data if math.isfinite(t_data) else None,
                "last_rx": last_rx, "t_oldest_new": oldest_new, "connected": connected,
                "broker": self.broker,
                "level": level, "thresholds_m": dict(eng.margins.thresholds),
                "tags": tag_rows, "people": people, "hazards": hazards, "alerts": alerts,
                "rates": rates, "messages": {"uwb": uwb, "cv": cvm}}

    def _push_loop(self) -> None:
        last_push = 0.0
        while not self._stop.is_set():
            woke = self._wake.wait(IDLE_PUSH_S)
            if self._stop.is_set():
                return
            self._wake.clear()
            now = time.monotonic()
            if woke and now - last_push < PUSH_INTERVAL_S:
                time.sleep(PUSH_INTERVAL_S - (now - last_push))
            try:
                data = orjson.dumps(self.snapshot(), option=orjson.OPT_SERIALIZE_NUMPY)
            except Exception:  # a view must never stop the monitor
                logger.exception("floor view: snapshot failed")
                continue
            last_push = time.monotonic()
            self._last = data
            frame = b"data: " + data + b"\n\n"
            with self._clients_lock:
                for q in self._clients:
                    _offer(q, frame)

    # ------------------------------------------------------------------ clients
    def _subscribe(self) -> queue.Queue[bytes]:
        q: queue.Queue[bytes] = queue.Queue(maxsize=4)
        with self._clients_lock:
            self._clients.append(q)
        return q

    def _unsubscribe(self, q: queue.Queue[bytes]) -> None:
        with self._clients_lock:
            if q in self._clients:
                self._clients.remove(q)

    def page(self, nonce: str) -> bytes:
        """The page, with the site embedded and the title escaped."""
        site = orjson.dumps(self.site).replace(b"<", b"\\u003c").decode()
        return (PAGE.replace("{{NONCE}}", nonce)
                .replace("{{TITLE}}", html.escape(self.title))
                .replace("{{SITE}}", site)).encode()


def _offer(q: queue.Queue[bytes], item: bytes) -> None:
    """Put ``item``, dropping the oldest when the client is behind (the page wants the
    present, not a backlog)."""
    while True:
        try:
            q.put_nowait(item)
            return
        except queue.Full:
            try:
                q.get_nowait()
            except queue.Empty:
                pass


class _Handler(http.server.BaseHTTPRequestHandler):
    floor: FloorView
    server_version = "rtls-eval-floor"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:
        logger.debug("floor view: " + format, *args)

    def _host_ok(self) -> bool:
        """On loopback, only requests addressed to a loopback name (no DNS rebinding)."""
        if not self.floor.loopback:
            return True
        value = self.headers.get("Host") or ""
        host = (value.split("]")[0] + "]" if value.startswith("[")
                else value.rsplit(":", 1)[0])
        return host in LOOPBACK_NAMES or is_loopback(host)

    def _send(self, code: int, body: bytes, ctype: str, extra: Mapping[str, str] = {}
              ) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in extra.items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def do_HEAD(self) -> None:
        self.do_GET()

    def do_GET(self) -> None:
        if not self._host_ok():
            self._send(421, b"misdirected request\n", "text/plain; charset=utf-8")
            return
        path = self.path.split("?", 1)[0]
        if path == "/":
            nonce = secrets.token_urlsafe(16)
            self._send(200, self.floor.page(nonce), "text/html; charset=utf-8", {
                "Content-Security-Policy":
                    f"default-src 'none'; script-src 'nonce-{nonce}'; "
                    f"style-src 'nonce-{nonce}'; connect-src 'self'; img-src 'self' data:; "
                    "base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
                "X-Frame-Options": "DENY"})
        elif path == "/state":
            self._send(200, self.floor._last, "application/json")
        elif path == "/events":
            self._events()
        else:
            self._send(404, b"not found\n", "text/plain; charset=utf-8")

    def _events(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        q = self.floor._subscribe()
        try:
            self.wfile.write(b"retry: 1000\n\ndata: " + self.floor._last + b"\n\n")
            self.wfile.flush()
            while True:
                try:
                    item = q.get(timeout=15.0)
                except queue.Empty:
                    item = b": keep-alive\n\n"
                if not item:
                    return  # the view stops
                self.wfile.write(item)
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, OSError):
            return
        finally:
            self.floor._unsubscribe(q)


#: The page: inline style and script (allowed by the per-response nonce only), the site
#: as JSON, every value from the feed written as text (never as markup).
PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>rtls-eval live floor — {{TITLE}}</title>
<style nonce="{{NONCE}}">
body { font-family: system-ui, sans-serif; margin: 0; color: #222; background: #fafafa; }
header { padding: .5em 1em; background: #1f2933; color: #fff; display: flex;
         gap: 1.5em; align-items: baseline; flex-wrap: wrap; }
header h1 { font-size: 1.1em; margin: 0; }
header span { font-size: .85em; color: #cbd2d9; }
#stale { display: none; background: #b44; color: #fff; padding: .4em 1em; }
main { display: flex; gap: 1em; padding: 1em; flex-wrap: wrap; }
#floor { flex: 3 1 600px; background: #fff; border: 1px solid #ddd; height: 620px;
         min-width: 0; }
aside { flex: 1 1 280px; font-size: .9em; }
aside h2 { font-size: 1em; margin: .2em 0 .4em; }
#hazards li { color: #a40000; margin-bottom: .3em; }
#hazards li.none { color: #2d6a2d; list-style: none; margin-left: -1.2em; }
#alerts { max-height: 420px; overflow-y: auto; padding-left: 1.4em; }
#alerts li.cleared { color: #555; } #alerts li.hazard { color: #a40000; }
.legend { font-size: .8em; color: #555; }
</style>
</head>
<body>
<header><h1>Live floor — {{TITLE}}</h1>
<span id="conn">connecting…</span><span id="rates"></span><span id="age"></span>
<span id="margins"></span></header>
<div id="stale"></div>
<main>
<canvas id="floor" role="img" aria-label="floor plan: tags, persons and hazards"></canvas>
<aside>
<p class="legend" id="site-summary"></p>
<h2>Current hazards</h2><ul id="hazards"></ul>
<h2>Alerts</h2><ol id="alerts"></ol>
<p class="legend">Blue: UWB tags with their nominal margin (Table 6). Grey: CV persons
matched to a tag. Red: a person without a tag within the threshold, with the hazard
margin. Circles to scale.</p>
</aside>
</main>
<script type="application/json" id="site-data">{{SITE}}</script>
<script nonce="{{NONCE}}">
"use strict";
(function () {
  const site = JSON.parse(document.getElementById("site-data").textContent);
  const canvas = document.getElementById("floor"), ctx = canvas.getContext("2d");
  const PAD = 30;
  let W = 800, H = 600;
  const box = {x0: Infinity, y0: Infinity, x1: -Infinity, y1: -Infinity};
  function grow(x, y, r) {
    r = r || 0;
    let changed = false;
    if (x - r < box.x0) { box.x0 = x - r; changed = true; }
    if (y - r < box.y0) { box.y0 = y - r; changed = true; }
    if (x + r > box.x1) { box.x1 = x + r; changed = true; }
    if (y + r > box.y1) { box.y1 = y + r; changed = true; }
    return changed;
  }
  site.points.forEach(p => grow(p[1], p[2], 1));
  site.anchors.forEach(a => grow(a[1], a[2], 1));
  site.route.forEach(p => grow(p[0], p[1], 1));
  site.regions.forEach(r => (r.polygon || [r.ellipse.centre]).forEach(
      p => grow(p[0], p[1], 0)));
  document.getElementById("site-summary").textContent = "Site: " + site.points.length +
      " GT points, " + site.regions.length + " camera regions, " +
      (site.route.length ? "a GT route, " : "no route, ") + site.anchors.length +
      " anchors.";
  let k = 1, ox = 0, oy = 0;
  function fit() {
    const dpr = window.devicePixelRatio || 1;
    W = canvas.clientWidth || 800; H = canvas.clientHeight || 600;
    canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    if (!isFinite(box.x0)) { box.x0 = 0; box.y0 = 0; box.x1 = 10; box.y1 = 10; }
    const w = Math.max(box.x1 - box.x0, 1), h = Math.max(box.y1 - box.y0, 1);
    k = Math.min((W - 2 * PAD) / w, (H - 2 * PAD) / h);
    ox = PAD + ((W - 2 * PAD) - k * w) / 2 - k * box.x0;
    oy = H - PAD - ((H - 2 * PAD) - k * h) / 2 + k * box.y0;
  }
  const sx = x => ox + k * x, sy = y => oy - k * y;
  ctx.font = "11px system-ui, sans-serif";
  function drawSite() {
    ctx.lineWidth = 1;
    site.regions.forEach(r => {
      ctx.fillStyle = "rgba(122, 166, 214, 0.12)"; ctx.strokeStyle = "#7aa6d6";
      ctx.beginPath();
      if (r.polygon) {
        r.polygon.forEach((p, i) => i ? ctx.lineTo(sx(p[0]), sy(p[1]))
                                      : ctx.moveTo(sx(p[0]), sy(p[1])));
        ctx.closePath();
      } else {
        const e = r.ellipse;
        ctx.ellipse(sx(e.centre[0]), sy(e.centre[1]), k * e.semi_axes[0],
                    k * e.semi_axes[1], -e.angle_deg * Math.PI / 180, 0, 2 * Math.PI);
      }
      ctx.fill(); ctx.stroke();
      const top = (r.polygon || [r.ellipse.centre]).reduce(
          (a, p) => (p[1] > a[1] || (p[1] === a[1] && p[0] < a[0]) ? p : a));
      ctx.fillStyle = "#3d6ea5";
      ctx.fillText(r.camera, sx(top[0]) + 3, sy(top[1]) + 12);
    });
    if (site.route.length) {
      ctx.strokeStyle = "#999"; ctx.setLineDash([4, 3]); ctx.beginPath();
      site.route.forEach((p, i) => i ? ctx.lineTo(sx(p[0]), sy(p[1]))
                                     : ctx.moveTo(sx(p[0]), sy(p[1])));
      ctx.stroke(); ctx.setLineDash([]);
    }
    ctx.strokeStyle = "#333"; ctx.fillStyle = "#333";
    site.points.forEach(p => {
      const x = sx(p[1]), y = sy(p[2]);
      ctx.beginPath(); ctx.moveTo(x - 4, y); ctx.lineTo(x + 4, y);
      ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4); ctx.stroke();
      ctx.fillText(p[0], x + 5, y - 5);
    });
    site.anchors.forEach(a => {
      const x = sx(a[1]), y = sy(a[2]);
      ctx.fillStyle = "gold"; ctx.strokeStyle = "#444"; ctx.beginPath();
      ctx.moveTo(x, y - 6); ctx.lineTo(x - 5, y + 4); ctx.lineTo(x + 5, y + 4);
      ctx.closePath(); ctx.fill(); ctx.stroke();
      ctx.fillStyle = "#333"; ctx.fillText(a[0], x + 6, y + 4);
    });
  }
  const ages = {uwb: [], cv: []};
  window.rtlsFloor = {ages: ages, updates: 0, last: null};
  let lastState = null, lastHazards = null, lastAlerts = null, sized = "";
  function circle(x, y, r) {
    ctx.moveTo(x + r, y); ctx.arc(x, y, r, 0, 2 * Math.PI);
  }
  function draw(s) {
    let refit = false;
    s.tags.forEach(t => { refit = grow(t[1], t[2], t[4]) || refit; });
    s.people.forEach(p => { refit = grow(p[1], p[2], p[5]) || refit; });
    const size = canvas.clientWidth + "x" + canvas.clientHeight;
    if (refit || size !== sized) { sized = size; fit(); }
    ctx.clearRect(0, 0, W, H);
    drawSite();
    // the tags with their nominal margins, then the dots, each layer one path
    ctx.beginPath();
    s.tags.forEach(t => circle(sx(t[1]), sy(t[2]), k * t[4]));
    ctx.fillStyle = "rgba(47, 111, 214, 0.07)"; ctx.fill();
    ctx.strokeStyle = "rgba(47, 111, 214, 0.5)"; ctx.stroke();
    ctx.beginPath();
    s.tags.forEach(t => circle(sx(t[1]), sy(t[2]), 3));
    ctx.fillStyle = "#2f6fd6"; ctx.fill();
    const hz = s.people.filter(p => p[4]);
    ctx.beginPath();
    hz.forEach(p => circle(sx(p[1]), sy(p[2]), k * p[5]));
    ctx.fillStyle = "rgba(214, 47, 47, 0.15)"; ctx.fill();
    ctx.strokeStyle = "#d62f2f"; ctx.stroke();
    s.people.forEach(p => {
      ctx.fillStyle = p[4] ? "#d62f2f" : "#777";
      ctx.fillRect(sx(p[1]) - 4, sy(p[2]) - 4, 8, 8);
    });
    ctx.fillStyle = "#a40000";
    hz.forEach(p => ctx.fillText(p[0], sx(p[1]) + 7, sy(p[2]) - 7));
    const hzKey = JSON.stringify(s.hazards), alKey = JSON.stringify(s.alerts);
    if (hzKey !== lastHazards) { lastHazards = hzKey; listHazards(s); }
    if (alKey !== lastAlerts) { lastAlerts = alKey; listAlerts(s); }
    status(s);
  }
  fit(); drawSite();
  function listHazards(s) {
    const hl = document.getElementById("hazards");
    const items = s.hazards.map(h => {
      const li = document.createElement("li");
      li.setAttribute("data-hazard", h.person);
      const b = document.createElement("b");
      b.textContent = h.person;
      li.appendChild(b);
      li.appendChild(document.createTextNode(" — " + h.state + ", hazard radius " +
          h.radius_m.toFixed(2) + " m at (" + h.x.toFixed(1) + ", " + h.y.toFixed(1) +
          ") m: " + h.reason));
      return li;
    });
    if (!items.length) {
      const li = document.createElement("li");
      li.className = "none";
      li.textContent = "no hazard";
      items.push(li);
    }
    hl.replaceChildren(...items);
  }
  function listAlerts(s) {
    const al = document.getElementById("alerts");
    al.replaceChildren(...s.alerts.map(a => {
      const li = document.createElement("li");
      li.className = a.type;
      const when = a.t_alert ? new Date(a.t_alert * 1000).toLocaleTimeString() : "";
      li.textContent = when + " " + a.type + (a.update ? " (update)" : "") + ": " +
          a.person + (a.reason ? " — " + a.reason : "");
      return li;
    }));
  }
  function status(s) {
    const r = s.rates;
    document.getElementById("rates").textContent = r.uwb_msgs_s === null ? "" :
        "UWB " + r.uwb_msgs_s.toFixed(0) + " msg/s, CV " + r.cv_msgs_s.toFixed(0) +
        " msg/s; tags " + s.tags.length + ", CV persons " + s.people.length;
    document.getElementById("conn").textContent = (s.connected ? "connected to " :
        "not connected to ") + s.broker;
    document.getElementById("margins").textContent = "level " + s.level +
        "%, thresholds static " + s.thresholds_m.static.toFixed(2) + " m, mobile " +
        s.thresholds_m.mobile.toFixed(2) + " m";
    window.rtlsFloor.updates += 1;
    window.rtlsFloor.last = s.seq;
    // per system, the oldest message this update is the first to show: from its own
    // time stamp to the page showing it (meaningful where the sources stamp with this
    // machine's clock, as the benchmark does)
    const now = Date.now() / 1000;
    for (const sys of ["uwb", "cv"]) {
      const t = s.t_oldest_new[sys];
      if (t === null || t === undefined) continue;
      ages[sys].push(now - t);
      if (ages[sys].length > 20000) ages[sys].shift();
    }
  }
  function staleness() {
    const st = document.getElementById("stale"), age = document.getElementById("age");
    if (!lastState) return;
    const since = lastState.last_rx === null ? null : Date.now() / 1000 - lastState.last_rx;
    age.textContent = since === null ? "no message yet" :
        "last message " + (since < 1 ? (1000 * since).toFixed(0) + " ms" :
                           since.toFixed(1) + " s") + " ago";
    const late = since === null || since > 3;
    st.style.display = late ? "block" : "none";
    st.textContent = late ? "No message for " + (since === null ? "a while" :
        since.toFixed(0) + " s") + ": what is drawn is not current." : "";
  }
  const es = new EventSource("events");
  es.onmessage = ev => {
    if (!ev.data || ev.data === "{}") return;
    lastState = JSON.parse(ev.data);
    draw(lastState);
    staleness();
  };
  es.onerror = () => {
    document.getElementById("conn").textContent = "the monitor is not reachable";
  };
  setInterval(staleness, 500);
})();
</script>
</body>
</html>
"""
