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

``"camera"`` renders through a calibrated camera, a :class:`workbench.camera.Camera` or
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
import numpy as np

from workbench import _checks
from workbench.camera import Camera

__all__ = ["DEFAULT_SIZE_PX", "REFERENCE_SIZE_MM", "TEMPLATE_FROM_CAMERA", "VERTICAL_FOV_DEG", "VIEWS", "VIEW_YAW_DEG",
           "calibrated_camera", "check_size", "view_camera"]

VIEWS = ("front", "left30", "right30", "profile", "camera")
VIEW_YAW_DEG = {"front": 0.0, "left30": 30.0, "right30": -30.0, "profile": 90.0}
REFERENCE_SIZE_MM = 220.0  # spans the vertical field at the look-at point; a face is ~190 mm tall
VERTICAL_FOV_DEG = 30.0  # narrow enough for little perspective distortion at ~410 mm
DEFAULT_SIZE_PX = (640, 480)

# (x, y, z) camera -> (x, -y, -z): turns the OpenCV camera frame into the template's axes.
TEMPLATE_FROM_CAMERA = np.diag([1.0, -1.0, -1.0])

def view_camera(
    view: str,
    center_mm,
    width: int = DEFAULT_SIZE_PX[0],
    height: int = DEFAULT_SIZE_PX[1],
) -> Camera:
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
    workbench.camera.Camera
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
    return Camera.from_pose(K, cam_from_world, width, height)


def calibrated_camera(camera, width=None, height=None) -> Camera:
    """The :class:`workbench.camera.Camera` of ``camera``: a Camera itself, or a dict of ``K``, ``width``,
    ``height``, optional ``cam_from_world`` (4, 4; world = the frame of the mesh, default identity)
    and ``dist`` (5,); ValueError naming what is wrong."""
    if isinstance(camera, Camera):
        if (width is not None and width != camera.width) or (height is not None and height != camera.height):
            raise ValueError(f"width, height must be omitted or equal the camera's {camera.width}x{camera.height} "
                             f"for view='camera'; got {width}x{height}")
        return camera
    if not isinstance(camera, dict):
        raise ValueError(f"camera must be a workbench.camera.Camera or a dict with K, width, height for view='camera'; "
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
    return Camera.from_pose(K, cam_from_world, cw, ch, dist)


def check_size(width, height) -> tuple[int, int]:
    """(width, height) of an image as ints; ValueError unless integers in [1, 8192]."""
    w, h = int(width), int(height)
    if w != width or h != height or not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise ValueError(f"width, height must be integers in [1, 8192]; got {width}, {height}")
    return w, h
