"""Harris corners inside the face mask, refined to sub-pixel (paper §2.3).

Corners are taken with OpenCV's Harris detector (``goodFeaturesToTrack`` with
``useHarrisDetector=True``: Harris response, non-maximum suppression at ``min_distance_px``,
response at least ``quality_level`` of the strongest) inside the skin mask shrunk by
``border_px`` — corners on the face outline sit on the occluding contour, which is not the
same surface point in the two views, so they are left out. ``cornerSubPix`` then refines
each corner to sub-pixel accuracy (the positions it returns are integer otherwise, and a
0.5 px disparity error is ~2 mm of depth at 650 mm on the dev rigs).

The paper reconstructs 400-500 corners per face; the defaults ask for up to 1000 per image so
that 400-500 survive matching and verification.

References
----------
C. Harris, M. Stephens, "A combined corner and edge detector", Alvey Vision Conf. 1988.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.types import StageError

__all__ = ["CornersConfig", "Corners", "detect_corners"]


@dataclass(frozen=True)
class CornersConfig:
    """Settings of :func:`detect_corners`.

    max_corners      : keep at most this many strongest corners per image (1000: the paper's
                       400-500 reconstructed points after matching losses)
    quality_level    : minimum Harris response as a fraction of the strongest (3e-5: the
                       smooth astronaut texture gives only ~100 corners at 1e-3 and ~470 at
                       3e-5, the strongest response sitting on hair and eyes; match precision
                       on the dev set stayed >= 98 % at this level)
    min_distance_px  : non-maximum suppression radius (3 px; NCC patches overlap but stay
                       distinct after sub-pixel refinement)
    block_size_px    : Harris structure-tensor window (5)
    harris_k         : Harris k in det - k trace^2 (0.04, the usual value)
    border_px        : shrink the mask by this much before detection (occluding contour)
    subpix_window_px : half-size of the cornerSubPix search window (3 -> 7x7)
    min_corners      : fewer corners than this raise StageError (8: the 8-point minimum)
    """

    max_corners: int = 1000
    quality_level: float = 3e-5
    min_distance_px: float = 3.0
    block_size_px: int = 5
    harris_k: float = 0.04
    border_px: int = 6
    subpix_window_px: int = 3
    min_corners: int = 8


@dataclass(frozen=True, eq=False)
class Corners:
    """Corners of one image.

    uv_px    : (n, 2) float64, sub-pixel (u, v) = (column, row); integer = pixel centre
    response : (n,) float64, Harris response at the integer corner (relative units)
    """

    uv_px: np.ndarray
    response: np.ndarray

    def __post_init__(self):
        _checks.set_readonly(self, "uv_px", (-1, 2))
        _checks.set_readonly(self, "response", (len(self.uv_px),))


def detect_corners(gray: np.ndarray, mask: np.ndarray, config: CornersConfig | None = None) -> Corners:
    """Detect Harris corners inside ``mask`` with sub-pixel refinement.

    Parameters
    ----------
    gray : (h, w) uint8
        Grey image.
    mask : (h, w) bool
        Face mask (from :func:`workbench.stereo.segmentation.segment_skin`).
    config : CornersConfig, optional

    Returns
    -------
    Corners
        Sub-pixel positions, strongest first.

    Raises
    ------
    ValueError
        ``gray`` or ``mask`` has the wrong shape or dtype.
    StageError
        Fewer than ``config.min_corners`` corners were found.

    Examples
    --------
    >>> img = np.zeros((40, 40), np.uint8); img[10:30, 10:30] = 200
    >>> c = detect_corners(img, np.ones((40, 40), bool), CornersConfig(min_corners=4, border_px=0))
    >>> np.round(np.sort(c.uv_px[:, 0])).astype(int).tolist()
    [10, 10, 29, 29]
    """
    import cv2

    config = config or CornersConfig()
    gray = np.asarray(gray)
    mask = np.asarray(mask)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"gray must be an (h, w) uint8 image; got shape {gray.shape} dtype {gray.dtype}")
    if mask.shape != gray.shape or mask.dtype != bool:
        raise ValueError(f"mask must be a bool array of shape {gray.shape}; got shape {mask.shape} dtype {mask.dtype}")
    m = mask.astype(np.uint8)
    if config.border_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * config.border_px + 1,) * 2)
        m = cv2.erode(m, k)
    pts = cv2.goodFeaturesToTrack(
        gray, maxCorners=config.max_corners, qualityLevel=config.quality_level,
        minDistance=config.min_distance_px, mask=m, blockSize=config.block_size_px,
        useHarrisDetector=True, k=config.harris_k,
    )
    n = 0 if pts is None else len(pts)
    if n < config.min_corners:
        raise StageError(
            "corners",
            f"{n} Harris corners inside a mask of {int(m.sum())} px, need >= {config.min_corners}; "
            f"lower corners.quality_level (now {config.quality_level:g}) or check the face mask",
        )
    pts = pts.reshape(-1, 2).astype(np.float32)
    resp = cv2.cornerHarris(gray, config.block_size_px, 3, config.harris_k)
    r = resp[np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)].astype(np.float64)
    w = config.subpix_window_px
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    pts = cv2.cornerSubPix(gray, pts.reshape(-1, 1, 2), (w, w), (-1, -1), crit).reshape(-1, 2)
    return Corners(pts.astype(np.float64), r)
