"""Corner matching between the two views, and geometric verification (paper §2.3).

Two matchers, chosen by ``MatchingConfig.method``:

``"svd"`` (Pilu 1997, after Scott & Longuet-Higgins)
    ``G_ij = (C_ij + 1) / 2 · exp(-r_ij² / 2σ²)`` with ``C_ij`` the normalised
    cross-correlation of the W×W patches around left corner i and right corner j, and
    ``r_ij`` their distance; ``G = T D Uᵀ`` (SVD), ``P = T E Uᵀ`` with ``E = I``; ``i ↔ j``
    when ``P_ij`` is the largest of its row and of its column.

``"relaxation"`` (Zhang, Deriche, Faugeras & Luong 1995)
    candidates are the ``relax_candidates`` best-correlated corners of each left corner;
    the strength of candidate ``(i, j)`` is its correlation times the sum, over left corners
    ``k`` near ``i``, of the best candidate ``(k, l)`` whose displacement is similar to that
    of ``(i, j)`` (weighted by correlation and by closeness); weak candidates are dropped
    and strengths recomputed (``relax_iterations``); then winner-take-all in both
    directions.

How ``r_ij`` is measured. Disparities on the dev rigs reach 150 px, so the raw image
distance would make ``exp(-r²/2σ²)`` either vanish for every true pair (σ small) or stop
discriminating (σ ≥ 150). The caller passes ``expected_shift_px``, the displacement of the
face between the views (the shift of the skin-box centres), and ``r_ij`` is the distance of
corner j from where corner i lands after that shift: ``r_ij = |uv_r_j - (uv_l_i + shift)|``.
What remains is the disparity *variation* over the face (depth relief ±60 mm at 650 mm
≈ ±10 % of the disparity), hence ``sigma_px = 15`` by default. On rectified pairs the
row constraint is also applied as a gate (``|v_l - v_r| ≤ row_gate_px``) and ``r_ij``
is then the disparity difference alone. Pairs farther than ``gate_sigmas · σ`` are
gated out (``G_ij = 0``), so ``G`` is sparse; its connected blocks are decomposed one by
one, which is exact (the SVD of a block-diagonal matrix is the union of the blocks' SVDs)
and is what makes 500 × 500 corners fast. When gating leaves one block larger than
``max_block``, the weakest links are cut (raise the ``C`` floor) until it splits.

``W`` (``ncc_window_px``, 11): large enough to be distinctive on skin texture, small enough
that the 10-20° foreshortening between general views changes a patch little.

Verification, :func:`verify_matches`, for both matchers: rectified pairs keep matches with
``|v_l - v_r| ≤ row_tolerance_px`` and positive disparity; general pairs fit ``F`` with
Hartley's normalised 8-point algorithm inside RANSAC (all hypotheses solved as one
batched SVD) scored by the Sampson error, refined on the inliers. Both then drop matches
whose displacement disagrees with the median of their nearest matched neighbours
(``smooth_tolerance_px``), which catches wrong matches that happen to satisfy the
epipolar constraint. A fit that a homography explains as well (planar scene or pure
rotation) is rejected.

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

References
----------
M. Pilu, "A direct method for stereo correspondence based on singular value
decomposition", CVPR 1997.
Z. Zhang, R. Deriche, O. Faugeras, Q.-T. Luong, "A robust technique for matching two
uncalibrated images through the recovery of the unknown epipolar geometry", AI 78, 1995.
R. Hartley, "In defense of the eight-point algorithm", PAMI 19(6), 1997.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.types import StageError

__all__ = ["METHODS", "MatchingConfig", "Matches", "Verification", "match_corners", "verify_matches",
           "local_affines", "refine_affine", "predict_right", "warped_ncc"]

METHODS = ("svd", "relaxation", "sift")
"""Matchers. ``"sift"`` is the reference baseline (OpenCV SIFT + Lowe's ratio test), not
part of the paper's method; it brings its own keypoints (see :func:`workbench.stereo.two_view`)."""


@dataclass(frozen=True)
class MatchingConfig:
    """Settings of :func:`match_corners` and :func:`verify_matches`.

    method             : one of :data:`METHODS`
    ncc_window_px      : W of the W×W correlation patch; odd (11)
    sigma_px           : σ of the proximity term, measured after the expected shift (15)
    gate_sigmas        : candidate pairs farther than this many σ are gated out (3)
    row_gate_px        : rectified pairs: candidate gate on |v_l - v_r| (2.0)
    min_ncc            : candidate pairs need C_ij ≥ this (0.5); final pairs too
    max_block          : largest block decomposed by one SVD before weak links are cut (400)
    relax_candidates   : relaxation: candidates kept per left corner (4)
    relax_radius_px    : relaxation: neighbourhood radius in the left image (30)
    relax_disparity_px : relaxation: displacements within this count as similar (3)
    relax_iterations   : relaxation: strength updates (3)
    sift_ratio         : SIFT baseline: Lowe's ratio test threshold (0.8)
    refine_radius_px   : sub-pixel NCC refinement of the right position searches integer
                         offsets up to this far (2; 0 = off), then fits a parabola
    row_tolerance_px   : verification, rectified: keep |v_l - v_r| ≤ this (1.0)
    sampson_px         : verification, general: RANSAC inlier threshold on the Sampson
                         distance in pixels (1.0)
    ransac_hypotheses  : verification, general: 8-point samples drawn (500)
    ransac_seed        : seed of the RANSAC sampler (results are reproducible)
    smooth_neighbours  : verification: neighbours for the displacement-consistency check (8)
    smooth_tolerance_px: verification: drop a match whose displacement is farther than this
                         from its neighbours' median displacement (4.0)
    homography_ratio   : verification, general: degenerate when a homography explains at
                         least this fraction of the F inliers (0.95)
    min_matches        : fewer verified matches raise StageError (8)
    affine_refine      : after verification, refine each right position by Gauss-Newton on
                         the NCC of a patch warped by the local affine of its neighbouring
                         matches (:func:`refine_affine`), then verify again (True)
    affine_window_px   : W of that patch; odd (11)
    affine_neighbours  : matches used for each local affine (12)
    densify            : after that, left corners left unmatched get a right position
                         predicted from the local affine of their verified neighbours and
                         refined the same way; kept when the warped NCC reaches
                         ``densify_min_ncc``, then everything is verified again (True)
    densify_min_ncc    : (0.85)
    densify_max_gap_px : only corners within this distance of a verified match (20)
    densify_search_px  : guided matching searches the epipolar line this far either side of
                         the prediction, in 1 px steps (4)
    densify_margin     : ... and keeps a corner only when its best NCC beats every peak 2 px
                         or more away by this much (0.02)
    """

    method: str = "svd"
    ncc_window_px: int = 11
    sigma_px: float = 15.0
    gate_sigmas: float = 3.0
    row_gate_px: float = 2.0
    min_ncc: float = 0.5
    max_block: int = 400
    relax_candidates: int = 4
    relax_radius_px: float = 30.0
    relax_disparity_px: float = 3.0
    relax_iterations: int = 3
    sift_ratio: float = 0.8
    refine_radius_px: int = 2
    row_tolerance_px: float = 1.0
    sampson_px: float = 1.0
    ransac_hypotheses: int = 500
    ransac_seed: int = 0
    smooth_neighbours: int = 8
    smooth_tolerance_px: float = 4.0
    homography_ratio: float = 0.95
    min_matches: int = 8
    affine_refine: bool = True
    affine_window_px: int = 11
    affine_neighbours: int = 12
    densify: bool = True
    densify_min_ncc: float = 0.85
    densify_max_gap_px: float = 20.0
    densify_search_px: int = 4
    densify_margin: float = 0.02

    def __post_init__(self):
        _checks.check_choice(self.method, "method", METHODS)
        if self.ncc_window_px < 3 or self.ncc_window_px % 2 == 0:
            raise ValueError(f"ncc_window_px must be an odd integer >= 3; got {self.ncc_window_px}")
        if self.affine_window_px < 3 or self.affine_window_px % 2 == 0:
            raise ValueError(f"affine_window_px must be an odd integer >= 3; got {self.affine_window_px}")


PRESETS = {"default": MatchingConfig(), "svd": MatchingConfig(), "relaxation": MatchingConfig(method="relaxation"),
           "sift": MatchingConfig(method="sift")}


@dataclass(frozen=True, eq=False)
class Matches:
    """Putative matches (before verification).

    idx_left, idx_right : (m,) int64, indices into the left / right corner arrays
    ncc                 : (m,) float64, correlation C of the pair's patches
    score               : (m,) float64, matcher score (SVD: P_ij; relaxation: strength)
    uv_right_refined_px : (m, 2) float64, right position refined by sub-pixel NCC search
                          around the matched corner (the right corner itself when
                          ``refine_radius_px`` is 0); on rectified pairs v = v_left
    n_blocks            : SVD: number of blocks decomposed; else 0
    largest_block       : SVD: (rows, cols) of the largest decomposed block; else (0, 0)
    """

    idx_left: np.ndarray
    idx_right: np.ndarray
    ncc: np.ndarray
    score: np.ndarray
    uv_right_refined_px: np.ndarray
    n_blocks: int = 0
    largest_block: tuple[int, int] = (0, 0)

    def __post_init__(self):
        m = len(self.idx_left)
        _checks.set_readonly(self, "idx_left", (m,), np.int64)
        _checks.set_readonly(self, "idx_right", (m,), np.int64)
        _checks.set_readonly(self, "ncc", (m,))
        _checks.set_readonly(self, "score", (m,))
        _checks.set_readonly(self, "uv_right_refined_px", (m, 2))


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


# ----------------------------------------------------------------------------- patches, NCC


def _patch_vectors(gray: np.ndarray, uv: np.ndarray, w: int) -> np.ndarray:
    """(n, w*w) float32 zero-mean unit-norm patches sampled bilinearly at sub-pixel ``uv``."""
    import cv2

    h = w // 2
    off = np.arange(-h, h + 1, dtype=np.float32)
    ox, oy = np.meshgrid(off, off)  # (w, w)
    mx = (uv[:, 0, None].astype(np.float32) + ox.ravel()[None]).astype(np.float32)  # (n, w*w)
    my = (uv[:, 1, None].astype(np.float32) + oy.ravel()[None]).astype(np.float32)
    p = cv2.remap(gray.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    p = p - p.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(p, axis=1, keepdims=True)
    return p / np.maximum(norm, 1e-3)


def _gated_affinity(gray_l, gray_r, uv_l, uv_r, shift, rectified, F, cfg):
    """NCC (n_l, n_r), distance r (n_l, n_r) and the gate.

    C is one matrix product of all patches. The geometric gates are evaluated only on the pairs
    a k-d tree finds near the predicted position (``r`` is inf elsewhere): an (n_l, n_r) dense
    distance computation costs several times the product.
    """
    from scipy.spatial import cKDTree

    C = (_patch_vectors(gray_l, uv_l, cfg.ncc_window_px) @ _patch_vectors(gray_r, uv_r, cfg.ncc_window_px).T)
    C = C.astype(np.float64)  # (n_l, n_r)
    pred = uv_l + np.asarray(shift, np.float64)[None]  # (n_l, 2)
    r_max = cfg.gate_sigmas * cfg.sigma_px
    slack = 1.0 + 1e-9  # the tree gives a superset; the exact tests below decide
    if rectified:
        # box |du| <= r_max, |v_r - v_l| <= row_gate_px as a Chebyshev ball in scaled axes
        scale = np.array([1.0 / max(r_max, 1e-12), 1.0 / max(cfg.row_gate_px, 1e-12)])
        ql = np.c_[pred[:, 0], uv_l[:, 1]] * scale
        pairs = cKDTree(ql).sparse_distance_matrix(cKDTree(uv_r * scale), slack, p=np.inf, output_type="ndarray")
    else:
        pairs = cKDTree(pred).sparse_distance_matrix(cKDTree(uv_r), r_max * slack, output_type="ndarray")
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    du = uv_r[j, 0] - pred[i, 0]  # (q,)
    dv = uv_r[j, 1] - pred[i, 1]
    if rectified:
        rq = np.abs(du)
        ok = np.abs(uv_r[j, 1] - uv_l[i, 1]) <= cfg.row_gate_px
    else:
        rq = np.hypot(du, dv)
        ok = np.ones(len(i), bool)
        if F is not None:
            lines = np.c_[uv_l, np.ones(len(uv_l))] @ F.T  # (n_l, 3) epipolar lines in the right image
            lines /= np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
            dist = np.abs(np.sum(lines[i, :2] * uv_r[j], axis=1) + lines[i, 2])  # (q,) px
            ok &= dist <= cfg.row_gate_px
    ok &= (rq <= r_max) & (C[i, j] >= cfg.min_ncc)
    r = np.full(C.shape, np.inf)
    r[i, j] = rq
    gate = np.zeros(C.shape, bool)
    gate[i[ok], j[ok]] = True
    return C, r, gate


# ----------------------------------------------------------------------------- SVD (Pilu)


def _svd_block(G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual row/column maxima of P = T Uᵀ for one block; returns (rows, cols, P values)."""
    if G.shape == (1, 1):
        return np.array([0]), np.array([0]), np.array([1.0])
    T, _, Ut = np.linalg.svd(G, full_matrices=False)
    P = T @ Ut  # (a, b), E = I
    jr = np.argmax(P, axis=1)
    ic = np.argmax(P, axis=0)
    rows = np.flatnonzero(ic[jr] == np.arange(len(jr)))
    cols = jr[rows]
    return rows, cols, P[rows, cols]


def _blocks(gate: np.ndarray, weight: np.ndarray, max_block: int):
    """Connected blocks of the bipartite gate graph, cutting weak links inside big blocks."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n_l, n_r = gate.shape
    todo = [(np.arange(n_l), np.arange(n_r), 0.0)]
    out = []
    while todo:
        rows, cols, floor = todo.pop()
        g = gate[np.ix_(rows, cols)] & (weight[np.ix_(rows, cols)] > floor)
        a, b = np.nonzero(g)
        graph = coo_matrix((np.ones(len(a)), (a, len(rows) + b)), shape=(len(rows) + len(cols),) * 2)
        ncomp, lab = connected_components(graph, directed=False)
        lab_r, lab_c = lab[: len(rows)], lab[len(rows):]
        has_edge = np.zeros(ncomp, bool)
        has_edge[lab_r[a]] = True
        for c in np.flatnonzero(has_edge):
            br, bc = rows[lab_r == c], cols[lab_c == c]
            if max(len(br), len(bc)) > max_block and floor < 0.99:
                todo.append((br, bc, floor + 0.1 if floor else 0.6))
            else:
                out.append((br, bc, floor))
    return out


def _match_svd(C, r, gate, cfg) -> Matches:
    G = np.where(gate, (C + 1) / 2 * np.exp(-r ** 2 / (2 * cfg.sigma_px ** 2)), 0.0)  # (n_l, n_r)
    il, ir, sc = [], [], []
    largest = (0, 0)
    blocks = _blocks(gate, C, cfg.max_block)
    for rows, cols, floor in blocks:
        Gb = G[np.ix_(rows, cols)] * (C[np.ix_(rows, cols)] > floor)
        a, b, p = _svd_block(Gb)
        keep = Gb[a, b] > 0
        il.append(rows[a[keep]]), ir.append(cols[b[keep]]), sc.append(p[keep])
        if len(rows) * len(cols) > largest[0] * largest[1]:
            largest = (len(rows), len(cols))
    il = np.concatenate(il) if il else np.zeros(0, np.int64)
    ir = np.concatenate(ir) if ir else np.zeros(0, np.int64)
    sc = np.concatenate(sc) if sc else np.zeros(0)
    return il, ir, sc, (len(blocks), largest)


# ----------------------------------------------------------------------------- relaxation (Zhang)


def _match_relaxation(C, r, gate, uv_l, uv_r, cfg) -> Matches:
    from scipy.spatial import cKDTree

    n_l, n_r = C.shape
    k = min(cfg.relax_candidates, n_r)
    # the k best-correlated gated candidates of each left corner; only gated pairs can gain
    # strength, so the rest of the (n_l, n_r) matrix is never looked at
    gi, gj = np.nonzero(gate)
    gc = C[gi, gj]
    order = np.argsort(gi * 3.0 - gc, kind="stable")  # by left corner, best correlation first (|C| <= 1)
    gi, gj, gc = gi[order], gj[order], gc[order]
    slot = np.arange(len(gi)) - np.searchsorted(gi, gi)  # rank within its left corner
    top = slot < k
    gi, gj, gc, slot = gi[top], gj[top], gc[top], slot[top]
    cand = np.zeros((n_l, k), np.int64)  # (n_l, k) right indices, best first
    cand[gi, slot] = gj
    cc = np.zeros((n_l, k))
    cc[gi, slot] = gc
    valid = np.zeros((n_l, k), bool)
    valid[gi, slot] = True
    flat = gi * k + slot  # (c,) flat index of each gated candidate
    disp = uv_r[gj] - uv_l[gi]  # (c, 2)
    # compatible candidate pairs: distinct left corners within relax_radius_px, displacements
    # within relax_disparity_px, different right corners. A 4-D ball of radius sqrt(2) on
    # ((u, v) / radius, displacement / disparity) holds them all; the exact tests follow.
    rad, dis = cfg.relax_radius_px, cfg.relax_disparity_px
    feat = np.c_[uv_l[gi] / rad, disp / dis]  # (c, 4)
    pairs = cKDTree(feat).query_pairs(np.sqrt(2.0) + 1e-9, output_type="ndarray")  # (e, 2)
    x, y = pairs[:, 0], pairs[:, 1]
    dl, dr = uv_l[gi[x]] - uv_l[gi[y]], disp[x] - disp[y]
    dist = np.hypot(dl[:, 0], dl[:, 1])  # (e,) px in the left image
    dd = np.hypot(dr[:, 0], dr[:, 1])  # (e,) px, displacement difference
    ok = (gi[x] != gi[y]) & (dist <= rad) & (dd < dis) & (gj[x] != gj[y])
    closeness = np.exp(-dd[ok] / dis) / (1.0 + dist[ok] / rad)  # (e',)
    x, y = np.r_[x[ok], y[ok]], np.r_[y[ok], x[ok]]  # both directions: (E,)
    closeness = np.r_[closeness, closeness]
    # support of candidate x: sum over the left corners b near it of the best compatible
    # candidate of b, i.e. a maximum per group (x, b) and a sum per x
    key = x * n_l + gi[y]
    grp = np.argsort(key, kind="stable")
    x, y, closeness, key = x[grp], y[grp], closeness[grp], key[grp]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, np.int64)
    x_flat, y_flat = flat[x[first]], flat[y]
    strength = cc.copy()
    for _ in range(max(1, cfg.relax_iterations)):
        w = np.where(valid, strength / max(strength.max(), 1e-12), 0.0).ravel()  # (n_l * k,) normalised
        contrib = np.maximum.reduceat(w[y_flat] * closeness, first) if len(first) else np.zeros(0)
        support = np.bincount(x_flat, weights=contrib, minlength=n_l * k).reshape(n_l, k)
        strength = np.where(valid, cc * support, 0.0)
        # weak candidates of each corner leave the competition (relaxation step)
        valid &= strength >= 0.5 * strength.max(axis=1, keepdims=True)
    best = np.argmax(strength, axis=1)  # (n_l,)
    j = cand[np.arange(n_l), best]
    s = strength[np.arange(n_l), best]
    ok = s > 0
    # winner-take-all in the other direction: each right corner keeps its strongest left corner
    col_best = np.full(n_r, -1.0)
    np.maximum.at(col_best, j[ok], s[ok])
    ok &= s >= col_best[j]
    il = np.flatnonzero(ok)
    # ties can leave two left corners on one right corner: keep the first
    _, first = np.unique(j[il], return_index=True)
    il = il[np.sort(first)]
    return il, j[il], strength[il, best[il]], (0, (0, 0))


# ----------------------------------------------------------------------------- public: matching


def match_corners(
    gray_left: np.ndarray,
    gray_right: np.ndarray,
    uv_left_px: np.ndarray,
    uv_right_px: np.ndarray,
    expected_shift_px: np.ndarray,
    rectified: bool,
    config: MatchingConfig | None = None,
    F_px: np.ndarray | None = None,
) -> Matches:
    """Match corners of the left image to corners of the right image.

    Parameters
    ----------
    gray_left, gray_right : (h, w) uint8
        Grey images.
    uv_left_px, uv_right_px : (n_l, 2), (n_r, 2) float64
        Corner positions (u, v), pixels.
    expected_shift_px : (2,) float64
        Expected displacement right - left of the face (e.g. skin-box centre shift), px.
    rectified : bool
        True for a rectified (parallel) rig: the row constraint gates candidates.
    config : MatchingConfig, optional
        ``method`` is ``"svd"`` or ``"relaxation"``.
    F_px : (3, 3) float64, optional
        Fundamental matrix (``x_rᵀ F x_l = 0``, pixels) of a general pair, e.g. from a first
        pass: candidates are then gated by their distance to the epipolar line
        (``row_gate_px``), as rows gate them on rectified pairs (guided matching).

    Returns
    -------
    Matches
        One-to-one putative matches.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> img = (rng.random((60, 80)) * 255).astype(np.uint8)
    >>> uv = np.array([[20.0, 20], [40, 30], [60, 40]])
    >>> shifted = np.roll(img, -5, axis=1)                     # right view = left moved 5 px left
    >>> m = match_corners(img, shifted, uv, uv - [5, 0], np.array([-5.0, 0]), True)
    >>> m.idx_left.tolist(), m.idx_right.tolist()
    ([0, 1, 2], [0, 1, 2])
    """
    config = config or MatchingConfig()
    if config.method not in ("svd", "relaxation"):
        raise ValueError(f"config.method must be 'svd' or 'relaxation' for corner matching; got {config.method!r}")
    for name, g in (("gray_left", gray_left), ("gray_right", gray_right)):
        if np.ndim(g) != 2 or np.asarray(g).dtype != np.uint8:
            raise ValueError(f"{name} must be an (h, w) uint8 image; got shape {np.shape(g)} dtype {np.asarray(g).dtype}")
    uv_l = _checks.as_array(uv_left_px, "uv_left_px", (-1, 2))
    uv_r = _checks.as_array(uv_right_px, "uv_right_px", (-1, 2))
    shift = _checks.as_array(expected_shift_px, "expected_shift_px", (2,))
    if F_px is not None:
        F_px = _checks.as_array(F_px, "F_px", (3, 3))
    if len(uv_l) == 0 or len(uv_r) == 0:
        return Matches(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 2)))
    C, r, gate = _gated_affinity(gray_left, gray_right, uv_l, uv_r, shift, rectified, F_px, config)
    if config.method == "svd":
        il, ir, sc, (nb, largest) = _match_svd(C, r, gate, config)
    else:
        il, ir, sc, (nb, largest) = _match_relaxation(C, r, gate, uv_l, uv_r, config)
    ref, ncc = _refine_right(gray_left, gray_right, uv_l[il], uv_r[ir], rectified, config)
    return Matches(il, ir, np.where(np.isfinite(ncc), ncc, C[il, ir]), sc, ref, nb, largest)


