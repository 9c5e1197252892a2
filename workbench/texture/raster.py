"""Rasterising for the bake: which triangle covers each pixel (or texel) and where, exactly
(OpenCV's polygon filler for the candidates, Embree rays to settle the rims), the UV layout's texel
raster (computed once per layout and size, kept in memory and on disk: :mod:`workbench.cache`),
and first-hit depth of a camera's rays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import scipy.sparse

from workbench import _checks, cache

def rasterize(points_px, faces, shape, depth=None) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise 2-D triangles at pixel centres, optionally with a depth test.

    A pixel centre belongs to a triangle when its screen-space barycentrics are all >= -1e-9.
    Without ``depth`` the triangles are taken not to overlap (a UV atlas); every triangle is
    filled with its id by ``cv2.fillPoly`` and each pixel's barycentrics are computed for that
    candidate; the pixels where the candidate is wrong (and the 1-pixel rim around the filled
    area) are settled exactly by rays cast at the triangles in a
    :class:`workbench.surface.closest.MeshScene`. With ``depth`` each triangle is lifted to
    ``(x, y, 1 / depth)`` -- planar, since ``1 / Z`` is affine in screen space -- and rays down
    the third axis find the nearest triangle at every pixel centre in the filled area.

    Parameters
    ----------
    points_px : (n, 2) float
        Vertex positions in pixels, integer = pixel centre, x = column, y = row.
    faces : (m, 3) int
    shape : (h, w)
    depth : (n,) float, optional
        Vertex depths (> 0); the nearest triangle wins. Triangles with a vertex at depth <= 0
        are dropped.

    Returns
    -------
    tri_id : (h, w) int64, covering triangle, -1 where none
    bary : (h, w, 3) float64, screen-space barycentrics of the pixel centre in that triangle

    Examples
    --------
    >>> tri, bary = rasterize([[0, 0], [3, 0], [0, 3]], [[0, 1, 2]], (4, 4))
    >>> int((tri == 0).sum()), bary[0, 0].tolist()
    (10, [1.0, 0.0, 0.0])
    """
    p_all = _checks.as_array(points_px, "points_px", (-1, 2))
    f_all = _checks.face_indices(faces, len(p_all), vertices_name="points_px", allow_empty=True)
    h, w = int(shape[0]), int(shape[1])
    iz = None
    if depth is not None:
        z = _checks.as_array(depth, "depth", (len(p_all),))
        iz = 1.0 / np.where(z > 0, z, np.nan)
    ys, xs, t, lam = _raster_sparse(p_all, f_all, h, w, iz)
    tri_id = np.full((h, w), -1, np.int64)
    bary = np.zeros((h, w, 3))
    tri_id[ys, xs] = t
    bary[ys, xs] = lam
    return tri_id, bary


