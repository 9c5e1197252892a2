"""Tests of workbench/synthetic.py, workbench/skin_texture.py and pipelines/make_sample.py."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from workbench import io, synthetic as sy
from workbench.skin_texture import SkinTextureConfig, make_skin_texture
from workbench.template import load_template

REPO = Path(__file__).resolve().parent.parent


def _load_make_sample():
    spec = importlib.util.spec_from_file_location("make_sample", REPO / "pipelines" / "make_sample.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def texture(template):
    return make_skin_texture(seed=4, config=SkinTextureConfig(size_px=256), template=template)


@pytest.fixture(scope="module", params=["parallel", "general"])
def written(request, tmp_path_factory):
    """A capture folder written by the pipeline (1x1 supersampling to stay fast, no click noise)."""
    mod = _load_make_sample()
    out = tmp_path_factory.mktemp(f"cap_{request.param}")
    capture, meta = mod.build_capture(seed=3, rig_type=request.param, supersampling=1, click_noise_px=0.0)
    mod.write_capture_folder(out, capture, meta)
    return out, capture


def _homog(uv):
    return np.hstack([uv, np.ones((len(uv), 1))])


# ----------------------------------------------------------------------------- placement and rigs


def test_place_template_faces_camera_unmirrored(template):
    alpha = np.zeros(len(template.parameters))
    v = sy.place_template(template, alpha, distance_mm=650.0)
    cam = sy.make_parallel_rig(95.0).left
    kp = template.key_points
    uv = cam.project(v[[kp["left_eye_inner_corner"], kp["right_eye_inner_corner"], kp["nose_tip"],
                        kp["left_mouth_corner"]]])
    assert uv[0, 0] > uv[1, 0]              # subject's left eye on the image's right
    assert uv[3, 1] > uv[0, 1]              # mouth below the eyes: upright
    assert v[kp["nose_tip"], 2] < v[:, 2].mean()   # nose is nearest the camera
    centre = 0.5 * (v.min(0) + v.max(0))
    np.testing.assert_allclose(centre, [0, 0, 650.0], atol=1e-9)
    n = sy.TexturedMesh(v, template.faces, template.uvs, np.zeros((4, 4, 3), np.uint8)).vertex_normals_left()
    assert n[kp["nose_tip"], 2] < -0.9      # outward normals point at the camera


def test_place_template_rejects_bad_alpha(template):
    with pytest.raises(ValueError, match="alpha"):
        sy.place_template(template, np.zeros(3))
    with pytest.raises(ValueError, match="distance_mm"):
        sy.place_template(template, np.zeros(len(template.parameters)), distance_mm=-5)


def test_general_rig_geometry():
    c = np.array([0.0, 0.0, 650.0])
    rig = sy.make_general_rig(c, yaw_deg=15.0)
    R = rig.R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.degrees(np.arccos(R[0, 0])) == pytest.approx(15.0)
    # the face centre projects to (nearly) the same pixel in both views: the right camera looks at it
    np.testing.assert_allclose(rig.right.project(c[None])[0], rig.left.project(c[None])[0], atol=1e-9)
    assert rig.right.centre_left_mm[0] > 0
    assert rig.calibration().R_right_from_left is None
    with pytest.raises(ValueError, match="yaw_deg"):
        sy.make_general_rig(c, yaw_deg=0.0)
    with pytest.raises(ValueError, match="baseline_mm"):
        sy.make_parallel_rig(-1.0)


def test_fundamental_matrix_on_random_points():
    rng = np.random.default_rng(0)
    c = np.array([10.0, -5.0, 640.0])
    rig, _ = sy.draw_general_rig(c, seed=11)
    pts = c + rng.uniform(-80, 80, (50, 3))
    xl, xr = _homog(rig.left.project(pts)), _homog(rig.right.project(pts))
    F = rig.F
    assert np.linalg.norm(F) == pytest.approx(1.0)
    assert np.linalg.matrix_rank(F, tol=1e-9) == 2
    # distance of x_r to its epipolar line, px
    lines = xl @ F.T
    d = np.abs(np.sum(xr * lines, 1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert d.max() < 1e-6


# ----------------------------------------------------------------------------- rendering


def test_render_view_tiny_triangle_exact_depth():
    tri = sy.TexturedMesh(np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]]), np.array([[0, 2, 1]]),
                          np.full((3, 2), 0.5), np.full((4, 4, 3), 200, np.uint8))
    cam = sy.Camera(sy.intrinsics(100.0, (32, 24)), image_size_px=(32, 24))
    view = sy.render_view(tri, cam, sy.Scene(wall_z_left_mm=900.0), sy.RenderConfig(supersampling=3, noise_sigma=0))
    assert view.image_rgb.shape == (24, 32, 3) and view.depth_mm.shape == (24, 32)
    assert view.depth_mm[12, 16] == pytest.approx(500.0)
    assert view.depth_mm[0, 0] == pytest.approx(900.0)       # fronto-parallel wall
    # an interior pixel is fully covered, a corner pixel sees the wall
    assert view.coverage[12, 16] == 1.0 and not view.mask[0, 0]


def test_render_config_rejects_bad_supersampling():
    for bad in (0, 2.0, -3):
        with pytest.raises(ValueError, match="supersampling"):
            sy.RenderConfig(supersampling=bad)
    with pytest.raises(ValueError, match="wall_style"):
        sy.Scene(wall_style="bricks")


def test_mask_covers_projected_mesh(template, texture):
    alpha = np.random.default_rng(1).uniform(-0.8, 0.8, len(template.parameters))
    v = sy.place_template(template, alpha, 650.0, (4, -3, 2), (47.5, 0))
    mesh = sy.TexturedMesh(v, template.faces, template.uvs, texture)
    cam = sy.make_parallel_rig(95.0).left
    view = sy.render_view(mesh, cam, config=sy.RenderConfig(supersampling=1))
    # polygon fill of every projected triangle = the mesh's silhouette
    uv = cam.project(v)
    sil = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(sil, [np.round(uv[f] * 16).astype(np.int32) for f in template.faces], 1, shift=4)
    sil = sil.astype(bool)
    inter = (sil & view.mask).sum()
    assert inter / sil.sum() > 0.98 and inter / view.mask.sum() > 0.98
    # depth on the face is in front of the wall, wall depth elsewhere
    assert view.depth_mm[view.mask].max() < 800 and view.depth_mm[~sil].min() > 999


def test_skin_texture_deterministic_and_detailed(template):
    a = make_skin_texture(7, SkinTextureConfig(size_px=256), template)
    b = make_skin_texture(7, SkinTextureConfig(size_px=256), template)
    c = make_skin_texture(8, SkinTextureConfig(size_px=256), template)
    assert a.shape == (256, 256, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # lips are redder than the cheeks
    uv_mouth = template.uvs[template.key_points["left_mouth_corner"]] * 0.7 + \
        template.uvs[template.key_points["right_mouth_corner"]] * 0.3
    j, i = (uv_mouth * 256).astype(int)
    assert a[i - 3, j, 0] > a[i - 3, j, 1] + 40
    with pytest.raises(ValueError, match="size_px"):
        make_skin_texture(0, SkinTextureConfig(size_px=10), template)
    with pytest.raises(ValueError, match="full template"):
        make_skin_texture(0, template=load_template("paper"))


# ----------------------------------------------------------------------------- written captures


def test_capture_reads_back(written):
    out, capture = written
    cap = io.read_capture(out)
    assert cap.left_rgb.shape == (480, 640, 3)
    assert cap.calib.rig == capture.rig.rig
    np.testing.assert_array_equal(cap.left_rgb, capture.left.image_rgb)
    np.testing.assert_allclose(cap.calib.K_right, capture.rig.right.K)
    for name in ("mesh.ply", "landmarks.json", "extrinsics.json", "depth_left.png", "depth_right.png",
                 "mask_left.png", "mask_right.png", "meta.json"):
        assert (out / "gt" / name).is_file(), name
    if cap.calib.rig == "general":
        assert "R" not in json.loads((out / "capture" / "calib.json").read_text())


def test_landmarks_reproject_exactly(written):
    out, _ = written
    cap = io.read_capture(out)
    gt = json.loads((out / "gt" / "landmarks.json").read_text())["five_points"]
    ext = json.loads((out / "gt" / "extrinsics.json").read_text())
    xyz = np.array([gt[n]["xyz_left"] for n in io.KEY_POINT_NAMES])
    R, t = np.array(ext["R"]), np.array(ext["t"])
    if cap.calib.rig == "parallel":
        np.testing.assert_allclose(R, cap.calib.R_right_from_left)
        np.testing.assert_allclose(t, cap.calib.t_right_from_left_mm)
    proj_l = xyz @ cap.calib.K_left.T
    proj_r = (xyz @ R.T + t) @ cap.calib.K_right.T
    uv_l, uv_r = proj_l[:, :2] / proj_l[:, 2:], proj_r[:, :2] / proj_r[:, 2:]
    assert np.abs(uv_l - cap.landmarks_left_px).max() < 0.01
    assert np.abs(uv_r - cap.landmarks_right_px).max() < 0.01
    assert np.abs(uv_l - np.array([gt[n]["uv_left"] for n in io.KEY_POINT_NAMES])).max() < 1e-4
    # P matrices agree with K [R | t]
    P_r = np.array(ext["P_right"])
    pr = _homog(xyz) @ P_r.T
    np.testing.assert_allclose(pr[:, :2] / pr[:, 2:], uv_r, atol=1e-6)
    # epipolar constraint with gt F
    F = np.array(ext["F"])
    lines = _homog(uv_l) @ F.T
    d = np.abs(np.sum(_homog(uv_r) * lines, 1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert d.max() < 1e-3
    if cap.calib.rig == "parallel":
        np.testing.assert_allclose(uv_l[:, 1], uv_r[:, 1], atol=1e-9)   # rectified: equal rows
    # subject's left eye inner corner on the image's right in both views
    i_l, i_r = io.KEY_POINT_NAMES.index("left_eye_inner_corner"), io.KEY_POINT_NAMES.index("right_eye_inner_corner")
    assert uv_l[i_l, 0] > uv_l[i_r, 0] and uv_r[i_l, 0] > uv_r[i_r, 0]


def test_depth_back_projects_to_landmarks(written):
    out, _ = written
    cap = io.read_capture(out)
    gt = json.loads((out / "gt" / "landmarks.json").read_text())["five_points"]
    ext = json.loads((out / "gt" / "extrinsics.json").read_text())
    R, t = np.array(ext["R"]), np.array(ext["t"])
    for side, K in (("left", cap.calib.K_left), ("right", cap.calib.K_right)):
        depth = cv2.imread(str(out / "gt" / f"depth_{side}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (480, 640) and depth.min() > 0
        depth_mm = depth / 10.0
        for name in io.KEY_POINT_NAMES:
            uv = np.array(gt[name][f"uv_{side}"])
            z = sy.bilinear_depth(depth_mm, uv[None])[0]
            p_cam = z * np.linalg.inv(K) @ np.array([uv[0], uv[1], 1.0])
            p_left = p_cam if side == "left" else R.T @ (p_cam - t)
            assert np.linalg.norm(p_left - np.array(gt[name]["xyz_left"])) < 0.5, (side, name)


def test_true_correspondences_satisfy_F(written):
    """Mesh vertices visible in both views obey x_r^T F x_l = 0; the right depth map agrees."""
    out, capture = written
    ext = json.loads((out / "gt" / "extrinsics.json").read_text())
    F = np.array(ext["F"])
    v = capture.mesh.vertices_left_mm
    uv_l, uv_r = capture.rig.left.project(v), capture.rig.right.project(v)
    lines = _homog(uv_l) @ F.T
    d = np.abs(np.sum(_homog(uv_r) * lines, 1)) / np.linalg.norm(lines[:, :2], axis=1)
    assert np.median(d) < 1e-4 and d.max() < 1e-3
    mask_r = cv2.imread(str(out / "gt" / "mask_right.png"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(mask_r)) <= {0, 255} and (mask_r > 0).sum() > 20000


def test_format_matches_dev_set(written, dev_data):
    """Every key of the dev set's calib / extrinsics / five points / meta is present, with one layout."""
    out, _ = written
    rig = json.loads((out / "capture" / "calib.json").read_text())["rig"]
    dev = dev_data / ("subject_01" if rig == "parallel" else "subject_02")
    for rel in ("capture/calib.json", "capture/landmarks.json", "gt/extrinsics.json"):
        ours, theirs = (json.loads((d / rel).read_text()) for d in (out, dev))
        assert set(ours) == set(theirs), rel
    ours = json.loads((out / "gt" / "landmarks.json").read_text())
    theirs = json.loads((dev / "gt" / "landmarks.json").read_text())
    assert set(ours["five_points"]) == set(theirs["five_points"])
    for name, entry in theirs["five_points"].items():
        assert set(entry) <= set(ours["five_points"][name]), name
    meta_keys = set(json.loads((out / "gt" / "meta.json").read_text()))
    assert {"name", "seed", "model_to_left_camera", "texture_source", "texture_provenance", "head_yaw_pitch_roll_deg", "face_centre_left",
            "background", "light_direction_left", "renderer"} <= meta_keys
    for rel in ("gt/depth_left.png", "gt/mask_right.png", "capture/left.png"):
        a, b = (cv2.imread(str(d / rel), cv2.IMREAD_UNCHANGED) for d in (out, dev))
        assert a.shape == b.shape and a.dtype == b.dtype, rel


