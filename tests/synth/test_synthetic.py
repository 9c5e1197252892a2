"""Tests of the face captures of workbench/synth/ (rig, scene, conditions, placement, raycast, capture),
workbench/texture/skin_texture.py and pipelines/make_sample.py."""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from workbench import io
from workbench import synth as sy
from workbench.conversions import bilinear_with_spread, rot_y
from workbench.texture.skin_texture import SkinTextureConfig, make_skin_texture
from workbench.template import load_template

REPO = Path(__file__).resolve().parents[2]


def _load_make_sample():
    return importlib.import_module("workbench.cli.make_sample")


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
    n = sy.SubjectMesh(v, template.faces, template.uvs, np.zeros((4, 4, 3), np.uint8)).vertex_normals_left()
    assert n[kp["nose_tip"], 2] < -0.9      # outward normals point at the camera


def test_place_template_rejects_bad_alpha(template):
    with pytest.raises(ValueError, match="alpha"):
        sy.place_template(template, np.zeros(3))
    with pytest.raises(ValueError, match="distance_mm"):
        sy.place_template(template, np.zeros(len(template.parameters)), distance_mm=-5)


def test_general_rig_geometry():
    c = np.array([0.0, 0.0, 650.0])
    rig = sy.make_general_rig(c, yaw_deg=15.0)
    R = rig.R_right_from_left
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.degrees(np.arccos(R[0, 0])) == pytest.approx(15.0)
    # the face centre projects to (nearly) the same pixel in both views: the right camera looks at it
    np.testing.assert_allclose(rig.right.project(c[None])[0], rig.left.project(c[None])[0], atol=1e-9)
    assert rig.right.centre_world_mm[0] > 0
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
    tri = sy.SubjectMesh(np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]]), np.array([[0, 2, 1]]),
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
    mesh = sy.SubjectMesh(v, template.faces, template.uvs, texture)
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
            z = bilinear_with_spread(depth_mm, uv[None])[0][0]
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


# ----------------------------------------------------------------------------- capture conditions

SEED = 5
SIDES = ("left", "right")


def _build(conditions=sy.CaptureConditions(), rig="parallel", **kw):
    kw.setdefault("supersampling", 2)
    return sy.build_test_capture(rig=rig, conditions=conditions, seed=kw.pop("seed", SEED), texture_size_px=256, **kw)


def _load_pipeline(name):
    return importlib.import_module(f"workbench.cli.{name}")


@pytest.fixture(scope="module")
def plain():
    return _build()


@pytest.fixture(scope="module")
def render(plain):
    """One view of the plain subject at 1 sample per pixel, without sensor noise unless asked."""
    cap = plain[0]

    def go(conditions, side, noise_sigma=0.0):
        cfg = sy.RenderConfig(supersampling=1, noise_sigma=noise_sigma)
        return sy.render_view(cap.mesh, cap.rig.camera(side), cap.scene, cfg, 7, conditions, side)

    return go


def _chromaticity(img, m):
    rgb = img[m].astype(float)
    return (rgb / rgb.sum(1, keepdims=True)).mean(0)


