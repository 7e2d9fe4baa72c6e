"""``--view``: a page on 127.0.0.1 drawing the live backbone in 3D (standard library only).

:class:`LiveView` serves, from a daemon thread (``http.server``), ``/`` (one self-contained HTML
page: a canvas drawing with mouse rotation, no external script, so it works offline) and
``/events`` (server-sent events: the latest frame at up to :data:`RATE_HZ` per second). The run's
thread only hands over the latest frame (:meth:`LiveView.update`, a reference swap; the JSON is
made at most :data:`RATE_HZ` times a second); a slow browser never slows the run.
"""

from __future__ import annotations

import json
import math
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

#: Events per second sent to each page (the page redraws on each).
RATE_HZ = 40
#: An events stream ends after this long (the page reconnects by itself: EventSource, 0.1 s
#: later); ``/events?s=SECONDS`` (the page passes its own ``?s=``) sets it, 0.2 .. 600 s.
STREAM_MAX_S = 60.0


def _seconds(path: str) -> float:
    from urllib.parse import parse_qs, urlsplit

    try:
        s = float(parse_qs(urlsplit(path).query).get("s", [STREAM_MAX_S])[0])
    except ValueError:
        s = STREAM_MAX_S
    return min(max(s, 0.2), 600.0) if math.isfinite(s) else STREAM_MAX_S


