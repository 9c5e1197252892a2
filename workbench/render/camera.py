"""The camera of a render: a pinhole camera in OpenCV convention, the standard views and
calibrated cameras.

Frames
------
Meshes arrive in one of two frames, chosen with ``frame=``:

- ``"template"``: x = subject's left, y up, z toward the viewer, millimetres;
- ``"camera"``: OpenCV camera frame, x right, y down, z forward, millimetres. For the standard
  views it is turned into the template's axes by a half turn about x, ``(x, -y, -z)``: a face
  looking at the camera then looks at the front view's camera too.

Views
-----
``"front"``, ``"left30"``, ``"right30"`` and ``"profile"`` look at the centre of the mesh's
bounding box from :data:`VIEW_YAW_DEG` degrees of yaw about the template's y axis; positive yaw
moves the camera toward the subject's left (+x), so ``"left30"`` and ``"profile"`` show the
subject's left cheek. Framing is fixed: a vertical field of view of :data:`VERTICAL_FOV_DEG`
that spans :data:`REFERENCE_SIZE_MM` at the look-at point whatever the mesh, so renders of
different runs compare pixel for pixel.

``"camera"`` renders through a calibrated camera, a :class:`ViewCamera` or
``camera=dict(K=..., width=..., height=...)``,
optionally with OpenCV lens distortion ``dist`` ([k1, k2, p1, p2, k3]): a mesh vertex at ``X``
in that camera's frame lands where ``cv2.projectPoints`` puts it (without distortion
``u = fx X/Z + cx``), so a render overlays the raw photo.

Pixels and rays
---------------
Integer pixel coordinates are pixel centres (OpenCV). The ray of pixel ``(u, v)`` is
``K^-1 (u, v, 1)`` in the camera frame (through ``cv2.undistortPoints`` when there is
distortion), scaled to ``z = 1`` so that the hit distance is the depth Z. Rays are cast only
inside the mesh's projected bounding box (plus the points' discs). (Open3D's own
``create_rays_pinhole`` puts the rays half a pixel off this convention, so it is not used.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench import _checks

__all__ = ["DEFAULT_SIZE_PX", "REFERENCE_SIZE_MM", "TEMPLATE_FROM_CAMERA", "VERTICAL_FOV_DEG", "VIEWS", "VIEW_YAW_DEG",
           "ViewCamera", "calibrated_camera", "check_size", "project_cam", "view_camera"]

VIEWS = ("front", "left30", "right30", "profile", "camera")
VIEW_YAW_DEG = {"front": 0.0, "left30": 30.0, "right30": -30.0, "profile": 90.0}
REFERENCE_SIZE_MM = 220.0  # spans the vertical field at the look-at point; a face is ~190 mm tall
VERTICAL_FOV_DEG = 30.0  # narrow enough for little perspective distortion at ~410 mm
DEFAULT_SIZE_PX = (640, 480)

# (x, y, z) camera -> (x, -y, -z): turns the OpenCV camera frame into the template's axes.
TEMPLATE_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])

@dataclass(frozen=True, eq=False)
class ViewCamera:
    """A pinhole camera in OpenCV convention, as used for one render.

    K              : (3, 3) float64, pixels; integer pixel coordinates are pixel centres
    cam_from_world : (4, 4) float64, world (render) frame -> OpenCV camera frame, mm
    width, height  : image size, pixels
    dist           : (5,) float64, OpenCV [k1, k2, p1, p2, k3]; zeros = no distortion
    """

    K: np.ndarray
    cam_from_world: np.ndarray
    width: int
    height: int
    dist: np.ndarray = None

    def __post_init__(self):
        _checks.set_readonly(self, "K", shape=(3, 3))
        _checks.set_readonly(self, "cam_from_world", shape=(4, 4))
        if self.dist is None:
            object.__setattr__(self, "dist", np.zeros(5))
        _checks.set_readonly(self, "dist", shape=(5,))

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.dist != 0))

    @property
    def eye(self) -> np.ndarray:
        """(3,) camera centre in the world frame, mm."""
        R, t = self.cam_from_world[:3, :3], self.cam_from_world[:3, 3]
        return -R.T @ t

    def to_cam(self, points_world_mm: np.ndarray) -> np.ndarray:
        """``(n, 3)`` world points -> ``(n, 3)`` camera frame, mm."""
        return points_world_mm @ self.cam_from_world[:3, :3].T + self.cam_from_world[:3, 3]

    def project(self, points_world_mm: np.ndarray) -> np.ndarray:
        """Project ``(n, 3)`` world points (mm) to ``(n, 2)`` OpenCV pixel coordinates."""
        p = _checks.as_array(points_world_mm, "points_world_mm", (-1, 3))
        return project_cam(self.to_cam(p), self.K, self.dist if self.distorted else None)

    def rays(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """``(k, 3)`` world-frame directions of the rays through pixels ``(u, v)``, each
        scaled so that its camera-frame z is 1 (the ray parameter of a hit is its depth Z)."""
        xn, yn = self.normalised(u_px, v_px)
        R = self.cam_from_world[:3, :3]
        # R^T (xn, yn, 1), written out: a (k, 3) @ (3, 3) product is slower on threaded BLAS
        return xn[:, None] * R[0] + yn[:, None] * R[1] + R[2]

    def normalised(self, u_px, v_px) -> tuple[np.ndarray, np.ndarray]:
        """Normalised image coordinates ``(xn, yn)`` (camera-frame z = 1) of pixels ``(u, v)``, lens
        distortion undone."""
        u = np.asarray(u_px, np.float64).ravel()
        v = np.asarray(v_px, np.float64).ravel()
        if self.distorted:
            import cv2

            pts = np.stack([u, v], 1).reshape(-1, 1, 2)
            # iterate to convergence (the default 5 iterations leave ~0.1 px near the corners)
            n = cv2.undistortPoints(pts, self.K, self.dist, None, np.eye(3), np.eye(3),
                                    (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12))
            n = n.reshape(-1, 2)
            return n[:, 0], n[:, 1]
        K = self.K
        yn = (v - K[1, 2]) / K[1, 1]
        xn = (u - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        return xn, yn


def project_cam(p_cam: np.ndarray, K: np.ndarray, dist) -> np.ndarray:
    """(n, 3) camera-frame points -> (n, 2) pixels (OpenCV; cv2.projectPoints with distortion)."""
    if dist is None or not np.any(dist):
        uvw = p_cam @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return uvw[:, :2] / uvw[:, 2:3]
    import cv2

    out, _ = cv2.projectPoints(np.ascontiguousarray(p_cam, np.float64).reshape(-1, 1, 3), np.zeros(3),
                               np.zeros(3), K, np.asarray(dist, np.float64))
    return out.reshape(-1, 2)


def view_camera(
    view: str,
    center_mm,
    width: int = DEFAULT_SIZE_PX[0],
    height: int = DEFAULT_SIZE_PX[1],
) -> ViewCamera:
    """Return the fixed camera of a standard view, looking at ``center_mm``.

    Parameters
    ----------
    view : {"front", "left30", "right30", "profile"}
    center_mm : (3,) float
        Look-at point in the template's axes, mm.
    width, height : int
        Image size, pixels.

    Returns
    -------
    ViewCamera
        World frame = the template's axes (x = subject's left, y up, z toward the viewer).

    Examples
    --------
    >>> cam = view_camera("front", [0.0, 0.0, 0.0], 640, 480)
    >>> cam.project(np.zeros((1, 3))).round(1).tolist()
    [[319.5, 239.5]]
    """
    _checks.check_choice(view, "view", VIEW_YAW_DEG)
    width, height = check_size(width, height)
    c = _checks.as_array(center_mm, "center_mm", (3,))
    half = math.tan(math.radians(VERTICAL_FOV_DEG) / 2)
    f_px = (height / 2) / half
    distance_mm = (REFERENCE_SIZE_MM / 2) / half
    yaw = math.radians(VIEW_YAW_DEG[view])
    eye = c + distance_mm * np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    z_cam = (c - eye) / distance_mm  # optical axis
    x_cam = np.cross(z_cam, [0.0, 1.0, 0.0])  # image right
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)  # image down
    cam_from_world = np.eye(4)
    cam_from_world[:3, :3] = np.stack([x_cam, y_cam, z_cam])
    cam_from_world[:3, 3] = -cam_from_world[:3, :3] @ eye
    K = np.array([[f_px, 0, (width - 1) / 2], [0, f_px, (height - 1) / 2], [0, 0, 1]])
    return ViewCamera(K, cam_from_world, width, height)


def calibrated_camera(camera, width=None, height=None) -> ViewCamera:
    """The :class:`ViewCamera` of ``camera``: a ViewCamera itself, or a dict of ``K``, ``width``,
    ``height``, optional ``cam_from_world`` (4, 4; world = the frame of the mesh, default identity)
    and ``dist`` (5,); ValueError naming what is wrong."""
    if isinstance(camera, ViewCamera):
        if (width is not None and width != camera.width) or (height is not None and height != camera.height):
            raise ValueError(f"width, height must be omitted or equal the camera's {camera.width}x{camera.height} "
                             f"for view='camera'; got {width}x{height}")
        return camera
    if not isinstance(camera, dict):
        raise ValueError(f"camera must be a ViewCamera or a dict with K, width, height for view='camera'; "
                         f"got {type(camera).__name__}")
    missing = {"K", "width", "height"} - set(camera)
    if missing:
        raise ValueError(f"camera is missing keys {sorted(missing)}; got keys {sorted(camera)}")
    cw, ch = check_size(camera["width"], camera["height"])
    if (width is not None and width != cw) or (height is not None and height != ch):
        raise ValueError(f"width, height must be omitted or equal the camera's {cw}x{ch} for view='camera'; got {width}x{height}")
    K = _checks.as_array(camera["K"], "camera['K']", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[0, 1]) > 1e-9 or np.any(K[2] != [0, 0, 1]):
        raise ValueError(f"camera['K'] must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {K.tolist()}")
    cam_from_world = _checks.as_array(camera.get("cam_from_world", np.eye(4)), "camera['cam_from_world']", (4, 4))
    dist = camera.get("dist")
    dist = np.zeros(5) if dist is None else _checks.as_array(np.ravel(dist), "camera['dist']", (5,))
    return ViewCamera(K, cam_from_world, cw, ch, dist)


def check_size(width, height) -> tuple[int, int]:
    """(width, height) of an image as ints; ValueError unless integers in [1, 8192]."""
    w, h = int(width), int(height)
    if w != width or h != height or not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise ValueError(f"width, height must be integers in [1, 8192]; got {width}, {height}")
    return w, h
