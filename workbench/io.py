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

import json
import math
import os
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


class CaptureError(ValueError):
    """A capture file is missing or malformed; the message names the file and key."""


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
    if not path.is_file():
        raise CaptureError(f"{path}: file is missing")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{path}: not readable as JSON ({exc})") from exc


def read_image_rgb(path: Path) -> np.ndarray:
    """Read an 8-bit image as (h, w, 3) uint8 RGB; CaptureError if missing or unreadable."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise CaptureError(f"{path}: image file is missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CaptureError(f"{path}: not a readable image (expected an 8-bit RGB PNG)")
    if img.dtype != np.uint8:
        raise CaptureError(f"{path}: expected 8-bit pixels; got {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def _matrix(d: dict, key: str, shape: tuple, path: Path) -> np.ndarray:
    if key not in d:
        raise CaptureError(f"{path}: key '{key}' is missing (expected a {shape} array)")
    try:
        arr = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CaptureError(f"{path}: key '{key}' is not numeric ({exc})") from exc
    if arr.shape != shape:
        raise CaptureError(f"{path}: key '{key}' must have shape {shape}; got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CaptureError(f"{path}: key '{key}' contains NaN or infinite values")
    return arr


def _number(d: dict, key: str, path: Path) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CaptureError(f"{path}: key '{key}' must be a finite number; got {v!r}")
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
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(s, int) and s > 0 for s in size)):
        raise CaptureError(f"{path}: 'image_size' must be [width, height] positive integers; got {size!r}")
    rig = d.get("rig")
    if rig not in RIG_TYPES:
        raise CaptureError(f"{path}: 'rig' must be one of {list(RIG_TYPES)}; got {rig!r}")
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
        for side in ("left", "right"):
            try:
                uv = np.asarray(pts[name][side], dtype=np.float64)
            except (KeyError, TypeError, ValueError) as exc:
                raise CaptureError(f"{path}: 'points.{name}.{side}' must be [u, v] pixels") from exc
            if uv.shape != (2,) or not np.all(np.isfinite(uv)):
                raise CaptureError(f"{path}: 'points.{name}.{side}' must be two finite numbers; got {pts[name][side]!r}")
            if not (-0.5 <= uv[0] <= w - 0.5 and -0.5 <= uv[1] <= h - 0.5):
                raise CaptureError(
                    f"{path}: 'points.{name}.{side}' = {uv.tolist()} lies outside the {w}x{h} image"
                )
            out[side].append(uv)
    return np.array(out["left"]), np.array(out["right"])


def read_capture(capture_dir: Path) -> Capture:
    """Read and validate a capture folder (the folder holding ``left.png`` etc., or its parent).

    Raises CaptureError naming the file and key on any defect; reads nothing under ``gt/``.
    """
    capture_dir = Path(capture_dir)
    if not capture_dir.is_dir():
        raise CaptureError(f"{capture_dir}: capture folder does not exist")
    if not (capture_dir / "calib.json").exists() and (capture_dir / "capture").is_dir():
        capture_dir = capture_dir / "capture"
    calib = read_calibration(capture_dir / "calib.json")
    left = read_image_rgb(capture_dir / "left.png")
    right = read_image_rgb(capture_dir / "right.png")
    w, h = calib.image_size_px
    for name, img in (("left.png", left), ("right.png", right)):
        if img.shape[:2] != (h, w):
            raise CaptureError(
                f"{capture_dir / name}: image is {img.shape[1]}x{img.shape[0]} but calib.json image_size is {w}x{h}"
            )
    lm_l, lm_r = read_landmarks(capture_dir / "landmarks.json", calib.image_size_px)
    return Capture(capture_dir, left, right, calib, lm_l, lm_r)


# ----------------------------------------------------------------------------- writing


def write_json(path: Path, data) -> None:
    """Write JSON atomically (temp file + rename) so a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=1, sort_keys=False, default=_json_default) + "\n"
    _atomic_write(path, text.encode())


def write_text(path: Path, text: str) -> None:
    """Write a text file atomically (temp file + rename), creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, text.encode())


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def _atomic_write(path: Path, data: bytes) -> None:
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
    # RLE strategy: 20x faster than the default filter search at level 9 on renders and
    # textures, and the files come out no larger (PNG stays lossless either way)
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, 9, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
    if not ok:
        raise ValueError(f"{path}: image of shape {arr.shape} and dtype {arr.dtype} cannot be encoded as PNG")
    _atomic_write(path, buf.tobytes())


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


# ----------------------------------------------------------------------------- meshes


def write_ply_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, colors_rgb: np.ndarray | None = None,
                   comment: str = "") -> None:
    """Write an ASCII PLY triangle mesh keeping vertex order (Open3D reads it unchanged)."""
    v = _checks.as_array(vertices, "vertices", (-1, 3))
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    lines = ["ply", "format ascii 1.0"]
    for c in comment.splitlines():
        lines.append(f"comment {c}")
    lines += [f"element vertex {len(v)}", "property double x", "property double y", "property double z"]
    if colors_rgb is not None:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    lines += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    if colors_rgb is not None:
        c = np.asarray(colors_rgb, np.uint8)
        lines += [f"{a:.6f} {b:.6f} {z:.6f} {r} {g} {bl}" for (a, b, z), (r, g, bl) in zip(v, c)]
    else:
        lines += [f"{a:.6f} {b:.6f} {z:.6f}" for a, b, z in v]
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, ("\n".join(lines) + "\n").encode())


def write_ply_points(path: Path, points: np.ndarray, colors_rgb: np.ndarray | None = None) -> None:
    """Write an ASCII PLY point cloud (Open3D-readable) in the given order."""
    write_ply_mesh(path, points, np.zeros((0, 3), np.int64), colors_rgb)


def read_ply_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY triangle mesh in file vertex order -> (vertices (n, 3), faces (m, 3)).

    Raises ValueError naming the file when it is missing or is not a triangle mesh.
    """
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: mesh file is missing")
    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.triangles, np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"{path}: not a triangle mesh (read {len(v)} vertices, {len(f)} triangles)")
    return v.copy(), f.copy()


def read_obj_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Parse an OBJ's ``v``/``vt``/``f`` lines keeping vertex i = i-th ``v`` line.

    Returns vertices (n, 3), faces (m, 3) 0-based, and per-vertex UVs (n, 2) with v measured
    upward as OBJ stores it (or None). Open3D's reader reorders vertices, hence this parser.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: OBJ file is missing")
    verts, tex, faces, face_tex = [], [], [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            tex.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            if len(parts) != 4:
                raise ValueError(f"{path}: only triangles are supported; got a face with {len(parts) - 1} corners")
            corners = [p.split("/") for p in parts[1:]]
            faces.append([int(c[0]) - 1 for c in corners])
            if all(len(c) > 1 and c[1] for c in corners):
                face_tex.append([int(c[1]) - 1 for c in corners])
    v = np.array(verts, np.float64)
    f = np.array(faces, np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ValueError(f"{path}: no vertices or faces found")
    uv = None
    if tex and len(face_tex) == len(faces):
        uv = np.full((len(v), 2), np.nan)
        ft = np.array(face_tex)
        t = np.array(tex)
        for k in range(3):
            uv[f[:, k]] = t[ft[:, k]]
        if np.isnan(uv).any():
            uv = None
    return v, f, uv


def rotation_is_valid(R: np.ndarray, tol: float = 1e-6) -> bool:
    R = np.asarray(R, float)
    return R.shape == (3, 3) and np.abs(R @ R.T - np.eye(3)).max() < tol and math.isclose(np.linalg.det(R), 1.0, abs_tol=tol)
