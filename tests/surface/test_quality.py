"""Tests for workbench.surface.quality: hand-computed tetrahedron, cube, square and plane cases."""
import numpy as np
import pytest

pytest.importorskip("open3d")

from workbench.surface import quality  # noqa: E402

TETRA_V = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
TETRA_F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
# Regular tetrahedron: interior dihedral arccos(1/3) = 70.5288 deg, so the angle between
# outward normals of neighbouring faces is 180 - 70.5288 = 109.4712 deg.
TETRA_NORMAL_ANGLE = 180.0 - np.degrees(np.arccos(1.0 / 3.0))


def unit_cube():
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = []
    for a, b, c, d in quads:                                        # outward, counter-clockwise
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f)


def unit_square():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def grid(k=11, z=0.0, size=1.0):
    x, y = np.meshgrid(np.linspace(0, size, k), np.linspace(0, size, k))
    v = np.c_[x.ravel(), y.ravel(), np.full(k * k, z)]
    i = (np.arange(k - 1)[None, :] + k * np.arange(k - 1)[:, None]).ravel()
    return v, np.r_[np.c_[i, i + 1, i + k], np.c_[i + 1, i + k + 1, i + k]]


def icosphere(radius, levels=3):
    import pymeshlab
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_surface_subdivision_midpoint(iterations=levels, threshold=pymeshlab.PercentageValue(0))
    m = ms.current_mesh()
    v = m.vertex_matrix()
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True), m.face_matrix()


def test_tetrahedron_aspect_exactly_one_and_normal_angle():
    q = quality.mesh_quality(TETRA_V, TETRA_F)
    assert q["n_vertices"] == 4 and q["n_faces"] == 4 and q["n_edges"] == 6
    assert q["n_boundary_edges"] == 0
    for key in ("aspect_mean", "aspect_median", "aspect_p95", "aspect_max"):
        assert q[key] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(quality.dihedral_angles_deg(TETRA_V, TETRA_F),
                               np.full(6, TETRA_NORMAL_ANGLE), atol=1e-9)
    assert TETRA_NORMAL_ANGLE == pytest.approx(109.4712, abs=1e-4)
    assert q["dihedral_max_deg"] == pytest.approx(109.4712, abs=1e-4)
    assert all(isinstance(x, int) if k.startswith("n_") else isinstance(x, float) for k, x in q.items())


def test_cube_right_isosceles_aspect_and_dihedrals():
    v, f = unit_cube()
    # Legs 1, hypotenuse sqrt 2, area 1/2: R = sqrt2/2, r = A/s = 1/(2 + sqrt2),
    # R/2r = (sqrt2/2)(2 + sqrt2)/2 = (1 + sqrt2)/2.
    np.testing.assert_allclose(quality.aspect_ratios(v, f), (1 + np.sqrt(2)) / 2, atol=1e-12)
    angles = np.sort(quality.dihedral_angles_deg(v, f))
    assert len(angles) == 18                                        # 12 cube edges + 6 diagonals
    np.testing.assert_allclose(angles[:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(angles[6:], 90.0, atol=1e-9)
    q = quality.mesh_quality(v, f)
    assert q["dihedral_mean_deg"] == pytest.approx(60.0)            # (12 * 90 + 6 * 0) / 18
    assert q["dihedral_max_deg"] == pytest.approx(90.0)


def test_degenerate_triangle_aspect_is_inf():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    assert np.isinf(quality.aspect_ratios(v, [[0, 1, 2]])[0])


def test_flat_grid_curvature_zero_and_boundary_nan():
    v, f = grid()
    h = quality.mean_curvature(v, f)
    interior = ~np.isnan(h)
    assert interior.sum() == 9 * 9                                  # 11x11 grid, border excluded
    np.testing.assert_allclose(h[interior], 0.0, atol=1e-12)
    q = quality.mesh_quality(v, f)
    assert q["dihedral_max_deg"] == pytest.approx(0.0, abs=1e-6)
    assert q["n_boundary_edges"] == 40


def test_sphere_mean_curvature_is_inverse_radius():
    pytest.importorskip("pymeshlab")
    v, f = icosphere(radius=50.0)
    h = quality.mean_curvature(v, f)
    assert np.all(np.isfinite(h))
    assert np.median(h) == pytest.approx(1 / 50.0, rel=0.02)
    q = quality.mesh_quality(v, f)
    assert q["mean_curvature_mean"] == pytest.approx(1 / 50.0, rel=0.03)
    assert q["mean_curvature_std"] < 0.1 / 50.0


def test_hausdorff_parallel_planes_equals_offset():
    d = 3.25
    va, fa = grid(k=6, size=100.0)
    vb, fb = grid(k=9, z=d, size=100.0)                             # other sampling, same extent
    res = quality.surface_distance(va, fa, vb, fb)
    for value in (res.hausdorff, res.mean_a_to_b, res.mean_b_to_a, res.max_a_to_b, res.max_b_to_a):
        assert value == pytest.approx(d, abs=1e-4)


def test_hausdorff_is_symmetric_max():
    va, fa = grid(k=5, size=10.0)
    vb, fb = grid(k=5, size=20.0)                                   # b sticks out of a by 10 in x, y
    res = quality.surface_distance(va, fa, vb, fb)
    assert res.max_a_to_b == pytest.approx(0.0, abs=1e-5)
    assert res.max_b_to_a == pytest.approx(np.hypot(10, 10), abs=1e-4)
    assert res.hausdorff == pytest.approx(np.hypot(10, 10), abs=1e-4)


def test_compare_reports_both_and_distance():
    va, fa = grid(k=5, size=10.0)
    out = quality.compare((va, fa), (va + [0, 0, 1.5], fa))
    assert out["hausdorff"] == pytest.approx(1.5, abs=1e-5)
    assert out["before.n_vertices"] == out["after.n_vertices"] == 25
    assert out["delta.n_faces"] == 0
    assert all(isinstance(x, int) if k.split(".")[-1].startswith("n_") else isinstance(x, float)
               for k, x in out.items())


@pytest.mark.parametrize("faces, match", [
    (np.array([[0, 1]]), r"faces must have shape \(n, 3\); got \(1, 2\)"),
    (np.array([[0, 1, 4]]), r"faces indices must lie in \[0, 4\); got range \[0, 4\]"),
    (np.array([[0.0, 1.0, 2.0]]), "faces must hold integer"),
])
def test_rejects_bad_faces(faces, match):
    v, _ = unit_square()
    with pytest.raises(ValueError, match=match):
        quality.mesh_quality(v, faces)


def test_rejects_bad_inputs_named():
    v, f = unit_square()
    with pytest.raises(ValueError, match=r"before must be a \(vertices, faces\) pair"):
        quality.compare(v, (v, f))
