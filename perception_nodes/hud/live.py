"""A live page for a browser: the HUD as polled JPEG (or MJPEG) plus the scene state as text.

stdlib http.server in a background thread, bound to 127.0.0.1 by default (another address prints a
warning: the page has no authentication). A thread per connection with the kernel's normal listen
backlog, bounded: at most max_clients + max_streams connections are served at once, the next ones wait
in the backlog (a burst is queued, not refused). MJPEG streams have their own cap (max_streams; one
more gets 503), so open streams never hold up /healthz, /, /frame.jpg or /scene.json. A stream ends
when no new frame came for stream_idle_s, after stream_max_s, or when its client stops reading (the
socket timeout); stop() ends streams, shuts the server down and joins its thread. Frames are
JPEG-encoded lazily, once per new frame, only when someone asks for one.

Endpoints: /  (page), /frame.jpg, /stream.mjpg, /scene.json, /healthz.
"""
from __future__ import annotations

import ipaddress
import json
import math
import socket
import sys
import threading
import time
from collections import Counter
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Sequence

import cv2
import numpy as np

from perception_nodes.classes import SIGN_NAMES
from perception_nodes.fusion.scene import SceneSummary, light_name
from perception_nodes.hud.icons import light_status

PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>roadsense live HUD</title>
<style>
 body { margin: 0; background: #111; color: #eee; font: 18px monospace; }
 #hud { display: block; width: 960px; height: 437px; background: #000; object-fit: contain; }
 #bar { display: flex; align-items: center; gap: 16px; padding: 8px; }
 #light { width: 160px; height: 48px; line-height: 48px; text-align: center; font-weight: bold;
          color: #000; background: #444; }
 #scene { margin: 0; padding: 8px; white-space: pre; }
</style></head>
<body>
<img id="hud" alt="HUD frame">
<div id="bar"><div id="light">NO DATA</div><div id="frame">frame -</div></div>
<pre id="scene">waiting for the first scene...</pre>
<script>
const PERIOD = __PERIOD__;
const COLOURS = {"PASS": "#3cdc5a", "WARNING": "#ffd200", "STOP": "#ff3232", "OFF": "#aaaaaa"};
const img = document.getElementById("hud");
if (new URLSearchParams(location.search).get("mode") === "mjpeg") {
  img.src = "/stream.mjpg";
} else {
  const nextFrame = () => {
    const probe = new Image();
    probe.onload = () => { img.src = probe.src; setTimeout(nextFrame, PERIOD); };
    probe.onerror = () => setTimeout(nextFrame, 4 * PERIOD);
    probe.src = "/frame.jpg?t=" + Date.now();
  };
  nextFrame();
}
function show(s) {
  const light = document.getElementById("light");
  light.textContent = s.light_status;
  light.style.background = COLOURS[s.light_status] || "#444";
  document.getElementById("frame").textContent = "frame " + s.frame + (s.partial.length ? "  PARTIAL" : "");
  document.getElementById("scene").textContent = s.text;
}
async function pollScene() {
  try {
    const response = await fetch("/scene.json?t=" + Date.now(), {cache: "no-store"});
    if (response.ok) show(await response.json());
  } catch (error) { /* server restarting: try again */ }
  setTimeout(pollScene, PERIOD);
}
pollScene();
</script>
</body></html>
"""


def _fmt_m(value: float) -> str:
    return f"{value:.1f} m" if math.isfinite(value) else "n/a"


def scene_state(scene: SceneSummary | None, stamp_ns: int = 0, missing: Sequence[str] = (),
                latency_ms: dict[str, float] | None = None) -> dict[str, Any]:
    """JSON-able scene state, including the human-readable text the page shows."""
    latency_ms = latency_ms or {}
    if scene is None:
        status, lines = "NO DATA", ["no scene for this frame"]
        out: dict[str, Any] = {"light_status": status}
    else:
        status = light_status(scene.light_state)[0]
        signs = [SIGN_NAMES[t] for t in scene.signs_ahead if 0 < t < len(SIGN_NAMES)]
        ttc = scene.nearest_ttc_s
        ttc_text = f"{ttc:.1f} s" if math.isfinite(ttc) else ("not closing" if ttc == math.inf else "n/a")
        lines = [f"traffic light: {status} ({light_name(scene.light_state)})",
                 f"sign ahead: {', '.join(signs) if signs else 'none'}",
                 (f"nearest vehicle: {_fmt_m(scene.nearest_distance_m)}, TTC {ttc_text}"
                  if scene.vehicle_ahead else "nearest vehicle: none (safe zone)")]
        lines += [f"warning: {t}" for t in scene.warning_texts]
        out = {"light_status": status, "light_state": scene.light_state, "signs_ahead": signs,
               "nearest_distance_m": scene.nearest_distance_m, "nearest_ttc_s": scene.nearest_ttc_s,
               "warnings": scene.warnings, "warning_texts": list(scene.warning_texts)}
    if latency_ms:
        lines.append("latency: " + ", ".join(f"{k} {v:.0f} ms" for k, v in latency_ms.items()))
    out.update({"stamp_ns": int(stamp_ns), "partial": list(missing), "latency_ms": dict(latency_ms),
                "text": "\n".join(lines)})
    return out


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


class _Latest:
    """The newest frame and scene state, shared between the node thread and the request threads."""

    def __init__(self, quality: int) -> None:
        self.cond = threading.Condition()
        self.quality = quality
        self.frame: np.ndarray | None = None
        self.seq = 0
        self.state: dict[str, Any] = {}
        self._jpeg: bytes | None = None
        self._jpeg_seq = -1

    def put(self, frame: np.ndarray | None, state: dict[str, Any] | None) -> None:
        with self.cond:
            if frame is not None:
                self.frame = frame
                self.seq += 1
            if state is not None:
                self.state = dict(state)
            self.cond.notify_all()

    def jpeg(self) -> tuple[int, bytes | None]:
        with self.cond:
            frame, seq = self.frame, self.seq
            if frame is None:
                return seq, None
            if self._jpeg_seq == seq:
                return seq, self._jpeg
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        with self.cond:
            if ok and seq >= self._jpeg_seq:
                self._jpeg, self._jpeg_seq = data.tobytes(), seq
        return seq, data.tobytes() if ok else None


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'; '' / 0.0.0.0 (every interface) and other names are not."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False


def exposure_warning(host: str) -> str:
    """The warning for binding the page to `host`; '' for a loopback address."""
    if is_loopback(host):
        return ""
    shown = host or "every interface"
    return (f"warning: the live page listens on {shown}: anyone who can reach this machine sees the camera "
            "and the scene (no authentication, no TLS); bind 127.0.0.1 unless you mean it")


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False
    allow_reuse_address = True
    # socketserver's default backlog is 5: a burst beyond it is refused or its SYNs retried a second later
    request_queue_size = socket.SOMAXCONN

    def __init__(self, address, handler, owner: "LiveServer") -> None:
        self.owner = owner
        super().__init__(address, handler)

    def process_request(self, request, client_address) -> None:
        # a connection waits here for a free handler; the ones after it wait in the backlog
        if not self.owner._take_connection():
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self.owner._connections.release()
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.owner._connections.release()


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    timeout = 5.0  # socket timeout: a silent client cannot hold a thread
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the node logs what matters
        pass

    def do_GET(self) -> None:
        owner = self.server.owner
        path = self.path.split("?", 1)[0]
        owner._count(path)
        route = {"/": self._page, "/index.html": self._page, "/frame.jpg": self._frame,
                 "/stream.mjpg": self._capped_stream, "/scene.json": self._scene, "/healthz": self._health}
        try:
            route.get(path, self._not_found)()
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the client went away, or stopped reading (the socket timeout)

    def _capped_stream(self) -> None:
        owner = self.server.owner
        if not owner._streams.acquire(blocking=False):
            self._send(HTTPStatus.SERVICE_UNAVAILABLE, f"too many streams (at most {owner.max_streams}); "
                       "poll /frame.jpg instead\n".encode(), "text/plain")
            return
        try:
            self._stream()
        finally:
            owner._streams.release()

    def _send(self, status: HTTPStatus, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _page(self) -> None:
        page = PAGE.replace("__PERIOD__", str(int(self.server.owner.poll_ms)))
        self._send(HTTPStatus.OK, page.encode(), "text/html; charset=utf-8")

    def _health(self) -> None:
        self._send(HTTPStatus.OK, b"ok\n", "text/plain")

    def _not_found(self) -> None:
        self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")

    def _frame(self) -> None:
        _, data = self.server.owner._latest.jpeg()
        if data is None:
            self._send(HTTPStatus.SERVICE_UNAVAILABLE, b"no frame yet\n", "text/plain")
        else:
            self._send(HTTPStatus.OK, data, "image/jpeg")

    def _scene(self) -> None:
        latest = self.server.owner._latest
        with latest.cond:
            state = dict(latest.state, frame=latest.seq)
        state.setdefault("light_status", "NO DATA")
        state.setdefault("text", "no scene yet")
        state.setdefault("partial", [])
        self._send(HTTPStatus.OK, json.dumps(_json_safe(state)).encode(), "application/json")

    def _stream(self) -> None:
        owner = self.server.owner
        latest = owner._latest
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        deadline = time.monotonic() + owner.stream_max_s
        sent, last_sent = -1, time.monotonic()
        while not owner._stopping.is_set() and time.monotonic() < deadline:
            with latest.cond:
                latest.cond.wait_for(lambda: latest.seq != sent or owner._stopping.is_set(),
                                     timeout=min(1.0, owner.stream_idle_s))
            if owner._stopping.is_set():
                break
            seq, data = latest.jpeg()
            if data is None or seq == sent:
                if time.monotonic() - last_sent >= owner.stream_idle_s:
                    break  # nothing new to show: free the slot (a client that wants more reconnects)
                continue
            self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: "
                             + str(len(data)).encode() + b"\r\n\r\n" + data + b"\r\n")
            self.wfile.flush()
            sent, last_sent = seq, time.monotonic()


class LiveServer:
    """Serve the latest HUD frame and scene state. port=0 picks a free port (see .port after start()).

    max_clients: requests served at once besides the streams; max_streams: MJPEG streams at once."""

    def __init__(self, port: int, host: str = "127.0.0.1", max_clients: int = 8, jpeg_quality: int = 80,
                 poll_ms: int = 200, stream_max_s: float = 600.0, max_streams: int = 8,
                 stream_idle_s: float = 30.0) -> None:
        self.host, self.requested_port = host, port
        self.poll_ms, self.stream_max_s, self.stream_idle_s = poll_ms, stream_max_s, stream_idle_s
        self.max_clients, self.max_streams = max_clients, max_streams
        self._streams = threading.BoundedSemaphore(max_streams)
        # every stream may hold one, and max_clients are left for everything else
        self._connections = threading.BoundedSemaphore(max_clients + max_streams)
        self._latest = _Latest(jpeg_quality)
        self._stopping = threading.Event()
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self.port = 0
        self.requests: Counter[str] = Counter()  # path -> requests served (the page polls; tests watch)
        self._requests_lock = threading.Lock()

    def _count(self, path: str) -> None:
        with self._requests_lock:
            self.requests[path] += 1

    def _take_connection(self) -> bool:
        """A handler slot for the next connection, waiting for one; False once stopping."""
        while not self._stopping.is_set():
            if self._connections.acquire(timeout=0.2):
                return True
        return False

    def start(self) -> int:
        warning = exposure_warning(self.host)
        if warning:
            print(warning, file=sys.stderr, flush=True)
        self._server = _Server((self.host, self.requested_port), _Handler, self)
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="hud-live", daemon=True)
        self._thread.start()
        return self.port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def update(self, frame: np.ndarray | None = None, state: dict[str, Any] | None = None) -> None:
        """Publish a new HUD frame (BGR; not copied: pass a frame you will not modify) and/or scene state."""
        self._latest.put(frame, state)

    def stop(self) -> None:
        self._stopping.set()
        self._latest.put(None, None)  # wake streams so they see the stop
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._server = self._thread = None

    def __enter__(self) -> "LiveServer":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
