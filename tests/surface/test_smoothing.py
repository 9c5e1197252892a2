"""Tests for workbench.surface.smoothing: counts, shared connectivity across frames, UVs, errors."""
import numpy as np

from workbench import geometry
import pytest

pytest.importorskip("pymeshlab")

from workbench.surface import smoothing  # noqa: E402
from workbench.types import StageError  # noqa: E402

# Closed: octahedron (V=6, E=12, F=8). Open: a 4x4-vertex grid patch (V=16, E=33, F=18).
OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                   [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def grid(k=4):
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float))
    v = np.c_[x.ravel(), y.ravel(), 0.1 * np.sin(x.ravel()) * np.cos(y.ravel())]
    i = (np.arange(k - 1)[None, :] + k * np.arange(k - 1)[:, None]).ravel()
    return v, np.r_[np.c_[i, i + 1, i + k], np.c_[i + 1, i + k + 1, i + k]]


def n_edges(faces):
    return len(geometry.edges(faces))


@pytest.mark.parametrize("method", smoothing.METHODS)
@pytest.mark.parametrize("mesh", ["closed", "open"])
def test_one_iteration_counts(method, mesh):
    v, f = (OCTA_V, OCTA_F) if mesh == "closed" else grid()
    r = smoothing.subdivide(v, f, method, 1)
    assert r.vertices.shape == (len(v) + n_edges(f), 3)             # V' = V + E
    assert r.faces.shape == (4 * len(f), 3)                         # F' = 4 F
    assert r.method == method and r.iterations == 1
    assert not r.vertices.flags.writeable


def test_octahedron_counts_by_hand():
    r = smoothing.subdivide(OCTA_V, OCTA_F, "loop", 2)
    # 6 + 12 = 18 vertices, 32 faces, 48 edges; then 18 + 48 = 66 vertices, 128 faces.
    assert r.vertices.shape == (66, 3) and r.faces.shape == (128, 3)


@pytest.mark.parametrize("method", smoothing.METHODS)
@pytest.mark.parametrize("iterations", [1, 2])
def test_deformed_frames_share_connectivity(method, iterations):
    v, f = grid(5)
    rng = np.random.default_rng(0)
    frames = [v + rng.normal(scale=0.2, size=v.shape), 1.5 * v + [0, 0, 3]]
    r = smoothing.subdivide(v, f, method, iterations, frames=frames)
    assert len(r.frames) == 2
    for k, frame in enumerate(frames):
        alone = smoothing.subdivide(frame, f, method, iterations)
        np.testing.assert_array_equal(alone.faces, r.faces)
        np.testing.assert_allclose(r.frames[k], alone.vertices, atol=1e-9)


@pytest.mark.parametrize("method", ["loop", "butterfly"])
def test_linear_schemes_commute_with_affine_maps(method):
    v, f = grid(5)
    r = smoothing.subdivide(v, f, method, 1, frames=[2.0 * v + [1, 2, 3]])
    np.testing.assert_allclose(r.frames[0], 2.0 * r.vertices + [1, 2, 3], atol=1e-9)


@pytest.mark.parametrize("method", smoothing.METHODS)
def test_frame_with_zero_length_edge_stays_on_shared_connectivity(method):
    # pymeshlab does not split a zero-length edge even with threshold 0, so this frame
    # alone would come out with fewer vertices; subdivide must re-derive it.
    v, f = grid(5)
    collapsed = v.copy()
    collapsed[7] = collapsed[6]                                     # edge (6, 7) has length 0
    r = smoothing.subdivide(v, f, method, 1, frames=[collapsed])
    assert r.frames[0].shape == r.vertices.shape
    if method == "butterfly":
        np.testing.assert_allclose(r.frames[0][:len(v)], collapsed, atol=1e-9)
    if method in ("loop", "butterfly"):                             # exact by linearity
        near = collapsed.copy()
        near[7, 0] += 1e-6
        ref = smoothing.subdivide(v, f, method, 1, frames=[near])
        np.testing.assert_allclose(r.frames[0], ref.frames[0], atol=1e-5)


def test_butterfly_keeps_original_vertices():
    v, f = grid(5)
    for iterations in (1, 2):
        r = smoothing.subdivide(v, f, "butterfly", iterations)
        np.testing.assert_allclose(r.vertices[:len(v)], v, atol=1e-12)


def test_loop_moves_original_vertices():
    r = smoothing.subdivide(OCTA_V, OCTA_F, "loop", 1)
    assert np.abs(r.vertices[:6] - OCTA_V).max() > 0.1              # approximating scheme