def _r(v) -> list | None:
    v = np.asarray(v, float)
    return [round(float(a), 3) if math.isfinite(a) else None for a in v.ravel()]


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>phshape live</title>
<style>
body{margin:0;font:14px system-ui,sans-serif;background:#fafafa;color:#222}
#bar{padding:6px 10px;background:#fff;border-bottom:1px solid #ddd}
#bar b{font-variant-numeric:tabular-nums}
canvas{display:block;cursor:grab}
#levels{position:absolute;right:10px;top:40px;background:#fffd;padding:6px 10px;border:1px solid #ddd}
</style></head><body>
<div id="bar">frame <b id="frame">-</b> &middot; status <b id="status">waiting</b> &middot;
in <b id="rate">-</b>/s &middot; latency p50 <b id="p50">-</b> ms, p99 <b id="p99">-</b> ms
&middot; dropped <b id="dropped">0</b> &middot; updates <b id="updates">0</b></div>
<div id="levels"></div>
<canvas id="c"></canvas>
<script>
"use strict";
const cv = document.getElementById("c"), g = cv.getContext("2d");
let yaw = 0.6, pitch = 0.35, drag = null, last = null, updates = 0;
function size(){ cv.width = window.innerWidth; cv.height = window.innerHeight - 34; draw(); }
window.addEventListener("resize", size);
cv.addEventListener("mousedown", e => { drag = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", e => {
  if (!drag) return;
  yaw += (e.clientX - drag[0]) * 0.01; pitch += (e.clientY - drag[1]) * 0.01;
  pitch = Math.max(-1.5, Math.min(1.5, pitch)); drag = [e.clientX, e.clientY]; draw();
});
function proj(p, s, cx, cy){
  // base frame: z along the base tangent, drawn upwards
  const x = p[0], y = p[1], z = p[2];
  const x1 = Math.cos(yaw) * x - Math.sin(yaw) * y, y1 = Math.sin(yaw) * x + Math.cos(yaw) * y;
  const z2 = Math.cos(pitch) * z - Math.sin(pitch) * y1;
  return [cx + s * x1, cy - s * z2];
}
function col(err){ if (err === null) return "#999"; const t = Math.min(err / 5, 1);
  return "rgb(" + Math.round(40 + 215 * t) + "," + Math.round(160 - 120 * t) + ",60)"; }
function draw(){
  g.clearRect(0, 0, cv.width, cv.height);
  if (!last) return;
  const L = last.scale_mm || 300, s = 0.8 * Math.min(cv.width, cv.height) / L;
  const cx = cv.width / 2, cy = cv.height * 0.85;
  g.lineWidth = 1; g.strokeStyle = "#bbb";
  for (const a of [[L / 4, 0, 0], [0, L / 4, 0], [0, 0, L / 4]]) {
    const o = proj([0, 0, 0], s, cx, cy), q = proj(a, s, cx, cy);
    g.beginPath(); g.moveTo(o[0], o[1]); g.lineTo(q[0], q[1]); g.stroke();
  }
  const bb = last.backbone;
  if (bb) {
    g.lineWidth = 4; g.strokeStyle = "#1f5fbf"; g.beginPath();
    bb.forEach((p, i) => { const q = proj(p, s, cx, cy); if (i) g.lineTo(q[0], q[1]); else g.moveTo(q[0], q[1]); });
    g.stroke();
  }
  for (const lv of last.levels) {
    if (!lv.point) continue;
    const q = proj(lv.point, s, cx, cy);
    g.fillStyle = col(lv.error); g.beginPath(); g.arc(q[0], q[1], 6, 0, 2 * Math.PI); g.fill();
  }
  if (last.tip) { const q = proj(last.tip, s, cx, cy);
    g.fillStyle = "#222"; g.beginPath(); g.arc(q[0], q[1], 5, 0, 2 * Math.PI); g.fill(); }
}
function fmt(v, d){ return v === null || v === undefined ? "-" : Number(v).toFixed(d); }
function onEvent(ev){
  last = JSON.parse(ev.data); updates += 1;
  document.getElementById("frame").textContent = last.frame;
  document.getElementById("status").textContent = last.status;
  document.getElementById("rate").textContent = fmt(last.in_per_s, 1);
  document.getElementById("p50").textContent = fmt(last.p50_ms, 2);
  document.getElementById("p99").textContent = fmt(last.p99_ms, 2);
  document.getElementById("dropped").textContent = last.dropped;
  document.getElementById("updates").textContent = updates;
  document.getElementById("levels").innerHTML = last.levels.map(l =>
    "<div>" + l.name + ": <b>" + fmt(l.error, 2) + "</b> mm</div>").join("");
  draw();
}
// opened once the page has loaded: a browser's load does not wait on the endless stream
// (?s=SECONDS in the page's address: each events stream lasts that long, then reconnects)
window.addEventListener("load", () => {
  new EventSource("events" + location.search).onmessage = onEvent; });
size();
</script></body></html>
"""


class LiveView:
    """The page's HTTP server on 127.0.0.1:``port`` (0: any free port; see :attr:`url`)."""

    def __init__(self, port: int = 8765, scale_mm: float = 300.0) -> None:
        view = self
        self._latest: tuple | None = None
        self._json: bytes | None = None
        self._json_seq = -1
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.scale_mm = scale_mm
        self.events_sent = 0

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:    # the library never prints
                return None

            def do_GET(self) -> None:   # noqa: N802 - http.server's name
                route = self.path.split("?", 1)[0]
                if route in ("/", "/index.html"):
                    body = PAGE.encode("utf-8")
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html; charset=utf-8")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                elif route == "/events":
                    view._events(self, _seconds(self.path))
                else:
                    self.send_error(404)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", int(port)), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={
            "poll_interval": 0.1}, name="phshape-view", daemon=True)
        self._thread.start()

    def update(self, bs, latency, status: dict) -> None:
        """The run's latest block (the last frame of it is drawn)."""
        self._latest = (bs, float(np.asarray(latency)[-1]), dict(status))
        self._seq += 1

    def _message(self) -> bytes | None:
        with self._lock:
            if self._latest is None:
                return None
            if self._json_seq == self._seq:
                return self._json
            bs, lat, st = self._latest
            i = bs.n - 1
            pts = bs.backbone[i]
            msg = {"frame": int(bs.frame[i]), "status": str(bs.status[i]),
                   "backbone": [_r(p) for p in pts] if np.all(np.isfinite(pts)) else None,
                   "tip": _r(bs.tip[i]) if np.all(np.isfinite(bs.tip[i])) else None,
                   "levels": [{"name": n, "point": _r(bs.level_points[i, j])
                               if np.all(np.isfinite(bs.level_points[i, j])) else None,
                               "error": None if not math.isfinite(bs.level_errors[i, j])
                               else round(float(bs.level_errors[i, j]), 3)}
                              for j, n in enumerate(bs.level_names)],
                   "latency_ms": round(1e3 * lat, 3), "scale_mm": self.scale_mm,
                   **{k: st.get(k) for k in ("in_per_s", "out_per_s", "p50_ms", "p99_ms",
                                             "dropped", "frames_out")}}
            self._json = ("data: " + json.dumps(msg, allow_nan=False) + "\n\n").encode()
            self._json_seq = self._seq
            return self._json

    def _events(self, handler, seconds: float) -> None:
        handler.send_response(200)
        handler.send_header("Content-Type", "text/event-stream")
        handler.send_header("Cache-Control", "no-cache")
        handler.end_headers()
        t_end = time.monotonic() + seconds
        sent = -1
        try:
            handler.wfile.write(b"retry: 100\n\n")
            while not self._stop.is_set() and time.monotonic() < t_end:
                if self._json_seq != self._seq or sent != self._seq:
                    msg = self._message()
                    if msg is not None and sent != self._json_seq:
                        handler.wfile.write(msg)
                        handler.wfile.flush()
                        sent = self._json_seq
                        self.events_sent += 1
                self._stop.wait(1.0 / RATE_HZ)
        except OSError:          # the page was closed
            return

    def close(self) -> None:
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=2.0)
