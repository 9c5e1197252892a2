"""Mesh quality measures: triangle shape, faceting, curvature smoothness, surface distances.

Where pymeshlab computes the same quantity it does so here: the aspect ratio
(its ``inradius/circumradius`` face quality), the edge and boundary-edge counts
(``get_topological_measures``) and the surface distances (``get_hausdorff_distance``). The
dihedral angles (pymeshlab has no per-edge measure) and the mean curvature (pymeshlab's
divides by another vertex area, see :func:`mean_curvature`) stay numpy.
``tests/surface/test_quality_reference.py`` checks every pymeshlab value against an
independent numpy reference.

All functions take numpy ``(n, 3)`` float vertices and ``(m, 3)`` int 0-based faces in one
unit (the workbench uses millimetres); lengths come back in that unit, curvatures in its
inverse, angles in degrees.

Measures
--------
aspect ratio
    ``R / (2 r)`` per triangle (circumradius over twice the inradius): 1 for an
    equilateral triangle, ``(1 + sqrt 2) / 2 = 1.2071`` for a right isosceles one, infinite
    for a degenerate one (zero area). pymeshlab's ``inradius/circumradius`` face quality is
    the reciprocal, ``2 r / R`` (0 for zero area); this module returns ``1 / q``.
dihedral angle
    Angle in degrees between the normals of the two faces sharing an interior edge: 0 on a
    flat region, larger where the surface is faceted. Only edges with exactly two faces
    count; the faces are assumed consistently oriented.
mean curvature
    ``H_i = |L x|_i / 2`` with the cotangent Laplacian
    ``(L x)_i = 1 / (2 A_i) sum_j (cot a_ij + cot b_ij) (x_j - x_i)`` and ``A_i`` the
    barycentric area (a third of the incident triangle areas), on interior vertices only
    (Meyer, Desbrun, Schröder, Barr, "Discrete differential-geometry operators for
    triangulated 2-manifolds", VisMath 2002). Its variation is summarised by the standard
    deviation over vertices and the mean ``|H_i - H_j|`` over edges between interior
    vertices.
surface distance
    Mesh-to-mesh distances sample the source at its vertices, edge midpoints and face
    centroids and measure each sample's point-to-triangle distance to the other surface with
    pymeshlab's ``get_hausdorff_distance`` (the samples handed over as a point cloud, so
    pymeshlab samples nothing itself); the symmetric Hausdorff distance is the larger of the
    two directed maxima. Point-to-surface distances of other points (the fit, the evaluation)
    use :func:`workbench.surface.closest.point_to_surface_mm`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.geometry import edges_with_counts
from workbench.mesh import Mesh

from workbench import _checks


@dataclass(frozen=True, eq=False)
class SurfaceDistance:
    """Distances between two surfaces, in the unit of their vertices.

    hausdorff : float, max(max_a_to_b, max_b_to_a)
    mean_a_to_b, mean_b_to_a : float, mean distance of samples of one mesh to the other
    max_a_to_b, max_b_to_a : float, directed Hausdorff distances
    """

    hausdorff: float
    mean_a_to_b: float
    mean_b_to_a: float
    max_a_to_b: float
    max_b_to_a: float


def mesh_quality(vertices, faces=None) -> dict:
    """Summarise the quality of a triangle mesh as a dict of plain numbers (counts as int).

    Parameters
    ----------
    vertices : (n, 3) float, or a workbench.mesh.Mesh (then ``faces`` None)
        Positions, any unit.
    faces : (m, 3) int
        0-based triangles.

    Returns
    -------
    dict
        ``n_vertices``, ``n_faces``, ``n_edges``, ``n_boundary_edges``,
        ``aspect_mean``, ``aspect_median``, ``aspect_p95``, ``aspect_max`` (R / 2r),
        ``dihedral_mean_deg``, ``dihedral_p95_deg``, ``dihedral_max_deg``,
        ``n_interior_vertices``, ``mean_curvature_mean``, ``mean_curvature_std``,
        ``mean_curvature_edge_diff_mean`` (curvatures in 1 / input unit). Statistics of an
        empty set are NaN.

    Raises
    ------
    ValueError
        If ``vertices`` or ``faces`` is malformed (message names the argument).

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    >>> f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    >>> q = mesh_quality(v, f)
    >>> round(q["aspect_max"], 6), round(q["dihedral_mean_deg"], 4)
    (1.0, 109.4712)
    """
    mesh = Mesh.of(vertices, faces)                               # validated once; edges shared below
    vertices, faces = mesh.vertices, mesh.faces
    ms = _meshset(vertices, faces)
    aspect = _aspect_from(ms)
    topology = ms.get_topological_measures()
    dihedral = dihedral_angles_deg(mesh)
    curvature = mean_curvature(mesh)
    interior = ~np.isnan(curvature)
    edges = mesh.topology.edges
    both = interior[edges[:, 0]] & interior[edges[:, 1]]
    edge_diff = np.abs(curvature[edges[both, 0]] - curvature[edges[both, 1]])
    return {
        "n_vertices": int(len(vertices)),
        "n_faces": int(len(faces)),
        "n_edges": int(topology["edges_number"]),
        "n_boundary_edges": int(topology["boundary_edges"]),
        "aspect_mean": _stat(np.mean, aspect),
        "aspect_median": _stat(np.median, aspect),
        "aspect_p95": _stat(lambda a: np.percentile(a, 95), aspect),
        "aspect_max": _stat(np.max, aspect),
        "dihedral_mean_deg": _stat(np.mean, dihedral),
        "dihedral_p95_deg": _stat(lambda a: np.percentile(a, 95), dihedral),
        "dihedral_max_deg": _stat(np.max, dihedral),
        "n_interior_vertices": int(np.count_nonzero(interior)),
        "mean_curvature_mean": _stat(np.mean, curvature[interior]),
        "mean_curvature_std": _stat(np.std, curvature[interior]),
        "mean_curvature_edge_diff_mean": _stat(np.mean, edge_diff),
    }


def compare(before, after) -> dict:
    """Quality of two meshes side by side, their differences and their surface distance.

    Parameters
    ----------
    before, after : tuple of ((n, 3) float, (m, 3) int)
        ``(vertices, faces)`` of each mesh, in one unit (e.g. a mesh before and after
        subdivision or fairing).

    Returns
    -------
    dict of float (int for the counts)
        ``before.<key>`` and ``after.<key>`` for every key of :func:`mesh_quality`,
        ``delta.<key>`` = after - before, and ``hausdorff``, ``mean_before_to_after``,
        ``mean_after_to_before``, ``max_before_to_after``, ``max_after_to_before`` (input
        unit).

    Raises
    ------
    ValueError
        If either argument is not a (vertices, faces) pair of valid arrays.
    """
    out = {}
    meshes = {}
    for label, mesh in (("before", before), ("after", after)):
        if not isinstance(mesh, (tuple, list)) or len(mesh) != 2:
            raise ValueError(f"{label} must be a (vertices, faces) pair; got {type(mesh).__name__}"
                             + (f" of length {len(mesh)}" if hasattr(mesh, "__len__") else ""))
        meshes[label] = _checks.triangle_mesh(mesh[0], mesh[1], f"{label}[0]", f"{label}[1]")
    qb = mesh_quality(*meshes["before"])
    qa = mesh_quality(*meshes["after"])
    for key in qb:
        out[f"before.{key}"] = qb[key]
        out[f"after.{key}"] = qa[key]
        out[f"delta.{key}"] = qa[key] - qb[key]
    d = surface_distance(*meshes["before"], *meshes["after"])
    out.update({"hausdorff": d.hausdorff, "mean_before_to_after": d.mean_a_to_b,
                "mean_after_to_before": d.mean_b_to_a, "max_before_to_after": d.max_a_to_b,
                "max_after_to_before": d.max_b_to_a})
    return out


def aspect_ratios(vertices, faces=None) -> np.ndarray:
    """Circumradius over twice the inradius of each triangle.

    Parameters
    ----------
    vertices : (n, 3) float, or a workbench.mesh.Mesh (then ``faces`` None)
    faces : (m, 3) int

    Returns
    -------
    (m,) float64
        ``R / (2 r) = a b c (a + b + c) / (16 A^2)`` >= 1; 1 for equilateral, ``inf`` for
        zero-area triangles. Computed as ``1 / q`` from pymeshlab's ``inradius/circumradius``
        face quality ``q = 2 r / R``.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    >>> round(float(aspect_ratios(v, np.array([[0, 1, 2]]))[0]), 6)
    1.207107
    """
    mesh = Mesh.of(vertices, faces)
    return _aspect_from(_meshset(mesh.vertices, mesh.faces))


def dihedral_angles_deg(vertices, faces=None) -> np.ndarray:
    """Angle between the normals of the two faces at each interior edge, in degrees.

    Parameters
    ----------
    vertices : (n, 3) float, or a workbench.mesh.Mesh (then ``faces`` None)
    faces : (m, 3) int
        Consistently oriented triangles.

    Returns
    -------
    (k,) float64
        One value in [0, 180] per edge shared by exactly two faces (0 = flat). Edges
        touching a zero-area face are skipped.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    >>> dihedral_angles_deg(v, np.array([[0, 1, 2], [1, 3, 2]])).tolist()
    [0.0]
    """
    mesh = Mesh.of(vertices, faces)
    normals = mesh.face_normals                                    # (m, 3), NaN if degenerate
    pairs = mesh.topology.interior_edge_face_pairs                          # (k, 2) face indices
    cosang = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]])
    cosang = cosang[np.isfinite(cosang)]
    return np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))


def mean_curvature(vertices, faces=None) -> np.ndarray:
    """Discrete mean curvature ``|L x| / 2`` per vertex (cotangent Laplacian).

    Parameters
    ----------
    vertices : (n, 3) float, or a workbench.mesh.Mesh (then ``faces`` None)
    faces : (m, 3) int

    Returns
    -------
    (n,) float64
        Unsigned mean curvature in 1 / input unit; NaN on boundary vertices, vertices in no
        face, and vertices whose incident area is zero.

    Notes
    -----
    Stays numpy: pymeshlab's ``compute_scalar_by_discrete_curvature_per_vertex`` ("Mean
    Curvature") is the same cotangent formula divided by Meyer's mixed Voronoi area instead of
    the barycentric third used here (its value times mixed / barycentric area matches this one
    to a median 7e-8 relative), so on the 3448-vertex ground-truth face its mean over interior
    vertices is 0.0438 against this 0.0541 1/mm (-19 %), per vertex a median 26 % off; the
    numbers would no longer compare with earlier ``quality.json`` files.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    >>> f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    >>> bool(np.all(np.isfinite(mean_curvature(v, f))))
    True
    """
    import scipy.sparse as sp

    mesh = Mesh.of(vertices, faces)
    vertices, faces = mesh.vertices, mesh.faces
    n = len(vertices)
    tri = vertices[faces]                                           # (m, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)                      # (m,)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = faces[:, (k + 1) % 3], faces[:, (k + 2) % 3], faces[:, k]
        u = vertices[i] - vertices[o]                               # (m, 3), edges at corner o
        w = vertices[j] - vertices[o]
        with np.errstate(divide="ignore", invalid="ignore"):
            cot = np.einsum("ij,ij->i", u, w) / np.linalg.norm(np.cross(u, w), axis=1)
        cot = np.where(np.isfinite(cot), cot, 0.0)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]                              # (cot a + cot b) / 2 per edge
    weights = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                            shape=(n, n))
    lap = weights - sp.diags(np.asarray(weights.sum(axis=1)).ravel())   # (n, n)
    vertex_area = np.zeros(n)
    for k in range(3):
        np.add.at(vertex_area, faces[:, k], area / 3.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        lx = (lap @ vertices) / vertex_area[:, None]                # (n, 3) = 2 H n
    curvature = 0.5 * np.linalg.norm(lx, axis=1)
    edges, counts = mesh.topology.edges, mesh.topology.edge_counts
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[edges[counts != 2].ravel()] = True
    curvature[on_boundary | ~(vertex_area > 0)] = np.nan
    return curvature


def surface_distance(a_vertices, a_faces, b_vertices, b_faces) -> SurfaceDistance:
    """Directed and symmetric (Hausdorff) distances between two triangle surfaces.

    Each mesh is sampled at its vertices, edge midpoints and face centroids, and the
    samples are measured against the other surface (point-to-triangle, pymeshlab's
    ``get_hausdorff_distance``), so the result is exact wherever the farthest point is one of
    those samples (e.g. parallel planes) and a lower bound otherwise.

    Parameters
    ----------
    a_vertices, b_vertices : (n, 3) float
        Same unit and frame.
    a_faces, b_faces : (m, 3) int

    Returns
    -------
    SurfaceDistance

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    >>> round(surface_distance(v, [[0, 1, 2]], v + [0, 0, 2], [[0, 1, 2]]).hausdorff, 5)
    2.0
    """
    a_vertices, a_faces = _checks.triangle_mesh(a_vertices, a_faces, "a_vertices", "a_faces")
    b_vertices, b_faces = _checks.triangle_mesh(b_vertices, b_faces, "b_vertices", "b_faces")
    d_ab = _sample_distances(_samples(a_vertices, a_faces), b_vertices, b_faces)
    d_ba = _sample_distances(_samples(b_vertices, b_faces), a_vertices, a_faces)
    return SurfaceDistance(hausdorff=float(max(d_ab.max(), d_ba.max())),
                           mean_a_to_b=float(d_ab.mean()), mean_b_to_a=float(d_ba.mean()),
                           max_a_to_b=float(d_ab.max()), max_b_to_a=float(d_ba.max()))


def _meshset(vertices: np.ndarray, faces: np.ndarray):
    """A pymeshlab MeshSet holding a copy of one mesh (filters below change its scalars only)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces))
    return ms


