"""Template vertices <-> sparse 3-D corners by the Hungarian algorithm, with a distance gate.

Paper §2.6. Both point sets are in the template frame (mm). Each template vertex gets at most
one corner and each corner at most one vertex; pairs farther apart than the gate are dropped,
so vertices with no nearby corner get no target.

The assignment is the one of the dense Hungarian problem (far pairs at a prohibitive cost),
solved on the sparse graph of candidate pairs (``scipy.sparse.csgraph``'s LAPJVsp,
``min_weight_full_bipartite_matching``) instead of an (n, m) cost matrix.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching
from scipy.spatial import cKDTree

from workbench import _checks


@dataclass(frozen=True)
class CorrespondenceConfig:
    gate_mm: float = 6.0            # farther pairs are not correspondences (about one mesh edge)
    candidate_radius_mm: float = 12.0  # only corners this close enter a vertex's cost row


@dataclass(frozen=True, eq=False)
class Correspondence:
    """vertex_indices (k,) int64 and point_indices (k,) int64: matched pairs; distances_mm (k,)."""

    vertex_indices: np.ndarray
    point_indices: np.ndarray
    distances_mm: np.ndarray
    n_gated: int

    def __post_init__(self):
        _checks.set_readonly(self, "vertex_indices", (-1,), np.int64)
        _checks.set_readonly(self, "point_indices", (len(self.vertex_indices),), np.int64)
        _checks.set_readonly(self, "distances_mm", (len(self.vertex_indices),))


def hungarian_correspondence(vertices_mm: np.ndarray, points_mm: np.ndarray,
                             config: CorrespondenceConfig = CorrespondenceConfig()) -> Correspondence:
    """One-to-one assignment minimising the summed distance, then gated.

    Parameters
    ----------
    vertices_mm : (n, 3) template vertices, template frame
    points_mm   : (m, 3) sparse corners in the same frame

    Examples
    --------
    >>> v = np.array([[0, 0, 0], [10, 0, 0.0]])
    >>> p = np.array([[9, 0, 0], [1, 0, 0], [50, 0, 0.0]])
    >>> c = hungarian_correspondence(v, p)
    >>> c.vertex_indices.tolist(), c.point_indices.tolist()
    ([0, 1], [1, 0])
    """
    V = _checks.as_array(vertices_mm, "vertices_mm", (-1, 3))
    P = _checks.as_array(points_mm, "points_mm", (-1, 3))
    if len(V) == 0 or len(P) == 0:
        return Correspondence(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 0)
    big = 1e6
    # candidates: pairs closer than candidate_radius_mm; the others cost `big`. Every sum of
    # real distances is far below `big`, so the optimum is the largest candidate matching of
    # least total distance. It is solved on the sparse candidate graph: each vertex (or each
    # corner, whichever side is smaller) gets a private dummy partner at cost `big`, so that
    # a matching of the whole smaller side exists, as it does in the dense (n, m) problem.
    near = cKDTree(V).sparse_distance_matrix(cKDTree(P), config.candidate_radius_mm, output_type="ndarray")
    rows, cols = near["i"].astype(np.int64), near["j"].astype(np.int64)
    n, m = len(V), len(P)
    n_assigned = min(n, m)  # the dense assignment pairs this many
    if len(rows) == 0:
        return Correspondence(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), n_assigned)
    d = np.linalg.norm(V[rows] - P[cols], axis=1)
    k = np.arange(n_assigned)
    if n <= m:  # dummy corner m + i for vertex i
        rr, cc, shape = np.r_[rows, k], np.r_[cols, m + k], (n, m + n)
    else:  # dummy vertex n + j for corner j
        rr, cc, shape = np.r_[rows, n + k], np.r_[cols, k], (n + m, m)
    # + 1: a zero distance must stay an edge of the sparse graph (a constant per real edge
    # does not change which largest matching is cheapest)
    w = np.r_[d + 1.0, np.full(n_assigned, big)]
    r, c = min_weight_full_bipartite_matching(csr_matrix((w, (rr, cc)), shape=shape))
    real = (r < n) & (c < m)
    r, c = r[real], c[real]
    order = np.argsort(r)
    r, c = r[order], c[order]
    dist = np.linalg.norm(V[r] - P[c], axis=1)
    keep = dist <= config.gate_mm
    # pairs the dense assignment makes beyond the gate (or at `big`) are counted as gated
    return Correspondence(r[keep].astype(np.int64), c[keep].astype(np.int64), dist[keep], n_assigned - int(keep.sum()))