def test_presets_name_one_condition_each():
    expected = {"none": [], "hand": ["skin_clutter"], "panel": ["skin_clutter"], "wood_panel": ["skin_clutter"],
                "neck": ["neck"], "hair": ["hair"], "photometric_mismatch": ["photometric_mismatch"],
                "defocus_blur": ["defocus_blur"], "jpeg_artefacts": ["jpeg_artefacts"],
                "lens_distortion": ["lens_distortion"], "large_head_yaw": ["large_head_yaw"]}
    assert set(expected) == set(sy.PRESETS)
    for name, want in expected.items():
        assert sy.conditions_preset(name).names() == want, name
    c = sy.conditions_preset("hair,neck", "lens_distortion", "photometric_mismatch")
    assert c.names() == ["neck", "hair", "photometric_mismatch", "lens_distortion"]   # README order
    assert c.left.dist_coeffs == (-0.12, 0.04, 0.0, 0.0, 0.0) and c.right.gain == 1.08 and c.left.noise_sigma == 2.6
    assert c.render_only_names == ("neck", "hair")
    assert sy.CaptureConditions().names(image_scale=2.0) == ["high_resolution"]
    assert sy.CaptureConditions(head_yaw_deg=7.0).names() == []      # within the dev sets' +-8 deg
    with pytest.raises(ValueError, match="conflict"):
        sy.conditions_preset("hand", "panel")
    with pytest.raises(ValueError, match="preset name"):
        sy.conditions_preset("fog")
    with pytest.raises(ValueError, match="image_scale"):
        sy.conditions_preset("high_resolution")
    with pytest.raises(ValueError, match="jpeg_quality"):
        sy.ViewConditions(jpeg_quality=0)
    with pytest.raises(ValueError, match="dist_coeffs"):
        sy.ViewConditions(dist_coeffs=(0.1, 0.0))
    with pytest.raises(ValueError, match="skin_clutter"):
        sy.CaptureConditions(skin_clutter="cat")
    with pytest.raises(ValueError, match="head_yaw_deg"):
        sy.CaptureConditions(head_yaw_deg=40.0)
    with pytest.raises(ValueError, match="image_scale"):
        sy.scaled_image(20.0)


def test_camera_distortion_is_opencvs():
    rng = np.random.default_rng(2)
    d = np.array([-0.12, 0.04, 0.0015, -0.001, 0.01])
    K = sy.intrinsics(1000.0)
    cam = sy.Camera(K, rot_y(5.0), np.array([-60.0, 2.0, 3.0]), dist_coeffs=d)
    pts = rng.uniform([-150, -120, 500], [150, 120, 900], (200, 3))
    rvec, _ = cv2.Rodrigues(cam.R_cam_from_world)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t_cam_from_world_mm, K, d)
    assert np.abs(cam.project(pts) - ref.reshape(-1, 2)).max() < 1e-9
    # the undistorted ray of a raw pixel projects back onto that pixel
    pix = rng.uniform([-0.5, -0.5], [639.5, 479.5], (300, 2))
    xy = cam.normalized_rays(pix)
    back, _ = cv2.projectPoints(np.hstack([xy, np.ones((300, 1))]), np.zeros(3), np.zeros(3), K, d)
    assert np.abs(back.reshape(-1, 2) - pix).max() < 1e-8
    und = cv2.undistortPoints(pix.reshape(-1, 1, 2), K, d, P=K).reshape(-1, 2)   # OpenCV's 5 iterations
    assert np.abs(cam.undistort_px(pix) - und).max() < 1e-4
    with pytest.raises(ValueError, match="skew"):
        sy.Camera(np.array([[1000.0, 2.0, 320], [0, 1000, 240], [0, 0, 1]]), dist_coeffs=d)


def test_rays_pass_through_pixel_centres():
    """A square spanning u, v in [9.9, 20.1] px: one ray per pixel covers pixels 10..20 exactly;
    2 x 2 samples (at +-0.25 px) half-cover the edge pixels. Open3D's own pinhole rays sit half a
    pixel off and would not give this."""
    K = sy.intrinsics(100.0, (32, 24))                       # cx = 16, cy = 12
    z = 500.0
    a, b = (9.9 - 16) * z / 100, (20.1 - 16) * z / 100     # X for u = 9.9, 20.1
    c, d = (9.9 - 12) * z / 100, (20.1 - 12) * z / 100     # Y for v = 9.9, 20.1
    v = np.array([[a, c, z], [b, c, z], [b, d, z], [a, d, z]])
    sq = sy.SubjectMesh(v, np.array([[0, 2, 1], [0, 3, 2]]), np.full((4, 2), 0.5), np.full((4, 4, 3), 200, np.uint8))
    cam = sy.Camera(K, image_size_px=(32, 24))
    one = sy.render_view(sq, cam, sy.Scene(wall_z_left_mm=900.0), sy.RenderConfig(supersampling=1, noise_sigma=0))
    assert np.flatnonzero(one.mask.any(0)).tolist() == list(range(10, 21))
    assert np.flatnonzero(one.mask.any(1)).tolist() == list(range(10, 21))
    assert one.depth_mm[15, 15] == pytest.approx(500.0, abs=1e-3) and one.depth_mm[15, 21] == pytest.approx(900.0)
    two = sy.render_view(sq, cam, sy.Scene(wall_z_left_mm=900.0), sy.RenderConfig(supersampling=2, noise_sigma=0))
    assert two.coverage[15, 10] == 0.5 and two.coverage[15, 20] == 0.5 and two.coverage[15, 11] == 1.0
    assert two.coverage[15, 9] == 0.0 and two.coverage[10, 10] == 0.25


