"""Template fitting (paper §2.5-2.6): alignment of the template to the sparse points,
correspondence, parameter estimation (deformation); building the template files. The template
itself is base data (:mod:`workbench.template`) and the reconstruct stage that chains the front
end and the fit is :mod:`workbench.pipeline`.

Public names are imported lazily from their modules (``import workbench.fit`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # alignment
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
    # template_build
    "build_full_template": "template_build",
    "build_paper_template": "template_build",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
