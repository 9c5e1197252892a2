"""Worked example captures of the paper's three acquisition set-ups (§2.1), made by the synthetic rig.

``workbench make-setup-examples OUT_DIR`` runs :func:`run`.

One subject (drawn from ``--seed`` as :func:`workbench.synth.capture.build_test_capture` draws it)
is captured three ways, each in its own folder in the dev-set format (``capture/`` what a user
has, ``gt/`` the exact ground truth) with the calibration-board images its camera(s) would take:

  a_stereo_rig/    two cameras side by side, toed in (the ``calib_dev`` rig: f ~ 990 px, 96 mm,
                   3.9°, real lens distortion): boards/left_*.png + right_*.png;
                   capture/calib.json rig "calibrated"
  b_camera_slide/  one camera (the rig's left one) slid ``--slide-mm`` along its own x axis,
                   perpendicular to its optical axis: boards/left_*.png;
                   capture/calib.json rig "parallel" (both K equal, baseline = the slide)
  c_head_turn/     the same camera, fixed, while the head turns ``--turn-deg`` about a vertical
                   axis 95 mm behind the nose tip: boards/left_*.png; capture/calib.json rig
                   "general" (no baseline_mm: nobody measures how far the head turned)

Each ``capture/calib.json`` holds the true calibration, ``capture/landmarks.json`` the five points
as clicked (exact projection + 1 px noise). ``docs/ACQUISITION.md`` gives the commands that
replace calib.json by one calibrated from ``boards/`` and reconstruct each capture, and the
accuracy measured that way. In the head-turn capture the light and the wall stay fixed relative
to the camera, as they do in a real room: the face's shading changes between the two views, the
wall does not move; everything else is rendered exactly as the synthetic rig renders (ray cast,
3 x 3 supersampling, sensor noise 1 grey level).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench import io

SETUPS = ("a_stereo_rig", "b_camera_slide", "c_head_turn")
BOARD = dict(inner_corners=(9, 6), square_mm=25.0)   # 10 x 7 squares of 25 mm: calibrate.py --board 9x6 --square-mm 25
PIVOT_BEHIND_NOSE_MM = 95.0  # head yaw turns about the neck, roughly this far behind the nose tip


def _moved(mesh, R: np.ndarray, t: np.ndarray):
    """The textured mesh moved rigidly: X -> R X + t (left frame, mm)."""
    from workbench.synth.scene import SubjectMesh

    return SubjectMesh(mesh.vertices_left_mm @ R.T + t, mesh.faces, mesh.uvs, mesh.texture_rgb)


def _subject(seed: int, centre_x_mm: float):
    """The seed's subject (mesh, scene, meta), its face centre moved to x = centre_x_mm."""
    from workbench.synth.capture import build_test_capture

    base, meta = build_test_capture(rig="parallel", seed=seed, supersampling=1, click_noise_px=0.0)
    c = np.asarray(meta["face_centre_left"], float)
    shift = np.array([centre_x_mm - c[0], 0.0, 0.0])
    mesh = _moved(base.mesh, np.eye(3), shift)
    meta = dict(meta)
    m2l = meta["model_to_left_camera"]
    meta["model_to_left_camera"] = {**m2l, "t": (np.asarray(m2l["t"]) + shift).round(6).tolist()}
    meta["face_centre_left"] = (c + shift).round(6).tolist()
    return mesh, base.scene, meta


def _write(out: Path, capture, meta: dict, setup: dict, board_views, calib_note: str) -> None:
    from workbench.synth.capture import write_capture_folder

    meta = {**meta, "name": out.name, "generator": "pipelines/make_setup_examples.py", "setup": setup,
            "click_noise_px": capture.click_noise_px, "hard_conditions": [], "hard_details": {},
            "render_only_objects": {"names": []}}
    meta["renderer"] = {**meta["renderer"], "supersampling": 3}
    meta["rig"] = {"type": capture.rig.rig, "baseline_mm": capture.rig.baseline_mm, "note": calib_note}
    write_capture_folder(out, capture, meta)
    for i, img in enumerate(board_views.left):
        io.write_image_rgb(out / "boards" / f"left_{i:02d}.png", img)
    for i, img in enumerate(board_views.right):
        io.write_image_rgb(out / "boards" / f"right_{i:02d}.png", img)


