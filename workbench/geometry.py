"""One answer per geometric question about a triangle mesh, and the Open3D boundary.

Every module asks here for normals, edges, vertex adjacency, the boundary and a similarity fit,
instead of writing its own (before this module there were five vertex-normal, nine edge-list,
three adjacency, two boundary and two Umeyama implementations). Exact point-to-surface queries
are :mod:`workbench.surface.closest` (Open3D's ray-casting scene).

Conventions: ``vertices`` (n, 3) float64 in any one frame and unit; ``faces`` (m, 3) int,
0-based, counter-clockwise seen from outside (outward normals by the right-hand rule).

Open3D: :func:`to_open3d` and :func:`from_open3d` are the only converters; every function of
the public API that takes a mesh accepts an ``open3d.geometry.TriangleMesh`` or ``(V, F)``
arrays through :func:`as_arrays`. Numpy stays inside the stages (faster at our sizes: 468
vertices; a round trip through Open3D to get its vertex normals costs more than computing them).

Examples
--------
>>> tet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
>>> tet_f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
>>> len(edges(tet_f)), boundary_vertices(tet_f).tolist()
(6, [])
>>> boundary_vertices(tet_f[:1]).tolist()
[0, 1, 2]
>>> vertex_normals(tet_v, tet_f)[0].round(3).tolist()
[-0.577, -0.577, -0.577]
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks


__all__ = ["cross_rows", "edges", "edges_with_counts", "interior_edge_face_pairs", "boundary_vertices", "vertex_adjacency",
           "face_normals", "vertex_normals", "Similarity", "umeyama", "as_arrays", "to_open3d", "from_open3d",
           "to_open3d_points", "from_open3d_points"]


# ----------------------------------------------------------------------------- connectivity


def _half_edges(faces: np.ndarray) -> np.ndarray:
    """(3m, 2) int64 directed edges (0,1), (1,2), (2,0) of every face, face-major blocks per corner."""
    f = np.asarray(faces, dtype=np.int64)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges: (e, 2) int64, each row ascending, rows in lexicographic order.

    >>> edges(np.array([[0, 1, 2]])).tolist()
    [[0, 1], [0, 2], [1, 2]]
    """
    return np.unique(np.sort(_half_edges(faces), axis=1), axis=0)


def edges_with_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique sorted edges (e, 2) and how many faces use each (e,): 1 = boundary, 2 = interior."""
    return np.unique(np.sort(_half_edges(faces), axis=1), axis=0, return_counts=True)


def interior_edge_face_pairs(faces: np.ndarray) -> np.ndarray:
    """(k, 2) int64 pairs of faces sharing an edge used by exactly two faces, in edge order."""
    m = len(faces)
    face_of = np.tile(np.arange(m), 3)                              # (3m,)
    _, inverse, counts = np.unique(np.sort(_half_edges(faces), axis=1), axis=0, return_inverse=True,
                                   return_counts=True)
    inverse = inverse.ravel()
    keep = counts[inverse] == 2
    order = np.argsort(inverse[keep], kind="stable")
    return face_of[keep][order].reshape(-1, 2)


def boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Sorted (b,) int64 vertices on boundary edges (edges with one face): the face oval of the template."""
    u, c = edges_with_counts(faces)
    return np.unique(u[c == 1])


def vertex_adjacency(n: int, faces: np.ndarray):
    """(n, n) scipy CSR float64 vertex adjacency: 1.0 where two vertices share an edge."""
    import scipy.sparse as sp

    e = _half_edges(faces)
    A = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), (n, n)).tocsr()
    A.data[:] = 1.0
    return A


