"""The normalised working pair: face scale, undistortion, rectification, exact mapping back."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import io
from workbench.conversions import scale_K
from workbench.stereo import working
from workbench.pipeline import build_config, reconstruct
from workbench.types import StageError

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "samples" / "sample_capture"
K = np.array([[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]])


def _resampled(cap, factor):
    import cv2

    w, h = cap.calib.image_size_px
    size = (int(round(w * factor)), int(round(h * factor)))
    s = size[0] / w
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_CUBIC
    c = cap.calib
    calib = dataclasses.replace(c, image_size_px=size, K_left=scale_K(c.K_left, s),
                                K_right=scale_K(c.K_right, s))
    to = lambda uv: s * (uv + 0.5) - 0.5  # noqa: E731
    return io.Capture(cap.path, cv2.resize(cap.left_rgb, size, interpolation=interp),
                      cv2.resize(cap.right_rgb, size, interpolation=interp), calib,
                      to(cap.landmarks_left_px), to(cap.landmarks_right_px))


def test_face_pose_2d_recovers_a_turned_head(template):
    X = template.key_point_array(io.KEY_POINT_NAMES)
    R = Rotation.from_euler("yxz", [22.0, -5.0, 3.0], degrees=True).as_matrix() @ np.diag([1.0, -1, -1])
    uv = 2.3 * (X @ R.T)[:, :2] + [400.0, 300.0]
    p = working.face_pose_2d(X, uv)
    assert p.s == pytest.approx(2.3, rel=1e-6) and p.rms_px < 1e-6
    assert np.abs(p.R - R).max() < 1e-6
    assert abs(abs(p.yaw_deg) - 22.0) < 1.5   # yaw about the image vertical, of a pitched head


def test_working_view_maps_back_exactly():
    dist = np.array([-0.12, 0.04, 0.001, -0.0005, 0.0])
    Kw = scale_K(K, 0.37)
    v = working.WorkingView(np.zeros((178, 237, 3), np.uint8), Kw, Rotation.from_euler("y", 4, degrees=True).as_matrix(),
                            K, dist, (640, 480), 0.37, False)
    rng = np.random.default_rng(1)
    uv = rng.uniform([20, 20], [620, 460], (200, 2))
    back = v.to_raw(v.from_raw(uv))
    assert np.abs(back - uv).max() < 1e-3
    # pure scaling keeps the pixel-centre convention: the centre of raw pixel 0 is at s/2 - 1/2
    plain = working.WorkingView(np.zeros((240, 320, 3), np.uint8), scale_K(K, 0.5), np.eye(3), K,
                                np.zeros(5), (640, 480), 0.5, False)
    assert np.allclose(plain.from_raw([[-0.5, -0.5], [0.0, 0.0], [639.5, 479.5]]), [[-0.5, -0.5], [-0.25, -0.25], [319.5, 239.5]])


def test_face_scale_is_normalised_and_native_is_untouched(template):
    cap = io.read_capture(SAMPLE / "capture")
    wp = working.make_working_pair(cap, template)
    assert wp.left.identity and wp.left.rgb is cap.left_rgb    # near the working scale: no resampling
    for f in (0.5, 3.0):
        wpf = working.make_working_pair(_resampled(cap, f), template)
        assert not wpf.left.identity
        # the face has the working scale (measured by the clicks' pose), whatever the resolution
        assert wpf.pose_left.s == pytest.approx(working.WORKING_PX_PER_MM, rel=0.01)
        assert wpf.face_px_per_mm == pytest.approx(f * wp.face_px_per_mm, rel=0.01)
    assert 1 / 1.25 < wp.pose_left.s / working.WORKING_PX_PER_MM < 1.25


def test_too_small_a_face_is_named(template):
    cap = _resampled(io.read_capture(SAMPLE / "capture"), 0.25)   # a face ~60 px wide
    with pytest.raises(StageError, match="face is too small in the frame"):
        working.make_working_pair(cap, template)


def test_face_region_holds_the_clicks_and_not_the_neck(template):
    cap = io.read_capture(SAMPLE / "capture")
    wp = working.make_working_pair(cap, template)
    m = working.face_region_mask(template.vertices_mm, template.faces, wp.pose_left, (480, 640), 3.0, 25.0, 8.0)
    iu, iv = np.round(wp.landmarks_left_px).astype(int).T
    assert m[iv, iu].all()
    gt = io.read_image_rgb(SAMPLE / "gt" / "mask_left.png")[..., 0] > 127
    rows = np.flatnonzero(gt.any(1))
    # the oval ends within a few px of the chin (template mm at ~1.55 px/mm)
    assert abs(np.flatnonzero(m.any(1))[-1] - rows[-1]) < 25
    assert (m & gt).sum() / gt.sum() > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("factor", [0.75, 2.0, 6.0])
def test_resolution_independence(factor):
    """The same capture at another resolution gives the same face (measured on the bundled
    sample: rigid scan-to-mesh median 0.14-0.2 mm at x0.75, x2, x6, as at x1)."""
    from workbench.eval.evaluation import read_ground_truth
    from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh

    cap = io.read_capture(SAMPLE / "capture")
    gt = read_ground_truth(SAMPLE)
    five = read_gt_five_points(SAMPLE)
    rec = reconstruct(_resampled(cap, factor), build_config())
    e = scan_to_mesh(gt.mesh_vertices_mm, five["nose_tip"], rec.vertices_cam_mm, rec.template.faces)
    assert e["rigid"]["median"] < 0.35 and e["as_is"]["median"] < 0.5
    assert len(rec.points_cam_mm) > 300
    # raw pixels come back in the resampled image's frame
    assert rec.sparse.uv_left_px[:, 0].max() < cap.calib.image_size_px[0] * factor
    assert rec.sparse.skin_left.mask.shape == (int(round(480 * factor)), int(round(640 * factor)))


def test_calibrated_rig_matches_the_parallel_path():
    """A parallel rig given as rig "calibrated" (rectified by stereoRectify, which is then the
    identity up to the principal point) gives the same face."""
    cap = io.read_capture(SAMPLE / "capture")
    ref = reconstruct(cap, build_config())
    c = dataclasses.replace(cap.calib, rig="calibrated")
    rec = reconstruct(dataclasses.replace(cap, calib=c), build_config())
    assert rec.sparse.metric and rec.scale_source.startswith("calibrated baseline (calibrated")
    d = np.linalg.norm(rec.vertices_cam_mm - ref.vertices_cam_mm, axis=1)
    assert np.median(d) < 0.2


def test_calibration_reads_calibrated_and_general_baseline(tmp_path):
    R = Rotation.from_euler("y", -15, degrees=True).as_matrix()
    t = np.array([-180.0, 2.0, 30.0])
    c = io.Calibration((640, 480), K, K * [[1.02], [1.02], [1]], np.zeros(5), np.zeros(5), "calibrated", R, t,
                       float(np.linalg.norm(t)))
    io.write_json(tmp_path / "calib.json", c.to_json())
    back = io.read_calibration(tmp_path / "calib.json")
    assert back.rig == "calibrated" and np.allclose(back.R_right_from_left, R)
    assert back.baseline_mm == pytest.approx(np.linalg.norm(t))
    g = io.Calibration((640, 480), K, K, np.zeros(5), np.zeros(5), "general", baseline_mm=183.0)
    io.write_json(tmp_path / "g.json", g.to_json())
    assert io.read_calibration(tmp_path / "g.json").baseline_mm == 183.0
    d = json.loads((tmp_path / "g.json").read_text())
    d["baseline_mm"] = "183"
    (tmp_path / "g.json").write_text(json.dumps(d))
    with pytest.raises(io.CaptureError, match="baseline_mm.*finite number"):
        io.read_calibration(tmp_path / "g.json")
    d["baseline_mm"] = -5
    (tmp_path / "g.json").write_text(json.dumps(d))
    with pytest.raises(io.CaptureError, match="positive distance"):
        io.read_calibration(tmp_path / "g.json")


def _camera_effects(rgb, gain=1.0, cast_rgb=(1.0, 1.0, 1.0), noise=0.0, blur=0.0, jpeg=None, seed=0):
    """One view's camera effects in the stereo_hard_dev order: blur -> gain x cast -> noise -> 8 bit -> JPEG."""
    import cv2

    img = rgb.astype(np.float64)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img * gain * np.asarray(cast_rgb)
    img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    if jpeg:
        ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg])
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return img


