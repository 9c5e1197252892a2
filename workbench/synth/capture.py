"""A synthetic stereo rig of the project's own: exact renders of a textured face mesh.

Renders any textured triangle mesh given in the LEFT camera frame (mm, OpenCV axes: x right,
y down, z forward) into both cameras of a "parallel" (rectified) or "general" stereo rig, with
the ground truth of the stereo dev set (``../shared/data/stereo_dev/README.md``): exact
calibration, extrinsics, the five key points, depth maps and face masks. The capture
conditions of real rigs (``../shared/data/stereo_hard_dev/README.md``) are options:
skin-coloured clutter (a hand, a board on the wall), a neck and hair (render-only: in the
images and depth maps, never in the mesh or the masks), per-view blur, gain, colour cast,
noise and JPEG, lens distortion, any resolution, large head yaw (:class:`CaptureConditions`).

Conventions (those of the dev sets):

- pixels: integer (u, v) is a pixel centre; a point of a camera's frame appears at
  ``cv2.projectPoints(X, 0, 0, K, dist)`` (pinhole ``u = fx X / Z + cx`` when dist = 0);
- extrinsics: ``X_right = R X_left + t``; right camera centre ``C = -R^T t``;
- ``F`` satisfies ``x_right^T F x_left = 0`` for homogeneous *undistorted* pixels,
  F = K_r^-T [t]x R K_l^-1 scaled to unit Frobenius norm; ``P = K [R | t]`` is pinhole too;
- images, masks, depth maps and every uv are in the raw (distorted) image geometry;
- depth: Z along that camera's optical axis (mm) of the first hit of the pixel-centre ray;
- mask: the face covers >= 50 % of the pixel (fraction of supersamples).

The renderer is a ray caster: one ray per supersample (box filter), built with numpy from the
pixel grid (through ``cv2.undistortPoints`` under distortion, so every sample follows its
exact ray), cast at the face with Open3D's ``RaycastingScene`` (Embree, CPU); the triangle's
barycentric coordinates interpolate UVs and vertex normals (3-D barycentrics are exactly the
perspective-correct ones), then bilinear texture lookup and Lambertian shading
``albedo * (ambient + diffuse * max(0, n.l))`` with one directional light fixed in the left
frame (both views photometrically consistent). The wall, the board on it, the hand, neck and
hair are analytic ray intersections. No shadows, no specular term.

Library code: only the test helpers :func:`write_capture_folder` and :func:`make_test_capture`
write files, through :mod:`workbench.io`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from functools import lru_cache

import numpy as np

from workbench import _checks
from workbench.io import KEY_POINT_NAMES, RIG_TYPES, Calibration
from workbench.types import StageError

WALL_STYLES = ("plain", "tiles", "stripes")
# Non-skin wall colours (RGB 0..255): blue / grey / green hues, as in the dev set.
WALL_COLOURS_RGB = {
    "slate": (128, 136, 148),
    "blue_grey": (132, 158, 190),
    "steel_blue": (104, 134, 170),
    "grey": (150, 150, 152),
    "sage": (128, 150, 130),
}
# iBUG-68 numbers of the five key points (1-based, as the dev set's gt/landmarks.json gives them)
KEY_POINT_IBUG = {
    "right_mouth_corner": 49,
    "left_mouth_corner": 55,
    "nose_tip": 31,
    "right_eye_inner_corner": 40,
    "left_eye_inner_corner": 43,
}
PIXEL_CONVENTION = "integer (u, v) is a pixel centre; u right (column), v down (row)"
EXTRINSICS_CONVENTION = "X_right = R @ X_left + t (OpenCV stereoCalibrate convention)"
DEPTH_UNITS_PER_MM = 10  # depth PNGs store Z in 0.1 mm
SIDES = ("left", "right")


# ----------------------------------------------------------------------------- geometry types


def _rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _check_image_size(image_size_px) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in image_size_px)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"image_size_px must be (width, height) integers; got {image_size_px!r}") from exc
    if w <= 0 or h <= 0 or (w, h) != tuple(image_size_px):
        raise ValueError(f"image_size_px must be (width, height) positive integers; got {image_size_px!r}")
    return w, h


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera placed relative to the left camera: pinhole K plus OpenCV lens distortion.

    K                    : (3, 3) float64, pixels
    R_cam_from_left      : (3, 3) float64; ``X_cam = R X_left + t``
    t_cam_from_left_mm   : (3,) float64, mm
    image_size_px        : (width, height)
    dist_coeffs          : (5,) float64, OpenCV [k1, k2, p1, p2, k3]; zeros = pinhole
    """

    K: np.ndarray
    R_cam_from_left: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_cam_from_left_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    image_size_px: tuple[int, int] = (640, 480)
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self):
        _checks.set_readonly(self, "K", (3, 3))
        _checks.set_readonly(self, "R_cam_from_left", (3, 3))
        _checks.set_readonly(self, "t_cam_from_left_mm", (3,))
        _checks.set_readonly(self, "dist_coeffs", (5,))
        if self.has_distortion and self.K[0, 1] != 0:
            raise ValueError(f"a distorted camera must have zero skew (OpenCV's model has none); got K[0, 1] = "
                             f"{self.K[0, 1]}")
        object.__setattr__(self, "image_size_px", _check_image_size(self.image_size_px))
        R = self.R_cam_from_left
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
            raise ValueError(f"R_cam_from_left must be a rotation matrix; got {R.tolist()}")
        K = self.K
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-12 or K[1, 0] != 0:
            raise ValueError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {K.tolist()}")

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist_coeffs))

    @property
    def P(self) -> np.ndarray:
        """(3, 4) pinhole projection matrix K [R | t] of left-frame points (undistorted pixels)."""
        return self.K @ np.hstack([self.R_cam_from_left, self.t_cam_from_left_mm[:, None]])

    @property
    def centre_left_mm(self) -> np.ndarray:
        """(3,) camera centre in the left frame, mm (``-R^T t``)."""
        return -self.R_cam_from_left.T @ self.t_cam_from_left_mm

    def to_cam(self, points_left_mm: np.ndarray) -> np.ndarray:
        """(n, 3) left-frame mm -> (n, 3) this camera's frame, mm."""
        p = _checks.as_array(points_left_mm, "points_left_mm", (-1, 3))
        return p @ self.R_cam_from_left.T + self.t_cam_from_left_mm

    def project(self, points_left_mm: np.ndarray) -> np.ndarray:
        """(n, 3) left-frame mm -> (n, 2) raw pixels (u, v): ``cv2.projectPoints`` in closed form.

        Examples
        --------
        >>> cam = Camera(np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]]))
        >>> cam.project(np.array([[65.0, -13.0, 650.0]])).round(6).tolist()
        [[420.0, 220.0]]
        """
        if not self.has_distortion:
            x = self.to_cam(points_left_mm) @ self.K.T  # (n, 3)
            return x[:, :2] / x[:, 2:3]
        p = self.to_cam(points_left_mm)
        xd, yd = _distort(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2], self.dist_coeffs)
        K = self.K
        return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], 1)

    def normalized_rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) raw pixels -> (n, 2) undistorted normalized coordinates (x, y): ray (x, y, 1).

        Under distortion this is ``cv2.undistortPoints`` iterated to convergence (the default
        5 iterations leave ~1e-7 px); re-projecting gives the pixel back to ~1e-12 px.
        """
        uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
        K = self.K
        if not self.has_distortion:
            y = (uv[:, 1] - K[1, 2]) / K[1, 1]
            return np.stack([(uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0], y], 1)
        import cv2

        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, self.dist_coeffs, criteria=_UNDISTORT_CRITERIA)
        return xy.reshape(-1, 2)

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) raw pixels -> (n, 2) pinhole pixels (``cv2.undistortPoints(uv, K, dist, P=K)``)."""
        xy = self.normalized_rays(uv_px)
        K = self.K
        return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], 1)

    def with_distortion(self, dist_coeffs) -> "Camera":
        """This camera with other lens distortion coefficients (5,)."""
        return Camera(self.K, self.R_cam_from_left, self.t_cam_from_left_mm, self.image_size_px,
                      np.asarray(dist_coeffs, np.float64))


_UNDISTORT_CRITERIA = (3, 100, 1e-13)  # cv2.TERM_CRITERIA_COUNT | EPS, iterations, px


