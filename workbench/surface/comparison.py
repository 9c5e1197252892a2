"""Smoothing methods compared on one mesh: each result, its quality against the input and, with
ground-truth points, its scan-to-mesh error before and after (``workbench smooth_compare``).

Subdivision methods (``smoothing.METHODS``: loop, ls3loop, butterfly) run
:func:`~workbench.surface.smoothing.subdivide` ``iterations`` times carrying the UVs; fairing
methods (``smoothing.FAIRING_METHODS``: taubin, hclaplacian) run
:func:`~workbench.surface.smoothing.fair` with 10 x ``iterations`` steps. Lengths in the mesh's
unit (mm).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from workbench.surface import quality, smoothing
from workbench.surface.closest import point_to_surface_mm


@dataclass
class SmoothingComparison:
    """What :func:`compare_smoothing` found.

    meshes    : name -> (vertices (n, 3), faces (m, 3), uvs (n, 2) or None); "input" first, then each method
    methods   : method -> :func:`workbench.surface.quality.compare` of input and result, with
                ``gt_after_mean_mm`` / ``_median_mm`` / ``_p95_mm`` / ``gt_mean_change_mm`` when
                ground-truth points were given
    gt_before : {mean_mm, median_mm, p95_mm} of the ground-truth points to the input, or None
    timings_s : method -> seconds
    """

    meshes: dict
    methods: dict
    gt_before: dict | None = None
    timings_s: dict = field(default_factory=dict)


def template_uvs(vertices: np.ndarray, faces: np.ndarray):
    """The template's UVs when the mesh has a template's connectivity (a fitted face), else None."""
    from workbench.template import TEMPLATE_VARIANTS, load_template

    for variant in TEMPLATE_VARIANTS:
        tpl = load_template(variant)
        if len(vertices) == tpl.n_vertices and np.array_equal(faces, tpl.faces):
            return np.asarray(tpl.uvs, float)
    return None


def guess_frame(vertices: np.ndarray) -> str:
    """"camera" for a face 0.2 m or more in front of a camera (median z, mm), else "template"."""
    return "camera" if np.median(vertices[:, 2]) > 200 else "template"


def _distance_stats(d: np.ndarray, prefix: str = "") -> dict:
    return {f"{prefix}mean_mm": float(d.mean()), f"{prefix}median_mm": float(np.median(d)),
            f"{prefix}p95_mm": float(np.percentile(d, 95))}


def compare_smoothing(vertices, faces, methods, iterations: int = 1, uvs=None, gt_points=None) -> SmoothingComparison:
    """Run each of ``methods`` on the mesh and measure it (module docstring).

    gt_points : (k, 3) ground-truth points in the mesh's frame and unit (e.g. the scan vertices
        near the nose tip), or None
    """
    v, f = np.asarray(vertices, float), np.asarray(faces)
    gt_before = None
    if gt_points is not None:
        gt_before = _distance_stats(point_to_surface_mm(gt_points, v, f))
    meshes, entries, timings = {"input": (v, f, uvs)}, {}, {}
    for m in methods:
        t1 = time.perf_counter()
        if m in smoothing.METHODS:
            r = smoothing.subdivide(v, f, m, iterations, uvs=uvs)
            meshes[m] = (r.vertices, r.faces, r.uvs)
        else:
            r = smoothing.fair(v, f, m, 10 * iterations)
            meshes[m] = (r.vertices, r.faces, uvs)
        timings[m] = time.perf_counter() - t1
        mv, mf, _ = meshes[m]
        entry = quality.compare((v, f), (mv, mf))
        if gt_points is not None:
            d = point_to_surface_mm(gt_points, mv, mf)
            entry.update(_distance_stats(d, "gt_after_"))
            entry["gt_mean_change_mm"] = float(d.mean()) - gt_before["mean_mm"]
        entries[m] = entry
    return SmoothingComparison(meshes, entries, gt_before, timings)
