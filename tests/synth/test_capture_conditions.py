"""The pipeline under each condition of real captures, made by the synthetic rig.

One capture per condition (seed 0) of the template face with the procedural skin texture,
reconstructed with the pipeline defaults and measured against its exact mesh. Bounds are stated
per case; measured (seeds 0 and 1, rigid scan-to-mesh median / p90 mm, as-is median on metric
rigs):

=====================  ========  ======================  ==========
condition              rig       rigid median / p90      as-is
=====================  ========  ======================  ==========
none                   parallel  0.17-0.20 / 0.52-0.62   0.21
hand beside the face   parallel  0.17-0.20 / 0.52-0.62   0.21
beige board behind     parallel  0.17-0.20 / 0.52-0.61   0.21
wood panel behind      parallel  0.17-0.20 / 0.51-0.63   0.20-0.23
neck                   parallel  0.17-0.19 / 0.52-0.61   0.20-0.21
hair                   general   0.21-0.27 / 0.77-0.80   -
gain, cast, noise      parallel  0.18 / 0.57-0.58        0.19-0.20
defocus blur           general   0.22-0.26 / 0.77-1.03   -
JPEG 76 / 83           parallel  0.19-0.20 / 0.55-0.68   0.19-0.20
lens distortion        parallel  0.17-0.20 / 0.51-0.61   0.22
lens distortion        general   0.20-0.27 / 0.78-0.79   -
x2 resolution          parallel  0.17-0.21 / 0.48-0.67   0.18-0.21
head yaw +25 deg       parallel  0.20-0.22 / 0.67-0.81   0.21-0.22
head yaw -25 deg       general   0.21-0.31 / 0.63-0.79   -
=====================  ========  ======================  ==========

With the fill points (workbench/stereo/fill.py) these are 0.01-0.05 mm (median) and ~0.1 mm
(p90) above the corners alone: this rig's procedural skin gives corners everywhere, so the fill
adds only noise here, while on the dev captures, whose cheeks and jaw have few corners, it
lowers the hard set's p90 from 2.1 to 1.7 mm.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from workbench import io
from workbench.synth.capture import make_test_capture
from workbench.synth.conditions import conditions_preset
from workbench.eval.evaluation import read_ground_truth
from workbench.pipeline import build_config, reconstruct
from workbench.eval.scan_eval import read_gt_five_points, scan_to_mesh

CASES = [  # preset, rig, image scale, head yaw (None: the usual small one)
    ("none", "parallel", 1.0, None),
    ("hand", "parallel", 1.0, None),
    ("panel", "parallel", 1.0, None),
    ("wood_panel", "parallel", 1.0, None),
    ("neck", "parallel", 1.0, None),
    ("hair", "general", 1.0, None),
    ("photometric_mismatch", "parallel", 1.0, None),
    ("defocus_blur", "general", 1.0, None),
    ("jpeg_artefacts", "parallel", 1.0, None),
    ("lens_distortion", "parallel", 1.0, None),
    ("lens_distortion", "general", 1.0, None),
    ("none", "parallel", 2.0, None),
    ("none", "parallel", 1.0, 25.0),
    ("none", "general", 1.0, -25.0),
]


def _run(tmp_path, preset, rig, scale, yaw, seed=0):
    c = conditions_preset(preset)
    if yaw is not None:
        c = dataclasses.replace(c, head_yaw_deg=yaw)
    d = make_test_capture(tmp_path / "cap", rig=rig, conditions=c, seed=seed, image_scale=scale)
    cap = io.read_capture(d / "capture")
    rec = reconstruct(cap, build_config())
    gt, five = read_ground_truth(d), read_gt_five_points(d)
    gt_lm = np.array([five[k] for k in io.KEY_POINT_NAMES])
    pred_lm = rec.vertices_cam_mm[[rec.template.key_points[k] for k in io.KEY_POINT_NAMES]]
    e = scan_to_mesh(gt.mesh_vertices_mm, five["nose_tip"], rec.vertices_cam_mm, rec.template.faces,
                     landmark_pairs=(gt_lm, pred_lm))
    return d, cap, rec, e


@pytest.mark.slow
@pytest.mark.parametrize("preset,rig,scale,yaw", CASES,
                         ids=[f"{p}-{r}-x{s:g}" + (f"-yaw{y:+g}" if y is not None else "") for p, r, s, y in CASES])
def test_condition(tmp_path, preset, rig, scale, yaw):
    d, cap, rec, e = _run(tmp_path, preset, rig, scale, yaw)
    assert e["rigid"]["median"] < (0.45 if rig == "general" else 0.3), e["rigid"]
    assert e["rigid"]["p90"] < (1.2 if rig == "general" else 0.9), e["rigid"]
    if rig == "parallel":
        assert e["as_is"]["median"] < 0.35, e["as_is"]
    assert len(rec.points_cam_mm) > 300


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["hand", "panel", "neck", "hair"])
def test_clutter_stays_out_of_the_face_mask(tmp_path, preset):
    """Skin-coloured things that are not face (a hand, a board behind the head, a neck, hair)
    stay out of the mask and the corners: the mask's precision against the true face mask."""
    rig = "general" if preset == "hair" else "parallel"
    d, cap, rec, _ = _run(tmp_path, preset, rig, 1.0, None)
    for side in ("left", "right"):
        gt = io.read_image_rgb(d / "gt" / f"mask_{side}.png")[..., 0] > 127
        m = getattr(rec.sparse, f"skin_{side}").mask
        assert (m & gt).sum() / m.sum() > 0.95, side          # measured 0.97-0.99
        assert (m & gt).sum() / gt.sum() > 0.8, side           # and most of the face is kept
    # every reconstructed corner lies on the face, none on the clutter
    gt_l = io.read_image_rgb(d / "gt" / "mask_left.png")[..., 0] > 127
    u, v = np.round(rec.sparse.uv_left_px).astype(int).T
    assert gt_l[v, u].mean() > 0.98


def test_general_rig_with_known_baseline_is_metric(tmp_path):
    """baseline_mm in a general rig's calib.json makes the result metric with no size prior."""
    import json

    d = make_test_capture(tmp_path / "cap", rig="general", seed=0)
    calib = json.loads((d / "capture" / "calib.json").read_text())
    calib["baseline_mm"] = json.loads((d / "gt" / "extrinsics.json").read_text())["baseline_mm"]
    (d / "capture" / "calib.json").write_text(json.dumps(calib))
    cap = io.read_capture(d / "capture")
    rec = reconstruct(cap, build_config())
    assert rec.sparse.metric and rec.scale_source == "baseline_mm of calib.json (general rig)"
    gt, five = read_ground_truth(d), read_gt_five_points(d)
    e = scan_to_mesh(gt.mesh_vertices_mm, five["nose_tip"], rec.vertices_cam_mm, rec.template.faces)
    assert e["rigid"]["median"] < 0.45
    # the size prior is not used: the fitted scale is the data's
    assert abs(rec.mm_per_stereo_unit - 1.0) < 1e-12
