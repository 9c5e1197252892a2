"""Tests of workbench.stereo.matching, .epipolar and .affine."""
import numpy as np
import pytest

from workbench.stereo import affine, epipolar, matching
from workbench.types import StageError


def test_svd_3x3_known_answer():
    # Greedy row maxima would pair 0-0 (0.9) and leave 1 with a poor 0.3; the SVD pairing
    # maximises the total (0.8 + 0.8 > 0.9 + 0.3), the exclusion principle of Scott &
    # Longuet-Higgins. By hand: the 2x2 block is symmetric with eigenvalues 0.6 +- sqrt(0.73)
    # = 1.454, -0.254 and eigenvectors (0.822, 0.569), (-0.569, 0.822), so its polar factor
    # P = v1 v1^T - v2 v2^T = [[0.352, 0.936], [0.936, -0.352]]; corner 2 stands alone (P = 1).
    G = np.array([[0.9, 0.8, 0.0],
                  [0.8, 0.3, 0.0],
                  [0.0, 0.0, 0.7]])
    rows, cols, p = matching._svd_block(G)
    assert dict(zip(rows.tolist(), cols.tolist())) == {0: 1, 1: 0, 2: 2}
    assert np.allclose(sorted(p), [0.936, 0.936, 1.0], atol=1e-3)


def test_svd_identity_like():
    G = np.diag([0.9, 0.8, 0.7]) + 0.1
    rows, cols, _ = matching._svd_block(G)
    assert rows.tolist() == [0, 1, 2] and cols.tolist() == [0, 1, 2]


@pytest.mark.parametrize("method", ["svd", "relaxation"])
def test_match_shifted_texture(method):
    rng = np.random.default_rng(1)
    img = (rng.random((120, 200)) * 255).astype(np.uint8)
    right = np.roll(img, -30, axis=1)
    uv = np.stack([rng.uniform(50, 180, 40), rng.uniform(15, 105, 40)], axis=1).round()
    uv_r = uv - [30, 0]
    perm = rng.permutation(40)
    m = matching.match_corners(img, right, uv, uv_r[perm], np.array([-30.0, 0]), True,
                               matching.MatchingConfig(method=method))
    assert len(m.idx_left) >= 35
    assert np.all(perm[m.idx_right] == m.idx_left)
    assert np.allclose(m.uv_right_refined_px, uv[m.idx_left] - [30, 0], atol=0.05)


def test_config_rejections():
    with pytest.raises(ValueError, match="method must be one of"):
        matching.MatchingConfig(method="svdd")
    with pytest.raises(ValueError, match="ncc_window_px"):
        matching.MatchingConfig(ncc_window_px=10)
    with pytest.raises(ValueError, match="expected_shift_px"):
        matching.match_corners(np.zeros((9, 9), np.uint8), np.zeros((9, 9), np.uint8), np.zeros((2, 2)),
                               np.zeros((2, 2)), np.zeros(3), True)


def _two_views(n=300, seed=0, planar=False, noise_px=0.0):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-70, 70, n), rng.uniform(-90, 90, n)
    z = 650 - (0 if planar else 1) * 60 * np.exp(-(x ** 2 + y ** 2) / (2 * 60 ** 2))  # face-sized bump
    X = np.c_[x, y, z]
    K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])
    R = Rotation.from_euler("y", -15, degrees=True).as_matrix()
    t = np.array([-170.0, 3.0, 25.0])
    xl = X @ K.T
    xr = (X @ R.T + t) @ K.T
    uv_l = xl[:, :2] / xl[:, 2:] + rng.normal(0, noise_px, (n, 2))
    uv_r = xr[:, :2] / xr[:, 2:] + rng.normal(0, noise_px, (n, 2))
    return uv_l, uv_r, K, R, t


def test_fundamental_ransac_with_outliers():
    uv_l, uv_r, K, R, t = _two_views(noise_px=0.2)
    uv_r[:30] += np.random.default_rng(3).uniform(-40, 40, (30, 2))
    v = epipolar.verify_matches(uv_l, uv_r, False)
    assert v.check == "fundamental-ransac" and v.F.shape == (3, 3)
    assert v.inlier[30:].mean() > 0.95 and v.inlier[:30].mean() < 0.2


def test_rectified_rows():
    uv_l = np.array([[100.0 + 10 * i, 50.0 + 7 * (i % 5)] for i in range(12)])
    uv_r = uv_l - [30.0, 0.0]
    uv_r[3, 1] += 5
    v = epipolar.verify_matches(uv_l, uv_r, True)
    assert v.F is None and not v.inlier[3] and v.inlier.sum() == 11


def test_too_few_matches():
    with pytest.raises(StageError, match="need >= 8"):
        epipolar.verify_matches(np.zeros((5, 2)), np.zeros((5, 2)), True)
    uv_l = np.array([[100.0 + 10 * i, 50.0] for i in range(12)])
    uv_r = uv_l + [0.0, 9.0]  # every match breaks the row rule
    with pytest.raises(StageError, match="0 verified matches"):
        epipolar.verify_matches(uv_l, uv_r, True)


