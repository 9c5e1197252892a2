"""Conversions every stage uses: rotation vectors (Rodrigues), axis rotations and Euler angles,
cross-product matrices, intrinsics of a scaled image, bilinear sampling (of images, of
measurement maps, of textures by UV), projection and undistortion of pixels.

One implementation of each, so that two stages given the same input compute the same bits.
Pixel convention: OpenCV, integer coordinates are pixel centres, x = column, y = row.
Rotations act on column vectors (``p' = R p``); angles in radians unless the name says ``_deg``.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["UNDISTORT_CRITERIA", "bilinear_with_spread", "euler_yxz_deg", "matrix_from_euler_yxz_deg", "project_px",
           "rodrigues", "rot_x", "rot_y", "rot_z", "rotation_angle_deg", "rotation_vector", "sample_bilinear",
           "sample_texture_uv", "scale_K", "skew", "undistort_normalized", "undistort_px"]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` (``[v]x w = v x w``): (3,) -> (3, 3), or (n, 3) -> (n, 3, 3)
    for each row.

    Examples
    --------
    >>> skew(np.array([1.0, 2.0, 3.0])) @ [0.0, 0.0, 1.0]
    array([ 2., -1.,  0.])
    >>> skew(np.array([[1.0, 2.0, 3.0]])).shape
    (1, 3, 3)
    """
    v = np.asarray(v)
    if v.ndim == 1:
        return np.array([[0.0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def rodrigues(om: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of the rotation vector ``om`` (axis times angle, rad).

    Cheaper than scipy's ``Rotation`` inside a least-squares residual; below 1e-12 rad the
    first-order ``I + [om]x``.

    Examples
    --------
    >>> np.round(rodrigues(np.array([0.0, 0.0, np.pi / 2])) @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    om = np.asarray(om, np.float64)
    th = float(np.sqrt(om @ om))
    if th < 1e-12:
        return np.eye(3) + skew(om)
    K = skew(om / th)
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * K @ K


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """(3,) rotation vector (axis times angle, rad) of a rotation matrix, the inverse of
    :func:`rodrigues` (scipy's ``as_rotvec``).

    Examples
    --------
    >>> np.round(rotation_vector(rodrigues(np.array([0.1, -0.2, 0.3]))), 12).tolist()
    [0.1, -0.2, 0.3]
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_rotvec()


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of ``R_a R_b^T`` in degrees (the geodesic distance of two rotations).

    Examples
    --------
    >>> round(rotation_angle_deg(rodrigues(np.radians([3.0, 0.0, 4.0])), np.eye(3)), 9)
    5.0
    """
    c = (np.trace(np.asarray(R_a) @ np.asarray(R_b).T) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def rot_x(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the x axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the y axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the z axis (right-handed)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def matrix_from_euler_yxz_deg(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) ``R_y(yaw) R_x(pitch) R_z(roll)``, degrees (three.js Euler order ``"YXZ"``).

    Examples
    --------
    >>> np.round(matrix_from_euler_yxz_deg(90, 0, 0) @ [0, 0, 1.0], 6).tolist()
    [1.0, 0.0, 0.0]
    """
    return rot_y(yaw_deg) @ rot_x(pitch_deg) @ rot_z(roll_deg)


def euler_yxz_deg(R: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) degrees of a rotation matrix, the inverse of
    :func:`matrix_from_euler_yxz_deg` (scipy's ``as_euler("YXZ")``).

    Examples
    --------
    >>> np.round(euler_yxz_deg(matrix_from_euler_yxz_deg(10, -20, 30)), 9).tolist()
    [10.0, -20.0, 30.0]
    """
    from scipy.spatial.transform import Rotation

    return np.degrees(Rotation.from_matrix(np.asarray(R, np.float64)).as_euler("YXZ"))


def scale_K(K: np.ndarray, s: float) -> np.ndarray:
    """Intrinsics after scaling the image by ``s`` about the pixel-centre convention:
    ``u' = s (u + 0.5) - 0.5``.

    Examples
    --------
    >>> scale_K(np.array([[100.0, 0, 49.5], [0, 100, 39.5], [0, 0, 1]]), 0.5).tolist()
    [[50.0, 0.0, 24.5], [0.0, 50.0, 19.5], [0.0, 0.0, 1.0]]
    """
    S = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    return S @ K


def sample_bilinear(image: np.ndarray, xy_px: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(k, c)`` of an ``(h, w, c)`` image at ``(k, 2)`` pixel positions
    (borders replicated), in the image's dtype: the fast sampler (OpenCV's, whose weights are
    quantised to 1/32 px), for images shown to people.

    ``cv2.remap`` does the work; its maps must have sides below 32767, so the positions are
    laid out in rows of 1024.

    Examples
    --------
    >>> img = np.array([[[0.0], [10.0]]], np.float32)[:, :, [0, 0, 0]]
    >>> sample_bilinear(img, np.array([[0.25, 0.0]]))[0].tolist()
    [2.5, 2.5, 2.5]
    """
    import cv2

    k = len(xy_px)
    cols = 1024
    rows = max(1, -(-k // cols))
    maps = np.zeros((rows * cols, 2), np.float32)
    maps[:k] = xy_px
    maps = maps.reshape(rows, cols, 2)
    out = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:k]


def bilinear_with_spread(img: np.ndarray, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact bilinear samples ``(n,)`` of an ``(h, w)`` map at ``(n, 2)`` positions (u, v), and the
    spread (max - min) of the four taps, float64 weights: the sampler for measurements (depth
    maps), where :func:`sample_bilinear`'s 1/32-px weights would show. Positions are clamped to
    ``[0, w - 1.001] x [0, h - 1.001]``, so every position has four taps inside the map.

    Examples
    --------
    >>> val, spread = bilinear_with_spread(np.array([[0.0, 10.0], [20.0, 30.0]]), np.array([[0.25, 0.5]]))
    >>> val.tolist(), spread.tolist()
    ([12.5], [30.0])
    """
    h, w = img.shape
    u = np.clip(uv_px[:, 0], 0, w - 1.001)
    v = np.clip(uv_px[:, 1], 0, h - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    taps = np.stack([img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]], axis=1)  # (n, 4)
    val = (taps[:, 0] * (1 - a) * (1 - b) + taps[:, 1] * a * (1 - b)
           + taps[:, 2] * (1 - a) * b + taps[:, 3] * a * b)
    return val, taps.max(axis=1) - taps.min(axis=1)


def sample_texture_uv(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(k, 2) UVs (v down, texel centres at ``(j + 0.5) / w``) -> (k, 3) float32 RGB in [0, 1],
    bilinear with float32 weights and edges clamped: the synthetic renderer's texture lookup
    (exact weights, where :func:`sample_bilinear` quantises them to 1/32 px).

    ``tex`` is (h, w, 3) uint8, or float32 already scaled to [0, 1].

    Examples
    --------
    >>> tex = np.array([[[0, 0, 0], [255, 255, 255]]], np.uint8)
    >>> sample_texture_uv(tex, np.array([[0.5, 0.5]])).round(3).tolist()
    [[0.5, 0.5, 0.5]]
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


def project_px(p_cam: np.ndarray, K: np.ndarray, dist) -> np.ndarray:
    """(n, 3) camera-frame points -> (n, 2) raw pixels: ``K`` on ``x / z`` without distortion
    (``dist`` None or all zero), else ``cv2.projectPoints``. Points at z = 0 give inf / NaN.

    Examples
    --------
    >>> K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])
    >>> project_px(np.array([[65.0, -13.0, 650.0]]), K, None).round(6).tolist()
    [[420.0, 220.0]]
    """
    if dist is None or not np.any(dist):
        uvw = p_cam @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return uvw[:, :2] / uvw[:, 2:3]
    import cv2

    out, _ = cv2.projectPoints(np.ascontiguousarray(p_cam, np.float64).reshape(-1, 1, 3), np.zeros(3),
                               np.zeros(3), K, np.asarray(dist, np.float64))
    return out.reshape(-1, 2)


UNDISTORT_CRITERIA = (3, 100, 1e-13)  # cv2.TERM_CRITERIA_COUNT | EPS: iterations, normalised units


def undistort_normalized(points_px, K, dist) -> np.ndarray:
    """(n, 2) raw pixels -> (n, 2) undistorted normalized coordinates (x, y): the ray (x, y, 1).

    ``cv2.undistortPoints`` iterated to convergence (its default 5 iterations leave, at the
    corners of a 640x480 image, 5e-7 px with k1 = -0.12, 2e-4 px with k1 = -0.3, 1e-3 px with
    k1 = -0.4); re-projecting gives the pixel back to ~1e-12 px. Without distortion (``dist`` None
    or all zero) the closed form ``K^-1``.
    """
    uv = np.asarray(points_px, np.float64).reshape(-1, 2)
    K = np.asarray(K, np.float64)
    if dist is None or not np.any(np.asarray(dist)):
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        return np.stack([(uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0], y], 1)
    import cv2

    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(dist, np.float64), criteria=UNDISTORT_CRITERIA)
    return xy.reshape(-1, 2)


def undistort_px(points_px, K, dist) -> np.ndarray:
    """(n, 2) pixels without lens distortion, in the same camera (:func:`undistort_normalized`
    mapped back through ``K``); a copy of the input when ``dist`` is None or all zero.

    Examples
    --------
    >>> K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    >>> undistort_px(np.array([[600.0, 400.0]]), K, None).tolist()
    [[600.0, 400.0]]
    """
    pts = np.asarray(points_px, np.float64)
    if dist is None or not np.any(np.asarray(dist)):
        return pts.copy()
    K = np.asarray(K, np.float64)
    xy = undistort_normalized(pts, K, dist)
    return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], 1)
