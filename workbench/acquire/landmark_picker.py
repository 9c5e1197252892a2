"""A local web page for placing the five key points by hand in both views.

:class:`PickerServer` serves, on 127.0.0.1 only (stdlib :mod:`http.server`, no CDN, plain JS):

- ``GET /`` the page: both images side by side, zoom (wheel) and pan (drag on empty image),
  click to place the active key point, drag a marker to move it, the epipolar curve of the
  active point drawn in the other view, Save and Done buttons;
- ``GET /left.png``, ``/right.png`` the capture's images as they are on disk;
- ``GET /state.json`` names, image size, the points of an existing ``landmarks.json`` and the
  epipolar model (:func:`epipolar_model`);
- ``POST /save`` ``{"points": {name: {"left": [u, v], "right": [u, v]}}}`` -> ``landmarks.json``
  written by :mod:`workbench.io` (400 with the reason when a point is missing or outside);
- ``POST /quit`` stops the server (the page's Done button).

Only the page itself can use it: every request must name the server in ``Host`` (127.0.0.1:P or
localhost:P; a DNS-rebound name gets 421) and carry the random per-run token of the printed URL
(``?token=`` on GETs, the ``X-Picker-Token`` header on POSTs; else 403). A POST must also come
from the page's own origin (an ``Origin`` header, which browsers always send on POST, equal to
``http://127.0.0.1:P``), say ``Content-Type: application/json`` (415) and give a valid
``Content-Length`` (missing 411, not a decimal number 400, over 64 KiB 413), all checked before a
byte of the body is read. Each connection has a deadline (slowloris) and at most
:data:`MAX_CONNECTIONS` are served at once; the others are closed at once. (The ``websockets``
package of the telepresence server answers GET only, so the picker stays on :mod:`http.server`.)

Pixel convention (as the capture format): integer (u, v) is a pixel centre, u right, v down. A
click at CSS position x over an image drawn with its left edge at ``x0`` and ``s`` CSS px per
image pixel is image ``u = (x - x0) / s - 0.5``: the exact sub-pixel position, not rounded.

Epipolar curves: for ``parallel`` and ``calibrated`` rigs the ray of a point (undistorted with its
camera's model) is mapped into the other camera by R, t and projected with that camera's
distortion, sampled in inverse depth from infinity to 20 mm: a curve where the lenses distort,
the image row for an undistorted parallel rig. ``general`` rigs have no pose: five key points are
too few to estimate F (>= 7 needed), so no curve is drawn.

Examples
--------
>>> from workbench.io import KEY_POINT_NAMES
>>> pts = {n: {"left": [10.0, 20.0], "right": [5.0, 20.0]} for n in KEY_POINT_NAMES}
>>> d = landmarks_json(pts, (640, 480))
>>> d["points"]["nose_tip"], d["units"]
({'left': [10.0, 20.0], 'right': [5.0, 20.0]}, 'px')
"""
from __future__ import annotations

import hmac
import http.server
import json
import math
import secrets
import socket
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from workbench import io, log

LABELS = {
    "right_mouth_corner": ("RM", "right mouth corner", (228, 26, 28)),
    "left_mouth_corner": ("LM", "left mouth corner", (255, 127, 0)),
    "nose_tip": ("N", "nose tip", (77, 175, 74)),
    "right_eye_inner_corner": ("RE", "right eye inner corner", (55, 126, 184)),
    "left_eye_inner_corner": ("LE", "left eye inner corner", (152, 78, 163)),
}
MIN_DEPTH_MM = 20.0          # nearest depth the epipolar curve reaches (a face is never closer)
MAX_BODY_BYTES = 65536
MAX_CONNECTIONS = 16         # served at once (the page needs 4: page, state, two images)
READ_TIMEOUT_S = 5.0         # per socket read
REQUEST_DEADLINE_S = 15.0    # whole connection, however slowly it trickles (slowloris)