def _aspect_from(ms) -> np.ndarray:
    """R / 2r per face of the MeshSet's current mesh; overwrites its per-face scalar."""
    ms.compute_scalar_by_aspect_ratio_per_face(metric="inradius/circumradius")   # q = 2r / R, 0 if degenerate
    q = np.asarray(ms.current_mesh().face_scalar_array(), np.float64)
    with np.errstate(divide="ignore"):
        return 1.0 / q                                                      # 1 / 0 = inf


def _sample_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k,) float64 distance of each point to the surface (vertices, faces), by pymeshlab."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points))                        # 0: the samples
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces))   # 1: the surface
    span = np.ptp(np.vstack([points, vertices]), axis=0)
    # samplenum = every point (fewer subsamples them); maxdist beyond any distance (farther
    # samples are dropped); savesample adds meshes 2 (closest points) and 3 (the samples,
    # distance as vertex scalar, float64: the returned dict's max / mean are float32)
    ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleedge=False,
                              samplefauxedge=False, sampleface=False, samplenum=len(points),
                              maxdist=pymeshlab.PureValue(2.0 * float(np.linalg.norm(span)) + 1.0),
                              savesample=True)
    samples = ms.mesh(ms.mesh_number() - 1)
    d = np.asarray(samples.vertex_scalar_array(), np.float64)
    if samples.vertex_number() != len(points) or not np.array_equal(samples.vertex_matrix(), points):
        raise RuntimeError(f"pymeshlab's samples are not the {len(points)} points given (order or count)")
    return d


def _stat(fn, values: np.ndarray) -> float:
    return float(fn(values)) if len(values) else float("nan")


def _samples(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    edges, _ = edges_with_counts(faces)
    mids = vertices[edges].mean(axis=1)                             # (e, 3)
    centroids = vertices[faces].mean(axis=1)                        # (m, 3)
    used = np.unique(faces)
    return np.vstack([vertices[used], mids, centroids])
