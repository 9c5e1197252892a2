"""Fill points: depth where the face has no matched corner (cheeks, jaw, chin, temples).

Harris corners gather where the skin has texture; smooth cheeks, the jaw line and the chin get
few or none, and there the fitted template can only extrapolate from the five clicks and its
shape prior. On the dev captures, a fit to the exact surface at the corners' own positions is
as far off as the real fit (hard set p90 2.2 mm either way), while a fit to dense exact points
reaches 0.6 mm: coverage, not corner accuracy, limits the result.

So after the corners are matched and the two-view geometry is known, the working pair is
rectified with that geometry, OpenCV's semi-global matcher (``StereoSGBM``) gives a disparity
for every pixel of the face mask, and on a grid of pixels farther than ``gap_px`` from every
corner match that disparity starts the same affine-warped NCC refinement the corners get
(:func:`workbench.stereo.affine.refine_affine`). A fill point is kept when its refined
correlation reaches ``min_ncc``; it is triangulated by the corners' depth code, in the same
frame and units as :class:`workbench.stereo.two_view.SparseResult`'s points.

SGBM compares intensities, so both views are first contrast-normalised locally (each pixel
minus its neighbourhood mean, over its standard deviation): a gain or colour difference
between the cameras then costs nothing. The refinement itself is NCC, gain- and offset-free.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from workbench import _checks


@dataclass(frozen=True)
class FillConfig:
    """Settings of the fill points (working pixels: about 1.55 px per template mm).

    enabled      : compute fill points for the fit (True)
    grid_px      : spacing of the candidate grid (4 px, ~2.6 mm on the face)
    gap_px       : only candidates farther than this from every corner match (6 px)
    min_ncc      : refined affine-warped NCC a fill point needs (0.9)
    block_px     : SGBM block size (5)
    erode_px     : the face mask is eroded by this before sampling, so that no window straddles
                   the silhouette (2)
    margin_px    : SGBM searches the corners' disparity range widened by this either side (8)
    max_disparities : a wider search than this (a rig whose rectification stretches the face)
                   skips the fill and says so in its stats (256)
    lcn_sigma_px : scale of the local contrast normalisation before SGBM (4)
    weight       : weight of a fill point in the fit, a corner's being 1 (1). Fill points are
                   noisier than corners (weak texture, grazing angles); 0.5 measured better on the
                   synthetic rig's fully textured faces (rigid p90 0.62 -> 0.54 mm) and worse on the
                   dev captures (hard set p90 1.70 -> 1.85 mm), so real captures decide
    """

    enabled: bool = True
    grid_px: int = 4
    gap_px: float = 6.0
    min_ncc: float = 0.9
    block_px: int = 5
    erode_px: int = 2
    margin_px: int = 8
    max_disparities: int = 256
    lcn_sigma_px: float = 4.0
    weight: float = 1.0

    def __post_init__(self):
        if self.grid_px < 1 or self.block_px < 1 or self.block_px % 2 == 0:
            raise ValueError(f"grid_px must be >= 1 and block_px odd and >= 1; got {self.grid_px}, {self.block_px}")
        if not 0.0 <= self.weight <= 1.0:
            raise ValueError(f"weight must lie in [0, 1]; got {self.weight}")
        if not -1.0 <= self.min_ncc <= 1.0:
            raise ValueError(f"min_ncc must lie in [-1, 1]; got {self.min_ncc}")


@dataclass(frozen=True, eq=False)
class FillPoints:
    """Fill points of one capture.

    points_cam : (n, 3) float64, left-camera frame, the unit of the sparse corners (mm if
                 ``metric`` else unit baseline)
    uv_left_working_px, uv_right_working_px : (n, 2) their pixels in the working images
