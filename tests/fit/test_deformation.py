"""Parameter estimation: recovery of known alpha, clamping, joint vs paper, ICP-like fit."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.geometry import Similarity
from workbench.fit.alignment import horn_similarity
from workbench.fit.deformation import FitConfig, _fit_alpha_paper, _solve_alpha_similarity, fit_template
from workbench.io import KEY_POINT_NAMES
from workbench.types import StageError


def _joint(template, D, idx, target, **overrides):
    cfg = FitConfig(tikhonov=0.0, point_to_plane=False, refine_similarity=False, **overrides)
    ident = Similarity(np.eye(3), np.zeros(3), 1.0)
    alpha, _ = _solve_alpha_similarity(D[idx], template.vertices_mm[idx], target[idx], None,
                                       np.zeros(D.shape[2]), cfg, ident)
    return alpha


def _alpha(template, seed, lo=-0.8, hi=0.8):
    return np.random.default_rng(seed).uniform(lo, hi, len(template.parameters))


def test_paper_mode_recovers_a_single_parameter_and_clamps(template):
    D = template.basis()
    idx = np.arange(template.n_vertices)
    for i, p in enumerate(template.parameters):
        for a in (0.6, -0.3):
            alpha = np.zeros(len(template.parameters))
            alpha[i] = a
            est = _fit_alpha_paper(template, D, idx, template.deform(alpha))
            assert est[i] == pytest.approx(a, abs=1e-9), p.name
        target = template.vertices_mm + 2.5 * D[:, :, i]   # beyond the bound
        assert _fit_alpha_paper(template, D, idx, target)[i] == 1.0


def test_joint_mode_recovers_all_parameters_exactly(template):
    alpha = _alpha(template, 0)
    idx = np.arange(template.n_vertices)
    est = _joint(template, template.basis(), idx, template.deform(alpha))
    np.testing.assert_allclose(est, alpha, atol=1e-6)


def test_joint_beats_paper_when_regions_overlap(template):
    """mouth_width, mouth_height and lip_thickness share the lips: paper mode double counts."""
    names = template.parameter_names
    alpha = np.zeros(len(names))
    for n, a in (("mouth_width", 0.5), ("mouth_height", -0.6), ("lip_thickness", 0.4), ("chin_length", 0.5)):
        alpha[names.index(n)] = a
    D = template.basis()
    idx = np.arange(template.n_vertices)
    target = template.deform(alpha)
    paper = _fit_alpha_paper(template, D, idx, target)
    joint = _joint(template, D, idx, target)
    err_p, err_j = np.abs(paper - alpha).max(), np.abs(joint - alpha).max()
    assert err_j < 1e-6 < 0.05 < err_p


def _scene(template, seed, noise_mm=0.3, n=600):
    rng = np.random.default_rng(seed)
    alpha = _alpha(template, seed)
    V = template.deform(alpha)
    T = Similarity(Rotation.from_euler("xyz", [185, 8, -3], degrees=True).as_matrix(), np.array([10, -5, 650.0]), 1.0)
    f = template.faces
    k = rng.integers(0, len(f), n)
    b = rng.dirichlet([1, 1, 1], n)
    pts = T.apply(np.einsum("kc,kcd->kd", b, V[f[k]])) + rng.normal(0, noise_mm, (n, 3))
    lm = T.apply(V[[template.key_points[k] for k in KEY_POINT_NAMES]]) + rng.normal(0, 2.0, (5, 3))
    return alpha, V, T, pts, lm


def _surface_error(pred, faces, truth_pts):
    import open3d as o3d

    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(pred.astype(np.float32), faces.astype(np.uint32))
    return sc.compute_distance(truth_pts.astype(np.float32)).numpy()


@pytest.mark.parametrize("variant", ["full", "paper"])
def test_icp_fit_end_to_end_on_exact_surface_points(template, paper_template, variant):
    t = template if variant == "full" else paper_template
    alpha, V, T, pts, lm = _scene(t, 3)
    T0 = horn_similarity(t.key_point_array(KEY_POINT_NAMES), lm)
    rng = np.random.default_rng(9)
    k = rng.integers(0, len(t.faces), 4000)
    truth = T.apply(np.einsum("kc,kcd->kd", rng.dirichlet([1, 1, 1], 4000), V[t.faces[k]]))
    none = fit_template(t, pts, T0, FitConfig(mode="none"), landmarks_cam=lm)
    joint = fit_template(t, pts, T0, FitConfig(mode="joint"), landmarks_cam=lm)
    e_none = np.median(_surface_error(none.vertices_cam, t.faces, truth))
    e_joint = np.median(_surface_error(joint.vertices_cam, t.faces, truth))
    assert e_joint < 0.5 and e_joint < 0.8 * e_none, (e_none, e_joint)
    assert abs(joint.cam_from_template.scale - 1.0) < 0.03  # scale trades off against the size parameters
    assert np.all(np.abs(joint.alpha) <= 1.0)


def test_joint_recovers_pose_and_shape_together(template):
    """A known alpha under a known small similarity: the joint solve gets both back."""
    from scipy.spatial.transform import Rotation

    alpha = _alpha(template, 5, -0.5, 0.5)
    R = Rotation.from_euler("xyz", [1.0, -0.8, 0.5], degrees=True).as_matrix()
    T_true = Similarity(R, np.array([1.0, -0.5, 0.8]), 1.01)
    target = T_true.apply(template.deform(alpha))         # "camera" = template frame moved by T_true
    D = template.basis()
    ident = Similarity(np.eye(3), np.zeros(3), 1.0)
    cfg = FitConfig(tikhonov=0.0, point_to_plane=False)
    a, T = np.zeros(len(alpha)), ident
    for _ in range(6):  # Gauss-Newton on the linearised similarity
        a, T = _solve_alpha_similarity(D, template.vertices_mm, T.inverse_apply(target), None, a, cfg, T)
    np.testing.assert_allclose(a, alpha, atol=2e-3)
    assert T.scale == pytest.approx(1.01, abs=2e-4)
    np.testing.assert_allclose(T.R, R, atol=1e-4)


def test_fine_mode_beats_joint_on_shapes_outside_the_model(template):
    """Truth = parametric shape + a smooth bump the parameters cannot express."""
    alpha, V, T, pts, lm = _scene(template, 4, noise_mm=0.2, n=900)
    bump = 2.5 * np.exp(-np.sum((V - V[template.key_points["nose_tip"]] - [25, 15, 0]) ** 2, 1) / (2 * 12.0 ** 2))
    from workbench.geometry import vertex_normals

    V2 = V + bump[:, None] * vertex_normals(V, template.faces)
    rng = np.random.default_rng(4)
    f = template.faces
    k = rng.integers(0, len(f), 900)
    pts = T.apply(np.einsum("kc,kcd->kd", rng.dirichlet([1, 1, 1], 900), V2[f[k]])) + rng.normal(0, 0.2, (900, 3))
    k = rng.integers(0, len(f), 4000)
    truth = T.apply(np.einsum("kc,kcd->kd", rng.dirichlet([1, 1, 1], 4000), V2[f[k]]))
    T0 = horn_similarity(template.key_point_array(KEY_POINT_NAMES), lm)
    e = {}
    for mode in ("joint", "fine"):
        r = fit_template(template, pts, T0, FitConfig(mode=mode), landmarks_cam=lm)
        e[mode] = np.median(_surface_error(r.vertices_cam, f, truth))
        assert np.abs(r.offsets_mm).max() <= FitConfig().fine_max_mm + 1e-9
    assert e["fine"] < 0.8 * e["joint"], e


def test_too_few_points_is_a_stage_error(template):
    alpha, V, T, pts, lm = _scene(template, 1, n=10)
    T0 = horn_similarity(template.key_point_array(KEY_POINT_NAMES), lm)
    with pytest.raises(StageError, match="correspondence: .* need >= 20"):
        fit_template(template, pts, T0, FitConfig(mode="joint"))


def test_unknown_mode_rejected(template):
    with pytest.raises(ValueError, match="mode must be one of"):
        fit_template(template, np.zeros((30, 3)), Similarity(np.eye(3), np.zeros(3), 1.0), FitConfig(mode="magic"))


def test_expression_aware_fit_finds_the_expression(template):
    from workbench.affect.library import load_library

    lib = load_library("full")
    alpha, V, T, _, lm = _scene(template, 6, noise_mm=0.2, n=900)
    V2 = V + 0.8 * lib.displacement_mm("happy")
    rng = np.random.default_rng(6)
    f = template.faces
    k = rng.integers(0, len(f), 900)
    pts = T.apply(np.einsum("kc,kcd->kd", rng.dirichlet([1, 1, 1], 900), V2[f[k]])) + rng.normal(0, 0.2, (900, 3))
    T0 = horn_similarity(template.key_point_array(KEY_POINT_NAMES), lm)
    with pytest.raises(ValueError, match="expression_fields"):
        fit_template(template, pts, T0, FitConfig(mode="joint", expression=True), landmarks_cam=lm)
    fields = {e: lib.displacement_mm(e) for e in ("happy", "sad", "fear", "disgust", "anger", "surprise")}
    r = fit_template(template, pts, T0, FitConfig(mode="joint", expression=True), landmarks_cam=lm,
                     expression_fields=fields)
    assert set(r.expression) == {"happy", "sad", "fear", "disgust", "anger", "surprise"}
    # Tikhonov and the shape parameters (mouth width, lips) take part of it: 0.39 of 0.8 here
    assert r.expression["happy"] > 0.3
    assert max(v for k, v in r.expression.items() if k != "happy") < 0.5 * r.expression["happy"]
    assert all(0.0 <= v <= 1.0 for v in r.expression.values())
    # the neutral face is the fitted one minus the expression: farther from the happy truth
    d_fit = np.linalg.norm(r.vertices_cam - T.apply(V2), axis=1).mean()
    d_neutral = np.linalg.norm(r.vertices_neutral_cam - T.apply(V2), axis=1).mean()
    assert d_neutral > d_fit


@pytest.mark.parametrize("point_to_plane", [False, True])
def test_pair_weights_act_like_repeated_rows(template, point_to_plane):
    # weight sqrt(2) on a pair = that pair twice in the least squares (rows, not the normal equations)
    D = template.basis()
    rng = np.random.default_rng(4)
    idx = rng.choice(template.n_vertices, 120, replace=False)
    target = template.deform(_alpha(template, 5)) + rng.normal(0, 0.5, (template.n_vertices, 3))
    n = rng.normal(size=(template.n_vertices, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    normals = n[idx] if point_to_plane else None
    cfg = FitConfig(tikhonov=0.0, refine_similarity=False)
    ident = Similarity(np.eye(3), np.zeros(3), 1.0)
    w = np.ones(len(idx))
    w[:40] = np.sqrt(2.0)
    a_w, _ = _solve_alpha_similarity(D[idx], template.vertices_mm[idx], target[idx], normals, np.zeros(D.shape[2]),
                                     cfg, ident, weights=w)
    rep = np.r_[idx, idx[:40]]
    a_rep, _ = _solve_alpha_similarity(D[rep], template.vertices_mm[rep], target[rep],
                                       None if normals is None else np.r_[normals, normals[:40]],
                                       np.zeros(D.shape[2]), cfg, ident)
    a_one, _ = _solve_alpha_similarity(D[idx], template.vertices_mm[idx], target[idx], normals, np.zeros(D.shape[2]),
                                       cfg, ident)
    np.testing.assert_allclose(a_w, a_rep, atol=1e-8)
    assert np.abs(a_w - a_one).max() > 1e-3   # and the weights do change the answer


def test_point_weights_are_checked(template):
    alpha, V, T, pts, lm = _scene(template, 3)
    with pytest.raises(ValueError, match="point_weights"):
        fit_template(template, pts, T, FitConfig(mode="joint"), landmarks_cam=lm, point_weights=-np.ones(len(pts)))
