"""The small maths of the synthetic renderers: axis rotations, the cross-product matrix, supersample
positions, bilinear sampling.

Angles in degrees unless a name says otherwise; images indexed [row, column] with integer (u, v) at
pixel centres.
"""
from __future__ import annotations

import numpy as np

from workbench import _checks


def rot_x(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` about the x axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` about the y axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` about the z axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def skew(t: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix: ``skew(t) @ x == np.cross(t, x)``."""
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def rotation_about_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_rad`` about ``axis`` (any length; Rodrigues' formula through OpenCV)."""
    import cv2

    axis = np.asarray(axis, float)
    return cv2.Rodrigues(axis / np.linalg.norm(axis) * angle_rad)[0]


def supersample_centres(start_px: int, stop_px: int, s: int) -> np.ndarray:
    """Positions (px) of the s supersamples per pixel of pixels [start_px, stop_px) along one image axis.

    Integer positions are pixel centres, so pixel i's samples sit at i + (k + 0.5) / s - 0.5, k < s.

    >>> supersample_centres(0, 2, 2).tolist()
    [-0.25, 0.25, 0.75, 1.25]
    """
    return (np.arange(start_px * s, stop_px * s) + 0.5) / s - 0.5


def bilinear_texture(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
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