"    ncc        : (n,) refined correlation
    colors_rgb : (n, 3) uint8, the left working image's colour at each point
    stats      : counts and the reason when the fill was skipped
    seconds    : time taken
    """

    points_cam: np.ndarray
    uv_left_working_px: np.ndarray
    uv_right_working_px: np.ndarray
    ncc: np.ndarray
    colors_rgb: np.ndarray
    stats: dict
    seconds: float

    def __post_init__(self):
        n = len(self.points_cam)
        _checks.set_readonly(self, "points_cam", (-1, 3))
        for name in ("uv_left_working_px", "uv_right_working_px"):
            _checks.set_readonly(self, name, (n, 2))
        _checks.set_readonly(self, "ncc", (n,))
        _checks.set_readonly(self, "colors_rgb", (n, 3), np.uint8)


def _normalise_contrast(gray: np.ndarray, sigma: float) -> np.ndarray:
    """(I - local mean) / local std, mapped to uint8 (what SGBM takes)."""
    import cv2

    g = gray.astype(np.float32)
    m = cv2.GaussianBlur(g, (0, 0), sigma)
    v = cv2.GaussianBlur(g * g, (0, 0), sigma) - m * m
    z = (g - m) / np.sqrt(np.maximum(v, 4.0))  # std floor 2 grey levels: flat areas stay flat
    return np.clip(z * 40.0 + 128.0, 0, 255).astype(np.uint8)


def _empty(stats: dict, t0: float) -> FillPoints:
    z2 = np.zeros((0, 2))
    return FillPoints(np.zeros((0, 3)), z2, z2, np.zeros(0), np.zeros((0, 3), np.uint8), stats,
                      time.perf_counter() - t0)


def fill_points(sparse, config: FillConfig = FillConfig(), matching=None) -> FillPoints:
    """Fill points for the parts of the face mask that no corner match covers.

    sparse   : :class:`workbench.stereo.two_view.SparseResult` (its working pair, masks, geometry
               and matches)
    matching : the :class:`workbench.stereo.matching.MatchingConfig` the corners used (affine
               neighbours and window); default settings when None
    Returns no points (with ``stats["skipped"]`` saying why) rather than failing: the corners
    alone are a valid input to the fit.
    """
    import cv2
    from scipy.spatial import cKDTree

    from workbench.stereo.affine import predict_right, refine_affine
    from workbench.stereo.matching import MatchingConfig
    from workbench.stereo.depth import triangulate

    t0 = time.perf_counter()
    matching = matching or MatchingConfig()
    wp, g = sparse.working, sparse.geometry
    if wp is None or sparse.uv_left_working_px is None:
        return _empty({"skipped": "no working pair (SIFT baseline or an old result)"}, t0)
    uv_l, uv_r = sparse.uv_left_working_px, sparse.uv_right_working_px
    if len(uv_l) < matching.affine_neighbours:
        return _empty({"skipped": f"{len(uv_l)} corner matches, fewer than the {matching.affine_neighbours} "
                                  "that predict a fill point's local affine"}, t0)
    gray_l = cv2.cvtColor(wp.left.rgb, cv2.COLOR_RGB2GRAY)
    gray_r = cv2.cvtColor(wp.right.rgb, cv2.COLOR_RGB2GRAY)
    skin = sparse.skin_left
    mask = getattr(skin, "working", skin).mask
    h, w = gray_l.shape
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(g.K_left, None, g.K_right, None, (w, h), g.R_right_from_left,
                                                 g.t_right_from_left.reshape(3, 1),
                                                 flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    if abs(P2[1, 3]) > abs(P2[0, 3]):
        return _empty({"skipped": "the baseline is mostly vertical; SGBM searches rows only"}, t0)

    def to_rect(uv, K, R, P):
        return cv2.undistortPoints(np.asarray(uv, np.float64).reshape(-1, 1, 2), K, None, R=R, P=P).reshape(-1, 2)

    d_c = to_rect(uv_l, g.K_left, R1, P1)[:, 0] - to_rect(uv_r, g.K_right, R2, P2)[:, 0]
    lo = int(np.floor(d_c.min())) - config.margin_px
    n_disp = int(np.ceil((np.ceil(d_c.max()) + config.margin_px - lo) / 16.0) * 16)
    if n_disp > config.max_disparities:
        return _empty({"skipped": f"the corners' disparities span {n_disp} px after rectification "
                                  f"(> max_disparities {config.max_disparities})"}, t0)
    # candidates: a grid over the eroded mask, away from every corner match
    k = 2 * config.erode_px + 1
    inner = cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    vv, uu = np.mgrid[0:h:config.grid_px, 0:w:config.grid_px]
    on = inner[vv, uu]
    q = np.c_[uu[on], vv[on]].astype(np.float64)
    gap, _ = cKDTree(uv_l).query(q)
    q = q[gap > config.gap_px]
    stats = {"candidates": int(len(q)), "sgbm_disparity_range_px": [lo, lo + n_disp]}
    if len(q) == 0:
        return _empty({**stats, "skipped": "the corner matches cover the whole mask"}, t0)
    qr = to_rect(q, g.K_left, R1, P1)
    # SGBM only over the candidates' box in the rectified pair (both views the same columns,
    # so disparities are unchanged), widened by the search range on the left and by the
    # normalisation's and block's reach: a third of the pixels of the whole frame
    b = config.block_px
    pad = int(np.ceil(3 * config.lcn_sigma_px)) + b
    r0, r1 = max(int(np.floor(qr[:, 1].min())) - pad, 0), min(int(np.ceil(qr[:, 1].max())) + pad + 1, h)
    c0 = max(int(np.floor(qr[:, 0].min())) - pad - max(lo + n_disp, 0), 0)
    c1 = min(int(np.ceil(qr[:, 0].max())) + pad + 1, w)
    if r1 - r0 < 2 * pad or c1 - c0 < 2 * pad:
        return _empty({**stats, "skipped": "the face falls outside the rectified frame"}, t0)
    rect = []
    for im, K, R, P in ((gray_l, g.K_left, R1, P1), (gray_r, g.K_right, R2, P2)):
        mx, my = cv2.initUndistortRectifyMap(K, None, R, P, (w, h), cv2.CV_32FC1)
        rect.append(_normalise_contrast(cv2.remap(im, mx[r0:r1, c0:c1], my[r0:r1, c0:c1], cv2.INTER_LINEAR),
                                        config.lcn_sigma_px))
    sgbm = cv2.StereoSGBM_create(minDisparity=lo, numDisparities=n_disp, blockSize=b, P1=8 * b * b, P2=32 * b * b,
                                 disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2)
    disp = sgbm.compute(rect[0], rect[1]).astype(np.float32) / 16.0
    iu, iv = np.rint(qr[:, 0]).astype(int) - c0, np.rint(qr[:, 1]).astype(int) - r0
    inside = (iu >= 0) & (iu < disp.shape[1]) & (iv >= 0) & (iv < disp.shape[0])
    d = np.full(len(q), -np.inf)
    d[inside] = disp[iv[inside], iu[inside]]
    ok = d >= lo  # SGBM marks pixels without a unique, consistent disparity below minDisparity
    q, qr, d = q[ok], qr[ok], d[ok].astype(np.float64)
    stats["with_disparity"] = int(len(q))
    if len(q) == 0:
        return _empty({**stats, "skipped": "SGBM found no consistent disparity in the mask"}, t0)
    # the rectified right pixel, back to the working right image: K_r R2ᵀ K'⁻¹ (u - d, v, 1)
    ray = np.c_[qr[:, 0] - d, qr[:, 1], np.ones(len(d))] @ np.linalg.inv(P2[:, :3]).T
    x = (ray @ R2) @ g.K_right.T
    start = x[:, :2] / x[:, 2:]
    rectified = sparse.check == "rectified-rows"
    if rectified:
        start[:, 1] = q[:, 1]  # rows are equal on a rectified pair
    _, M, _ = predict_right(q, uv_l, uv_r, matching.affine_neighbours)
    ref, ncc = refine_affine(gray_l, gray_r, q, start, M, rectified, window_px=matching.affine_window_px)
    good = ncc >= config.min_ncc
    if not rectified and sparse.F is not None:
        from workbench.stereo.epipolar import sampson_error

        one = np.ones((len(q), 1))
        good &= sampson_error(sparse.F[None], np.c_[q, one], np.c_[ref, one])[0] <= matching.sampson_px
    q, ref, ncc = q[good], ref[good], ncc[good]
    X = triangulate(g, q, ref)
    z_r = X @ g.R_right_from_left[2] + g.t_right_from_left[2]
    front = np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (z_r > 0)
    stats.update(accepted_ncc=int(good.sum()), points=int(front.sum()))
    q = q[front]
    col = wp.left.rgb[q[:, 1].astype(int), q[:, 0].astype(int)]   # grid pixels are integers
    return FillPoints(X[front] @ wp.left_from_working.T, q, ref[front], ncc[front], col, stats,
                      time.perf_counter() - t0)