# ----------------------------------------------------------------------------- normals


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays; np.cross costs more than the product on small k."""
    return np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])


def face_normals(vertices: np.ndarray, faces: np.ndarray, degenerate: float = 0.0) -> np.ndarray:
    """(m, 3) unit face normals; a zero-area face gets ``degenerate`` (0, or NaN to flag it)."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    fn = cross_rows(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (m, 3), |.| = 2 area
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(length > 0, fn / np.where(length > 0, length, 1.0), degenerate)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals, outward for counter-clockwise faces; zero for unused vertices.

    The same weighting as Open3D's ``compute_vertex_normals`` (sum of unnormalised face normals),
    computed here because the fit calls it in its inner loop.
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    fn = cross_rows(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (m, 3), 2 x area
    idx = f.T.ravel()                                                   # (3m,) corner 0 of every face, then 1, 2
    w = np.tile(fn, (3, 1))                                             # (3m, 3)
    # bincount adds in input order: the same sums, bit for bit, as np.add.at over corners 0, 1, 2, and faster
    n = np.column_stack([np.bincount(idx, weights=w[:, d], minlength=len(v)) for d in range(3)])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def ambient_occlusion(vertices: np.ndarray, faces: np.ndarray, n_rays: int = 64, max_distance_mm: float = 20.0,
                      seed: int = 0) -> np.ndarray:
    """(n,) the unoccluded fraction of each vertex's cosine-weighted hemisphere (1 = open sky).

    Rays from each vertex (lifted 0.01 mm along its normal) in ``n_rays`` cosine-distributed
    directions about the normal (the same directions for every vertex, rotated into its frame),
    tested against the mesh itself with Open3D's ray casting up to ``max_distance_mm``: the light a
    vertex receives from a uniform sky, which is how a viewer lit by an environment alone shades a
    groove. Vertices without a normal (unused) get 1."""
    import open3d as o3d

    v = _checks.as_array(vertices, "vertices", (-1, 3))
    f = _checks.as_array(faces, "faces", (-1, 3), np.int64)
    if not (isinstance(n_rays, int) and n_rays >= 1):
        raise ValueError(f"n_rays must be a positive integer; got {n_rays!r}")
    nrm = vertex_normals(v, f)
    rng = np.random.default_rng(seed)
    u1, u2 = rng.random(n_rays), rng.random(n_rays)
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2                        # Malley's method: cosine-weighted
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1.0 - u1)], 1)       # (r, 3), z = normal
    helper = np.where(np.abs(nrm[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = cross_rows(nrm, helper)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-12)
    t2 = cross_rows(nrm, t1)
    dirs = (local[None, :, 0:1] * t1[:, None] + local[None, :, 1:2] * t2[:, None]
            + local[None, :, 2:3] * nrm[:, None])                 # (n, r, 3)
    orig = np.repeat((v + 0.01 * nrm)[:, None], n_rays, axis=1)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    rays = np.concatenate([orig, dirs], axis=2).reshape(-1, 6).astype(np.float32)
    hit = scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=float(max_distance_mm)).numpy()
    open_frac = 1.0 - hit.reshape(len(v), n_rays).mean(1)
    return np.where(np.linalg.norm(nrm, axis=1) > 0, open_frac, 1.0)


# ----------------------------------------------------------------------------- similarity


@dataclass(frozen=True, eq=False)
class Similarity:
    """A similarity ``x_dst = scale * R @ x_src + t``; in the fit, cam_from_template
    (``x_cam = scale * R @ x_template + t``, the names its methods use).

    R : (3, 3) rotation; t : (3,) in destination units; scale : destination units per source unit
    """

    R: np.ndarray
    t: np.ndarray
    scale: float

    def __post_init__(self):
        _checks.set_readonly(self, "R", (3, 3))
        _checks.set_readonly(self, "t", (3,))
        if not np.isfinite(self.scale) or self.scale <= 0:
            raise ValueError(f"scale must be positive and finite; got {self.scale}")

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) template mm -> (n, 3) camera frame."""
        return self.scale * np.asarray(points, float) @ self.R.T + self.t

    def inverse_apply(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) camera frame -> (n, 3) template mm."""
        return (np.asarray(points, float) - self.t) @ self.R / self.scale

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous cam_from_template."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def rescaled(self, factor: float, about_template: np.ndarray) -> "Similarity":
        """The same pose with the template scaled by ``factor`` about a template-frame point."""
        c = self.apply(np.asarray(about_template, float)[None])[0]
        s = self.scale * factor
        return Similarity(self.R, c - s * self.R @ np.asarray(about_template, float), s)

    def to_json(self) -> dict:
        return {"R": self.R.tolist(), "t": self.t.tolist(), "scale": float(self.scale),
                "matrix": self.matrix().tolist(), "convention": "x_cam = scale * R @ x_template + t"}


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> Similarity:
    """Least-squares similarity (Umeyama 1991) of corresponding (n, 3) point sets; rigid if not ``with_scale``.

    The landmark-weighted alignment of the fit is :func:`workbench.fit.alignment.horn_similarity`
    (Horn's quaternion form with weights and degeneracy checks); this is the evaluation's
    unweighted form used inside ICP.

    >>> a = np.random.default_rng(0).normal(size=(10, 3))
    >>> T = umeyama(a, 2 * a + 1, True)
    >>> round(T.scale, 6), np.allclose(T.t, 1)
    (2.0, True)
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))  # (3, 3) cross-covariance
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(a * a, 1))) if with_scale else 1.0
    return Similarity(R, cd - s * R @ cs, s)


# ----------------------------------------------------------------------------- Open3D boundary


def as_arrays(mesh, faces=None) -> tuple[np.ndarray, np.ndarray]:
    """(V (n, 3) float64, F (m, 3) int64) from an Open3D TriangleMesh, a (V, F) pair or V and F.

    Raises TypeError for anything else and ValueError for wrong shapes or face indices.
    """
    if faces is None:
        if hasattr(mesh, "triangles") and hasattr(mesh, "vertices"):
            return from_open3d(mesh)
        if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
            mesh, faces = mesh
        else:
            raise TypeError(f"mesh must be an open3d.geometry.TriangleMesh or a (vertices, faces) pair; "
                            f"got {type(mesh).__name__}")
    v, f = _checks.triangle_mesh(mesh, faces)                     # the one mesh rule
    return np.array(v), np.array(f)       # copies: Open3D wants writeable arrays, callers keep theirs


def to_open3d(vertices, faces=None, *, vertex_normals_: np.ndarray | None = None, uvs: np.ndarray | None = None,
              triangle_uvs: np.ndarray | None = None, texture_rgb: np.ndarray | None = None,
              vertex_colors_rgb: np.ndarray | None = None):
    """An ``open3d.geometry.TriangleMesh`` from numpy arrays (always a new object).

    vertices : (n, 3) float, or an Open3D mesh / (V, F) pair with ``faces`` omitted
    vertex_normals_ : (n, 3) float, optional; default: :func:`vertex_normals`
    uvs : (n, 2) float per vertex, v down from the top of the texture (``meshes/`` convention),
        expanded to Open3D's per-corner ``triangle_uvs``; or ``triangle_uvs`` (3m, 2) directly
    texture_rgb : (h, w, 3) uint8, becomes ``textures[0]`` (all faces use material 0)
    vertex_colors_rgb : (n, 3) uint8, optional

    Open3D reads ``triangle_uvs`` with v down from the top row of the image, as ``meshes/`` does.
    """
    import open3d as o3d

    v, f = as_arrays(vertices, faces)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    n = vertex_normals(v, f) if vertex_normals_ is None else np.asarray(vertex_normals_, float)
    m.vertex_normals = o3d.utility.Vector3dVector(n)
    if uvs is not None:
        triangle_uvs = np.asarray(uvs, float)[f].reshape(-1, 2)  # (3m, 2) per corner
    if triangle_uvs is not None:
        m.triangle_uvs = o3d.utility.Vector2dVector(np.asarray(triangle_uvs, float))
    if texture_rgb is not None:
        m.textures = [o3d.geometry.Image(np.ascontiguousarray(texture_rgb, dtype=np.uint8))]
        m.triangle_material_ids = o3d.utility.IntVector(np.zeros(len(f), np.int32))
    if vertex_colors_rgb is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(vertex_colors_rgb, float) / 255.0)
    return m


def from_open3d(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(V (n, 3) float64, F (m, 3) int64) copies of an Open3D TriangleMesh's vertices and triangles."""
    return np.asarray(mesh.vertices, dtype=np.float64).copy(), np.asarray(mesh.triangles, dtype=np.int64).copy()


def to_open3d_points(points: np.ndarray, colors_rgb: np.ndarray | None = None):
    """An ``open3d.geometry.PointCloud`` of (n, 3) points with optional (n, 3) uint8 colours."""
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3); got {p.shape}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    if colors_rgb is not None:
        c = np.asarray(colors_rgb)
        if c.shape != p.shape:
            raise ValueError(f"colors_rgb must have shape {p.shape}; got {c.shape}")
        pc.colors = o3d.utility.Vector3dVector(c.astype(np.float64) / 255.0)
    return pc


def from_open3d_points(cloud) -> tuple[np.ndarray, np.ndarray | None]:
    """((n, 3) float64 points, (n, 3) uint8 colours or None) from an Open3D PointCloud."""
    p = np.asarray(cloud.points, dtype=np.float64).copy()
    c = np.round(np.asarray(cloud.colors) * 255.0).astype(np.uint8) if cloud.has_colors() else None
    return p, c