def test_mask_follows_distorted_projection(template, texture):
    """Under (strong) distortion the face is rendered where cv2.projectPoints puts it, not where the pinhole does."""
    v = sy.place_template(template, np.zeros(len(template.parameters)), 650.0, (0, 0, 0), (90.0, 60.0))
    mesh = sy.SubjectMesh(v, template.faces, template.uvs, texture)
    cam = sy.Camera(sy.intrinsics(1000.0), dist_coeffs=np.array([-0.35, 0.1, 0.0, 0.0, 0.0]))
    view = sy.render_view(mesh, cam, config=sy.RenderConfig(supersampling=1))

    def iou(uv):
        sil = np.zeros((480, 640), np.uint8)
        cv2.fillPoly(sil, [np.round(uv[f] * 16).astype(np.int32) for f in template.faces], 1, shift=4)
        sil = sil.astype(bool)
        return (sil & view.mask).sum() / (sil | view.mask).sum()

    pinhole = sy.Camera(cam.K).project(v)
    assert iou(cam.project(v)) > 0.98
    assert iou(pinhole) < iou(cam.project(v)) - 0.03


def test_neck_and_hair_are_render_only(plain):
    cap0, _ = plain
    cap, meta = _build(sy.conditions_preset("neck,hair"))
    np.testing.assert_array_equal(cap.mesh.vertices_left_mm, cap0.mesh.vertices_left_mm)
    assert [o.name for o in cap.scene.objects] == ["neck", "hair"]
    for side in SIDES:
        v0, v = cap0.view(side), cap.view(side)
        np.testing.assert_array_equal(v.mask, v0.mask)           # the masks are the face's alone
        assert v.hidden_face_samples == 0
        for name in ("neck", "hair"):
            on = v.labels == sy.LABELS[name]
            assert on.sum() > 2000, (side, name)
            # in the depth map: the object's surface, well in front of the wall the plain render saw there
            assert np.all(v0.labels[on] == sy.LABELS["wall"])
            assert np.all(v.depth_mm[on] < v0.depth_mm[on] - 100.0), (side, name)
        same = v.labels == v0.labels
        np.testing.assert_array_equal(v.depth_mm[same], v0.depth_mm[same])
        # the hair is dark, the neck skin-coloured
        hair, neck = v.labels == sy.LABELS["hair"], v.labels == sy.LABELS["neck"]
        assert v.image_rgb[hair].mean() < 0.6 * v.image_rgb[v.mask].mean()
        assert np.abs(_chromaticity(v.image_rgb, neck) - _chromaticity(v.image_rgb, v.mask)).max() < 0.03
    assert meta["hard_conditions"] == ["neck", "hair"]
    assert meta["render_only_objects"]["names"] == ["neck", "hair"]
    assert meta["render_only_objects"]["hidden_face_samples"] == {"left": 0, "right": 0}
    neck, hair = meta["hard_details"]["neck"], meta["hard_details"]["hair"]
    assert 95 < 2 * neck["radii_x_z_mm"][0] < 135
    assert hair["lower_edge_y_mm"] < hair["centre_mm"][1] + hair["semi_axes_mm"][1]


