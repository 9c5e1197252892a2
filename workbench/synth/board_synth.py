"""Synthetic calibration boards: planar chessboards (or ChArUco boards) rendered exactly through a
known camera, for testing and measuring :mod:`workbench.acquire.calibration`.

Rendering follows the shared ``calib_dev`` set: every output pixel is the mean of ``s x s``
supersamples; each supersample's raw (distorted) position is undistorted with the true model,
its ray intersected with the board plane and the board's albedo looked up there (bilinear on a
fine texture). A left-to-right brightness ramp, optional Gaussian blur and Gaussian noise follow.
The undistorted rays depend only on the camera, so they are computed once per camera.

Board frame: inner corner (i, j) at (square_mm * i, square_mm * j, 0) mm, z into the board, as
:class:`workbench.acquire.calibration.BoardSpec` defines it. Camera poses are ``cam_from_board``
(``X_cam = R X_board + t``, mm). OpenCV pixel convention: integer (u, v) is a pixel centre.

Examples
--------
>>> import numpy as np
>>> from workbench.acquire.calibration import BoardSpec
>>> cam = board_camera(np.array([[400., 0, 160], [0, 400, 120], [0, 0, 1]]), np.zeros(5), (320, 240))
>>> board = BoardSpec((4, 3), 20.0)
>>> img = render_board(cam, board, np.eye(3), np.array([-30., -20, 400]), noise_sigma=0.0)
>>> img.shape, img.dtype.name
((240, 320), 'uint8')
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.camera import Camera
from workbench.conversions import project_px, rodrigues, undistort_normalized
from workbench.synth.raycast import supersample_centres
from workbench.synth.rig import StereoRig

_ALBEDO_DARK, _ALBEDO_LIGHT, _ALBEDO_SURROUND = 0.08, 0.88, 0.35
_TEXELS_PER_MM = 8.0          # a 25 mm square is 200 texels: far finer than a supersample here


_RAYS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # camera -> {supersample: rays}


def camera_rays(camera: Camera, supersample: int) -> np.ndarray:
    """Undistorted normalised rays of all supersamples of ``camera`` -> (h * s, w * s, 2) float32
    (x/z, y/z); computed once per camera and supersampling."""
    cache = _RAYS.setdefault(camera, {})
    if supersample not in cache:
        w, h = camera.image_size_px
        s = supersample
        uu, vv = np.meshgrid(supersample_centres(0, w, s), supersample_centres(0, h, s))
        xy = undistort_normalized(np.stack([uu, vv], -1).reshape(-1, 2), camera.K, camera.dist_coeffs)
        cache[s] = xy.reshape(h * s, w * s, 2).astype(np.float32)
    return cache[supersample]


def board_camera(K, dist, image_size_px) -> Camera:
    """A camera for board renders (its own reference frame); images of at least 8 x 8 px."""
    w, h = image_size_px
    if int(w) != w or int(h) != h or w < 8 or h < 8:
        raise ValueError(f"image_size_px must be two integers >= 8; got {image_size_px!r}")
    return Camera(np.asarray(K, np.float64), image_size_px=(int(w), int(h)), dist_coeffs=np.asarray(dist, np.float64))


def board_texture(board) -> tuple[np.ndarray, tuple[float, float]]:
    """Albedo texture of ``board`` -> (image (th, tw) float32 in [0, 1], mm of texel (0, 0) centre).

    Chessboard: (cols + 1) x (rows + 1) squares, the square diagonal beyond corner (0, 0) dark,
    with a white margin one square wide. ChArUco: OpenCV's generated image, same margin.
    """
    s = board.square_mm
    cols, rows = board.inner_corners
    margin = s
    x0, y0 = -s - margin, -s - margin                           # board mm at the texture's outer edge
    tw = int(round(((cols + 1) * s + 2 * margin) * _TEXELS_PER_MM))
    th = int(round(((rows + 1) * s + 2 * margin) * _TEXELS_PER_MM))
    if board.kind == "charuco":
        cb = board.opencv_charuco()
        inner_w = int(round((cols + 1) * s * _TEXELS_PER_MM))
        inner_h = int(round((rows + 1) * s * _TEXELS_PER_MM))
        img = cb.generateImage((inner_w, inner_h), marginSize=0, borderBits=1).astype(np.float32) / 255.0
        tex = np.ones((th, tw), np.float32)
        m = int(round(margin * _TEXELS_PER_MM))
        tex[m:m + inner_h, m:m + inner_w] = img
        tex = _ALBEDO_DARK + (_ALBEDO_LIGHT - _ALBEDO_DARK) * tex
    else:
        xs = x0 + (np.arange(tw) + 0.5) / _TEXELS_PER_MM
        ys = y0 + (np.arange(th) + 0.5) / _TEXELS_PER_MM
        ix = np.floor(xs / s).astype(int)                       # square index; -1 = beyond corner 0
        iy = np.floor(ys / s).astype(int)
        inside_x = (ix >= -1) & (ix <= cols - 1)
        inside_y = (iy >= -1) & (iy <= rows - 1)
        dark = ((ix[None, :] + iy[:, None]) % 2 == 0) & inside_x[None, :] & inside_y[:, None]
        tex = np.where(dark, _ALBEDO_DARK, _ALBEDO_LIGHT).astype(np.float32)
    x_c = x0 + 0.5 / _TEXELS_PER_MM
    y_c = y0 + 0.5 / _TEXELS_PER_MM
    return tex, (x_c, y_c)


def render_board(
    camera: Camera,
    board,
    R_cam_from_board: np.ndarray,
    t_cam_from_board_mm: np.ndarray,
    *,
    supersample: int = 3,
    noise_sigma: float = 1.5,
    blur_sigma_px: float = 0.0,
    ramp: float = 0.15,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Render ``board`` seen by ``camera`` at pose ``X_cam = R X_board + t`` -> (h, w) uint8 grey.

    Parameters
    ----------
    noise_sigma : float
        Gaussian noise, grey levels (0-255).
    blur_sigma_px : float
        Gaussian blur of the rendered image (defocus), pixels; 0 = none.
    ramp : float
        Left-to-right brightness ramp, fraction of full scale.
    """
    import cv2

    R = _checks.as_array(R_cam_from_board, "R_cam_from_board", (3, 3))
    t = _checks.as_array(t_cam_from_board_mm, "t_cam_from_board_mm", (3,))
    if supersample < 1 or int(supersample) != supersample:
        raise ValueError(f"supersample must be a positive integer; got {supersample!r}")
    tex, (x_c, y_c) = _texture_cached(board)
    w, h = camera.image_size_px
    s = supersample
    y0, y1, x0, x1 = _board_window(camera, board, R, t, s)        # supersample rows/cols the board can reach
    samp = np.full((h * s, w * s), _ALBEDO_SURROUND, np.float32)
    if y1 > y0 and x1 > x0:
        xy = camera_rays(camera, s)[y0:y1, x0:x1]                        # (H', W', 2) float32
        x, y = xy[..., 0], xy[..., 1]
        n = R[:, 2].astype(np.float32)                           # board normal, camera frame
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.float32(n @ t) / (n[0] * x + n[1] * y + n[2])   # depth where each ray meets the plane
        valid = np.isfinite(lam) & (lam > 0)
        Rt_t = (R.T @ t).astype(np.float32)
        Rf = R.astype(np.float32)
        maps = []
        for k, c in ((0, x_c), (1, y_c)):                        # board coords = R^T (lam (x, y, 1) - t)
            xb = lam * (Rf[0, k] * x + Rf[1, k] * y + Rf[2, k]) - Rt_t[k]
            m = ((xb - np.float32(c)) * np.float32(_TEXELS_PER_MM)).astype(np.float32)
            m[~valid] = -1e6
            maps.append(m)
        samp[y0:y1, x0:x1] = cv2.remap(tex, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                       borderValue=_ALBEDO_SURROUND)
    img = samp.reshape(h, s, w, s).mean(axis=(1, 3))            # box filter over each pixel
    img = img * (1.0 - ramp / 2 + ramp * np.linspace(0.0, 1.0, w))[None, :]
    img = img * 255.0
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        rng = np.random.default_rng() if rng is None else rng
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _board_window(camera, board, R, t, s):
    """Supersample row/column range holding the board (its outer edge projected, 4 px spare)."""
    cols, rows = board.inner_corners
    sq = board.square_mm
    lo, hi = -2 * sq, np.array([cols + 1, rows + 1]) * sq     # texture extent, board mm
    edge = np.linspace(0.0, 1.0, 25)
    xs = np.concatenate([lo + (hi[0] - lo) * edge, np.full(25, hi[0]), lo + (hi[0] - lo) * edge, np.full(25, lo)])
    ys = np.concatenate([np.full(25, lo), lo + (hi[1] - lo) * edge, np.full(25, hi[1]), lo + (hi[1] - lo) * edge])
    X = np.stack([xs, ys, np.zeros_like(xs)], -1) @ R.T + t
    w, h = camera.image_size_px
    if np.any(X[:, 2] <= 1e-6):                                   # the board crosses the camera plane
        return 0, h * s, 0, w * s
    rays = camera_rays(camera, s)
    r_img = np.linalg.norm(rays[[0, 0, -1, -1], [0, -1, 0, -1]], axis=1).max()
    if np.linalg.norm(X[:, :2] / X[:, 2:], axis=1).max() > r_img:
        # beyond the image a distortion polynomial may fold back: do not trust the projected outline
        return 0, h * s, 0, w * s
    uv = project_px(X, camera.K, camera.dist_coeffs)
    u0, v0 = np.floor(uv.min(0) - 4).astype(int)
    u1, v1 = np.ceil(uv.max(0) + 4).astype(int)
    u0, u1 = max(u0, 0), min(u1, w)
    v0, v1 = max(v0, 0), min(v1, h)
    return v0 * s, v1 * s, u0 * s, u1 * s


