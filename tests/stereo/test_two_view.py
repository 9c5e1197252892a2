"""Tests of workbench.stereo.two_view and pipelines/stereo.py."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import io
from workbench.stereo import depth, epipolar, matching
from workbench.stereo import two_view as stereo
from workbench.types import StageError

REPO = Path(__file__).resolve().parents[2]
DEV = REPO.parent / "shared" / "data" / "stereo_dev"
needs_dev = pytest.mark.skipif(not DEV.is_dir(), reason=f"dev data not found at {DEV} (repo_root.parent/'shared')")
K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])


def test_depth_of_one_disparity():
    # f = 1000 px, B = 100 mm, d = 150 px -> Z = 666.67 mm; X = Z (420 - 320) / f; Y = 0
    g = depth.TwoViewGeometry(K, K, np.eye(3), np.array([-100.0, 0, 0]), "parallel", True)
    X = depth.triangulate(g, np.array([[420.0, 240.0]]), np.array([[270.0, 240.0]]))
    assert np.allclose(X, [[66.6667, 0.0, 666.6667]], atol=1e-3)


def test_triangulate_rejects_shapes():
    g = depth.TwoViewGeometry(K, K, np.eye(3), np.array([-100.0, 0, 0]), "parallel", True)
    with pytest.raises(ValueError, match="uv_right_px must have shape"):
        depth.triangulate(g, np.zeros((3, 2)), np.zeros((2, 2)))


def _face_points(n=400, seed=0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-70, 70, n), rng.uniform(-90, 90, n)
    z = 650 - 60 * np.exp(-(x ** 2 + y ** 2) / (2 * 50 ** 2)) + 10 * np.sin(x / 20)
    return np.c_[x, y, z]


def _project(X, K_, R, t):
    x = (X @ R.T + t) @ K_.T
    return x[:, :2] / x[:, 2:]


def test_general_round_trip_recovers_motion():
    X = _face_points()
    K_r = K.copy()
    K_r[0, 0] = K_r[1, 1] = 1030.0
    K_r[0, 2] += 4
    R = Rotation.from_euler("xyz", [1.0, -17.0, 0.5], degrees=True).as_matrix()
    t = np.array([-186.0, 1.1, 25.0])
    uv_l, uv_r = _project(X, K, np.eye(3), np.zeros(3)), _project(X, K_r, R, t)
    ver = epipolar.verify_matches(uv_l, uv_r, False)
    R_e, t_e, _ = depth.pose_from_F(ver.F, K, K_r, uv_l, uv_r)
    R_e, t_e, _ = depth.refine_pose(R_e, t_e, K, K_r, uv_l, uv_r)
    rot_err = np.degrees(Rotation.from_matrix(R_e @ R.T).magnitude())
    t_err = np.degrees(np.arccos(np.clip(t_e @ t / np.linalg.norm(t), -1, 1)))
    assert rot_err < 0.5 and t_err < 1.0
    g = depth.TwoViewGeometry(K, K_r, R_e, t_e, "general", False)
    Xe = depth.triangulate(g, uv_l, uv_r) * np.linalg.norm(t)
    assert np.median(np.linalg.norm(Xe - X, axis=1)) < 0.5
    # the paper's closed form agrees with linear triangulation on exact data
    assert np.allclose(depth.depth_paper(g, uv_l, uv_r), Xe / np.linalg.norm(t), rtol=1e-6)


def _capture(left, right, rig="parallel"):
    calib = io.Calibration((left.shape[1], left.shape[0]), K, K, np.zeros(5), np.zeros(5), rig,
                           np.eye(3) if rig == "parallel" else None,
                           np.array([-100.0, 0, 0]) if rig == "parallel" else None, 100.0 if rig == "parallel" else None)
    return io.Capture(Path("."), left, right, calib, np.zeros((5, 2)), np.zeros((5, 2)))


def test_rejects_images_of_different_sizes():
    cap = _capture(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8))
    object.__setattr__(cap, "right_rgb", np.zeros((40, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="one size"):
        stereo.reconstruct_sparse(cap)


def _noisy_wall(seed, shape=(240, 320, 3)):
    """A blue wall with sensor noise: two of them are two different views of no face."""
    rng = np.random.default_rng(seed)
    return np.clip(np.array([60, 90, 160]) + rng.normal(0, 2, shape), 0, 255).astype(np.uint8)


def _frontal_clicks(width, height, px_per_mm=1.55):
    """The template's five key points seen frontally, centred: plausible clicks."""
    from workbench.template import load_template

    X = load_template("full").key_point_array(io.KEY_POINT_NAMES)
    uv = X[:, :2] * [px_per_mm, -px_per_mm]
    return uv - uv.mean(0) + [width / 2, height / 2]


