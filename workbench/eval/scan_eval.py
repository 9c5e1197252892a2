"""Scan-to-mesh error as the NoW benchmark defines it (evaluation only; never used to fit).

Distances from each ground-truth scan vertex within ``radius_mm`` of the true nose tip to the
predicted surface, in mm: (a) as-is in the camera frame, (b) after rigid alignment (ICP), and
(c) after similarity alignment (for rigs whose scale is not metric).
"""
from __future__ import annotations

import numpy as np

from workbench.geometry import umeyama

from workbench import _checks
from workbench.surface.closest import MeshScene, point_to_surface_mm

NOW_RADIUS_MM = 95.0


def align_scan_to_mesh(scan: np.ndarray, vertices: np.ndarray, faces: np.ndarray, with_scale: bool,
                       iterations: int = 40, trim: float = 0.9, init_pairs=None) -> np.ndarray:
    """ICP of the scan points onto the predicted surface (trimmed point-to-point); returns moved scan.

    The scan moves, the prediction stays, as in NoW (which aligns the scan side rigidly). With
    ``with_scale`` the similarity (Umeyama) version is used. ``trim`` keeps the best fraction of
    pairs each round so the mesh border does not drag the fit. ``init_pairs`` = (scan landmarks
    (k, 3), predicted landmarks (k, 3)) starts ICP from their alignment, as NoW does; with
    ``with_scale`` the scale is then taken from the landmarks and ICP stays rigid, because a free
    scale in ICP shrinks the scan into a prediction that covers more of the head than the scan.
    """
    scene = MeshScene(vertices, faces)
    x = np.asarray(scan, float).copy()
    if init_pairs is not None:
        s0, R0, t0 = umeyama(np.asarray(init_pairs[0], float), np.asarray(init_pairs[1], float), with_scale)
        x = s0 * x @ R0.T + t0
        with_scale = False
    prev = np.inf
    for _ in range(iterations):
        y = scene.closest(x).points
        d = np.linalg.norm(x - y, axis=1)
        keep = d <= np.quantile(d, trim)
        s, R, t = umeyama(x[keep], y[keep], with_scale)
        x = s * x @ R.T + t
        err = float(np.mean(d[keep]))
        if abs(prev - err) < 1e-5:
            break
        prev = err
    return x


def _stats(d: np.ndarray) -> dict:
    return {"median": float(np.median(d)), "mean": float(np.mean(d)), "p90": float(np.percentile(d, 90)),
            "n": int(len(d))}


def scan_to_mesh(gt_vertices_mm: np.ndarray, gt_nose_tip_mm: np.ndarray, pred_vertices_mm: np.ndarray,
                 pred_faces: np.ndarray, radius_mm: float = NOW_RADIUS_MM, landmark_pairs=None) -> dict:
    """NoW-style errors {as_is, rigid, similarity}: each {median, mean, p90, n} in mm.

    gt_vertices_mm : (n, 3) ground-truth scan, left-camera frame, mm
    gt_nose_tip_mm : (3,) the true nose tip in the same frame
    pred_vertices_mm, pred_faces : the predicted mesh in the same frame
    landmark_pairs : optional (gt landmarks (k, 3), predicted landmarks (k, 3)) to start ICP from
        their alignment (needed where the prediction is far from the truth, e.g. unknown scale)
    """
    G = _checks.as_array(gt_vertices_mm, "gt_vertices_mm", (-1, 3))
    tip = _checks.as_array(gt_nose_tip_mm, "gt_nose_tip_mm", (3,))
    V = _checks.as_array(pred_vertices_mm, "pred_vertices_mm", (-1, 3))
    scan = G[np.linalg.norm(G - tip, axis=1) <= radius_mm]
    if len(scan) == 0:
        raise ValueError(f"no ground-truth vertex lies within {radius_mm} mm of the nose tip {tip.tolist()}")
    out = {"as_is": _stats(point_to_surface_mm(scan, V, pred_faces))}
    for name, with_scale in (("rigid", False), ("similarity", True)):
        moved = align_scan_to_mesh(scan, V, pred_faces, with_scale, init_pairs=landmark_pairs)
        out[name] = _stats(point_to_surface_mm(moved, V, pred_faces))
    return out


def read_gt_five_points(subject_dir) -> dict:
    """``gt/landmarks.json`` five points: name -> (3,) mm, left-camera frame."""
    import json
    from pathlib import Path

    path = Path(subject_dir) / "gt" / "landmarks.json"
    if not path.is_file():
        raise ValueError(f"{path}: ground-truth landmarks are missing")
    d = json.loads(path.read_text())
    try:
        return {k: np.asarray(v["xyz_left"], float) for k, v in d["five_points"].items()}
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: 'five_points' with 'xyz_left' entries expected ({exc})") from exc
