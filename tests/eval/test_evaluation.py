"""Tests of workbench.eval.evaluation."""
from pathlib import Path

import numpy as np
import pytest

from workbench.eval import evaluation

DEV = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "stereo_dev"
needs_dev = pytest.mark.skipif(not DEV.is_dir(), reason=f"dev data not found at {DEV} (repo_root.parent/'shared')")
K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])


def _plane_gt(Z=500.0, B=100.0):
    h, w = 48, 64
    tet = np.array([[0, 0, 600.0], [10, 0, 600], [0, 10, 600], [0, 0, 610]])
    return evaluation.GroundTruth(K, K, np.eye(3), np.array([-B, 0, 0]), B, np.full((h, w), Z), np.full((h, w), Z),
                                  np.ones((h, w), bool), np.ones((h, w), bool), tet,
                                  np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]), "parallel")


def test_true_right_px_plane():
    # Z = 500 mm, B = 100 mm, f = 1000 px: disparity 200 px, same row
    uv_r, valid = evaluation.true_right_px(_plane_gt(), np.array([[30.0, 20.0], [40.5, 10.25]]))
    assert valid.all() and np.allclose(uv_r, [[-170.0, 20.0], [-159.5, 10.25]])


def test_match_errors_and_iou():
    gt = _plane_gt()
    err = evaluation.match_errors_px(gt, np.array([[30.0, 20.0]]), np.array([[-169.0, 20.0]]))
    assert np.allclose(err, [1.0])
    a = np.zeros((4, 4), bool); a[:2] = True
    b = np.zeros((4, 4), bool); b[1:3] = True
    assert evaluation.mask_iou(a, b) == pytest.approx(4 / 12)
    with pytest.raises(ValueError, match="mask must have the shape"):
        evaluation.mask_iou(a, np.zeros((3, 3), bool))


def test_surface_distance():
    d = evaluation.surface_distance_mm(_plane_gt(), np.array([[2.0, 2.0, 590.0]]))
    assert d[0] == pytest.approx(10.0, abs=1e-4)


@needs_dev
def test_dev_ground_truth_consistent():
    gt = evaluation.read_ground_truth(DEV / "subject_02")
    import json
    lm = json.loads((DEV / "subject_02" / "gt" / "landmarks.json").read_text())["five_points"]
    uv_l = np.array([p["uv_left"] for p in lm.values()])
    uv_r = np.array([p["uv_right"] for p in lm.values()])
    pred, valid = evaluation.true_right_px(gt, uv_l)
    assert np.median(np.linalg.norm(pred[valid] - uv_r[valid], axis=1)) < 0.3
