"""Affine patch refinement and guided matching of verified corner matches (paper §2.3).

After verification (:mod:`workbench.stereo.two_view`, both matchers): each verified right position is
refined by Gauss-Newton on the NCC of a left patch warped by the local affine of the
neighbouring matches (:func:`refine_affine`): square patches are biased by the foreshortening
between general views (median error 0.35 -> 0.12 px on the dev general rigs, relaxation). Then guided
matching: each left corner that no verified match uses gets a right position predicted by that
local affine (:func:`predict_right`); the warped NCC is searched along the epipolar line within
±4 px of it (:func:`warped_ncc`), the peak must beat every peak 2 px or more away by 0.02
(neighbours mispredict across the nose ridge, where a near false peak is common), is refined
the same way and kept at NCC >= 0.85; the union is verified again (rows or F, and
displacement consistency).
"""
from __future__ import annotations

import numpy as np

from workbench import _checks
from workbench.stereo.matching import patch_vectors

__all__ = ["local_affines", "predict_right", "refine_affine", "warped_ncc"]


def _neighbour_affines(q, uv_l, uv_r, k, leave_one_out):
    """Least-squares affines ``uv_r ≈ M (uv_l - ml) + mr`` over the k nearest matches of each
    query (left image). Returns M (q, 2, 2), ml, mr (q, 2) and the distance to the nearest
    match (q,); M is the identity where the neighbours are fewer than 4 or nearly collinear."""
    from scipy.spatial import cKDTree

    n_q = len(q)
    M = np.broadcast_to(np.eye(2), (n_q, 2, 2)).copy()
    kk = min(k + 1 if leave_one_out else k, len(uv_l))
    if n_q == 0 or kk - leave_one_out < 4:
        return M, np.asarray(q, float).copy(), np.asarray(q, float).copy(), np.full(n_q, np.inf)
    d, nb = cKDTree(uv_l).query(q, kk)  # (q, kk)
    if leave_one_out:
        d, nb = d[:, 1:], nb[:, 1:]  # the first is the match itself
    ml, mr = uv_l[nb].mean(axis=1), uv_r[nb].mean(axis=1)  # (q, 2)
    X, Y = uv_l[nb] - ml[:, None], uv_r[nb] - mr[:, None]
    XtX = np.einsum("mki,mkj->mij", X, X)  # (q, 2, 2)
    ev = np.linalg.eigvalsh(XtX)  # ascending
    ok = ev[:, 0] > 1e-3 * np.maximum(ev[:, 1], 1e-12) * nb.shape[1]
    M[ok] = np.linalg.solve(XtX[ok], np.einsum("mki,mkj->mij", X[ok], Y[ok])).transpose(0, 2, 1)
    return M, ml, mr, d[:, 0]


def local_affines(uv_left_px: np.ndarray, uv_right_px: np.ndarray, k: int = 12) -> np.ndarray:
    """(m, 2, 2) local Jacobians of the left -> right map, from each match's k nearest matches.

    ``uv_r ≈ M_i (uv_l - uv_l_i) + c`` fitted by least squares over the neighbours of match i
    (itself included) in the left image; M_i is the identity where the neighbours are fewer
    than 4 or nearly collinear.
    """
    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r = _checks.as_array(uv_right_px, "uv_right_px", (len(uv_l), 2))
    return _neighbour_affines(uv_l, uv_l, uv_r, k, False)[0]


