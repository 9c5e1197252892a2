"""Fill points (workbench.stereo.fill): depth where no corner is, and what it buys the fit."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from workbench import io
from workbench.eval.evaluation import read_ground_truth
from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh
from workbench.pipeline import build_config, reconstruct
from workbench.stereo.fill import FillConfig, fill_points
from workbench.surface.closest import point_to_surface_mm
from workbench.synth.capture import make_test_capture
from workbench.synth.conditions import conditions_preset

HARD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "stereo_hard_dev"


def _capture(tmp_path, preset="none", rig="parallel"):
    d = make_test_capture(tmp_path / "cap", rig=rig, conditions=conditions_preset(preset), seed=0)
    return d, io.read_capture(d / "capture")


def _gt_mesh(d):
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(d / "gt" / "mesh.ply"))
    return np.asarray(m.vertices), np.asarray(m.triangles)


@pytest.mark.parametrize("preset", ["none", "photometric_mismatch"])
def test_fill_points_lie_on_the_face_away_from_the_corners(tmp_path, preset):
    # the photometric case has a gain and colour cast between the views: SGBM sees
    # contrast-normalised images, so it must find as many points, as accurate
    d, cap = _capture(tmp_path, preset)
    rec = reconstruct(cap, build_config())
    f = rec.fill
    assert f is not None and "skipped" not in f.stats, f.stats
    assert len(f.points_cam) >= 150, f.stats
    V, F = _gt_mesh(d)
    dist = point_to_surface_mm(f.points_cam, V, F)   # parallel rig: metric, left-camera frame
    assert np.median(dist) < 0.3 and np.percentile(dist, 90) < 1.5, (np.median(dist), np.percentile(dist, 90))
    gap, _ = cKDTree(rec.sparse.uv_left_working_px).query(f.uv_left_working_px)
    assert gap.min() > FillConfig().gap_px
    # the fit used them, in the same frame and unit as the corners
    np.testing.assert_allclose(rec.fill_cam_mm, f.points_cam * rec.mm_per_stereo_unit)


def test_fill_points_on_a_general_rig_share_the_corners_frame(tmp_path):
    import open3d as o3d

    d, cap = _capture(tmp_path, rig="general")
    rec = reconstruct(cap, build_config())
    gt = read_ground_truth(d)
    sp = rec.sparse.points_cam * gt.baseline_mm   # unit baseline -> mm with the true baseline
    fp = rec.fill.points_cam * gt.baseline_mm
    assert len(fp) >= 150, rec.fill.stats
    V, F = _gt_mesh(d)
    # the estimated pose moves both sets alike: align the corners rigidly, apply it to the fill
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    target = mesh.sample_points_uniformly(50000)
    target.estimate_normals()
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sp))
    est = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    T = o3d.pipelines.registration.registration_icp(src, target, 10.0, np.eye(4), est).transformation
    T = o3d.pipelines.registration.registration_icp(src, target, 2.0, T, est).transformation
    moved = fp @ T[:3, :3].T + T[:3, 3]
    dist = point_to_surface_mm(moved, V, F)
    assert np.median(dist) < 0.4, np.median(dist)


def test_disabled_fill_gives_no_points(tmp_path):
    _, cap = _capture(tmp_path)
    cfg = build_config()
    cfg = dataclasses.replace(cfg, stereo=dataclasses.replace(cfg.stereo, fill=FillConfig(enabled=False)))
    rec = reconstruct(cap, cfg)
    assert rec.fill is None and rec.fill_cam_mm.shape == (0, 3)


def test_fill_covering_nothing_says_so(tmp_path):
    _, cap = _capture(tmp_path)
    rec = reconstruct(cap, build_config())
    f = fill_points(rec.sparse, FillConfig(gap_px=1e6))
    assert len(f.points_cam) == 0 and "cover the whole mask" in f.stats["skipped"]


@pytest.mark.parametrize("kw", [{"block_px": 4}, {"grid_px": 0}, {"min_ncc": 1.5}])
def test_fill_config_rejects_bad_values(kw):
    with pytest.raises(ValueError):
        FillConfig(**kw)


@pytest.mark.slow
@pytest.mark.skipif(not HARD.is_dir(), reason=f"needs the hard dev captures ({HARD} is absent)")
def test_fill_lowers_the_error_where_corners_are_sparse():
    # subject_03: a turned head (-18 deg) in front of a beige board; its cheek and jaw have
    # few corners. Measured: rigid p90 1.9 mm without the fill, 1.4 mm with it.
    sub = HARD / "subject_03"
    cap, gt, five = io.read_capture(sub / "capture"), read_ground_truth(sub), read_gt_five_points(sub)
    gt_lm = np.array([five[k] for k in io.KEY_POINT_NAMES])
    out = {}
    for enabled in (False, True):
        cfg = build_config()
        cfg = dataclasses.replace(cfg, stereo=dataclasses.replace(cfg.stereo, fill=FillConfig(enabled=enabled)))
        rec = reconstruct(cap, cfg)
        pred_lm = rec.vertices_cam_mm[[rec.template.key_points[k] for k in io.KEY_POINT_NAMES]]
        out[enabled] = scan_to_mesh(gt.mesh_vertices_mm, five["nose_tip"], rec.vertices_cam_mm, rec.template.faces,
                                    landmark_pairs=(gt_lm, pred_lm))["rigid"]
    assert out[True]["p90"] < out[False]["p90"] - 0.25, out
    assert out[True]["median"] < out[False]["median"] + 0.02, out
