"""Horn's absolute orientation recovers known similarities; the box scale touches the box."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.geometry import Similarity
from workbench.fit.alignment import box_scale, horn_similarity, project
from workbench.types import StageError


@pytest.mark.parametrize("seed", range(8))
def test_horn_recovers_random_similarity_exactly(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(0, 40, (5, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    s, t = rng.uniform(0.1, 10), rng.normal(0, 500, 3)
    T = horn_similarity(src, s * src @ R.T + t)
    np.testing.assert_allclose(T.R, R, atol=1e-9)
    assert T.scale == pytest.approx(s, rel=1e-10)
    np.testing.assert_allclose(T.t, t, atol=1e-7)


def test_horn_with_noise_is_bounded():
    rng = np.random.default_rng(0)
    src = rng.normal(0, 40, (200, 3))
    R = Rotation.from_euler("xyz", [180, 10, -5], degrees=True).as_matrix()
    dst = 1.5 * src @ R.T + [5, 0, 650] + rng.normal(0, 0.5, (200, 3))
    T = horn_similarity(src, dst)
    angle = np.degrees(np.arccos(np.clip((np.trace(T.R.T @ R) - 1) / 2, -1, 1)))
    assert angle < 0.1 and abs(T.scale - 1.5) < 0.005
    assert np.abs(T.t - [5, 0, 650]).max() < 0.5


def test_horn_rejects_degenerate():
    with pytest.raises(StageError, match="collinear"):
        horn_similarity(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.zeros((3, 3)))
    with pytest.raises(StageError, match=">= 3"):
        horn_similarity(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"dst must have shape \(4, 3\)"):
        horn_similarity(np.zeros((4, 3)), np.zeros((5, 3)))


def test_similarity_inverse_and_rescale():
    T = Similarity(Rotation.from_euler("z", 30, degrees=True).as_matrix(), np.array([1.0, 2, 3]), 2.0)
    p = np.random.default_rng(1).normal(size=(10, 3))
    np.testing.assert_allclose(T.inverse_apply(T.apply(p)), p, atol=1e-12)
    c = np.array([0.5, 0.5, 0.5])
    T2 = T.rescaled(1.5, c)
    np.testing.assert_allclose(T2.apply(c[None]), T.apply(c[None]))
    assert T2.scale == pytest.approx(3.0)


def test_box_scale_touches_box():
    K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])
    V = np.random.default_rng(2).uniform(-70, 70, (300, 3))
    T = Similarity(np.diag([1.0, -1, -1]), np.array([0, 0, 650.0]), 1.0)
    p = project(T.apply(V), K)
    width = p[:, 0].max() - p[:, 0].min()
    box = (100, 100, 100 + 1.2 * width, 300)
    f = box_scale(V, T, K, box, about_template=np.zeros(3))
    p2 = project(T.rescaled(f, np.zeros(3)).apply(V), K)
    assert p2[:, 0].max() - p2[:, 0].min() == pytest.approx(1.2 * width, rel=1e-6)
    assert f == pytest.approx(1.2, rel=0.05)
