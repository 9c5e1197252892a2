"""A second photo-trained expression classifier, for choosing the emotions' grades without the reported one.

``measure_affect`` reports the FER2013 mini-Xception (:mod:`.classifier`). Choosing AU grades by the
figure it reports would tune the avatar to that one network, so issue 20's grades were chosen with
this one instead (``workbench/meshes/EMOTIONS.md``, "How the grades were checked"): face-api's
FaceExpressionNet (npm ``@vladmandic/face-api``, MIT; depthwise-separable dense blocks trained on
photographs of real faces; 7 classes), whose weights ship in the npm package. It runs in headless
Chromium on tfjs's CPU backend, from the package pinned in ``tools/face-api/``
(``npm ci --prefix tools/face-api``), served by the same local read-only server as the glTF viewer.
Its input is the colour crop of the same face box the reported classifier sees (the network
resizes it to 112 x 112 itself).
"""
from __future__ import annotations

import base64
import json

import numpy as np

from workbench.types import StageError

from .browser import REPO, PageInBrowser, chromium_path

PACKAGE_DIR = REPO / "tools" / "face-api" / "node_modules" / "@vladmandic" / "face-api"
INSTALL_HINT = "npm ci --prefix tools/face-api"
# the network's class names -> ours (measure.CLASSES)
CLASS_OF = {"neutral": "neutral", "happy": "happy", "sad": "sad", "fearful": "fear", "disgusted": "disgust",
            "angry": "anger", "surprised": "surprise"}
MODEL = "face-api FaceExpressionNet (npm @vladmandic/face-api 1.7.15, tools/face-api), tfjs CPU backend in headless Chromium"

_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>second opinion</title></head><body>
<script type="module">
import * as faceapi from '/face-api/face-api.esm.js';
try {
  await faceapi.tf.setBackend('cpu');
  await faceapi.tf.ready();
  await faceapi.nets.faceExpressionNet.loadFromUri('/face-api-model');
  window.classify = async (url) => {
    const img = new Image();
    img.src = url;
    await img.decode();
    const c = document.createElement('canvas');
    c.width = img.width; c.height = img.height;
    c.getContext('2d').drawImage(img, 0, 0);
    return JSON.stringify(await faceapi.nets.faceExpressionNet.predictExpressions(c));
  };
  window.ready = true;
} catch (e) { window.loadError = String(e); window.ready = true; }
</script></body></html>"""


def check_available() -> None:
    """StageError naming what to install when Chromium or the npm package is missing."""
    if chromium_path() is None:
        raise StageError("second classifier", "headless Chromium not found (Debian: apt-get install chromium)")
    if not (PACKAGE_DIR / "dist" / "face-api.esm.js").is_file():
        raise StageError("second classifier", f"face-api is not installed: {INSTALL_HINT}")


class FaceApiClassifier(PageInBrowser):
    """``classify(rgb_crop) -> {our class: probability}`` (the seven of ``measure.CLASSES``)."""

    def __init__(self):
        check_available()
        super().__init__("affect-second-", 320, 320)
        self.server.add("/face-api/face-api.esm.js", (PACKAGE_DIR / "dist" / "face-api.esm.js").read_bytes(),
                        "text/javascript")
        for f in sorted((PACKAGE_DIR / "model").glob("face_expression_model*")):
            self.server.add(f"/face-api-model/{f.name}", f.read_bytes(),
                            "application/json" if f.suffix == ".json" else "application/octet-stream")
        self.browser.navigate(self.server.add("/", _PAGE.encode(), "text/html; charset=utf-8"), "window.ready === true",
                              timeout=120)
        err = self.browser.evaluate("window.loadError || ''")
        if err:
            raise StageError("second classifier", f"face-api did not load: {err}")

    def classify(self, rgb_crop: np.ndarray) -> dict:
        import cv2

        rgb = np.ascontiguousarray(rgb_crop)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb_crop must be (h, w, 3) uint8; got {rgb.shape} {rgb.dtype}")
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        url = "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()
        raw = json.loads(self.browser.evaluate(f"classify({json.dumps(url)})", timeout=60))
        return {CLASS_OF[k]: float(raw[k]) for k in CLASS_OF}


__all__ = ["FaceApiClassifier", "check_available", "CLASS_OF", "MODEL", "INSTALL_HINT"]
