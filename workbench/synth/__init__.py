"""Synthetic captures for tests and demos: rendered faces and calibration boards.

A face capture is built from ``rig`` (the two cameras), ``scene`` (the textured face, the wall and
the render-only objects, with ``textures`` for their procedural albedo), ``conditions`` (clutter,
lens and camera effects of real captures), ``placement`` (where the face and the condition objects
go), ``raycast`` (the renderer) and ``capture`` (both views, the key points, test captures written
in the dev-set format); rotations and samplers come from :mod:`workbench.conversions`.
``board_synth`` renders calibration boards.

Public names are imported lazily from their modules (``import workbench.synth`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # board_synth
    "BoardViews": "board_synth",
    "board_camera": "board_synth",
    "board_texture": "board_synth",
    "random_board_poses": "board_synth",
    "render_board": "board_synth",
    "render_rig_views": "board_synth",
    "toed_in_rig": "board_synth",
    # rig
    "Camera": "rig",
    "StereoRig": "rig",
    "draw_general_rig": "rig",
    "intrinsics": "rig",
    "make_general_rig": "rig",
    "make_parallel_rig": "rig",
    "scaled_image": "rig",
    # scene
    "Ellipsoid": "scene",
    "LABELS": "scene",
    "NeckCylinder": "scene",
    "Panel": "scene",
    "Scene": "scene",
    "SubjectMesh": "scene",
    # conditions
    "CaptureConditions": "conditions",
    "PRESETS": "conditions",
    "ViewConditions": "conditions",
    "conditions_preset": "conditions",
    # placement
    "Placement": "placement",
    "head_frame_from_key_points": "placement",
    "place_condition_objects": "placement",
    "place_template": "placement",
    "template_placement": "placement",
    # raycast
    "RenderConfig": "raycast",
    "RenderedView": "raycast",
    "render_view": "raycast",
    "visible_from": "raycast",
    # capture
    "SyntheticCapture": "capture",
    "build_test_capture": "capture",
    "conditions_meta": "capture",
    "make_test_capture": "capture",
    "render_capture": "capture",
    "write_capture_folder": "capture",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
