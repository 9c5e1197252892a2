"""The triangle mesh type: its arrays validated once, its derived data computed on first use and
kept (face normals; edges, edge counts, edge-face pairs, boundary).

A :class:`Mesh` is vertices plus a :class:`Topology` (the faces and what follows from them
alone). :meth:`Mesh.with_vertices` moves the vertices and keeps the topology with its caches, so a
deformed template pays for its edges once. The numbers are :mod:`workbench.geometry`'s, bit for
bit; the type only stops them being recomputed and the arrays being re-validated by every
function a mesh passes through (:mod:`workbench.surface.quality`; the Template's topology).

Conventions: ``vertices`` (n, 3) float64 in any one frame and unit; ``faces`` (m, 3) int64,
0-based, counter-clockwise seen from outside. Both are read-only.

Examples
--------
>>> m = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
>>> len(m.topology.edges), m.topology.boundary_vertices.tolist(), len(m.topology.interior_edge_face_pairs)
(6, [], 6)
>>> moved = m.with_vertices(m.vertices * 2.0)
>>> moved.topology is m.topology, moved.face_normals[3].round(3).tolist()
(True, [0.577, 0.577, 0.577])
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

from workbench import _checks, geometry

__all__ = ["Mesh", "Topology"]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Topology:
    """The faces of a mesh of ``n_vertices`` vertices and what follows from them alone."""

    def __init__(self, faces, n_vertices: int):
        self.faces = _readonly(np.array(_checks.face_indices(faces, int(n_vertices))))   # our own copy
        self.n_vertices = int(n_vertices)

    @cached_property
    def _edges_counts(self) -> tuple[np.ndarray, np.ndarray]:
        e, c = geometry.edges_with_counts(self.faces)
        return _readonly(e), _readonly(c)

    @property
    def edges(self) -> np.ndarray:
        """(e, 2) int64 unique undirected edges, rows ascending, lexicographic order."""
        return self._edges_counts[0]

    @property
    def edge_counts(self) -> np.ndarray:
        """(e,) how many faces use each edge: 1 = boundary, 2 = interior."""
        return self._edges_counts[1]

    @cached_property
    def interior_edge_face_pairs(self) -> np.ndarray:
        """(k, 2) int64 pairs of faces sharing an edge used by exactly two faces, in edge order."""
        return _readonly(geometry.interior_edge_face_pairs(self.faces))

    @cached_property
    def boundary_vertices(self) -> np.ndarray:
        """(b,) int64 sorted vertices on boundary edges."""
        return _readonly(np.unique(self.edges[self.edge_counts == 1]))


class Mesh:
    """A triangle mesh: ``vertices`` (n, 3) float64 and ``faces`` (m, 3) int64, validated once.

    ``faces`` may be given as a :class:`Topology` of ``n`` vertices (shared, caches and all).
    """

    def __init__(self, vertices, faces):
        v = np.array(_checks.as_array(vertices, "vertices", (-1, 3)), np.float64)
        if isinstance(faces, Topology):
            if faces.n_vertices != len(v):
                raise ValueError(f"vertices must be ({faces.n_vertices}, 3) for this topology; got {v.shape}")
            topo = faces
        else:
            topo = Topology(faces, len(v))
        self.vertices = _readonly(v)
        self.topology = topo

    @classmethod
    def of(cls, mesh, faces=None) -> "Mesh":
        """A Mesh from a Mesh (itself), an ``open3d.geometry.TriangleMesh``, a (V, F) pair or V and F."""
        if faces is None:
            if isinstance(mesh, Mesh):
                return mesh
            if hasattr(mesh, "triangles") and hasattr(mesh, "vertices"):
                return cls(*geometry.from_open3d(mesh))
            if not (isinstance(mesh, (tuple, list)) and len(mesh) == 2):
                raise TypeError(f"mesh must be a Mesh, an open3d.geometry.TriangleMesh or a (vertices, faces) "
                                f"pair; got {type(mesh).__name__}")
            mesh, faces = mesh
        return cls(mesh, faces)

    def with_vertices(self, vertices) -> "Mesh":
        """The same connectivity (and its caches) with other vertices."""
        return Mesh(vertices, self.topology)

    @property
    def faces(self) -> np.ndarray:
        return self.topology.faces

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(m, 3) unit face normals; NaN rows for zero-area faces."""
        return _readonly(geometry.face_normals(self.vertices, self.faces, degenerate=np.nan))
