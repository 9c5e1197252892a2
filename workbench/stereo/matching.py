"""Corner matching between the two views (paper §2.3).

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

Verification (:mod:`workbench.stereo.epipolar`) and the affine refinement after it
(:mod:`workbench.stereo.affine`) are the next steps.

References
----------
M. Pilu, "A direct method for stereo correspondence based on singular value
decomposition", CVPR 1997.
Z. Zhang, R. Deriche, O. Faugeras, Q.-T. Luong, "A robust technique for matching two
uncalibrated images through the recovery of the unknown epipolar geometry", AI 78, 1995.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks

__all__ = ["CORNER_MATCHERS", "METHODS", "MatchingConfig", "Matches", "match_corners", "patch_vectors"]

CORNER_MATCHERS = ("svd", "relaxation")
"""The paper's matchers of Harris corners (:func:`match_corners`)."""
METHODS = CORNER_MATCHERS + ("sift",)
"""Matchers. ``"sift"`` is the reference baseline (OpenCV SIFT + Lowe's ratio test), not
part of the paper's method; it brings its own keypoints (see :func:`workbench.stereo.two_view`)."""


@dataclass(frozen=True)
class MatchingConfig:
    """Settings of :func:`match_corners` and :func:`workbench.stereo.epipolar.verify_matches`.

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
                         matches (:func:`workbench.stereo.affine.refine_affine`), then verify again (True)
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


# ----------------------------------------------------------------------------- patches, NCC


def patch_vectors(gray: np.ndarray, uv: np.ndarray, w: int) -> np.ndarray:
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

    C = (patch_vectors(gray_l, uv_l, cfg.ncc_window_px) @ patch_vectors(gray_r, uv_r, cfg.ncc_window_px).T)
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
    if config.method not in CORNER_MATCHERS:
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
    ``C = (A . S - mean(S) sum(A)) / max(|S - mean(S)|, 1e-3)`` as in :func:`patch_vectors`.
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
    A = patch_vectors(gray_l, uv_l, w)  # (m, w*w)
    offs = np.arange(-rad, rad + 1, dtype=np.float64)
    start = uv_r.copy()
    if rectified:
        start[:, 1] = uv_l[:, 1]
        pos = start[:, None, :] + np.stack([offs, np.zeros_like(offs)], axis=1)[None]  # (m, k, 2)
        B = patch_vectors(gray_r, pos.reshape(-1, 2), w).reshape(m, len(offs), -1)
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