def test_planar_scene_is_degenerate():
    uv_l, uv_r, *_ = _two_views(planar=True, noise_px=0.1)
    with pytest.raises(StageError, match="degenerate"):
        epipolar.verify_matches(uv_l, uv_r, False)


def test_pure_rotation_is_degenerate():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-70, 70, 200), rng.uniform(-90, 90, 200), rng.uniform(600, 700, 200)]
    K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])
    R = Rotation.from_euler("y", -10, degrees=True).as_matrix()
    xl, xr = X @ K.T, (X @ R.T) @ K.T
    with pytest.raises(StageError, match="degenerate"):
        epipolar.verify_matches(xl[:, :2] / xl[:, 2:], xr[:, :2] / xr[:, 2:], False)


# ------------------------------------------------------------------ affine refinement


def _texture(h=240, w=320, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _affine_pair(A, b):
    """Left texture and the right view of it under uv_r = A uv_l + b (exact, by warpAffine)."""
    import cv2

    left = _texture()
    right = cv2.warpAffine(left, np.c_[A, b], (left.shape[1], left.shape[0]), flags=cv2.INTER_CUBIC)
    return left, right


def test_local_affines_and_prediction_recover_an_affine_map():
    A, b = np.array([[0.85, 0.12], [-0.05, 1.02]]), np.array([-31.0, 4.0])
    rng = np.random.default_rng(1)
    uv_l = rng.uniform(0, 300, (60, 2))
    uv_r = uv_l @ A.T + b
    M = affine.local_affines(uv_l, uv_r, 12)
    np.testing.assert_allclose(M, np.broadcast_to(A, M.shape), atol=1e-9)
    q = rng.uniform(50, 250, (5, 2))
    pred, M2, gap = affine.predict_right(q, uv_l, uv_r, 12)
    np.testing.assert_allclose(pred, q @ A.T + b, atol=1e-6)
    assert np.all(gap > 0)
    # collinear neighbours leave the local affine undetermined: identity, not garbage
    line = np.c_[np.arange(20.0), np.zeros(20)]
    np.testing.assert_allclose(affine.local_affines(line, line + 5, 6), np.broadcast_to(np.eye(2), (20, 2, 2)))


def test_refine_affine_removes_the_foreshortening_bias_of_square_patches():
    # a 15 % horizontal squeeze plus shear, as between general views 10-20 degrees apart
    A, b = np.array([[0.85, 0.10], [0.0, 1.0]]), np.array([-20.0, 3.0])
    left, right = _affine_pair(A, b)
    rng = np.random.default_rng(2)
    uv_l = rng.uniform(60, 180, (40, 2))
    truth = uv_l @ A.T + b
    start = truth + rng.uniform(-1.2, 1.2, truth.shape)  # off by up to 1.2 px
    warped, c_w = affine.refine_affine(left, right, uv_l, start, np.broadcast_to(A, (40, 2, 2)), False)
    square, c_s = affine.refine_affine(left, right, uv_l, start, np.broadcast_to(np.eye(2), (40, 2, 2)), False)
    e_w = np.linalg.norm(warped - truth, axis=1)
    e_s = np.linalg.norm(square - truth, axis=1)
    assert np.median(e_w) < 0.05 and e_w.max() < 0.2, (np.median(e_w), e_w.max())
    assert np.median(e_s) > 2 * np.median(e_w)  # square patches are biased
    assert np.all(c_w > 0.99) and np.mean(c_w) > np.mean(c_s)


def test_refine_affine_on_rectified_pairs_moves_along_rows_only():
    A, b = np.array([[0.9, 0.0], [0.0, 1.0]]), np.array([-25.0, 0.0])
    left, right = _affine_pair(A, b)
    uv_l = np.array([[100.0, 80.0], [150.0, 120.0], [200.0, 90.0]])
    truth = uv_l @ A.T + b
    start = truth + [[0.9, 0.0], [-0.7, 0.0], [0.4, 0.0]]
    out, _ = affine.refine_affine(left, right, uv_l, start, np.broadcast_to(A, (3, 2, 2)), True)
    np.testing.assert_array_equal(out[:, 1], start[:, 1])
    assert np.abs(out[:, 0] - truth[:, 0]).max() < 0.1


def test_warped_ncc_peaks_at_the_true_position_and_checks_shapes():
    A, b = np.array([[0.85, 0.10], [0.0, 1.0]]), np.array([-20.0, 3.0])
    left, right = _affine_pair(A, b)
    uv_l = np.array([[100.0, 90.0], [150.0, 130.0]])
    truth = uv_l @ A.T + b
    steps = np.arange(-3, 4, dtype=float)
    cand = truth[None] + steps[:, None, None] * np.array([1.0, 0.0])
    c = affine.warped_ncc(left, right, uv_l, cand, np.broadcast_to(A, (2, 2, 2)))
    assert c.shape == (7, 2)
    assert np.all(np.argmax(c, axis=0) == 3) and np.all(c[3] > 0.99)
    np.testing.assert_allclose(affine.warped_ncc(left, right, uv_l, truth, np.broadcast_to(A, (2, 2, 2))), c[3])
    with pytest.raises(ValueError, match="uv_right_px must be"):
        affine.warped_ncc(left, right, uv_l, np.zeros((3, 2)), np.broadcast_to(A, (2, 2, 2)))