def test_hidden_face_samples_are_counted():
    """An object in front of the face is counted, and the face is still drawn there."""
    tri = sy.SubjectMesh(np.array([[-50.0, -50, 500], [50, -50, 500], [0, 50, 500]]), np.array([[0, 2, 1]]),
                          np.full((3, 2), 0.5), np.full((4, 4, 3), 200, np.uint8))
    cam = sy.Camera(sy.intrinsics(100.0, (32, 24)), image_size_px=(32, 24))
    blob = sy.Ellipsoid("hand", np.array([0.0, 0.0, 450.0]), np.eye(3), np.array([10.0, 10.0, 10.0]),
                        np.array([200.0, 150.0, 120.0]))
    cfg = sy.RenderConfig(supersampling=1, noise_sigma=0)
    bare = sy.render_view(tri, cam, sy.Scene(wall_z_left_mm=900.0), cfg)
    view = sy.render_view(tri, cam, sy.Scene(wall_z_left_mm=900.0, objects=(blob,)), cfg)
    # the sphere's outline is a circle of radius ~ 100 * 10 / 450 = 2.2 px around the centre
    assert 9 <= view.hidden_face_samples <= 25
    np.testing.assert_array_equal(view.mask, bare.mask)
    np.testing.assert_array_equal(view.image_rgb, bare.image_rgb)


def test_hand_is_a_separate_skin_blob():
    cap, meta = _build(sy.conditions_preset("hand"), rig="general")
    for side in SIDES:
        v = cap.view(side)
        blob = v.labels == sy.LABELS["hand"]
        assert blob.sum() > 3000, side
        dist = cv2.distanceTransform((~v.mask).astype(np.uint8), cv2.DIST_L2, 5)
        assert dist[blob].min() >= 10.0, side                   # a separate blob
        assert cv2.connectedComponents(blob.astype(np.uint8))[0] == 2
        assert not (blob[0].any() or blob[-1].any() or blob[:, 0].any() or blob[:, -1].any())   # inside the image
        assert np.abs(_chromaticity(v.image_rgb, blob) - _chromaticity(v.image_rgb, v.mask)).max() < 0.03
        assert v.hidden_face_samples == 0
    det = meta["hard_details"]["skin_clutter"]
    assert det["type"] == "hand" and min(det["min_gap_px"].values()) >= 10.0
    assert meta["render_only_objects"]["names"] == ["hand"]
    # mouth-to-chin height, beside the lower face
    y_mouth = cap.mesh.vertices_left_mm[cap.key_point_vertices[:2], 1].mean()
    assert det["centre_left_mm"][1] > y_mouth - 5


