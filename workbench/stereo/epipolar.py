"""Geometric verification of putative corner matches (paper §2.3).

Verification, :func:`verify_matches`, for both matchers: rectified pairs keep matches with
``|v_l - v_r| ≤ row_tolerance_px`` and positive disparity; general pairs fit ``F`` with
Hartley's normalised 8-point algorithm inside RANSAC (all hypotheses solved as one
batched SVD) scored by the Sampson error, refined on the inliers. Both then drop matches
whose displacement disagrees with the median of their nearest matched neighbours
(``smooth_tolerance_px``), which catches wrong matches that happen to satisfy the
epipolar constraint. A fit that a homography explains as well (planar scene or pure
rotation) is rejected.

References
----------
R. Hartley, "In defense of the eight-point algorithm", PAMI 19(6), 1997.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.stereo.matching import MatchingConfig
from workbench.types import StageError

__all__ = ["Verification", "sampson_error", "verify_matches"]


@dataclass(frozen=True, eq=False)
class Verification:
    """Result of :func:`verify_matches`.

    inlier       : (m,) bool, the match passed every check
    error_px     : (m,) float64, |v_l - v_r| (rectified) or Sampson distance (general), px
    F            : (3, 3) float64 fundamental matrix (x_rᵀ F x_l = 0, pixels), unit Frobenius
                   norm; None for rectified pairs
    check        : "rectified-rows" or "fundamental-ransac"
    counts       : matches left after each check, in order
    """

    inlier: np.ndarray
    error_px: np.ndarray
    F: np.ndarray | None
    check: str
    counts: dict

    def __post_init__(self):
        m = len(self.inlier)
        _checks.set_readonly(self, "inlier", (m,), bool)
        _checks.set_readonly(self, "error_px", (m,))
        if self.F is not None:
            _checks.set_readonly(self, "F", (3, 3))




def _hartley_T(uv: np.ndarray) -> np.ndarray:
    c = uv.mean(axis=0)
    s = np.sqrt(2) / max(np.mean(np.linalg.norm(uv - c, axis=1)), 1e-12)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]])


def _eight_point(xl: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """Batched 8-point on normalised homogeneous points: xl, xr (N, k, 3) -> F (N, 3, 3) rank 2."""
    A = (xr[:, :, :, None] * xl[:, :, None, :]).reshape(xl.shape[0], xl.shape[1], 9)  # (N, k, 9)
    if A.shape[1] == 8:
        # minimal samples: the last column of the complete QR of Aᵀ (9, 8) is orthogonal to
        # the eight rows of A, i.e. the null vector; several times cheaper than a batched SVD
        F = np.linalg.qr(A.transpose(0, 2, 1), mode="complete")[0][:, :, -1].reshape(-1, 3, 3)
    else:
        # least squares on k > 8 points: the smallest right singular vector (U is not needed)
        F = np.linalg.svd(A, full_matrices=False)[2][:, -1].reshape(-1, 3, 3)
    U, S, Vt = np.linalg.svd(F)
    S[:, 2] = 0
    return U @ (S[:, :, None] * Vt)


def _sampson_sq(F: np.ndarray, xl: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """Squared Sampson distance (N, n), px², of homogeneous pixel points (n, 3) for F (N, 3, 3)."""
    N, n = len(F), len(xl)
    # two GEMMs instead of per-hypothesis products: rows of F as one (3N, 3) matrix
    Fx = (F.reshape(-1, 3) @ xl.T).reshape(N, 3, n)  # (N, 3, n) epipolar lines in the right image
    Ftx = (F.transpose(0, 2, 1).reshape(-1, 3) @ xr.T).reshape(N, 3, n)  # (N, 3, n) ... in the left
    num = xr[:, 0] * Fx[:, 0] + xr[:, 1] * Fx[:, 1] + xr[:, 2] * Fx[:, 2]  # (N, n) x_rᵀ F x_l
    den = Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2
    return num * num / np.maximum(den, 1e-300)


def sampson_error(F: np.ndarray, xl: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """Sampson distance (N, n), px, of homogeneous pixel points (n, 3) for F (N, 3, 3)."""
    return np.sqrt(_sampson_sq(F, xl, xr))


def _fundamental_ransac(uv_l, uv_r, cfg) -> tuple[np.ndarray, np.ndarray]:
    n = len(uv_l)
    Tl, Tr = _hartley_T(uv_l), _hartley_T(uv_r)
    hl = np.c_[uv_l, np.ones(n)]
    hr = np.c_[uv_r, np.ones(n)]
    nl, nr = hl @ Tl.T, hr @ Tr.T
    rng = np.random.default_rng(cfg.ransac_seed)
    # every hypothesis is scored: stopping early at the usual confidence picked a different F
    # on the dev set (svd matcher, subject_02) whose pose failed the cheirality test
    idx = rng.integers(0, n, (cfg.ransac_hypotheses, 8))  # repeated indices give a poor F, harmless
    Fn = _eight_point(nl[idx], nr[idx])
    F = Tr.T @ Fn @ Tl  # (N, 3, 3) in pixels
    th2 = cfg.sampson_px ** 2
    err2 = _sampson_sq(F, hl, hr)  # (N, n)
    # MSAC score: truncated squared error
    best = int(np.argmin(np.minimum(err2, th2).sum(axis=1)))
    inl = err2[best] <= th2
    Fb = F[best]
    for _ in range(3):  # refit on all inliers
        if inl.sum() < 8:
            break
        Fn = _eight_point(nl[inl][None], nr[inl][None])
        Fb = (Tr.T @ Fn[0] @ Tl)
        inl = _sampson_sq(Fb[None], hl, hr)[0] <= th2
    Fb = Fb / np.linalg.norm(Fb)
    return Fb, sampson_error(Fb[None], hl, hr)[0]


def _smooth(uv_l, uv_r, keep, cfg) -> np.ndarray:
    """Drop matches whose displacement differs from their neighbours' median displacement."""
    from scipy.spatial import cKDTree

    idx = np.flatnonzero(keep)
    k = min(cfg.smooth_neighbours, len(idx) - 1)
    if k < 3:
        return keep
    disp = uv_r[idx] - uv_l[idx]  # (m, 2)
    _, nb = cKDTree(uv_l[idx]).query(uv_l[idx], k + 1)
    med = np.median(disp[nb[:, 1:]], axis=1)  # (m, 2), the match itself excluded
    out = keep.copy()
    out[idx] = np.linalg.norm(disp - med, axis=1) <= cfg.smooth_tolerance_px
    return out