def _head_turn_capture(mesh, scene, camera, turn_deg: float, key_vertices, config, seed: int,
                       click_noise_px: float = 1.0):
    """A fixed camera, the head turned by ``turn_deg`` about a vertical axis behind the nose.

    Both images come from one camera; the second shows the turned head under the same light and
    in front of the same wall. Relative to the face, that is a second camera at
    ``X_cam = R X + t`` with R = the turn and t = p - R p (p: the pivot), which is the rig
    written to the ground truth (gt/extrinsics.json); capture/calib.json says only "general".
    """
    from workbench.io import KEY_POINT_NAMES
    from workbench.synth.capture import SyntheticCapture
    from workbench.conversions import bilinear_with_spread
    from workbench.synth.placement import head_frame_from_key_points
    from workbench.synth.raycast import render_view
    from workbench.synth.rig import Camera, StereoRig

    kv = np.array([key_vertices[n] for n in KEY_POINT_NAMES], np.int64)
    frame = head_frame_from_key_points(mesh.vertices_left_mm, kv)
    nose = mesh.vertices_left_mm[key_vertices["nose_tip"]]
    pivot = nose - PIVOT_BEHIND_NOSE_MM * frame.R_left_from_template[:, 2]  # (3,): behind the face
    a = np.deg2rad(turn_deg)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])  # about the camera's y
    t = pivot - R @ pivot
    s_left, s_right, s_click = (int(x.generate_state(1)[0]) for x in np.random.SeedSequence(seed).spawn(3))
    left = render_view(mesh, camera, scene, config, s_left)
    right = render_view(_moved(mesh, R, t), camera, scene, config, s_right)
    rig = StereoRig("general", camera, Camera(camera.K, R, t, camera.image_size_px, camera.dist_coeffs))
    xyz = mesh.vertices_left_mm[kv]
    uv_l, uv_r = rig.left.project(xyz), rig.right.project(xyz)
    vis = [np.abs(bilinear_with_spread(v.depth_mm, uv)[0] - cam.to_cam(xyz)[:, 2]) < 2.0
           for v, uv, cam in ((left, uv_l, rig.left), (right, uv_r, rig.right))]
    rng = np.random.default_rng(s_click)
    click_l = uv_l + rng.normal(0.0, click_noise_px, (5, 2))
    click_r = uv_r + rng.normal(0.0, click_noise_px, (5, 2))
    cap = SyntheticCapture(mesh, rig, left, right, kv, uv_l, uv_r, click_l, click_r, vis[0], vis[1],
                           float(click_noise_px), scene)
    return cap, pivot


def run(out_dir: Path, seed: int = 7, views: int = 15, slide_mm: float = 80.0, turn_deg: float = 15.0) -> list[Path]:
    """Write the three example folders under ``out_dir``; returns their paths."""
    from workbench.synth.board_synth import render_rig_views, toed_in_rig
    from workbench.acquire.calibration import BoardSpec
    from workbench.synth.capture import render_capture
    from workbench.synth.raycast import RenderConfig
    from workbench.synth.rig import Camera, StereoRig
    from workbench.template import load_template

    if not 20.0 <= slide_mm <= 300.0:
        raise ValueError(f"slide_mm must lie in [20, 300] mm; got {slide_mm}")
    if not 5.0 <= abs(turn_deg) <= 25.0:
        raise ValueError(f"turn_deg must lie in [5, 25] degrees (either sign); got {turn_deg}")
    if views < 6:
        raise ValueError(f"views must be >= 6 board images; got {views}")
    board = BoardSpec(**BOARD)
    key = load_template("full").key_points
    config = RenderConfig(supersampling=3)
    brig = toed_in_rig()                  # the calib_dev-like toed-in rig of the boards
    cam_l, cam_r = brig.left, brig.right
    paths = []

    # (a) a stereo rig: two cameras, any known pose (calibrated by stereoCalibrate)
    out = out_dir / SETUPS[0]
    mesh, scene, meta = _subject(seed, -0.5 * float(brig.t_right_from_left_mm[0]))
    cap = render_capture(mesh, StereoRig("calibrated", cam_l, cam_r), key, scene, config, seed + 1)
    boards = render_rig_views(brig, board, views, seed=seed + 2)
    _write(out, cap, meta, {"set_up": "a: stereo rig (two cameras, toed in; calibrated)",
                            "paper": "Mallick & Trivedi §2.1, calibrated stereo pair"}, boards,
           "two cameras; R, t from stereo calibration (the true ones in capture/calib.json)")
    paths.append(out)

    # (b) one camera slid perpendicular to its optical axis by a known distance
    out = out_dir / SETUPS[1]
    mesh, scene, meta = _subject(seed, 0.5 * slide_mm)
    slid = Camera(cam_l.K, np.eye(3), np.array([-float(slide_mm), 0.0, 0.0]), cam_l.image_size_px, cam_l.dist_coeffs)
    cap = render_capture(mesh, StereoRig("parallel", cam_l, slid), key, scene, config, seed + 3)
    boards = render_rig_views(brig, board, views, stereo=False, seed=seed + 4)
    _write(out, cap, meta, {"set_up": f"b: one camera slid {slide_mm:g} mm along its x axis",
                            "slide_mm": float(slide_mm), "paper": "Mallick & Trivedi §2.1, one camera translated"},
           boards, "one camera: R = I, t = (-slide, 0, 0), both K and distortion equal")
    paths.append(out)

    # (c) one fixed camera while the head turns
    out = out_dir / SETUPS[2]
    mesh, scene, meta = _subject(seed, 0.0)
    cap, pivot = _head_turn_capture(mesh, scene, cam_l, turn_deg, key, config, seed + 5)
    boards = render_rig_views(brig, board, views, stereo=False, seed=seed + 6)
    _write(out, cap, meta, {"set_up": f"c: one fixed camera, the head turned {turn_deg:g} deg",
                            "turn_deg": float(turn_deg), "pivot_left_mm": pivot.round(4).tolist(),
                            "pivot_behind_nose_mm": PIVOT_BEHIND_NOSE_MM,
                            "equivalent_baseline_mm": cap.rig.baseline_mm,
                            "paper": "Mallick & Trivedi §2.1, fixed camera, the subject turns"},
           boards, "one fixed camera; gt/extrinsics.json is the head's motion seen as a camera motion")
    paths.append(out)
    return paths
