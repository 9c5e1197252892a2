"""Skin segmentation in normalised chromaticity (paper §2.2, fig 2).

Each pixel is mapped to chromaticity ``r = R / (R + G + B)``, ``g = G / (R + G + B)``, where
skin colour of different people clusters tightly (Yang & Waibel). Skin is modelled by a
bivariate Gaussian ``N(m, Σ)`` in ``(r, g)``; a pixel is skin when its Mahalanobis distance
to ``m`` is at most ``SegmentationConfig.mahalanobis_max`` (equivalently, its probability is
at least ``exp(-d²/2)`` of the peak). The biggest connected blob is kept, its holes (eyes,
brows, nostrils) are filled, and the face box is read from the row and column sums of the
mask with a threshold, as the paper does.

Adaptation (Yang, Lu & Waibel's adaptive skin model): the default model finds a first blob;
the Gaussian is then refitted to the pixels of that blob and the image is segmented again
with the refitted model, which follows the capture's own skin tone and lighting.

The default model :data:`DEFAULT_SKIN_MODEL` was estimated from data: the pooled (r, g) of
all pixels inside ``gt/mask_left.png`` of the four stereo_dev subjects (two real-photo skin
textures, astronaut and breakingbad; 191 k pixels). The grey/blue walls of that data lie only
2-3 standard deviations from this mean (grey has r = g = 1/3), so the threshold is tight
(2.0) and the blob's holes (eyes, brows, lips darker than the threshold) are filled.

References
----------
S. Mallick, M. Trivedi, "Parametric face modeling and affect synthesis", UCSD CVRR.
J. Yang, A. Waibel, "A real-time face tracker", WACV 1996.
J. Yang, W. Lu, A. Waibel, "Skin-color modeling and adaptation", ACCV 1998.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.types import StageError

__all__ = ["SkinModel", "SkinResult", "SegmentationConfig", "DEFAULT_SKIN_MODEL", "segment_skin"]


@dataclass(frozen=True, eq=False)
class SkinModel:
    """A bivariate Gaussian of skin in normalised chromaticity.

    mean_rg : (2,) float64, mean of (r, g) = (R, G) / (R + G + B), unitless
    cov_rg  : (2, 2) float64, covariance of (r, g), symmetric positive definite
    source  : where the numbers came from (free text, written to reports)
    """

    mean_rg: np.ndarray
    cov_rg: np.ndarray
    source: str = ""

    def __post_init__(self):
        _checks.set_readonly(self, "mean_rg", (2,))
        _checks.set_readonly(self, "cov_rg", (2, 2))
        c = self.cov_rg
        if abs(c[0, 1] - c[1, 0]) > 1e-12 or c[0, 0] <= 0 or np.linalg.det(c) <= 0:
            raise ValueError(f"cov_rg must be symmetric positive definite; got {c.tolist()}")

    def to_json(self) -> dict:
        return {"mean_rg": self.mean_rg.tolist(), "cov_rg": self.cov_rg.tolist(), "source": self.source}


DEFAULT_SKIN_MODEL = SkinModel(
    mean_rg=np.array([0.41115, 0.32161]),
    cov_rg=np.array([[1.5818e-3, -1.5030e-4], [-1.5030e-4, 3.5214e-4]]),
    source="stereo_dev gt/mask_left.png pixels of subjects 01-04 (astronaut, breakingbad textures), "
    "pooled (191 k px)",
)
"""Default skin model; see the module docstring for its source."""


@dataclass(frozen=True)
class SegmentationConfig:
    """Settings of :func:`segment_skin`.

    mahalanobis_max   : skin when the Mahalanobis distance to the model is at most this;
                        2.0 keeps 86 % of a 2-D Gaussian's mass (90-93 % of the dev face
                        pixels) and < 0.5 % of the dev walls; holes are filled afterwards
    adapt             : refit the skin Gaussian on the first blob, fit a background Gaussian
                        to the pixels away from it, and segment again by the likelihood
                        ratio of the two (Yang et al.'s adaptation, made two-class because
                        the dev walls are close to skin in (r, g))
    adapt_mahalanobis_max : after adaptation, skin pixels must also lie within this distance
                        of the refitted skin Gaussian; 5.0 (the ratio test does the work)
    background_gap_px : background pixels for the adapted background model are those
                        farther than this from the first blob
    dark_hole_fraction: filled holes keep out pixels darker than this fraction of the
                        blob's median brightness (the open mouth; eyes stay in the mask)
    min_blob_fraction : the biggest blob must cover at least this fraction of the image,
                        else StageError (0.01 of 640x480 = 3072 px; a face here is ~45 k px)
    box_threshold     : a row/column belongs to the box when its mask sum is at least this
                        fraction of the largest row/column sum (paper fig 2)
    open_radius_px    : radius of the morphological opening that detaches thin skin-coloured
                        bridges (hair, background speckle) from the face before blob labelling
    region_margin     : with clicked landmarks, the face oval they imply (the template's
                        projected surface) grown by this fraction of the face scale (the rms
                        distance of the projected template from its centre) bounds the mask:
                        necks, boards behind the head and hands beside it stay out
    hair_brightness_fraction: with landmarks, pixels darker than this fraction of the face's
                        median brightness are not skin (dark hair has skin's chromaticity)
    region_chin_mm    : and its lower border is pulled in by this much (template mm): below the
                        chin the neck continues the skin, so losing a little chin beats
                        taking neck
    region_forehead_mm: the oval also extends this far up the forehead (template mm): the
                        template stops below most hairlines
    seed_mahalanobis_max : with landmarks, the adapted model is seeded from the pixels of the
                        face oval within this distance of the default model (loose: colour casts)
    min_seed_fraction : and at least this fraction of the oval must be such pixels, else
                        there is no face there (a wall, a greyscale image)
    outer_mahalanobis_max, outer_brightness_fraction : outside the template's silhouette (the
                        forehead extension and the margin) a pixel is skin only within this
                        distance of the adapted model and this bright relative to the face:
                        hair of a skin-like hue is darker or off-colour there
    core_fraction, min_part_fraction : other blobs join the face when this fraction of them lies
                        inside the template's silhouette and they have at least this fraction of
                        the clicked blob's area
    min_landmarks_in_blob : with landmarks, the face blob is the skin blob that holds the most
                        clicked points, and it must hold at least this many
    """

    mahalanobis_max: float = 2.0
    adapt: bool = True
    adapt_mahalanobis_max: float = 5.0
    background_gap_px: int = 15
    dark_hole_fraction: float = 0.3
    min_blob_fraction: float = 0.01
    box_threshold: float = 0.1
    open_radius_px: int = 2
    region_margin: float = 0.03
    region_forehead_mm: float = 25.0
    region_chin_mm: float = 8.0
    hair_brightness_fraction: float = 0.3
    seed_mahalanobis_max: float = 2.5
    min_seed_fraction: float = 0.15
    min_landmarks_in_blob: int = 3
    core_fraction: float = 0.5
    outer_mahalanobis_max: float = 3.0
    outer_brightness_fraction: float = 0.6
    min_part_fraction: float = 0.02


@dataclass(frozen=True, eq=False)
class SkinResult:
    """Face mask of one image.

    mask         : (h, w) bool, True on the face blob (holes filled)
    box_px       : (u0, v0, u1, v1) int, inclusive pixel bounds of the face box (u = column)
    model        : the SkinModel that produced ``mask`` (the adapted one when adaptation ran)
    seed_model   : the model segmentation started from
    skin_fraction: fraction of image pixels in ``mask``
    """

    mask: np.ndarray
    box_px: tuple[int, int, int, int]
    model: SkinModel
    seed_model: SkinModel
    skin_fraction: float

    def __post_init__(self):
        h, w = np.shape(self.mask)[:2]
        _checks.set_readonly(self, "mask", (h, w), bool)

    def to_json(self) -> dict:
        return {
            "box_px_u0_v0_u1_v1": list(self.box_px),
            "skin_fraction": self.skin_fraction,
            "model": self.model.to_json(),
            "seed_model": self.seed_model.to_json(),
        }


def _chromaticity(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h, w) float32 planes r and g of the chromaticity, and the (h, w) float32 brightness R + G + B."""
    import cv2

    R, G, B = cv2.split(rgb)
    brightness = cv2.add(cv2.add(R, G, dtype=cv2.CV_32F), B, dtype=cv2.CV_32F)  # exact: integers < 2^24
    s = np.maximum(brightness, np.float32(1.0))  # black pixels (s = 0): r = g = 0, far from skin
    return cv2.divide(R, s, dtype=cv2.CV_32F), cv2.divide(G, s, dtype=cv2.CV_32F), brightness


