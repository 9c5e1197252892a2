"""The texture of a reconstruct folder: its face_texture.png, or a bake from its capture.

Used by ``workbench animate``; the capture folder comes from params.json's ``capture_dir``
(relative to the reconstruct folder) unless one is given.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from workbench import io
from workbench.io import display_path
from workbench.texture import texturing


def resolve_capture_dir(rdir: Path, params: dict, capture_dir: Path | None = None) -> Path:
    """The capture folder of a reconstruction: ``capture_dir`` if given, else params.json's
    ``capture_dir`` taken relative to the reconstruct folder ``rdir``; ValueError naming what to
    pass when neither is a capture folder."""
    if capture_dir is not None:
        cand = Path(capture_dir)
        if not (cand / "calib.json").is_file():
            raise ValueError(f"{cand}: not a capture folder (no calib.json); pass --capture CAPTURE_DIR "
                             f"with left.png, right.png, calib.json")
        return cand
    recorded = params.get("capture_dir")
    if recorded:
        cand = rdir / recorded          # an absolute recorded path stays absolute (older runs)
        if (cand / "calib.json").is_file():
            return cand
        raise ValueError(f"{rdir}: params.json's capture_dir {recorded!r} does not lead from the reconstruct "
                         f"folder to a capture folder (moved without its capture?); pass --capture CAPTURE_DIR")
    raise ValueError(f"{rdir}: no face_texture.png to use and params.json names no capture_dir to bake one from; "
                     "pass --capture CAPTURE_DIR")


def face_texture(rdir: Path, params: dict, template, verts, size_px, timings: dict, out: Path,
                 capture_dir: Path | None = None) -> tuple[np.ndarray, dict]:
    """(texture, how it was made): the reconstruct folder's face_texture.png if present (and no
    ``capture_dir`` given), else a bake from the capture, left only and, where the rig has the
    right camera's pose, left + right, with the photometric error of each. Files are named
    relative to ``out``; ``timings`` gains the bakes' seconds. ``size_px`` None: the size the
    images support (texturing.auto_texture_size)."""

    stats: dict = {}
    png = rdir / "face_texture.png"
    if png.is_file() and capture_dir is None:
        stats["source"] = display_path(png, out)
        return io.read_image_rgb(png), stats
    cap_dir = resolve_capture_dir(rdir, params, capture_dir)
    t0 = time.perf_counter()
    capture = io.read_capture(cap_dir)
    cfg = texturing.TextureConfig(size_px=size_px)
    left = texturing.left_view(capture)
    bake_l = texturing.bake_texture(verts, template.faces, template.uvs, [left], cfg)
    timings["texture_bake_left"] = time.perf_counter() - t0
    stats.update(source=f"baked from {display_path(cap_dir, out)}/left.png", left_only=bake_l.stats)
    if capture.calib.R_right_from_left is not None:
        right = texturing.right_view(capture)
        t1 = time.perf_counter()
        bake_lr = texturing.bake_texture(verts, template.faces, template.uvs, [left, right], cfg)
        timings["texture_bake_left_right"] = time.perf_counter() - t1
        stats["left_right"] = bake_lr.stats
        for label, bake in (("left_only", bake_l), ("left_right", bake_lr)):
            for view in (left, right):
                stats[f"photometric_{label}_in_{view.name}"] = texturing.photometric_error(
                    verts, template.faces, template.uvs, bake.texture_rgb, view)
        stats["note"] = ("photometric error of the textured fitted mesh rendered back (unshaded, one ray per "
                         "pixel centre) into each image, on the covered pixels eroded by 2 px; a view used "
                         "in the bake is not held out, so it favours the blend in the right image")
    else:
        stats["left_right"] = "skipped: general rig (right pose not in calib.json)"
    return bake_l.texture_rgb, stats
