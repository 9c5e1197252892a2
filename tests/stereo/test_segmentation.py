"""Tests of workbench.stereo.segmentation."""
from pathlib import Path

import numpy as np
import pytest

from workbench.stereo import segmentation
from workbench.types import StageError

SHARED = Path(__file__).resolve().parents[3] / "shared"
DEV = SHARED / "data" / "stereo_dev"
needs_dev = pytest.mark.skipif(not DEV.is_dir(), reason=f"dev data not found at {DEV} (repo_root.parent/'shared')")


def _face_image():
    rng = np.random.default_rng(0)
    img = np.empty((120, 160, 3), np.uint8)
    img[:] = (70, 95, 150)  # blue-grey wall
    img[30:100, 50:110] = (200, 150, 120)  # skin
    img[50:56, 60:70] = (150, 150, 150)  # an "eye" (grey, not skin, not dark): a hole to fill
    return np.clip(img + rng.normal(0, 1, img.shape), 0, 255).astype(np.uint8)


def test_smoke_shapes_and_box():
    res = segmentation.segment_skin(_face_image())
    assert res.mask.shape == (120, 160) and res.mask.dtype == bool
    assert res.box_px == (50, 30, 109, 99)
    assert res.mask[52, 65]  # the hole is filled
    assert res.model.mean_rg.shape == (2,) and res.model.cov_rg.shape == (2, 2)


def test_adaptation_moves_model_towards_capture():
    res = segmentation.segment_skin(_face_image())
    r = 200 / 470
    assert abs(res.model.mean_rg[0] - r) < abs(res.seed_model.mean_rg[0] - r)


def test_rejects_malformed_input():
    with pytest.raises(ValueError, match="rgb must be"):
        segmentation.segment_skin(np.zeros((10, 10), np.uint8))


def test_not_enough_skin():
    img = np.full((100, 100, 3), (60, 90, 160), np.uint8)
    with pytest.raises(StageError, match="skin blob"):
        segmentation.segment_skin(img)


def test_bad_model():
    with pytest.raises(ValueError, match="positive definite"):
        segmentation.SkinModel(np.zeros(2), np.array([[1.0, 2.0], [2.0, 1.0]]))


@needs_dev
def test_dev_iou():
    from workbench import io
    from workbench.eval import evaluation

    ious = []
    for s in ("subject_01", "subject_02"):
        cap = io.read_capture(DEV / s)
        gt = evaluation.read_ground_truth(DEV / s)
        ious.append(evaluation.mask_iou(segmentation.segment_skin(cap.left_rgb).mask, gt.mask_left))
    assert min(ious) > 0.88


def test_masked_statistics_match_numpy():
    # the masked OpenCV passes of the adaptation step against np.cov / np.median of the selection
    rgb = _face_image()
    r, g, brightness = segmentation._chromaticity(rgb)
    f = rgb.astype(np.float64)
    s = np.maximum(f.sum(axis=2), 1)
    assert np.allclose(r, f[..., 0] / s, atol=1e-6) and np.allclose(g, f[..., 1] / s, atol=1e-6)
    mask = np.zeros(r.shape, bool)
    mask[20:90, 40:120] = True
    mean, cov, n = segmentation._masked_gaussian(r, g, mask.view(np.uint8))
    sel = np.c_[r[mask], g[mask]].astype(np.float64)
    assert n == mask.sum()
    assert np.allclose(mean, sel.mean(axis=0), rtol=1e-12)
    assert np.allclose(cov, np.cov(sel.T) + 1e-8 * np.eye(2), rtol=1e-9)
    assert segmentation._masked_median(brightness, mask) == np.median(brightness[mask])
    assert segmentation._masked_median(brightness, mask & (np.arange(160) % 2 == 0)) == \
        np.median(brightness[mask & (np.arange(160) % 2 == 0)])


def test_fill_holes_keeps_border_background():
    blob = np.zeros((9, 9), bool)
    blob[1:8, 1:8] = True
    blob[3:5, 3:5] = False       # enclosed: a hole
    blob[4:8, 6] = False          # open to the bottom border through row 8: not a hole
    blob[7, 6] = False
    hole = segmentation._fill_holes(blob)
    assert hole[3:5, 3:5].all() and hole.sum() == 4