def _mahalanobis2(r: np.ndarray, g: np.ndarray, model: SkinModel) -> np.ndarray:
    inv = np.linalg.inv(model.cov_rg)
    dx = r - np.float32(model.mean_rg[0])  # (h, w)
    dy = g - np.float32(model.mean_rg[1])
    # the 2x2 quadratic form written out: several times faster than einsum on images
    return np.float32(inv[0, 0]) * dx * dx + np.float32(inv[0, 1] + inv[1, 0]) * dx * dy + np.float32(inv[1, 1]) * dy * dy


def _fill_holes(blob: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels off ``blob`` that no 4-connected path of off-blob pixels joins to the border."""
    import cv2

    h, w = blob.shape
    # one frame of background around the image joins every border-touching background component
    m = np.zeros((h + 2, w + 2), np.uint8)
    m[1:-1, 1:-1] = blob
    cv2.floodFill(m, None, (0, 0), 1, flags=4)
    return m[1:-1, 1:-1] == 0


def _biggest_blob(skin: np.ndarray, open_radius_px: int, dark: np.ndarray | None = None) -> np.ndarray:
    import cv2

    m = skin.astype(np.uint8)
    if open_radius_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_radius_px + 1,) * 2)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros_like(skin)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    blob = labels == best
    # fill holes: background components that do not touch the image border
    hole = _fill_holes(blob)
    if dark is not None:
        hole &= ~dark
    return blob | hole


def _skin_not_background(r, g, used: SkinModel, d_skin: np.ndarray, far: np.ndarray, config) -> np.ndarray:
    """(h, w) bool: within ``config.adapt_mahalanobis_max`` of the adapted skin model ``used``
    (``d_skin`` its squared Mahalanobis distance per pixel) and, when at least 10 pixels lie
    ``far`` (uint8 mask) from the face, more likely skin than the Gaussian of those background
    pixels (log-likelihood ratio > 0)."""
    import cv2

    skin = d_skin <= config.adapt_mahalanobis_max ** 2
    if cv2.countNonZero(far) >= 10:
        bg_mean, bg_cov, _ = _masked_gaussian(r, g, far)
        bg = SkinModel(bg_mean, bg_cov)
        llr = (0.5 * _mahalanobis2(r, g, bg) - 0.5 * d_skin
               + 0.5 * np.log(np.linalg.det(bg.cov_rg) / np.linalg.det(used.cov_rg)))
        skin &= llr > 0
    return skin


def _masked_gaussian(r: np.ndarray, g: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean (2,), sample covariance (2, 2) and count of (r, g) over ``mask`` ((h, w) uint8).

    Masked ``cv2.meanStdDev`` / ``cv2.mean`` passes (double accumulators) instead of copying the
    selected pixels; the cross moment is taken about the float32-rounded mean, where the
    float32 differences are exact, so the numbers agree with ``np.cov`` of the selection to
    ~1e-12.
    """
    import cv2

    n = cv2.countNonZero(mask)
    mr, sr = (float(v[0, 0]) for v in cv2.meanStdDev(r, mask=mask))
    mg, sg = (float(v[0, 0]) for v in cv2.meanStdDev(g, mask=mask))
    cr, cg = np.float32(mr), np.float32(mg)
    cross = cv2.mean((r - cr) * (g - cg), mask=mask)[0] - (mr - float(cr)) * (mg - float(cg))
    ddof = n / max(n - 1, 1)  # population -> sample moments, as np.cov
    c01 = cross * ddof
    cov = np.array([[sr * sr * ddof, c01], [c01, sg * sg * ddof]]) + 1e-8 * np.eye(2)
    return np.array([mr, mg]), cov, n


def _masked_median(values: np.ndarray, mask: np.ndarray) -> float:
    """np.median of the integer-valued float32 ``values`` (0..765) where ``mask`` is set, by histogram."""
    import cv2

    hist = cv2.calcHist([values], [0], mask.view(np.uint8), [766], [0, 766]).ravel()
    cum = np.cumsum(hist)
    n = int(cum[-1])
    lo = int(np.searchsorted(cum, (n - 1) // 2 + 1))  # sorted index (n - 1) // 2
    hi = int(np.searchsorted(cum, n // 2 + 1))  # sorted index n // 2
    return 0.5 * (lo + hi)


def skin_box(mask: np.ndarray, threshold: float) -> tuple[int, int, int, int]:
    cols = mask.sum(axis=0)  # (w,)
    rows = mask.sum(axis=1)  # (h,)
    uc = np.flatnonzero(cols >= threshold * cols.max())
    vr = np.flatnonzero(rows >= threshold * rows.max())
    return int(uc[0]), int(vr[0]), int(uc[-1]), int(vr[-1])


def _robust_gaussian(r: np.ndarray, g: np.ndarray, mask: np.ndarray, rounds: int = 3, keep: float = 2.5):
    """Gaussian of (r, g) over ``mask`` refitted on its own inliers (within ``keep`` sigma) a few
    times, so that brows, lashes, glasses and lips inside the face oval do not widen it."""
    x, y = r[mask].astype(np.float64), g[mask].astype(np.float64)  # the selected pixels only
    sel = np.ones(len(x), bool)
    for i in range(rounds + 1):
        xs, ys = x[sel], y[sel]
        mean = np.array([xs.mean(), ys.mean()])
        cov = np.cov(xs, ys) + 1e-8 * np.eye(2)
        if i == rounds:
            break
        inv = np.linalg.inv(cov)
        dx, dy = x - mean[0], y - mean[1]
        inl = inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy <= keep ** 2
        if inl.sum() < 10:
            break
        sel = inl
    return mean, cov, int(sel.sum())


def _segment_guided(rgb, r, g, brightness, landmarks_px, region, core, config, model) -> SkinResult:
    """Skin segmentation bounded by the face oval and anchored on the clicked points."""
    import cv2

    from workbench.io import KEY_POINT_NAMES

    h, w = rgb.shape[:2]
    region = np.asarray(region, bool)
    if region.shape != (h, w):
        raise ValueError(f"face region must have shape {(h, w)}; got {region.shape}")
    # seed: oval pixels loosely skin-coloured under the default model (tolerates casts)
    seed = region & (_mahalanobis2(r, g, model) <= config.seed_mahalanobis_max ** 2)
    if cv2.countNonZero(seed.view(np.uint8)) < max(50, config.min_seed_fraction * cv2.countNonZero(region.view(np.uint8))):
        raise StageError("segmentation", f"no skin found: only {int(seed.sum())} of the {int(region.sum())} px of "
                         f"the face oval the clicks imply are skin-coloured (need "
                         f"{100 * config.min_seed_fraction:.0f} %); is the image in colour, the face lit and in "
                         f"view, and are the landmarks.json points on this image's face?")
    mean, cov, n_sel = _robust_gaussian(r, g, seed)
    used = SkinModel(mean, cov, source=f"adapted on the face oval ({n_sel} px) from: {model.source}")
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * config.background_gap_px + 1,) * 2)
    far = (cv2.dilate(region.view(np.uint8), k) == 0).view(np.uint8)
    d_skin = _mahalanobis2(r, g, used)
    skin = _skin_not_background(r, g, used, d_skin, far, config)
    skin &= region
    # hair has the chromaticity of skin but far less light (skin in shadow keeps ~45 %)
    seed_bright = _masked_median(brightness, seed & (d_skin <= 2.5 ** 2))
    skin &= brightness >= config.hair_brightness_fraction * seed_bright
    if core is not None:
        # beyond the template's own silhouette (up the forehead, where hair is) skin must match
        # the face closely: lit like it and of its colour
        outer = region & ~core
        skin &= ~outer | ((d_skin <= config.outer_mahalanobis_max ** 2)
                          & (brightness >= config.outer_brightness_fraction * seed_bright))
    dark = brightness < config.dark_hole_fraction * _masked_median(brightness, skin) if skin.any() else None
    m = skin.astype(np.uint8)
    if config.open_radius_px > 0:
        kk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * config.open_radius_px + 1,) * 2)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, kk)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    lm = np.asarray(landmarks_px, float)
    iu = np.clip(np.round(lm[:, 0]).astype(int), 0, w - 1)
    iv = np.clip(np.round(lm[:, 1]).astype(int), 0, h - 1)
    # a click on a lip corner or an eye corner may sit just off the skin: look a few px around
    rad = max(2, int(round(0.01 * max(h, w))))
    votes = np.zeros(n, int)
    hits = []
    for u, v in zip(iu, iv):
        patch = labels[max(v - rad, 0): v + rad + 1, max(u - rad, 0): u + rad + 1]
        ids = np.unique(patch[patch > 0])
        hits.append(ids)
        votes[ids] += 1
    best = int(np.argmax(votes)) if n > 1 else 0
    if n <= 1 or votes[best] < config.min_landmarks_in_blob:
        outside = [name for name, ids in zip(KEY_POINT_NAMES, hits) if best == 0 or best not in ids]
        sizes = sorted(stats[1:, cv2.CC_STAT_AREA].tolist(), reverse=True)[:3]
        raise StageError("segmentation", f"no skin blob holds the clicked points: {outside} fall outside the best "
                         f"blob (it holds {int(votes[best]) if n > 1 else 0} of 5; largest blobs {sizes} px inside a "
                         f"face oval of {int(region.sum())} px); check the landmarks are on this image's face and "
                         f"the face is lit")
    keep = np.zeros(n, bool)
    keep[best] = True
    if core is not None:
        # brows, glasses or a shadow can cut the forehead or a cheek off the clicked blob: other
        # blobs count when they lie mostly inside the template's own silhouette
        inside = np.bincount(labels[core], minlength=n)
        area = stats[:, cv2.CC_STAT_AREA]
        keep |= (inside >= config.core_fraction * area) & (area >= config.min_part_fraction * area[best])
        keep[0] = False
    blob = keep[labels]
    hole = _fill_holes(blob) & region
    if dark is not None:
        hole &= ~dark
    blob |= hole
    n_skin = int(blob.sum())
    return SkinResult(blob, skin_box(blob, config.box_threshold), used, model, n_skin / (h * w))


