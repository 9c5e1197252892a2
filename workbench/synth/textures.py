"""Procedural noise textures of the synthetic scene (wall mottling, board grain, skin, hair) and their lookup."""
from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4)
def _wall_mottle(seed: int) -> np.ndarray:
    """(1000, 1000) float32 smooth mottling of a 4 x 4 m wall patch (4 mm per texel), mean 0."""
    import cv2

    rng = np.random.default_rng(seed)
    n_tex = _WALL_TEXELS
    mot = np.zeros((n_tex, n_tex), np.float32)
    for cells, amp in ((8, 0.06), (40, 0.035), (250, 0.02)):
        g = rng.standard_normal((cells, cells)).astype(np.float32)
        mot += amp * cv2.resize(g, (n_tex, n_tex), interpolation=cv2.INTER_CUBIC)
    mot.setflags(write=False)
    return mot


_WALL_TEXELS, _WALL_MM_PER_TEXEL = 1000, 4.0


@lru_cache(maxsize=32)
def noise_texture(seed: int, cells: tuple, size: tuple) -> np.ndarray:
    """(size) float32 smooth noise, about N(0, 0.1): (cells) Gaussian values, cubic-resized."""
    import cv2

    g = np.random.default_rng(seed).standard_normal(cells).astype(np.float32)
    tex = 0.1 * cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    tex.setflags(write=False)
    return tex


def lookup(tex: np.ndarray, u: np.ndarray, v: np.ndarray, wrap: bool = False) -> np.ndarray:
    """Bilinear (k,) lookup of a 2-D float32 noise texture at u, v in [0, 1] (u along columns).

    Texel centres at (j + 0.5) / w; v is clamped, u wraps around when ``wrap`` (an angle).
    """
    h, w = tex.shape
    x = np.asarray(u, np.float32) * np.float32(w) - np.float32(0.5)
    y = np.asarray(v, np.float32) * np.float32(h) - np.float32(0.5)
    if wrap:   # cv2.remap wraps both axes: clamp the rows here
        y = np.clip(y, 0.0, h - 1.0)
    return _remap(tex, x, y, wrap)


def _remap(tex: np.ndarray, x: np.ndarray, y: np.ndarray, wrap: bool = False) -> np.ndarray:
    """cv2.remap (bilinear, border replicated or wrapped) of a 2-D float32 texture at any number of points."""
    import cv2

    shape = np.shape(x)
    x = np.asarray(x, np.float32).ravel()
    y = np.asarray(y, np.float32).ravel()
    n = len(x)
    cols = 4096                                   # remap maps must stay below 32767 per side
    rows = max(1, -(-n // cols))
    pad = rows * cols - n
    xm = np.pad(x, (0, pad)).reshape(rows, cols)
    ym = np.pad(y, (0, pad)).reshape(rows, cols)
    out = cv2.remap(tex, xm, ym, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP if wrap else cv2.BORDER_REPLICATE)
    return out.ravel()[:n].reshape(shape)


def wall_mottle_gain(X: np.ndarray, Y: np.ndarray, seed: int) -> np.ndarray:
    """1 + the wall's smooth mottling at wall points (X, Y) float32 mm (left frame), any shape.

    Bilinear lookup in a 4 x 4 m patch centred on the optical axis; outside it the border texel repeats.
    """
    half = _WALL_TEXELS / 2 - 0.5
    return 1.0 + _remap(_wall_mottle(seed), X / _WALL_MM_PER_TEXEL + half, Y / _WALL_MM_PER_TEXEL + half)
