"""The stereo front end measured on a dev dataset (``workbench measure-stereo``).

:func:`measure_captures`: for each capture and each matcher (svd, relaxation, and the reference
baseline sift = OpenCV SIFT + Lowe ratio test, all followed by the same verification and depth
code): verified matches; fraction within 1.5 px of the true correspondence; median distance of
the sparse points to gt/mesh.ply (general rigs: the unit-baseline cloud scaled by the TRUE
baseline first; "best-scale" additionally fits one scale factor, which is what the alignment
stage will do); skin IoU against gt/mask_*.png; seconds per stage. :func:`measure_scaling`: how
both matchers' time grows from 250 to 2000 corners. Times are meant for one thread (the command
sets the BLAS thread variables to 1 before numpy loads).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.conversions import bilinear_with_spread
from workbench.eval import evaluation
from workbench.stereo import corners, matching, segmentation
from workbench.stereo import two_view as stereo
from workbench.types import StageError



def _best_scale_distance(gt, result) -> float:
    """Median surface distance after scaling the cloud by the one factor that best fits depth."""
    Z, _ = bilinear_with_spread(gt.depth_left_mm, result.uv_left_px)
    s = np.median(Z / result.points_cam[:, 2])
    return float(np.median(evaluation.surface_distance_mm(gt, result.points_cam * s)))


def measure_captures(data: Path) -> list[dict]:
    import cv2

    cv2.setNumThreads(1)
    rows = []
    for subject in sorted(p for p in data.iterdir() if (p / "capture").is_dir()):
        cap = io.read_capture(subject)
        gt = evaluation.read_ground_truth(subject)
        for method in matching.METHODS:
            cfg = stereo.StereoConfig(matching=dataclasses.replace(matching.MatchingConfig(), method=method))
            t = time.perf_counter()
            try:
                res = stereo.reconstruct_sparse(cap, cfg)
            except StageError as exc:
                rows.append({"subject": subject.name, "rig": cap.calib.rig, "matcher": method, "error": str(exc)})
                continue
            total = time.perf_counter() - t
            m = evaluation.stereo_metrics(gt, res)
            m["best_scale_surface_mm"] = (m["median_surface_mm"] if res.metric else _best_scale_distance(gt, res))
            rows.append({"subject": subject.name, "rig": cap.calib.rig, "matcher": method, **m,
                         "timings_s": res.timings_s, "total_s": total})
    return rows


def _corner_set(subject: Path, n: int):
    import cv2

    cap = io.read_capture(subject)
    cfg = corners.CornersConfig(max_corners=n, quality_level=1e-7, min_distance_px=2.0)
    out = []
    for img in (cap.left_rgb, cap.right_rgb):
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        out += [g, corners.detect_corners(g, segmentation.segment_skin(img).mask, cfg).uv_px]
    return cap, out


def measure_scaling(subject: Path, sizes=(250, 500, 1000, 2000), repeats: int = 5) -> list[dict]:
    rows = []
    for n in sizes:
        cap, (gl, cl, gr, cr) = _corner_set(subject, n)
        shift = np.array([np.median(cr[:, 0]) - np.median(cl[:, 0]), 0.0])
        for method in matching.CORNER_MATCHERS:
            cfg = dataclasses.replace(matching.MatchingConfig(), method=method)
            ts = []
            for _ in range(repeats):
                t = time.perf_counter()
                m = matching.match_corners(gl, gr, cl, cr, shift, cap.calib.rig == "parallel", cfg)
                ts.append(time.perf_counter() - t)
            rows.append({"n_left": len(cl), "n_right": len(cr), "matcher": method, "ms": 1e3 * min(ts),
                         "matches": len(m.idx_left), "largest_block": m.largest_block, "n_blocks": m.n_blocks})
    return rows