def epipolar_model(calib: io.Calibration) -> dict:
    """What the page needs to draw epipolar curves: cameras and pose, or why there are none."""
    if calib.rig in ("parallel", "calibrated") and calib.R_right_from_left is not None:
        return {
            "kind": "pose", "rig": calib.rig,
            "K_left": calib.K_left.tolist(), "K_right": calib.K_right.tolist(),
            "dist_left": calib.dist_left.tolist(), "dist_right": calib.dist_right.tolist(),
            "R": calib.R_right_from_left.tolist(), "t": calib.t_right_from_left_mm.tolist(),
            "min_depth_mm": MIN_DEPTH_MM,
        }
    return {"kind": "none", "rig": calib.rig,
            "reason": f"rig '{calib.rig}' has no known pose between the views, and five points are too few to "
                      "estimate one (>= 7 needed): no epipolar line"}


def landmarks_json(points: dict, image_size_px: tuple[int, int], base: dict | None = None) -> dict:
    """Validate picked points and return ``landmarks.json`` content in the capture format.

    Parameters
    ----------
    points : {name: {"left": [u, v], "right": [u, v]}}, px, all of :data:`io.KEY_POINT_NAMES`
    base : an existing landmarks.json's content whose other keys are kept

    Raises ValueError naming the point that is missing, malformed or outside the image.
    """
    if not isinstance(points, dict):
        raise ValueError(f"points must be an object of key point -> {{left, right}}; got {type(points).__name__}")
    w, h = image_size_px
    unknown = sorted(set(points) - set(io.KEY_POINT_NAMES))
    if unknown:
        raise ValueError(f"unknown key point(s) {unknown}; expected {list(io.KEY_POINT_NAMES)}")
    out = {}
    for name in io.KEY_POINT_NAMES:
        sides = points.get(name) or {}
        out[name] = {}
        for side in ("left", "right"):
            uv = sides.get(side) if isinstance(sides, dict) else None
            if uv is None:
                raise ValueError(f"{LABELS[name][1]} ({name}) is not placed in the {side} image yet")
            try:
                u, v = (float(x) for x in uv)
            except (TypeError, ValueError):
                raise ValueError(f"points.{name}.{side} must be [u, v] pixels; got {uv!r}") from None
            if not (math.isfinite(u) and math.isfinite(v) and -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
                raise ValueError(f"points.{name}.{side} = [{u}, {v}] lies outside the {w}x{h} image")
            out[name][side] = [round(u, 3), round(v, 3)]
    d = {k: v for k, v in (base or {}).items() if k != "points"}
    d.update({
        "units": "px",
        "pixel_convention": "integer (u, v) is a pixel centre; u right (column), v down (row)",
        "sides": "subject's own left/right (the subject's right appears on the image's left)",
        "picked_with": "pipelines/pick_landmarks.py",
        "points": out,
    })
    return d


@dataclass
class PickerSession:
    """A capture opened for picking.

    capture_dir : folder holding left.png, right.png, calib.json
    out_path    : where Save writes landmarks.json
    """

    capture_dir: Path
    out_path: Path
    calib: io.Calibration
    initial_points: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    saves: int = 0

    @classmethod
    def open(cls, capture: Path, out_path: Path | None = None) -> "PickerSession":
        """Read and check a capture folder (or its parent); CaptureError naming the file on defects."""
        capture = Path(capture)
        if not capture.is_dir():
            raise io.CaptureError(f"{capture}: capture folder does not exist")
        if not (capture / "calib.json").exists() and (capture / "capture").is_dir():
            capture = capture / "capture"
        calib = io.read_calibration(capture / "calib.json")
        w, h = calib.image_size_px
        for name in ("left.png", "right.png"):
            img = io.read_image_rgb(capture / name)
            if img.shape[:2] != (h, w):
                raise io.CaptureError(f"{capture / name}: image is {img.shape[1]}x{img.shape[0]} but calib.json "
                                      f"image_size is {w}x{h}")
        out_path = Path(out_path) if out_path is not None else capture / "landmarks.json"
        session = cls(capture, out_path, calib)
        src = out_path if out_path.exists() else capture / "landmarks.json"
        if src.exists():
            try:
                left, right = io.read_landmarks(src, calib.image_size_px)
                session.initial_points = {n: {"left": left[i].tolist(), "right": right[i].tolist()}
                                          for i, n in enumerate(io.KEY_POINT_NAMES)}
            except io.CaptureError as exc:
                session.notes.append(f"{exc}; starting with no points (Save replaces the file)")
        return session

    def state(self) -> dict:
        w, h = self.calib.image_size_px
        return {
            "names": list(io.KEY_POINT_NAMES),
            "labels": {n: {"short": s, "text": t, "color": "rgb(%d,%d,%d)" % c} for n, (s, t, c) in LABELS.items()},
            "image_size": [w, h], "points": self.initial_points, "epipolar": epipolar_model(self.calib),
            "capture": self.capture_dir.name, "out": self.out_path.name, "notes": self.notes,
        }

    def save(self, points: dict) -> Path:
        base = None
        if self.out_path.exists():
            try:
                base = json.loads(self.out_path.read_text())
            except (OSError, ValueError):
                base = None
        d = landmarks_json(points, self.calib.image_size_px, base if isinstance(base, dict) else None)
        io.write_json(self.out_path, d)
        self.initial_points = d["points"]
        self.saves += 1
        return self.out_path


class _HTTPServer(http.server.ThreadingHTTPServer):
    """At most ``max_connections`` handler threads; a connection over it is closed unanswered."""

    daemon_threads = True

    def __init__(self, address, handler, max_connections: int):
        self._slots = threading.BoundedSemaphore(max_connections)
        self.refused = 0
        super().__init__(address, handler)

    def process_request(self, request, client_address):
        if not self._slots.acquire(blocking=False):
            self.refused += 1
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address):
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def handle_error(self, request, client_address):
        log.warning("picker: request from %s failed: %s", client_address[0], sys.exc_info()[1])


