"""The five key points without typing: MediaPipe's face mesh in both views, matched between them.

The template *is* MediaPipe's canonical face (vertex i = Face Mesh landmark i), so the
detector's 468 landmarks name the template's key points directly (``Template.key_points``:
right/left mouth corner 61/291, nose tip 4, right/left inner eye corner 133/362; subject's
sides). A detector places each view's points on its own, a few pixels off the true feature
(definition and estimation error, ~3-4 px at 640x480 on the dev sets); stereo, however, needs
the two views' points to be one surface point: a disparity error of 1 px is ~4 mm of depth at
650 mm with a 97 mm baseline. :func:`detect_key_points` therefore

1. runs the face mesh on each raw image (``mediapipe`` 0.10.14, ``mp.solutions.face_mesh``,
   whose model ships inside the wheel: no download, works offline);
2. maps both meshes into the capture's working geometry (:mod:`workbench.stereo.working`:
   undistorted, and rectified on ``calibrated`` rigs, so that rows are equal on parallel and
   calibrated rigs);
3. ``refine="stereo"``: matches each key point's left patch into the right view and back by
   NCC of affinely warped patches (the local affine from the two meshes around the point),
   a search along the row on rectified rigs and in 2-D on general ones, then sub-pixel
   Gauss-Newton (:func:`workbench.stereo.affine.refine_affine`); the left point becomes the mean of
   the left detection and the back-match of the right one, and the right point its match.
   The in-plane error of the two detections is averaged and the disparity comes from the
   images, not from two independent guesses.

Optional dependency: ``pip install 'workbench[auto]'`` (see :data:`EXTRA_HINT`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench import _checks
from workbench.io import KEY_POINT_NAMES
from workbench.types import StageError

__all__ = ["EXTRA_HINT", "REFINE_METHODS", "AutoLandmarksConfig", "AutoLandmarks", "detect_face_mesh", "detector_name",
           "detect_key_points", "read_capture_auto", "landmarks_json", "overlay_image"]

EXTRA_HINT = "pip install 'workbench[auto]'  (or, in a checkout: pip install '.[auto]')"
REFINE_METHODS = ("none", "stereo")
MEDIAPIPE_VERSION = "0.10.14"  # the pin of the ``auto`` extra: the last face-mesh wheel without a numpy<2 pin


@dataclass(frozen=True)
class AutoLandmarksConfig:
    """Settings of :func:`detect_key_points`.

    refine          : "stereo" (match the points between the views) or "none" (MediaPipe's
                      points as they come)
    window_px       : W of the W x W NCC patch in working pixels (1.55 px per face mm: 15 px
                      ~ 10 mm, a mouth corner with lip and skin around it); odd
    search_px       : half-width of the search around the mesh's prediction, working px
                      (MediaPipe's two views disagree by up to ~5 px here)
    neighbours      : mesh landmarks for each local affine left -> right
    min_ncc         : a match correlating less keeps MediaPipe's own points for that key point
                      (a low-texture patch: the match would be a guess)
    min_detection_confidence : MediaPipe's face-detector threshold
    """

    refine: str = "stereo"
    window_px: int = 15
    search_px: int = 6
    neighbours: int = 16
    min_ncc: float = 0.5
    min_detection_confidence: float = 0.5

    def __post_init__(self):
        _checks.check_choice(self.refine, "refine", REFINE_METHODS)
        if not isinstance(self.window_px, int) or self.window_px < 5 or self.window_px % 2 == 0:
            raise ValueError(f"window_px must be an odd integer >= 5; got {self.window_px!r}")
        if not isinstance(self.search_px, int) or not 1 <= self.search_px <= 40:
            raise ValueError(f"search_px must be an integer in [1, 40]; got {self.search_px!r}")
        if not isinstance(self.neighbours, int) or self.neighbours < 4:
            raise ValueError(f"neighbours must be an integer >= 4; got {self.neighbours!r}")
        if not -1.0 <= self.min_ncc <= 1.0:
            raise ValueError(f"min_ncc must lie in [-1, 1]; got {self.min_ncc}")
        if not 0.0 < self.min_detection_confidence < 1.0:
            raise ValueError(f"min_detection_confidence must lie in (0, 1); got {self.min_detection_confidence}")


@dataclass(frozen=True, eq=False)
class AutoLandmarks:
    """The five key points found in both views.

    left_px, right_px        : (5, 2) float64, raw (distorted) pixels, order io.KEY_POINT_NAMES
    mesh_left_px, mesh_right_px : (468, 2) float64, MediaPipe's landmarks, raw pixels
    ncc                      : (5,) float64, correlation of the final match (nan: not refined)
    refined                  : (5,) bool, the stereo match was used (else MediaPipe's points)
    detector                 : e.g. "mediapipe 0.10.14 face_mesh (468 landmarks)"
    refine                   : the config's refine method
    """

    left_px: np.ndarray
    right_px: np.ndarray
    mesh_left_px: np.ndarray
    mesh_right_px: np.ndarray
    ncc: np.ndarray
    refined: np.ndarray
    detector: str
    refine: str

    def __post_init__(self):
        _checks.set_readonly(self, "left_px", (5, 2))
        _checks.set_readonly(self, "right_px", (5, 2))
        _checks.set_readonly(self, "mesh_left_px", (-1, 2))
        _checks.set_readonly(self, "mesh_right_px", (len(self.mesh_left_px), 2))
        object.__setattr__(self, "ncc", np.array(self.ncc, np.float64).reshape(5))
        self.ncc.setflags(write=False)
        _checks.set_readonly(self, "refined", (5,), bool)


def mediapipe_module():
    try:
        import mediapipe as mp
        from mediapipe.python.solutions import face_mesh
    except ImportError as exc:
        raise ImportError(f"automatic landmarks need MediaPipe's face mesh, an optional extra: {EXTRA_HINT}; "
                          f"or click the points with `python pipelines/pick_landmarks.py CAPTURE` ({exc})") from exc
    return mp, face_mesh


def detector_name() -> str:
    """``"mediapipe X face_mesh (468 landmarks)"``; ImportError naming the extra when missing."""
    mp, _ = mediapipe_module()
    return f"mediapipe {mp.__version__} face_mesh (468 landmarks)"


class LandmarkDetector:
    """MediaPipe's face mesh, on video frames (tracking mode) or single images (``static``):
    ``__call__(bgr)`` -> (468, 2) raw px, integer = pixel centre, or None without a face."""

    def __init__(self, static: bool = False, min_detection_confidence: float = 0.5,
                 min_tracking_confidence: float = 0.5):
        import warnings

        _, face_mesh = mediapipe_module()
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*GetPrototype", category=UserWarning)
            self._fm = face_mesh.FaceMesh(static_image_mode=static, max_num_faces=1, refine_landmarks=False,
                                          min_detection_confidence=min_detection_confidence,
                                          min_tracking_confidence=min_tracking_confidence)

    def __call__(self, bgr) -> np.ndarray | None:
        import warnings

        import cv2

        img = np.asarray(bgr)
        h, w = img.shape[:2]
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*GetPrototype", category=UserWarning)
            res = self._fm.process(cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2RGB))
        if not res.multi_face_landmarks:
            return None
        lm = res.multi_face_landmarks[0].landmark
        return np.array([[p.x * w - 0.5, p.y * h - 0.5] for p in lm], np.float64)

    def close(self) -> None:
        self._fm.close()


def face_oval() -> np.ndarray:
    """Indices of MediaPipe's face-oval landmarks (the silhouette, which slides over the surface as
    the head turns)."""
    _, face_mesh = mediapipe_module()
    return np.array(sorted({a for e in face_mesh.FACEMESH_FACE_OVAL for a in e}), np.int64)


def detect_face_mesh(rgb: np.ndarray, name: str = "image", min_detection_confidence: float = 0.5) -> np.ndarray:
    """MediaPipe's 468 face-mesh landmarks of one image, in pixels.

    Parameters
    ----------
    rgb : (h, w, 3) uint8 RGB, the raw image
    name : how errors name the image (e.g. its path)

    Returns
    -------
    (468, 2) float64, (u, v) px with integer = pixel centre (MediaPipe's normalised x * w - 0.5)

    Raises
    ------
    ImportError   mediapipe is not installed (the message names the extra)
    StageError    no face is found in the image (the message names it)
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"rgb must be an (h, w, 3) uint8 image; got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    det = LandmarkDetector(static=True, min_detection_confidence=min_detection_confidence)
    try:
        lm = det(img[:, :, ::-1])
    finally:
        det.close()
    if lm is None:
        raise StageError("landmarks", f"{name}: MediaPipe's face mesh found no face in this {w}x{h} image "
                         f"(detection confidence >= {min_detection_confidence}); place the five points by hand: "
                         "python pipelines/pick_landmarks.py CAPTURE")
    return lm


def _key_indices() -> np.ndarray:
    from workbench.template import load_template

    kp = load_template("full").key_points
    return np.array([kp[n] for n in KEY_POINT_NAMES], np.int64)


def _match(gray_a, gray_b, p_a, mesh_a, mesh_b, rectified, config):
    """Best match in view b of point p_a of view a: (p_b (2,), ncc) by warped-patch NCC search
    around the meshes' local-affine prediction, then sub-pixel refinement."""
    from workbench.stereo.affine import predict_right, refine_affine, warped_ncc

    q = p_a[None]
    pred, M, _ = predict_right(q, mesh_a, mesh_b, k=config.neighbours)
    s = config.search_px
    offs = np.arange(-s, s + 1, dtype=np.float64)
    if rectified:
        cand = np.stack([pred[0, 0] + offs, np.full_like(offs, p_a[1])], axis=1)  # (k, 2): along the row
    else:
        du, dv = np.meshgrid(offs, offs)
        cand = pred[0] + np.stack([du.ravel(), dv.ravel()], axis=1)
    c = warped_ncc(gray_a, gray_b, q, cand[:, None, :], M, config.window_px)[:, 0]  # (k,)
    best = cand[int(np.argmax(c))]
    ref, ncc = refine_affine(gray_a, gray_b, q, best[None], M, rectified, window_px=config.window_px,
                             max_shift_px=1.5)
    return ref[0], float(ncc[0])


def detect_key_points(left_rgb: np.ndarray, right_rgb: np.ndarray, calib, config: AutoLandmarksConfig | None = None,
                      names: tuple[str, str] = ("left image", "right image")) -> AutoLandmarks:
    """The five key points in both views of a stereo pair (see the module docstring).

    Parameters
    ----------
    left_rgb, right_rgb : (h, w, 3) uint8 RGB raw images
    calib : workbench.io.Calibration
    config : AutoLandmarksConfig
    names : how errors name the two images (e.g. their paths)

    Returns
    -------
    AutoLandmarks (raw pixels, order io.KEY_POINT_NAMES)

    Raises
    ------
    ImportError   mediapipe is missing (names the extra)
    StageError    no face in one of the images (names it), or the two meshes do not fit one face
    """
    import cv2

    from workbench import io
    from workbench.template import load_template
    from workbench.stereo.working import make_working_pair

    config = config or AutoLandmarksConfig()
    detector = detector_name()
    mesh_l = detect_face_mesh(left_rgb, names[0], config.min_detection_confidence)
    mesh_r = detect_face_mesh(right_rgb, names[1], config.min_detection_confidence)
    kv = _key_indices()
    lm_l, lm_r = mesh_l[kv], mesh_r[kv]
    w, h = calib.image_size_px
    lo, hi = np.array([-0.5, -0.5]), np.array([w - 0.5, h - 0.5])
    lm_l, lm_r = np.clip(lm_l, lo, hi), np.clip(lm_r, lo, hi)
    nan5 = np.full(5, np.nan)
    if config.refine == "none":
        return AutoLandmarks(lm_l, lm_r, mesh_l, mesh_r, nan5, np.zeros(5, bool), detector, config.refine)

    capture = io.Capture(Path("."), left_rgb, right_rgb, calib, lm_l, lm_r)
    wp = make_working_pair(capture, load_template("full"))  # StageError when the meshes fit no face
    rectified = wp.rig == "parallel"
    ml, mr = wp.left.from_raw(mesh_l), wp.right.from_raw(mesh_r)  # (468, 2) working px
    gl = cv2.cvtColor(wp.left.rgb, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(wp.right.rgb, cv2.COLOR_RGB2GRAY)
    out_l, out_r = ml[kv].copy(), mr[kv].copy()
    ncc, used = nan5.copy(), np.zeros(5, bool)
    for i, v in enumerate(kv):
        pl0, pr0 = ml[v], mr[v]
        pl_back, c_back = _match(gr, gl, pr0, mr, ml, rectified, config)  # right detection seen in the left
        pl = 0.5 * (pl0 + pl_back)
        pr, c = _match(gl, gr, pl, ml, mr, rectified, config)
        if rectified:
            pr[1] = pl[1]
        if min(c, c_back) >= config.min_ncc:
            out_l[i], out_r[i], ncc[i], used[i] = pl, pr, c, True
        else:
            ncc[i] = c
            if rectified:  # at least the row constraint
                out_l[i, 1] = out_r[i, 1] = 0.5 * (pl0[1] + pr0[1])
    raw_l = np.clip(wp.left.to_raw(out_l), lo, hi)
    raw_r = np.clip(wp.right.to_raw(out_r), lo, hi)
    return AutoLandmarks(raw_l, raw_r, mesh_l, mesh_r, ncc, used, detector, config.refine)


def read_capture_auto(capture_dir: Path, config: AutoLandmarksConfig | None = None):
    """Read a capture folder without ``landmarks.json`` (or ignoring it) and detect the key points.

    Returns ``(io.Capture with the detected points, AutoLandmarks)``; CaptureError for a
    missing or malformed calib.json / image, StageError naming the image when no face is found.
    """
    from workbench import io

    capture_dir = Path(capture_dir)
    if not capture_dir.is_dir():
        raise io.CaptureError(f"{capture_dir}: capture folder does not exist")
    if not (capture_dir / "calib.json").exists() and (capture_dir / "capture").is_dir():
        capture_dir = capture_dir / "capture"
    calib = io.read_calibration(capture_dir / "calib.json")
    left = io.read_image_rgb(capture_dir / "left.png")
    right = io.read_image_rgb(capture_dir / "right.png")
    w, h = calib.image_size_px
    for name, img in (("left.png", left), ("right.png", right)):
        if img.shape[:2] != (h, w):
            raise io.CaptureError(f"{capture_dir / name}: image is {img.shape[1]}x{img.shape[0]} but calib.json "
                                  f"image_size is {w}x{h}")
    auto = detect_key_points(left, right, calib, config, (str(capture_dir / "left.png"), str(capture_dir / "right.png")))
    return io.Capture(capture_dir, left, right, calib, auto.left_px, auto.right_px), auto


def landmarks_json(auto: AutoLandmarks, config: AutoLandmarksConfig | None = None) -> dict:
    """The ``landmarks.json`` document of detected points (capture format, plus how they were found)."""
    config = config or AutoLandmarksConfig()
    pts = {name: {"left": [round(float(x), 3) for x in auto.left_px[i]],
                  "right": [round(float(x), 3) for x in auto.right_px[i]]}
           for i, name in enumerate(KEY_POINT_NAMES)}
    return {
        "units": "px",
        "pixel_convention": "integer (u, v) is a pixel centre; u right (column), v down (row)",
        "sides": "subject's own left/right (the subject's right appears on the image's left)",
        "points": pts,
        "source": {
            "method": "automatic",
            "detector": auto.detector,
            "refine": auto.refine,
            "stereo_matched": {n: bool(auto.refined[i]) for i, n in enumerate(KEY_POINT_NAMES)},
            "ncc": {n: (None if not np.isfinite(auto.ncc[i]) else round(float(auto.ncc[i]), 4))
                    for i, n in enumerate(KEY_POINT_NAMES)},
            "config": dataclasses.asdict(config),
            "note": "check these points (e.g. python pipelines/pick_landmarks.py CAPTURE) and correct any that "
                    "missed; the reconstruction reads a capture's own landmarks.json first",
        },
    }


KEY_POINT_COLOURS_RGB = ((230, 60, 60), (60, 120, 230), (240, 200, 40), (230, 60, 230), (60, 200, 120))
KEY_POINT_SHORT = ("RM", "LM", "N", "RE", "LE")  # subject's right/left mouth corner, nose tip, right/left eye


def overlay_image(left_rgb: np.ndarray, right_rgb: np.ndarray, auto: AutoLandmarks, height_px: int = 360) -> np.ndarray:
    """Both views cropped to the face, side by side, with MediaPipe's mesh (grey dots) and the
    five key points (coloured crosses, labelled RM LM N RE LE: subject's right/left mouth corner,
    nose tip, right/left inner eye corner), for a person to check the detection.

    Returns (height_px, w, 3) uint8 RGB.
    """
    import cv2

    if not isinstance(height_px, int) or height_px < 64:
        raise ValueError(f"height_px must be an integer >= 64; got {height_px!r}")
    tiles = []
    for img, mesh, pts in ((left_rgb, auto.mesh_left_px, auto.left_px), (right_rgb, auto.mesh_right_px, auto.right_px)):
        img = np.asarray(img)
        h, w = img.shape[:2]
        lo, hi = mesh.min(0), mesh.max(0)
        c, half = (lo + hi) / 2, 0.65 * max(hi - lo)  # (2,), a square around the face with a margin
        x0, y0 = int(max(c[0] - half, 0)), int(max(c[1] - half, 0))
        x1, y1 = int(min(c[0] + half, w)), int(min(c[1] + half, h))
        s = height_px / max(y1 - y0, 1)
        tile = cv2.resize(np.ascontiguousarray(img[y0:y1, x0:x1]), (max(int(round((x1 - x0) * s)), 1), height_px),
                          interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        to = lambda uv: (np.asarray(uv) - [x0, y0] + 0.5) * s - 0.5  # noqa: E731  pixel-centre convention
        for u, v in to(mesh):
            cv2.circle(tile, (int(round(u)), int(round(v))), 1, (200, 200, 200), -1, cv2.LINE_AA)
        for (u, v), col, lab in zip(to(pts), KEY_POINT_COLOURS_RGB, KEY_POINT_SHORT):
            p = (int(round(u)), int(round(v)))
            cv2.drawMarker(tile, p, (0, 0, 0), cv2.MARKER_CROSS, 15, 4, cv2.LINE_AA)
            cv2.drawMarker(tile, p, col, cv2.MARKER_CROSS, 13, 2, cv2.LINE_AA)
            cv2.putText(tile, lab, (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(tile, lab, (p[0] + 6, p[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
        tiles.append(tile)
    gap = np.full((height_px, 8, 3), 255, np.uint8)
    return np.concatenate([tiles[0], gap, tiles[1]], axis=1)
