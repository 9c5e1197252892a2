"""Every file read and write of the capture format; units and index base are fixed here.

The capture folder format is that of the stereo dev set (``capture/`` only; ground truth in
``gt/`` is read by :mod:`workbench.eval.evaluation` alone):

- ``left.png``, ``right.png``: 8-bit RGB images of equal size;
- ``calib.json``: ``image_size`` [w, h], ``K_left``, ``K_right`` (3x3, px), ``dist_left``,
  ``dist_right`` (OpenCV [k1, k2, p1, p2, k3]; images and clicks are raw, distorted pixels),
  ``rig`` ("parallel" | "calibrated" | "general"); parallel (rectified: R = I, t = (-B, 0, 0))
  and calibrated (any known pose) rigs give ``R``, ``t`` (mm) with ``X_right = R X_left + t`` and
  optionally ``baseline_mm``; a general rig (pose unknown) may give ``baseline_mm``, the
  distance the camera moved, which makes its reconstruction metric;
- ``landmarks.json``: ``points`` maps each of :data:`KEY_POINT_NAMES` to
  ``{"left": [u, v], "right": [u, v]}`` in pixels (integer = pixel centre; subject's sides).

All 3-D quantities are millimetres in the OpenCV camera frame (x right, y down, z forward).
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _checks

KEY_POINT_NAMES = (
    "right_mouth_corner",
    "left_mouth_corner",
    "nose_tip",
    "right_eye_inner_corner",
    "left_eye_inner_corner",
)
RIG_TYPES = ("parallel", "calibrated", "general")


MAX_JSON_BYTES = 1 << 20         # calib.json / landmarks.json / params.json are a few kB
MAX_JSON_DEPTH = 32              # the capture format nests 4 deep; deeper is not a capture
MAX_IMAGE_PIXELS = 40_000_000    # 40 MP (7296x5472): its time and peak memory are in docs/PERFORMANCE.md
                                 # (the bake reads full-size views)
MAX_IMAGE_BYTES = 256 << 20
MIN_IMAGE_SIDE_PX = 32           # a face needs some pixels; smaller images cannot hold one


class CaptureError(ValueError):
    """A capture (or other input) file is missing or malformed.

    The message names the file, the field and what was expected; ``file`` and ``field`` carry
    the same for error.json (None when not known). Without ``file``, the message's leading
    ``PATH:`` is taken as the file.
    """

    def __init__(self, message: str, file=None, field: str | None = None):
        super().__init__(message)
        if file is None and ": " in message:
            head = message.split(": ", 1)[0]
            if "/" in head or re.search(r"\.(json|png|jpe?g|ply|obj)$", head):
                file = head
        if field is None and (m := re.search(r"'([A-Za-z_][\w.]*)'", message)):
            field = m.group(1)
        self.file = None if file is None else str(file)
        self.field = field


def check_input_file(path: Path, what: str = "a file") -> Path:
    """``path`` as a readable regular file, or CaptureError naming a missing file, a directory
    or a symlink loop."""
    path = Path(path)
    if path.is_symlink():
        try:
            path.resolve(strict=True)
        except (OSError, RuntimeError):
            raise CaptureError(f"{path}: symlink loop or dangling symlink (expected {what})", file=path) from None
    if path.is_dir():
        raise CaptureError(f"{path}: is a directory (expected {what})", file=path)
    if not path.exists():
        raise CaptureError(f"{path}: {what.split(' ', 1)[1]} is missing", file=path)
    if not path.is_file():
        raise CaptureError(f"{path}: not a regular file (expected {what})", file=path)
    return path


def _json_depth(text: str) -> int:
    """Deepest [ / { nesting of JSON text, strings ignored (no recursion)."""
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text)
    b = np.frombuffer(bare.encode("utf-8", "replace"), dtype=np.uint8)
    step = (np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}"))))
    return int(np.cumsum(step).max(initial=0))


def read_json(path: Path, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH,
              expect: type = dict):
    """Read a JSON input file with a size and nesting limit and the top-level type checked."""
    path = check_input_file(path, "a file")
    size = path.stat().st_size
    if size > max_bytes:
        raise CaptureError(f"{path}: file is {size} bytes; a JSON input may be at most {max_bytes} bytes",
                           file=path)
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: not readable as UTF-8 JSON ({exc})", file=path) from exc
    depth = _json_depth(text)
    if depth > max_depth:
        raise CaptureError(f"{path}: JSON nests {depth} levels deep; at most {max_depth} expected", file=path)
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise CaptureError(f"{path}: not readable as JSON ({exc})", file=path) from exc
    if expect is not None and not isinstance(data, expect):
        raise CaptureError(f"{path}: expected a JSON {_json_type_name(expect)} at the top level; got "
                           f"{_json_type_name(type(data))}", file=path)
    return data


def _short(v, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[:n] + "..."


def _json_type_name(t) -> str:
    return {dict: "object", list: "array", str: "string", int: "number", float: "number",
            bool: "boolean", type(None): "null"}.get(t, t.__name__)


def field(d: dict, key: str, path: Path, expect: type | tuple, what: str):
    """``d[key]`` checked against ``expect`` (CaptureError naming file, field and ``what``)."""
    v = d.get(key)
    if isinstance(v, bool) and bool not in (expect if isinstance(expect, tuple) else (expect,)):
        v_ok = False
    else:
        v_ok = isinstance(v, expect)
    if not v_ok:
        got = "nothing (missing)" if key not in d else f"a JSON {_json_type_name(type(v))}"
        raise CaptureError(f"{path}: field '{key}' must be {what}; got {got}", file=path, field=key)
    return v


@dataclass(frozen=True, eq=False)
class Calibration:
    """Intrinsics and (for parallel rigs) extrinsics of a stereo pair.

    image_size_px          : (width, height)
    K_left, K_right        : (3, 3) float64, pixels
    dist_left, dist_right  : (5,) float64, OpenCV [k1, k2, p1, p2, k3]
    rig                    : "parallel" (rectified, R = I, t = (-B, 0, 0)), "calibrated" (known
                             R, t of any two-camera rig) or "general" (pose unknown)
    R_right_from_left      : (3, 3) float64 or None (unknown for general rigs)
    t_right_from_left_mm   : (3,) float64 or None; ``X_right = R X_left + t``
    baseline_mm            : float or None; general rigs: the camera displacement when the user
                             knows it (then the result is metric), else None
    """

    image_size_px: tuple[int, int]
    K_left: np.ndarray
    K_right: np.ndarray
    dist_left: np.ndarray
    dist_right: np.ndarray
    rig: str
    R_right_from_left: np.ndarray | None = None
    t_right_from_left_mm: np.ndarray | None = None
    baseline_mm: float | None = None

    def __post_init__(self):
        _checks.set_readonly(self, "K_left", (3, 3))
        _checks.set_readonly(self, "K_right", (3, 3))
        _checks.set_readonly(self, "dist_left", (5,))
        _checks.set_readonly(self, "dist_right", (5,))
        _checks.check_choice(self.rig, "rig", RIG_TYPES)
        if self.R_right_from_left is not None:
            _checks.set_readonly(self, "R_right_from_left", (3, 3))
            _checks.set_readonly(self, "t_right_from_left_mm", (3,))

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist_left) or np.any(self.dist_right))

    def camera(self, side: str, R=None, t=None, name: str | None = None):
        """The ``"left"`` or ``"right"`` camera as a :class:`workbench.camera.Camera` whose world
        is the left camera's frame (mm): the left one at the identity, the right one at
        ``R_right_from_left``, ``t_right_from_left_mm`` or at the given ``R``, ``t`` (a general
        rig's pose comes from the stereo stage; its ``t`` in the mesh's unit)."""
        from workbench.camera import Camera

        _checks.check_choice(side, "side", ("left", "right"))
        if side == "left":
            return Camera(self.K_left, image_size_px=self.image_size_px, dist_coeffs=self.dist_left,
                          name=name or "left")
        if R is None or t is None:
            if self.R_right_from_left is None:
                raise ValueError(f"rig {self.rig!r} has no right-camera pose in calib.json; pass R and t "
                                 "(X_right = R X_left + t) from the stereo stage")
            R, t = self.R_right_from_left, self.t_right_from_left_mm
        return Camera(self.K_right, np.asarray(R, float), np.asarray(t, float), self.image_size_px, self.dist_right,
                      name or "right")

    def to_json(self) -> dict:
        d = {
            "image_size": list(self.image_size_px),
            "K_left": self.K_left.tolist(),
            "K_right": self.K_right.tolist(),
            "dist_left": self.dist_left.tolist(),
            "dist_right": self.dist_right.tolist(),
            "rig": self.rig,
            "units": "mm",
            "pixel_convention": "integer (u, v) is a pixel centre; u right (column), v down (row)",
        }
        if self.rig in ("parallel", "calibrated"):
            d.update(
                R=self.R_right_from_left.tolist(),
                t=self.t_right_from_left_mm.tolist(),
                baseline_mm=float(self.baseline_mm),
                extrinsics_convention="X_right = R @ X_left + t (OpenCV stereoCalibrate convention)",
            )
        elif self.baseline_mm is not None:
            d["baseline_mm"] = float(self.baseline_mm)
        return d


@dataclass(frozen=True, eq=False)
class Capture:
    """One stereo capture as a user of the rig has it.

    left_rgb, right_rgb : (h, w, 3) uint8 RGB
    landmarks_left_px   : (5, 2) float64, (u, v) in the left image, order :data:`KEY_POINT_NAMES`
    landmarks_right_px  : (5, 2) float64, the same points in the right image
    """

    path: Path
    left_rgb: np.ndarray
    right_rgb: np.ndarray
    calib: Calibration
    landmarks_left_px: np.ndarray
    landmarks_right_px: np.ndarray

    def __post_init__(self):
        h, w = self.left_rgb.shape[:2]
        _checks.set_readonly(self, "left_rgb", (h, w, 3), np.uint8)
        _checks.set_readonly(self, "right_rgb", (h, w, 3), np.uint8)
        _checks.set_readonly(self, "landmarks_left_px", (5, 2))
        _checks.set_readonly(self, "landmarks_right_px", (5, 2))


# ----------------------------------------------------------------------------- reading


def _load_json(path: Path) -> dict:
    return read_json(path)


def image_header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG or JPEG header without decoding; None for other formats."""
    with open(path, "rb") as f:
        head = f.read(32)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        if head[:2] != b"\xff\xd8":
            return None
        f.seek(2)
        for _ in range(10000):
            m = f.read(4)
            if len(m) < 4 or m[0] != 0xFF:
                return None
            marker, length = m[1], int.from_bytes(m[2:4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                sof = f.read(5)
                if len(sof) < 5:
                    return None
                return int.from_bytes(sof[3:5], "big"), int.from_bytes(sof[1:3], "big")
            f.seek(length - 2, 1)
    return None


def _check_pixels(path: Path, w: int, h: int, max_pixels: int) -> None:
    if w * h > max_pixels:
        raise CaptureError(f"{path}: image is {w}x{h} px = {w * h / 1e6:.1f} MP; at most "
                           f"{max_pixels / 1e6:.0f} MP is accepted (downscale it; a capture's pair together with its "
                           "calibration)", file=path)


def check_face_image_size(path: Path, img: np.ndarray) -> None:
    """A capture view must have room for a face: at least :data:`MIN_IMAGE_SIDE_PX` a side."""
    h, w = img.shape[:2]
    if min(w, h) < MIN_IMAGE_SIDE_PX:
        raise CaptureError(f"{path}: image is {w}x{h} px; need at least {MIN_IMAGE_SIDE_PX}x{MIN_IMAGE_SIDE_PX} px "
                           f"to hold a face", file=path)


def _decode_image(path: Path, max_pixels: int) -> np.ndarray:
    """The image at ``path`` as OpenCV decodes it (8-bit, 1, 3 or 4 channels), with every check
    of :func:`read_image_rgb` made (file, bytes, header pixel count, decode, dtype)."""
    import cv2

    path = check_input_file(path, "an image file")
    if path.stat().st_size > MAX_IMAGE_BYTES:
        raise CaptureError(f"{path}: image file is {path.stat().st_size} bytes; at most {MAX_IMAGE_BYTES} accepted",
                           file=path)
    _header_size_checked(path, max_pixels)
    try:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise CaptureError(f"{path}: not a readable image ({exc})", file=path) from exc
    if img is None or img.ndim not in (2, 3) or img.size == 0:
        raise CaptureError(f"{path}: not a readable image (expected an 8-bit PNG or JPEG)", file=path)
    _check_pixels(path, img.shape[1], img.shape[0], max_pixels)
    if img.dtype != np.uint8:
        raise CaptureError(f"{path}: expected 8-bit pixels; got {img.dtype}", file=path)
    return img


def read_image_rgb(path: Path, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an 8-bit image as (h, w, 3) uint8 RGB; CaptureError if missing, unreadable or above
    ``max_pixels`` (checked from the PNG/JPEG header before decoding)."""
    import cv2

    img = _decode_image(path, max_pixels)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_image_gray(path: Path, max_pixels: int = MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an 8-bit image as (h, w) uint8 luminance (the checks of :func:`read_image_rgb`);
    the same grey levels as ``RGB2GRAY`` of :func:`read_image_rgb`, at a third of the memory."""
    import cv2

    img = _decode_image(path, max_pixels)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return img
    return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)


def image_size_px(path: Path, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[int, int] | None:
    """(width, height) of an image file from its PNG/JPEG header, without decoding, after the
    file checks and the pixel limit; None for other formats (decode them to know)."""
    return _header_size_checked(check_input_file(path, "an image file"), max_pixels)


def _header_size_checked(path: Path, max_pixels: int) -> tuple[int, int] | None:
    """The header's (width, height) of a checked file, within the pixel limit; None if unknown."""
    try:
        wh = image_header_size(path)
    except OSError as exc:
        raise CaptureError(f"{path}: image file is not readable ({exc})", file=path) from exc
    if wh is not None:
        _check_pixels(path, *wh, max_pixels)
    return wh


def _matrix(d: dict, key: str, shape: tuple, path: Path) -> np.ndarray:
    if key not in d:
        raise CaptureError(f"{path}: key '{key}' is missing (expected a {shape} array)", file=path, field=key)
    return numeric_array(d[key], shape, path, key)


def numeric_array(value, shape: tuple, path: Path, key: str) -> np.ndarray:
    """A JSON value as a finite float64 array of ``shape``: nested lists of numbers only (no
    strings, booleans, nulls or objects), checked before numpy sees it."""
    def bad(v):
        if isinstance(v, list):
            return next((b for b in map(bad, v) if b is not None), None)
        return None if isinstance(v, (int, float)) and not isinstance(v, bool) else v

    if not isinstance(value, list) or bad(value) is not None:
        what = f"a JSON {_json_type_name(type(value))}" if not isinstance(value, list) else \
            f"an array holding {json.dumps(bad(value))[:40]} ({_json_type_name(type(bad(value)))})"
        raise CaptureError(f"{path}: key '{key}' must be a {shape} array of numbers; got {what}", file=path, field=key)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:   # ragged lists
        raise CaptureError(f"{path}: key '{key}' must be a {shape} array of numbers; got a ragged array",
                           file=path, field=key) from exc
    if arr.shape != shape:
        raise CaptureError(f"{path}: key '{key}' must have shape {shape}; got {arr.shape}", file=path, field=key)
    if not np.all(np.isfinite(arr)):
        raise CaptureError(f"{path}: key '{key}' contains NaN or infinite values", file=path, field=key)
    return arr


def _number(d: dict, key: str, path: Path) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaptureError(f"{path}: key '{key}' must be a finite number; got {v!r}", file=path, field=key)
    return float(v)


def _check_K(K: np.ndarray, key: str, path: Path) -> None:
    if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CaptureError(f"{path}: '{key}' is singular or has non-positive focal lengths: {K.tolist()}")
    if np.any(np.abs(K[2] - [0, 0, 1]) > 1e-9) or abs(K[1, 0]) > 1e-9:
        raise CaptureError(f"{path}: '{key}' must be upper triangular with last row [0, 0, 1]; got {K.tolist()}")


def read_calibration(path: Path) -> Calibration:
    """Read and validate ``calib.json``; CaptureError naming the key on any defect."""
    path = Path(path)
    d = _load_json(path)
    size = d.get("image_size")
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in size)):
        raise CaptureError(f"{path}: 'image_size' must be [width, height] positive integers; got {_short(size)}", field="image_size")
    rig = d.get("rig")
    if rig not in RIG_TYPES:
        raise CaptureError(f"{path}: 'rig' must be one of {list(RIG_TYPES)}; got {_short(rig)}", field="rig")
    K_l, K_r = _matrix(d, "K_left", (3, 3), path), _matrix(d, "K_right", (3, 3), path)
    _check_K(K_l, "K_left", path)
    _check_K(K_r, "K_right", path)
    dist = {}
    for key in ("dist_left", "dist_right"):
        dist[key] = _matrix(d, key, (5,), path) if key in d else np.zeros(5)
    R = t = baseline = None
    if rig in ("parallel", "calibrated"):
        R = _matrix(d, "R", (3, 3), path)
        t = _matrix(d, "t", (3,), path)
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise CaptureError(f"{path}: 'R' is not a rotation matrix (R Rᵀ ≠ I or det < 0): {R.tolist()}")
        if np.linalg.norm(t) < 1e-6:
            raise CaptureError(f"{path}: 't' is zero: the two cameras must be apart (t in mm)")
        if rig == "parallel":
            if np.abs(R - np.eye(3)).max() > 1e-6 or abs(t[1]) > 1e-6 or abs(t[2]) > 1e-6 or t[0] >= 0:
                raise CaptureError(
                    f"{path}: a 'parallel' rig must have R = I and t = (-baseline, 0, 0) mm; got R={R.tolist()}, "
                    f"t={t.tolist()} (use rig 'calibrated' for other known poses)"
                )
            if np.abs(K_l - K_r).max() > 1e-9:
                raise CaptureError(f"{path}: a 'parallel' rig must have K_left == K_right (use rig 'calibrated')")
        baseline = float(np.linalg.norm(t))
        if "baseline_mm" in d:
            given = _number(d, "baseline_mm", path)
            if abs(given - baseline) > 1e-3 * max(baseline, 1.0):
                raise CaptureError(f"{path}: 'baseline_mm' = {given} disagrees with |t| = {baseline:.4f} mm")
    elif "baseline_mm" in d and d["baseline_mm"] is not None:
        baseline = _number(d, "baseline_mm", path)
        if not baseline > 0:
            raise CaptureError(f"{path}: 'baseline_mm' must be a positive distance in mm (how far the camera "
                               f"moved between the views); got {d['baseline_mm']!r}")
    return Calibration(tuple(size), K_l, K_r, dist["dist_left"], dist["dist_right"], rig, R, t, baseline)


def read_landmarks(path: Path, image_size_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Read ``landmarks.json`` -> (left (5, 2), right (5, 2)) px in :data:`KEY_POINT_NAMES` order."""
    path = Path(path)
    d = _load_json(path)
    pts = d.get("points")
    if not isinstance(pts, dict):
        raise CaptureError(f"{path}: key 'points' is missing or not an object")
    w, h = image_size_px
    out = {"left": [], "right": []}
    for name in KEY_POINT_NAMES:
        if name not in pts:
            raise CaptureError(f"{path}: landmark 'points.{name}' is missing (need all of {list(KEY_POINT_NAMES)})")
        if not isinstance(pts[name], dict):
            raise CaptureError(f"{path}: 'points.{name}' must be an object {{\"left\": [u, v], \"right\": [u, v]}}; "
                               f"got a JSON {_json_type_name(type(pts[name]))}", file=path, field=f"points.{name}")
        for side in ("left", "right"):
            fld = f"points.{name}.{side}"
            if side not in pts[name]:
                raise CaptureError(f"{path}: '{fld}' is missing (expected [u, v] pixels)", file=path, field=fld)
            uv = numeric_array(pts[name][side], (2,), path, fld)
            if not (-0.5 <= uv[0] <= w - 0.5 and -0.5 <= uv[1] <= h - 0.5):
                raise CaptureError(
                    f"{path}: '{fld}' = {uv.tolist()} lies outside the {w}x{h} image", file=path, field=fld
                )
            out[side].append(uv)
    for side in ("left", "right"):
        uv = np.array(out[side])
        d2 = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
        i, j = np.unravel_index(np.argmin(d2), d2.shape)
        if d2[i, j] < 2.0:
            a, b = KEY_POINT_NAMES[min(i, j)], KEY_POINT_NAMES[max(i, j)]
            raise CaptureError(f"{path}: 'points.{a}.{side}' and 'points.{b}.{side}' are the same pixel "
                               f"({d2[i, j]:.1f} px apart); each key point needs its own click",
                               file=path, field=f"points.{b}.{side}")
    return np.array(out["left"]), np.array(out["right"])


PARALLEL_ROW_TOL_PX = 8.0       # clicks are ~1-2 px on a 640 px face; a rectified rig puts a point on one row
PARALLEL_ROW_TOL_SPREAD = 0.06  # ... and click error grows with the face's size in px: 6 % of the clicks' spread


def check_parallel_rows(path: Path, calib: Calibration, lm_l: np.ndarray, lm_r: np.ndarray) -> None:
    """On a 'parallel' (rectified) rig every key point sits on the same row in both views after
    undistortion; CaptureError when the clicks say otherwise (the calibration contradicts the images)."""
    if calib.rig != "parallel":
        return
    from workbench.conversions import undistort_px

    rows = []
    for uv, K, dist in ((lm_l, calib.K_left, calib.dist_left), (lm_r, calib.K_right, calib.dist_right)):
        rows.append(undistort_px(uv, K, dist)[:, 1])
    dv = np.abs(rows[0] - rows[1])
    spread = float(np.linalg.norm(lm_l[:, None] - lm_l[None], axis=2).max())
    tol = max(PARALLEL_ROW_TOL_PX, PARALLEL_ROW_TOL_SPREAD * spread)
    if dv.max() > tol:
        k = int(np.argmax(dv))
        raise CaptureError(
            f"{path}: rows of the clicks disagree on a 'parallel' rig: '{KEY_POINT_NAMES[k]}' is {dv[k]:.1f} px apart "
            f"vertically after undistortion (at most {tol:.0f} px for clicks {spread:.0f} px apart on a rectified pair); "
            f"calib.json's "
            f"rig contradicts the images (use rig 'calibrated' or 'general', or check the clicks)",
            file=path, field=f"points.{KEY_POINT_NAMES[k]}")


def read_capture(capture_dir: Path) -> Capture:
    """Read and validate a capture folder (the folder holding ``left.png`` etc., or its parent).

    Raises CaptureError naming the file and key on any defect; reads nothing under ``gt/``.
    """
    capture_dir = Path(capture_dir)
    if not capture_dir.is_dir():
        what = "is a file, not a capture folder" if capture_dir.exists() else "capture folder does not exist"
        raise CaptureError(f"{capture_dir}: {what}", file=capture_dir)
    if not (capture_dir / "calib.json").exists() and (capture_dir / "capture").is_dir():
        capture_dir = capture_dir / "capture"
    calib = read_calibration(capture_dir / "calib.json")
    left = read_image_rgb(capture_dir / "left.png")
    check_face_image_size(capture_dir / "left.png", left)
    right = read_image_rgb(capture_dir / "right.png")
    check_face_image_size(capture_dir / "right.png", right)
    w, h = calib.image_size_px
    for name, img in (("left.png", left), ("right.png", right)):
        if img.shape[:2] != (h, w):
            raise CaptureError(
                f"{capture_dir / name}: image is {img.shape[1]}x{img.shape[0]} but calib.json image_size is {w}x{h}"
            )
    lm_l, lm_r = read_landmarks(capture_dir / "landmarks.json", calib.image_size_px)
    check_parallel_rows(capture_dir / "landmarks.json", calib, lm_l, lm_r)
    return Capture(capture_dir, left, right, calib, lm_l, lm_r)


# ----------------------------------------------------------------------------- reconstruct folders

TEMPLATE_VARIANTS = ("full", "paper")    # as workbench.template (not imported: io stays light)


@dataclass(frozen=True, eq=False)
class ReconstructParams:
    """What a consumer of a reconstruct output folder needs from its ``params.json``.

    template : "full" | "paper"
    R, t, scale : camera_from_template, ``x_cam = scale * R x_template + t`` (R a rotation, t mm)
    data : the whole params.json object
    """

    path: Path
    template: str
    R: np.ndarray
    t: np.ndarray
    scale: float
    data: dict


def read_reconstruct_params(path: Path) -> ReconstructParams:
    """Read and check a reconstruct folder's ``params.json`` (CaptureError naming file and field)."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise CaptureError(f"{path}: params.json is missing (is {path.parent} a reconstruct output folder?)", file=path)
    d = read_json(path)
    variant = d.get("template")
    if variant not in TEMPLATE_VARIANTS:
        got = "nothing (missing)" if "template" not in d else _short(variant, 40)
        raise CaptureError(f"{path}: 'template' must be \"full\" or \"paper\"; got {got}", file=path, field="template")
    cft = d.get("camera_from_template")
    if not isinstance(cft, dict):
        got = "nothing (missing)" if "camera_from_template" not in d else f"a JSON {_json_type_name(type(cft))}"
        raise CaptureError(f"{path}: 'camera_from_template' must be an object {{R, t, scale}}; got {got}",
                           file=path, field="camera_from_template")
    R = numeric_array(cft.get("R"), (3, 3), path, "camera_from_template.R")
    if not rotation_is_valid(R, 1e-4):
        raise CaptureError(f"{path}: 'camera_from_template.R' is not a rotation (R R^T = I, det R = +1); got "
                           f"{_short(R.round(4).tolist())}", file=path, field="camera_from_template.R")
    t = numeric_array(cft.get("t"), (3,), path, "camera_from_template.t")
    scale = cft.get("scale")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
        raise CaptureError(f"{path}: 'camera_from_template.scale' must be a positive number; got {_short(scale, 40)}",
                           file=path, field="camera_from_template.scale")
    return ReconstructParams(path, variant, R, t, float(scale), d)


# ----------------------------------------------------------------------------- writing


def write_json(path: Path, data) -> None:
    """Write JSON atomically (temp file + rename) so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=1, sort_keys=False, default=_json_default) + "\n"
    atomic_write(path, text.encode())


def write_text(path: Path, text: str) -> None:
    """Write a text file atomically (temp file + rename), creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, text.encode())


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_image_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 RGB or (h, w) / uint16 image as PNG, atomically."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = np.asarray(rgb)
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    # RLE strategy: much faster than the default filter search at level 9 on renders and
    # textures, and the files come out no larger (PNG stays lossless either way)
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, 9, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
    if not ok:
        raise ValueError(f"{path}: image of shape {arr.shape} and dtype {arr.dtype} cannot be encoded as PNG")
    atomic_write(path, buf.tobytes())


def write_capture(
    capture_dir: Path,
    left_rgb: np.ndarray,
    right_rgb: np.ndarray,
    calib: Calibration,
    landmarks_left_px: np.ndarray,
    landmarks_right_px: np.ndarray,
) -> None:
    """Write a capture folder in the format :func:`read_capture` reads."""
    capture_dir = Path(capture_dir)
    write_image_rgb(capture_dir / "left.png", left_rgb)
    write_image_rgb(capture_dir / "right.png", right_rgb)
    write_json(capture_dir / "calib.json", calib.to_json())
    pts = {
        name: {"left": [round(float(x), 3) for x in landmarks_left_px[i]],
               "right": [round(float(x), 3) for x in landmarks_right_px[i]]}
        for i, name in enumerate(KEY_POINT_NAMES)
    }
    write_json(capture_dir / "landmarks.json", {
        "units": "px",
        "pixel_convention": "integer (u, v) is a pixel centre; u right (column), v down (row)",
        "sides": "subject's own left/right (the subject's right appears on the image's left)",
        "points": pts,
    })


def rotation_is_valid(R: np.ndarray, tol: float = 1e-6) -> bool:
    R = np.asarray(R, float)
    return R.shape == (3, 3) and np.abs(R @ R.T - np.eye(3)).max() < tol and math.isclose(np.linalg.det(R), 1.0, abs_tol=tol)


def display_path(path, start) -> str:
    """How a report names an input file or folder without an absolute path of this machine.

    ``path`` relative to ``start`` (the output folder) when the two share a folder below the
    filesystem root; else relative to the working directory when ``path`` lies inside it; else
    its last two names. Forward slashes.

    Examples
    --------
    >>> display_path("/data/run/capture", "/data/run/out")
    '../capture'
    >>> display_path("/elsewhere/subject_01/capture", "/tmp/out")
    'subject_01/capture'
    """
    p = Path(os.path.abspath(path))
    s = Path(os.path.abspath(start))
    try:
        common = Path(os.path.commonpath([p, s]))
    except ValueError:          # different drives
        common = Path(p.anchor)
    if common != Path(common.anchor):
        return Path(os.path.relpath(p, s)).as_posix()
    cwd = Path(os.getcwd())
    if cwd != Path(cwd.anchor) and (p == cwd or cwd in p.parents):
        return p.relative_to(cwd).as_posix()
    return "/".join(p.parts[-2:])


@contextlib.contextmanager
def staged_output(out, stale=()):
    """Build a run's files in a fresh folder beside ``out`` and publish them only if the block
    succeeds: the one way every pipeline writes its output folder.

    On success, an earlier run's files named in ``stale`` (names, or glob patterns such as
    ``"video_*.webm"``) are removed from ``out`` first (a stale result must not pass for this
    run's), then every file and folder of the staging folder moves into ``out``. On failure
    ``out`` is left as it was. The staging folder is removed either way.

    >>> import tempfile, pathlib
    >>> root = pathlib.Path(tempfile.mkdtemp())
    >>> with staged_output(root / "run", stale=("old.txt",)) as tmp:
    ...     _ = (tmp / "new.txt").write_text("x")
    >>> sorted(p.name for p in (root / "run").iterdir())
    ['new.txt']
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp."))
    try:
        yield tmp
        out.mkdir(exist_ok=True)
        for pattern in stale:
            for old in (out.glob(pattern) if any(c in pattern for c in "*?[") else [out / pattern]):
                if old.is_dir() and not old.is_symlink():
                    shutil.rmtree(old)
                else:
                    old.unlink(missing_ok=True)
        for f in sorted(tmp.iterdir()):
            dst = out / f.name
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(f, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