class PickerServer:
    """The HTTP server of one :class:`PickerSession` on 127.0.0.1 (``port=0``: a free port).

    ``url`` is the page's address with the per-run token (module docstring); ``token`` alone too.
    """

    def __init__(self, session: PickerSession, port: int = 0, *, read_timeout_s: float = READ_TIMEOUT_S,
                 deadline_s: float = REQUEST_DEADLINE_S, max_connections: int = MAX_CONNECTIONS):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535]; got {port!r}")
        self.session = session
        self.done = threading.Event()
        self.token = secrets.token_urlsafe(16)
        self.read_timeout_s, self.deadline_s = float(read_timeout_s), float(deadline_s)
        handler = _make_handler(self)
        try:
            self.httpd = _HTTPServer(("127.0.0.1", port), handler, max_connections)
        except OSError as exc:
            raise ValueError(f"port {port} on 127.0.0.1 is not available ({exc.strerror}); pick another with --port "
                             "or 0 for a free one") from None
        p = self.port
        self.hosts = frozenset({f"127.0.0.1:{p}", f"localhost:{p}"} | ({"127.0.0.1", "localhost"} if p == 80 else set()))
        self.origins = frozenset(f"http://{h}" for h in self.hosts)

    @property
    def port(self) -> int:
        return self.httpd.server_address[1]

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    @property
    def url(self) -> str:
        return f"{self.base_url}?token={self.token}"

    def serve_until_done(self) -> None:
        """Serve until the page's Done button (POST /quit) or :meth:`shutdown`."""
        t = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
        t.start()
        try:
            while not self.done.wait(0.2):
                pass
        finally:
            self.httpd.shutdown()
            self.httpd.server_close()

    def shutdown(self) -> None:
        self.done.set()


