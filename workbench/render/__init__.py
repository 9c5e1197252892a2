"""Offscreen images: one renderer (Open3D ray casting on the CPU).

Public names are imported lazily from their modules (``import workbench.render`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # rendering
    "RenderResult": "rendering",
    "SurfaceHits": "rendering",
    "ViewCamera": "rendering",
    "calibrated_camera": "rendering",
    "image_grid": "rendering",
    "overlay_on_image": "rendering",
    "render_mesh": "rendering",
    "render_mesh_layers": "rendering",
    "render_points": "rendering",
    "sample_bilinear": "rendering",
    "surface_depth": "rendering",
    "view_camera": "rendering",
    "visible_surface": "rendering",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