def test_panel_touches_the_face_in_both_views(plain):
    cap0, _ = plain
    cap, meta = _build(sy.conditions_preset("panel"))
    kernel = np.ones((3, 3), np.uint8)
    for side in SIDES:
        v0, v = cap0.view(side), cap.view(side)
        board = v.labels == sy.LABELS["panel"]
        ring = cv2.dilate(v.mask.astype(np.uint8), kernel).astype(bool) & ~v.mask
        assert (ring & board).sum() >= 30, side                 # board and face touch
        assert board.sum() > v.mask.sum(), side                 # larger than the face
        np.testing.assert_array_equal(v.mask, v0.mask)
        np.testing.assert_array_equal(v.depth_mm, v0.depth_mm)  # painted on the wall: wall depth
        r, g, b = v.image_rgb[cv2.erode(board.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0].mean(0)
        assert r > g > b                                        # skin/wood toned
    assert meta["background"]["panel"]["style"] == "board"
    assert meta["hard_details"]["skin_clutter"]["rect_mm"] == meta["background"]["panel"]["rect_mm"]
    assert meta["render_only_objects"] is None


def test_gain_cast_and_noise_per_view(render):
    c = sy.conditions_preset("photometric_mismatch")
    clean = sy.CaptureConditions(**{s: dataclasses.replace(c.view(s), noise_sigma=0.0) for s in SIDES})
    out = {}
    for side in SIDES:
        base = render(sy.CaptureConditions(), side)
        got = render(clean, side)
        f = c.view(side).gain * np.asarray(c.view(side).cast_rgb)
        m = base.mask & (base.image_rgb.max(2) < 220)             # no clipping
        err = np.abs(got.image_rgb[m] - f * base.image_rgb[m])
        assert err.max() <= 0.5 + 0.5 * f.max() + 1e-9, side    # round(f r) vs f round(r)
        out[side] = got.image_rgb[m].mean(0) / base.image_rgb[m].mean(0)
        np.testing.assert_allclose(out[side], f, rtol=3e-3)
        # noise: the noisy render minus the clean one has the view's sigma (plus two roundings)
        noisy = render(c, side, noise_sigma=1.0)
        d = (noisy.image_rgb.astype(float) - got.image_rgb)[m]
        sigma = c.view(side).noise_sigma
        assert d.std() == pytest.approx(np.sqrt(sigma ** 2 + 1 / 6), rel=0.03), side
    # right/left colour ratio (B, G, R as the README quotes it)
    np.testing.assert_allclose((out["right"] / out["left"])[::-1], [1.08 * 0.96 / (0.93 * 1.04), 1.08 / 0.93,
                                                                   1.08 * 1.05 / (0.93 * 0.96)], rtol=5e-3)


def test_defocus_blur_in_one_view_only(render):
    c = sy.CaptureConditions(left=sy.ViewConditions(blur_sigma_px=1.5))

    def energy(img, mask):
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
        gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)
        inner = cv2.erode(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        return float((gx ** 2 + gy ** 2)[inner].mean())

    sharp_l, sharp_r = render(sy.CaptureConditions(), "left"), render(sy.CaptureConditions(), "right")
    blur_l, blur_r = render(c, "left"), render(c, "right")
    assert energy(blur_l.image_rgb, blur_l.mask) < 0.5 * energy(sharp_l.image_rgb, sharp_l.mask)
    np.testing.assert_array_equal(blur_r.image_rgb, sharp_r.image_rgb)
    np.testing.assert_array_equal(blur_l.mask, sharp_l.mask)      # blur is a camera effect: gt unchanged
    # the blur is cv2.GaussianBlur of the render (up to its 8-bit rounding; not near clipped highlights)
    ref = cv2.GaussianBlur(sharp_l.image_rgb.astype(np.float32), (0, 0), 1.5, borderType=cv2.BORDER_REFLECT_101)
    unclipped = cv2.dilate((sharp_l.image_rgb.max(2) >= 255).astype(np.uint8), np.ones((11, 11), np.uint8)) == 0
    assert unclipped.mean() > 0.9
    assert np.abs(blur_l.image_rgb - ref)[unclipped].max() <= 1.0


def _blockiness(img):
    """Mean |horizontal gradient| across 8-px block borders over that elsewhere."""
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(float)
    dx = np.abs(np.diff(g, axis=1))                               # column j: between j and j + 1
    border = (np.arange(dx.shape[1]) + 1) % 8 == 0
    return dx[:, border].mean() / dx[:, ~border].mean()


def test_jpeg_round_trip_is_the_last_effect(render):
    c = sy.CaptureConditions(left=sy.ViewConditions(jpeg_quality=40), right=sy.ViewConditions(jpeg_quality=95))
    raw = render(sy.CaptureConditions(), "left", noise_sigma=1.0)
    got = render(c, "left", noise_sigma=1.0)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(raw.image_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 40, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420])
    np.testing.assert_array_equal(got.image_rgb, cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    assert _blockiness(raw.image_rgb) < 1.05
    assert _blockiness(got.image_rgb) > 1.2
    right = render(c, "right", noise_sigma=1.0)
    assert _blockiness(right.image_rgb) < _blockiness(got.image_rgb)   # q 95 in the other view


def test_lens_distortion_in_the_written_capture(tmp_path):
    out = sy.make_test_capture(tmp_path / "lens", conditions=sy.conditions_preset("lens_distortion"), seed=SEED)
    cap = io.read_capture(out)
    np.testing.assert_allclose(cap.calib.dist_left, [-0.12, 0.04, 0, 0, 0])
    np.testing.assert_allclose(cap.calib.dist_right, [-0.09, 0.02, 0, 0, 0])
    gt = json.loads((out / "gt" / "landmarks.json").read_text())["five_points"]
    ext = json.loads((out / "gt" / "extrinsics.json").read_text())
    meta = json.loads((out / "gt" / "meta.json").read_text())
    assert meta["hard_conditions"] == ["lens_distortion"]
    xyz = np.array([gt[n]["xyz_left"] for n in io.KEY_POINT_NAMES])
    R, t = np.array(ext["R"]), np.array(ext["t"])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    und = {}
    views = (("left", cap.calib.K_left, cap.calib.dist_left, ext["P_left"], cap.landmarks_left_px),
             ("right", cap.calib.K_right, cap.calib.dist_right, ext["P_right"], cap.landmarks_right_px))
    for side, K, dist, P, clicks in views:
        Rs, ts = (np.eye(3), np.zeros(3)) if side == "left" else (R, t)
        uv = np.array([gt[n][f"uv_{side}"] for n in io.KEY_POINT_NAMES])
        ref, _ = cv2.projectPoints(xyz, cv2.Rodrigues(Rs)[0], ts, K, dist)
        assert np.abs(uv - ref.reshape(-1, 2)).max() < 0.01                 # raw (distorted) geometry
        assert np.abs(clicks - uv).max() < 5.0
        pin = np.hstack([xyz, np.ones((5, 1))]) @ np.array(P).T
        pin = pin[:, :2] / pin[:, 2:]
        und[side] = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, P=K, criteria=crit).reshape(-1, 2)
        assert np.abs(und[side] - pin).max() < 1e-3                         # P is the pinhole projection
        assert np.abs(uv - pin).max() > 0.05                                # the distortion is really there
        # the depth map is sampled along the exact ray of each raw pixel centre
        depth = cv2.imread(str(out / "gt" / f"depth_{side}.png"), cv2.IMREAD_UNCHANGED) / 10.0
        z = bilinear_with_spread(depth, uv)[0]
        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist, criteria=crit).reshape(-1, 2)
        p_cam = z[:, None] * np.hstack([xy, np.ones((5, 1))])
        p_left = (p_cam - ts) @ Rs
        assert np.linalg.norm(p_left - xyz, axis=1).max() < 0.5, side
    np.testing.assert_allclose(und["left"][:, 1], und["right"][:, 1], atol=1e-4)   # rectified after undistortion


