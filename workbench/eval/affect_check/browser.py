"""avatar.glb in a standard three.js viewer, in headless Chromium: one PNG per morph target and yaw.

The page is three.js's own ``GLTFLoader`` (npm ``three``, pinned in ``tools/gltf-viewer/``,
served from its ``node_modules`` by a local read-only server on 127.0.0.1), lit the way three.js's
examples light glTF models (``RoomEnvironment`` through a PMREM, no extra lights), white
background, 30° vertical field of view framing 0.22 m at the look-at point (glTF scenes are in
metres; near plane 1 cm). Each morph target is shown alone at weight 1, on every mesh that has
a target of that name. Chromium is driven through the DevTools protocol over
``--remote-debugging-pipe`` with the standard library only.
"""
from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import tempfile
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from workbench.types import StageError

REPO = Path(__file__).resolve().parents[3]          # a source checkout: tools/ is not in the wheel
VIEWER_DIR = REPO / "tools" / "gltf-viewer"
THREE_DIR = VIEWER_DIR / "node_modules" / "three"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-background-networking", "--no-first-run",
                  "--disable-extensions", "--disable-component-update", "--disable-sync")

_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>glTF viewer</title>
<style>body{margin:0;background:#fff}</style>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
                                      "three/addons/": "/three/examples/jsm/"}}</script>