def test_rejects_no_skin():
    cap = _capture(_noisy_wall(1), _noisy_wall(2))
    lm = _frontal_clicks(320, 240)
    object.__setattr__(cap, "landmarks_left_px", lm)
    object.__setattr__(cap, "landmarks_right_px", lm - [20, 0])
    with pytest.raises(StageError, match="skin"):
        stereo.reconstruct_sparse(cap)


def test_rejects_clicks_that_fit_no_face():
    cap = _capture(_noisy_wall(1), _noisy_wall(2))
    lm = _frontal_clicks(320, 240)
    object.__setattr__(cap, "landmarks_left_px", lm[[2, 1, 0, 4, 3]])  # names mixed up
    object.__setattr__(cap, "landmarks_right_px", lm - [20, 0])
    with pytest.raises(StageError, match="do not fit a face"):
        stereo.reconstruct_sparse(cap)


@needs_dev
@pytest.mark.parametrize("subject,matcher", [("subject_01", "svd"), ("subject_02", "relaxation")])
def test_dev_smoke(subject, matcher):
    from workbench.eval import evaluation

    cap = io.read_capture(DEV / subject)
    res = stereo.reconstruct_sparse(cap, stereo.StereoConfig(matching=matching.MatchingConfig(method=matcher)))
    assert len(res.points_cam) >= 200 and res.metric == (cap.calib.rig == "parallel")
    assert res.colors_rgb.shape == (len(res.points_cam), 3)
    m = evaluation.stereo_metrics(evaluation.read_ground_truth(DEV / subject), res)
    assert m["frac_within_px"] > 0.85


@needs_dev
def test_pipeline_outputs_and_failure(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO / "pipelines" / "stereo.py"), str(DEV / "subject_01"), "--out", str(out),
           "--matcher", "relaxation"]
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    assert {p.name for p in out.iterdir()} == {"sparse.ply", "matches.json", "stereo.json", "fig2_skin.png",
                                               "fig3_matches.png", "disparity_hist.png", "report.html"}
    page = (out / "report.html").read_text()
    assert 'src="fig2_skin.png"' in page and 'src="fig3_matches.png"' in page
    # a capture with no face: non-zero exit, message, nothing written
    bad = tmp_path / "bad"
    cap = _capture(_noisy_wall(1), _noisy_wall(2))
    io.write_capture(bad, cap.left_rgb, cap.right_rgb, cap.calib, _frontal_clicks(320, 240), _frontal_clicks(320, 240) - [20, 0])
    out2 = tmp_path / "out2"
    r = subprocess.run([sys.executable, str(REPO / "pipelines" / "stereo.py"), str(bad), "--out", str(out2)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "left.png: no skin" in r.stderr and "Traceback" not in r.stderr
    assert [p.name for p in out2.iterdir()] == ["error.json"]   # the reason only, no results
    assert json.loads((out2 / "error.json").read_text())["stage"] == "segmentation"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@needs_dev
@pytest.mark.parametrize("matcher", ["relaxation", "svd"])
def test_dev_targets_of_both_matchers(matcher):
    """Issue 3's targets, medians over the dev captures: >= 400 verified matches, >= 98 % of them
    within 1.5 px of the true correspondence (measured: relaxation 558 and 99.7 %, svd 472 and
    98.7 %)."""
    from workbench.eval import evaluation

    n, frac = [], []
    for subject in sorted(p for p in DEV.iterdir() if (p / "capture").is_dir()):
        res = stereo.reconstruct_sparse(io.read_capture(subject),
                                        stereo.StereoConfig(matching=matching.MatchingConfig(method=matcher)))
        m = evaluation.stereo_metrics(evaluation.read_ground_truth(subject), res)
        n.append(m["verified_matches"])
        frac.append(m["frac_within_px"])
    assert np.median(n) >= 400, n
    assert np.median(frac) >= 0.98, frac
