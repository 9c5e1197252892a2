"""Template fitting (paper §2.5-2.6): the face template, alignment of the template to the
sparse points, correspondence, parameter estimation (deformation) and the reconstruct stage
that chains the front end and the fit; automatic key points.

Public names are imported lazily from their modules (``import workbench.fit`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # alignment
    "Similarity": "alignment",
    "box_scale": "alignment",
    "horn_similarity": "alignment",
    "project": "alignment",
    # correspondence
    "Correspondence": "correspondence",
    "CorrespondenceConfig": "correspondence",
    "hungarian_correspondence": "correspondence",
    # deformation
    "FitConfig": "deformation",
    "FitResult": "deformation",
    "fit_template": "deformation",
    "uniform_laplacian": "deformation",
    "vertex_normals": "deformation",
    # landmarks_auto
    "AutoLandmarks": "landmarks_auto",
    "AutoLandmarksConfig": "landmarks_auto",
    "EXTRA_HINT": "landmarks_auto",
    "REFINE_METHODS": "landmarks_auto",
    "detect_face_mesh": "landmarks_auto",
    "detect_key_points": "landmarks_auto",
    "detector_name": "landmarks_auto",
    "landmarks_json": "landmarks_auto",
    "overlay_image": "landmarks_auto",
    "read_capture_auto": "landmarks_auto",
    # reconstruct
    "ReconstructConfig": "reconstruct",
    "Reconstruction": "reconstruct",
    "align_template": "reconstruct",
    "build_config": "reconstruct",
    "params_json": "reconstruct",
    "reconstruct": "reconstruct",
    # template
    "Parameter": "template",
    "Template": "template",
    "load_template": "template",
    "template_from_json": "template",
    "template_to_json": "template",
    # template_build
    "build_full_template": "template_build",
    "build_paper_template": "template_build",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
