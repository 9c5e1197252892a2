"""workbench.surface.quality's pymeshlab measures against small independent numpy references (issue 13).

The references live here, not in the library: aspect ratio from the side lengths, edge and
boundary-edge counts from sorted edge lists, and point-to-triangle distance by brute force over
every triangle (plane projection or the nearest of the three sides). Tolerances are stated per
test; the numbers behind them are in the module docstrings and PITFALLS.md.
"""
import numpy as np
import pytest

pytest.importorskip("pymeshlab")
pytest.importorskip("open3d")

from workbench.surface import quality  # noqa: E402


# ------------------------------------------------------------------ references (numpy, brute force)


def ref_aspect(v, f):
    tri = v[f]
    a = np.linalg.norm(tri[:, 1] - tri[:, 2], axis=1)
    b = np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1)
    c = np.linalg.norm(tri[:, 0] - tri[:, 1], axis=1)
    s = (a + b + c) / 2
    area = np.sqrt(np.maximum(s * (s - a) * (s - b) * (s - c), 0.0))     # Heron
    circum = a * b * c / (4 * area)
    inr = area / s
    return circum / (2 * inr)


def ref_edge_counts(f):
    e = np.sort(np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return len(counts), int(np.sum(counts == 1))


def _segment_dist(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def ref_point_to_surface(points, v, f, chunk=64):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]                                           # (k, 3)
        P = np.repeat(p, len(f), axis=0)
        A, B, C, N = (np.tile(x, (len(p), 1)) for x in (a, b, c, n))
        h = np.einsum("ij,ij->i", P - A, N)
        q = P - h[:, None] * N                                            # projection onto the plane
        inside = np.ones(len(P), bool)
        for u, w in ((A, B), (B, C), (C, A)):
            inside &= np.einsum("ij,ij->i", np.cross(w - u, q - u), N) >= 0
        d = np.where(inside, np.abs(h), np.minimum.reduce([_segment_dist(P, A, B), _segment_dist(P, B, C),
                                                           _segment_dist(P, C, A)]))
        out[s:s + chunk] = d.reshape(len(p), len(f)).min(axis=1)
    return out


# ------------------------------------------------------------------ meshes


def grid(k=7, size=10.0, z=0.0, bump=0.0):
    x, y = np.meshgrid(np.linspace(0, size, k), np.linspace(0, size, k))
    v = np.c_[x.ravel(), y.ravel(), z + bump * np.sin(x.ravel()) * np.cos(y.ravel())]
    i = (np.arange(k - 1)[None, :] + k * np.arange(k - 1)[:, None]).ravel()
    return v, np.r_[np.c_[i, i + 1, i + k], np.c_[i + 1, i + k + 1, i + k]]


def template():
    from workbench.template import load_template

    t = load_template("full")
    return np.asarray(t.vertices_mm, float), np.asarray(t.faces)


def soup(seed=3, m=40):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 10, (3 * m, 3)), np.arange(3 * m).reshape(m, 3)


MESHES = {"grid": grid(bump=0.7), "template": template(), "soup": soup(),
          "tetra": (np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float),
                    np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]))}


# ------------------------------------------------------------------ tests


@pytest.mark.parametrize("name", sorted(MESHES))
def test_aspect_matches_side_length_formula(name):
    v, f = MESHES[name]
    np.testing.assert_allclose(quality.aspect_ratios(v, f), ref_aspect(v, f), rtol=1e-9)    # measured <= 4e-13


def test_aspect_of_a_camera_frame_face_matches():
    v, f = MESHES["template"]
    v = v + [3.0, -40.0, 620.0]                                          # 0.6 m in front of a camera
    np.testing.assert_allclose(quality.aspect_ratios(v, f), ref_aspect(v, f), rtol=1e-9)


@pytest.mark.parametrize("name", sorted(MESHES))
def test_edge_and_boundary_counts_match(name):
    v, f = MESHES[name]
    q = quality.mesh_quality(v, f)
    assert (q["n_edges"], q["n_boundary_edges"]) == ref_edge_counts(f)