def edge_midpoints_sorted(uvs, faces):
    mids = uvs[geometry.edges(faces)].mean(axis=1)             # (e, 2)
    return mids[np.lexsort(mids.T[::-1])]


@pytest.mark.parametrize("method", smoothing.METHODS)
def test_uvs_carried_by_midpoint_rule(method):
    v, f = grid(5)
    uvs = v[:, :2] / 4.0
    one = smoothing.subdivide(v, f, method, 1, uvs=uvs)
    assert one.uvs.shape == (len(one.vertices), 2)
    np.testing.assert_array_equal(one.uvs[:len(v)], uvs)           # originals keep their UV
    # Each new vertex's UV is the midpoint of one input edge, every edge once.
    new = one.uvs[len(v):]
    np.testing.assert_allclose(new[np.lexsort(new.T[::-1])], edge_midpoints_sorted(uvs, f),
                               atol=1e-12)
    two = smoothing.subdivide(v, f, method, 2, uvs=uvs)
    np.testing.assert_array_equal(two.uvs[:len(one.vertices)], one.uvs)
    new = two.uvs[len(one.vertices):]
    np.testing.assert_allclose(new[np.lexsort(new.T[::-1])],
                               edge_midpoints_sorted(one.uvs, one.faces), atol=1e-12)
    # A planar grid's UVs are linear in x, y, so the midpoint rule keeps them on the plane
    # map of a midpoint-subdivided grid: every UV lies on the 1/16 lattice.
    np.testing.assert_allclose(two.uvs * 16, np.round(two.uvs * 16), atol=1e-9)


@pytest.mark.parametrize("method", smoothing.FAIRING_METHODS)
def test_fairing_keeps_connectivity_and_frames(method):
    v, f = grid(6)
    noisy = v + np.random.default_rng(1).normal(scale=0.05, size=v.shape)
    r = smoothing.fair(noisy, f, method, 3, frames=[noisy + [0, 0, 1]])
    assert r.vertices.shape == v.shape
    np.testing.assert_array_equal(r.faces, f)
    assert len(r.frames) == 1 and r.frames[0].shape == v.shape
    s = smoothing.subdivide(v, f, "loop", 1, frames=[noisy], fairing=method, fairing_steps=2)
    assert s.frames[0].shape == s.vertices.shape


def test_unknown_method_lists_valid_ones():
    with pytest.raises(ValueError, match=r"method must be one of \['butterfly', 'loop', 'ls3loop'\]"):
        smoothing.subdivide(OCTA_V, OCTA_F, "catmull")
    with pytest.raises(ValueError, match=r"method must be one of \['hclaplacian', 'taubin'\]"):
        smoothing.fair(OCTA_V, OCTA_F, "laplace")
    with pytest.raises(ValueError, match=r"fairing must be one of"):
        smoothing.subdivide(OCTA_V, OCTA_F, "loop", fairing="x")


@pytest.mark.parametrize("iterations", [0, 4, 1.5, True])
def test_iterations_out_of_range(iterations):
    with pytest.raises(ValueError, match=r"iterations must be an int in \[1, 3\]"):
        smoothing.subdivide(OCTA_V, OCTA_F, "loop", iterations)


@pytest.mark.parametrize("kwargs, match", [
    (dict(faces=np.array([[0, 1, 2, 3]])), r"faces must have shape \(n, 3\); got \(1, 4\)"),
    (dict(faces=np.array([[0, 1, 6]])), r"faces indices must lie in \[0, 6\)"),
    (dict(faces=np.array([[-1, 1, 2]])), r"faces indices must lie in \[0, 6\)"),
    (dict(faces=np.array([[0.0, 1.0, 2.0]])), r"faces must hold integer vertex indices"),
    (dict(vertices=np.zeros((6, 2))), r"vertices must have shape \(n, 3\); got \(6, 2\)"),
    (dict(uvs=np.zeros((5, 2))), r"uvs must have shape \(6, 2\); got \(5, 2\)"),
    (dict(frames=[np.zeros((5, 3))]), r"frames\[0\] must have shape \(6, 3\); got \(5, 3\)"),
])
def test_rejects_malformed_mesh(kwargs, match):
    args = dict(vertices=OCTA_V, faces=OCTA_F)
    args.update(kwargs)
    v, f = args.pop("vertices"), args.pop("faces")
    with pytest.raises(ValueError, match=match):
        smoothing.subdivide(v, f, "loop", 1, **args)


def test_non_manifold_mesh_raises_stage_error():
    # Three triangles on one edge: pymeshlab's subdivision needs an edge-manifold mesh.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(StageError, match="smoothing"):
        smoothing.subdivide(v, f, "loop", 1)
