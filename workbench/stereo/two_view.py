"""Two-view depth of the matched face corners: capture -> sparse 3-D points (paper §2.1-2.4).

:func:`reconstruct_sparse` runs the front half of the method on one capture: skin
segmentation of both images (:mod:`workbench.stereo.segmentation`), Harris corners in each mask
(:mod:`workbench.stereo.corners`), SVD or relaxation matching (:mod:`workbench.stereo.matching`),
geometric verification (:mod:`workbench.stereo.epipolar`), affine refinement
(:mod:`workbench.stereo.affine`), then depth:

Parallel (rectified, calibrated) rigs
    ``Z = f B / d`` with ``d = u_l - u_r``, ``X = Z (u_l - c_x) / f_x``,
    ``Y = Z (v - c_y) / f_y`` (``v`` the mean row of the two views), millimetres.

General rigs (relative pose unknown)
    ``F`` from the verified matches, ``E = K_rᵀ F K_l``, the four ``(R, T)`` of ``E``
    and the one that puts the points in front of both cameras (cheirality). ``|T| = 1``:
    the scale of a general pair is unknown, and points come out in *unit-baseline units*
    (``SparseResult.metric`` is False); the alignment stage fixes the scale. Depth is
    computed twice: by the paper's closed form (eqs 6-7, as we read them: ``X_r = R X_l + T``
    with ``X_l = Z_l p_l`` and ``p_l = K_l⁻¹ (u_l, v_l, 1)`` gives, from the right image's
    x coordinate ``x_r`` (normalised), ``Z_l = (T_x - x_r T_z) / (x_r r_3·p_l - r_1·p_l)``
    and ``X_l = Z_l p_l``) and by linear (DLT) triangulation; the points are the DLT ones
    and ``SparseResult.depth_comparison`` reports how far the two differ.

:func:`triangulate` applies the same depth code to any pixel pairs (the five clicked
landmarks), so they land in the same frame and units as the corners.

Everything runs on the working pair of :mod:`workbench.stereo.working`: both images at one face
scale, undistorted (and rectified on ``calibrated`` rigs), so every window and threshold is
in face units and the depth code sees pinhole pixels. Results are mapped back to the raw
images (pixels) and to the left camera frame (points).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from workbench import _checks
from workbench.stereo.corners import CornersConfig, detect_corners
from workbench.stereo.depth import (TwoViewGeometry, depth_paper, depth_parallel, pose_from_F, project, refine_pose,
                                    triangulate, triangulate_linear)
from workbench.stereo.fill import FillConfig
from workbench.stereo.affine import local_affines, predict_right, refine_affine, warped_ncc
from workbench.stereo.epipolar import Verification, verify_matches
from workbench.stereo.matching import MatchingConfig, match_corners
from workbench.stereo.segmentation import SegmentationConfig, SkinResult, segment_skin
from workbench.types import StageError

__all__ = ["StereoConfig", "TwoViewGeometry", "SparseResult", "reconstruct_sparse", "triangulate", "triangulate_raw"]


@dataclass(frozen=True)
class StereoConfig:
    """Settings of :func:`reconstruct_sparse`.

    segmentation, corners, matching : the stage configs (see their modules)
    max_reprojection_px : drop triangulated points whose reprojection error in either view
                          exceeds this (2.0 px); rectified pairs: the row residual
    min_points          : fewer 3-D points than this raise StageError (8)
    sift_max_features   : SIFT baseline only: keypoints per image (2000)
    """

    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    corners: CornersConfig = field(default_factory=CornersConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    fill: FillConfig = field(default_factory=FillConfig)
    max_reprojection_px: float = 2.0
    min_points: int = 8
    sift_max_features: int = 2000



@dataclass(frozen=True, eq=False)
class SparseResult:
    """Sparse face points of one capture.

    points_cam        : (n, 3) float64, left-camera frame; mm if ``metric`` else unit-baseline units
    metric            : True = millimetres (parallel rig); False = unit baseline (general rig)
    colors_rgb        : (n, 3) uint8, left-image colour at each point
    uv_left_px        : (n, 2) float64, left pixel of each point in the raw (distorted) image
    uv_right_px       : (n, 2) float64, right pixel, raw
    match_ncc         : (n,) float64, patch correlation of the match (SIFT baseline: 0)
    match_score       : (n,) float64, matcher score (SVD P_ij, relaxation strength, SIFT 1 - ratio)
    epipolar_error_px : (n,) float64, |v_l - v_r| (rectified) or Sampson distance (general)
    reprojection_error_px : (n,) float64, max over both views of the reprojection error
    geometry          : TwoViewGeometry used for depth, in working pixels (``working``); its frame
                        is the working left frame (= the left camera frame except on rectified
                        ``calibrated`` rigs, see ``working.left_from_working``)
    F                 : (3, 3) fundamental matrix of the working pixels (general rigs) or None
    check             : verification used: "rectified-rows" or "fundamental-ransac"
    skin_left, skin_right : SkinResult of each raw image (mask and box in raw pixels)
    depth_comparison  : general rigs: eqs 6-7 vs linear triangulation (median/max |ΔZ| in
                        unit-baseline units and relative); empty for parallel rigs
    stats             : counts per stage
    timings_s         : seconds per stage
    working           : the :class:`workbench.stereo.working.WorkingPair` the front end ran on
    uv_left_working_px, uv_right_working_px : (n, 2) the points' pixels in the working images
    """

    points_cam: np.ndarray
    metric: bool
    colors_rgb: np.ndarray
    uv_left_px: np.ndarray
    uv_right_px: np.ndarray
    match_ncc: np.ndarray
    match_score: np.ndarray
    epipolar_error_px: np.ndarray
    reprojection_error_px: np.ndarray
    geometry: TwoViewGeometry
    F: np.ndarray | None
    check: str
    skin_left: SkinResult
    skin_right: SkinResult
    depth_comparison: dict
    stats: dict
    timings_s: dict
    working: object = None
    uv_left_working_px: np.ndarray | None = None
    uv_right_working_px: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.points_cam)
        _checks.set_readonly(self, "points_cam", (-1, 3))
        _checks.set_readonly(self, "colors_rgb", (n, 3), np.uint8)
        for name in ("uv_left_px", "uv_right_px"):
            _checks.set_readonly(self, name, (n, 2))
        for name in ("match_ncc", "match_score", "epipolar_error_px", "reprojection_error_px"):
            _checks.set_readonly(self, name, (n,))


# ----------------------------------------------------------------------------- pipeline


def _sift_pairs(gray_l, gray_r, mask_l, mask_r, cfg: StereoConfig):
    """Reference baseline: SIFT keypoints in the masks + Lowe's ratio test (mutual)."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=cfg.sift_max_features)
    kl, dl = sift.detectAndCompute(gray_l, mask_l.astype(np.uint8))
    kr, dr = sift.detectAndCompute(gray_r, mask_r.astype(np.uint8))
    uv_l = np.array([k.pt for k in kl], np.float64).reshape(-1, 2)
    uv_r = np.array([k.pt for k in kr], np.float64).reshape(-1, 2)
    if len(kl) < 2 or len(kr) < 2:
        return uv_l, uv_r, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dl, dr, k=2)
    il, ir, sc = [], [], []
    for m in knn:
        if len(m) == 2 and m[0].distance < cfg.matching.sift_ratio * m[1].distance:
            il.append(m[0].queryIdx), ir.append(m[0].trainIdx), sc.append(1 - m[0].distance / max(m[1].distance, 1e-9))
    il, ir, sc = np.array(il, np.int64), np.array(ir, np.int64), np.array(sc)
    # one-to-one: each right keypoint keeps its best left keypoint
    order = np.argsort(-sc)
    _, first = np.unique(ir[order], return_index=True)
    keep = np.sort(order[first])
    return uv_l, uv_r, il[keep], ir[keep], sc[keep]


