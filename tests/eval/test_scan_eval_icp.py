"""workbench.eval.scan_eval.align_scan_to_mesh: Open3D's trimmed ICP (issue 13).

A known motion of a scan cut from the template is undone, the result does not depend on
Open3D's thread count, and the caller's Open3D thread limit is left as it was.
"""
import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from scipy.spatial.transform import Rotation  # noqa: E402

from workbench.eval import scan_eval  # noqa: E402
from workbench.surface.closest import point_to_surface_mm  # noqa: E402


@pytest.fixture(scope="module")
def face():
    from workbench.template import load_template

    t = load_template("full")
    v, f = np.asarray(t.vertices_mm, float), np.asarray(t.faces)
    rng = np.random.default_rng(0)                                  # random points on the surface,
    w = rng.dirichlet(np.ones(3), 3000)                              # none of them an ICP target point
    pts = np.einsum("kj,kjd->kd", w, v[f[rng.integers(0, len(f), 3000)]])
    scan = pts[np.linalg.norm(pts - v.mean(axis=0), axis=1) < 0.4 * np.ptp(v[:, 0])]
    return v, f, scan


def _moved(scan, deg, shift, scale=1.0):
    R = Rotation.from_euler("xyz", deg, degrees=True).as_matrix()
    c = scan.mean(axis=0)
    return scale * (scan - c) @ R.T + c + shift


def test_rigid_motion_is_undone(face):
    v, f, scan = face
    start = _moved(scan, [2.0, -3.0, 1.5], [1.5, -1.0, 2.0])
    assert np.median(point_to_surface_mm(start, v, f)) > 0.5
    d = point_to_surface_mm(scan_eval.align_scan_to_mesh(start, v, f, with_scale=False), v, f)
    assert np.median(d) < 0.01 and np.percentile(d, 90) < 0.05            # mm; from > 0.5


def test_similarity_recovers_scale(face):
    v, f, scan = face
    start = _moved(scan, [1.0, 2.0, -1.0], [0.5, 0.5, -0.5], scale=1.04)
    moved = scan_eval.align_scan_to_mesh(start, v, f, with_scale=True)
    d = point_to_surface_mm(moved, v, f)
    assert np.median(d) < 0.02
    spread = lambda x: np.linalg.norm(x - x.mean(axis=0), axis=1).mean()  # noqa: E731
    assert spread(moved) / spread(scan) == pytest.approx(1.0, abs=5e-3)


def test_landmark_start_then_rigid(face):
    v, f, scan = face
    idx = np.linspace(0, len(scan) - 1, 5).astype(int)
    start = _moved(scan, [10.0, -12.0, 6.0], [20.0, -15.0, 10.0])            # too far for ICP alone
    moved = scan_eval.align_scan_to_mesh(start, v, f, with_scale=False, init_pairs=(start[idx], scan[idx]))
    assert np.median(point_to_surface_mm(moved, v, f)) < 0.01


def test_result_does_not_depend_on_open3d_threads(face):
    v, f, scan = face
    start = _moved(scan, [2.0, -3.0, 1.5], [1.5, -1.0, 2.0])
    before = o3d.utility.get_max_threads()
    try:
        results = []
        for n in (1, 2, 2):
            o3d.utility.set_max_threads(n)
            results.append(scan_eval.align_scan_to_mesh(start, v, f, with_scale=False))
            assert o3d.utility.get_max_threads() == n                        # the caller's limit restored
    finally:
        o3d.utility.set_max_threads(before)
    assert all(np.array_equal(results[0], r) for r in results[1:])


def test_rejects_bad_scan(face):
    v, f, _ = face
    with pytest.raises(ValueError, match="scan"):
        scan_eval.align_scan_to_mesh(np.zeros((4, 2)), v, f, with_scale=False)