def _make_handler(server: PickerServer):
    session = server.session

    class Handler(http.server.BaseHTTPRequestHandler):
        server_version = "workbench-picker"
        timeout = server.read_timeout_s               # each socket read (StreamRequestHandler.setup)

        def setup(self):
            super().setup()
            # the whole connection has a deadline too: a client trickling a byte per read never ends
            self._deadline = threading.Timer(server.deadline_s, self._expire)
            self._deadline.daemon = True
            self._deadline.start()

        def _expire(self):
            try:
                self.connection.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

        def finish(self):
            self._deadline.cancel()
            try:
                super().finish()
            except OSError:                           # the deadline closed the socket under it
                pass

        def log_message(self, fmt, *args):            # keep the terminal for the pipeline's own messages
            log.debug("picker: " + fmt, *args)

        def _send(self, code: int, body: bytes, ctype: str):
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Referrer-Policy", "no-referrer")         # the token is in the page's URL
            self.send_header("Content-Security-Policy", "frame-ancestors 'none'")
            self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(body)
            self.close_connection = True

        def _json(self, code: int, obj):
            self._send(code, json.dumps(obj).encode(), "application/json")

        def _refused(self, token: str) -> tuple[int, str] | None:
            """(status, reason) when this request may not be served: Host, then the token."""
            hosts = self.headers.get_all("Host") or []
            if len(hosts) != 1 or hosts[0].lower() not in server.hosts:
                return 421, f"this server answers only to {' or '.join(sorted(server.hosts))}"
            if not hmac.compare_digest(token.encode(), server.token.encode()):
                return 403, "missing or wrong token: open the URL pick_landmarks printed (it carries the token)"
            return None

        def do_GET(self):
            parts = urlsplit(self.path)
            path = parts.path
            if path == "/favicon.ico":                # the browser asks by itself, without the token
                self._send(204, b"", "image/x-icon")
                return
            bad = self._refused(parse_qs(parts.query).get("token", [""])[0])
            if bad:
                self._json(bad[0], {"error": bad[1]})
            elif path in ("/", "/index.html"):
                self._send(200, PAGE_HTML.encode(), "text/html; charset=utf-8")
            elif path in ("/left.png", "/right.png"):
                self._send(200, (session.capture_dir / path[1:]).read_bytes(), "image/png")
            elif path == "/state.json":
                self._json(200, session.state())
            else:
                self._json(404, {"error": f"no such page {path!r}"})

        def _body_length(self) -> tuple[int, str] | int:
            """Content-Length as an int, or (status, reason): checked before anything is read."""
            if self.headers.get("Transfer-Encoding") is not None:
                return 501, "Transfer-Encoding is not supported; send Content-Length"
            values = self.headers.get_all("Content-Length") or []
            if not values:
                return 411, "Content-Length is required"
            if len(set(values)) != 1 or not (values[0].isascii() and values[0].isdigit()) or len(values[0]) > 12:
                return 400, f"Content-Length must be one decimal number of bytes; got {', '.join(values)!r}"
            n = int(values[0])
            if n > MAX_BODY_BYTES:
                return 413, f"request body of {n} bytes is over {MAX_BODY_BYTES}"
            return n

        def do_POST(self):
            path = urlsplit(self.path).path
            bad = self._refused(self.headers.get("X-Picker-Token", ""))
            origins = self.headers.get_all("Origin") or []
            if not bad and (len(origins) > 1 or (origins and origins[0] not in server.origins)):
                bad = 403, "cross-origin request refused: only the picker's own page may POST"
            ctype = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
            if not bad and ctype != "application/json":
                bad = 415, f"Content-Type must be application/json; got {ctype or 'none'!r}"
            n = self._body_length() if not bad else 0
            if not bad and isinstance(n, tuple):
                bad = n
            if bad:
                log.warning("picker: refused POST %s: %s", path, bad[1])
                self._json(bad[0], {"error": bad[1]})
                return
            raw = self.rfile.read(n) if n else b""
            if len(raw) != n:
                self._json(400, {"error": f"request body ended after {len(raw)} of {n} bytes"})
                return
            if path == "/quit":
                self._json(200, {"ok": True})
                server.shutdown()
                return
            if path != "/save":
                self._json(404, {"error": f"no such action {path!r}"})
                return
            try:
                body = json.loads(raw or b"{}")
                out = session.save(body.get("points") if isinstance(body, dict) else None)
            except (ValueError, AttributeError, RecursionError) as exc:
                self._json(400, {"error": str(exc)[:500]})
                return
            log.info("saved %s", out)
            self._json(200, {"ok": True, "file": out.name})

    return Handler


