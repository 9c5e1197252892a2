"""Figures from renders: a render blended over a photo, and labelled image grids."""
from __future__ import annotations

import numpy as np

__all__ = ["image_grid", "overlay_on_image"]


def overlay_on_image(image_rgb, render_rgb, mask_or_alpha, alpha: float = 0.5) -> np.ndarray:
    """Blend a render over a photo where it was drawn: ``photo * (1 - a) + render * a``.

    Parameters
    ----------
    image_rgb, render_rgb : (h, w, 3) uint8
    mask_or_alpha : (h, w) bool or float in [0, 1]
        Coverage (e.g. :attr:`workbench.render.rendering.RenderResult.coverage_mask`) or a soft alpha.
    alpha : float in [0, 1]
        Opacity of the render where the mask is 1.

    Returns
    -------
    (h, w, 3) uint8

    Examples
    --------
    >>> photo = np.zeros((2, 2, 3), np.uint8); ren = np.full((2, 2, 3), 200, np.uint8)
    >>> overlay_on_image(photo, ren, np.array([[True, False], [False, False]]))[:, :, 0].tolist()
    [[100, 0], [0, 0]]
    """
    img = np.asarray(image_rgb)
    ren = np.asarray(render_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image_rgb must be (h, w, 3) uint8; got shape {img.shape}, dtype {img.dtype}")
    if ren.shape != img.shape or ren.dtype != np.uint8:
        raise ValueError(f"render_rgb must be uint8 of the image's shape {img.shape}; got {ren.shape}, {ren.dtype}")
    m = np.asarray(mask_or_alpha)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask_or_alpha must have shape {img.shape[:2]}; got {m.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1]; got {alpha}")
    a = m.astype(np.float64)
    if a.size and (a.min() < 0 or a.max() > 1):
        raise ValueError(f"mask_or_alpha must lie in [0, 1]; got range [{a.min():.3g}, {a.max():.3g}]")
    a = (a * alpha)[:, :, None]  # (h, w, 1)
    out = img.astype(np.float64) * (1 - a) + ren.astype(np.float64) * a
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def image_grid(
    images,
    cols: int,
    labels=None,
    *,
    pad_px: int = 6,
    background: int = 255,
) -> np.ndarray:
    """Tile RGB images into a grid, each under an optional label drawn with ``cv2.putText``.

    Images of different sizes are centred in cells of the largest size; grey images are
    expanded to RGB.

    Parameters
    ----------
    images : sequence of (h, w, 3) or (h, w) uint8
    cols : int, >= 1
    labels : sequence of str, optional, one per image
    pad_px : int
        Gap between cells and around the grid.
    background : int
        Grey level of gaps and label strips.

    Returns
    -------
    (H, W, 3) uint8

    Examples
    --------
    >>> g = image_grid([np.zeros((10, 20, 3), np.uint8)] * 3, cols=2, pad_px=0)
    >>> g.shape
    (20, 40, 3)
    """
    import cv2

    imgs = []
    for i, im in enumerate(images):
        a = np.asarray(im)
        if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
            raise ValueError(f"images[{i}] must be (h, w, 3) or (h, w) uint8; got shape {a.shape}, dtype {a.dtype}")
        imgs.append(np.repeat(a[:, :, None], 3, axis=2) if a.ndim == 2 else a)
    if not imgs:
        raise ValueError("images must hold at least one image; got 0")
    if int(cols) != cols or cols < 1:
        raise ValueError(f"cols must be an integer >= 1; got {cols}")
    if labels is not None:
        labels = [str(s) for s in labels]
        if len(labels) != len(imgs):
            raise ValueError(f"labels must have one entry per image ({len(imgs)}); got {len(labels)}")
    if pad_px < 0:
        raise ValueError(f"pad_px must be >= 0; got {pad_px}")
    cols = min(int(cols), len(imgs))
    rows = -(-len(imgs) // cols)
    ch = max(a.shape[0] for a in imgs)
    cw = max(a.shape[1] for a in imgs)
    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.55, 1
    strip = 0
    if labels is not None:
        (_, th), base = cv2.getTextSize("Ag", font, scale, thick)
        strip = th + base + 8
    H = rows * (ch + strip) + (rows + 1) * pad_px
    W = cols * cw + (cols + 1) * pad_px
    out = np.full((H, W, 3), background, np.uint8)
    ink = (0, 0, 0) if background > 127 else (255, 255, 255)
    for i, a in enumerate(imgs):
        r, c = divmod(i, cols)
        y0 = pad_px + r * (ch + strip + pad_px)
        x0 = pad_px + c * (cw + pad_px)
        if labels is not None:
            text = labels[i]
            # shorten until it fits the cell
            while text and cv2.getTextSize(text, font, scale, thick)[0][0] > cw - 4:
                text = text[:-2] + "~" if len(text) > 2 else ""
            cv2.putText(out, text, (x0 + 2, y0 + strip - base - 4), font, scale, ink, thick, cv2.LINE_AA)
        oy = y0 + strip + (ch - a.shape[0]) // 2
        ox = x0 + (cw - a.shape[1]) // 2
        out[oy : oy + a.shape[0], ox : ox + a.shape[1]] = a
    return out
