"""Reports: self-contained HTML pages and charts from PNGs and numbers.

Public names are imported lazily from their modules (``import workbench.report`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # calibration
    "calibration_report": "calibration",
    "contact_sheet": "calibration",
    "detection_png": "calibration",
    "distortion_field_png": "calibration",
    "model_comparison_rows": "calibration",
    "per_view_errors_png": "calibration",
    "write_calibration_report": "calibration",
    # html
    "Report": "html",
    "colorbar_png": "html",
    "colormap_rgb": "html",
    "format_value": "html",
    "histogram_png": "html",
    "mesh_viewer_html": "html",
    # smoothing
    "smoothing_report": "smoothing",
    "template_axes": "smoothing",
    "write_smoothing_figures": "smoothing",
    # pages
    "animate_report": "pages",
    "capture_label": "pages",
    "demo_index": "pages",
    "match_figure": "pages",
    "reconstruct_report": "pages",
    "sample_texture": "pages",
    "skin_figure": "pages",
    "stereo_page": "pages",
    # track
    "filmstrip": "track",
    "svg_plot": "track",
    "track_report": "track",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
