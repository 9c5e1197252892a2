"""The landmark picker: its server and page, driven in headless Chromium by clicking.

Chromium is driven through the DevTools protocol over ``--remote-debugging-pipe`` (the browser's
fds 3 and 4, NUL-separated JSON), stdlib only: no browser download, no npm. The tests that need
Chromium skip when Debian's ``chromium`` package is not installed.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from workbench import io
from workbench.acquire.landmark_picker import PickerServer, PickerSession, epipolar_model, landmarks_json
from workbench.eval.affect_check.browser import Chromium as DevToolsClient

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # this checkout's code
SAMPLE = REPO / "samples" / "sample_capture" / "capture"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="Debian package 'chromium' is not installed")


@pytest.fixture
def capture(tmp_path):
    """A copy of the sample capture (parallel rig) whose landmarks.json the test may overwrite."""
    d = tmp_path / "capture"
    shutil.copytree(SAMPLE, d)
    return d


def _calibrated_capture(dst: Path) -> tuple[Path, dict]:
    """The sample images with a toed-in, distorting calibrated rig's calib.json."""
    import cv2

    shutil.copytree(SAMPLE, dst)
    R = cv2.Rodrigues(np.array([0.01, -0.07, 0.004]))[0]
    calib = {"image_size": [640, 480], "rig": "calibrated",
             "K_left": [[990.0, 0, 322], [0, 992, 238], [0, 0, 1]], "K_right": [[1003.0, 0, 315], [0, 1001, 244], [0, 0, 1]],
             "dist_left": [-0.14, 0.07, 0.0006, -0.0004, 0.0], "dist_right": [-0.1, 0.03, -0.0003, 0.0005, 0.0],
             "R": R.tolist(), "t": [-96.0, -1.5, 3.0]}
    io.write_json(dst / "calib.json", calib)
    return dst, calib


# ----------------------------------------------------------------------------- server, no browser


def _post(url, obj, token):
    req = urllib.request.Request(url, data=json.dumps(obj).encode(),
                                 headers={"Content-Type": "application/json", "X-Picker-Token": token})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_landmarks_json_validates():
    pts = {n: {"left": [10.25, 20.5], "right": [5.125, 20.5]} for n in io.KEY_POINT_NAMES}
    assert landmarks_json(pts, (640, 480))["points"]["nose_tip"]["left"] == [10.25, 20.5]
    del pts["nose_tip"]["right"]
    with pytest.raises(ValueError, match="nose tip .* right image"):
        landmarks_json(pts, (640, 480))
    pts["nose_tip"]["right"] = [700, 10]
    with pytest.raises(ValueError, match="outside the 640x480"):
        landmarks_json(pts, (640, 480))
    with pytest.raises(ValueError, match="unknown key point"):
        landmarks_json({"chin": {}}, (640, 480))


def test_epipolar_model_by_rig(capture, tmp_path):
    assert epipolar_model(io.read_calibration(capture / "calib.json"))["kind"] == "pose"
    d, _ = _calibrated_capture(tmp_path / "cal")
    assert epipolar_model(io.read_calibration(d / "calib.json"))["rig"] == "calibrated"
    c = json.loads((capture / "calib.json").read_text())
    c = {k: c[k] for k in ("image_size", "K_left", "K_right", "dist_left", "dist_right")} | {"rig": "general"}
    io.write_json(tmp_path / "gen.json", c)
    m = epipolar_model(io.read_calibration(tmp_path / "gen.json"))
    assert m["kind"] == "none" and "general" in m["reason"]


def test_server_state_save_and_errors(capture):
    session = PickerSession.open(capture.parent)                  # the parent of capture/ works too
    server = PickerServer(session, 0)
    import threading

    t = threading.Thread(target=server.serve_until_done, daemon=True)
    t.start()
    try:
        q = f"?token={server.token}"
        with urllib.request.urlopen(server.base_url + "state.json" + q, timeout=10) as r:
            state = json.loads(r.read())
        assert state["names"] == list(io.KEY_POINT_NAMES) and state["image_size"] == [640, 480]
        assert set(state["points"]) == set(io.KEY_POINT_NAMES)     # the existing landmarks.json is loaded
        with urllib.request.urlopen(server.base_url + "left.png" + q, timeout=10) as r:
            assert r.read() == (capture / "left.png").read_bytes()
        pts = json.loads(json.dumps(state["points"]))
        pts["nose_tip"]["left"] = [400.123, 221.987]
        code, body = _post(server.base_url + "save", {"points": pts}, server.token)
        assert code == 200 and body["file"] == "landmarks.json"
        left, right = io.read_landmarks(capture / "landmarks.json", (640, 480))
        assert left[2].tolist() == [400.123, 221.987]
        del pts["left_eye_inner_corner"]
        code, body = _post(server.base_url + "save", {"points": pts}, server.token)
        assert code == 400 and "left eye inner corner" in body["error"]
        code, _ = _post(server.base_url + "quit", {}, server.token)
        assert code == 200
        t.join(5)
        assert not t.is_alive()
    finally:
        server.shutdown()