def verify_matches(uv_left_px: np.ndarray, uv_right_px: np.ndarray, rectified: bool,
                   config: MatchingConfig | None = None) -> Verification:
    """Geometric verification of matched pixel pairs.

    Parameters
    ----------
    uv_left_px, uv_right_px : (m, 2) float64
        Matched positions, pixels; row k of each is one match.
    rectified : bool
        True: row constraint (and positive disparity). False: RANSAC fundamental matrix.
    config : MatchingConfig, optional

    Returns
    -------
    Verification

    Raises
    ------
    ValueError
        The two arrays differ in shape.
    StageError
        Fewer than ``min_matches`` matches survive, or (general pairs) a homography
        explains the inliers as well as F does (planar scene or pure rotation).

    Examples
    --------
    >>> uv_l = np.array([[100.0 + 10 * i, 50.0 + 7 * (i % 5)] for i in range(12)])
    >>> uv_r = uv_l - [30.0, 0.0]; uv_r[3, 1] += 5                    # one breaks the row rule
    >>> v = verify_matches(uv_l, uv_r, True)
    >>> int(v.inlier.sum()), bool(v.inlier[3])
    (11, False)
    """
    config = config or MatchingConfig()
    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r = _checks.as_array(uv_right_px, "uv_right_px", (len(uv_l), 2))
    m = len(uv_l)
    if m < config.min_matches:
        raise StageError("matching", f"{m} putative matches, need >= {config.min_matches} to verify; "
                         "detect more corners (corners.max_corners, corners.quality_level) or lower matching.min_ncc")
    counts = {"putative": m}
    if rectified:
        err = np.abs(uv_l[:, 1] - uv_r[:, 1])
        keep = (err <= config.row_tolerance_px) & (uv_l[:, 0] - uv_r[:, 0] > 0)
        counts["row_constraint"] = int(keep.sum())
        F, check = None, "rectified-rows"
    else:
        F, err = _fundamental_ransac(uv_l, uv_r, config)
        keep = err <= config.sampson_px
        counts["fundamental_ransac"] = int(keep.sum())
        check = "fundamental-ransac"
    keep = _smooth(uv_l, uv_r, keep, config)
    counts["displacement_consistency"] = int(keep.sum())
    if keep.sum() < config.min_matches:
        raise StageError("matching", f"{int(keep.sum())} verified matches ({counts}), need >= {config.min_matches}; "
                         f"check the rig type, or loosen matching.row_tolerance_px ({config.row_tolerance_px}) / "
                         f"matching.sampson_px ({config.sampson_px})")
    if not rectified:
        _check_not_degenerate(uv_l[keep], uv_r[keep], config)
    return Verification(keep, err, F, check, counts)


def _check_not_degenerate(uv_l, uv_r, cfg) -> None:
    import cv2

    # a homography explaining >= homography_ratio of the points is found by a 4-point sample
    # of its inliers; draw enough for that at 1 - 1e-6 confidence (OpenCV stops earlier when
    # it finds one), not OpenCV's default 2000 (which a non-planar face always exhausts)
    iters = int(np.ceil(np.log(1e-6) / np.log1p(-min(cfg.homography_ratio, 0.999) ** 4)))
    H, mask = cv2.findHomography(uv_l, uv_r, cv2.RANSAC, 2.0 * cfg.sampson_px, maxIters=4 * max(iters, 10))
    n_h = 0 if mask is None else int(mask.sum())
    if n_h >= cfg.homography_ratio * len(uv_l):
        raise StageError(
            "matching",
            f"degenerate geometry: a homography explains {n_h} of the {len(uv_l)} F inliers "
            f"(>= {cfg.homography_ratio:.0%}), so the scene is planar or the camera only rotated and F, R, T "
            "are not determined; move the second camera sideways (a baseline of >= 10 % of the distance)",
        )