_TEXTURES: dict = {}


def _texture_cached(board):
    key = (board.kind, board.inner_corners, board.square_mm, board.marker_mm, board.dictionary)
    if key not in _TEXTURES:
        _TEXTURES[key] = board_texture(board)
    return _TEXTURES[key]


def random_board_poses(
    cameras: list[Camera],
    board,
    n_views: int,
    *,
    coverage: float = 0.9,
    max_tilt_deg: float = 40.0,
    margin_px: float = 25.0,
    rng: np.random.Generator | None = None,
    max_tries: int = 20000,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board poses in the first camera's frame that keep the board inside every camera's view.

    Parameters
    ----------
    cameras : list of Camera, each posed in the first one's frame (the first at R = I, t = 0,
        the reference camera)
    coverage : float in (0, 1]
        Board corners fall inside the central ``coverage`` fraction of the reference image's width
        and height (1 = the whole image less ``margin_px``); lower values leave the image's outer
        part unseen, as a careless calibration does.
    max_tilt_deg : float
        Largest angle between the board normal and the reference camera's optical axis.

    Returns
    -------
    list of (R_first_from_board (3, 3), t_first_from_board_mm (3,))
    """
    if not 0.05 <= coverage <= 1.0:
        raise ValueError(f"coverage must lie in [0.05, 1]; got {coverage}")
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1; got {n_views}")
    rng = np.random.default_rng() if rng is None else rng
    cam0 = cameras[0]
    w, h = cam0.image_size_px
    half_w = min(coverage * w / 2, w / 2 - margin_px)
    half_h = min(coverage * h / 2, h / 2 - margin_px)
    box = (w / 2 - half_w, h / 2 - half_h, w / 2 + half_w, h / 2 + half_h)
    obj = board.object_points_mm()
    extent = obj.max(0) - obj.min(0)
    mid_b = (obj.max(0) + obj.min(0)) / 2
    f = cam0.K[0, 0]
    # distance at which the board's corner span fills 60-95 % of the allowed box's shorter fit
    fit = min(2 * half_w / extent[0], 2 * half_h / extent[1])   # px per mm allowed
    z_far, z_near = f / (0.55 * fit), f / (1.0 * fit)
    poses = []
    for _ in range(max_tries):
        if len(poses) == n_views:
            break
        z = rng.uniform(z_near, z_far)
        u = rng.uniform(box[0], box[2])
        v = rng.uniform(box[1], box[3])
        ray = np.linalg.solve(cam0.K, [u, v, 1.0])
        tilt = np.deg2rad(rng.uniform(0.3, 1.0) * max_tilt_deg)
        phi = rng.uniform(0, 2 * np.pi)
        R = (rodrigues(np.array([np.cos(phi), np.sin(phi), 0.0]) * tilt)      # unit axes
             @ rodrigues(np.array([0, 0, 1.0]) * rng.uniform(-0.35, 0.35)))
        t = ray * z - R @ mid_b
        X = obj @ R.T + t
        ok = True
        for k, cam in enumerate(cameras):
            Xc = cam.to_cam(X)
            if np.any(Xc[:, 2] <= 0):
                ok = False
                break
            uv = project_px(Xc, cam.K, cam.dist_coeffs)
            cw, ch = cam.image_size_px
            lo = (box[0], box[1]) if k == 0 else (margin_px, margin_px)
            hi = (box[2], box[3]) if k == 0 else (cw - 1 - margin_px, ch - 1 - margin_px)
            if uv[:, 0].min() < lo[0] or uv[:, 1].min() < lo[1] or uv[:, 0].max() > hi[0] or uv[:, 1].max() > hi[1]:
                ok = False
                break
            # the board must face the camera (seen from the front) for the detector's ordering
            centre_b = R.T @ (cam.centre_world_mm - t)                 # camera centre, board frame
            if centre_b[2] >= 0:
                ok = False
                break
        if ok:
            poses.append((R, t))
    if len(poses) < n_views:
        raise ValueError(f"could place only {len(poses)} of {n_views} board poses in view "
                         f"(coverage={coverage}, max_tilt_deg={max_tilt_deg}); lower the tilt or raise coverage")
    return poses


def toed_in_rig(k3: float = 0.0) -> StereoRig:
    """A 640 x 480 rig like the shared ``calib_dev`` one: f ~ 990 px, ~96 mm baseline, 3.9° toe-in.

    ``k3`` sets both lenses' sixth-order radial term (0 as in calib_dev) to test a lens the default
    model cannot represent exactly.
    """
    import cv2

    K_l = np.array([[987.3, 0, 327.8], [0, 990.1, 235.4], [0, 0, 1]])
    K_r = np.array([[995.6, 0, 314.2], [0, 993.0, 246.9], [0, 0, 1]])
    d_l = np.array([-0.135, 0.061, -0.0005, 0.0003, k3])
    d_r = np.array([-0.104, 0.027, 0.0004, -0.0006, k3])
    R = cv2.Rodrigues(np.array([0.003, -0.068, -0.002]))[0]
    t = np.array([-96.3, -1.2, 3.1])
    return StereoRig("calibrated", board_camera(K_l, d_l, (640, 480)), Camera(K_r, R, t, (640, 480), d_r))


@dataclass(frozen=True, eq=False)
class BoardViews:
    """Rendered views of one board set: images (h, w) uint8 and the true board poses (left frame)."""

    left: list
    right: list
    R_left_from_board: np.ndarray      # (v, 3, 3)
    t_left_from_board_mm: np.ndarray   # (v, 3)


def render_rig_views(rig: StereoRig, board, n_views: int, *, coverage: float = 0.9, noise_sigma: float = 1.5,
                     blur_sigma_px: float = 0.0, max_tilt_deg: float = 40.0, supersample: int = 3,
                     stereo: bool = True, seed: int = 0) -> BoardViews:
    """Render ``n_views`` board poses seen by both cameras of ``rig`` (only the left if not ``stereo``)."""
    rng = np.random.default_rng(seed)
    cams = [rig.left, rig.right] if stereo else [rig.left]
    poses = random_board_poses(cams, board, n_views, coverage=coverage, max_tilt_deg=max_tilt_deg, rng=rng)
    kw = dict(supersample=supersample, noise_sigma=noise_sigma, blur_sigma_px=blur_sigma_px, rng=rng)
    left = [render_board(rig.left, board, R, t, **kw) for R, t in poses]
    right = []
    if stereo:
        Rr, tr = rig.R_right_from_left, rig.t_right_from_left_mm
        right = [render_board(rig.right, board, Rr @ R, Rr @ t + tr, **kw) for R, t in poses]
    return BoardViews(left, right, np.array([p[0] for p in poses]), np.array([p[1] for p in poses]))