def test_image_scale_doubles_size_and_focal(plain):
    cap1 = plain[0]
    cap2, meta2 = _build(image_scale=2.0, supersampling=1)
    assert cap2.rig.left.image_size_px == (1280, 960) and cap2.left.image_rgb.shape == (960, 1280, 3)
    np.testing.assert_allclose(cap2.rig.left.K[:2], 2 * cap1.rig.left.K[:2])
    np.testing.assert_allclose(cap2.uv_left_px, 2 * cap1.uv_left_px, atol=1e-9)   # u = f X / Z + w / 2
    np.testing.assert_allclose(cap2.uv_right_px, 2 * cap1.uv_right_px, atol=1e-9)
    assert 3.9 < cap2.left.mask.sum() / cap1.left.mask.sum() < 4.1
    assert meta2["hard_conditions"] == ["high_resolution"]
    assert meta2["hard_details"]["high_resolution"]["f_px_left"] == 2000.0
    assert sy.scaled_image(0.75) == ((480, 360), 750.0)


@pytest.mark.parametrize("rig", ["parallel", "general"])
@pytest.mark.parametrize("yaw", [-25.0, 25.0])
def test_large_yaw_keeps_key_points_visible(rig, yaw):
    c = sy.CaptureConditions(head_yaw_deg=yaw, neck=True, hair=True)
    cap, meta = _build(c, rig=rig, seed=0, supersampling=1)
    assert meta["head_yaw_pitch_roll_deg"][0] == yaw and "large_head_yaw" in meta["hard_conditions"]
    assert cap.visible_left.all() and cap.visible_right.all()
    assert cap.left.hidden_face_samples == 0 and cap.right.hidden_face_samples == 0
    # the head is really turned: positive yaw puts the nose tip left of the eyes' midpoint
    uv = cap.uv_left_px
    names = list(io.KEY_POINT_NAMES)
    shift = uv[names.index("nose_tip"), 0] - 0.5 * (uv[names.index("left_eye_inner_corner"), 0]
                                                    + uv[names.index("right_eye_inner_corner"), 0])
    assert np.sign(shift) == -np.sign(yaw) and abs(shift) > 10


