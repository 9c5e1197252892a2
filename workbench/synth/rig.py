"""The cameras of a synthetic stereo pair: pinhole K with OpenCV lens distortion, placed relative to the left camera.

Conventions (those of the dev sets, ``../shared/data/stereo_dev/README.md``):

- pixels: integer (u, v) is a pixel centre; a point of a camera's frame appears at
  ``cv2.projectPoints(X, 0, 0, K, dist)`` (pinhole ``u = fx X / Z + cx`` when dist = 0);
- frames: OpenCV camera frame (x right, y down, z forward), mm; the left camera is the world frame;
- extrinsics: ``X_right = R X_left + t``; right camera centre ``C = -R^T t``;
- ``F`` satisfies ``x_right^T F x_left = 0`` for homogeneous *undistorted* pixels,
  F = K_r^-T [t]x R K_l^-1 scaled to unit Frobenius norm; ``P = K [R | t]`` is pinhole too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.camera import Camera, check_image_size
from workbench.io import RIG_TYPES, Calibration
from workbench.conversions import rot_y, skew

PIXEL_CONVENTION = "integer (u, v) is a pixel centre; u right (column), v down (row)"
EXTRINSICS_CONVENTION = "X_right = R @ X_left + t (OpenCV stereoCalibrate convention)"
SIDES = ("left", "right")


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Two cameras; the left one defines the world frame (R = I, t = 0)."""

    rig: str
    left: Camera
    right: Camera

    def __post_init__(self):
        _checks.check_choice(self.rig, "rig", RIG_TYPES)
        if np.abs(self.left.R_cam_from_world - np.eye(3)).max() > 0 or np.any(self.left.t_cam_from_world_mm):
            raise ValueError("left camera must have R_cam_from_world = I and t_cam_from_world_mm = 0 (it is the world frame)")
        if self.left.image_size_px != self.right.image_size_px:
            raise ValueError(f"both cameras must have one image size; got {self.left.image_size_px} and "
                             f"{self.right.image_size_px}")
        if self.rig == "parallel":
            R, t = self.right.R_cam_from_world, self.right.t_cam_from_world_mm
            if (np.abs(R - np.eye(3)).max() > 1e-12 or t[1] != 0 or t[2] != 0 or t[0] >= 0
                    or np.abs(self.left.K - self.right.K).max() > 0):
                raise ValueError(f"a 'parallel' rig needs R = I, t = (-B, 0, 0) with B > 0 and equal K; got "
                                 f"R={R.tolist()}, t={t.tolist()}")

    @property
    def R_right_from_left(self) -> np.ndarray:
        """(3, 3): ``X_right = R X_left + t`` (the right camera's pose in the left frame)."""
        return self.right.R_cam_from_world

    @property
    def t_right_from_left_mm(self) -> np.ndarray:
        """(3,) mm."""
        return self.right.t_cam_from_world_mm

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.right.centre_world_mm))

    @property
    def F(self) -> np.ndarray:
        """(3, 3) fundamental matrix, ``x_r^T F x_l = 0``, unit Frobenius norm."""
        F = np.linalg.inv(self.right.K).T @ skew(self.t_right_from_left_mm) @ self.R_right_from_left @ np.linalg.inv(self.left.K)
        return F / np.linalg.norm(F)

    def calibration(self) -> Calibration:
        """The :class:`workbench.io.Calibration` a user of this rig has (R, t unless the rig is general)."""
        dl, dr = self.left.dist_coeffs, self.right.dist_coeffs
        if self.rig in ("parallel", "calibrated"):
            return Calibration(self.left.image_size_px, self.left.K, self.right.K, dl, dr, self.rig,
                               self.R_right_from_left, self.t_right_from_left_mm, self.baseline_mm)
        return Calibration(self.left.image_size_px, self.left.K, self.right.K, dl, dr, "general")

    def with_distortion(self, dist_left, dist_right) -> "StereoRig":
        """This rig with other lens distortion coefficients (5,) per camera (R, t, K unchanged)."""
        return StereoRig(self.rig, self.left.with_distortion(dist_left), self.right.with_distortion(dist_right))

    def camera(self, side: str) -> Camera:
        return {"left": self.left, "right": self.right}[_checks.check_choice(side, "side", SIDES)]

    def extrinsics_json(self) -> dict:
        """The ``gt/extrinsics.json`` document."""
        return {
            "R": self.R_right_from_left.tolist(),
            "t": self.t_right_from_left_mm.tolist(),
            "baseline_mm": self.baseline_mm,
            "right_camera_centre_in_left_frame": self.right.centre_world_mm.tolist(),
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
    w, h = check_image_size(image_size_px)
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
    >>> rig.right.t_cam_from_world_mm.tolist(), rig.baseline_mm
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
    Q = rot_y(-yaw_deg)                      # orientation of the right camera in the left frame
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


NATIVE_IMAGE_SIZE_PX = (640, 480)
NATIVE_FOCAL_PX = 1000.0


def scaled_image(image_scale: float) -> tuple[tuple[int, int], float]:
    """((width, height), focal px) at ``image_scale`` times the native 640 x 480, f = 1000 px.

    >>> scaled_image(2.0)
    ((1280, 960), 2000.0)
    """
    if not 0.25 <= image_scale <= 8.0:
        raise ValueError(f"image_scale must lie in [0.25, 8]; got {image_scale}")
    w, h = (int(round(n * image_scale)) for n in NATIVE_IMAGE_SIZE_PX)
    return (w, h), NATIVE_FOCAL_PX * w / NATIVE_IMAGE_SIZE_PX[0]   # same horizontal field of view