@pytest.mark.slow
def test_photometric_differences_between_the_views():
    """Gain 0.8 / 1.2, a few percent of colour cast each way, noise sigma 3, defocus 1.1 px in
    one view only and JPEG quality 75: the skin model adapts per view and NCC ignores gain and
    offset (measured on the bundled sample: rigid median 0.25 mm, p90 0.74; clean 0.14, p90 0.43)."""
    from workbench.eval.evaluation import read_ground_truth
    from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh

    cap = io.read_capture(SAMPLE / "capture")
    L = _camera_effects(cap.left_rgb, 0.8, (0.96, 1.0, 1.04), 3.0, 0.0, 75, seed=1)
    R = _camera_effects(cap.right_rgb, 1.2, (1.05, 1.0, 0.95), 3.0, 1.1, 75, seed=2)
    rec = reconstruct(dataclasses.replace(cap, left_rgb=L, right_rgb=R), build_config())
    gt = read_ground_truth(SAMPLE)
    e = scan_to_mesh(gt.mesh_vertices_mm, read_gt_five_points(SAMPLE)["nose_tip"], rec.vertices_cam_mm,
                     rec.template.faces)
    assert e["rigid"]["median"] < 0.4 and e["as_is"]["median"] < 0.6
    assert len(rec.points_cam_mm) > 250


def test_identical_and_greyscale_views_are_named(template):
    cap = io.read_capture(SAMPLE / "capture")
    with pytest.raises(StageError, match="left.png and right.png are the same image"):
        working.make_working_pair(dataclasses.replace(cap, right_rgb=cap.left_rgb), template)
    grey = lambda im: np.repeat(im.mean(2, keepdims=True).astype(np.uint8), 3, axis=2)  # noqa: E731
    with pytest.raises(StageError, match="greyscale"):
        working.make_working_pair(dataclasses.replace(cap, left_rgb=grey(cap.left_rgb), right_rgb=grey(cap.right_rgb)),
                                  template)