@pytest.fixture
def running(capture):
    """A picker server on a copy of the sample capture, with short timeouts; yields the server."""
    import threading

    server = PickerServer(PickerSession.open(capture), 0, read_timeout_s=1.0, deadline_s=2.0, max_connections=4)
    t = threading.Thread(target=server.serve_until_done, daemon=True)
    t.start()
    yield server
    server.shutdown()
    t.join(5)


def _raw(port: int, head: str, body: bytes = b"", timeout: float = 3.0) -> tuple[int | None, float, bytes]:
    """Send a request head (and ``body``, after the answer came or not); (status, seconds to answer, reply)."""
    import socket

    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    t0 = time.monotonic()
    s.sendall(head.encode("latin-1"))
    reply = b""
    try:
        while b"\r\n\r\n" not in reply:
            chunk = s.recv(65536)
            if not chunk:
                break
            reply += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    took = time.monotonic() - t0
    if body:
        try:
            s.sendall(body)
        except OSError:
            pass
    s.close()
    status = int(reply.split(b" ", 2)[1]) if reply.startswith(b"HTTP/") else None
    return status, took, reply


def _save_head(server, *, origin=None, ctype="application/json", token="own", length="auto", body=b"", extra=""):
    p = server.port
    lines = ["POST /save HTTP/1.1", f"Host: 127.0.0.1:{p}"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    if ctype is not None:
        lines.append(f"Content-Type: {ctype}")
    if token is not None:
        lines.append(f"X-Picker-Token: {server.token if token == 'own' else token}")
    if length is not None:
        lines.append(f"Content-Length: {len(body) if length == 'auto' else length}")
    return "\r\n".join(lines) + "\r\n" + extra + "\r\n"


def test_cross_origin_and_tokenless_posts_are_refused_and_write_nothing(running, capture):
    server = running
    before = (capture / "landmarks.json").read_bytes()
    pts = json.loads(before)["points"]
    pts["nose_tip"]["left"] = [1.0, 1.0]
    body = json.dumps({"points": pts}).encode()
    own = f"http://127.0.0.1:{server.port}"
    cases = {
        "cross-site form, text/plain, no token": (dict(origin="https://evil.example", ctype="text/plain", token=None), 403),
        "cross-site with a guessed token": (dict(origin="https://evil.example", token="guess"), 403),
        "foreign origin with the token": (dict(origin="null"), 403),
        "own origin without the token": (dict(origin=own, token=None), 403),
        "own origin, text/plain": (dict(origin=own, ctype="text/plain"), 415),
        "own origin, no Content-Type": (dict(origin=own, ctype=None), 415),
    }
    for name, (kw, want) in cases.items():
        status, _, _ = _raw(server.port, _save_head(server, body=body, **kw), body)
        assert status == want, name
        assert (capture / "landmarks.json").read_bytes() == before, name
    status, _, _ = _raw(server.port, f"POST /quit HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nOrigin: https://evil.example"
                                     f"\r\nContent-Type: text/plain\r\nContent-Length: 0\r\n\r\n")
    assert status == 403 and not server.done.is_set()
    # DNS rebinding: a foreign Host gets nothing, GETs need the token too
    status, _, reply = _raw(server.port, f"GET /?token={server.token} HTTP/1.1\r\nHost: evil.example:{server.port}\r\n\r\n")
    assert status == 421 and b"<html" not in reply
    status, _, reply = _raw(server.port, f"GET /left.png HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n\r\n")
    assert status == 403 and b"PNG" not in reply
    status, _, _ = _raw(server.port, f"GET /favicon.ico HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n\r\n")
    assert status == 204
    # the page's own request is saved
    status, _, _ = _raw(server.port, _save_head(server, origin=own, body=body) + body.decode())
    assert status == 200 and io.read_landmarks(capture / "landmarks.json", (640, 480))[0][2].tolist() == [1.0, 1.0]


@pytest.mark.parametrize("length, want", [("-1", 400), ("abc", 400), (None, 411), (str(10 ** 9), 413), ("1e3", 400),
                                          ("+5", 400), ("0x10", 400)])
def test_bad_content_length_is_answered_at_once_before_the_body(running, capture, length, want):
    before = (capture / "landmarks.json").read_bytes()
    head = _save_head(running, origin=f"http://127.0.0.1:{running.port}", length=length)
    status, took, _ = _raw(running.port, head, b"x" * (1 << 20))      # the body only after the answer
    assert status == want and took < 0.5, (status, took)
    assert (capture / "landmarks.json").read_bytes() == before
    code, _ = _post(running.base_url + "save", json.loads(before), running.token)   # still serving
    assert code == 200


def test_slowloris_and_connection_limit(running):
    import socket

    p = running.port
    held = [socket.create_connection(("127.0.0.1", p)) for _ in range(4)]   # the limit, trickling bytes
    t0 = time.monotonic()
    for s in held:
        s.sendall(b"GET / HTTP/1.1\r\n")
    time.sleep(0.2)
    extra = socket.create_connection(("127.0.0.1", p), timeout=3)
    assert extra.recv(10) == b""                                  # over the limit: closed at once
    closed_after = []
    for s in held:                                  # a byte every ~0.2 s each: under the 1 s read timeout
        s.settimeout(0.05)
    while len(closed_after) < len(held) and time.monotonic() - t0 < 6:
        for i, s in enumerate(held):
            if s is None:
                continue
            try:
                s.sendall(b"X")
                if s.recv(10) == b"":
                    raise ConnectionResetError
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                closed_after.append(time.monotonic() - t0)
                s.close()
                held[i] = None
    assert len(closed_after) == 4 and 1.8 < min(closed_after) and max(closed_after) < 4.0, closed_after  # the 2 s deadline
    with urllib.request.urlopen(running.url, timeout=5) as r:    # a real request works afterwards
        assert r.status == 200 and b"X-Picker-Token" in r.read()
    assert running.httpd.refused >= 1


def test_pipeline_bad_capture_is_a_clear_error(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "pipelines" / "pick_landmarks.py"), str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr
    d = tmp_path / "cap"
    shutil.copytree(SAMPLE, d)
    (d / "right.png").unlink()
    r = subprocess.run([sys.executable, str(REPO / "pipelines" / "pick_landmarks.py"), str(d)],
                       capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 2 and "right.png" in r.stderr and "Traceback" not in r.stderr


# ----------------------------------------------------------------------------- headless Chromium


class Chromium(DevToolsClient):
    """The project's DevTools-pipe client (workbench.eval.affect_check.browser), plus mouse input."""

    def __init__(self, tmp: Path):
        super().__init__(tmp / "chromium-profile", width=1400, height=800)

    def mouse(self, kind: str, x: float, y: float, buttons: int = 1):
        self.call("Input.dispatchMouseEvent", session=True, type=kind, x=x, y=y, button="left",
                  buttons=buttons, clickCount=1)

    def click(self, x: float, y: float):
        self.mouse("mouseMoved", x, y, 0)
        self.mouse("mousePressed", x, y)
        self.mouse("mouseReleased", x, y, 0)

    def errors(self) -> list:
        """The page's exceptions and console errors (warnings are not errors)."""
        out = []
        for m in self.events:
            if m.get("method") == "Runtime.exceptionThrown":
                out.append(m["params"]["exceptionDetails"].get("text"))
            if m.get("method") == "Runtime.consoleAPICalled" and m["params"]["type"] == "error":
                out.append(str(m["params"]["args"]))
        return out


@pytest.fixture
def picker(tmp_path):
    """Start pipelines/pick_landmarks.py on a capture; yields (start(capture) -> url)."""
    procs = []

    def start(capture: Path) -> str:
        p = subprocess.Popen([sys.executable, str(REPO / "pipelines" / "pick_landmarks.py"), str(capture)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        procs.append(p)
        line = p.stdout.readline()
        assert "http://127.0.0.1:" in line, line + p.stderr.read()
        return line.split("open ", 1)[1].split(" ", 1)[0]

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
            p.wait(10)


@pytest.fixture
def browser(tmp_path):
    b = Chromium(tmp_path)
    yield b
    b.close()


def _open(browser, url):
    browser.call("Page.navigate", session=True, url=url)
    browser.wait_for("typeof picker !== 'undefined' && picker.S.ready === true")


@needs_chromium
@pytest.mark.timeout(180)
def test_click_ten_points_and_save(capture, picker, browser):
    (capture / "landmarks.json").unlink()                        # start with nothing placed
    url = picker(capture)
    _open(browser, url)
    rng = np.random.default_rng(7)
    names = list(io.KEY_POINT_NAMES)
    want = {n: {"left": [float(x) for x in rng.uniform([40, 40], [600, 440]).round(3)],
                "right": [float(x) for x in rng.uniform([40, 40], [600, 440]).round(3)]} for n in names}
    for k, n in enumerate(names):                                # select the point, click it in both views
        browser.evaluate(f"document.getElementById('kp_{n}').click()")
        for side in ("left", "right"):
            x, y = browser.evaluate(f"picker.imageToClient('{side}', {want[n][side][0]}, {want[n][side][1]})")
            browser.click(x, y)
    assert browser.evaluate("document.getElementById('save').disabled") is False
    x, y = browser.evaluate("(() => { const r = document.getElementById('save').getBoundingClientRect();"
                            " return [r.left + r.width / 2, r.top + r.height / 2]; })()")
    browser.click(x, y)
    browser.wait_for("document.getElementById('status').textContent.startsWith('saved')")
    left, right = io.read_landmarks(capture / "landmarks.json", (640, 480))
    for i, n in enumerate(names):
        assert np.linalg.norm(left[i] - want[n]["left"]) < 0.5, (n, left[i], want[n]["left"])
        assert np.linalg.norm(right[i] - want[n]["right"]) < 0.5, (n, right[i], want[n]["right"])
    assert not browser.errors()


@needs_chromium
@pytest.mark.timeout(180)
def test_drag_an_existing_guess(capture, picker, browser):
    before_l, before_r = io.read_landmarks(capture / "landmarks.json", (640, 480))
    url = picker(capture)
    _open(browser, url)
    x0, y0 = browser.evaluate(f"picker.imageToClient('right', {before_r[2][0]}, {before_r[2][1]})")
    target = [before_r[2][0] + 6.4, before_r[2][1] - 3.7]
    x1, y1 = browser.evaluate(f"picker.imageToClient('right', {target[0]}, {target[1]})")
    browser.mouse("mouseMoved", x0, y0, 0)
    browser.mouse("mousePressed", x0, y0)
    for s in np.linspace(0, 1, 6)[1:]:
        browser.mouse("mouseMoved", x0 + s * (x1 - x0), y0 + s * (y1 - y0))
    browser.mouse("mouseReleased", x1, y1, 0)
    assert np.linalg.norm(np.array(browser.evaluate("picker.S.pts.nose_tip.right")) - target) < 0.5
    # a click near the active point's own marker puts it exactly there
    target = [target[0] + 1.83, target[1] + 2.41]
    browser.click(*browser.evaluate(f"picker.imageToClient('right', {target[0]}, {target[1]})"))
    browser.evaluate("picker.save()")
    left, right = io.read_landmarks(capture / "landmarks.json", (640, 480))
    assert np.linalg.norm(right[2] - target) < 0.5                   # nose tip moved where it was dropped
    assert np.abs(np.delete(right, 2, 0) - np.delete(before_r, 2, 0)).max() < 1e-3 and np.abs(left - before_l).max() < 1e-3
    assert not browser.errors()


@needs_chromium
@pytest.mark.timeout(180)
def test_epipolar_curve_passes_through_the_true_match(tmp_path, picker, browser):
    """Calibrated, distorting, toed-in rig: the curve of a left point passes within 0.1 px of its match."""
    import cv2

    d, calib = _calibrated_capture(tmp_path / "cal")
    url = picker(d)
    _open(browser, url)
    K_l, K_r = np.array(calib["K_left"]), np.array(calib["K_right"])
    R, t = np.array(calib["R"]), np.array(calib["t"])
    for X in ([-30.0, 20.0, 600.0], [45.0, -35.0, 450.0], [5.0, 60.0, 900.0]):
        X = np.array(X)
        ul = cv2.projectPoints(X[None], np.zeros(3), np.zeros(3), K_l, np.array(calib["dist_left"]))[0].ravel()
        ur = cv2.projectPoints((R @ X + t)[None], np.zeros(3), np.zeros(3), K_r, np.array(calib["dist_right"]))[0].ravel()
        curve = np.array(browser.evaluate(f"picker.epipolarCurve('left', {ul[0]}, {ul[1]})"))
        seg_a, seg_b = curve[:-1], curve[1:]
        ab = seg_b - seg_a
        s = np.clip(((ur - seg_a) * ab).sum(1) / np.maximum((ab ** 2).sum(1), 1e-12), 0, 1)
        dist = np.linalg.norm(seg_a + s[:, None] * ab - ur, axis=1).min()
        assert dist < 0.1, (X, dist)
        back = np.array(browser.evaluate(f"picker.epipolarCurve('right', {ur[0]}, {ur[1]})"))
        assert np.linalg.norm(back - ul, axis=1).min() < 1.0
    # a parallel rig without distortion: the curve is the image row
    url = picker(SAMPLE.parent / "capture")
    _open(browser, url)
    curve = np.array(browser.evaluate("picker.epipolarCurve('left', 300.25, 211.75)"))
    assert np.abs(curve[:, 1] - 211.75).max() < 1e-6 and curve[:, 0].min() < 0 < 300 < curve[:, 0].max()
    assert not browser.errors()
