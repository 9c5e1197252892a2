"""Mesh subdivision and fairing through pymeshlab, keeping morph-target correspondence.

Several frames of one face (the neutral template and its emotion frames) share one
``faces`` array and differ only in vertex positions. After subdivision they must still
share one ``faces`` array and vertex numbering, or they stop being morph targets. This
module subdivides every frame with pymeshlab and then *checks* that promise instead of
assuming it:

1. Every filter runs with ``threshold=pymeshlab.PercentageValue(0)``. The default threshold
   (1 % of the bounding-box diagonal) splits only long edges, so the connectivity would
   depend on the geometry (PyMeshLab issue 388).
2. ``vertices`` are first subdivided one iteration per call, and each output is checked
   to be the complete 1-to-4 split of its input: ``V' = V + E`` and ``F' = 4 F``, original vertex ``i`` still at
   index ``i``, and every new vertex adjacent to exactly the two ends of one input edge.
   This gives each new vertex its parent edge, which is how per-vertex UVs are carried
   (midpoint rule). The positions then come from one call with all iterations (LS3 carries
   its fitted normals across iterations, so chained single calls give other positions);
   its face array must equal the chained one.
3. Every frame must come out with a face array identical to that of ``vertices``.

What was found (pymeshlab 2025.7.post1, canonical face, 468 vertices): with threshold 0,
Loop, LS3 Loop and Butterfly keep vertex order (originals first, then one vertex per edge)
and give identical face arrays for differently deformed frames over 1-3 iterations; no
vertex merging was seen. The connectivity does change when a frame has a zero-length edge
(two vertices at one position, e.g. lips pressed together): pymeshlab does not split that
edge, so that frame gets fewer vertices. Step 3 catches this and the frame is re-derived on
the shared connectivity:

* ``"loop"`` and ``"butterfly"`` are linear in the positions once the connectivity is
  fixed (checked to 1e-14), so ``P(x) = P(x0) + (P(x0 + t (x - x0)) - P(x0)) / t`` for the
  first ``t`` in (1/2, 1/4, ...) whose run has the shared connectivity. This is exact.
* ``"ls3loop"`` is not linear (it fits local spheres to normals). The degenerate frame is
  nudged by a fixed pseudo-random field of size ``1e-6`` of the bounding-box diagonal and
  subdivided. This is approximate: normals are ill-conditioned at a collapsed edge, and
  on the canonical face (cm) the result differed from that of a frame 1e-7 away by 0.03
  near the collapsed edge. Prefer ``"loop"`` for frames that can touch themselves.

If ``vertices`` itself is degenerate or the mesh is not edge-manifold, ``StageError``
says which check failed.

References
----------
C. Loop, "Smooth subdivision surfaces based on triangles", MSc thesis, Utah, 1987.
N. Dyn, D. Levin, J. Gregory, "A butterfly subdivision scheme for surface interpolation
with tension control", ACM TOG 9(2), 1990.
S. Boyé, G. Guennebaud, C. Schlick, "Least squares subdivision surfaces", CGF 29(7), 2010.
G. Taubin, "A signal processing approach to fair surface design", SIGGRAPH 1995.
J. Vollmer, R. Mencl, H. Müller, "Improved Laplacian smoothing of noisy surface meshes",
CGF 18(3), 1999.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.geometry import edges as mesh_edges

from workbench import _checks
from workbench.types import StageError

METHODS = ("loop", "ls3loop", "butterfly")
"""Subdivision schemes accepted by :func:`subdivide`."""

FAIRING_METHODS = ("taubin", "hclaplacian")
"""Fairing (smoothing) filters accepted by :func:`fair` and ``subdivide(fairing=...)``."""

_FILTERS = {
    "loop": "meshing_surface_subdivision_loop",
    "ls3loop": "meshing_surface_subdivision_ls3_loop",
    "butterfly": "meshing_surface_subdivision_butterfly",
}
_LINEAR = ("loop", "butterfly")       # positions are a fixed linear map once connectivity is fixed
_MAX_ITERATIONS = 3                   # 4**3 = 64x the faces; more is never needed for a face
_NUDGE_REL = 1e-6                     # ls3loop fallback: nudge size / bounding-box diagonal


@dataclass(frozen=True, eq=False)
class SubdivisionResult:
    """A subdivided mesh and its frames, all on one connectivity.

    vertices   : (n', 3) float64, same unit and frame as the input vertices
    faces      : (m', 3) int64, 0-based, shared by ``vertices`` and every frame
    uvs        : (n', 2) float64 or None, per-vertex texture coordinates (midpoint rule)
    frames     : tuple of (n', 3) float64, the input frames subdivided, in input order
    method     : str, one of ``METHODS``
    iterations : int, number of 1-to-4 splits applied
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None
    frames: tuple
    method: str
    iterations: int

    def __post_init__(self):
        n = len(self.vertices)
        _checks.set_readonly(self, "vertices", shape=(-1, 3), dtype=np.float64)
        _checks.set_readonly(self, "faces", shape=(-1, 3), dtype=np.int64)
        if self.uvs is not None:
            _checks.set_readonly(self, "uvs", shape=(n, 2), dtype=np.float64)
        object.__setattr__(self, "frames", tuple(
            _checks.as_array(f, f"frames[{k}]", (n, 3)) for k, f in enumerate(self.frames)))


@dataclass(frozen=True, eq=False)
class FairingResult:
    """A faired mesh and its frames; connectivity is unchanged.

    vertices : (n, 3) float64, same unit and frame as the input
    faces    : (m, 3) int64, the input faces
    frames   : tuple of (n, 3) float64, each input frame faired the same way
    method   : str, one of ``FAIRING_METHODS``
    steps    : int, smoothing steps applied
    """

    vertices: np.ndarray
    faces: np.ndarray
    frames: tuple
    method: str
    steps: int

    def __post_init__(self):
        n = len(self.vertices)
        _checks.set_readonly(self, "vertices", shape=(-1, 3), dtype=np.float64)
        _checks.set_readonly(self, "faces", shape=(-1, 3), dtype=np.int64)
        object.__setattr__(self, "frames", tuple(
            _checks.as_array(f, f"frames[{k}]", (n, 3)) for k, f in enumerate(self.frames)))


def check_triangle_mesh(vertices, faces, vertices_name: str = "vertices",
                        faces_name: str = "faces") -> tuple[np.ndarray, np.ndarray]:
    """Validate a triangle mesh and return it as (float64, int64) read-only arrays.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int, 0-based indices into ``vertices``
    vertices_name, faces_name : str
        Argument names used in error messages.

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Raises
    ------
    ValueError
        If a shape is wrong, ``faces`` is not integer, is empty, or holds an index outside
        ``[0, n)``.
    """
    return _checks.triangle_mesh(vertices, faces, vertices_name, faces_name)


def subdivide(vertices, faces, method: str = "loop", iterations: int = 1, *, uvs=None,
              frames=None, fairing: str | None = None, fairing_steps: int = 10
              ) -> SubdivisionResult:
    """Subdivide a triangle mesh and its frames with pymeshlab on one shared connectivity.

    Every edge is split in every iteration (threshold 0), so the result has ``V + E``
    vertices and ``4 F`` faces per iteration whatever the geometry; see the module
    docstring for the checks and the fallback for degenerate frames.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions, any unit and frame (the workbench uses millimetres); kept in the output.
    faces : (m, 3) int
        0-based triangles; the mesh must be edge-manifold.
    method : str
        ``"loop"`` (approximating, Loop 1987), ``"ls3loop"`` (approximating, least-squares
        Loop, Boyé et al. 2010) or ``"butterfly"`` (interpolating: original vertices keep
        their index and position, Dyn et al. 1990).
    iterations : int
        Number of 1-to-4 splits, 1 to 3.
    uvs : (n, 2) float, optional
        Per-vertex texture coordinates; each new vertex gets the mean of its parent edge's
        ends and original vertices keep theirs (exact for the piecewise-linear texture map).
    frames : sequence of (n, 3) float, optional
        Other positions of the same mesh (emotion frames); each is subdivided with the same
        scheme and comes back on the same ``faces``.
    fairing : str, optional
        If given, one of ``FAIRING_METHODS``, applied with :func:`fair` after subdivision
        to the vertices and every frame.
    fairing_steps : int
        Steps for ``fairing``.

    Returns
    -------
    SubdivisionResult

    Raises
    ------
    ValueError
        On an unknown ``method`` or ``fairing``, ``iterations`` outside 1-3, or malformed
        arrays (the message names the argument).
    StageError
        If pymeshlab's output on ``vertices`` is not the complete 1-to-4 split (non-manifold
        mesh, zero-length edges), or a frame cannot be put on the shared connectivity.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> r = subdivide(v, f, "butterfly", 1, frames=[2 * v])
    >>> r.vertices.shape, r.faces.shape, len(r.frames)
    ((10, 3), (16, 3), 1)
    >>> bool(np.allclose(r.vertices[:4], v))
    True
    """
    import pymeshlab

    _checks.check_choice(method, "method", METHODS)
    if fairing is not None:
        _checks.check_choice(fairing, "fairing", FAIRING_METHODS)
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) \
            or not 1 <= iterations <= _MAX_ITERATIONS:
        raise ValueError(f"iterations must be an int in [1, {_MAX_ITERATIONS}]; got {iterations!r}")
    vertices, faces = check_triangle_mesh(vertices, faces)
    n = len(vertices)
    if uvs is not None:
        uvs = _checks.as_array(uvs, "uvs", (n, 2))
    frames = [] if frames is None else [
        _checks.as_array(f, f"frames[{k}]", (n, 3)) for k, f in enumerate(frames)]

    # Connectivity: one iteration at a time on `vertices`, checking each is the full split.
    cur_faces, cur_verts, cur_uvs = faces, vertices, uvs
    for it in range(int(iterations)):
        new_verts, new_faces = _run_filter(pymeshlab, method, cur_verts, cur_faces, 1)
        parents = _split_parents(cur_faces, len(cur_verts), new_verts, new_faces)
        if parents is None:
            raise StageError("smoothing", (
                f"{method} iteration {it + 1}: pymeshlab output ({len(new_verts)} vertices, "
                f"{len(new_faces)} faces) is not the complete 1-to-4 split of {len(cur_verts)} "
                f"vertices / {len(cur_faces)} faces; the mesh needs to be edge-manifold with no "
                "zero-length edges"))
        if cur_uvs is not None:
            # (n', 2): originals keep their UV, edge vertices take the midpoint of the parents
            cur_uvs = np.vstack([cur_uvs, cur_uvs[parents].mean(axis=1)])
        cur_verts, cur_faces = new_verts, new_faces

    # Positions: all iterations in one call, as the filter means them (LS3 carries its
    # fitted normals from one iteration to the next, so chaining single calls differs).
    base_out, base_faces = _run_filter(pymeshlab, method, vertices, faces, int(iterations))
    if not np.array_equal(base_faces, cur_faces):
        raise StageError("smoothing", (
            f"{method} x{iterations}: one call gave {len(base_out)} vertices / {len(base_faces)} "
            f"faces, unlike {len(cur_verts)} / {len(cur_faces)} from single iterations"))
    cur_verts = base_out
    cur_frames = [_frame_on_connectivity(pymeshlab, method, vertices, base_out, frame, faces,
                                         cur_faces, k, int(iterations))
                  for k, frame in enumerate(frames)]

    if fairing is not None:
        faired = fair(cur_verts, cur_faces, fairing, fairing_steps, frames=cur_frames)
        cur_verts, cur_frames = faired.vertices, list(faired.frames)
    return SubdivisionResult(vertices=cur_verts, faces=cur_faces, uvs=cur_uvs,
                             frames=tuple(cur_frames), method=method, iterations=int(iterations))


def fair(vertices, faces, method: str = "taubin", steps: int = 10, *, frames=None,
         lambda_: float = 0.5, mu: float = -0.53) -> FairingResult:
    """Fair (smooth) a mesh and its frames with pymeshlab; connectivity is unchanged.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions, any unit and frame.
    faces : (m, 3) int
        0-based triangles.
    method : str
        ``"taubin"`` (lambda/mu low-pass, little shrinkage; Taubin 1995) or
        ``"hclaplacian"`` (Laplacian with back-projection towards the input; Vollmer et al.
        1999, one pass per step).
    steps : int
        Smoothing steps, >= 1.
    frames : sequence of (n, 3) float, optional
        Other positions of the same mesh, each faired the same way.
    lambda_, mu : float
        Taubin's shrink and inflate factors (pymeshlab defaults); ``mu < -lambda_ < 0``.

    Returns
    -------
    FairingResult

    Raises
    ------
    ValueError
        On an unknown ``method``, ``steps < 1`` or malformed arrays.
    StageError
        If pymeshlab changes the number of vertices or the faces.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> fair(v, f, "taubin", 2).vertices.shape
    (4, 3)
    """
    import pymeshlab

    _checks.check_choice(method, "method", FAIRING_METHODS)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an int >= 1; got {steps!r}")
    vertices, faces = check_triangle_mesh(vertices, faces)
    frames = [] if frames is None else [
        _checks.as_array(f, f"frames[{k}]", (len(vertices), 3)) for k, f in enumerate(frames)]
    out = []
    for k, positions in enumerate([vertices, *frames]):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=positions, face_matrix=faces))
        if method == "taubin":
            ms.apply_coord_taubin_smoothing(lambda_=float(lambda_), mu=float(mu),
                                            stepsmoothnum=int(steps))
        else:
            for _ in range(int(steps)):
                ms.apply_coord_hc_laplacian_smoothing()
        mesh = ms.current_mesh()
        v, f = mesh.vertex_matrix(), mesh.face_matrix()
        if len(v) != len(vertices) or not np.array_equal(f, faces):
            what = "vertices" if k == 0 else f"frames[{k - 1}]"
            raise StageError("smoothing", f"{method} on {what} changed the mesh: "
                             f"{len(vertices)} -> {len(v)} vertices, faces equal: "
                             f"{np.array_equal(f, faces)}")
        out.append(np.array(v, dtype=np.float64))
    return FairingResult(vertices=out[0], faces=faces, frames=tuple(out[1:]), method=method,
                         steps=int(steps))


def _run_filter(pymeshlab, method: str, positions: np.ndarray, faces: np.ndarray,
                iterations: int):
    """Run a pymeshlab subdivision filter splitting every edge; returns (vertices, faces)."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=positions, face_matrix=faces))
    kwargs = dict(iterations=int(iterations), threshold=pymeshlab.PercentageValue(0))
    if method == "loop":
        kwargs["loopweight"] = "Loop"
    try:
        getattr(ms, _FILTERS[method])(**kwargs)
    except pymeshlab.PyMeshLabException as exc:                     # e.g. non-manifold edges
        raise StageError("smoothing", f"pymeshlab {_FILTERS[method]} failed on "
                         f"{len(positions)} vertices / {len(faces)} faces: {exc}") from exc
    mesh = ms.current_mesh()
    return (np.array(mesh.vertex_matrix(), dtype=np.float64),
            np.array(mesh.face_matrix(), dtype=np.int64))


def _split_parents(faces: np.ndarray, n: int, new_verts: np.ndarray, new_faces: np.ndarray):
    """Parent edge of each new vertex if ``new_faces`` is the full 1-to-4 split of ``faces``.

    Returns (e, 2) int64 (row ``j`` = the two input vertices of output vertex ``n + j``),
    or None if the output is anything else (vertices merged, reordered, edges unsplit).
    """
    edges = mesh_edges(faces)
    if len(new_verts) != n + len(edges) or len(new_faces) != 4 * len(faces):
        return None
    # Old-vertex neighbours of each new vertex: exactly its parent edge's two ends.
    e_new = mesh_edges(new_faces)
    mixed = e_new[(e_new[:, 0] < n) & (e_new[:, 1] >= n)]          # (2e, 2) if a clean split
    if len(mixed) != 2 * len(edges):
        return None
    order = np.lexsort((mixed[:, 0], mixed[:, 1]))
    mixed = mixed[order]
    new_ids = mixed[:, 1].reshape(-1, 2)
    if not (np.array_equal(new_ids[:, 0], new_ids[:, 1])
            and np.array_equal(new_ids[:, 0], np.arange(n, n + len(edges)))):
        return None
    parents = mixed[:, 0].reshape(-1, 2)                            # (e, 2), sorted per row
    # The parents must be exactly the input edges, once each.
    if not np.array_equal(np.unique(parents, axis=0), edges) or \
            len(np.unique(parents, axis=0)) != len(parents):
        return None
    # And the faces must be the canonical split (same triangles as sets of vertices).
    edge_id = {(int(a), int(b)): n + j for j, (a, b) in enumerate(parents)}

    def mid(a, b):
        return edge_id[(a, b) if a < b else (b, a)]

    canonical = []
    for a, b, c in faces.tolist():
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        canonical += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    want = np.unique(np.sort(np.array(canonical), axis=1), axis=0)
    got = np.unique(np.sort(new_faces, axis=1), axis=0)
    if not np.array_equal(want, got):
        return None
    return parents


def _frame_on_connectivity(pymeshlab, method, base_in, base_out, frame, faces, shared_faces,
                           k: int, iterations: int) -> np.ndarray:
    """Subdivide one frame and return its positions on ``shared_faces`` (see module doc)."""
    out_v, out_f = _run_filter(pymeshlab, method, frame, faces, iterations)
    if np.array_equal(out_f, shared_faces):
        return out_v
    if method in _LINEAR:
        delta = frame - base_in                                     # (n, 3)
        for t in (0.5, 0.25, 0.125, 0.0625):
            tv, tf = _run_filter(pymeshlab, method, base_in + t * delta, faces, iterations)
            if np.array_equal(tf, shared_faces):
                return base_out + (tv - base_out) / t
    else:
        diag = float(np.linalg.norm(np.ptp(frame, axis=0))) or 1.0
        nudge = np.random.default_rng(12345).standard_normal(frame.shape)   # fixed, (n, 3)
        nudge *= _NUDGE_REL * diag / np.linalg.norm(nudge, axis=1, keepdims=True).clip(1e-12)
        for scale in (1.0, 10.0, 100.0):
            tv, tf = _run_filter(pymeshlab, method, frame + scale * nudge, faces, iterations)
            if np.array_equal(tf, shared_faces):
                return tv
    raise StageError("smoothing", (
        f"{method} x{iterations}: frames[{k}] gave {len(out_v)} vertices / {len(out_f)} "
        f"faces instead of the shared {len(base_out)} / {len(shared_faces)}, and re-deriving "
        "it on the shared connectivity failed"))
