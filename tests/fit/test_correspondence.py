"""The Hungarian step: a known optimal assignment, and the distance gate."""
from __future__ import annotations

import numpy as np

from workbench.fit.correspondence import CorrespondenceConfig, hungarian_correspondence


def test_known_optimal_assignment_beats_greedy():
    # greedy nearest would give vertex 0 -> point 0 (1 mm) and leave vertex 1 with 3.9 mm;
    # the optimum swaps them: 1.9 + 2.1 = 4.0 < 1 + 3.9 = 4.9
    v = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    p = np.array([[1.0, 0, 0], [-1.9, 0, 0], [30, 0, 0]])
    # points: 0 at x=1 (vertex0 1.0, vertex1 2.0), 1 at x=-1.9 (vertex0 1.9, vertex1 4.9)
    c = hungarian_correspondence(v, p, CorrespondenceConfig(gate_mm=6.0))
    pairs = dict(zip(c.vertex_indices.tolist(), c.point_indices.tolist()))
    assert pairs == {0: 1, 1: 0}
    assert c.distances_mm.sum() == np.float64(1.9 + 2.0)


def test_gate_drops_far_pairs():
    v = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    p = np.array([[0.5, 0, 0], [120.0, 0, 0]])
    c = hungarian_correspondence(v, p, CorrespondenceConfig(gate_mm=6.0, candidate_radius_mm=50))
    assert c.vertex_indices.tolist() == [0] and c.point_indices.tolist() == [0]
    assert c.n_gated == 1


def test_each_point_used_once():
    rng = np.random.default_rng(0)
    v = rng.uniform(0, 50, (100, 3))
    p = v[:40] + rng.normal(0, 0.3, (40, 3))
    c = hungarian_correspondence(v, p)
    assert len(set(c.point_indices.tolist())) == len(c.point_indices) == 40
    assert np.mean(c.vertex_indices == c.point_indices) > 0.9


def test_sparse_solution_equals_dense_hungarian():
    # the dense (n, m) problem with far pairs at a prohibitive cost, solved directly
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    rng = np.random.default_rng(5)
    for n, m in ((60, 90), (90, 60)):
        v = rng.uniform(0, 60, (n, 3))
        p = v[rng.integers(0, n, m)] + rng.normal(0, 3, (m, 3))
        cfg = CorrespondenceConfig(gate_mm=6.0, candidate_radius_mm=9.0)
        d = cdist(v, p)
        cost = np.where(d <= cfg.candidate_radius_mm, d, 1e6)
        r, c = linear_sum_assignment(cost)
        keep = cost[r, c] <= cfg.gate_mm
        got = hungarian_correspondence(v, p, cfg)
        assert got.vertex_indices.tolist() == r[keep].tolist()
        assert got.point_indices.tolist() == c[keep].tolist()
        assert got.n_gated == int((~keep).sum())