def _densify(gray_l, gray_r, c_l, il, keep, uv_l_raw, uv_r_raw, ncc, score, ver, rectified, cfg, stats):
    """Guided matching of the left corners that no match uses; returns the extended arrays and
    the verification of the union (see ``MatchingConfig.densify``)."""
    k_idx = np.flatnonzero(keep)
    used = np.zeros(len(c_l), bool)
    used[np.asarray(il, int)[k_idx]] = True  # corners of rejected putative matches get a second chance
    rest = np.flatnonzero(~used)
    pred, M, gap = predict_right(c_l[rest], uv_l_raw[k_idx], uv_r_raw[k_idx], cfg.affine_neighbours)
    h, w = gray_r.shape
    near = (gap <= cfg.densify_max_gap_px) & (pred[:, 0] >= 0) & (pred[:, 0] <= w - 1) & (pred[:, 1] >= 0) & (pred[:, 1] <= h - 1)
    rest, pred, M = rest[near], pred[near], M[near]
    if rectified:
        pred[:, 1] = c_l[rest, 1]  # rows are equal on a rectified pair
        direction = np.broadcast_to([1.0, 0.0], pred.shape)
    else:
        # along the epipolar line through the prediction
        line = np.c_[c_l[rest], np.ones(len(rest))] @ ver.F.T  # (q, 3)
        direction = np.c_[line[:, 1], -line[:, 0]] / np.maximum(np.hypot(line[:, 0], line[:, 1]), 1e-12)[:, None]
    # search the epipolar line around the prediction for the best and a distinct NCC peak:
    # where neighbours mispredict (e.g. across the nose ridge) a nearby false peak is common
    steps = np.arange(-cfg.densify_search_px, cfg.densify_search_px + 1, dtype=np.float64)
    cand = pred[None] + steps[:, None, None] * direction[None]  # (k, q, 2)
    c_all = warped_ncc(gray_l, gray_r, c_l[rest], cand, M, cfg.affine_window_px)  # (k, q)
    best = np.argmax(c_all, axis=0)
    far = np.abs(steps[:, None] - steps[best][None]) >= 2
    second = np.where(far, c_all, -1.0).max(axis=0)
    distinct = c_all[best, np.arange(len(rest))] - second >= cfg.densify_margin
    start = cand[best, np.arange(len(rest))]
    ref, c = refine_affine(gray_l, gray_r, c_l[rest], start, M, rectified, window_px=cfg.affine_window_px)
    good = (c >= cfg.densify_min_ncc) & distinct
    rest, ref, c = rest[good], ref[good], c[good]
    uv_l_raw = np.vstack([uv_l_raw, c_l[rest]])
    uv_r_raw = np.vstack([uv_r_raw, ref])
    ncc = np.concatenate([np.asarray(ncc, float), c])
    score = np.concatenate([np.asarray(score, float), c])  # guided matches: their warped NCC
    uv_l, uv_r = uv_l_raw, uv_r_raw  # working pixels are pinhole: nothing to undistort
    cand = np.concatenate([k_idx, len(keep) + np.arange(len(rest))])
    ver2 = verify_matches(uv_l[cand], uv_r[cand], rectified, cfg)
    inl = np.zeros(len(uv_l_raw), bool)
    inl[cand[ver2.inlier]] = True
    err = np.concatenate([ver.error_px, np.zeros(len(rest))])
    err[cand] = ver2.error_px
    counts = {**ver.counts, "guided_candidates": int(near.sum()), "guided_accepted_ncc": int(len(rest)),
              "after_guided_matching": int(inl.sum())}
    stats["verification"] = counts
    return uv_l_raw, uv_r_raw, uv_l, uv_r, ncc, score, Verification(inl, err, ver2.F, ver2.check, counts)


