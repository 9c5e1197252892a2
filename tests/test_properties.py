"""Property tests (hypothesis) of the numeric cores: random valid inputs give finite outputs with
the stated invariants; degenerate inputs raise the documented error."""
from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from workbench.fit.alignment import horn_similarity
from workbench.stereo.epipolar import _eight_point, _hartley_T, sampson_error
from workbench.surface import quality
from workbench.types import StageError

SETTINGS = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**32 - 1)


@SETTINGS
@given(seed=seeds, n=st.integers(3, 40), scale=st.floats(0.05, 50.0), noise=st.sampled_from([0.0, 1e-3]))
def test_horn_recovers_any_similarity(seed, n, scale, noise):
    rng = np.random.default_rng(seed)
    src = rng.normal(0, 30, (n, 3))
    if np.linalg.svd(src - src.mean(0), compute_uv=False)[1] < 1.0:
        return   # nearly collinear draws are the degenerate case below
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0, 100, 3)
    dst = scale * src @ R.T + t + rng.normal(0, noise, (n, 3))
    T = horn_similarity(src, dst)
    assert np.all(np.isfinite(T.R)) and np.isfinite(T.scale) and T.scale > 0
    np.testing.assert_allclose(T.R @ T.R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(T.R) == pytest.approx(1.0, abs=1e-9)
    tol = 1e-6 if noise == 0 else 0.05
    np.testing.assert_allclose(T.scale, scale, rtol=tol if noise == 0 else 0.01)
    np.testing.assert_allclose(T.R, R, atol=tol)


@SETTINGS
@given(seed=seeds, n=st.integers(0, 2))
def test_horn_rejects_too_few_points(seed, n):
    with pytest.raises(StageError, match="alignment"):
        horn_similarity(np.random.default_rng(seed).normal(size=(n, 3)), np.zeros((n, 3)))


@SETTINGS
@given(seed=seeds, n=st.integers(3, 20))
def test_horn_rejects_collinear_points(seed, n):
    rng = np.random.default_rng(seed)
    src = np.outer(rng.normal(size=n), rng.normal(size=3)) + rng.normal(size=3)
    with pytest.raises(StageError, match="collinear"):
        horn_similarity(src, src)


def _two_view(seed, n):
    rng = np.random.default_rng(seed)
    X = rng.uniform([-100, -100, 400], [100, 100, 800], (n, 3))
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
    t = np.array([-60.0, 0, 0]) + rng.normal(0, 5, 3)
    xl = (X @ K.T)
    xr = ((X @ R.T + t) @ K.T)
    return xl[:, :2] / xl[:, 2:], xr[:, :2] / xr[:, 2:]


@SETTINGS
@given(seed=seeds, n=st.integers(8, 60))
def test_eight_point_is_rank_two_and_fits_exact_matches(seed, n):
    uv_l, uv_r = _two_view(seed, n)
    Tl, Tr = _hartley_T(uv_l), _hartley_T(uv_r)
    hl = np.column_stack([uv_l, np.ones(n)])
    hr = np.column_stack([uv_r, np.ones(n)])
    Fn = _eight_point((hl @ Tl.T)[None], (hr @ Tr.T)[None])
    F = Tr.T @ Fn[0] @ Tl
    assert np.all(np.isfinite(F))
    s = np.linalg.svd(F, compute_uv=False)
    assert s[2] <= 1e-9 * s[0]                       # rank 2 by construction
    assert np.max(sampson_error(F[None], hl, hr)) < 1e-3  # exact matches: on their epipolar lines (px)


@st.composite
def triangles(draw):
    seed = draw(seeds)
    m = draw(st.integers(1, 30))
    rng = np.random.default_rng(seed)
    return rng.normal(0, 10, (3 * m, 3)), np.arange(3 * m).reshape(m, 3)


@SETTINGS
@given(mesh=triangles())
def test_aspect_ratio_is_at_least_one(mesh):
    v, f = mesh
    r = quality.aspect_ratios(v, f)
    assert r.shape == (len(f),) and np.all((r >= 1 - 1e-9) | np.isinf(r))


@SETTINGS
@given(seed=seeds, scale=st.floats(0.01, 100.0))
def test_quality_measures_are_similarity_invariant(seed, scale):
    from workbench.template import load_template

    t = load_template("paper")
    R = Rotation.random(random_state=seed).as_matrix()
    v2 = scale * t.vertices_mm @ R.T + 7.0
    np.testing.assert_allclose(quality.aspect_ratios(v2, t.faces), quality.aspect_ratios(t.vertices_mm, t.faces),
                               rtol=1e-6)
    np.testing.assert_allclose(quality.dihedral_angles_deg(v2, t.faces),
                               quality.dihedral_angles_deg(t.vertices_mm, t.faces), atol=1e-6)


def test_degenerate_triangle_has_infinite_aspect_ratio():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    assert np.isinf(quality.aspect_ratios(v, np.array([[0, 1, 2]]))[0])


@settings(max_examples=8, deadline=None)
@given(seed=seeds, mode=st.sampled_from(["joint", "fine"]), gain=st.floats(0.0, 3.0))
def test_bounded_fit_stays_in_bounds(seed, mode, gain):
    """Corners from the template pushed by up to 3x its parameter range: alpha stays in [-1, 1],
    the fine correction within fine_max_mm, everything finite."""
    from workbench.geometry import Similarity
    from workbench.fit.deformation import FitConfig, fit_template
    from workbench.template import load_template

    t = load_template("paper")
    rng = np.random.default_rng(seed)
    D = t.basis()
    a_true = gain * rng.uniform(-1, 1, D.shape[2])
    verts = t.vertices_mm + D @ a_true
    T = Similarity(Rotation.from_rotvec(rng.normal(0, 0.2, 3)).as_matrix(), np.array([0.0, 0.0, 600.0]), 1.0)
    pts = T.apply(verts[rng.permutation(len(verts))[: len(verts) // 2]]) + rng.normal(0, 0.3, (len(verts) // 2, 3))
    cfg = FitConfig(mode=mode)
    r = fit_template(t, pts, T, cfg)
    assert np.all(np.isfinite(r.vertices_cam)) and np.all(np.abs(r.alpha) <= 1 + 1e-9)
    assert np.all(np.linalg.norm(r.offsets_mm, axis=1) <= cfg.fine_max_mm + 1e-6)


def test_bounded_fit_without_corners_raises():
    from workbench.geometry import Similarity
    from workbench.fit.deformation import fit_template
    from workbench.template import load_template

    t = load_template("paper")
    far = np.random.default_rng(0).normal(0, 1, (100, 3)) + [0, 0, 5000.0]
    with pytest.raises(StageError, match="correspondence|fit"):
        fit_template(t, far, Similarity(np.eye(3), np.array([0.0, 0.0, 600.0]), 1.0))
