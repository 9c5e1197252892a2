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
    # synthetic
    "Camera": "synthetic",
    "CaptureConditions": "synthetic",
    "Ellipsoid": "synthetic",
    "NeckCylinder": "synthetic",
    "Panel": "synthetic",
    "Placement": "synthetic",
    "RenderConfig": "synthetic",
    "RenderedView": "synthetic",
    "Scene": "synthetic",
    "StereoRig": "synthetic",
    "SyntheticCapture": "synthetic",
    "SubjectMesh": "synthetic",
    "ViewConditions": "synthetic",
    "bilinear_depth": "synthetic",
    "build_test_capture": "synthetic",
    "conditions_meta": "synthetic",
    "conditions_preset": "synthetic",
    "draw_general_rig": "synthetic",
    "head_frame_from_key_points": "synthetic",
    "intrinsics": "synthetic",
    "make_general_rig": "synthetic",
    "make_parallel_rig": "synthetic",
    "make_test_capture": "synthetic",
    "place_condition_objects": "synthetic",
    "place_template": "synthetic",
    "render_capture": "synthetic",
    "render_view": "synthetic",
    "scaled_image": "synthetic",
    "template_placement": "synthetic",
    "write_capture_folder": "synthetic",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
