"""The front end measured on hard captures and across resolutions (``workbench measure-robustness``).

:func:`run_one`: a capture reconstructed and measured against its subject's ground truth
(verified points, fill points, corners, scan-to-mesh error after rigid alignment and as-is,
the fraction of matches within 1.5 px of the true correspondence, the scale error of general
rigs, the core time). :func:`resample_capture`: the capture as a camera with more or fewer
pixels would have taken it (images INTER_AREA down / INTER_CUBIC up, K and clicks with the
pixel-centre convention).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.types import StageError


def resample_capture(capture, factor: float):
    """The capture as a camera with ``factor`` times the pixels would have taken it."""
    import cv2

    from workbench.conversions import scale_K

    w, h = capture.calib.image_size_px
    size = (int(round(w * factor)), int(round(h * factor)))
    s = size[0] / w
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC
    L = cv2.resize(capture.left_rgb, size, interpolation=interp)
    R = cv2.resize(capture.right_rgb, size, interpolation=interp)
    c = capture.calib
    calib = dataclasses.replace(c, image_size_px=size, K_left=scale_K(c.K_left, s), K_right=scale_K(c.K_right, s))
    to = lambda uv: s * (uv + 0.5) - 0.5  # noqa: E731
    return io.Capture(capture.path, L, R, calib, to(capture.landmarks_left_px), to(capture.landmarks_right_px))


def run_one(subject: Path, capture, gt, config, pixel_metrics: bool = True) -> dict:
    from workbench.eval.evaluation import stereo_metrics
    from workbench.pipeline import reconstruct
    from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh

    t0 = time.perf_counter()
    try:
        rec = reconstruct(capture, config)
    except StageError as exc:
        return {"error": str(exc)}
    core = time.perf_counter() - t0
    five = read_gt_five_points(subject)
    gt_lm = np.array([five[k] for k in io.KEY_POINT_NAMES])
    pred_lm = rec.vertices_cam_mm[[rec.template.key_points[k] for k in io.KEY_POINT_NAMES]]
    e = scan_to_mesh(gt.mesh_vertices_mm, five["nose_tip"], rec.vertices_cam_mm, rec.template.faces,
                     landmark_pairs=(gt_lm, pred_lm))
    out = {"points": int(len(rec.points_cam_mm)), "fill": int(len(rec.fill_cam_mm)), "corners": rec.sparse.stats["corners"],
           "core_s": core, "rigid": e["rigid"], "as_is": e["as_is"], "metric": bool(rec.sparse.metric),
           "scale_source": rec.scale_source}
    if pixel_metrics:  # the ground truth's pixels are those of the native capture
        out["frac_within_1p5px"] = stereo_metrics(gt, rec.sparse)["frac_within_px"]
    if not rec.sparse.metric:
        out["scale_error"] = rec.mm_per_stereo_unit / gt.baseline_mm - 1.0
    return out
