"""Stereo front end (paper §2.1-2.4): skin segmentation, Harris corners, corner matching
(SVD / relaxation / SIFT), the normalised working pair, and two-view geometry and depth
-> verified sparse 3-D face points.

Public names are imported lazily from their modules (``import workbench.stereo`` stays cheap).
"""
from __future__ import annotations

from workbench._lazy import lazy_exports

_EXPORTS = {
    # corners
    "Corners": "corners",
    "CornersConfig": "corners",
    "detect_corners": "corners",
    # matching
    "CORNER_MATCHERS": "matching",
    "METHODS": "matching",
    "Matches": "matching",
    "MatchingConfig": "matching",
    "match_corners": "matching",
    # epipolar (verification)
    "Verification": "epipolar",
    "verify_matches": "epipolar",
    # affine (refinement, guided matching)
    "local_affines": "affine",
    "predict_right": "affine",
    "refine_affine": "affine",
    "warped_ncc": "affine",
    # segmentation
    "DEFAULT_SKIN_MODEL": "segmentation",
    "SegmentationConfig": "segmentation",
    "SkinModel": "segmentation",
    "SkinResult": "segmentation",
    "segment_skin": "segmentation",
    # two_view
    "SparseResult": "two_view",
    "StereoConfig": "two_view",
    "TwoViewGeometry": "depth",
    "reconstruct_sparse": "two_view",
    "triangulate": "depth",
    "triangulate_raw": "two_view",
    # working
    "FacePose2D": "working",
    "WORKING_PX_PER_MM": "working",
    "WorkingConfig": "working",
    "WorkingPair": "working",
    "WorkingView": "working",
    "face_pose_2d": "working",
    "face_region_mask": "working",
    "make_working_pair": "working",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
