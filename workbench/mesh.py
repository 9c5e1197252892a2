"""The triangle mesh type: its arrays validated once, its derived data computed on first use and
kept (normals, areas, edges, edge-face pairs, boundary, adjacency).

A :class:`Mesh` is vertices plus a :class:`Topology` (the faces and what follows from them
alone). :meth:`Mesh.with_vertices` moves the vertices and keeps the topology with its caches, so a
template deformed into a fit, an emotion or a frame of the sender pays for its edges and
adjacency once. The numbers are :mod:`workbench.geometry`'s, bit for bit; the type only stops
them being recomputed and the arrays being re-validated by every function a mesh passes through.

Conventions: ``vertices`` (n, 3) float64 in any one frame and unit; ``faces`` (m, 3) int64,
0-based, counter-clockwise seen from outside. Both are read-only.

Examples
--------
>>> m = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
>>> len(m.edges), m.boundary_vertices.tolist(), round(float(m.face_areas.sum()), 4)
(6, [], 2.366)
>>> moved = m.with_vertices(m.vertices * 2.0)
>>> moved.topology is m.topology, round(float(moved.face_areas.sum()), 4)
(True, 9.4641)
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

from workbench import _checks, geometry

__all__ = ["Mesh", "Topology"]


class Topology:
    """The faces of a mesh of ``n_vertices`` vertices and what follows from them alone."""

    def __init__(self, faces, n_vertices: int):
        _, f = _checks.triangle_mesh(np.zeros((int(n_vertices), 3)), faces)   # the faces' rules
        f = np.array(f, np.int64)                    # our own copy: callers keep theirs
        f.setflags(write=False)
        self.faces = f
        self.n_vertices = int(n_vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def _edges_counts(self) -> tuple[np.ndarray, np.ndarray]:
        e, c = geometry.edges_with_counts(self.faces)
        e.setflags(write=False)
        c.setflags(write=False)
        return e, c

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
        p = geometry.interior_edge_face_pairs(self.faces)
        p.setflags(write=False)
        return p

    @cached_property
    def boundary_vertices(self) -> np.ndarray:
        """(b,) int64 sorted vertices on boundary edges."""
        b = np.unique(self.edges[self.edge_counts == 1])
        b.setflags(write=False)
        return b

    @cached_property
    def vertex_adjacency(self):
        """(n, n) scipy CSR float64, 1.0 where two vertices share an edge (do not modify)."""
        return geometry.vertex_adjacency(self.n_vertices, self.faces)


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
        v.setflags(write=False)
        self.vertices = v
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

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.topology.faces)

    @property
    def edges(self) -> np.ndarray:
        return self.topology.edges

    @property
    def edge_counts(self) -> np.ndarray:
        return self.topology.edge_counts

    @property
    def interior_edge_face_pairs(self) -> np.ndarray:
        return self.topology.interior_edge_face_pairs

    @property
    def boundary_vertices(self) -> np.ndarray:
        return self.topology.boundary_vertices

    @property
    def vertex_adjacency(self):
        return self.topology.vertex_adjacency

    @cached_property
    def _face_cross(self) -> np.ndarray:
        """(m, 3) unnormalised face normals, length twice the area."""
        v, f = self.vertices, self.faces
        return geometry.cross_rows(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float64 triangle areas."""
        a = 0.5 * np.linalg.norm(self._face_cross, axis=1)
        a.setflags(write=False)
        return a

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(m, 3) unit face normals; NaN rows for zero-area faces."""
        n = geometry.face_normals(self.vertices, self.faces, degenerate=np.nan)
        n.setflags(write=False)
        return n

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """(n, 3) unit area-weighted vertex normals (:func:`workbench.geometry.vertex_normals`)."""
        n = geometry.vertex_normals(self.vertices, self.faces)
        n.setflags(write=False)
        return n
