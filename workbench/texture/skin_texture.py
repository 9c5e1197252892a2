"""A seeded procedural skin texture painted in the face template's UV space.

The texture is what :mod:`workbench.synth.capture` glues onto the template to render stereo pairs
of the project's own. It is not meant to be beautiful, only plausible at 640x480 and rich in
corner-like detail: skin tone with low-frequency blotches, fine pores and freckles (so a
Harris detector finds several hundred corners on the face), brows made of hair strokes, red
lips with a dark mouth line, eyes (whites, iris, pupil, catch light, dark lash lines) and
nostrils. Features are placed from the template's UVs, its region labels and the ordered
MediaPipe contours in ``meshes/landmark_sets.json``.

Texture convention: texel (row i, column j) has its centre at u = (j + 0.5) / size,
v = (i + 0.5) / size, with v measured DOWN from the top of the image (the template's
``uvs`` convention). In the template's UV layout the subject's left lies at u > 0.5.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from workbench.template import MESHES_DIR, REGION_NAMES, Template

# A few plausible skin tones (linear-ish sRGB, 0..255); a seed picks one unless given.
SKIN_TONES_RGB = (
    (226, 182, 150),
    (214, 164, 128),
    (236, 196, 170),
    (190, 140, 105),
    (160, 112, 82),
)
IRIS_COLOURS_RGB = ((92, 60, 38), (70, 100, 140), (85, 110, 70), (60, 42, 30))


@dataclass(frozen=True)
class SkinTextureConfig:
    """Settings of :func:`make_skin_texture`.

    Colours are RGB 0..255; ``None`` means "drawn from the seed". Sizes are texels of a
    ``size_px`` x ``size_px`` texture (at 650 mm and f = 1000 px, one texel of the default
    512 texture is about half an image pixel on the face).
    """

    size_px: int = 512                      # square texture side; the template UV range is [0, 1]
    skin_rgb: tuple | None = None           # base tone; None: one of SKIN_TONES_RGB
    iris_rgb: tuple | None = None           # None: one of IRIS_COLOURS_RGB
    lip_rgb: tuple = (178, 78, 82)
    brow_rgb: tuple = (58, 40, 30)
    blotch_amplitude: float = 0.07          # relative low-frequency tone variation
    pore_amplitude: float = 0.035           # relative fine (1-2 texel) noise
    freckle_count: int = 2600               # dark spots over the whole texture
    freckle_depth: tuple = (0.15, 0.45)     # darkening fraction range, for the lightest tone (deeper on darker skin)
    mole_count: int = 14                    # a few larger, darker spots
    sclera_rgb: tuple = (190, 180, 172)     # eye whites, kept off pure white so that the eye
    lash_rgb: tuple = (85, 62, 52)          # corners do not dwarf the skin's Harris responses
    pupil_grey: float = 60.0               # (Harris keeps corners above 1 % of the strongest)
    freckle_radius_px: tuple = (2.0, 3.5)   # radius range of the freckles, texels (~1-2 image px)


def _check_config(config: SkinTextureConfig) -> None:
    if not isinstance(config.size_px, int) or not 64 <= config.size_px <= 4096:
        raise ValueError(f"config.size_px must be an int in [64, 4096]; got {config.size_px!r}")
    for name in ("blotch_amplitude", "pore_amplitude"):
        val = getattr(config, name)
        if not 0.0 <= val <= 0.5:
            raise ValueError(f"config.{name} must lie in [0, 0.5]; got {val}")
    lo, hi = config.freckle_depth
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"config.freckle_depth must be (lo, hi) with 0 <= lo <= hi <= 1; got {config.freckle_depth}")
    if config.freckle_count < 0 or config.mole_count < 0:
        raise ValueError(f"config.freckle_count and mole_count must be >= 0; got "
                         f"{config.freckle_count}, {config.mole_count}")


@lru_cache(maxsize=2)
def _contours(meshes_dir: str) -> dict:
    path = Path(meshes_dir) / "landmark_sets.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: landmark sets are missing; the skin texture needs its contours")
    return json.loads(path.read_text())["contours_ordered"]


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) float32 noise in about [-1, 1], smooth on a scale of size / cells texels."""
    import cv2

    grid = rng.standard_normal((cells + 3, cells + 3)).astype(np.float32)
    big = cv2.resize(grid, (size + 3 * size // cells, size + 3 * size // cells), interpolation=cv2.INTER_CUBIC)
    off = size // cells
    return np.clip(big[off:off + size, off:off + size] / 1.5, -1.0, 1.0)


def _blend(img: np.ndarray, mask: np.ndarray, rgb, strength: float = 1.0) -> None:
    """img (S, S, 3) float32 in place: img += mask * strength * (rgb - img); mask (S, S) in [0, 1]."""
    a = (np.clip(mask, 0.0, 1.0) * strength)[..., None]
    img += a * (np.asarray(rgb, np.float32)[None, None, :] - img)


def _poly(uvs: np.ndarray, size: int) -> np.ndarray:
    """UVs (k, 2) -> cv2 polygon in texel coordinates with 4 fractional bits (cv2 shift=4)."""
    return np.round((uvs * size - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)


def _fill(size: int, polys, blur_px: float = 0.0) -> np.ndarray:
    """(size, size) float32 mask in [0, 1] of the filled polygons, optionally Gaussian-softened."""
    import cv2

    m = np.zeros((size, size), np.uint8)
    cv2.fillPoly(m, polys, 255, lineType=cv2.LINE_AA, shift=4)
    m = m.astype(np.float32) / 255.0
    if blur_px > 0:
        m = cv2.GaussianBlur(m, (0, 0), blur_px)
    return m


def _region_mask(template: Template, regions, size: int, blur_px: float) -> np.ndarray:
    """Soft mask of the triangles whose vertices are mostly in ``regions`` (names)."""
    ids = [REGION_NAMES.index(r) for r in regions]
    lab = template.labels[template.faces]  # (m, 3)
    keep = np.isin(lab, ids).sum(1) >= 2
    polys = [_poly(template.uvs[f], size) for f in template.faces[keep]]
    return _fill(size, polys, blur_px)


def make_skin_texture(seed: int = 0, config: SkinTextureConfig = SkinTextureConfig(),
                      template: Template | None = None) -> np.ndarray:
    """Paint a procedural face texture in the full template's UV space.

    Parameters
    ----------
    seed : int
        Seed of every random choice (tone, iris colour, blotches, pores, freckles, hair strokes).
        The same seed and config give the same texture, byte for byte.
    config : SkinTextureConfig
        Colours, amplitudes and counts.
    template : Template or None
        The **full** template (468 vertices) whose UVs and labels place the features; default
        ``load_template("full")``. The "paper" template shares this UV space, so the texture
        fits it too.

    Returns
    -------
    texture_rgb : (size_px, size_px, 3) uint8
        RGB texture; texel (i, j) has its centre at u = (j + 0.5) / size, v = (i + 0.5) / size
        (v down).

    Examples
    --------
    >>> tex = make_skin_texture(seed=1, config=SkinTextureConfig(size_px=128))
    >>> tex.shape, tex.dtype
    ((128, 128, 3), dtype('uint8'))
    """
    import cv2

    from workbench.template import load_template

    _check_config(config)
    if template is None:
        template = load_template("full")
    if template.variant != "full" or template.n_vertices != 468:
        raise ValueError(f"template must be the full template (468 vertices); got variant "
                         f"{template.variant!r} with {template.n_vertices} vertices")
    S = config.size_px
    k = S / 512.0  # feature sizes below are tuned for 512 texels
    rng = np.random.default_rng(seed)
    contours = _contours(str(MESHES_DIR))
    uv = template.uvs

    skin = np.asarray(config.skin_rgb if config.skin_rgb is not None
                      else SKIN_TONES_RGB[rng.integers(len(SKIN_TONES_RGB))], np.float32)
    iris = np.asarray(config.iris_rgb if config.iris_rgb is not None
                      else IRIS_COLOURS_RGB[rng.integers(len(IRIS_COLOURS_RGB))], np.float32)

    # --- skin: base tone, blotches (two scales, slightly warmer/cooler), pores
    img = np.empty((S, S, 3), np.float32)
    img[:] = skin
    lum = 1.0 + config.blotch_amplitude * (0.65 * _smooth_noise(rng, S, 6) + 0.35 * _smooth_noise(rng, S, 24))
    img *= lum[..., None]
    warm = 0.04 * _smooth_noise(rng, S, 10)
    img[..., 0] *= 1 + warm
    img[..., 2] *= 1 - warm
    # rosy cheeks, nose and chin a little redder; forehead a little lighter
    _blend(img, _region_mask(template, ("left_cheek", "right_cheek"), S, 18 * k), skin * (1.02, 0.86, 0.86), 0.45)
    _blend(img, _region_mask(template, ("nose",), S, 8 * k), skin * (1.03, 0.9, 0.88), 0.35)
    _blend(img, _region_mask(template, ("forehead",), S, 20 * k), skin * (1.05, 1.04, 1.03), 0.4)
    pores = rng.standard_normal((S, S)).astype(np.float32)
    pores = cv2.GaussianBlur(pores, (0, 0), 0.7 * k) * 2.0
    img *= (1.0 + config.pore_amplitude * pores)[..., None]

    # --- freckles and moles: dark brownish spots (the corners a stereo matcher lives on)
    spots = np.zeros((S, S), np.float32)
    n_f = config.freckle_count
    # equal absolute contrast on every tone: darker skin gets proportionally deeper spots
    gain = float(max(SKIN_TONES_RGB[i][0] for i in range(len(SKIN_TONES_RGB))) / max(skin[0], 1.0))
    d_lo, d_hi = (min(0.9, d * gain) for d in config.freckle_depth)
    for count, r_lo, r_hi, d_lo, d_hi in ((n_f, *config.freckle_radius_px, d_lo, d_hi),
                                          (config.mole_count, 3.0, 5.0, 0.45, 0.65)):
        c = rng.uniform(0, S, (count, 2))
        rad = rng.uniform(r_lo, r_hi, count) * k
        dep = rng.uniform(d_lo, d_hi, count)
        ax = rng.uniform(0.7, 1.0, count)
        ang = rng.uniform(0, 180, count)
        for (x, y), r, d, a, t in zip(c, rad, dep, ax, ang):
            cv2.ellipse(spots, (int(round(x * 16)), int(round(y * 16))),
                        (max(int(round(r * 16)), 8), max(int(round(r * a * 16)), 8)),
                        float(t), 0, 360, float(d), -1, cv2.LINE_AA, 4)
    spots = np.clip(cv2.GaussianBlur(spots, (0, 0), 0.5 * k), 0, 0.8)
    _blend(img, spots, skin * (0.55, 0.38, 0.28), 1.0)

    # --- nostrils: dark ellipses at the base of the nose (right: around MediaPipe 20/60/75/79)
    for ids in ((20, 60, 75, 79), (250, 290, 305, 309)):
        cx, cy = uv[list(ids)].mean(0) * S - 0.5
        m = np.zeros((S, S), np.float32)
        cv2.ellipse(m, (int(cx * 16), int(cy * 16)), (int(7 * k * 16), int(3.5 * k * 16)), 0, 0, 360, 1.0, -1,
                    cv2.LINE_AA, 4)
        _blend(img, cv2.GaussianBlur(m, (0, 0), 1.2 * k), (70, 38, 34), 0.85)

    # --- lips: red band between the outer and inner contours, a dark mouth line inside
    lips = _fill(S, [_poly(uv[contours["lips_outer"]], S)], 1.2 * k)
    lip_rgb = np.asarray(config.lip_rgb, np.float32) * (1.0 + 0.06 * _smooth_noise(rng, S, 40))[..., None]
    creases = cv2.GaussianBlur(rng.standard_normal((S, S)).astype(np.float32), (0, 0), 0.6 * k)
    creases = cv2.blur(creases, (1, max(3, int(7 * k))))  # short vertical lip lines
    lip_rgb *= (1.0 + 0.12 * creases)[..., None]
    a = np.clip(lips, 0, 1)[..., None] * 0.85
    img = img * (1 - a) + lip_rgb * a
    mouth = _fill(S, [_poly(uv[contours["lips_inner"]], S)], 0.8 * k)
    mouth_line = np.zeros((S, S), np.float32)
    inner = uv[contours["lips_inner"]] * S - 0.5
    cv2.polylines(mouth_line, [np.round(inner * 16).astype(np.int32).reshape(-1, 1, 2)], True, 1.0,
                  max(1, int(round(2 * k))), cv2.LINE_AA, 4)
    _blend(img, np.maximum(mouth, cv2.GaussianBlur(mouth_line, (0, 0), 0.7 * k)), (72, 28, 32), 0.9)

    # --- brows: hair strokes inside the band between the upper and lower brow chains
    for side in ("left", "right"):
        up, lo = contours[f"{side}_eyebrow_upper"], contours[f"{side}_eyebrow_lower"]
        band = np.concatenate([uv[up], uv[lo][::-1]])
        band_mask = _fill(S, [_poly(band, S)], 0.0)
        _blend(img, cv2.GaussianBlur(band_mask, (0, 0), 3 * k), config.brow_rgb, 0.35)
        strokes = np.zeros((S, S), np.float32)
        centre_line = 0.5 * (uv[up] + uv[lo]) * S - 0.5  # both chains run outer -> inner
        inner_end = centre_line[np.argmin(np.abs(centre_line[:, 0] - S / 2))]
        ys, xs = np.nonzero(band_mask > 0.5)
        pick = rng.choice(len(xs), size=min(len(xs), int(260 * k * k)), replace=False)
        for x, y in zip(xs[pick], ys[pick]):
            # hairs run outward from the nose side and slightly up, as brows grow
            dx = np.sign(x - inner_end[0]) or 1.0
            ang = np.deg2rad(rng.uniform(10, 35))
            length = rng.uniform(3, 7) * k
            x2, y2 = x + dx * np.cos(ang) * length, y - np.sin(ang) * length
            cv2.line(strokes, (int(x * 16), int(y * 16)), (int(x2 * 16), int(y2 * 16)),
                     float(rng.uniform(0.5, 1.0)), 1, cv2.LINE_AA, 4)
        strokes *= cv2.GaussianBlur(band_mask, (0, 0), 2.0 * k)
        _blend(img, np.clip(strokes, 0, 1), config.brow_rgb, 0.95)

    # --- eyes: sclera, iris with pupil and catch light, lash lines
    for side in ("left", "right"):
        ring = contours[f"{side}_eye"]
        pts = uv[ring] * S - 0.5  # (16, 2) texels, closed loop starting at the inner corner
        eye = _fill(S, [_poly(uv[ring], S)], 0.0)
        inner_corner, outer_i = pts[0], int(np.argmax(np.linalg.norm(pts - pts[0], axis=1)))
        height = np.ptp(pts[:, 1])
        sclera = np.zeros((S, S, 3), np.float32)
        sclera[:] = config.sclera_rgb
        cx, cy = pts.mean(0)
        yy, xx = np.mgrid[0:S, 0:S].astype(np.float32)
        rr = np.hypot(xx - cx, yy - (cy - 0.1 * height))
        r_iris = 0.62 * height
        iris_img = iris[None, None, :] * (0.75 + 0.5 * np.clip(rr / r_iris, 0, 1))[..., None]
        rays = 1.0 + 0.15 * np.cos(np.arctan2(yy - cy, xx - cx) * 23.0)
        iris_img *= rays[..., None]
        a_iris = np.clip(r_iris + 0.5 - rr, 0, 1)[..., None]
        eye_rgb = sclera * (1 - a_iris) + iris_img * a_iris
        a_pupil = np.clip(0.42 * r_iris + 0.5 - rr, 0, 1)[..., None]
        eye_rgb = eye_rgb * (1 - a_pupil) + np.float32(config.pupil_grey) * a_pupil
        glint = np.clip(1.6 * k + 0.5 - np.hypot(xx - cx - 0.35 * r_iris, yy - cy + 0.35 * r_iris), 0, 1)[..., None]
        eye_rgb = eye_rgb * (1 - glint) + np.float32(config.sclera_rgb[0] + 20) * glint
        # pinkish corners of the sclera
        corner = np.exp(-((xx - inner_corner[0]) ** 2 + (yy - inner_corner[1]) ** 2) / (2 * (0.5 * height) ** 2))
        eye_rgb += corner[..., None] * (np.array([215, 140, 135], np.float32) - eye_rgb) * 0.7
        a = cv2.GaussianBlur(eye, (0, 0), 0.6 * k)[..., None]
        img = img * (1 - a) + eye_rgb * a
        # lash lines: the half of the loop with the smaller v is the upper lid
        half1, half2 = pts[: outer_i + 1], np.concatenate([pts[outer_i:], pts[:1]])
        upper, lower = (half1, half2) if half1[:, 1].mean() < half2[:, 1].mean() else (half2, half1)
        lash = np.zeros((S, S), np.float32)
        cv2.polylines(lash, [np.round(upper * 16).astype(np.int32).reshape(-1, 1, 2)], False, 1.0,
                      max(1, int(round(3 * k))), cv2.LINE_AA, 4)
        cv2.polylines(lash, [np.round(lower * 16).astype(np.int32).reshape(-1, 1, 2)], False, 0.6,
                      max(1, int(round(1.5 * k))), cv2.LINE_AA, 4)
        _blend(img, cv2.GaussianBlur(lash, (0, 0), 0.8 * k), config.lash_rgb, 0.9)
        # a soft lid crease above the eye
        crease = np.zeros((S, S), np.float32)
        cv2.polylines(crease, [np.round((upper + (0, -0.55 * height)) * 16).astype(np.int32).reshape(-1, 1, 2)],
                      False, 1.0, max(1, int(round(2 * k))), cv2.LINE_AA, 4)
        _blend(img, cv2.GaussianBlur(crease, (0, 0), 1.5 * k), skin * 0.7, 0.5)

    return np.clip(np.round(img), 0, 255).astype(np.uint8)
