"""What a camera sees of a mesh, without shading: depth, triangle and barycentrics through
every pixel centre (one ray each, Open3D ray casting), and the pixel box a set of points projects to."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench import _checks
from workbench.camera import Camera
from workbench.conversions import project_px

__all__ = ["SurfaceHits", "projected_box", "surface_depth", "visible_surface"]


@dataclass(frozen=True, eq=False)
class SurfaceHits:
    """The mesh surface seen through every pixel centre of a camera (no shading).

    depth_mm     : (h, w) float64, Z of the first hit in the camera frame, inf where none
    triangle_ids : (h, w) int64, -1 where none
    barycentric  : (h, w, 3) float64, of the hit point in its triangle (0 where none)
    camera       : Camera
    """

    depth_mm: np.ndarray
    triangle_ids: np.ndarray
    barycentric: np.ndarray
    camera: Camera


def visible_surface(vertices, faces, camera: Camera, scene=None) -> SurfaceHits:
    """Cast one ray per pixel centre of ``camera`` at a mesh (only inside its projected box).

    Parameters
    ----------
    vertices : (n, 3) float, mm, the camera's world frame
    faces : (m, 3) int, 0-based
    camera : Camera (:func:`workbench.render.camera.view_camera`, :func:`~workbench.render.camera.calibrated_camera`)
    scene : workbench.surface.closest.MeshScene, optional, of the same mesh (built here if omitted)

    Returns
    -------
    SurfaceHits

    Examples
    --------
    >>> from workbench.render.camera import calibrated_camera
    >>> cam = calibrated_camera(dict(K=[[100.0, 0, 1.5], [0, 100, 1.5], [0, 0, 1]], width=4, height=4))
    >>> v = np.array([[-0.2, 0.1, 10], [0.2, 0.1, 10], [0, -0.3, 10]])  # u: -0.5, 3.5, 1.5; v: 2.5, 2.5, -1.5
    >>> hits = visible_surface(v, [[0, 1, 2]], cam)
    >>> hits.depth_mm[1:3, 1].tolist(), (hits.triangle_ids == 0).astype(int).tolist()
    ([10.0, 10.0], [[0, 1, 1, 0], [0, 1, 1, 0], [1, 1, 1, 1], [0, 0, 0, 0]])
    """
    from workbench.surface.closest import MeshScene

    v, f = _checks.triangle_mesh(vertices, faces)
    sc = MeshScene(v, f) if scene is None else scene
    W, H = camera.width, camera.height
    depth = np.full(H * W, np.inf)
    tri = np.full(H * W, -1, np.int64)
    bary = np.zeros((H * W, 3))
    box = projected_box(camera, v[np.unique(f)])
    if box is not None:
        x0, y0, x1, y1 = box
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        u, vv = xs.ravel().astype(np.float64), ys.ravel().astype(np.float64)
        dirs = camera.rays(u, vv)
        hits = sc.cast(camera.centre_world_mm, dirs, exact=False)   # float32 weights, depth exact below
        pix = ys.ravel() * W + xs.ravel()
        depth[pix] = sc.plane_t(hits, camera.centre_world_mm, dirs)
        tri[pix] = hits.face_ids
        bary[pix] = hits.barycentric
    return SurfaceHits(depth.reshape(H, W), tri.reshape(H, W), bary.reshape(H, W, 3), camera)


def surface_depth(vertices, faces, camera: Camera, scene=None) -> np.ndarray:
    """(h, w) float64 depth Z of the first hit through each pixel centre, inf where none: the
    depth layer of :func:`visible_surface` alone (no triangle ids or weights to fill)."""
    from workbench.surface.closest import MeshScene

    v, f = _checks.triangle_mesh(vertices, faces)
    sc = MeshScene(v, f) if scene is None else scene
    depth = np.full((camera.height, camera.width), np.inf)
    box = projected_box(camera, v[np.unique(f)])
    if box is not None:
        x0, y0, x1, y1 = box
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        dirs = camera.rays(xs.ravel().astype(np.float64), ys.ravel().astype(np.float64))
        hits = sc.cast(camera.centre_world_mm, dirs, exact=False)
        depth[y0:y1 + 1, x0:x1 + 1] = sc.plane_t(hits, camera.centre_world_mm, dirs).reshape(ys.shape)
    return depth


def projected_box(camera: Camera, points_world: np.ndarray, margin_px: float = 1.0):
    """Pixel box (x0, y0, x1, y1), inclusive, holding the projection of the points, or None if
    it misses the image; the whole image when a point is at or behind the camera plane."""
    W, H = camera.width, camera.height
    if len(points_world) == 0:
        return None
    pc = camera.to_cam(points_world)
    if np.any(pc[:, 2] <= 1e-6 * max(1.0, float(np.abs(pc).max()))):
        return 0, 0, W - 1, H - 1
    ideal = project_px(pc, camera.K, None)
    if camera.has_distortion:
        # lens polynomials fold back far outside the field: trust them only near the image
        lo, hi = ideal.min(0), ideal.max(0)
        if lo[0] < -0.1 * W or lo[1] < -0.1 * H or hi[0] > 1.1 * W or hi[1] > 1.1 * H:
            return 0, 0, W - 1, H - 1
        p = project_px(pc, camera.K, camera.dist_coeffs)
    else:
        p = ideal
    lo = np.floor(p.min(0) - margin_px).astype(np.int64)
    hi = np.ceil(p.max(0) + margin_px).astype(np.int64)
    x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
    x1, y1 = min(int(hi[0]), W - 1), min(int(hi[1]), H - 1)
    if x0 > x1 or y0 > y1:
        return None
    return x0, y0, x1, y1