def segment_skin(rgb: np.ndarray, config: SegmentationConfig | None = None,
                 model: SkinModel | None = None, landmarks_px: np.ndarray | None = None,
                 face_region: np.ndarray | None = None, face_core: np.ndarray | None = None) -> SkinResult:
    """Segment the face as the biggest skin-coloured blob and find its box.

    Parameters
    ----------
    rgb : (h, w, 3) uint8
        RGB image.
    config : SegmentationConfig, optional
        Thresholds; defaults documented on :class:`SegmentationConfig`.
    model : SkinModel, optional
        Seed skin model; :data:`DEFAULT_SKIN_MODEL` when omitted.
    landmarks_px, face_region : (5, 2) float, (h, w) bool, optional
        The clicked points of this image and the face oval they imply
        (:func:`workbench.stereo.working.face_region_mask`, grown by the margin). Given both, the
        skin model is adapted on the oval, the mask is bounded by it, and the face is the skin
        blob holding the clicked points, not the biggest one (a board or a hand can be bigger).
    face_core : (h, w) bool, optional
        The template's silhouette alone: other skin blobs mostly inside it are face too (a
        forehead cut off by glasses).

    Returns
    -------
    SkinResult
        Mask, box (u0, v0, u1, v1) inclusive, and the (adapted) model used.

    Raises
    ------
    ValueError
        ``rgb`` is not an (h, w, 3) uint8 image.
    StageError
        The biggest skin blob covers less than ``min_blob_fraction`` of the image.

    Examples
    --------
    >>> img = np.zeros((60, 80, 3), np.uint8); img[:] = (60, 90, 160)   # blue wall
    >>> img[10:50, 20:50] = (200, 150, 120)                             # skin patch
    >>> res = segment_skin(img)
    >>> res.box_px
    (20, 10, 49, 49)
    """
    import cv2

    config = config or SegmentationConfig()
    model = model or DEFAULT_SKIN_MODEL
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (h, w, 3) uint8 image; got shape {rgb.shape} dtype {rgb.dtype}")
    h, w = rgb.shape[:2]
    r, g, brightness = _chromaticity(rgb)  # (h, w) each
    if landmarks_px is not None and face_region is not None:
        return _segment_guided(rgb, r, g, brightness, landmarks_px, face_region,
                               None if face_core is None else np.asarray(face_core, bool), config, model)
    skin0 = _mahalanobis2(r, g, model) <= config.mahalanobis_max ** 2
    blob = _biggest_blob(skin0, config.open_radius_px)
    used = model
    first = (blob & skin0).view(np.uint8)  # first-blob skin pixels
    if config.adapt and cv2.countNonZero(first) >= 10:
        mean, cov, n_sel = _masked_gaussian(r, g, first)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * config.background_gap_px + 1,) * 2)
        far = (cv2.dilate(blob.view(np.uint8), k) == 0).view(np.uint8)
        used = SkinModel(mean, cov, source=f"adapted on the first blob ({n_sel} px) from: {model.source}")
        skin1 = _skin_not_background(r, g, used, _mahalanobis2(r, g, used), far, config)
        dark = None
        if skin1.any():
            dark = brightness < config.dark_hole_fraction * _masked_median(brightness, skin1)
        blob = _biggest_blob(skin1, config.open_radius_px, dark)
    n_skin = int(blob.sum())
    need = config.min_blob_fraction * h * w
    if n_skin < need:
        raise StageError(
            "segmentation",
            f"biggest skin blob has {n_skin} px, need >= {need:.0f} ({config.min_blob_fraction:g} of {w}x{h}); "
            f"check the face is lit and in view, or raise segmentation.mahalanobis_max "
            f"(now {config.mahalanobis_max}) or pass a skin model fitted to this camera",
        )
    return SkinResult(blob, skin_box(blob, config.box_threshold), used, model, n_skin / (h * w))