def _ncc_grid(gray: np.ndarray, start: np.ndarray, A: np.ndarray, w: int, rad_u: int, rad_v: int) -> np.ndarray:
    """(m, 2 rad_v + 1, 2 rad_u + 1) NCC of the patches ``A`` (m, w*w), zero-mean unit-norm,
    with the w x w patches of ``gray`` at ``start`` (m, 2) plus every integer offset.

    One (w + 2 rad_v) x (w + 2 rad_u) window is sampled per match instead of one patch per
    offset; patch sums come from integral images of the window (float64), so
    ``C = (A . S - mean(S) sum(A)) / max(|S - mean(S)|, 1e-3)`` as in :func:`_patch_vectors`.
    """
    import cv2

    m = len(start)
    h = w // 2
    ou = np.arange(-(h + rad_u), h + rad_u + 1, dtype=np.float64)
    ov = np.arange(-(h + rad_v), h + rad_v + 1, dtype=np.float64)
    gv, gu = np.meshgrid(ov, ou, indexing="ij")  # (H, W) window offsets
    mx = (start[:, 0, None] + gu.ravel()[None]).astype(np.float32)  # (m, H*W)
    my = (start[:, 1, None] + gv.ravel()[None]).astype(np.float32)
    win = cv2.remap(gray.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    win = win.reshape(m, len(ov), len(ou)).astype(np.float64)  # (m, H, W)
    kv, ku = 2 * rad_v + 1, 2 * rad_u + 1

    def box(x):  # (m, H, W) -> (m, kv, ku) sums over every w x w patch
        I = np.zeros((m, x.shape[1] + 1, x.shape[2] + 1))
        I[:, 1:, 1:] = x.cumsum(axis=1).cumsum(axis=2)
        return I[:, w:, w:] - I[:, :-w, w:] - I[:, w:, :-w] + I[:, :-w, :-w]

    s1, s2 = box(win), box(win * win)
    n = w * w
    norm = np.sqrt(np.maximum(s2 - s1 * s1 / n, 0.0))
    A2 = A.reshape(m, w, w).astype(np.float64)
    AS = np.empty((m, kv, ku))
    for i in range(kv):
        for j in range(ku):
            AS[:, i, j] = np.einsum("mab,mab->m", A2, win[:, i:i + w, j:j + w])
    sum_a = A2.sum(axis=(1, 2))[:, None, None]
    return (AS - s1 / n * sum_a) / np.maximum(norm, 1e-3)


def _refine_right(gray_l, gray_r, uv_l, uv_r, rectified, cfg):
    """Sub-pixel right position of each match: NCC on a grid of integer offsets, parabola fit.

    Independently detected corners sit up to ~1 px apart on the surface; refining the right
    position against the left patch makes it the correspondence of the left corner itself.
    Returns (m, 2) positions and (m,) NCC at the refined position (NaN when not refined).
    """
    rad = cfg.refine_radius_px
    m = len(uv_l)
    if rad <= 0 or m == 0:
        return uv_r.copy(), np.full(m, np.nan)
    w = cfg.ncc_window_px
    A = _patch_vectors(gray_l, uv_l, w)  # (m, w*w)
    offs = np.arange(-rad, rad + 1, dtype=np.float64)
    start = uv_r.copy()
    if rectified:
        start[:, 1] = uv_l[:, 1]
        pos = start[:, None, :] + np.stack([offs, np.zeros_like(offs)], axis=1)[None]  # (m, k, 2)
        B = _patch_vectors(gray_r, pos.reshape(-1, 2), w).reshape(m, len(offs), -1)
        c = np.einsum("md,mkd->mk", A, B)  # (m, k)
    else:
        # a (k, k) grid: one shared window per match is several times cheaper than k*k patches
        c = _ncc_grid(gray_r, start, A, w, rad, rad).reshape(m, -1)  # (m, k*k)
    k = len(offs)
    if rectified:
        cu = c
        best = np.argmax(cu, axis=1)
        du = _parabola(cu, best)
        out = start.copy()
        out[:, 0] += offs[best] + du
        return out, c[np.arange(m), best]
    c2 = c.reshape(m, k, k)  # (m, v, u)
    best = np.argmax(c, axis=1)
    bv, bu = best // k, best % k
    du = _parabola(c2[np.arange(m), bv, :], bu)
    dv = _parabola(c2[np.arange(m), :, bu], bv)
    out = start.copy()
    out[:, 0] += offs[bu] + du
    out[:, 1] += offs[bv] + dv
    return out, c[np.arange(m), best]


def _parabola(c: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Sub-sample peak offset in [-0.5, 0.5] of rows of ``c`` around index ``best``."""
    m, k = c.shape
    i = np.clip(best, 1, k - 2)
    rows = np.arange(m)
    a, b, d = c[rows, i - 1], c[rows, i], c[rows, i + 1]
    den = a - 2 * b + d
    off = np.where(np.abs(den) > 1e-9, 0.5 * (a - d) / np.where(den == 0, 1, den), 0.0)
    off = np.clip(off + (i - best), -0.5, 0.5)
    off[(best == 0) | (best == k - 1)] = 0.0  # peak on the border of the search grid: no fit
    return off


# ----------------------------------------------------------------------------- verification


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


# ----------------------------------------------------------------------------- affine refinement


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
    L = _patch_vectors(gray_left, uv_l, window_px)  # (m, P) float32, zero-mean unit-norm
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
    L = _patch_vectors(gray_left, uv_l, window_px)  # (m, P)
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