# The page: plain HTML, CSS and JS; all numbers it needs come from /state.json.
PAGE_HTML = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Key points</title>
<meta name="viewport" content="width=device-width,initial-scale=1">
<style>
html,body{margin:0;height:100%;font-family:system-ui,sans-serif;font-size:14px;color:#222;background:#f4f4f4}
body{display:flex;flex-direction:column}
#bar{flex:none;display:flex;flex-wrap:wrap;gap:6px;align-items:center;padding:6px 8px;background:#fff;border-bottom:1px solid #ccc}
#bar button{font:inherit;padding:3px 8px;border:1px solid #aaa;border-radius:4px;background:#fafafa;cursor:pointer}
#bar button.kp.active{outline:2px solid #222;background:#fff}
#bar button .dot{display:inline-block;width:10px;height:10px;border-radius:50%;margin-right:4px;vertical-align:-1px}
#bar button .st{color:#888;margin-left:4px;font-size:12px}
#bar button:disabled{opacity:.5;cursor:default}
#status{flex:1 1 0;min-width:0;margin-left:8px;color:#333;white-space:nowrap;overflow:hidden;text-overflow:ellipsis}
#help{width:100%;color:#666;font-size:12px}
#views{flex:1 1 auto;min-height:0;display:flex}
.pane{flex:1;position:relative;border-right:1px solid #ccc;overflow:hidden;background:#333}
.pane canvas{position:absolute;left:0;top:0;width:100%;height:100%;touch-action:none;cursor:crosshair}
.pane .title{position:absolute;left:6px;top:4px;color:#fff;text-shadow:0 0 3px #000;pointer-events:none}
</style></head><body>
<div id="bar"><span id="kps"></span>
<button id="save" disabled>Save</button><button id="done">Done</button><button id="fit">Fit</button>
<span id="status">loading...</span>
<div id="help">Click to place the highlighted key point (the subject's own sides: the subject's right is on the
image's left); clicking on its marker moves it there. Drag a marker to move it, click another to select it. Wheel: zoom; drag on the image: pan; keys 1-5: choose the point; F: fit;
Delete: remove the point under the cursor's view. The dashed curve is the epipolar line of the point in the other view.</div></div>
<div id="views"><div class="pane"><canvas id="c_left"></canvas><div class="title">left image</div></div>
<div class="pane"><canvas id="c_right"></canvas><div class="title">right image</div></div></div>
<script>
"use strict";
const picker = (function () {
  const S = {state: null, pts: {}, active: 0, dirty: false, views: {}, hover: null};
  // the per-run token of the page's URL goes with every request (the server refuses any without it)
  const TOKEN = new URLSearchParams(location.search).get("token") || "";
  const Q = "?token=" + encodeURIComponent(TOKEN);
  const POST = (body) => ({method: "POST", headers: {"Content-Type": "application/json", "X-Picker-Token": TOKEN},
                           body: JSON.stringify(body)});
  const SIDES = ["left", "right"];
  const other = (s) => (s === "left" ? "right" : "left");

  // ---- camera model (OpenCV pinhole + [k1,k2,p1,p2,k3]); integer pixel = pixel centre
  function distortNorm(x, y, d) {
    const r2 = x * x + y * y, rad = 1 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
    return [x * rad + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x), y * rad + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y];
  }
  function project(X, K, d) {
    const [xd, yd] = distortNorm(X[0] / X[2], X[1] / X[2], d);
    return [K[0][0] * xd + K[0][1] * yd + K[0][2], K[1][1] * yd + K[1][2]];
  }
  function undistort(u, v, K, d) {            // as cv::undistortPoints, iterated to convergence
    const y0 = (v - K[1][2]) / K[1][1], x0 = (u - K[0][2] - K[0][1] * y0) / K[0][0];
    let x = x0, y = y0;
    for (let i = 0; i < 50; i++) {
      const r2 = x * x + y * y, icd = 1 / (1 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2);
      const dx = 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x), dy = d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y;
      const nx = (x0 - dx) * icd, ny = (y0 - dy) * icd;
      if (Math.abs(nx - x) < 1e-13 && Math.abs(ny - y) < 1e-13) { x = nx; y = ny; break; }
      x = nx; y = ny;
    }
    return [x, y];
  }
  const matvec = (M, a) => [0, 1, 2].map((i) => M[i][0] * a[0] + M[i][1] * a[1] + M[i][2] * a[2]);
  const transpose = (M) => [0, 1, 2].map((i) => [M[0][i], M[1][i], M[2][i]]);

  // points of the epipolar curve in view `to` of pixel (u, v) in view `from`: the ray sampled in
  // inverse depth w from 0 (infinity) to 1 / min depth; X_to ~ R a + w t
  function epipolarCurve(from, u, v, n) {
    const E = S.state.epipolar;
    if (!E || E.kind !== "pose") return [];
    n = n || 4000;
    const a = undistort(u, v, E["K_" + from], E["dist_" + from]).concat([1]);
    let R = E.R, t = E.t;
    if (from === "right") { R = transpose(E.R); t = matvec(R, E.t).map((x) => -x); }
    const Ra = matvec(R, a), to = other(from), K = E["K_" + to], d = E["dist_" + to];
    const [w, h] = S.state.image_size, out = [];
    const margin = 0.25 * Math.max(w, h);
    for (let i = 0; i <= n; i++) {
      const s = i / n, wi = (s * s) / E.min_depth_mm;     // denser near infinity, where faces are
      const X = [Ra[0] + wi * t[0], Ra[1] + wi * t[1], Ra[2] + wi * t[2]];
      if (X[2] <= 1e-9) continue;
      const p = project(X, K, d);
      if (p[0] > -margin && p[0] < w + margin && p[1] > -margin && p[1] < h + margin) out.push(p);
    }
    return out;
  }

  // ---- views: scale = CSS px per image px; ox, oy = CSS position of the image's edge (0, 0)
  function canvasOf(side) { return document.getElementById("c_" + side); }
  function fit(side) {
    const V = S.views[side], c = canvasOf(side), r = c.getBoundingClientRect();
    const [w, h] = S.state.image_size;
    V.scale = Math.min(r.width / w, r.height / h);
    V.ox = (r.width - w * V.scale) / 2; V.oy = (r.height - h * V.scale) / 2;
    V.fitted = true;
  }
  function clientToImage(side, cx, cy) {
    const V = S.views[side], r = canvasOf(side).getBoundingClientRect();
    return [(cx - r.left - V.ox) / V.scale - 0.5, (cy - r.top - V.oy) / V.scale - 0.5];
  }
  function imageToClient(side, u, v) {
    const V = S.views[side], r = canvasOf(side).getBoundingClientRect();
    return [r.left + V.ox + (u + 0.5) * V.scale, r.top + V.oy + (v + 0.5) * V.scale];
  }

  function draw(side) {
    const c = canvasOf(side), V = S.views[side], ctx = c.getContext("2d"), dpr = window.devicePixelRatio || 1;
    const r = c.getBoundingClientRect();
    if (c.width !== Math.round(r.width * dpr) || c.height !== Math.round(r.height * dpr)) {
      c.width = Math.round(r.width * dpr); c.height = Math.round(r.height * dpr);
    }
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#333"; ctx.fillRect(0, 0, c.width, c.height);
    ctx.setTransform(dpr * V.scale, 0, 0, dpr * V.scale, dpr * V.ox, dpr * V.oy);
    ctx.imageSmoothingEnabled = V.scale < 3;
    if (V.img.complete) ctx.drawImage(V.img, 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const toCss = (u, v) => [V.ox + (u + 0.5) * V.scale, V.oy + (v + 0.5) * V.scale];
    // epipolar curve of the active point placed in the other view
    const name = S.state.names[S.active], src = (S.pts[name] || {})[other(side)];
    if (src) {
      const curve = epipolarCurve(other(side), src[0], src[1]);
      if (curve.length > 1) {
        ctx.save(); ctx.setLineDash([6, 4]); ctx.lineWidth = 1.5; ctx.strokeStyle = S.state.labels[name].color;
        ctx.beginPath();
        curve.forEach((p, i) => { const q = toCss(p[0], p[1]); if (i) ctx.lineTo(q[0], q[1]); else ctx.moveTo(q[0], q[1]); });
        ctx.stroke(); ctx.restore();
      }
    }
    S.state.names.forEach((n, k) => {
      const p = (S.pts[n] || {})[side];
      if (!p) return;
      const [x, y] = toCss(p[0], p[1]), col = S.state.labels[n].color, act = k === S.active;
      ctx.lineWidth = act ? 2 : 1.2; ctx.strokeStyle = col;
      ctx.beginPath(); ctx.arc(x, y, act ? 9 : 7, 0, 2 * Math.PI); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(x - 4, y); ctx.lineTo(x + 4, y); ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4); ctx.stroke();
      ctx.font = "bold 12px system-ui,sans-serif"; ctx.lineWidth = 3; ctx.strokeStyle = "#000";
      ctx.strokeText(S.state.labels[n].short, x + 10, y - 8); ctx.fillStyle = col; ctx.fillText(S.state.labels[n].short, x + 10, y - 8);
    });
  }
  function redraw() { SIDES.forEach(draw); updateBar(); }

  function updateBar() {
    S.state.names.forEach((n, k) => {
      const b = document.getElementById("kp_" + n), p = S.pts[n] || {};
      b.classList.toggle("active", k === S.active);
      b.querySelector(".st").textContent = (p.left ? "L" : "-") + (p.right ? "R" : "-");
    });
    const complete = S.state.names.every((n) => S.pts[n] && S.pts[n].left && S.pts[n].right);
    document.getElementById("save").disabled = !complete;
  }
  function status(msg) { document.getElementById("status").textContent = msg; }

  function setPoint(side, name, u, v) {
    const [w, h] = S.state.image_size;
    u = Math.min(Math.max(u, -0.5), w - 0.5); v = Math.min(Math.max(v, -0.5), h - 0.5);
    S.pts[name] = S.pts[name] || {};
    S.pts[name][side] = [u, v];
    S.dirty = true;
  }
  function nextMissing() {
    const names = S.state.names;
    for (let k = 1; k <= names.length; k++) {
      const n = names[(S.active + k) % names.length], p = S.pts[n] || {};
      if (!p.left || !p.right) return (S.active + k) % names.length;
    }
    return S.active;
  }
  function hit(side, cx, cy) {             // the marker under the pointer (active one first), or null
    const order = [S.active].concat(S.state.names.map((_, k) => k).filter((k) => k !== S.active));
    for (const k of order) {
      const n = S.state.names[k], p = (S.pts[n] || {})[side];
      if (!p) continue;
      const q = imageToClient(side, p[0], p[1]);
      if (Math.hypot(q[0] - cx, q[1] - cy) <= 9) return k;
    }
    return null;
  }

  function attach(side) {
    const c = canvasOf(side);
    let g = null;                          // the gesture in progress
    c.addEventListener("pointerdown", (e) => {
      if (e.button !== 0) return;
      c.setPointerCapture(e.pointerId);
      const k = hit(side, e.clientX, e.clientY), V = S.views[side];
      if (k !== null) {
        const wasActive = k === S.active;
        S.active = k;
        const n = S.state.names[k], p = S.pts[n][side], q = clientToImage(side, e.clientX, e.clientY);
        g = {mode: "grab", name: n, du: p[0] - q[0], dv: p[1] - q[1], x: e.clientX, y: e.clientY, wasActive};
      } else {
        g = {mode: "press", x: e.clientX, y: e.clientY, ox: V.ox, oy: V.oy};
      }
      redraw();
    });
    c.addEventListener("pointermove", (e) => {
      const q = clientToImage(side, e.clientX, e.clientY);
      S.hover = side;
      status(`${side} image: (${q[0].toFixed(2)}, ${q[1].toFixed(2)}) px`);
      if (!g) return;
      if (g.mode === "grab" && Math.hypot(e.clientX - g.x, e.clientY - g.y) > 2) g.mode = "drag";
      if (g.mode === "drag") { setPoint(side, g.name, q[0] + g.du, q[1] + g.dv); redraw(); return; }
      if (g.mode === "press" && Math.hypot(e.clientX - g.x, e.clientY - g.y) > 4) g.mode = "pan";
      if (g.mode === "pan") {
        const V = S.views[side]; V.ox = g.ox + e.clientX - g.x; V.oy = g.oy + e.clientY - g.y; V.fitted = false; draw(side);
      }
    });
    c.addEventListener("pointerup", (e) => {
      if (!g) return;
      if (g.mode === "press") {
        const q = clientToImage(side, e.clientX, e.clientY), [w, h] = S.state.image_size;
        if (q[0] >= -0.5 && q[0] <= w - 0.5 && q[1] >= -0.5 && q[1] <= h - 0.5) {
          const n = S.state.names[S.active];
          setPoint(side, n, q[0], q[1]);
          if (S.pts[n].left && S.pts[n].right) S.active = nextMissing();
        }
      } else if (g.mode === "drag") {
        const q = clientToImage(side, e.clientX, e.clientY);
        setPoint(side, g.name, q[0] + g.du, q[1] + g.dv);
      } else if (g.mode === "grab" && g.wasActive) {
        // a click (no drag) on the active point's own marker places it exactly at the click
        const q = clientToImage(side, e.clientX, e.clientY);
        setPoint(side, g.name, q[0], q[1]);
      }                                    // a click on another point's marker only selects it
      g = null;
      redraw();
    });
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      const V = S.views[side], r = c.getBoundingClientRect(), f = Math.pow(1.25, -e.deltaY / 100);
      const x = e.clientX - r.left, y = e.clientY - r.top;
      V.ox = x - (x - V.ox) * f; V.oy = y - (y - V.oy) * f; V.scale *= f; V.fitted = false;
      draw(side);
    }, {passive: false});
  }

  async function save() {
    const r = await fetch("save", POST({points: S.pts}));
    const d = await r.json();
    if (r.ok) { S.dirty = false; status(`saved ${d.file}`); } else { status(`not saved: ${d.error}`); }
    return d;
  }

  async function init() {
    S.state = await (await fetch("state.json" + Q)).json();
    S.pts = JSON.parse(JSON.stringify(S.state.points || {}));
    const bar = document.getElementById("kps");
    S.state.names.forEach((n, k) => {
      const L = S.state.labels[n], b = document.createElement("button");
      b.className = "kp"; b.id = "kp_" + n; b.title = n;
      b.innerHTML = `<span class="dot"></span>${k + 1} ${L.text}<span class="st"></span>`;
      b.querySelector(".dot").style.background = L.color;
      b.addEventListener("click", () => { S.active = k; redraw(); });
      bar.appendChild(b);
    });
    await Promise.all(SIDES.map((side) => new Promise((ok, bad) => {
      const img = new Image();
      img.onload = ok; img.onerror = () => bad(new Error(side + ".png did not load"));
      img.src = side + ".png" + Q;
      S.views[side] = {img: img, scale: 1, ox: 0, oy: 0};
    })));
    SIDES.forEach((side) => { fit(side); attach(side); });
    document.getElementById("save").addEventListener("click", save);
    document.getElementById("fit").addEventListener("click", () => { SIDES.forEach(fit); redraw(); });
    document.getElementById("done").addEventListener("click", async () => {
      if (S.dirty && !confirm("Quit without saving the changes?")) return;
      await fetch("quit", POST({})); status("done: the picker has stopped; close this tab");
    });
    window.addEventListener("resize", () => { SIDES.forEach((s) => { if (S.views[s].fitted) fit(s); }); redraw(); });
    window.addEventListener("keydown", (e) => {
      if (e.key >= "1" && e.key <= String(S.state.names.length)) { S.active = Number(e.key) - 1; redraw(); }
      else if (e.key === "f" || e.key === "F") { SIDES.forEach(fit); redraw(); }
      else if ((e.key === "Delete" || e.key === "Backspace") && S.hover) {
        const p = S.pts[S.state.names[S.active]]; if (p) { delete p[S.hover]; S.dirty = true; redraw(); }
      }
    });
    window.addEventListener("beforeunload", (e) => { if (S.dirty) { e.preventDefault(); e.returnValue = ""; } });
    const first = S.state.names.findIndex((n) => !(S.pts[n] && S.pts[n].left && S.pts[n].right));
    S.active = first < 0 ? 0 : first;
    redraw();
    const E = S.state.epipolar;
    status((S.state.notes || []).concat(E.kind === "pose" ? [] : [E.reason]).join("; ") ||
           `${S.state.capture}: ${E.rig} rig; saving to ${S.state.out}`);
    S.ready = true;
  }
  init().catch((err) => { status("error: " + err.message); console.error(err); });
  return {S, epipolarCurve, imageToClient, clientToImage, save, project, undistort};
})();
</script></body></html>
"""