def test_click_noise_is_seeded():
    mod = _load_make_sample()
    a, _ = mod.build_capture(seed=5, supersampling=1, click_noise_px=1.0)
    b, _ = mod.build_capture(seed=5, supersampling=1, click_noise_px=1.0)
    np.testing.assert_array_equal(a.clicked_left_px, b.clicked_left_px)
    np.testing.assert_array_equal(a.left.image_rgb, b.left.image_rgb)
    err = np.abs(a.clicked_left_px - a.uv_left_px)
    assert 0 < err.max() < 5


def test_bundled_sample_is_consistent():
    sample = REPO / "samples" / "sample_capture"
    if not sample.is_dir():
        pytest.skip("samples/sample_capture not generated (python pipelines/make_sample.py)")
    cap = io.read_capture(sample)
    assert cap.calib.rig == "parallel" and 90 <= cap.calib.baseline_mm <= 100
    total = sum(p.stat().st_size for p in sample.rglob("*") if p.is_file())
    assert total < 2_000_000
    mask = cv2.imread(str(sample / "gt" / "mask_left.png"), cv2.IMREAD_UNCHANGED)
    gray = cv2.cvtColor(cap.left_rgb, cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(gray, 0, 0.01, 3, mask=mask, useHarrisDetector=True)
    assert len(corners) >= 400


def test_cli_writes_general_capture(tmp_path):
    mod = _load_make_sample()
    out = tmp_path / "general"
    assert mod.main(["--rig", "general", "--out", str(out), "--seed", "9", "--supersampling", "1"]) == 0
    cap = io.read_capture(out)
    assert cap.calib.rig == "general" and cap.calib.R_right_from_left is None
    ext = json.loads((out / "gt" / "extrinsics.json").read_text())
    yaw = np.degrees(np.arctan2(ext["R"][0][2], ext["R"][0][0]))
    assert 10 <= yaw <= 20
    assert np.abs(np.array(cap.calib.K_right) - np.array(cap.calib.K_left)).max() > 0
