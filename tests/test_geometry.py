"""workbench.geometry: the one shared answer for normals, edges, adjacency, boundary, Umeyama and Open3D conversion."""
from __future__ import annotations

import doctest

import numpy as np
import pytest

from workbench import geometry as g

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_doctests():
    assert doctest.testmod(g).failed == 0


def test_hand_cases():
    assert g.edges(TET_F).tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    e, c = g.edges_with_counts(TET_F[:2])
    assert dict(zip(map(tuple, e.tolist()), c.tolist()))[(0, 1)] == 2 and c.sum() == 6
    assert g.boundary_vertices(TET_F[:2]).tolist() == [0, 1, 2, 3]
    assert np.sort(g.interior_edge_face_pairs(TET_F[:2]), axis=1).tolist() == [[0, 1]]
    A = g.vertex_adjacency(4, TET_F).toarray()
    assert (A == 1 - np.eye(4)).all()
    fn = g.face_normals(TET_V, TET_F)
    assert np.allclose(fn[0], [0, 0, -1]) and np.allclose(fn[3], np.ones(3) / np.sqrt(3))   # outward
    assert np.isnan(g.face_normals(np.zeros((3, 3)), [[0, 1, 2]], degenerate=np.nan)).all()
    vn = g.vertex_normals(np.r_[TET_V, [[5.0, 5, 5]]], TET_F)
    assert np.allclose(np.linalg.norm(vn[:4], axis=1), 1) and not vn[4].any()             # unused vertex: zero


def test_vertex_normals_match_open3d(template):
    o3d = pytest.importorskip("open3d")
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(template.vertices_mm)),
                                  o3d.utility.Vector3iVector(np.array(template.faces, np.int32)))
    m.compute_vertex_normals()
    assert np.allclose(np.asarray(m.vertex_normals), g.vertex_normals(template.vertices_mm, template.faces), atol=1e-9)


def test_umeyama_round_trip_with_reflection_free_rotation():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    T = g.umeyama(src, 1.7 * src @ R.T + [1, 2, 3], True)
    assert np.isclose(T.scale, 1.7) and np.allclose(T.R, R) and np.allclose(T.t, [1, 2, 3])
    assert g.umeyama(src, src @ R.T, False).scale == 1.0


def test_open3d_round_trip_and_rejects(template):
    pytest.importorskip("open3d")
    tex = np.zeros((8, 8, 3), np.uint8)
    m = g.to_open3d(template.vertices_mm, template.faces, uvs=template.uvs, texture_rgb=tex)
    v, f = g.from_open3d(m)
    assert np.array_equal(v, template.vertices_mm) and np.array_equal(f, template.faces)
    assert len(m.triangle_uvs) == 3 * len(f) and m.has_textures() and m.has_vertex_normals()
    assert g.as_arrays(m)[0].shape == v.shape and g.as_arrays((v, f))[1].dtype == np.int64
    pc = g.to_open3d_points(v[:5], np.full((5, 3), 255, np.uint8))
    p, c = g.from_open3d_points(pc)
    assert np.array_equal(p, v[:5]) and (c == 255).all()
    with pytest.raises(ValueError, match=r"vertices must have shape \(n, 3\)"):
        g.as_arrays((v[:, :2], f))
    with pytest.raises(ValueError, match=r"faces indices must lie in \[0, 3\)"):
        g.as_arrays((v[:3], f))
    with pytest.raises(TypeError, match="TriangleMesh or a"):
        g.as_arrays(v)


def _groove(depth_mm, n=41, sigma=1.5):
    x, y = np.meshgrid(np.linspace(-10, 10, n), np.linspace(-10, 10, n))
    z = -depth_mm * np.exp(-x ** 2 / (2 * sigma ** 2))
    V = np.c_[x.ravel(), y.ravel(), z.ravel()]
    F = [[i * n + j, i * n + j + 1, (i + 1) * n + j + 1] for i in range(n - 1) for j in range(n - 1)]
    F += [[i * n + j, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    return V, np.array(F), (n // 2) * n + n // 2


def test_ambient_occlusion_open_plane_and_grooves():
    pytest.importorskip("open3d")
    V, F, c = _groove(0.0)
    assert g.ambient_occlusion(V, F, 64)[c] == 1.0
    bottoms = [g.ambient_occlusion(*_groove(h)[:2], 128)[c] for h in (1.0, 2.0, 4.0)]
    # a Gaussian groove of depth h and width 1.5 mm: walls of slope about 0.4 h at the bottom
    assert bottoms[0] > bottoms[1] > bottoms[2]
    assert 0.9 < bottoms[0] < 0.97 and 0.7 < bottoms[1] < 0.86 and bottoms[2] < 0.65
    with pytest.raises(ValueError, match="n_rays"):
        g.ambient_occlusion(V, F, 0)