def _distort(x: np.ndarray, y: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's [k1, k2, p1, p2, k3] model on normalized coordinates (x, y) -> (x_d, y_d)."""
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Two cameras; the left one defines the world frame (R = I, t = 0)."""

    rig: str
    left: Camera
    right: Camera

    def __post_init__(self):
        _checks.check_choice(self.rig, "rig", RIG_TYPES)
        if np.abs(self.left.R_cam_from_left - np.eye(3)).max() > 0 or np.any(self.left.t_cam_from_left_mm):
            raise ValueError("left camera must have R_cam_from_left = I and t_cam_from_left_mm = 0 (it is the world frame)")
        if self.left.image_size_px != self.right.image_size_px:
            raise ValueError(f"both cameras must have one image size; got {self.left.image_size_px} and "
                             f"{self.right.image_size_px}")
        if self.rig == "parallel":
            R, t = self.right.R_cam_from_left, self.right.t_cam_from_left_mm
            if (np.abs(R - np.eye(3)).max() > 1e-12 or t[1] != 0 or t[2] != 0 or t[0] >= 0
                    or np.abs(self.left.K - self.right.K).max() > 0):
                raise ValueError(f"a 'parallel' rig needs R = I, t = (-B, 0, 0) with B > 0 and equal K; got "
                                 f"R={R.tolist()}, t={t.tolist()}")

    @property
    def R(self) -> np.ndarray:
        return self.right.R_cam_from_left

    @property
    def t_mm(self) -> np.ndarray:
        return self.right.t_cam_from_left_mm

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.right.centre_left_mm))

    @property
    def F(self) -> np.ndarray:
        """(3, 3) fundamental matrix, ``x_r^T F x_l = 0``, unit Frobenius norm."""
        F = np.linalg.inv(self.right.K).T @ _skew(self.t_mm) @ self.R @ np.linalg.inv(self.left.K)
        return F / np.linalg.norm(F)

    def calibration(self) -> Calibration:
        """The :class:`workbench.io.Calibration` a user of this rig has (R, t unless the rig is general)."""
        dl, dr = self.left.dist_coeffs, self.right.dist_coeffs
        if self.rig in ("parallel", "calibrated"):
            return Calibration(self.left.image_size_px, self.left.K, self.right.K, dl, dr, self.rig,
                               self.R, self.t_mm, self.baseline_mm)
        return Calibration(self.left.image_size_px, self.left.K, self.right.K, dl, dr, "general")

    def with_distortion(self, dist_left, dist_right) -> "StereoRig":
        """This rig with other lens distortion coefficients (5,) per camera (R, t, K unchanged)."""
        return StereoRig(self.rig, self.left.with_distortion(dist_left), self.right.with_distortion(dist_right))

    def camera(self, side: str) -> Camera:
        return {"left": self.left, "right": self.right}[_checks.check_choice(side, "side", SIDES)]

    def extrinsics_json(self) -> dict:
        """The ``gt/extrinsics.json`` document."""
        return {
            "R": self.R.tolist(),
            "t": self.t_mm.tolist(),
            "baseline_mm": self.baseline_mm,
            "right_camera_centre_in_left_frame": self.right.centre_left_mm.tolist(),
            "P_left": self.left.P.tolist(),
            "P_right": self.right.P.tolist(),
            "F": self.F.tolist(),
            "extrinsics_convention": EXTRINSICS_CONVENTION,
        }


def intrinsics(focal_px: float = 1000.0, image_size_px=(640, 480), principal_offset_px=(0.0, 0.0)) -> np.ndarray:
    """(3, 3) K with square pixels and the principal point at the image centre plus an offset.

    The image centre of a w x h image is ((w - 1) / 2, (h - 1) / 2) under the pixel-centre
    convention; the dev set uses (w / 2, h / 2) = (320, 240), and so do we (it is only an offset).
    """
    w, h = _check_image_size(image_size_px)
    if not focal_px > 0:
        raise ValueError(f"focal_px must be > 0; got {focal_px}")
    return np.array([[focal_px, 0.0, w / 2 + principal_offset_px[0]],
                     [0.0, focal_px, h / 2 + principal_offset_px[1]],
                     [0.0, 0.0, 1.0]])


def make_parallel_rig(baseline_mm: float = 95.0, focal_px: float = 1000.0, image_size_px=(640, 480)) -> StereoRig:
    """A rectified rig: R = I, t = (-baseline, 0, 0) mm, equal K.

    Examples
    --------
    >>> rig = make_parallel_rig(100.0)
    >>> rig.right.t_cam_from_left_mm.tolist(), rig.baseline_mm
    ([-100.0, 0.0, 0.0], 100.0)
    """
    if not baseline_mm > 0:
        raise ValueError(f"baseline_mm must be > 0; got {baseline_mm}")
    K = intrinsics(focal_px, image_size_px)
    return StereoRig("parallel", Camera(K, image_size_px=image_size_px),
                     Camera(K, np.eye(3), np.array([-float(baseline_mm), 0.0, 0.0]), image_size_px))


def make_general_rig(face_centre_left_mm, yaw_deg: float = 15.0, extra_translation_mm=(0.0, 0.0, 0.0),
                     focal_px: float = 1000.0, image_size_px=(640, 480), right_focal_scale: float = 1.0,
                     right_principal_offset_px=(0.0, 0.0)) -> StereoRig:
    """A general rig: the right camera swung along an arc around the face and turned towards it.

    The right camera is the left camera rotated by ``yaw_deg`` about the vertical axis through
    ``face_centre_left_mm`` (so it moves to the +x side and looks back at the face), then
    shifted by ``extra_translation_mm`` (left frame). Its K may differ by ``right_focal_scale``
    and ``right_principal_offset_px``.

    Parameters
    ----------
    face_centre_left_mm : (3,) float, left frame, mm
    yaw_deg : float
        Arc angle = turn of the right camera about its vertical axis, in (0, 45].

    Examples
    --------
    >>> rig = make_general_rig((0.0, 0.0, 650.0), yaw_deg=15.0)
    >>> round(rig.baseline_mm, 3)  # chord 2 * 650 * sin(7.5 deg)
    169.684
    """
    c = _checks.as_array(face_centre_left_mm, "face_centre_left_mm", (3,))
    if not 0 < yaw_deg <= 45:
        raise ValueError(f"yaw_deg must lie in (0, 45]; got {yaw_deg}")
    if c[2] <= 0:
        raise ValueError(f"face_centre_left_mm must lie in front of the camera (Z > 0); got {c.tolist()}")
    d = _checks.as_array(extra_translation_mm, "extra_translation_mm", (3,))
    if not 0.5 <= right_focal_scale <= 2.0:
        raise ValueError(f"right_focal_scale must lie in [0.5, 2]; got {right_focal_scale}")
    Q = _rot_y(-yaw_deg)                      # orientation of the right camera in the left frame
    centre = c + Q @ (np.zeros(3) - c) + d    # swung left-camera centre, plus the extra shift
    R = Q.T                                   # X_right = Q^T (X_left - centre)
    t = -R @ centre
    K_l = intrinsics(focal_px, image_size_px)
    K_r = intrinsics(focal_px * right_focal_scale, image_size_px, right_principal_offset_px)
    return StereoRig("general", Camera(K_l, image_size_px=image_size_px), Camera(K_r, R, t, image_size_px))


def draw_general_rig(face_centre_left_mm, seed: int, focal_px: float = 1000.0, image_size_px=(640, 480)) -> tuple[StereoRig, dict]:
    """A random general rig as in the dev set, and the drawn parameters (for ``meta.json``).

    Yaw uniform in [10, 20] deg, extra translation N(0, 3 mm) per axis, right focal length
    within +-4 %, right principal point within +-6 px at f = 1000 px (scaled with focal_px).
    """
    rng = np.random.default_rng(seed)
    params = {
        "yaw_deg": float(rng.uniform(10.0, 20.0)),
        "extra_translation_mm": rng.normal(0.0, 3.0, 3).round(4).tolist(),
        "right_focal_scale": float(1.0 + rng.uniform(-0.04, 0.04)),
        "right_principal_offset_px": (rng.uniform(-6.0, 6.0, 2) * (focal_px / 1000.0)).round(4).tolist(),
    }
    return make_general_rig(face_centre_left_mm, focal_px=focal_px, image_size_px=image_size_px, **params), params


# ----------------------------------------------------------------------------- placing the face


@dataclass(frozen=True, eq=False)
class Placement:
    """A rigid map from the template frame to the left camera frame.

    R_left_from_template : (3, 3) float64; ``X_left = R X_template + t``
    t_left_from_template_mm : (3,) float64
    face_centre_left_mm : (3,) float64, where the template's bounding-box centre lands
    """

    R_left_from_template: np.ndarray
    t_left_from_template_mm: np.ndarray
    face_centre_left_mm: np.ndarray

    def __post_init__(self):
        _checks.set_readonly(self, "R_left_from_template", (3, 3))
        _checks.set_readonly(self, "t_left_from_template_mm", (3,))
        _checks.set_readonly(self, "face_centre_left_mm", (3,))

    def apply(self, vertices_template_mm: np.ndarray) -> np.ndarray:
        v = _checks.as_array(vertices_template_mm, "vertices_template_mm", (-1, 3))
        return v @ self.R_left_from_template.T + self.t_left_from_template_mm


def template_placement(vertices_template_mm: np.ndarray, distance_mm: float = 650.0,
                       yaw_pitch_roll_deg=(0.0, 0.0, 0.0), centre_xy_mm=(0.0, 0.0)) -> Placement:
    """The rigid map that puts a face (template frame) in front of the left camera, facing it.

    The template frame (x = subject's left, y up, z toward the viewer) turns into the camera
    frame by ``diag(1, -1, -1)``: facing the camera, the subject's left appears on the image's
    right, up becomes -y and the face looks down -z, at the camera. The head is then turned
    about its bounding-box centre by yaw (about the camera's y axis; positive turns the face
    towards the image's left, i.e. the subject turns to their own right), pitch (about x;
    positive tilts the chin towards the camera) and roll (about z), R_head = R_y(yaw) R_x(pitch) R_z(roll), and that centre is placed at
    (centre_x, centre_y, distance_mm).
    """
    v = _checks.as_array(vertices_template_mm, "vertices_template_mm", (-1, 3))
    if not distance_mm > 0:
        raise ValueError(f"distance_mm must be > 0; got {distance_mm}")
    ypr = _checks.as_array(yaw_pitch_roll_deg, "yaw_pitch_roll_deg", (3,))
    cxy = _checks.as_array(centre_xy_mm, "centre_xy_mm", (2,))
    centre_t = 0.5 * (v.min(0) + v.max(0))  # (3,) bounding-box centre, template frame
    R = _rot_y(ypr[0]) @ _rot_x(ypr[1]) @ _rot_z(ypr[2]) @ np.diag([1.0, -1.0, -1.0])
    c = np.array([cxy[0], cxy[1], float(distance_mm)])
    return Placement(R, c - R @ centre_t, c)


def place_template(template, alpha, distance_mm: float = 650.0, yaw_pitch_roll_deg=(0.0, 0.0, 0.0),
                   centre_xy_mm=(0.0, 0.0)) -> np.ndarray:
    """Deformed template vertices (n, 3) in the left camera frame, mm.

    Parameters
    ----------
    template : workbench.template.Template
    alpha : (p,) float in [-1, 1], deformation coefficients (``template.deform``)
    distance_mm : float
        Z of the face's bounding-box centre (of the *deformed* vertices) in the left frame.
    yaw_pitch_roll_deg : (3,) float
        Head rotation about that centre, see :func:`template_placement`.
    centre_xy_mm : (2,) float
        X, Y of the face centre in the left frame (e.g. (B / 2, 0) to centre it in a parallel rig).

    Examples
    --------
    >>> from workbench.template import load_template
    >>> t = load_template("full")
    >>> v = place_template(t, np.zeros(len(t.parameters)))
    >>> bool(v[t.key_points["left_eye_inner_corner"], 0] > v[t.key_points["right_eye_inner_corner"], 0])
    True
    """
    verts = template.deform(alpha)
    return template_placement(verts, distance_mm, yaw_pitch_roll_deg, centre_xy_mm).apply(verts)


def head_frame_from_key_points(vertices_left_mm: np.ndarray, key_point_vertices) -> Placement:
    """A head frame (x = subject's left, y up, z out of the face) estimated from the key points.

    For meshes without a known template placement: x along the inner eye corners, y from the
    mouth corners to the eyes (orthogonalised), z = x cross y; origin at the vertex mean.
    ``key_point_vertices`` is (5,) in :data:`KEY_POINT_NAMES` order.
    """
    v = _checks.as_array(vertices_left_mm, "vertices_left_mm", (-1, 3))
    kv = np.asarray(key_point_vertices, np.int64)
    k = dict(zip(KEY_POINT_NAMES, v[kv]))
    x = k["left_eye_inner_corner"] - k["right_eye_inner_corner"]
    x /= np.linalg.norm(x)
    y = 0.5 * (k["left_eye_inner_corner"] + k["right_eye_inner_corner"]
               - k["left_mouth_corner"] - k["right_mouth_corner"])
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    R = np.stack([x, y, np.cross(x, y)], 1)
    c = v.mean(0)
    return Placement(R, c, c)


# ----------------------------------------------------------------------------- scene and rendering


@dataclass(frozen=True, eq=False)
class SubjectMesh:
    """A triangle mesh with per-vertex UVs and an RGB texture.

    vertices_left_mm : (n, 3) float64, left camera frame, mm
    faces            : (m, 3) int64, counter-clockwise seen from outside (outward normals)
    uvs              : (n, 2) float64, v DOWN from the top of the texture; texel (i, j) has its
                       centre at ((j + 0.5) / w, (i + 0.5) / h)
    texture_rgb      : (h, w, 3) uint8
    """

    vertices_left_mm: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture_rgb: np.ndarray

    def __post_init__(self):
        n = len(self.vertices_left_mm)
        _checks.set_readonly(self, "vertices_left_mm", (-1, 3))
        _checks.set_readonly(self, "faces", (-1, 3), np.int64)
        _checks.set_readonly(self, "uvs", (n, 2))
        tex = np.asarray(self.texture_rgb)
        if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
            raise ValueError(f"texture_rgb must be (h, w, 3) uint8; got {tex.shape} {tex.dtype}")
        _checks.set_readonly(self, "texture_rgb", tex.shape, np.uint8)
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError(f"faces index outside [0, {n}); got range [{self.faces.min()}, {self.faces.max()}]")

    def vertex_normals_left(self) -> np.ndarray:
        """(n, 3) unit outward vertex normals (area-weighted), left frame."""
        from workbench.geometry import vertex_normals

        return vertex_normals(self.vertices_left_mm, self.faces)

    def skin_rgb(self) -> np.ndarray:
        """(3,) float64 0..255: the median texture colour at the vertices' UVs (the skin tone)."""
        return np.median(_bilinear(self.texture_rgb, self.uvs), axis=0).astype(np.float64) * 255.0


PANEL_STYLES = ("board", "wood")


@dataclass(frozen=True)
class Panel:
    """A skin/wood-toned rectangle painted on the wall (part of the wall: wall depth).

    rect_mm is (x0, x1, y0, y1) in mm on the wall plane, left-frame X and Y; the darker frame
    is ``frame_mm`` wide inside the rectangle.
    """

    rect_mm: tuple
    colour_rgb: tuple = (205.0, 170.0, 140.0)
    style: str = "board"                     # board (beige, low-contrast mottling) | wood (grain)
    frame_mm: float = 8.0
    noise_seed: int = 0

    def __post_init__(self):
        _checks.check_choice(self.style, "panel style", PANEL_STYLES)
        x0, x1, y0, y1 = (float(v) for v in self.rect_mm)
        if not (x1 > x0 and y1 > y0):
            raise ValueError(f"rect_mm must be (x0, x1, y0, y1) with x1 > x0 and y1 > y0; got {self.rect_mm}")
        object.__setattr__(self, "rect_mm", (x0, x1, y0, y1))
        object.__setattr__(self, "colour_rgb", tuple(float(c) for c in self.colour_rgb))

    def to_json(self) -> dict:
        return {"style": self.style, "colour_bgr": [round(c, 2) for c in self.colour_rgb[::-1]],
                "rect_mm": [round(v, 3) for v in self.rect_mm], "frame_mm": self.frame_mm,
                "noise_seed": int(self.noise_seed)}


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """A render-only ellipsoid (the hand; the hair cap when ``y_local_min_mm`` cuts it).

    centre_left_mm    : (3,) left frame, mm
    R_left_from_local : (3, 3); ``X_left = R X_local + centre``; semi-axes along local x, y, z
    semi_axes_mm      : (3,)
    colour_rgb        : (3,) 0..255 base albedo
    y_local_min_mm    : keep only the surface with local y >= this (an open cap); -inf = whole
    texture           : "skin" (mottled) | "hair" (strands running down from the crown)
    details           : JSON-ready parameters for ``gt/meta.json`` (in the README's keys)
    """

    name: str
    centre_left_mm: np.ndarray
    R_left_from_local: np.ndarray
    semi_axes_mm: np.ndarray
    colour_rgb: np.ndarray
    y_local_min_mm: float = -math.inf
    texture: str = "skin"
    noise_seed: int = 0
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        _checks.check_choice(self.name, "object name", RENDER_ONLY_NAMES)
        _checks.check_choice(self.texture, "texture", ("skin", "hair"))
        _checks.set_readonly(self, "centre_left_mm", (3,))
        _checks.set_readonly(self, "R_left_from_local", (3, 3))
        _checks.set_readonly(self, "semi_axes_mm", (3,))
        _checks.set_readonly(self, "colour_rgb", (3,))
        if np.any(self.semi_axes_mm <= 0):
            raise ValueError(f"semi_axes_mm must be > 0; got {self.semi_axes_mm.tolist()}")

    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        lo = -self.semi_axes_mm.copy()
        lo[1] = max(lo[1], min(self.y_local_min_mm, self.semi_axes_mm[1]))
        return lo, self.semi_axes_mm

    def hit_t(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, near: float) -> np.ndarray:
        """(k,) ray parameter of the first hit (inf: none) of rays o + t d in the local frame.

        o : (3,) local origin; dx, dy, dz : (k,) local directions (1-D arrays keep it fast).
        """
        a0, a1, a2 = (float(v) for v in self.semi_axes_mm)
        ox, oy, oz = float(o[0]) / a0, float(o[1]) / a1, float(o[2]) / a2   # unit-sphere coordinates
        ux, uy, uz = dx / a0, dy / a1, dz / a2
        A = ux * ux + uy * uy + uz * uz
        B = 2.0 * (ux * ox + uy * oy + uz * oz)
        C = ox * ox + oy * oy + oz * oz - 1.0
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        t = np.full(len(dx), np.inf)
        for root in ((-B + sq) / (2.0 * A), (-B - sq) / (2.0 * A)):   # far root first: the near one wins
            ok = (disc > 0) & (root > near) & ((o[1] + root * dy) >= self.y_local_min_mm)
            t = np.where(ok, root, t)
        return t

    def surface(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local hit points (m, 3) and (unnormalized) local normals (m, 3) of rays o + t d (d: (m, 3))."""
        p = o + t[:, None] * d
        return p, p / self.semi_axes_mm ** 2                       # gradient of |p / a|^2

    def albedo(self, p_local: np.ndarray) -> np.ndarray:
        """(k, 3) float32 0..1 albedo of local surface points (k, 3)."""
        q = p_local / self.semi_axes_mm
        theta = np.arccos(np.clip(q[:, 1], -1.0, 1.0)) / np.pi         # 0 at the top, 1 at the bottom
        phi = (np.arctan2(q[:, 0], q[:, 2]) / (2 * np.pi)) % 1.0
        base = self.colour_rgb.astype(np.float32) / 255.0
        if self.texture == "hair":
            strands = _lookup(_noise_texture(self.noise_seed, (6, 420), (64, 2048)), phi, theta, wrap=True)
            clumps = _lookup(_noise_texture(self.noise_seed + 1, (4, 40), (64, 512)), phi, theta, wrap=True)
            gain = 1.0 + 1.6 * strands + 0.5 * clumps                 # high-contrast strands, dark roots
            return np.clip(base * gain[:, None], 0.0, 1.0)
        mottle = _lookup(_noise_texture(self.noise_seed, (12, 24), (256, 512)), phi, theta, wrap=True)
        fine = _lookup(_noise_texture(self.noise_seed + 1, (60, 120), (256, 512)), phi, theta, wrap=True)
        g = 1.0 + 0.5 * mottle + 0.25 * fine
        red = 1.0 + 0.25 * mottle                                       # blotchy: the red channel varies most
        return np.clip(base * np.stack([g * red, g, g], 1), 0.0, 1.0)


@dataclass(frozen=True, eq=False)
class NeckCylinder:
    """A render-only neck: an elliptic cylinder along local -y from a closed top, widening downwards.

    top_centre_left_mm : (3,) centre of the closed top ellipse (hidden inside the head)
    R_left_from_local  : (3, 3); local y = up the neck, x across, z front-back
    radii_x_z_mm       : (2,) at the top; radii grow by ``widening`` (fraction) over ``length_mm``
    jaw_y_local_mm     : local y of the chin: the neck is darker just below it
    """

    top_centre_left_mm: np.ndarray
    R_left_from_local: np.ndarray
    radii_x_z_mm: np.ndarray
    length_mm: float
    colour_rgb: np.ndarray
    widening: float = 0.12
    jaw_y_local_mm: float = 0.0
    noise_seed: int = 0
    details: dict = field(default_factory=dict)
    name: str = "neck"

    def __post_init__(self):
        _checks.set_readonly(self, "top_centre_left_mm", (3,))
        _checks.set_readonly(self, "R_left_from_local", (3, 3))
        _checks.set_readonly(self, "radii_x_z_mm", (2,))
        _checks.set_readonly(self, "colour_rgb", (3,))
        if np.any(self.radii_x_z_mm <= 0) or not self.length_mm > 0 or not self.widening >= 0:
            raise ValueError(f"neck radii, length must be > 0 and widening >= 0; got {self.radii_x_z_mm.tolist()}, "
                             f"{self.length_mm}, {self.widening}")

    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        rx, rz = self.radii_x_z_mm * (1.0 + self.widening)
        return np.array([-rx, -self.length_mm, -rz]), np.array([rx, 0.0, rz])

    @property
    def centre_left_mm(self) -> np.ndarray:
        return self.top_centre_left_mm

    def hit_t(self, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, near: float) -> np.ndarray:
        """(k,) ray parameter of the first hit (inf: none); local origin o (3,), directions (k,) each."""
        ox, oy, oz = (float(v) for v in o)
        rx2, rz2 = (float(v) for v in self.radii_x_z_mm ** 2)
        g = self.widening / self.length_mm                      # radii scale k(y) = 1 - g y (y <= 0)
        e0, e1 = 1.0 - g * oy, g * dy                           # k along the ray = e0 - e1 t
        A = rz2 * dx * dx + rx2 * dz * dz - rx2 * rz2 * e1 * e1
        B = 2.0 * (rz2 * ox * dx + rx2 * oz * dz + rx2 * rz2 * e0 * e1)
        C = rz2 * ox * ox + rx2 * oz * oz - rx2 * rz2 * e0 * e0
        disc = B * B - 4.0 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        safe_a = np.where(np.abs(A) > 1e-12, A, 1e-12)
        t = np.full(len(dx), np.inf)
        for root in ((-B + sq) / (2.0 * safe_a), (-B - sq) / (2.0 * safe_a)):
            y = oy + root * dy
            ok = (disc > 0) & (root > near) & (y <= 0.0) & (y >= -self.length_mm) & (root < t)
            t = np.where(ok, root, t)
        # the closed top (y = 0)
        tc = -oy / np.where(np.abs(dy) > 1e-12, dy, 1e-12)
        px, pz = ox + tc * dx, oz + tc * dz
        cap = (tc > near) & (px * px / rx2 + pz * pz / rz2 <= 1.0) & (tc < t)
        return np.where(cap, tc, t)

    def surface(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local hit points (m, 3) and (unnormalized) local normals (m, 3) of rays o + t d."""
        p = o + t[:, None] * d
        rx2, rz2 = self.radii_x_z_mm ** 2
        g = self.widening / self.length_mm
        k = 1.0 - g * p[:, 1]
        n = np.stack([rz2 * p[:, 0], rx2 * rz2 * g * k, rx2 * p[:, 2]], 1)
        n[np.abs(p[:, 1]) < 1e-9] = (0.0, 1.0, 0.0)            # on the closed top
        return p, n

    def albedo(self, p_local: np.ndarray) -> np.ndarray:
        phi = (np.arctan2(p_local[:, 0], p_local[:, 2]) / (2 * np.pi)) % 1.0
        yy = np.clip(-p_local[:, 1] / self.length_mm, 0.0, 1.0)
        mottle = _lookup(_noise_texture(self.noise_seed, (10, 16), (256, 512)), phi, yy, wrap=True)
        fine = _lookup(_noise_texture(self.noise_seed + 1, (50, 80), (256, 512)), phi, yy, wrap=True)
        # darker under the jaw: occluded from the light by the chin, fading over ~35 mm
        below = np.maximum(self.jaw_y_local_mm - p_local[:, 1], 0.0)
        shadow = 1.0 - 0.45 * np.exp(-below / 40.0)
        g = (1.0 + 0.45 * mottle + 0.2 * fine) * shadow
        return np.clip(self.colour_rgb.astype(np.float32) / 255.0 * g[:, None], 0.0, 1.0)


RENDER_ONLY_NAMES = ("hand", "neck", "hair")
# label of what a pixel-centre ray hits first (RenderedView.labels)
LABELS = {"wall": 0, "face": 1, "panel": 2, "hand": 3, "neck": 4, "hair": 5}


@dataclass(frozen=True)
class Scene:
    """Everything but the face: the wall (with an optional board on it), the light, and
    render-only objects (hand, neck, hair) that appear in images and depth maps only.

    The wall is the plane Z = ``wall_z_left_mm`` of the left frame (fronto-parallel to the left
    camera), patterned as a function of its (X, Y) in mm, so both views see one wall.
    ``light_direction_left`` points from the scene towards the (directional) light.
    """

    wall_z_left_mm: float = 1200.0
    wall_colour: str = "slate"               # a key of WALL_COLOURS_RGB
    wall_style: str = "tiles"                # plain | tiles | stripes
    wall_period_mm: float = 180.0            # tile size or stripe pair width
    wall_seed: int = 0                       # seed of the wall's mottling
    light_direction_left: tuple = (-0.18, -0.47, -0.864)   # towards the light: up-left, in front
    ambient: float = 0.45
    diffuse: float = 0.6
    panel: Panel | None = None               # a board painted on the wall
    objects: tuple = ()                      # Ellipsoid / NeckCylinder, render-only

    def __post_init__(self):
        _checks.check_choice(self.wall_style, "wall_style", WALL_STYLES)
        _checks.check_choice(self.wall_colour, "wall_colour", WALL_COLOURS_RGB)
        if not self.wall_z_left_mm > 0:
            raise ValueError(f"wall_z_left_mm must be > 0; got {self.wall_z_left_mm}")
        if not self.wall_period_mm > 0:
            raise ValueError(f"wall_period_mm must be > 0; got {self.wall_period_mm}")
        if not np.linalg.norm(self.light_direction_left) > 0:
            raise ValueError(f"light_direction_left must be non-zero; got {self.light_direction_left}")
        if self.panel is not None and not isinstance(self.panel, Panel):
            raise TypeError(f"panel must be a Panel or None; got {type(self.panel).__name__}")
        object.__setattr__(self, "objects", tuple(self.objects))
        for obj in self.objects:
            if not isinstance(obj, (Ellipsoid, NeckCylinder)):
                raise TypeError(f"objects must be Ellipsoid or NeckCylinder; got {type(obj).__name__}")

    @property
    def light_unit_left(self) -> np.ndarray:
        d = np.asarray(self.light_direction_left, float)
        return d / np.linalg.norm(d)

    def to_json(self) -> tuple[dict, list]:
        """(``background`` section, unit light direction) for ``gt/meta.json``."""
        bg = {"Z": float(self.wall_z_left_mm), "colour": self.wall_colour,
              "colour_rgb": list(WALL_COLOURS_RGB[self.wall_colour]), "style": self.wall_style,
              "period_mm": float(self.wall_period_mm), "noise_seed": int(self.wall_seed)}
        if self.panel is not None:
            bg["panel"] = self.panel.to_json()
        return bg, self.light_unit_left.tolist()


@dataclass(frozen=True)
class RenderConfig:
    """Renderer settings."""

    supersampling: int = 3        # s x s samples per pixel, box-filtered (3: one sits on the centre)
    noise_sigma: float = 1.0      # Gaussian sensor noise, grey levels (0..255), per channel
    near_mm: float = 1.0          # triangles with a vertex closer than this are dropped

    def __post_init__(self):
        if not isinstance(self.supersampling, int) or self.supersampling < 1:
            raise ValueError(f"supersampling must be an integer >= 1; got {self.supersampling!r}")
        if not self.noise_sigma >= 0:
            raise ValueError(f"noise_sigma must be >= 0; got {self.noise_sigma}")

    def to_json(self, scene: Scene) -> dict:
        return {
            "name": "workbench.synth.synthetic ray caster (Open3D RaycastingScene / Embree; analytic wall and objects)",
            "supersampling": self.supersampling,
            "shading": f"albedo * ({scene.ambient} + {scene.diffuse} max(0, n.l)), interpolated vertex normals",
            "texture_lookup": "bilinear, texel centres at (j + 0.5) / w",
            "noise_sigma": self.noise_sigma,
            "shadows": "none",
            "rays": "one per supersample through the raw pixel grid (integer = pixel centre), undistorted "
                    "exactly (cv2.undistortPoints to convergence); depth from the pixel-centre ray",
        }


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One camera's render.

    image_rgb : (h, w, 3) uint8, after the camera effects
    depth_mm  : (h, w) float64, Z in that camera's frame of the first hit of the pixel-centre
                ray (face, render-only object or wall), mm
    mask      : (h, w) bool, face covers >= 50 % of the pixel
    coverage  : (h, w) float64, fraction of the pixel's supersamples on the face
    labels    : (h, w) uint8, what the pixel-centre ray hits (:data:`LABELS`)
    hidden_face_samples : supersamples where a render-only object lies in front of the face
                (drawn as face regardless; 0 when the objects are placed as they should be)
    """

    image_rgb: np.ndarray
    depth_mm: np.ndarray
    mask: np.ndarray
    coverage: np.ndarray
    labels: np.ndarray | None = None
    hidden_face_samples: int = 0

    def __post_init__(self):
        h, w = self.depth_mm.shape
        _checks.set_readonly(self, "image_rgb", (h, w, 3), np.uint8)
        _checks.set_readonly(self, "depth_mm", (h, w))
        _checks.set_readonly(self, "mask", (h, w), bool)
        _checks.set_readonly(self, "coverage", (h, w))
        if self.labels is None:
            object.__setattr__(self, "labels", np.where(self.mask, LABELS["face"], LABELS["wall"]))
        _checks.set_readonly(self, "labels", (h, w), np.uint8)

    def depth_png(self) -> np.ndarray:
        """(h, w) uint16 depth in 0.1 mm units (the ``gt/depth_*.png`` encoding)."""
        d = np.round(self.depth_mm * DEPTH_UNITS_PER_MM)
        if d.max() > np.iinfo(np.uint16).max:
            raise ValueError(f"depth_mm exceeds {np.iinfo(np.uint16).max / DEPTH_UNITS_PER_MM} mm; got {d.max() / 10}")
        return d.astype(np.uint16)

    def mask_png(self) -> np.ndarray:
        """(h, w) uint8, 255 on the face, 0 elsewhere."""
        return (self.mask * 255).astype(np.uint8)


# ----------------------------------------------------------------------------- textures


@lru_cache(maxsize=4)
def _wall_mottle(seed: int) -> np.ndarray:
    """(1000, 1000) float32 smooth mottling of a 4 x 4 m wall patch (4 mm per texel), mean 0."""
    import cv2

    rng = np.random.default_rng(seed)
    n_tex = _WALL_TEXELS
    mot = np.zeros((n_tex, n_tex), np.float32)
    for cells, amp in ((8, 0.06), (40, 0.035), (250, 0.02)):
        g = rng.standard_normal((cells, cells)).astype(np.float32)
        mot += amp * cv2.resize(g, (n_tex, n_tex), interpolation=cv2.INTER_CUBIC)
    mot.setflags(write=False)
    return mot


_WALL_TEXELS, _WALL_MM_PER_TEXEL = 1000, 4.0


@lru_cache(maxsize=32)
def _noise_texture(seed: int, cells: tuple, size: tuple) -> np.ndarray:
    """(size) float32 smooth noise, about N(0, 0.1): (cells) Gaussian values, cubic-resized."""
    import cv2

    g = np.random.default_rng(seed).standard_normal(cells).astype(np.float32)
    tex = 0.1 * cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    tex.setflags(write=False)
    return tex


def _lookup(tex: np.ndarray, u: np.ndarray, v: np.ndarray, wrap: bool = False) -> np.ndarray:
    """Bilinear (k,) lookup of a 2-D float32 noise texture at u, v in [0, 1] (u along columns).

    Texel centres at (j + 0.5) / w; v is clamped, u wraps around when ``wrap`` (an angle).
    """
    h, w = tex.shape
    x = np.asarray(u, np.float32) * np.float32(w) - np.float32(0.5)
    y = np.asarray(v, np.float32) * np.float32(h) - np.float32(0.5)
    if wrap:   # cv2.remap wraps both axes: clamp the rows here
        y = np.clip(y, 0.0, h - 1.0)
    return _remap(tex, x, y, wrap)


def _remap(tex: np.ndarray, x: np.ndarray, y: np.ndarray, wrap: bool = False) -> np.ndarray:
    """cv2.remap (bilinear, border replicated or wrapped) of a 2-D float32 texture at any number of points."""
    import cv2

    shape = np.shape(x)
    x = np.asarray(x, np.float32).ravel()
    y = np.asarray(y, np.float32).ravel()
    n = len(x)
    cols = 4096                                   # remap maps must stay below 32767 per side
    rows = max(1, -(-n // cols))
    pad = rows * cols - n
    xm = np.pad(x, (0, pad)).reshape(rows, cols)
    ym = np.pad(y, (0, pad)).reshape(rows, cols)
    out = cv2.remap(tex, xm, ym, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE)
    return out.ravel()[:n].reshape(shape)


def _wall_albedo(X: np.ndarray, Y: np.ndarray, scene: Scene) -> np.ndarray:
    """Albedo (..., 3) float32 in [0, 1] of wall points (X, Y) in mm (left frame), any shape."""
    X = np.asarray(X, np.float32)
    Y = np.asarray(Y, np.float32)
    half = _WALL_TEXELS / 2 - 0.5
    # bilinear mottling lookup (outside the patch the border texel repeats)
    gain = 1.0 + _remap(_wall_mottle(scene.wall_seed), X / _WALL_MM_PER_TEXEL + half, Y / _WALL_MM_PER_TEXEL + half)
    p = np.float32(scene.wall_period_mm)
    if scene.wall_style == "tiles":
        half_grout = np.float32(0.0175) * p
        gx = np.abs(np.mod(X + 0.5 * p, p) - 0.5 * p) < half_grout
        gy = np.abs(np.mod(Y + 0.5 * p, p) - 0.5 * p) < half_grout
        tile_id = np.floor(X / p) * np.float32(7.919) + np.floor(Y / p) * np.float32(10.4729)
        gain *= 1.0 + np.float32(0.05) * np.sin(tile_id)  # each tile its own shade
        gain[gx | gy] = 0.62
    elif scene.wall_style == "stripes":
        gain *= np.where(np.mod(X, p) < 0.5 * p, np.float32(1.0), np.float32(0.84))
    base = np.asarray(WALL_COLOURS_RGB[scene.wall_colour], np.float32) / 255.0
    return np.clip(gain[..., None] * base, 0.0, 1.0)


def _panel_albedo(X: np.ndarray, Y: np.ndarray, panel: Panel) -> np.ndarray:
    """(k, 3) float32 albedo of board points (k,) in wall mm."""
    x0, x1, y0, y1 = panel.rect_mm
    u = (X - x0) / (x1 - x0)
    v = (Y - y0) / (y1 - y0)
    base = np.asarray(panel.colour_rgb, np.float32) / 255.0
    if panel.style == "wood":
        # grain along the board's height: stripes bent by a slow noise, plus fibre noise
        bend = _lookup(_noise_texture(panel.noise_seed, (8, 6), (256, 256)), u, v)
        fibre = _lookup(_noise_texture(panel.noise_seed + 1, (40, 400), (256, 2048)), u, v)
        grain = np.sin(2 * np.pi * (u * 14.0 + 6.0 * bend))
        gain = 1.0 + 0.07 * grain + 0.6 * fibre
    else:
        # a low-contrast mottled board (the README's "board" style)
        gain = (1.0 + 0.45 * _lookup(_noise_texture(panel.noise_seed, (10, 8), (256, 256)), u, v)
                + 0.2 * _lookup(_noise_texture(panel.noise_seed + 1, (80, 60), (512, 512)), u, v))
    f = panel.frame_mm
    frame = (X - x0 < f) | (x1 - X < f) | (Y - y0 < f) | (y1 - Y < f)
    gain = np.where(frame, gain * 0.8, gain)                   # the darker frame
    return np.clip(gain[:, None] * base, 0.0, 1.0).astype(np.float32)


def _bilinear(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(k, 2) UVs (v down, texel centres at (j + 0.5) / w) -> (k, 3) float32 RGB in [0, 1].

    ``tex`` is (h, w, 3) uint8, or float32 already scaled to [0, 1].
    """
    h, w = tex.shape[:2]
    x = np.clip(uv[:, 0] * w - 0.5, 0.0, w - 1.0)
    y = np.clip(uv[:, 1] * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(x.astype(np.int64), w - 2)
    y0 = np.minimum(y.astype(np.int64), h - 2)
    ax, ay = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
    t = (tex if tex.dtype == np.float32 else tex.astype(np.float32) / np.float32(255.0)).reshape(-1, 3)
    i = y0 * w + x0                                              # flat texel index: np.take is the fast gather
    return ((1 - ax) * (1 - ay) * np.take(t, i, 0) + ax * (1 - ay) * np.take(t, i + 1, 0)
            + (1 - ax) * ay * np.take(t, i + w, 0) + ax * ay * np.take(t, i + w + 1, 0))


# ----------------------------------------------------------------------------- capture conditions


EFFECTS_ORDER = "defocus blur -> gain * cast -> noise -> 8-bit rounding -> JPEG round trip"
SKIN_CLUTTER_TYPES = ("none", "hand", "panel")
# hard_conditions are listed in this order (stereo_hard_dev README)
CONDITION_NAMES = ("skin_clutter", "neck", "hair", "photometric_mismatch", "defocus_blur", "jpeg_artefacts",
                   "high_resolution", "lens_distortion", "large_head_yaw")
LARGE_YAW_DEG = 8.0  # |yaw| above the dev sets' +-8 deg counts as large_head_yaw


def _floats(value, name: str, n: int) -> tuple:
    arr = _checks.as_array(value, name, (n,))
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class ViewConditions:
    """What one camera does to its image: lens distortion and the camera effects.

    The effects apply in the order ``defocus blur -> gain * cast -> noise -> 8-bit rounding ->
    JPEG round trip``: ``image = jpeg(clip(round(gain * cast * blur(render) + N(0, sigma))))``.
    """

    blur_sigma_px: float = 0.0                    # Gaussian defocus, px of this image; 0 = sharp
    gain: float = 1.0                             # exposure gain
    cast_rgb: tuple = (1.0, 1.0, 1.0)             # per-channel colour cast (R, G, B factors)
    noise_sigma: float | None = None              # sensor noise, grey levels; None = RenderConfig's
    jpeg_quality: int | None = None               # cv2 JPEG quality 1..100 (4:2:0); None = no JPEG
    dist_coeffs: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)  # OpenCV [k1, k2, p1, p2, k3]

    def __post_init__(self):
        if not self.blur_sigma_px >= 0:
            raise ValueError(f"blur_sigma_px must be >= 0; got {self.blur_sigma_px}")
        if not self.gain > 0:
            raise ValueError(f"gain must be > 0; got {self.gain}")
        cast = _floats(self.cast_rgb, "cast_rgb", 3)
        if min(cast) <= 0:
            raise ValueError(f"cast_rgb factors must be > 0; got {cast}")
        object.__setattr__(self, "cast_rgb", cast)
        if self.noise_sigma is not None and not self.noise_sigma >= 0:
            raise ValueError(f"noise_sigma must be >= 0 or None; got {self.noise_sigma}")
        if self.jpeg_quality is not None:
            if isinstance(self.jpeg_quality, bool) or int(self.jpeg_quality) != self.jpeg_quality \
                    or not 1 <= self.jpeg_quality <= 100:
                raise ValueError(f"jpeg_quality must be an integer in [1, 100] or None; got {self.jpeg_quality!r}")
            object.__setattr__(self, "jpeg_quality", int(self.jpeg_quality))
        object.__setattr__(self, "dist_coeffs", _floats(self.dist_coeffs, "dist_coeffs", 5))

    @property
    def has_distortion(self) -> bool:
        return any(self.dist_coeffs)

    def effects_json(self, default_noise_sigma: float) -> dict:
        """This view's ``renderer.camera_effects`` entry (the stereo_hard_dev keys; BGR order)."""
        out = {"noise_sigma": self.noise(default_noise_sigma)}
        if self.blur_sigma_px:
            out["blur_sigma"] = self.blur_sigma_px
        if self.gain != 1.0 or self.cast_rgb != (1.0, 1.0, 1.0):
            out["gain"] = self.gain
            out["cast_bgr"] = list(self.cast_rgb[::-1])
        if self.jpeg_quality is not None:
            out["jpeg_quality"] = self.jpeg_quality
        return out

    def noise(self, default_noise_sigma: float) -> float:
        return float(default_noise_sigma if self.noise_sigma is None else self.noise_sigma)


@dataclass(frozen=True)
class CaptureConditions:
    """The conditions of a real capture, as options of the synthetic rig.

    Defaults reproduce the plain dev-set renders. ``skin_clutter``, ``neck`` and ``hair`` add
    objects to the scene (placed from the face by :func:`place_condition_objects`; the hand,
    neck and hair are render-only: in the images and depth maps, never in the mesh or masks).
    ``left`` / ``right`` are per-camera lens and camera effects. ``head_yaw_deg`` is a pose
    condition used by :func:`build_test_capture` (None: the usual small random yaw).
    The meaning of each condition: ``../shared/data/stereo_hard_dev/README.md``.

    Examples
    --------
    >>> c = conditions_preset("neck", "jpeg_artefacts")
    >>> c.neck, c.left.jpeg_quality, c.right.jpeg_quality
    (True, 76, 83)
    >>> c.names()
    ['neck', 'jpeg_artefacts']
    """

    skin_clutter: str = "none"        # none | hand (a blob beside the lower face) | panel (a board on the wall)
    panel_style: str = "board"        # board | wood, for skin_clutter="panel"
    neck: bool = False
    hair: bool = False
    head_yaw_deg: float | None = None  # build_test_capture's head yaw, deg (+ turns the face to the image's left)
    left: ViewConditions = ViewConditions()
    right: ViewConditions = ViewConditions()

    def __post_init__(self):
        _checks.check_choice(self.skin_clutter, "skin_clutter", SKIN_CLUTTER_TYPES)
        _checks.check_choice(self.panel_style, "panel_style", PANEL_STYLES)
        for name in ("neck", "hair"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool; got {getattr(self, name)!r}")
        if self.head_yaw_deg is not None and not -30.0 <= self.head_yaw_deg <= 30.0:
            raise ValueError(f"head_yaw_deg must lie in [-30, 30] or be None; got {self.head_yaw_deg}")
        for side in SIDES:
            if not isinstance(getattr(self, side), ViewConditions):
                raise TypeError(f"{side} must be a ViewConditions; got {type(getattr(self, side)).__name__}")

    def view(self, side: str) -> ViewConditions:
        return getattr(self, _checks.check_choice(side, "side", SIDES))

    @property
    def render_only_names(self) -> tuple:
        """Names of the render-only objects these conditions add, in RENDER_ONLY_NAMES order."""
        on = {"hand": self.skin_clutter == "hand", "neck": self.neck, "hair": self.hair}
        return tuple(n for n in RENDER_ONLY_NAMES if on[n])

    def names(self, image_scale: float = 1.0) -> list:
        """The ``hard_conditions`` list (README order) of these conditions at this image scale."""
        views = (self.left, self.right)
        on = {
            "skin_clutter": self.skin_clutter != "none",
            "neck": self.neck,
            "hair": self.hair,
            "photometric_mismatch": any(v.gain != 1.0 or v.cast_rgb != (1.0, 1.0, 1.0) or v.noise_sigma is not None
                                        for v in views),
            "defocus_blur": any(v.blur_sigma_px > 0 for v in views),
            "jpeg_artefacts": any(v.jpeg_quality is not None for v in views),
            "high_resolution": image_scale > 1.0,
            "lens_distortion": any(v.has_distortion for v in views),
            "large_head_yaw": self.head_yaw_deg is not None and abs(self.head_yaw_deg) > LARGE_YAW_DEG,
        }
        return [n for n in CONDITION_NAMES if on[n]]


# One preset per single condition, with the stereo_hard_dev parameters (casts converted to RGB).
PRESETS = {
    "none": CaptureConditions(),
    "hand": CaptureConditions(skin_clutter="hand"),
    "panel": CaptureConditions(skin_clutter="panel"),
    "wood_panel": CaptureConditions(skin_clutter="panel", panel_style="wood"),
    "neck": CaptureConditions(neck=True),
    "hair": CaptureConditions(hair=True),
    "photometric_mismatch": CaptureConditions(
        left=ViewConditions(gain=0.93, cast_rgb=(0.96, 1.0, 1.04), noise_sigma=2.6),
        right=ViewConditions(gain=1.08, cast_rgb=(1.05, 1.0, 0.96), noise_sigma=2.1)),
    "defocus_blur": CaptureConditions(left=ViewConditions(blur_sigma_px=1.0), right=ViewConditions(blur_sigma_px=0.75)),
    "jpeg_artefacts": CaptureConditions(left=ViewConditions(jpeg_quality=76), right=ViewConditions(jpeg_quality=83)),
    "lens_distortion": CaptureConditions(left=ViewConditions(dist_coeffs=(-0.12, 0.04, 0.0, 0.0, 0.0)),
                                         right=ViewConditions(dist_coeffs=(-0.09, 0.02, 0.0, 0.0, 0.0))),
    "large_head_yaw": CaptureConditions(head_yaw_deg=18.0),
}
PRESET_ALIASES = {"skin_clutter": "hand", "skin_clutter_hand": "hand", "skin_clutter_panel": "panel"}


def _merge_conditions(a, b, path: str):
    """Field-wise union of two condition dataclasses; a field set differently by both raises."""
    default = type(a)()
    out = {}
    for f in dataclasses.fields(a):
        va, vb, vd = getattr(a, f.name), getattr(b, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(va):
            out[f.name] = _merge_conditions(va, vb, f"{path}.{f.name}")
        elif vb == vd or va == vb:
            out[f.name] = va
        elif va == vd:
            out[f.name] = vb
        else:
            raise ValueError(f"conditions conflict on {path}.{f.name}: {va!r} and {vb!r}")
    return type(a)(**out)


def conditions_preset(*names: str) -> CaptureConditions:
    """The union of named single-condition presets (:data:`PRESETS`), e.g. ``("neck", "hair")``.

    Names may also come comma-separated in one string. ``high_resolution`` is not a preset:
    pass ``image_scale=2`` to :func:`make_test_capture`. Conflicting presets (``hand`` and
    ``panel``) raise ValueError.
    """
    out = CaptureConditions()
    for item in names:
        for name in (n.strip() for n in str(item).split(",")):
            if not name:
                continue
            if name == "high_resolution":
                raise ValueError("high_resolution is not a CaptureConditions preset: pass image_scale=2 (or any "
                                 "scale) to make_test_capture / build_test_capture")
            name = PRESET_ALIASES.get(name, name)
            _checks.check_choice(name, "preset name", PRESETS)
            out = _merge_conditions(out, PRESETS[name], "conditions")
    return out


# ----------------------------------------------------------------------------- ray casting


_STRIP_SAMPLES = 1_500_000   # supersamples traced at once (bounds memory at any resolution)


@dataclass(frozen=True, eq=False)
class _ViewGeometry:
    """What one camera needs to trace rays: the face in its frame (an Embree scene) and boxes."""

    camera: Camera
    scene: Scene
    mesh: SubjectMesh
    raycaster: object               # open3d.t.geometry.RaycastingScene or None (no face triangles)
    faces: np.ndarray               # (m', 3) the triangles in the raycaster, in its primitive order
    face_box: tuple | None          # (x0, x1, y0, y1) normalized-coordinate box of the face
    object_boxes: tuple             # per scene object: box or None (= test every ray)
    uvs32: np.ndarray               # (n, 2) float32 vertex UVs
    normals32: np.ndarray           # (n, 3) float32 unit vertex normals, left frame
    texture32: np.ndarray           # (h, w, 3) float32 texture in [0, 1]
    near_mm: float


def _normalized_box(points_cam: np.ndarray, near_mm: float):
    """(x0, x1, y0, y1) box of the rays through points (k, 3) of a camera frame; None if any is behind."""
    if np.any(points_cam[:, 2] <= near_mm):
        return None
    x, y = points_cam[:, 0] / points_cam[:, 2], points_cam[:, 1] / points_cam[:, 2]
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def _prepare_view(mesh: SubjectMesh, camera: Camera, scene: Scene, near_mm: float) -> _ViewGeometry:
    import open3d as o3d

    v_cam = camera.to_cam(mesh.vertices_left_mm)               # (n, 3), rays from the origin
    faces = mesh.faces[(v_cam[mesh.faces, 2] > near_mm).all(1)]
    raycaster, box = None, None
    if len(faces):
        raycaster = o3d.t.geometry.RaycastingScene()
        raycaster.add_triangles(o3d.core.Tensor(v_cam.astype(np.float32)),
                                o3d.core.Tensor(faces.astype(np.uint32)))
        box = _normalized_box(v_cam[np.unique(faces)], near_mm)
    boxes = []
    for obj in scene.objects:
        lo, hi = obj.local_box()
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        obj_box = _normalized_box(camera.to_cam(corners @ obj.R_left_from_local.T + obj.centre_left_mm), near_mm)
        if obj_box is not None and isinstance(obj, Ellipsoid):
            obj_box = _ellipsoid_box(camera, obj) or obj_box
        boxes.append(obj_box)
    return _ViewGeometry(camera, scene, mesh, raycaster, faces, box, tuple(boxes), mesh.uvs.astype(np.float32),
                         mesh.vertex_normals_left().astype(np.float32),
                         mesh.texture_rgb.astype(np.float32) / np.float32(255.0), near_mm)


def _ellipsoid_box(camera: Camera, obj: "Ellipsoid"):
    """Exact normalized-coordinate box of an ellipsoid's outline (its dual quadric projected).

    A tangent line l of the outline satisfies l^T C* l = 0 with C* = [I | 0] Q* [I | 0]^T;
    lines x = x0 give C*11 - 2 x0 C*13 + x0^2 C*33 = 0. None if the camera is inside it.
    """
    H = np.eye(4)
    H[:3, :3] = camera.R_cam_from_left @ obj.R_left_from_local
    H[:3, 3] = camera.to_cam(obj.centre_left_mm[None])[0]
    C = (H @ np.diag(np.r_[obj.semi_axes_mm ** 2, -1.0]) @ H.T)[:3, :3]
    out = []
    for i in (0, 1):
        disc = C[i, 2] ** 2 - C[i, i] * C[2, 2]
        if not disc > 0 or not C[2, 2] > 0:
            return None
        r = np.sqrt(disc)
        out += sorted([(C[i, 2] - r) / C[2, 2], (C[i, 2] + r) / C[2, 2]])
    pad = 1e-6                                                  # float32 rays on the boundary
    return out[0] - pad, out[1] + pad, out[2] - pad, out[3] + pad


def _in_box(xs: np.ndarray, ys: np.ndarray, box) -> np.ndarray:
    if box is None:
        return np.arange(len(xs))
    x0, x1, y0, y1 = box
    return np.flatnonzero((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1))


@dataclass(frozen=True, eq=False)
class _Trace:
    label: np.ndarray       # (k,) uint8
    z_mm: np.ndarray | None  # (k,) Z of the first hit in the camera frame (None: not asked for)
    face: np.ndarray        # (k,) bool
    colour: np.ndarray | None   # (k, 3) float32 shaded colour in [0, ~1]
    hidden: int             # face samples with a render-only object in front


def _trace(g: _ViewGeometry, xs: np.ndarray, ys: np.ndarray, shade: bool) -> _Trace:
    """Trace rays (x, y, 1) of the camera frame (xs, ys: (k,) undistorted normalized coordinates).

    The ray parameter is the camera-frame Z, so every t below is a depth. Works in the dtype
    of the coordinates: float32 for the shaded supersamples, float64 for the pixel-centre depth.
    """
    cam, scene = g.camera, g.scene
    k = len(xs)
    Rt = cam.R_cam_from_left.T                                   # left_from_cam rotation
    c0, c1, c2 = (float(v) for v in cam.centre_left_mm)
    identity = not np.any(Rt - np.eye(3))
    if identity:                                                 # left camera: directions are (x, y, 1)
        dx, dy, dz = xs, ys, 1.0
    else:
        r = [[float(v) for v in row] for row in Rt]
        dx = r[0][0] * xs + r[0][1] * ys + r[0][2]
        dy = r[1][0] * xs + r[1][1] * ys + r[1][2]
        dz = r[2][0] * xs + r[2][1] * ys + r[2][2]
        if np.any(dz <= 1e-6):
            raise ValueError("camera sees past the wall's horizon (rays parallel to or away from the wall); "
                             f"camera centre {[c0, c1, c2]}, wall Z {scene.wall_z_left_mm} mm")
    z_wall = (float(scene.wall_z_left_mm) - c2) / dz             # (k,) wall depth
    if np.any(np.asarray(z_wall) <= 0):
        raise ValueError(f"the wall Z = {scene.wall_z_left_mm} mm lies behind the camera at {[c0, c1, c2]}")
    # depths are only kept where needed: the shaded pass without objects needs labels alone
    z = np.broadcast_to(z_wall, (k,)).astype(np.float64) if (scene.objects or not shade) else None
    wall_x, wall_y = c0 + z_wall * dx, c1 + z_wall * dy
    label = np.zeros(k, np.uint8)
    if scene.panel is not None:
        x0, x1, y0, y1 = scene.panel.rect_mm
        label[(wall_x >= x0) & (wall_x <= x1) & (wall_y >= y0) & (wall_y <= y1)] = LABELS["panel"]

    owner = np.full(k, -1, np.int64) if scene.objects else None  # which object is hit first
    obj_z = np.full(k, np.inf) if scene.objects else None        # nearest object hit (for the hidden count)
    hits = []
    for i, (obj, box) in enumerate(zip(scene.objects, g.object_boxes)):
        idx = _in_box(xs, ys, box)
        Ro = obj.R_left_from_local
        M = Ro.T @ Rt                                            # local_from_cam rotation
        o = Ro.T @ (cam.centre_left_mm - obj.centre_left_mm)     # (3,) camera centre, local frame
        xi, yi = xs[idx].astype(np.float64), ys[idx].astype(np.float64)
        t = obj.hit_t(o, *(M[r, 0] * xi + M[r, 1] * yi + M[r, 2] for r in range(3)), g.near_mm)
        obj_z[idx] = np.minimum(obj_z[idx], t)
        win = t < z[idx]
        z[idx[win]] = t[win]
        owner[idx[win]] = i
        label[idx[win]] = LABELS[obj.name]
        hits.append((idx, t, M, o))

    face = np.zeros(k, bool)
    idx = _in_box(xs, ys, g.face_box) if g.raycaster is not None else np.zeros(0, np.int64)
    hidden = 0
    if len(idx):
        import open3d as o3d

        rays = np.zeros((len(idx), 6), np.float32)
        rays[:, 3] = xs[idx]
        rays[:, 4] = ys[idx]
        rays[:, 5] = 1.0
        res = g.raycaster.cast_rays(o3d.core.Tensor(rays))
        t_face = res["t_hit"].numpy().astype(np.float64)
        wall_here = z_wall if np.ndim(z_wall) == 0 else z_wall[idx]
        hit = np.isfinite(t_face) & (t_face < wall_here)
        fi = idx[hit]
        if obj_z is not None:
            # the face has priority over render-only objects; count where one would hide it
            hidden = int(np.sum(obj_z[fi] < t_face[hit]))
            owner[fi] = -1
        face[fi] = True
        if z is not None:
            z[fi] = t_face[hit]
        label[fi] = LABELS["face"]
        prim = res["primitive_ids"].numpy()[hit].astype(np.int64)
        bary_uv = res["primitive_uvs"].numpy()[hit]

    colour = None
    if shade:
        light = scene.light_unit_left
        colour = np.empty((k, 3), np.float32)
        wall_shade = np.float32(scene.ambient + scene.diffuse * max(0.0, -float(light[2])))   # wall normal -z
        on = label == LABELS["wall"]
        wx, wy = np.broadcast_to(wall_x, (k,)), np.broadcast_to(wall_y, (k,))
        colour[on] = _wall_albedo(wx[on], wy[on], scene) * wall_shade
        if scene.panel is not None:
            on = label == LABELS["panel"]
            colour[on] = _panel_albedo(wx[on], wy[on], scene.panel) * wall_shade
        for i, (obj, (idx_o, t_o, M, o)) in enumerate(zip(scene.objects, hits)):
            mine = owner[idx_o] == i
            if not mine.any():
                continue
            sel = idx_o[mine]
            d_loc = np.stack([xs[sel].astype(np.float64), ys[sel].astype(np.float64), np.ones(len(sel))], 1) @ M.T
            p_local, n = obj.surface(o, d_loc, t_o[mine])
            n = n / np.linalg.norm(n, axis=1, keepdims=True)
            n *= np.where(np.einsum("ij,ij->i", n, d_loc) > 0, -1.0, 1.0)[:, None]   # face the viewer
            shade_o = scene.ambient + scene.diffuse * np.maximum(0.0, n @ (obj.R_left_from_local.T @ light))
            colour[sel] = obj.albedo(p_local) * shade_o[:, None].astype(np.float32)
        if face.any():
            f = g.faces[prim]                                         # (h, 3)
            b = np.stack([1.0 - bary_uv[:, 0] - bary_uv[:, 1], bary_uv[:, 0], bary_uv[:, 1]], 1)   # (h, 3) float32
            uv = np.einsum("kj,kjc->kc", b, g.uvs32[f])
            nrm = np.einsum("kj,kjc->kc", b, g.normals32[f])
            shade_f = scene.ambient + scene.diffuse * np.maximum(0.0, (nrm @ light.astype(np.float32))
                                                                 / np.linalg.norm(nrm, axis=1))
            colour[fi] = _bilinear(g.texture32, uv) * shade_f[:, None].astype(np.float32)
    return _Trace(label, z, face, colour, hidden)


def _camera_for(camera: Camera, view: ViewConditions) -> Camera:
    """The camera with the conditions' lens distortion (if they set one)."""
    if not view.has_distortion:
        return camera
    if camera.has_distortion and not np.allclose(camera.dist_coeffs, view.dist_coeffs, rtol=0, atol=0):
        raise ValueError(f"camera already has dist_coeffs {camera.dist_coeffs.tolist()}; conditions ask for "
                         f"{list(view.dist_coeffs)}")
    return camera.with_distortion(view.dist_coeffs)


def _camera_effects(img: np.ndarray, view: ViewConditions, noise_sigma: float, seed: int) -> np.ndarray:
    """(h, w, 3) float render, 0..255 -> uint8 image, in the order of :data:`EFFECTS_ORDER`."""
    import cv2

    if view.blur_sigma_px > 0:
        img = cv2.GaussianBlur(np.ascontiguousarray(img, np.float32), (0, 0), view.blur_sigma_px,
                               borderType=cv2.BORDER_REFLECT_101)
    factor = view.gain * np.asarray(view.cast_rgb)
    if np.any(factor != 1.0):
        img = img * factor.astype(np.float32)
    if noise_sigma > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise_sigma, img.shape)
    image = np.clip(np.round(img), 0, 255).astype(np.uint8)
    if view.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, view.jpeg_quality,
                                cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420])
        if not ok:
            raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
        image = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return image


def _sample_xy(camera: Camera, u: np.ndarray, v: np.ndarray, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ys), each (len(v) * len(u),) contiguous: normalized rays of the raw-pixel grid u x v (row-major)."""
    if camera.has_distortion:   # iterative undistortion is the slow part: reuse it across captures
        xy = _undistorted_grid(camera.K.tobytes(), camera.dist_coeffs.tobytes(), u.tobytes(), v.tobytes())
        return np.ascontiguousarray(xy[:, 0], dtype), np.ascontiguousarray(xy[:, 1], dtype)
    K = camera.K
    y = (v - K[1, 2]) / K[1, 1]
    if K[0, 1] == 0:
        x = (u - K[0, 2]) / K[0, 0]
        return np.tile(x.astype(dtype), len(v)), np.repeat(y.astype(dtype), len(u))
    xs = (u[None, :] - K[0, 2] - K[0, 1] * y[:, None]) / K[0, 0]
    return xs.ravel().astype(dtype), np.repeat(y.astype(dtype), len(u))


@lru_cache(maxsize=6)
def _undistorted_grid(K: bytes, dist: bytes, u: bytes, v: bytes) -> np.ndarray:
    cam = Camera(np.frombuffer(K).reshape(3, 3), dist_coeffs=np.frombuffer(dist))
    uu, vv = np.meshgrid(np.frombuffer(u), np.frombuffer(v))
    xy = cam.normalized_rays(np.stack([uu.ravel(), vv.ravel()], 1))
    xy.setflags(write=False)
    return xy


def _box_mean(a: np.ndarray, n: int, s: int, w: int) -> np.ndarray:
    """Mean over each pixel's s x s samples: (n * s * w * s[, c]) -> (n, w[, c]) (cv2's exact area filter)."""
    import cv2

    c = a.shape[1:] if a.ndim > 1 else ()
    img = a.reshape(n * s, w * s, *c).astype(np.float32, copy=False)
    if s == 1:
        return img.copy()
    return cv2.resize(img, (w, n), interpolation=cv2.INTER_AREA)


def render_view(mesh: SubjectMesh, camera: Camera, scene: Scene = Scene(), config: RenderConfig = RenderConfig(),
                seed: int = 0, conditions: CaptureConditions = CaptureConditions(), side: str = "left") -> RenderedView:
    """Render one camera's view of a textured mesh in front of the scene's wall and objects.

    Parameters
    ----------
    mesh : SubjectMesh
        Vertices in the LEFT camera frame (mm); the camera's pose maps them into its frame.
    camera : Camera
    scene : Scene
        Wall, board, light and render-only objects (all fixed in the left frame);
        :func:`place_condition_objects` puts the objects of a :class:`CaptureConditions` there.
    config : RenderConfig
        Supersampling, default sensor noise.
    seed : int
        Seed of the sensor noise (use a different one per view).
    conditions, side : CaptureConditions, "left" | "right"
        Only ``conditions.<side>`` is used here: lens distortion (applied to ``camera``) and
        the camera effects.

    Returns
    -------
    RenderedView
        Image, depth at pixel centres (mm), mask, coverage and hit labels, all in the raw
        (distorted) image geometry.

    Examples
    --------
    >>> tri = SubjectMesh(np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]]),
    ...                    np.array([[0, 2, 1]]), np.full((3, 2), 0.5), np.full((4, 4, 3), 200, np.uint8))
    >>> cam = Camera(intrinsics(100.0, (32, 24)), image_size_px=(32, 24))
    >>> view = render_view(tri, cam, config=RenderConfig(supersampling=1, noise_sigma=0))
    >>> float(view.depth_mm[12, 16]), bool(view.mask[12, 16]), bool(view.mask[0, 0])
    (500.0, True, False)
    """
    view = conditions.view(side)
    camera = _camera_for(camera, view)
    g = _prepare_view(mesh, camera, scene, config.near_mm)
    w, h = camera.image_size_px
    s = config.supersampling
    img = np.empty((h, w, 3), np.float32)
    coverage = np.empty((h, w))
    hidden = 0
    # supersamples (float32 rays: shading only); sample (i, j) sits at ((j + .5) / s - .5, (i + .5) / s - .5)
    u = (np.arange(w * s) + 0.5) / s - 0.5
    rows = max(1, _STRIP_SAMPLES // (w * s * s))
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        n = r1 - r0
        xs, ys = _sample_xy(camera, u, (np.arange(r0 * s, r1 * s) + 0.5) / s - 0.5, np.float32)
        tr = _trace(g, xs, ys, shade=True)
        img[r0:r1] = _box_mean(tr.colour, n, s, w)
        # coverage counted exactly (a float mean of 0/1 could land a hair below 0.5)
        coverage[r0:r1] = tr.face.reshape(n, s, w, s).sum(axis=(1, 3)) / (s * s)
        hidden += tr.hidden
    # pixel centres (float64 rays): depth and what is hit
    depth = np.empty((h, w))
    labels = np.empty((h, w), np.uint8)
    rows = max(1, _STRIP_SAMPLES // w)
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        tr = _trace(g, *_sample_xy(camera, np.arange(w, dtype=np.float64), np.arange(r0, r1, dtype=np.float64)),
                    shade=False)
        depth[r0:r1] = tr.z_mm.reshape(r1 - r0, w)
        labels[r0:r1] = tr.label.reshape(r1 - r0, w)
    image = _camera_effects(img * 255.0, view, view.noise(config.noise_sigma), seed)
    return RenderedView(image, depth, coverage >= 0.5 - 1e-9, coverage, labels, hidden)


# ----------------------------------------------------------------------------- placing the condition objects

_HAIR_COLOURS_RGB = ((40, 32, 28), (60, 44, 34), (30, 28, 30), (78, 56, 40))
_BOARD_RGB = {"board": (205.0, 170.0, 140.0), "wood": (188.0, 140.0, 100.0)}
_TUCK_MM = 6.0  # render-only objects stay this far behind every face point near them (README)


def _rounded(a, nd: int = 3) -> list:
    return np.round(np.asarray(a, np.float64), nd).tolist()


def _offsets(radius_mm: float) -> np.ndarray:
    """(k, 2) lateral offsets: the centre and two rings of 8 within ``radius_mm``."""
    ang = np.arange(8) * np.pi / 4
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    return np.vstack([[0.0, 0.0], 0.5 * radius_mm * ring, radius_mm * ring])


def _place_hair(vm: np.ndarray, eye_y: float, colour_rgb, rng, seed: int, head_frame: Placement) -> Ellipsoid:
    """A dark cap above and behind the forehead, down to the temples, >= 6 mm behind the face within 20 mm."""
    width = np.ptp(vm[:, 0])
    xc = 0.5 * (vm[:, 0].min() + vm[:, 0].max())
    top = vm[:, 1].max()
    lower = eye_y - rng.uniform(0.0, 0.08) * width               # the cap ends about the temples
    cy = lower + 0.1 * width
    a = 0.62 * width * rng.uniform(0.97, 1.04)                    # wider than the face: seen at the temples
    b = top + rng.uniform(0.26, 0.32) * width - cy                # 40-50 mm of hair above the forehead border
    c = 0.7 * width
    # push the centre back until the cap's front lies >= 6 mm behind every face point within 20 mm
    p = (vm[:, None, :2] + _offsets(20.0)[None]).reshape(-1, 2)   # (n * 17, 2)
    pz = np.repeat(vm[:, 2], 17)
    q = ((p[:, 0] - xc) / a) ** 2 + ((p[:, 1] - cy) / b) ** 2
    use = (q < 1.0) & (p[:, 1] >= lower)
    cz = float(np.min(pz[use] - _TUCK_MM - c * np.sqrt(1.0 - q[use]))) if use.any() else float(vm[:, 2].min() - c)
    centre_m = np.array([xc, cy, cz])
    colour = np.asarray(colour_rgb, np.float64)
    details = {"shape": "ellipsoidal cap (model space) above/behind the forehead border, down to the temples",
               "centre_mm": _rounded(centre_m), "semi_axes_mm": _rounded([a, b, c]),
               "lower_edge_y_mm": round(float(lower), 3), "colour_bgr": _rounded(colour[::-1], 2),
               "note": "tucked >= 6 mm behind every face point within 20 mm"}
    return Ellipsoid("hair", head_frame.apply(centre_m[None])[0], head_frame.R_left_from_template,
                     np.array([a, b, c]), colour, y_local_min_mm=float(lower - cy), texture="hair",
                     noise_seed=seed, details=details)


def _place_neck(vm: np.ndarray, skin_rgb: np.ndarray, rng, seed: int, head_frame: Placement) -> NeckCylinder:
    """An elliptic cylinder below the chin, its closed top hidden in the head, >= 6 mm behind the face within 12 mm."""
    width = np.ptp(vm[:, 0])
    xc = 0.5 * (vm[:, 0].min() + vm[:, 0].max())
    chin = vm[:, 1].min()
    rx = rng.uniform(55.0, 61.0) * width / 155.0                  # 110-122 mm wide for a 155 mm face
    rz = rx * rng.uniform(0.74, 0.80)
    widening, length = 0.12, 300.0
    y_top = chin + 0.28 * width
    p = (vm[:, None, :2] + _offsets(12.0)[None]).reshape(-1, 2)
    pz = np.repeat(vm[:, 2], 17)
    k = 1.0 + widening * np.maximum(y_top - p[:, 1], 0.0) / length
    xr = (p[:, 0] - xc) / (rx * k)
    use = (p[:, 1] <= y_top) & (np.abs(xr) < 1.0)
    axis_z = float(np.min(pz[use] - _TUCK_MM - rz * k[use] * np.sqrt(1.0 - xr[use] ** 2)))
    colour = np.clip(skin_rgb * 0.95, 0, 255)
    top_m = np.array([xc, y_top, axis_z])
    details = {"shape": "elliptic cylinder below the chin (closed top hidden inside the head), model space",
               "radii_x_z_mm": _rounded([rx, rz]), "axis_z_mm": round(axis_z, 3),
               "y_range_mm": _rounded([y_top, y_top - length]), "widening": widening,
               "colour_bgr": _rounded(colour[::-1], 2),
               "note": "tucked >= 6 mm behind every face point within 12 mm; darker under the jaw"}
    return NeckCylinder(head_frame.apply(top_m[None])[0], head_frame.R_left_from_template, np.array([rx, rz]),
                        length, colour, widening, float(chin - y_top), seed, details)


def _face_distance_maps(mesh: SubjectMesh, rig: StereoRig) -> list:
    """Per view: (h, w) float32 distance (px) to the face's projected silhouette (0 on it)."""
    import cv2

    maps = []
    for cam in (rig.left, rig.right):
        w, h = cam.image_size_px
        uv = cam.project(mesh.vertices_left_mm)
        sil = np.full((h, w), 255, np.uint8)
        cv2.fillPoly(sil, [np.round(uv[f] * 16).astype(np.int32) for f in mesh.faces], 0, shift=4)
        maps.append(cv2.distanceTransform(sil, cv2.DIST_L2, 5))
    return maps