def refine_affine(
    gray_left: np.ndarray,
    gray_right: np.ndarray,
    uv_left_px: np.ndarray,
    uv_right_px: np.ndarray,
    affines: np.ndarray,
    rectified: bool,
    window_px: int = 11,
    iterations: int = 6,
    max_shift_px: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel right positions by Gauss-Newton on the NCC of affinely warped patches.

    The left W×W patch around ``uv_l`` is compared with the right image sampled at
    ``uv_r + M (offsets)``, M the local affine (:func:`local_affines`), so that the
    foreshortening between general views does not bias the peak as a square patch does.
    Only the translation is solved (along u alone on rectified pairs, where rows are equal).
    A match keeps its input position when the refinement moves it farther than
    ``max_shift_px`` or lowers its correlation.

    Returns
    -------
    uv_right_px : (m, 2) float64, refined
    ncc : (m,) float64, correlation of the warped patches at the returned positions
    """
    import cv2

    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r0 = _checks.as_array(uv_right_px, "uv_right_px", (len(uv_l), 2))
    M = _checks.as_array(affines, "affines", (len(uv_l), 2, 2))
    m = len(uv_l)
    if m == 0:
        return uv_r0.copy(), np.zeros(0)
    L = patch_vectors(gray_left, uv_l, window_px)  # (m, P) float32, zero-mean unit-norm
    gr = gray_right.astype(np.float32)
    # image and its gradients as one 3-channel image: one remap samples all three
    stack = cv2.merge([gr, cv2.Sobel(gr, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8),
                       cv2.Sobel(gr, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)])
    warped = _warped_grid(M, window_px)  # (m, P, 2)

    def step_at(t):
        q = t.astype(np.float32)[:, None, :] + warped  # (m, P, 2)
        S = cv2.remap(stack, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)  # (m, P, 3)
        Rn, nR = _unit_rows(S[..., 0])
        Gx = S[..., 1] - S[..., 1].mean(axis=1, keepdims=True)
        Gy = S[..., 2] - S[..., 2].mean(axis=1, keepdims=True)
        # d(Rn)/dt: the gradient, made orthogonal to Rn (the normalisation) and scaled by 1/|Rc|
        Jx = (Gx - Rn * (Rn * Gx).sum(axis=1, keepdims=True)) / nR
        Jy = (Gy - Rn * (Rn * Gy).sum(axis=1, keepdims=True)) / nR
        e = Rn - L
        bx, by = (Jx * e).sum(axis=1), (Jy * e).sum(axis=1)
        hxx, hxy, hyy = (Jx * Jx).sum(axis=1), (Jx * Jy).sum(axis=1), (Jy * Jy).sum(axis=1)
        step = np.zeros((m, 2))
        if rectified:
            step[:, 0] = -bx / np.maximum(hxx, 1e-12)
        else:
            det = np.maximum(hxx * hyy - hxy * hxy, 1e-12)
            step[:, 0] = -(hyy * bx - hxy * by) / det
            step[:, 1] = -(hxx * by - hxy * bx) / det
        return step

    t = uv_r0.copy()
    for _ in range(iterations):
        step = step_at(t)
        n = np.linalg.norm(step, axis=1, keepdims=True)
        t = t + step * np.minimum(1.0, 0.5 / np.maximum(n, 1e-12))  # at most 0.5 px a step
    c0, c1 = warped_ncc(gray_left, gray_right, uv_l, np.stack([uv_r0, t]), M, window_px)
    keep = (np.linalg.norm(t - uv_r0, axis=1) <= max_shift_px) & (c1 >= c0)
    out = np.where(keep[:, None], t, uv_r0)
    return out, np.where(keep, c1, c0)


def predict_right(uv_query_px: np.ndarray, uv_left_px: np.ndarray, uv_right_px: np.ndarray,
                  k: int = 12, leave_one_out: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predict the right positions of left pixels from the local affine of nearby matches.

    ``leave_one_out``: the queries are the matches' own left pixels, and each is predicted
    from its neighbours without itself.

    Returns ``pred (q, 2)``, ``M (q, 2, 2)`` (see :func:`local_affines`) and the distance of
    each query to its nearest match, px (far queries are extrapolations).
    """
    q = _checks.as_array(uv_query_px, "uv_query_px", (-1, 2))
    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r = _checks.as_array(uv_right_px, "uv_right_px", (len(uv_l), 2))
    M, ml, mr, gap = _neighbour_affines(q, uv_l, uv_r, k, leave_one_out)
    return mr + np.einsum("mij,mj->mi", M, q - ml), M, gap


def warped_ncc(gray_left: np.ndarray, gray_right: np.ndarray, uv_left_px: np.ndarray,
               uv_right_px: np.ndarray, affines: np.ndarray, window_px: int = 11) -> np.ndarray:
    """NCC of left patches with affinely warped right patches at one or more positions.

    ``uv_right_px`` is (m, 2) or (k, m, 2) (k candidate positions per match); returns (m,) or
    (k, m). The warp is that of :func:`refine_affine`.
    """
    import cv2

    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    pos = np.asarray(uv_right_px, np.float64)
    single = pos.ndim == 2
    pos = pos[None] if single else pos
    if pos.shape[1:] != uv_l.shape:
        raise ValueError(f"uv_right_px must be (m, 2) or (k, m, 2) with m = {len(uv_l)}; got {np.shape(uv_right_px)}")
    M = _checks.as_array(affines, "affines", (len(uv_l), 2, 2))
    warped = _warped_grid(M, window_px)
    L = patch_vectors(gray_left, uv_l, window_px)  # (m, P)
    gr = gray_right.astype(np.float32)
    out = np.empty(pos.shape[:2])
    for k, t in enumerate(pos):
        q = t.astype(np.float32)[:, None, :] + warped
        R = cv2.remap(gr, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        out[k] = (_unit_rows(R)[0] * L).sum(axis=1)
    return out[0] if single else out


def _warped_grid(M: np.ndarray, window_px: int) -> np.ndarray:
    """(m, P, 2) float32 offsets of a W×W patch grid mapped by each match's affine M (m, 2, 2)."""
    off = np.arange(-(window_px // 2), window_px // 2 + 1, dtype=np.float64)
    ox, oy = np.meshgrid(off, off)
    # matmul, not einsum: the same two products and one sum per entry, much faster
    return np.matmul(np.stack([ox.ravel(), oy.ravel()], axis=1), M.transpose(0, 2, 1)).astype(np.float32)


def _unit_rows(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows made zero-mean and unit-norm (norm floored at 1e-3), and their norms (m, 1)."""
    Rc = R - R.mean(axis=1, keepdims=True)
    nR = np.maximum(np.sqrt((Rc * Rc).sum(axis=1, keepdims=True)), 1e-3)
    return Rc / nR, nR
