"""Synthetic captures for tests and demos: rendered faces and calibration boards.

Public names are imported lazily from their modules (``import workbench.synth`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # board_synth
    "BoardViews": "board_synth",
    "SyntheticCamera": "board_synth",
    "SyntheticRig": "board_synth",
    "board_texture": "board_synth",
    "random_board_poses": "board_synth",
    "render_board": "board_synth",
    "render_rig_views": "board_synth",
    "toed_in_rig": "board_synth",
    # capture
    "Camera": "capture",
    "CaptureConditions": "capture",
    "Ellipsoid": "capture",
    "NeckCylinder": "capture",
    "Panel": "capture",
    "Placement": "capture",
    "RenderConfig": "capture",
    "RenderedView": "capture",
    "Scene": "capture",
    "StereoRig": "capture",
    "SyntheticCapture": "capture",
    "SubjectMesh": "capture",
    "ViewConditions": "capture",
    "bilinear_depth": "capture",
    "build_test_capture": "capture",
    "conditions_meta": "capture",
    "conditions_preset": "capture",
    "draw_general_rig": "capture",
    "head_frame_from_key_points": "capture",
    "intrinsics": "capture",
    "make_general_rig": "capture",
    "make_parallel_rig": "capture",
    "make_test_capture": "capture",
    "place_condition_objects": "capture",
    "place_template": "capture",
    "render_capture": "capture",
    "render_view": "capture",
    "scaled_image": "capture",
    "template_placement": "capture",
    "write_capture_folder": "capture",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