def _ellipsoid_outline(cam: Camera, centre: np.ndarray, R: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(k, 2) convex hull (px) of the projected ellipsoid (dense surface samples)."""
    import cv2

    th, ph = np.meshgrid(np.linspace(0, np.pi, 25), np.linspace(0, 2 * np.pi, 48, endpoint=False))
    unit = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    uv = cam.project((unit * axes) @ R.T + centre)
    return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)


def _place_hand(mesh: SubjectMesh, rig: StereoRig, kp_left: dict, skin_rgb: np.ndarray, rng, seed: int,
                min_gap_px: float = 12.0, attempts: int = 40) -> Ellipsoid:
    """A hand-sized skin ellipsoid beside the lower face: a separate blob, >= 10 px from the face
    silhouette (12 px asked here) and inside both images; StageError if none fits."""
    import cv2

    v = mesh.vertices_left_mm
    dist = _face_distance_maps(mesh, rig)
    width = np.ptp(v[:, 0])
    mouth_y = 0.5 * (kp_left["left_mouth_corner"][1] + kp_left["right_mouth_corner"][1])
    chin_y = v[:, 1].max()                                       # left frame: y down
    first_side = float(rng.choice([-1.0, 1.0]))
    for attempt in range(1, attempts + 1):
        side = first_side if attempt % 2 else -first_side
        axes = np.array([41.0, 57.0, 16.0]) * rng.uniform(0.8, 1.05) * width / 155.0
        R = _rot_z(side * rng.uniform(5.0, 35.0)) @ _rot_y(rng.uniform(-25.0, 25.0))
        y = mouth_y + rng.uniform(0.1, 1.1) * (chin_y - mouth_y)
        z = float(np.median(v[:, 2])) - rng.uniform(15.0, 45.0)
        half_x = float(np.sqrt(np.sum((R[0] * axes) ** 2)))
        band = v[np.abs(v[:, 1] - y) < 0.5 * axes[1]]
        band = band if len(band) else v
        edge = band[:, 0].max() if side > 0 else band[:, 0].min()
        for step in range(80):
            centre = np.array([edge + side * (half_x + 2.0 * step), y, z])
            gaps = []
            for cam, dmap in zip((rig.left, rig.right), dist):
                w, h = cam.image_size_px
                hull = _ellipsoid_outline(cam, centre, R, axes)
                if hull[:, 0].min() < 1 or hull[:, 1].min() < 1 or hull[:, 0].max() > w - 2 or hull[:, 1].max() > h - 2:
                    break                                        # outside this image
                m = np.zeros((h, w), np.uint8)
                cv2.fillConvexPoly(m, np.round(hull * 16).astype(np.int32), 1, shift=4)
                gaps.append(float(dmap[m > 0].min()))
            if len(gaps) < 2:
                break                                            # moving further out only leaves the image
            if min(gaps) >= min_gap_px:
                colour = np.clip(skin_rgb * rng.uniform(0.96, 1.04, 3), 0, 255)
                details = {"type": "hand",
                           "shape": "ellipsoid (hand-sized blob) beside the lower face, left camera frame",
                           "centre_left_mm": _rounded(centre), "semi_axes_mm": _rounded(axes),
                           "rotation_left": np.round(R, 6).tolist(), "colour_bgr": _rounded(colour[::-1], 2),
                           "placement_attempts": attempt,
                           "note": "separate skin-coloured blob: >= 10 px from the face silhouette in both views"}
                return Ellipsoid("hand", centre, R, axes, colour, texture="skin", noise_seed=seed, details=details)
    raise StageError(f"synthetic: no hand placement >= {min_gap_px} px from the face and inside both images in "
                     f"{attempts} attempts (image {rig.left.image_size_px})")


def _place_panel(mesh: SubjectMesh, rig: StereoRig, scene: Scene, style: str, rng) -> Panel:
    """A board on the wall, larger than the face and continuing behind it in both views."""
    v = mesh.vertices_left_mm
    zw = scene.wall_z_left_mm
    ranges = []
    for cam in (rig.left, rig.right):
        c = cam.centre_left_mm
        t = (zw - c[2]) / (v[:, 2] - c[2])
        p = c + t[:, None] * (v - c)                              # the face's shadow on the wall from this camera
        ranges.append((p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()))
    ranges = np.array(ranges)
    lo, hi = ranges[:, 0].max(), ranges[:, 1].min()               # wall X behind the face in both views
    if hi <= lo:
        raise StageError(f"synthetic: the face's shadows on the wall do not overlap between the views "
                         f"({ranges[:, :2].round(1).tolist()} mm); no panel can touch the face in both")
    w_sh = float(np.mean(ranges[:, 1] - ranges[:, 0]))
    h_sh = float(np.mean(ranges[:, 3] - ranges[:, 2]))
    side = float(rng.choice([-1.0, 1.0]))
    frac = rng.uniform(0.25, 0.4)
    width = rng.uniform(1.35, 1.6) * w_sh
    if side < 0:
        x1 = lo + frac * (hi - lo)
        x0 = x1 - width
    else:
        x0 = hi - frac * (hi - lo)
        x1 = x0 + width
    yc = float(np.mean(ranges[:, 2:4])) + rng.uniform(-0.08, 0.08) * h_sh
    height = rng.uniform(1.15, 1.35) * h_sh
    colour = np.clip(np.asarray(_BOARD_RGB[style]) + rng.uniform(-6.0, 6.0, 3), 0, 255)
    return Panel((x0, x1, yc - height / 2, yc + height / 2), tuple(colour.round(2)), style, 8.0,
                 int(rng.integers(2**31)))


def place_condition_objects(conditions: CaptureConditions, mesh: SubjectMesh, rig: StereoRig,
                            key_point_vertices, scene: Scene = Scene(), head_frame: Placement | None = None,
                            seed: int = 0) -> Scene:
    """The scene with the objects the conditions ask for: board, hand, neck, hair.

    Parameters
    ----------
    conditions : CaptureConditions
    mesh : SubjectMesh
        The face, left frame; its median texture colour is the skin tone of hand and neck.
    rig : StereoRig
        The hand must clear the face by >= 10 px in both views; the board must touch it in both.
    key_point_vertices : (5,) ints, :data:`KEY_POINT_NAMES` order
    scene : Scene
        Wall and light; objects already there are kept.
    head_frame : Placement or None
        Model (template) frame of the face, for the neck and hair (their ``gt/meta.json``
        numbers are in it); None: estimated from the key points.
    seed : int

    Returns
    -------
    Scene
    """
    kv = np.asarray(key_point_vertices, np.int64)
    if head_frame is None:
        head_frame = head_frame_from_key_points(mesh.vertices_left_mm, kv)
    # model-frame vertices: X_model = R^T (X_left - t)
    vm = (mesh.vertices_left_mm - head_frame.t_left_from_template_mm) @ head_frame.R_left_from_template
    kp_left = dict(zip(KEY_POINT_NAMES, mesh.vertices_left_mm[kv]))
    eye_y = float(np.mean(vm[kv[[KEY_POINT_NAMES.index("left_eye_inner_corner"),
                                 KEY_POINT_NAMES.index("right_eye_inner_corner")]], 1]))
    skin = mesh.skin_rgb()
    s_panel, s_hand, s_neck, s_hair = (int(x.generate_state(1)[0]) for x in np.random.SeedSequence(seed).spawn(4))
    panel, objects = scene.panel, list(scene.objects)
    have = {o.name for o in objects}
    for name in conditions.render_only_names:
        if name in have:
            raise ValueError(f"scene already has a {name!r} object; conditions ask for another")
    if conditions.skin_clutter == "panel":
        if panel is not None:
            raise ValueError("scene already has a panel; conditions ask for another")
        panel = _place_panel(mesh, rig, scene, conditions.panel_style, np.random.default_rng(s_panel))
    if conditions.skin_clutter == "hand":
        objects.append(_place_hand(mesh, rig, kp_left, skin, np.random.default_rng(s_hand), s_hand))
    if conditions.neck:
        objects.append(_place_neck(vm, skin, np.random.default_rng(s_neck), s_neck, head_frame))
    if conditions.hair:
        rng = np.random.default_rng(s_hair)
        colour = _HAIR_COLOURS_RGB[int(rng.integers(len(_HAIR_COLOURS_RGB)))]
        objects.append(_place_hair(vm, eye_y, colour, rng, s_hair, head_frame))
    return dataclasses.replace(scene, panel=panel, objects=tuple(objects))


# ----------------------------------------------------------------------------- a whole capture


def bilinear_depth(depth_mm: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Depth (k,) mm at sub-pixel positions (k, 2), bilinear between pixel centres."""
    h, w = depth_mm.shape
    uv = _checks.as_array(uv_px, "uv_px", (-1, 2))
    x = np.clip(uv[:, 0], 0, w - 1.0)
    y = np.clip(uv[:, 1], 0, h - 1.0)
    x0, y0 = np.minimum(x.astype(np.int64), w - 2), np.minimum(y.astype(np.int64), h - 2)
    ax, ay = x - x0, y - y0
    d = depth_mm
    return ((1 - ax) * (1 - ay) * d[y0, x0] + ax * (1 - ay) * d[y0, x0 + 1]
            + (1 - ax) * ay * d[y0 + 1, x0] + ax * ay * d[y0 + 1, x0 + 1])


@dataclass(frozen=True, eq=False)
class SyntheticCapture:
    """Both renders of one rig plus the exact key points.

    key_point_vertices : (5,) int64, mesh vertex of each of :data:`KEY_POINT_NAMES`
    uv_left_px, uv_right_px : (5, 2) float64, exact projections (raw image geometry)
    clicked_left_px, clicked_right_px : (5, 2) float64, with the simulated click noise
    visible_left, visible_right : (5,) bool, not self-occluded (exact ray test, 0.5 mm)
    rig : the rig as rendered (with the conditions' lens distortion)
    scene : the scene as rendered (with the conditions' board and render-only objects)
    """

    mesh: SubjectMesh
    rig: StereoRig
    left: RenderedView
    right: RenderedView
    key_point_vertices: np.ndarray
    uv_left_px: np.ndarray
    uv_right_px: np.ndarray
    clicked_left_px: np.ndarray
    clicked_right_px: np.ndarray
    visible_left: np.ndarray
    visible_right: np.ndarray
    click_noise_px: float
    scene: Scene = Scene()
    conditions: CaptureConditions = CaptureConditions()

    def __post_init__(self):
        _checks.set_readonly(self, "key_point_vertices", (5,), np.int64)
        for name in ("uv_left_px", "uv_right_px", "clicked_left_px", "clicked_right_px"):
            _checks.set_readonly(self, name, (5, 2))
        _checks.set_readonly(self, "visible_left", (5,), bool)
        _checks.set_readonly(self, "visible_right", (5,), bool)

    def view(self, side: str) -> RenderedView:
        return getattr(self, _checks.check_choice(side, "side", SIDES))

    def gt_landmarks_json(self) -> dict:
        """The ``gt/landmarks.json`` document (five points only; see the module docs)."""
        xyz = self.mesh.vertices_left_mm[self.key_point_vertices]
        five = {}
        for i, name in enumerate(KEY_POINT_NAMES):
            vi = int(self.key_point_vertices[i])
            five[name] = {
                "ibug": KEY_POINT_IBUG[name],
                "vertex": vi,
                "sfm_vertex": vi,
                "xyz_left": xyz[i].round(6).tolist(),
                "uv_left": self.uv_left_px[i].round(6).tolist(),
                "uv_right": self.uv_right_px[i].round(6).tolist(),
                "visible_left": bool(self.visible_left[i]),
                "visible_right": bool(self.visible_right[i]),
            }
        return {
            "frame": "left camera (OpenCV: x right, y down, z forward), mm; pixels: integer = pixel centre",
            "landmarks": [],
            "landmarks_note": "the 68-point iBUG list is not provided for workbench synthetic captures: the "
                              "workbench template has no iBUG-68 vertex table; only five_points is filled",
            "five_points": five,
            "vertex_note": "'vertex' (and its alias 'sfm_vertex', kept for readers of the dev-set format) is the "
                           "index into gt/mesh.ply, whose vertex order is the workbench template's",
        }

    def capture_landmarks_px(self) -> tuple[np.ndarray, np.ndarray]:
        """(left (5, 2), right (5, 2)) clicked positions for ``capture/landmarks.json``."""
        return self.clicked_left_px, self.clicked_right_px


def _visible(mesh: SubjectMesh, camera: Camera, points_left_mm: np.ndarray, tol_mm: float = 0.5) -> np.ndarray:
    """(k,) bool: the segment from the camera centre to each point meets no face triangle first.

    An exact ray test: a depth-map test near an occluding contour (an inner eye corner beside
    the nose at large yaw) would call visible points hidden.
    """
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices_left_mm.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    c = camera.centre_left_mm
    d = points_left_mm - c
    dist = np.linalg.norm(d, axis=1)
    rays = np.hstack([np.broadcast_to(c, d.shape), d / dist[:, None]]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return t >= dist - tol_mm


def _rig_for(rig: StereoRig, conditions: CaptureConditions) -> StereoRig:
    """The rig with the conditions' lens distortion."""
    left, right = _camera_for(rig.left, conditions.left), _camera_for(rig.right, conditions.right)
    if left is rig.left and right is rig.right:
        return rig
    return StereoRig(rig.rig, left, right)


def render_capture(mesh: SubjectMesh, rig: StereoRig, key_point_vertices, scene: Scene = Scene(),
                   config: RenderConfig = RenderConfig(), seed: int = 0, click_noise_px: float = 1.0,
                   conditions: CaptureConditions = CaptureConditions(),
                   head_frame: Placement | None = None) -> SyntheticCapture:
    """Render both views of a rig and compute the exact and "clicked" key points.

    Parameters
    ----------
    mesh : SubjectMesh
        Vertices in the left camera frame, mm.
    rig : StereoRig
    key_point_vertices : dict name -> vertex index, or (5,) ints in :data:`KEY_POINT_NAMES` order
    scene, config : Scene, RenderConfig
    seed : int
        Seeds the sensor noise of both views, the click noise and the placement of the
        conditions' objects (independent streams).
    click_noise_px : float
        sigma of the Gaussian click noise added to ``capture/landmarks.json`` (0 = exact).
    conditions : CaptureConditions
        Objects (placed by :func:`place_condition_objects`), lens distortion (the returned
        rig carries it) and per-view camera effects. ``head_yaw_deg`` is not used here.
    head_frame : Placement or None
        The face's model frame, for the neck and hair; None: estimated from the key points.

    Returns
    -------
    SyntheticCapture
    """
    if isinstance(key_point_vertices, dict):
        missing = [n for n in KEY_POINT_NAMES if n not in key_point_vertices]
        if missing:
            raise ValueError(f"key_point_vertices must name all of {list(KEY_POINT_NAMES)}; missing {missing}")
        kv = np.array([key_point_vertices[n] for n in KEY_POINT_NAMES], np.int64)
    else:
        kv = _checks.as_array(key_point_vertices, "key_point_vertices", (5,), np.int64)
    n = len(mesh.vertices_left_mm)
    if kv.min() < 0 or kv.max() >= n:
        raise ValueError(f"key_point_vertices must index the mesh's {n} vertices; got {kv.tolist()}")
    if not click_noise_px >= 0:
        raise ValueError(f"click_noise_px must be >= 0; got {click_noise_px}")
    if not isinstance(conditions, CaptureConditions):
        raise TypeError(f"conditions must be a CaptureConditions; got {type(conditions).__name__}")
    # spawn(4): the first three streams are those of spawn(3), so plain captures render as before
    s_left, s_right, s_click, s_objects = (int(x.generate_state(1)[0]) for x in np.random.SeedSequence(seed).spawn(4))
    rig = _rig_for(rig, conditions)
    xyz = mesh.vertices_left_mm[kv]
    uv_l, uv_r = rig.left.project(xyz), rig.right.project(xyz)
    w, h = rig.left.image_size_px
    for name, uv in (("left", uv_l), ("right", uv_r)):
        if np.any(uv < -0.5) or np.any(uv[:, 0] > w - 0.5) or np.any(uv[:, 1] > h - 0.5):
            raise ValueError(f"key points fall outside the {name} image ({w}x{h}); got {uv.round(1).tolist()}")
    if conditions.skin_clutter != "none" or conditions.neck or conditions.hair:
        scene = place_condition_objects(conditions, mesh, rig, kv, scene, head_frame, s_objects)
    left = render_view(mesh, rig.left, scene, config, s_left, conditions, "left")
    right = render_view(mesh, rig.right, scene, config, s_right, conditions, "right")
    rng = np.random.default_rng(s_click)
    lo, hi = np.array([-0.5, -0.5]), np.array([w - 0.5, h - 0.5])
    click_l = np.clip(uv_l + rng.normal(0.0, click_noise_px, (5, 2)), lo, hi) if click_noise_px else uv_l.copy()
    click_r = np.clip(uv_r + rng.normal(0.0, click_noise_px, (5, 2)), lo, hi) if click_noise_px else uv_r.copy()
    vis_l, vis_r = (_visible(mesh, cam, xyz) for cam in (rig.left, rig.right))
    return SyntheticCapture(mesh, rig, left, right, kv, uv_l, uv_r, click_l, click_r, vis_l, vis_r,
                            float(click_noise_px), scene, conditions)


# ----------------------------------------------------------------------------- test captures

NATIVE_IMAGE_SIZE_PX = (640, 480)
NATIVE_FOCAL_PX = 1000.0
MAX_VIEW_ANGLE_DEG = 28.0  # build_test_capture keeps head yaw + right-camera yaw below this


def scaled_image(image_scale: float) -> tuple[tuple[int, int], float]:
    """((width, height), focal px) at ``image_scale`` times the native 640 x 480, f = 1000 px.

    >>> scaled_image(2.0)
    ((1280, 960), 2000.0)
    """
    if not 0.25 <= image_scale <= 8.0:
        raise ValueError(f"image_scale must lie in [0.25, 8]; got {image_scale}")
    w, h = (int(round(n * image_scale)) for n in NATIVE_IMAGE_SIZE_PX)
    return (w, h), NATIVE_FOCAL_PX * w / NATIVE_IMAGE_SIZE_PX[0]   # same horizontal field of view


def _gap_px(mask: np.ndarray, blob: np.ndarray) -> float:
    """Smallest distance (px, pixel centres) from a blob's pixels to the mask; inf if either is empty."""
    import cv2

    if not mask.any() or not blob.any():
        return math.inf
    d = cv2.distanceTransform(np.where(mask, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
    return float(d[blob].min())


def conditions_meta(capture: SyntheticCapture, noise_sigma: float = 1.0, image_scale: float = 1.0,
                    head_yaw_deg: float | None = None) -> dict:
    """``hard_conditions``, ``hard_details``, ``render_only_objects`` and ``camera_effects`` of a capture.

    Numbers checked on the render are added: the hand's gap to the face (px), the board's
    contact with the face silhouette (px), the hidden face samples per view. ``noise_sigma``
    is the RenderConfig's (the views' default), ``head_yaw_deg`` the yaw actually used.
    """
    import cv2

    cond = capture.conditions
    noise0 = float(noise_sigma)
    details = {}
    objects = {o.name: o for o in capture.scene.objects}
    if cond.skin_clutter == "hand":
        d = dict(objects["hand"].details)
        d["min_gap_px"] = {s: round(_gap_px(capture.view(s).mask, capture.view(s).labels == LABELS["hand"]), 2)
                           for s in SIDES}
        details["skin_clutter"] = d
    elif cond.skin_clutter == "panel":
        d = {"type": "panel", **capture.scene.panel.to_json(),
             "note": "skin/wood-toned rectangle on the background wall (see background.panel: x0, x1, y0, y1 in mm "
                     "on the wall plane); larger than the face, continuing behind it"}
        kernel = np.ones((3, 3), np.uint8)
        d["contact_px"] = {s: int(np.sum(cv2.dilate(capture.view(s).mask.astype(np.uint8), kernel).astype(bool)
                                         & (capture.view(s).labels == LABELS["panel"]))) for s in SIDES}
        details["skin_clutter"] = d
    for name in ("neck", "hair"):
        if name in objects:
            details[name] = dict(objects[name].details)
    views = {s: cond.view(s) for s in SIDES}
    names = cond.names(image_scale)
    if "photometric_mismatch" in names:
        details["photometric_mismatch"] = {
            s: {"gain": v.gain, "cast_bgr": list(v.cast_rgb[::-1]), "noise_sigma": v.noise(noise0)}
            for s, v in views.items()}
    if "defocus_blur" in names:
        details["defocus_blur"] = {"sigma_px": {s: v.blur_sigma_px for s, v in views.items()},
                                   "note": "Gaussian blur of the rendered image before gain and noise; 0 = sharp"}
    if "jpeg_artefacts" in names:
        details["jpeg_artefacts"] = {"quality": {s: v.jpeg_quality for s, v in views.items()},
                                     "note": "cv2.imencode(.jpg) / imdecode round trip (4:2:0), saved as PNG"}
    if "high_resolution" in names:
        details["high_resolution"] = {"image_size": list(capture.rig.left.image_size_px),
                                      "f_px_left": float(capture.rig.left.K[0, 0]), "image_scale": image_scale}
    if "lens_distortion" in names:
        details["lens_distortion"] = {
            "dist_left": capture.rig.left.dist_coeffs.tolist(), "dist_right": capture.rig.right.dist_coeffs.tolist(),
            "model": "OpenCV [k1, k2, p1, p2, k3]",
            "image_geometry": "capture/*.png, gt/depth_*.png, gt/mask_*.png and all uv in gt/landmarks.json (and "
                              "the clicks) are in the DISTORTED (raw) image geometry; gt/extrinsics.json "
                              "P_left/P_right/F apply to undistorted pixels (cv2.undistortPoints(uv, K, dist, P=K))",
            "rendering": "every supersample rendered along its exact undistorted ray",
            "rectification": "parallel rig: R = I and equal K, but corresponding points share a row only AFTER "
                             "undistortion"}
    if "large_head_yaw" in names:
        details["large_head_yaw"] = {"yaw_deg": float(head_yaw_deg if head_yaw_deg is not None else cond.head_yaw_deg)}
    render_only = None
    if cond.render_only_names:
        render_only = {"names": list(cond.render_only_names),
                       "note": "rendered (and in gt/depth_*.png), NOT in gt/mesh.ply, NOT in gt/mask_*.png; they "
                               "never hide the face",
                       "hidden_face_samples": {s: capture.view(s).hidden_face_samples for s in SIDES}}
    effects = {s: v.effects_json(noise0) for s, v in views.items()}
    effects["order"] = EFFECTS_ORDER
    return {"hard_conditions": names, "hard_details": details, "render_only_objects": render_only,
            "camera_effects": effects}


@lru_cache(maxsize=8)
def _skin_texture(seed: int, size_px: int) -> np.ndarray:
    """The procedural skin texture of the full template (cached: tests render one subject many times)."""
    from workbench.texture.skin_texture import SkinTextureConfig, make_skin_texture
    from workbench.template import load_template

    tex = make_skin_texture(seed, SkinTextureConfig(size_px=size_px), load_template("full"))
    tex.setflags(write=False)
    return tex


def build_test_capture(*, rig: str = "parallel", conditions: CaptureConditions = CaptureConditions(), seed: int = 0,
                       image_scale: float = 1.0, supersampling: int = 3, click_noise_px: float = 1.0,
                       name: str = "synthetic_capture", texture_size_px: int = 512,
                       generator: str = "workbench.synth.synthetic.build_test_capture") -> tuple[SyntheticCapture, dict]:
    """Draw a subject and a rig from ``seed``, render them under ``conditions`` -> (capture, meta).

    The face is the full template deformed by a seeded random alpha in [-0.8, 0.8], painted
    with the procedural skin texture (:mod:`workbench.texture.skin_texture`), turned by a small random
    head rotation (yaw ``conditions.head_yaw_deg`` when set) and placed 630-670 mm in front
    of the left camera. The rig is a parallel one (baseline 90-100 mm, the face centred
    between the cameras) or a general one (:func:`draw_general_rig`; "calibrated": the same
    geometry with R, t in ``capture/calib.json``), at ``image_scale``
    times 640 x 480 with the focal length scaled alike (:func:`scaled_image`). ``meta`` is
    the ``gt/meta.json`` document. Every random choice derives from ``seed``.
    """
    from workbench.texture.skin_texture import SkinTextureConfig
    from workbench.template import load_template

    _checks.check_choice(rig, "rig", RIG_TYPES)
    image_size, focal = scaled_image(image_scale)
    template = load_template("full")
    ss = np.random.SeedSequence(seed)
    s_alpha, s_pose, s_tex, s_rig, s_scene, s_render = (int(x.generate_state(1)[0]) for x in ss.spawn(6))

    rng = np.random.default_rng(s_alpha)
    alpha = rng.uniform(-0.8, 0.8, len(template.parameters))
    rng = np.random.default_rng(s_pose)
    ypr = np.array([rng.uniform(-6, 6), rng.uniform(-5, 5), rng.uniform(-3, 3)]).round(4)
    distance_mm = round(float(rng.uniform(630.0, 670.0)), 4)
    if conditions.head_yaw_deg is not None:
        ypr[0] = conditions.head_yaw_deg

    rng = np.random.default_rng(s_rig)
    verts_t = template.deform(alpha)
    if rig == "parallel":
        baseline_mm = round(float(rng.uniform(90.0, 100.0)), 4)
        stereo = make_parallel_rig(baseline_mm, focal, image_size)
        centre_xy = (baseline_mm / 2, 0.0)  # face centred between the two cameras
        rig_meta = {"type": "parallel", "baseline_mm": baseline_mm}
    else:
        centre_xy = (0.0, 0.0)
    placement = template_placement(verts_t, distance_mm, ypr, centre_xy)
    if rig != "parallel":
        stereo, params = draw_general_rig(placement.face_centre_left_mm, s_rig, focal, image_size)
        stereo = StereoRig(rig, stereo.left, stereo.right)      # "calibrated": the same pose, known to the user
        note = ("right camera = left camera swung by yaw_deg about the vertical axis through face_centre_left "
                "(towards +x, turned to face it), then shifted by extra_translation_mm")
        # a head turned away from the right camera: keep the view within 28 deg of the face's forward
        # direction, else the nose hides the right eye's inner corner (from ~33 deg on this template)
        limit = max(MAX_VIEW_ANGLE_DEG - float(ypr[0]), 3.0)
        if params["yaw_deg"] > limit:
            note += f"; yaw_deg limited from {params['yaw_deg']:.4f} to {limit:.4f} (head yaw {ypr[0]} deg)"
            params["yaw_deg"] = limit
            stereo = make_general_rig(placement.face_centre_left_mm, focal_px=focal, image_size_px=image_size, **params)
            stereo = StereoRig(rig, stereo.left, stereo.right)
        rig_meta = {"type": rig, **params, "baseline_mm": stereo.baseline_mm, "note": note}

    rng = np.random.default_rng(s_scene)
    light = np.array([-0.18, -0.47, -0.864]) + rng.normal(0.0, 0.06, 3)
    scene = Scene(
        wall_z_left_mm=round(float(rng.uniform(1000.0, 1400.0)), 4),
        wall_colour=str(rng.choice(sorted(WALL_COLOURS_RGB))),
        wall_style=str(rng.choice(WALL_STYLES)),
        wall_period_mm=round(float(rng.uniform(140.0, 220.0)), 4),
        wall_seed=int(rng.integers(2**31)),
        light_direction_left=tuple((light / np.linalg.norm(light)).round(6).tolist()),
    )
    config = RenderConfig(supersampling=supersampling)
    tex_config = SkinTextureConfig(size_px=texture_size_px)
    texture = _skin_texture(s_tex, texture_size_px)
    mesh = SubjectMesh(placement.apply(verts_t), template.faces, template.uvs, texture)
    capture = render_capture(mesh, stereo, template.key_points, scene, config, s_render, click_noise_px,
                             conditions, head_frame=placement)
    cond_meta = conditions_meta(capture, config.noise_sigma, image_scale, float(ypr[0]))
    background, light_unit = capture.scene.to_json()
    renderer = config.to_json(scene)
    renderer["camera_effects"] = cond_meta["camera_effects"]
    noise = [cond_meta["camera_effects"][s]["noise_sigma"] for s in SIDES]
    if noise[0] != noise[1]:
        renderer["noise_sigma"] = noise
    meta = {
        "name": name,
        "seed": int(seed),
        "generator": generator,
        "template": {"variant": template.variant, "n_vertices": template.n_vertices, "n_faces": len(template.faces)},
        "texture_source": "procedural",
        "texture_provenance": f"workbench.texture.skin_texture.make_skin_texture(seed={s_tex}, SkinTextureConfig()) "
                              f"at {tex_config.size_px}x{tex_config.size_px} in the template's UV space",
        "alpha": dict(zip(template.parameter_names, alpha.round(6).tolist())),
        "alpha_range": [-0.8, 0.8],
        "expression": "neutral",
        "expression_weight": 0.0,
        "head_yaw_pitch_roll_deg": ypr.tolist(),
        "model_to_left_camera": {
            "R": placement.R_left_from_template.round(9).tolist(),
            "t": placement.t_left_from_template_mm.round(6).tolist(),
            "note": "X_left = R X_model + t (X_model: the deformed workbench template, template frame, mm); "
                    "gt/mesh.ply = this transform applied to template.deform(alpha)",
        },
        "face_centre_left": placement.face_centre_left_mm.round(6).tolist(),
        "rig": rig_meta,
        "image_scale": float(image_scale),
        "background": background,
        "light_direction_left": light_unit,
        "renderer": renderer,
        "click_noise_px": click_noise_px,
        "sub_seeds": {"alpha": s_alpha, "pose": s_pose, "texture": s_tex, "rig": s_rig, "scene": s_scene,
                      "render": s_render},
        "hard_conditions": cond_meta["hard_conditions"],
        "hard_details": cond_meta["hard_details"],
        "render_only_objects": cond_meta["render_only_objects"],
    }
    return capture, meta


def write_capture_folder(out_dir: Path, capture: SyntheticCapture, meta: dict) -> None:
    """Write ``out_dir/capture`` and ``out_dir/gt`` in the dev-set format through :mod:`workbench.io`."""
    from workbench import io

    out_dir = Path(out_dir)
    rig = capture.rig
    click_l, click_r = capture.capture_landmarks_px()
    io.write_capture(out_dir / "capture", capture.left.image_rgb, capture.right.image_rgb, rig.calibration(),
                     click_l, click_r)
    gt = out_dir / "gt"
    io.write_ply_mesh(gt / "mesh.ply", capture.mesh.vertices_left_mm, capture.mesh.faces,
                      comment="workbench full template (deformed) in the LEFT camera frame, millimetres; "
                              "vertex order = template order")
    io.write_json(gt / "landmarks.json", capture.gt_landmarks_json())
    io.write_json(gt / "extrinsics.json", rig.extrinsics_json())
    for side in SIDES:
        view = capture.view(side)
        io.write_image_rgb(gt / f"depth_{side}.png", view.depth_png())
        io.write_image_rgb(gt / f"mask_{side}.png", view.mask_png())
    io.write_json(gt / "meta.json", meta)


def make_test_capture(out_dir, *, rig: str = "parallel", conditions: CaptureConditions = CaptureConditions(),
                      seed: int = 0, image_scale: float = 1.0, supersampling: int = 2,
                      click_noise_px: float = 1.0) -> Path:
    """Write a synthetic capture under ``conditions``: ``out_dir/capture/`` and ``out_dir/gt/``.

    The dev-set folder format (``../shared/data/stereo_dev/README.md``) with the
    stereo_hard_dev additions in ``gt/meta.json``; the subject and rig are drawn from ``seed``
    as in :func:`build_test_capture`. 2 x 2 supersampling by default, for speed (depth and
    labels come from the exact pixel-centre rays at any supersampling).

    Examples
    --------
    >>> import tempfile
    >>> out = make_test_capture(Path(tempfile.mkdtemp()), conditions=conditions_preset("neck"), seed=1)
    >>> sorted(p.name for p in (out / "capture").iterdir())
    ['calib.json', 'landmarks.json', 'left.png', 'right.png']
    """
    out_dir = Path(out_dir)
    capture, meta = build_test_capture(rig=rig, conditions=conditions, seed=seed, image_scale=image_scale,
                                       supersampling=supersampling, click_noise_px=click_noise_px,
                                       name=out_dir.name or "synthetic_capture",
                                       generator="workbench.synth.synthetic.make_test_capture")
    write_capture_folder(out_dir, capture, meta)
    return out_dir
