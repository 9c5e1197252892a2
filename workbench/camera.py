"""The camera: pinhole intrinsics K with OpenCV lens distortion, an image size and a pose.

Conventions: pixels, integer (u, v) is a pixel centre, u right (column), v down (row); frames,
OpenCV camera frame (x right, y down, z forward), mm; a point X of the world frame appears at
``cv2.projectPoints(R X + t, 0, 0, K, dist)``. The world frame is the left camera of a stereo
rig (whose own pose is the identity), the frame of the mesh a render draws, or the camera itself.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench import _checks
from workbench.conversions import project_px, undistort_normalized, undistort_px


def check_image_size(image_size_px) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in image_size_px)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"image_size_px must be (width, height) integers; got {image_size_px!r}") from exc
    if w <= 0 or h <= 0 or (w, h) != tuple(image_size_px):
        raise ValueError(f"image_size_px must be (width, height) positive integers; got {image_size_px!r}")
    return w, h


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera: pinhole K plus OpenCV lens distortion, an image size and a pose.

    K                    : (3, 3) float64, pixels
    R_cam_from_world     : (3, 3) float64; ``X_cam = R X_world + t``
    t_cam_from_world_mm  : (3,) float64, mm
    image_size_px        : (width, height)
    dist_coeffs          : (5,) float64, OpenCV [k1, k2, p1, p2, k3]; zeros = pinhole
    name                 : where it comes from, for messages and reports (e.g. a calibration file)

    The world frame is the one its user names: a stereo rig's left camera (whose own pose is the
    identity), the frame of the mesh a render draws, or the camera itself for a lone camera (a
    video camera, a calibration board's camera).
    """

    K: np.ndarray
    R_cam_from_world: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_cam_from_world_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    image_size_px: tuple[int, int] = (640, 480)
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = ""

    def __post_init__(self):
        _checks.set_readonly(self, "K", (3, 3))
        _checks.set_readonly(self, "R_cam_from_world", (3, 3))
        _checks.set_readonly(self, "t_cam_from_world_mm", (3,))
        _checks.set_readonly(self, "dist_coeffs", (5,))
        if self.has_distortion and self.K[0, 1] != 0:
            raise ValueError(f"a distorted camera must have zero skew (OpenCV's model has none); got K[0, 1] = "
                             f"{self.K[0, 1]}")
        object.__setattr__(self, "image_size_px", check_image_size(self.image_size_px))
        R = self.R_cam_from_world
        # 1e-6: rotations read from JSON files carry their rounding
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError(f"R_cam_from_world must be a rotation matrix; got {R.tolist()}")
        K = self.K
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-12 or K[1, 0] != 0:
            raise ValueError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {K.tolist()}")

    @classmethod
    def from_pose(cls, K, cam_from_world, width: int, height: int, dist=None, name: str = "") -> "Camera":
        """The camera of a (4, 4) ``cam_from_world`` (mm) and a ``width`` x ``height`` image."""
        M = _checks.as_array(cam_from_world, "cam_from_world", (4, 4))
        return cls(np.asarray(K, np.float64), M[:3, :3], M[:3, 3], (width, height),
                   np.zeros(5) if dist is None else np.asarray(dist, np.float64), name)

    @property
    def width(self) -> int:
        return self.image_size_px[0]

    @property
    def height(self) -> int:
        return self.image_size_px[1]

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist_coeffs))

    @property
    def cam_from_world(self) -> np.ndarray:
        """(4, 4) world -> camera frame, mm."""
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R_cam_from_world, self.t_cam_from_world_mm
        return M

    @property
    def P(self) -> np.ndarray:
        """(3, 4) pinhole projection matrix K [R | t] of world points (undistorted pixels)."""
        return self.K @ np.hstack([self.R_cam_from_world, self.t_cam_from_world_mm[:, None]])

    @property
    def centre_world_mm(self) -> np.ndarray:
        """(3,) camera centre in the world frame, mm (``-R^T t``)."""
        return -self.R_cam_from_world.T @ self.t_cam_from_world_mm

    def to_cam(self, points_world_mm: np.ndarray) -> np.ndarray:
        """(n, 3) world-frame mm -> (n, 3) this camera's frame, mm."""
        p = _checks.as_array(points_world_mm, "points_world_mm", (-1, 3))
        return p @ self.R_cam_from_world.T + self.t_cam_from_world_mm

    def project(self, points_world_mm: np.ndarray) -> np.ndarray:
        """(n, 3) world-frame mm -> (n, 2) raw pixels (u, v) (:func:`workbench.conversions.project_px`).

        Examples
        --------
        >>> cam = Camera(np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]]))
        >>> cam.project(np.array([[65.0, -13.0, 650.0]])).round(6).tolist()
        [[420.0, 220.0]]
        """
        return project_px(self.to_cam(points_world_mm), self.K, self.dist_coeffs)

    def normalized_rays(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) raw pixels -> (n, 2) undistorted normalized coordinates (x, y): ray (x, y, 1)
        (:func:`workbench.conversions.undistort_normalized`, iterated to convergence)."""
        return undistort_normalized(uv_px, self.K, self.dist_coeffs)

    def rays(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """(k, 3) world-frame directions of the rays through pixels (u, v), each scaled so that
        its camera-frame z is 1 (the ray parameter of a hit is its depth Z)."""
        return self.directions(self.normalized_rays(np.stack([np.asarray(u_px, np.float64).ravel(),
                                                              np.asarray(v_px, np.float64).ravel()], 1)))

    def directions(self, xy: np.ndarray) -> np.ndarray:
        """(k, 3) world-frame directions ``R^T (x, y, 1)`` of normalized coordinates (k, 2)."""
        R = self.R_cam_from_world
        # written out: a (k, 3) @ (3, 3) product is slower on threaded BLAS
        return xy[:, 0:1] * R[0] + xy[:, 1:2] * R[1] + R[2]

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        """(n, 2) raw pixels -> (n, 2) pinhole pixels (:func:`workbench.conversions.undistort_px`)."""
        return undistort_px(uv_px, self.K, self.dist_coeffs)

    def with_distortion(self, dist_coeffs) -> "Camera":
        """This camera with other lens distortion coefficients (5,)."""
        return Camera(self.K, self.R_cam_from_world, self.t_cam_from_world_mm, self.image_size_px,
                      np.asarray(dist_coeffs, np.float64), self.name)


