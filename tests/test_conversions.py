"""Tests of workbench.conversions against independent references (scipy, numpy, OpenCV)."""
import doctest

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import conversions as cv


def test_doctests():
    assert doctest.testmod(cv).failed == 0


def test_rodrigues_matches_scipy_and_small_angles():
    rng = np.random.default_rng(3)
    for om in rng.normal(size=(50, 3)) * np.repeat([0.01, 1.0, 3.0, 1e-7, 0.3], 10)[:, None]:
        np.testing.assert_allclose(cv.rodrigues(om), Rotation.from_rotvec(om).as_matrix(), atol=1e-14)
    np.testing.assert_array_equal(cv.rodrigues(np.zeros(3)), np.eye(3))
    tiny = np.array([1e-13, -2e-13, 0.0])
    np.testing.assert_array_equal(cv.rodrigues(tiny), np.eye(3) + cv.skew(tiny))


def test_skew_is_the_cross_product_one_vector_or_rows():
    rng = np.random.default_rng(4)
    v, w = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", cv.skew(v), w), np.cross(v, w), atol=1e-15)
    np.testing.assert_array_equal(cv.skew(v[2]), cv.skew(v)[2])


def test_euler_yxz_against_scipy_both_ways():
    R = cv.matrix_from_euler_yxz_deg(25.0, -40.0, 70.0)
    np.testing.assert_allclose(R, Rotation.from_euler("YXZ", [25.0, -40.0, 70.0], degrees=True).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(cv.euler_yxz_deg(R), [25.0, -40.0, 70.0], atol=1e-12)


def test_scale_K_moves_pixel_centres_like_a_resize():
    import cv2

    K = np.array([[500.0, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
    img = np.zeros((480, 640), np.uint8)
    img[100, 200] = 255                         # one lit pixel; its centre after a 2x shrink
    small = cv2.resize(img.astype(np.float32), (320, 240), interpolation=cv2.INTER_AREA)
    y, x = np.unravel_index(np.argmax(small), small.shape)
    Ks = cv.scale_K(K, 0.5)
    X = np.linalg.inv(K) @ [200.0, 100.0, 1.0]  # the ray of that pixel lands on the same spot
    u, v, _ = Ks @ X
    assert abs(u - 99.75) < 1e-12 and abs(v - 49.75) < 1e-12 and (x, y) == (100, 50)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_two_bilinear_samplers_agree_inside_and_differ_as_documented(dtype):
    rng = np.random.default_rng(5)
    img = rng.random((30, 40)).astype(dtype) * 100
    uv = np.c_[rng.uniform(0, 38.9, 500), rng.uniform(0, 28.9, 500)]
    exact, spread = cv.bilinear_with_spread(img, uv)
    fast = cv.sample_bilinear(img[:, :, None].astype(np.float32), uv)[:, 0]
    # OpenCV's weights are quantised to 1/32 px: agree within a 1/64-px step of the steepest tap pair
    assert np.all(np.abs(fast - exact) <= spread / 64 * 2 + 1e-3)
    assert np.abs(fast - exact).max() > 1e-6      # ... and they are not the same numbers
    u0, v0 = np.floor(uv).astype(int).T
    assert np.all(spread == np.ptp(np.stack([img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]]), 0))
    # borders: positions outside clamp to the edge (exact) or replicate it (fast): the same value
    out = np.array([[-5.0, 3.0], [45.0, 3.0], [10.0, -2.0], [10.0, 31.0]])
    edge = np.array([img[3, 0], img[3, 39], img[0, 10], img[29, 10]])
    np.testing.assert_allclose(cv.sample_bilinear(img[:, :, None].astype(np.float32), out)[:, 0], edge, rtol=1e-6)
    # the exact one stops 0.001 px short of the last column / row so that four taps exist
    np.testing.assert_allclose(cv.bilinear_with_spread(img, out)[0], edge, atol=0.0011 * 100)