def test_counts_with_a_non_manifold_edge_and_an_unused_vertex():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [9, 9, 9]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])                     # edge 0-1 in three faces
    q = quality.mesh_quality(v, f)
    assert (q["n_edges"], q["n_boundary_edges"]) == ref_edge_counts(f) == (7, 6)
    assert q["n_vertices"] == 6


def test_surface_distance_matches_brute_force_on_the_template_and_its_subdivision():
    from workbench.surface import smoothing

    v, f = MESHES["template"]
    r = smoothing.subdivide(v, f, "loop", 1)
    res = quality.surface_distance(v, f, r.vertices, r.faces)
    d_ab = ref_point_to_surface(quality._samples(v, f), r.vertices, r.faces)
    d_ba = ref_point_to_surface(quality._samples(r.vertices, r.faces), v, f)
    # pymeshlab's grid search can miss the nearest triangle for a few samples (seen: 3 of
    # 2731, up to 5.8e-3 mm, PITFALLS.md); the aggregates stay within 1e-5 mm
    assert res.max_a_to_b == pytest.approx(d_ab.max(), abs=1e-5)
    assert res.max_b_to_a == pytest.approx(d_ba.max(), abs=1e-5)
    assert res.mean_a_to_b == pytest.approx(d_ab.mean(), abs=1e-5)
    assert res.mean_b_to_a == pytest.approx(d_ba.mean(), abs=1e-5)
    assert res.hausdorff == pytest.approx(max(d_ab.max(), d_ba.max()), abs=1e-5)
    per_sample = quality._sample_distances(quality._samples(v, f), r.vertices, r.faces)
    assert np.mean(np.abs(per_sample - d_ab) <= 1e-6) >= 0.998


def test_surface_distance_of_a_bumped_grid_to_a_plane():
    va, fa = grid(k=9, bump=0.8)
    vb, fb = grid(k=4, size=12.0, z=-1.0)
    res = quality.surface_distance(va, fa, vb, fb)
    d_ab = ref_point_to_surface(quality._samples(va, fa), vb, fb)
    d_ba = ref_point_to_surface(quality._samples(vb, fb), va, fa)
    assert res.max_a_to_b == pytest.approx(d_ab.max(), abs=1e-9)
    assert res.mean_a_to_b == pytest.approx(d_ab.mean(), abs=1e-9)
    assert res.max_b_to_a == pytest.approx(d_ba.max(), abs=1e-9)
    assert res.mean_b_to_a == pytest.approx(d_ba.mean(), abs=1e-9)


def test_pymeshlab_mean_curvature_uses_the_mixed_area_so_quality_keeps_numpy():
    """Why mean_curvature stays numpy: pymeshlab's equals ours rescaled by barycentric / mixed area."""
    import pymeshlab

    v, f = MESHES["template"]
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    bary, mixed = np.zeros(len(v)), np.zeros(len(v))
    for k in range(3):                                                  # Meyer et al. 2002, Fig. 4
        o, i, j = f[:, k], f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        P, A, B = v[o], v[i], v[j]

        def cos(x, y, z):
            return np.einsum("ij,ij->i", y - x, z - x) / np.linalg.norm(y - x, axis=1) / np.linalg.norm(z - x, axis=1)

        c_o, c_i, c_j = cos(P, A, B), cos(A, B, P), cos(B, P, A)
        cot = lambda c: c / np.sqrt(1 - c * c)                          # noqa: E731
        voronoi = (np.sum((A - P) ** 2, 1) * cot(c_j) + np.sum((B - P) ** 2, 1) * cot(c_i)) / 8
        np.add.at(mixed, o, np.where(c_o < 0, area / 2, np.where((c_i < 0) | (c_j < 0), area / 4, voronoi)))
        np.add.at(bary, o, area / 3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.compute_scalar_by_discrete_curvature_per_vertex(curvaturetype="Mean Curvature")
    theirs = np.abs(ms.current_mesh().vertex_scalar_array())
    ours = quality.mean_curvature(v, f)
    ok = np.isfinite(ours) & (ours > 1e-6)
    rescaled = ours[ok] * bary[ok] / mixed[ok]
    assert np.median(np.abs(theirs[ok] - rescaled) / rescaled) < 1e-6
    assert np.median(np.abs(theirs[ok] - ours[ok]) / ours[ok]) > 0.01  # not the same numbers as quality.json
