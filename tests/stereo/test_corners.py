"""Tests of workbench.stereo.corners."""
import numpy as np
import pytest

from workbench.stereo import corners
from workbench.types import StageError


def test_square_corners_subpixel():
    img = np.zeros((60, 60), np.uint8)
    img[15:45, 20:40] = 200
    c = corners.detect_corners(img, np.ones((60, 60), bool), corners.CornersConfig(min_corners=4, border_px=0))
    assert len(c.uv_px) == 4 and c.response.shape == (4,)
    # the corner of a step sits between the last dark and first bright pixel
    assert np.allclose(np.sort(c.uv_px[:, 0]), [19.5, 19.5, 39.5, 39.5], atol=0.6)


def test_mask_restricts():
    img = np.zeros((60, 60), np.uint8)
    img[15:45, 20:40] = 200
    mask = np.zeros((60, 60), bool)
    mask[:, :30] = True
    c = corners.detect_corners(img, mask, corners.CornersConfig(min_corners=2, border_px=0))
    assert np.all(c.uv_px[:, 0] < 30)


def test_rejections():
    img = np.zeros((20, 20), np.uint8)
    with pytest.raises(ValueError, match="mask must be"):
        corners.detect_corners(img, np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="gray must be"):
        corners.detect_corners(np.zeros((20, 20, 3), np.uint8), np.ones((20, 20), bool))
    with pytest.raises(StageError, match="Harris corners"):
        corners.detect_corners(img, np.ones((20, 20), bool))