def _raster_sparse(p_all: np.ndarray, f_all: np.ndarray, h: int, w: int, iz=None):
    """The covered pixels of :func:`rasterize`: rows, columns (k,) int64, triangle (k,) int64,
    barycentrics (k, 3) float64 (in a fixed order: the filled pixels row by row, then the ones
    settled by rays)."""
    import cv2

    from workbench.surface.closest import MeshScene

    p = p_all[f_all]                                                 # (m, 3, 2)
    area = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
            - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1]))  # (m,) twice the signed area
    ok = (np.abs(area) > 1e-12) & np.isfinite(p).all((1, 2))
    if iz is not None:
        ok &= np.isfinite(iz[f_all]).all(1)
    fixed = np.rint(np.nan_to_num(p) * 16)                            # 4 bits of sub-pixel position
    ok &= (np.abs(fixed) < 2 ** 30).all((1, 2))
    ids = np.flatnonzero(ok)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)))
    if len(ids) == 0:
        return empty
    fixed = fixed[ids].astype(np.int32)
    # edge functions: barycentric j of (x, y) = e[t, j, 0] x + e[t, j, 1] y + e[t, j, 2]
    a_, b_, c_ = p[:, 0], p[:, 1], p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(ok, 1.0 / area, 0.0)
    e = np.zeros((len(p), 3, 3))
    for j, (q, r) in enumerate(((b_, c_), (c_, a_), (a_, b_))):
        e[:, j, 0] = (q[:, 1] - r[:, 1]) * inv
        e[:, j, 1] = (r[:, 0] - q[:, 0]) * inv
        e[:, j, 2] = (q[:, 0] * r[:, 1] - r[:, 0] * q[:, 1]) * inv

    e9 = e.reshape(-1, 9)

    def bary_of(t, x, y):
        et = np.take(e9, t, axis=0)                                   # (k, 9): whole rows, fast
        out = et[:, 2::3] + et[:, 0::3] * x[:, None]
        out += et[:, 1::3] * y[:, None]
        return out

    # candidate ids (+1, 0 = none) from OpenCV's polygon filler
    cand = np.zeros((h, w), np.int32)
    if iz is None:
        for i, poly in zip(ids, fixed):
            cv2.fillPoly(cand, [poly], int(i) + 1, lineType=cv2.LINE_8, shift=4)
    else:   # one call per triangle: fillPoly with several contours leaves their overlaps empty (even-odd)
        for poly in fixed:
            cv2.fillConvexPoly(cand, poly, 1, lineType=cv2.LINE_8, shift=4)
    filled = cand > 0
    rim = cv2.dilate(filled.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
    tri = np.full((h, w), -1, np.int64)
    lam_img = {}                                                      # name -> (rows, cols, barycentrics)
    if iz is None:
        idx = np.flatnonzero(filled)
        ys, xs = np.divmod(idx, w)
        t = np.take(cand.ravel(), idx).astype(np.int64) - 1           # (k,) candidate triangle
        lam = bary_of(t, xs.astype(float), ys.astype(float))
        good = lam.min(1) >= -1e-9
        if not good.all():
            idx, ys, xs, t, lam = idx[good], ys[good], xs[good], t[good], lam[good]
        tri.ravel()[idx] = t
        lam_img["fill"] = (ys, xs, lam)
        settle = rim & (tri < 0)
    else:
        settle = rim
    sy, sx = np.nonzero(settle)
    if len(sy):
        # exact answer by rays down the third axis at the lifted triangles
        third = np.zeros(len(p_all)) if iz is None else np.nan_to_num(iz, nan=0.0)
        top = float(third.max()) if iz is not None else 0.0
        lifted = np.column_stack([p_all, third / top if top > 0 else third])   # third axis in [0, 1]
        scene = MeshScene(lifted, f_all[ids])
        org = np.column_stack([sx, sy, np.full(len(sx), 2.0)]).astype(float)
        hits = scene.cast(org, np.broadcast_to([0.0, 0.0, -1.0], org.shape), exact=False)
        hit = hits.hit
        t = ids[hits.face_ids[hit]]
        hy, hx = sy[hit], sx[hit]
        lam = bary_of(t, hx.astype(float), hy.astype(float))
        # Embree decided inside in float32: accept its triangle up to that precision
        keep = (lam >= -1e-5).all(1)
        lam = np.clip(lam[keep], 0.0, None)
        tri[hy[keep], hx[keep]] = t[keep]
        lam_img["rays"] = (hy[keep], hx[keep], lam / lam.sum(1, keepdims=True))
    if not lam_img:
        return empty
    ys, xs, lam = (np.concatenate(z) for z in zip(*lam_img.values()))   # two disjoint sets
    return ys, xs, tri[ys, xs], lam


@dataclass(frozen=True, eq=False)
class UVRaster:
    """The texels of a UV layout at one texture size (what :func:`_raster_sparse` gives for
    ``uv * S - 0.5``), in row-major texel order, arrays read-only.

    chart     : (S, S) bool
    chart_idx : (k,) int64, flat texel index ``row * S + col``
    triangle  : (k,) int64, covering triangle
    weights   : (k, n) scipy.sparse CSR float32: row i holds texel i's barycentrics at its
                triangle's three vertices, in corner order
    """

    chart: np.ndarray
    chart_idx: np.ndarray
    triangle: np.ndarray
    weights: object

    @property
    def nbytes(self) -> int:
        B = self.weights
        return sum(a.nbytes for a in (self.chart, self.chart_idx, self.triangle, B.data, B.indices, B.indptr))

    def interp(self, per_vertex) -> np.ndarray:
        """(n, c) per-vertex values -> (k, c) float32 at the texel centres. The sparse product sums
        the three corners in order in float32: the same numbers as three gathers, faster."""
        return np.ascontiguousarray(self.weights @ np.ascontiguousarray(per_vertex, np.float32))


_UV_RASTERS: dict = {}                      # key -> UVRaster, most recently used last
_UV_RASTER_CACHE_BYTES = 256 * 2 ** 20      # a 512 template layout takes ~6 MB, a 4096 one ~400 MB
_UV_RASTER_VERSION = 2                      # bump when _raster_sparse changes: the on-disk entries are keyed by it
_UV_RASTER_ARRAYS = ("chart", "chart_idx", "triangle", "data", "indices", "indptr")   # an entry's arrays


def uv_raster(uv: np.ndarray, f: np.ndarray, S: int) -> UVRaster:
    """The texel -> triangle / barycentric map of a UV layout at size ``S``, computed once per
    layout: a template's UVs never change, so every bake of every frame shares it. The key is a
    hash of the UV and face arrays' bytes and ``S``; the least recently used entries go first
    when the cache would exceed ``_UV_RASTER_CACHE_BYTES``."""
    import hashlib

    uv = np.ascontiguousarray(uv, np.float64)
    f = np.ascontiguousarray(f, np.int64)
    h = hashlib.blake2b(digest_size=16)
    for a in (uv, f):
        h.update(repr(a.shape).encode())
        h.update(a.data)
    key = (int(S), h.hexdigest())
    hit = _UV_RASTERS.pop(key, None)
    if hit is None:
        disk_key = f"v{_UV_RASTER_VERSION}_{S}_{key[1]}"
        stored = cache.load("uv_raster", disk_key)            # a fresh process maps it, not rasterises
        if stored is None or set(stored) != set(_UV_RASTER_ARRAYS):
            rows, cols, tk, lam = _raster_sparse(uv * S - 0.5, f, S, S)
            chart_idx = rows * S + cols
            order = np.argsort(chart_idx, kind="stable")           # row-major: local gathers, scatters
            chart_idx, tk, lam32 = chart_idx[order], tk[order], lam[order].astype(np.float32)
            chart = np.zeros((S, S), bool)
            chart.ravel()[chart_idx] = True
            k = len(tk)
            B = scipy.sparse.csr_matrix((lam32.ravel(), f[tk].ravel(), np.arange(0, 3 * k + 1, 3)),
                                        shape=(k, len(uv)))
            stored = dict(chart=chart, chart_idx=chart_idx, triangle=tk, data=B.data, indices=B.indices,
                          indptr=B.indptr)
            cache.save("uv_raster", disk_key, stored)
        B = scipy.sparse.csr_matrix((stored["data"], stored["indices"], stored["indptr"]),
                                    shape=(len(stored["triangle"]), len(uv)), copy=False)
        hit = UVRaster(stored["chart"], stored["chart_idx"], stored["triangle"], B)
        for a in (hit.chart, hit.chart_idx, hit.triangle, B.data, B.indices, B.indptr):
            a.setflags(write=False)
    _UV_RASTERS[key] = hit
    while sum(r.nbytes for r in _UV_RASTERS.values()) > _UV_RASTER_CACHE_BYTES and _UV_RASTERS:
        del _UV_RASTERS[next(iter(_UV_RASTERS))]
    return hit


def first_hit_depth(scene, cam, used_vertices, need, want_normalised: bool = False):
    """(h, w) float64 first-hit depth Z of ``cam``'s pixel rays at the pixels ``need`` (h, w)
    bool marks inside the mesh's projected box, inf elsewhere: the rays and depths of
    :func:`workbench.render.visibility.surface_depth` at those pixels. With ``want_normalised``
    also the rays' normalised image coordinates ``(xn, yn)`` as two flat (h * w,) float32
    images (0 where not cast), else None."""
    from workbench.render.visibility import projected_box

    H, W = cam.height, cam.width
    depth = np.full(H * W, np.inf)
    nxy = (np.zeros(H * W, np.float32), np.zeros(H * W, np.float32)) if want_normalised else None
    box = projected_box(cam, used_vertices)
    if box is None:
        return depth.reshape(H, W), nxy
    x0, y0, x1, y1 = box
    ys, xs = np.nonzero(need[y0:y1 + 1, x0:x1 + 1])
    if len(ys) == 0:
        return depth.reshape(H, W), nxy
    ys += y0
    xs += x0
    xy = cam.normalized_rays(np.stack([xs, ys], 1))
    xn, yn = xy[:, 0], xy[:, 1]
    dirs = cam.directions(xy)                                      # Camera.rays, with the normalised kept
    hits = scene.cast(cam.centre_world_mm, dirs, exact=False)
    pix = ys * W + xs
    depth[pix] = scene.plane_t(hits, cam.centre_world_mm, dirs)
    if want_normalised:
        nxy[0][pix], nxy[1][pix] = xn, yn
    return depth.reshape(H, W), nxy


def depth_buffer(vertices_cam, faces, K, shape, dist=None) -> np.ndarray:
    """(h, w) float64 depth Z of the nearest mesh surface through each pixel centre, inf elsewhere.

    ``vertices_cam`` are in that camera's frame; ``dist`` (5,) is its OpenCV lens distortion
    (the pixels are raw, distorted ones). Rays are cast by :func:`workbench.render.visibility.visible_surface`.
    """
    from workbench.camera import Camera
    from workbench.render.visibility import visible_surface

    h, w = int(shape[0]), int(shape[1])
    cam = Camera.from_pose(np.asarray(K, float), np.eye(4), w, h, None if dist is None else np.asarray(dist, float))
    return visible_surface(vertices_cam, faces, cam).depth_mm