</head><body><canvas id="c" width="__W__" height="__H__"></canvas>
<script type="module">
import * as THREE from 'three';
import {GLTFLoader} from 'three/addons/loaders/GLTFLoader.js';
import {RoomEnvironment} from 'three/addons/environments/RoomEnvironment.js';
const canvas = document.getElementById('c');
const renderer = new THREE.WebGLRenderer({canvas, antialias: true, preserveDrawingBuffer: true});
renderer.setClearColor(0xffffff, 1);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xffffff);
scene.environment = new THREE.PMREMGenerator(renderer).fromScene(new RoomEnvironment(), 0.04).texture;
const camera = new THREE.PerspectiveCamera(30, canvas.width / canvas.height, 0.01, 10);
let model = null, centre = null;
window.viewer = {
  async load(url) {
    if (model) scene.remove(model);
    const gltf = await new GLTFLoader().loadAsync(url);
    model = gltf.scene;
    scene.add(model);
    centre = new THREE.Box3().setFromObject(model).getCenter(new THREE.Vector3());
    const names = new Set();
    model.traverse((o) => { if (o.morphTargetDictionary) Object.keys(o.morphTargetDictionary).forEach((n) => names.add(n)); });
    return [...names];
  },
  shot(target, yawDeg) {
    let hits = 0;
    model.traverse((o) => {
      if (!o.morphTargetInfluences) return;
      o.morphTargetInfluences.fill(0);
      const k = o.morphTargetDictionary[target];
      if (k !== undefined) { o.morphTargetInfluences[k] = 1; hits++; }
    });
    if (target !== null && hits === 0) throw new Error('no morph target ' + target);
    const d = 0.11 / Math.tan(15 * Math.PI / 180), a = yawDeg * Math.PI / 180;
    camera.position.set(centre.x + d * Math.sin(a), centre.y, centre.z + d * Math.cos(a));
    camera.lookAt(centre);
    renderer.render(scene, camera);
    return canvas.toDataURL('image/png');
  },
};
window.viewerReady = true;
</script></body></html>
"""


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def check_viewer_available() -> None:
    """StageError saying what to install when the browser or three.js is missing."""
    if chromium_path() is None:
        raise StageError("viewer", "headless Chromium not found: apt-get install chromium (or --viewers ours)")
    if not (THREE_DIR / "examples" / "jsm" / "loaders" / "GLTFLoader.js").is_file():
        raise StageError("viewer", f"three.js not installed: npm ci --prefix {VIEWER_DIR.relative_to(REPO)} "
                                   "(or --viewers ours)")


class Chromium:
    """A minimal DevTools-protocol client over --remote-debugging-pipe (fds 3 and 4 of the browser)."""

    def __init__(self, profile_dir: Path, width: int = 800, height: int = 800):
        exe = chromium_path()
        if exe is None:
            raise StageError("viewer", "headless Chromium not found: apt-get install chromium")
        r_cmd, w_cmd = os.pipe()
        r_ev, w_ev = os.pipe()

        def child_fds():
            a, b = os.dup(r_cmd), os.dup(w_ev)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, "--remote-debugging-pipe", f"--user-data-dir={profile_dir}",
             f"--window-size={width},{height}", "about:blank"],
            close_fds=False, preexec_fn=child_fds, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(r_cmd)
        os.close(w_ev)
        self.w, self.r = w_cmd, r_ev
        self.buf, self.next_id, self.events = b"", 0, []
        try:
            targets = self.call("Target.getTargets")["targetInfos"]
            page = next(t for t in targets if t["type"] == "page")
            self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
            for domain in ("Page", "Runtime"):
                self.call(f"{domain}.enable", session=True)
        except BaseException:
            self.close()
            raise

    def _read(self, timeout: float) -> dict:
        end = time.monotonic() + timeout
        while b"\0" not in self.buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                raise StageError("viewer", "no answer from headless Chromium")
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise StageError("viewer", "headless Chromium closed its DevTools pipe (crashed?)")
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, session: bool = False, timeout: float = 60, **params):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        while True:
            m = self._read(timeout)
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise StageError("viewer", f"Chromium {method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def evaluate(self, expr: str, timeout: float = 60):
        r = self.call("Runtime.evaluate", session=True, timeout=timeout, expression=expr, returnByValue=True,
                      awaitPromise=True)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            text = (d.get("exception") or {}).get("description") or d.get("text")
            raise StageError("viewer", f"the viewer page failed: {str(text).splitlines()[0]}")
        return r["result"].get("value")

    def wait_for(self, expr: str, timeout: float = 60):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.evaluate(expr):
                return
            time.sleep(0.1)
        raise StageError("viewer", f"the viewer page never got ready ({expr}); console: {self.console()[:3]}")

    def console(self) -> list:
        out = []
        for m in self.events:
            if m.get("method") == "Runtime.exceptionThrown":
                out.append(m["params"]["exceptionDetails"].get("text"))
            if m.get("method") == "Runtime.consoleAPICalled" and m["params"]["type"] in ("error", "warning"):
                out.append(" ".join(str(a.get("value", a.get("description", ""))) for a in m["params"]["args"]))
        return out

    def navigate(self, url: str, ready: str, timeout: float = 60):
        self.call("Page.navigate", session=True, url=url)
        self.wait_for(ready, timeout)

    def close(self):
        try:
            self.call("Browser.close", timeout=5)
        except (StageError, OSError, ValueError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        for fd in (self.w, self.r):
            try:
                os.close(fd)
            except OSError:
                pass


class _Handler(SimpleHTTPRequestHandler):
    """Read-only: the page, three.js and the registered files; Host checked (no DNS rebinding)."""

    def __init__(self, *a, routes: dict, host: list, **kw):
        self.routes, self.host = routes, host
        super().__init__(*a, **kw)

    def log_message(self, *a):
        pass

    def do_GET(self):
        if self.headers.get("Host") != self.host[0]:
            self.send_error(403)
            return
        path = self.path.split("?", 1)[0]
        if path in self.routes:
            body, ctype = self.routes[path]
        elif path.startswith("/three/") and ".." not in path:
            f = THREE_DIR / path[len("/three/"):]
            if not f.is_file():
                self.send_error(404)
                return
            body, ctype = f.read_bytes(), "text/javascript" if f.suffix == ".js" else "application/octet-stream"
        else:
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


class LocalServer:
    """A 127.0.0.1 server of fixed byte routes (``add``) and three.js, in a thread."""

    def __init__(self):
        self.routes: dict = {}
        host = [""]
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), partial(_Handler, routes=self.routes, host=host))
        self.port = self.httpd.server_address[1]
        host[0] = f"127.0.0.1:{self.port}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def add(self, path: str, body: bytes, ctype: str) -> str:
        self.routes[path] = (body, ctype)
        return f"http://127.0.0.1:{self.port}{path}"

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _png_data_url_to_rgb(url: str) -> np.ndarray:
    import cv2

    if not isinstance(url, str) or not url.startswith("data:image/png;base64,"):
        raise StageError("viewer", "the viewer page returned no PNG")
    buf = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class PageInBrowser:
    """A local page server and a headless Chromium with a throw-away profile; closed together."""

    def __init__(self, prefix: str, width: int, height: int):
        self._tmp = tempfile.TemporaryDirectory(prefix=prefix)
        self.server = LocalServer()
        self.browser = None
        try:
            self.browser = Chromium(Path(self._tmp.name) / "profile", width, height)
        except BaseException:
            self.close()
            raise

    def close(self):
        if self.browser is not None:
            self.browser.close()
        self.server.close()
        self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class GltfViewer(PageInBrowser):
    """three.js GLTFLoader in headless Chromium: ``shots(glb_path, targets, yaws)`` -> {(target, yaw): RGB}."""

    def __init__(self, width: int = 480, height: int = 480):
        check_viewer_available()
        super().__init__("affect-viewer-", width + 100, height + 100)
        page = _PAGE.replace("__W__", str(width)).replace("__H__", str(height))
        self.url = self.server.add("/", page.encode(), "text/html; charset=utf-8")

    def shots(self, glb: Path, targets, yaws_deg) -> dict:
        glb = Path(glb)
        url = self.server.add(f"/m{len(self.server.routes)}.glb", glb.read_bytes(), "model/gltf-binary")
        self.browser.navigate(self.url, "window.viewerReady === true")
        names = self.browser.evaluate(f"viewer.load({json.dumps(url)})")
        out = {}
        for t in targets:
            if t is not None and t not in names:
                raise StageError("viewer", f"{glb.name} has no morph target {t!r} (it has {names})")
            for yaw in yaws_deg:
                out[(t, yaw)] = _png_data_url_to_rgb(
                    self.browser.evaluate(f"viewer.shot({json.dumps(t)}, {float(yaw)})"))
        return out



class TelepresenceViewer(PageInBrowser):
    """The project's telepresence receiver page (offline mode) in headless Chromium.

    ``shots(template, face_mm, texture, emotions, yaws)`` encodes the avatar package once and, per
    emotion and yaw, a short stream holding only that frame (the emotion at weight 1, the head
    turned by ``-yaw`` so the camera sees it from ``+yaw``, as the other viewers), and grabs the
    receiver's canvas once it has painted the textured face.
    """

    def __init__(self):
        if chromium_path() is None:
            raise StageError("viewer", "headless Chromium not found: apt-get install chromium (or --viewers ours)")
        super().__init__("affect-telepresence-", 900, 700)

    def shots(self, template, face_mm: np.ndarray, texture_rgb: np.ndarray, emotions, yaws_deg) -> tuple[dict, int]:
        """({(emotion or None, yaw): RGB}, avatar package bytes) of a face in the face frame (template
        axes, mm; ``workbench.telepresence.read_avatar_source``) with its texture."""
        from workbench.affect import library as affect
        from workbench import telepresence as tp

        model = tp.receiver_model(template, affect.load_library(template.variant))
        package = tp.encode_avatar(face_mm, texture_rgb, model, tp.AvatarConfig())
        cfg = tp.StreamConfig()
        out = {}
        for e in emotions:
            w = np.zeros((1, len(tp.EMOTIONS)))
            if e is not None:
                if e not in tp.EMOTIONS:
                    raise StageError("viewer", f"the telepresence stream has no channel {e!r} ({tp.EMOTIONS})")
                w[0, tp.EMOTIONS.index(e)] = 1.0
            for yaw in yaws_deg:
                values = tp.quantize(cfg, np.repeat(w, 4, 0), np.repeat([[-float(yaw), 0.0, 0.0]], 4, 0))
                stream = tp.pack_stream(cfg, tp.encode_frames(cfg, values))
                page = tp.viewer_html(model, live=False, avatar=package, stream=stream)
                url = self.server.add(f"/v{len(self.server.routes)}.html", page.encode(), "text/html; charset=utf-8")
                # status lines are rewritten every 5 paints: 'painted N' with N >= 6 means the face has
                # been painted after the texture's decode had time to finish (it runs on load)
                self.browser.navigate(url, "(() => { const s = document.getElementById('status'); "
                                           "const m = s && /painted\\s+(\\d+)/.exec(s.textContent); "
                                           "return !!m && +m[1] >= 6; })()")
                err = self.browser.evaluate("document.getElementById('status').textContent")
                if "error" in (err or ""):
                    raise StageError("viewer", f"telepresence viewer: {err.split('error', 1)[1].strip()}")
                out[(e, yaw)] = _png_data_url_to_rgb(
                    self.browser.evaluate("document.getElementById('face').toDataURL('image/png')"))
        return out, len(package)