def _segmentation_error(exc: StageError, name: str, other_rgb, config, lm, region, core) -> StageError:
    """The segmentation failure of one view, naming its image; when this view's clicks find the
    face in the other image instead, the views are swapped."""
    other = "right.png" if name == "left.png" else "left.png"
    try:
        segment_skin(other_rgb, config.segmentation, landmarks_px=lm, face_region=region, face_core=core)
    except StageError:
        detail = str(exc).split(": ", 1)[-1]
        return StageError("segmentation", f"{name}: {detail}")
    return StageError("input", f"{name} and {other} look swapped: the {name[:-4]}-view clicks of landmarks.json "
                               f"find the face in {other}, not in {name}; swap the two images")


def reconstruct_sparse(capture, config: StereoConfig | None = None, template=None) -> SparseResult:
    """Sparse 3-D face points from one stereo capture (paper §2.1-2.4).

    Parameters
    ----------
    capture : workbench.io.Capture
        Images, calibration (``rig`` "parallel", "calibrated" or "general") and landmarks.
    config : StereoConfig, optional
    template : workbench.template.Template, optional
        Its key points give the face scale and oval from the clicks (default: the full template).

    Returns
    -------
    SparseResult
        Points in the left-camera frame (mm for parallel and calibrated rigs and for general
        rigs with ``baseline_mm``; unit-baseline units otherwise), their raw pixels, colours,
        errors, the working geometry, the skin results, counts and seconds per stage.

    Raises
    ------
    ValueError
        The two images differ in size or are not uint8 RGB.
    StageError
        Clicks that fit no face, a face too small, not enough skin, corners, matches (< 8
        verified) or 3-D points, or a degenerate fundamental matrix on a general rig.
    """
    import cv2

    from workbench.template import load_template
    from workbench.stereo.working import face_region_mask, make_working_pair

    config = config or StereoConfig()
    L, Rimg = np.asarray(capture.left_rgb), np.asarray(capture.right_rgb)
    if L.shape != Rimg.shape or L.ndim != 3 or L.dtype != np.uint8 or Rimg.dtype != np.uint8:
        raise ValueError(f"capture images must be two (h, w, 3) uint8 images of one size; "
                         f"got left {L.shape} {L.dtype}, right {Rimg.shape} {Rimg.dtype}")
    template = template or load_template("full")
    timings: dict[str, float] = {}
    stats: dict = {}
    t0 = time.perf_counter()

    def lap(name):
        nonlocal t0
        t = time.perf_counter()
        timings[name] = timings.get(name, 0.0) + (t - t0)
        t0 = t

    wp = make_working_pair(capture, template)
    rectified = wp.rig == "parallel"
    stats["working"] = wp.to_json()
    lap("working_images")

    skins = []
    views = ((wp.left, wp.landmarks_left_px, wp.pose_left, "left.png", wp.right),
             (wp.right, wp.landmarks_right_px, wp.pose_right, "right.png", wp.left))
    for view, lm, pose, name, other in views:
        uv, _ = pose.project(template.vertices_mm)
        face_scale = float(np.sqrt(((uv - uv.mean(0)) ** 2).sum(1).mean()))
        region = face_region_mask(template.vertices_mm, template.faces, pose, view.rgb.shape[:2],
                                  config.segmentation.region_margin * face_scale,
                                  config.segmentation.region_forehead_mm, config.segmentation.region_chin_mm)
        core = face_region_mask(template.vertices_mm, template.faces, pose, view.rgb.shape[:2])
        try:
            skins.append(segment_skin(view.rgb, config.segmentation, landmarks_px=lm, face_region=region,
                                      face_core=core))
        except StageError as exc:
            raise _segmentation_error(exc, name, other.rgb, config, lm, region, core) from None
    skin_l, skin_r = skins
    stats["skin_px_working"] = {"left": int(skin_l.mask.sum()), "right": int(skin_r.mask.sum())}
    lap("segmentation")

    gray_l = cv2.cvtColor(wp.left.rgb, cv2.COLOR_RGB2GRAY)
    gray_r = cv2.cvtColor(wp.right.rgb, cv2.COLOR_RGB2GRAY)
    method = config.matching.method
    if method == "sift":
        c_l, c_r, il, ir, score = _sift_pairs(gray_l, gray_r, skin_l.mask, skin_r.mask, config)
        ncc = np.zeros(len(il))  # SIFT pairs carry no patch correlation
        right_px = c_r[ir]
        lap("features_and_matching")
    else:
        c_l = detect_corners(gray_l, skin_l.mask, config.corners).uv_px
        c_r = detect_corners(gray_r, skin_r.mask, config.corners).uv_px
        lap("corners")
        # the face's displacement between the views, from the clicks (robust to clutter that
        # widens a skin box)
        shift = np.median(wp.landmarks_right_px - wp.landmarks_left_px, axis=0)
        if rectified:
            shift[1] = 0.0
        stats["expected_shift_px"] = shift.tolist()
        m = match_corners(gray_l, gray_r, c_l, c_r, shift, rectified, config.matching)
        lap("matching")
        if not rectified:
            # guided second pass: candidates gated by the epipolar lines of a first F
            first = verify_matches(c_l[m.idx_left], m.uv_right_refined_px, False, config.matching)
            stats["first_pass"] = {"putative": len(m.idx_left), **first.counts}
            lap("verification")
            m = match_corners(gray_l, gray_r, c_l, c_r, shift, rectified, config.matching, F_px=first.F)
            lap("matching")
        il, ir, score, ncc = m.idx_left, m.idx_right, m.score, m.ncc
        right_px = m.uv_right_refined_px
        stats["svd_blocks"] = {"n": m.n_blocks, "largest": list(m.largest_block)}
    stats["corners"] = {"left": len(c_l), "right": len(c_r)}
    stats["putative_matches"] = int(len(il))

    uv_l, uv_r = c_l[il], right_px
    ver = verify_matches(uv_l, uv_r, rectified, config.matching)
    stats["verification"] = ver.counts
    lap("verification")

    keep = ver.inlier
    if config.matching.affine_refine and method != "sift":
        # affine-warped refinement of the verified matches, then the same verification again
        k_idx = np.flatnonzero(keep)
        M = local_affines(uv_l[k_idx], uv_r[k_idx], config.matching.affine_neighbours)
        ref, ncc_ref = refine_affine(gray_l, gray_r, uv_l[k_idx], uv_r[k_idx], M, rectified,
                                     window_px=config.matching.affine_window_px)
        # a second start where the neighbours put the match: a corner matched a few pixels
        # off passes the checks but converges to the wrong peak from its own position
        pred, M2, _ = predict_right(uv_l[k_idx], uv_l[k_idx], ref, config.matching.affine_neighbours,
                                    leave_one_out=True)
        if rectified:
            pred[:, 1] = uv_l[k_idx, 1]
        ref2, ncc2 = refine_affine(gray_l, gray_r, uv_l[k_idx], pred, M2, rectified,
                                   window_px=config.matching.affine_window_px)
        better = (ncc2 > ncc_ref + 1e-6) & (np.linalg.norm(ref2 - ref, axis=1) > 0.5)
        ref[better], ncc_ref[better] = ref2[better], ncc2[better]
        stats["affine_refinement"] = {"moved_median_px": float(np.median(np.linalg.norm(ref - uv_r[k_idx], axis=1))),
                                      "second_start_kept": int(better.sum())}
        uv_r = uv_r.copy()
        uv_r[k_idx] = ref
        ncc = np.asarray(ncc, float).copy()
        ncc[k_idx] = ncc_ref
        ver2 = verify_matches(uv_l[k_idx], uv_r[k_idx], rectified, config.matching)
        keep = np.zeros_like(keep)
        keep[k_idx[ver2.inlier]] = True
        err = ver.error_px.copy()  # matches dropped by the first verification keep their error
        err[k_idx] = ver2.error_px
        ver = Verification(keep, err, ver2.F, ver2.check, {**ver.counts, "after_affine_refinement": int(keep.sum())})
        stats["verification"] = ver.counts
        lap("affine_refinement")
    if config.matching.densify and config.matching.affine_refine and method != "sift":
        _, _, uv_l, uv_r, ncc, score, ver = _densify(
            gray_l, gray_r, c_l, il, keep, uv_l, uv_r, ncc, score, ver, rectified, config.matching, stats)
        keep = ver.inlier
        lap("densify")
    uv_lk, uv_rk = uv_l[keep], uv_r[keep]
    depth_comparison: dict = {}
    baseline = capture.calib.baseline_mm
    if rectified:
        geometry = TwoViewGeometry(wp.left.K, wp.right.K, wp.R_right_from_left, wp.t_right_from_left_mm,
                                   "parallel", True)
        X = depth_parallel(geometry, uv_lk, uv_rk)
        reproj = ver.error_px[keep] / 2  # the mean row used for Y is off by half the row residual in each view
    else:
        R, t, n_front = pose_from_F(ver.F, wp.left.K, wp.right.K, uv_lk, uv_rk)
        stats["cheirality_in_front"] = n_front
        R, t, rms = refine_pose(R, t, wp.left.K, wp.right.K, uv_lk, uv_rk)
        stats["pose_refinement_rms_sampson_px"] = rms
        if n_front < 0.5 * len(uv_lk):
            raise StageError("stereo", f"no decomposition of E puts more than {n_front} of {len(uv_lk)} points in "
                             "front of both cameras; F is unreliable, check the matches (matches.json)")
        metric = baseline is not None  # the user measured how far the camera moved
        unit = TwoViewGeometry(wp.left.K, wp.right.K, R, t, "general", False)
        # triangulate at unit baseline, then scale: the DLT's algebraic error is not scale-invariant
        k = baseline if metric else 1.0
        X = triangulate_linear(unit.P_left, unit.P_right, uv_lk, uv_rk) * k
        X_paper = depth_paper(unit, uv_lk, uv_rk) * k
        geometry = TwoViewGeometry(wp.left.K, wp.right.K, R, t * k, "general", metric)
        dz = np.abs(X_paper[:, 2] - X[:, 2])
        unit = "mm" if metric else "unit_baseline"
        depth_comparison = {
            "method_points": "linear triangulation (DLT)",
            "compared_with": "paper eqs 6-7 (closed form from the right image's x coordinate)",
            f"median_abs_dZ_{unit}": float(np.median(dz)),
            f"max_abs_dZ_{unit}": float(np.max(dz)),
            "median_rel_dZ": float(np.median(dz / np.abs(X[:, 2]))),
        }
        e_l = np.linalg.norm(project(geometry.P_left, X) - uv_lk, axis=1)
        e_r = np.linalg.norm(project(geometry.P_right, X) - uv_rk, axis=1)
        reproj = np.maximum(e_l, e_r)
    z_r = X @ geometry.R_right_from_left[2] + geometry.t_right_from_left[2]
    good = np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (z_r > 0) & (reproj <= config.max_reprojection_px)
    stats["points_3d"] = int(good.sum())
    lap("depth")
    if good.sum() < config.min_points:
        raise StageError("stereo", f"{int(good.sum())} points in front of both cameras with reprojection error <= "
                         f"{config.max_reprojection_px} px (of {len(X)} verified matches), need >= {config.min_points}")
    idx = np.flatnonzero(keep)[good]
    uvl_raw = wp.left.to_raw(uv_l[idx])
    uvr_raw = wp.right.to_raw(uv_r[idx])
    col = L[np.clip(np.round(uvl_raw[:, 1]).astype(int), 0, L.shape[0] - 1),
            np.clip(np.round(uvl_raw[:, 0]).astype(int), 0, L.shape[1] - 1)]
    raw_skins = [sk if view.identity else RawSkin(sk, view, config.segmentation.box_threshold)
                 for view, sk in ((wp.left, skin_l), (wp.right, skin_r))]
    lap("outputs_to_raw")
    return SparseResult(
        points_cam=X[good] @ wp.left_from_working.T, metric=geometry.metric, colors_rgb=col,
        uv_left_px=uvl_raw, uv_right_px=uvr_raw,
        match_ncc=np.asarray(ncc, float)[idx],
        match_score=np.asarray(score, float)[idx], epipolar_error_px=ver.error_px[idx],
        reprojection_error_px=reproj[good], geometry=geometry, F=ver.F, check=ver.check,
        skin_left=raw_skins[0], skin_right=raw_skins[1], depth_comparison=depth_comparison, stats=stats,
        timings_s=timings, working=wp, uv_left_working_px=uv_l[idx], uv_right_working_px=uv_r[idx],
    )