def test_visibility_sees_occlusion(template, texture):
    """The exact ray test does call a key point hidden when the nose covers it."""
    v = sy.place_template(template, np.zeros(len(template.parameters)), 650.0, (20.0, 0, 0))
    mesh = sy.SubjectMesh(v, template.faces, template.uvs, texture)
    rig = sy.make_general_rig((0.0, 0.0, 650.0), yaw_deg=25.0)    # 45 deg from the face's forward direction
    cap = sy.render_capture(mesh, rig, template.key_points, config=sy.RenderConfig(supersampling=1))
    assert cap.visible_left.all()
    assert cap.visible_right.tolist() == [n != "right_eye_inner_corner" for n in io.KEY_POINT_NAMES]


def test_make_test_capture_writes_the_dev_format(tmp_path):
    t0 = time.perf_counter()
    out = sy.make_test_capture(tmp_path / "cap", rig="general", conditions=sy.conditions_preset("hair,jpeg_artefacts"),
                               seed=3)
    elapsed = time.perf_counter() - t0
    assert out == tmp_path / "cap"
    cap = io.read_capture(out)
    assert cap.calib.rig == "general" and cap.left_rgb.shape == (480, 640, 3)
    meta = json.loads((out / "gt" / "meta.json").read_text())
    assert meta["hard_conditions"] == ["hair", "jpeg_artefacts"]
    assert meta["render_only_objects"]["names"] == ["hair"]
    assert meta["renderer"]["camera_effects"]["right"]["jpeg_quality"] == 83
    assert _blockiness(cap.left_rgb) > 1.05
    for name in ("mesh.ply", "landmarks.json", "extrinsics.json", "depth_left.png", "mask_right.png"):
        assert (out / "gt" / name).is_file()
    assert "/" not in meta["name"] and str(tmp_path) not in (out / "gt" / "meta.json").read_text()
    assert elapsed < 30.0      # about 1-2 s on an idle machine


def test_make_hard_capture_cli(tmp_path):
    mod = _load_pipeline("make_hard_capture")
    out = tmp_path / "hard"
    assert mod.main([str(out), "--conditions", "neck,hand,photometric_mismatch", "--rig", "calibrated", "--seed", "2",
                     "--supersampling", "1"]) == 0
    meta = json.loads((out / "gt" / "meta.json").read_text())
    assert meta["hard_conditions"] == ["skin_clutter", "neck", "photometric_mismatch"]
    assert meta["renderer"]["noise_sigma"] == [2.6, 2.1]
    cap = io.read_capture(out)
    assert cap.calib.rig == "calibrated" and cap.calib.R_right_from_left is not None
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path / "x"), "--conditions", "hand,panel"])