class RawSkin:
    """The face mask of a working image seen in the raw image, resampled on first use.

    Has the attributes of :class:`workbench.stereo.segmentation.SkinResult` (``mask`` and ``box_px``
    in raw pixels); ``working`` is the SkinResult of the working image. Lazy because at 12 MP
    the resampling costs more than the whole front end, and only the texture bake and the
    evaluation need it.
    """

    def __init__(self, working: SkinResult, view, box_threshold: float):
        self.working, self._view, self._box_threshold = working, view, box_threshold
        self.model, self.seed_model = working.model, working.seed_model

    @functools.cached_property
    def mask(self) -> np.ndarray:
        m = self._view.mask_to_raw(self.working.mask)
        m.setflags(write=False)
        return m

    @functools.cached_property
    def box_px(self) -> tuple[int, int, int, int]:
        from workbench.stereo.segmentation import skin_box

        return skin_box(self.mask, self._box_threshold) if self.mask.any() else (0, 0, 0, 0)

    @property
    def skin_fraction(self) -> float:
        return self.working.skin_fraction

    def to_json(self) -> dict:
        return {**self.working.to_json(), "box_px_u0_v0_u1_v1": list(self.box_px),
                "working_box_px_u0_v0_u1_v1": list(self.working.box_px)}


def triangulate_raw(sparse: SparseResult, uv_left_px: np.ndarray, uv_right_px: np.ndarray) -> np.ndarray:
    """3-D points (left-camera frame, the unit of ``sparse``) of raw (distorted) pixel pairs,
    through the same working geometry and depth code as the corners of ``sparse``."""
    wp = sparse.working
    X = triangulate(sparse.geometry, wp.left.from_raw(uv_left_px), wp.right.from_raw(uv_right_px))
    return X @ wp.left_from_working.T
